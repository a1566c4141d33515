"""Embree's ray-packet queries (``rtcIntersect8``, ``rtcOccluded8``), on the Embree library embreex ships.

embreex binds only Embree's single-ray calls and loops over the rays
itself.  The capture's primary rays all leave one point, so they are as
coherent as rays get, and Embree traverses such rays fastest in packets:
on the 8,192-probe city's captures ``rtcIntersect8`` with the coherent
query flag takes 4.0 ms for a face-64 capture's 98,304 rays where embreex's
``run`` takes 8.5 (``benchmarks/bench_capture.py`` prints both).  This
module loads the same ``libembree4`` that embreex's extension links (the
wheel bundles it) through :mod:`ctypes`, builds the scene as embreex
does (one triangle geometry, the robust scene flag, the default build
quality), and fills packets of 8 rays in compiled loops (numba calls the
library directly; the loops are cached on disk and release the GIL, so
threads, such as a Dask worker's, trace side by side).

Two query modes, each deterministic:

* **coherent** (rays from one origin): ``RTC_RAY_QUERY_FLAG_COHERENT``.
  Hits are those of single-ray traversal except where a ray meets two
  triangles at exactly the same distance (an edge or a crease): then
  either may be reported.
* **incoherent** (any origins): Embree's default query; the hits are
  bit-identical to embreex's ``run`` (``tests/test_tracer.py``).

Layouts (Embree 4, ``rtcore_ray.h``): ``RTCRayHit8`` is 12 arrays of 8
ray fields (``org_x .. z, tnear, dir_x .. z, time, tfar, mask, id,
flags``) then the hit arrays (``Ng_x .. z, u, v, primID, geomID, instID
...``), 32-byte aligned; only the fields up to ``geomID`` are read here,
and the packet buffer leaves room for any number of instance levels.
:func:`load` returns None when the library or a symbol is missing (an
embreex build that does not bundle it): :class:`usd_shexp.capture.tracer.Tracer`
then uses embreex's ``run``.
"""

from __future__ import annotations

import ctypes
import glob
import os
from functools import lru_cache

import numba
import numpy as np

#: Rays per packet (``rtcIntersect8``: AVX2 width).
WIDTH = 8
#: float32 slots of one packet buffer: the 12 ray and 7 hit arrays, instance levels and padding.
PACKET_FLOATS = 32 * WIDTH
#: ``RTCRayQueryFlags``: optimise traversal for coherent rays.
QUERY_COHERENT = 1 << 16
#: ``RTCFeatureFlags``: every feature.
FEATURES_ALL = 0xFFFFFFFF
#: ``RTCSceneFlags``: robust traversal (no hits lost on shared edges), as embreex sets it.
SCENE_ROBUST = 1 << 2
#: ``tfar`` of a ray without a limit (embreex's value).
NO_LIMIT = np.float32(1e37)
#: ``RTC_INVALID_GEOMETRY_ID``
INVALID = 0xFFFFFFFF

_GEOMETRY_TRIANGLE, _BUFFER_INDEX, _BUFFER_VERTEX = 0, 0, 1
_FORMAT_UINT3, _FORMAT_FLOAT3 = 0x5003, 0x9003


def _library_paths() -> list[str]:
    """Where embreex's wheel keeps ``libembree4`` (auditwheel: ``embreex.libs``; delocate: ``.dylibs``)."""
    import embreex

    pkg = os.path.dirname(os.path.abspath(embreex.__file__))
    found = []
    for folder in (os.path.join(os.path.dirname(pkg), "embreex.libs"), os.path.join(pkg, ".dylibs"), pkg):
        for pattern in ("libembree4*.so*", "libembree4*.dylib", "embree4*.dll"):
            found += sorted(glob.glob(os.path.join(folder, pattern)))
    return found


class _Api:
    """The library's functions, typed.  Pointers travel as ``size_t`` so compiled code can pass addresses."""

    def __init__(self, lib: ctypes.CDLL):
        vp, z, u = ctypes.c_void_p, ctypes.c_size_t, ctypes.c_uint

        def fn(name, restype, *argtypes):
            f = getattr(lib, name)
            f.restype, f.argtypes = restype, list(argtypes)
            return f

        self.new_device = fn("rtcNewDevice", vp, ctypes.c_char_p)
        self.release_device = fn("rtcReleaseDevice", None, vp)
        self.device_error = fn("rtcGetDeviceError", ctypes.c_int, vp)
        self.new_scene = fn("rtcNewScene", vp, vp)
        self.release_scene = fn("rtcReleaseScene", None, vp)
        self.set_scene_flags = fn("rtcSetSceneFlags", None, vp, ctypes.c_int)
        self.new_geometry = fn("rtcNewGeometry", vp, vp, ctypes.c_int)
        self.shared_buffer = fn("rtcSetSharedGeometryBuffer", None, vp, ctypes.c_int, u, ctypes.c_int, vp, z, z, z)
        self.commit_geometry = fn("rtcCommitGeometry", None, vp)
        self.attach_geometry = fn("rtcAttachGeometry", u, vp, vp)
        self.release_geometry = fn("rtcReleaseGeometry", None, vp)
        self.commit_scene = fn("rtcCommitScene", None, vp)
        packet = ctypes.CFUNCTYPE(None, z, z, z, z)  # (valid*, scene, packet*, arguments*)
        self.intersect8 = packet(("rtcIntersect8", lib))
        self.occluded8 = packet(("rtcOccluded8", lib))


@lru_cache(maxsize=1)
def load() -> _Api | None:
    """The typed library, or None where embreex's bundled ``libembree4`` cannot be loaded."""
    for path in _library_paths():
        try:
            return _Api(ctypes.CDLL(path))
        except (OSError, AttributeError):
            continue
    return None


def _aligned(n: int, dtype, align: int = 64) -> np.ndarray:
    """A zeroed ``(n,)`` array whose data starts on an ``align``-byte boundary."""
    raw = np.zeros(n * np.dtype(dtype).itemsize + align, np.uint8)
    start = (-raw.ctypes.data) % align
    return raw[start: start + n * np.dtype(dtype).itemsize].view(dtype)


class PacketScene:
    """One committed Embree scene over ``vertices (V, 3)`` and ``faces (F, 3)``, traced in packets of 8.

    ``config``: Embree's device configuration (``rtcNewDevice``; e.g.
    ``"threads=1"``; None: Embree's defaults, as embreex).  The BVH, and so
    every hit, is the same whatever the build's thread count
    (``tests/test_tracer.py``).  Raises :class:`RuntimeError` naming
    Embree's error code if the device or the build fails.  The vertex and index arrays are shared with Embree
    and kept alive here; the scene and device are released with the object.
    """

    def __init__(self, api: _Api, vertices: np.ndarray, faces: np.ndarray, config: str | None = None):
        self._api = api
        self._vertices = np.zeros((len(vertices), 4), np.float32)  # float3 at a 16-byte stride, as embreex lays them out
        self._vertices[:, :3] = vertices
        self._faces = np.ascontiguousarray(faces, np.uint32)
        self._device = api.new_device(None if config is None else config.encode())
        if not self._device:
            raise RuntimeError("Embree: rtcNewDevice failed")
        self._scene = api.new_scene(self._device)
        api.set_scene_flags(self._scene, SCENE_ROBUST)
        geometry = api.new_geometry(self._device, _GEOMETRY_TRIANGLE)
        api.shared_buffer(geometry, _BUFFER_VERTEX, 0, _FORMAT_FLOAT3, self._vertices.ctypes.data, 0, 16, len(vertices))
        api.shared_buffer(geometry, _BUFFER_INDEX, 0, _FORMAT_UINT3, self._faces.ctypes.data, 0, 12, len(faces))
        api.commit_geometry(geometry)
        api.attach_geometry(self._scene, geometry)
        api.release_geometry(geometry)
        api.commit_scene(self._scene)
        code = api.device_error(self._device)
        if code:
            raise RuntimeError(f"Embree: building the scene of {len(faces)} triangles failed (RTCError {code})")
        self._arguments = {}
        for coherent in (False, True):  # RTCIntersectArguments: flags, feature mask, then null pointers
            args = _aligned(16, np.uint32)
            args[0], args[1] = (QUERY_COHERENT if coherent else 0), FEATURES_ALL
            self._arguments[coherent] = args

    def __del__(self):
        api = getattr(self, "_api", None)
        if api is not None and getattr(self, "_device", None):
            if getattr(self, "_scene", None):
                api.release_scene(self._scene)
            api.release_device(self._device)

    def _call_buffers(self, coherent: bool):
        return _aligned(PACKET_FLOATS, np.float32), _aligned(WIDTH, np.int32), self._arguments[coherent].ctypes.data

    def first_hits(self, origins: np.ndarray, dirs: np.ndarray):
        """``prim (N,) int32`` (-1: escaped), ``t (N,) float32``, ``u, v (N,) float32`` for rays
        ``origins`` (``(3,)`` for one shared origin, traced coherently, or ``(N, 3)``) and ``dirs (N, 3)``."""
        n = len(dirs)
        prim, t = np.empty(n, np.int32), np.empty(n, np.float32)
        u, v = np.empty(n, np.float32), np.empty(n, np.float32)
        org, shared = _origins(origins, n)
        packet, valid, args = self._call_buffers(shared)
        _intersect(self._api.intersect8, self._scene, org, shared, np.ascontiguousarray(dirs, np.float32),
                   packet, valid, args, prim, t, u, v)
        return prim, t, u, v

    def occluded(self, origins: np.ndarray, dirs: np.ndarray, tmax: np.ndarray | None) -> np.ndarray:
        """True ``(N,)`` where something is hit before ``tmax`` (``(N,)``; None: no limit)."""
        n = len(dirs)
        org, shared = _origins(origins, n)
        far = np.full(n, NO_LIMIT, np.float32) if tmax is None else np.ascontiguousarray(np.broadcast_to(tmax, (n,)), np.float32)
        out = np.empty(n, np.bool_)
        packet, valid, args = self._call_buffers(shared)
        _occluded(self._api.occluded8, self._scene, org, shared, np.ascontiguousarray(dirs, np.float32), far,
                  packet, valid, args, out)
        return out


def _origins(origins, n: int) -> tuple[np.ndarray, bool]:
    """``(M, 3)`` float32 origins and whether all rays share the first (M = 1)."""
    org = np.asarray(origins, np.float32)
    if org.ndim == 1 or len(org) == 1:
        return np.ascontiguousarray(org.reshape(1, 3)), True
    if org.shape != (n, 3):
        raise ValueError(f"origins must be (3,) or ({n}, 3), got {org.shape}")
    return np.ascontiguousarray(org), False


@numba.njit(cache=True, nogil=True)
def _fill_rays(packet, valid, org, shared, dirs, start, far):  # pragma: no cover - compiled
    """Rays ``start .. start + 8`` of ``dirs`` into ``packet`` (``RTCRay8``); the rest of the packet invalid."""
    w = WIDTH
    n = dirs.shape[0]
    bits = packet.view(np.uint32)
    for j in range(w):
        i = start + j
        if i < n:
            o = 0 if shared else i
            valid[j] = -1
            packet[j], packet[w + j], packet[2 * w + j] = org[o, 0], org[o, 1], org[o, 2]
            packet[4 * w + j], packet[5 * w + j], packet[6 * w + j] = dirs[i, 0], dirs[i, 1], dirs[i, 2]
            packet[8 * w + j] = far[i] if far.shape[0] > 0 else NO_LIMIT
        else:
            valid[j] = 0
        packet[3 * w + j] = 0.0  # tnear
        packet[7 * w + j] = 0.0  # time
        bits[9 * w + j] = INVALID  # mask: every geometry
        bits[10 * w + j] = 0  # id
        bits[11 * w + j] = 0  # flags
        bits[17 * w + j] = INVALID  # primID
        bits[18 * w + j] = INVALID  # geomID


@numba.njit(cache=True, nogil=True)
def _intersect(fn, scene, org, shared, dirs, packet, valid, args, prim, t, u, v):  # pragma: no cover - compiled
    w = WIDTH
    n = dirs.shape[0]
    bits = packet.view(np.uint32)
    none = np.empty(0, np.float32)
    for start in range(0, n, w):
        _fill_rays(packet, valid, org, shared, dirs, start, none)
        fn(valid.ctypes.data, scene, packet.ctypes.data, args)
        for j in range(min(w, n - start)):
            i = start + j
            if bits[18 * w + j] == INVALID:
                prim[i], t[i], u[i], v[i] = -1, np.inf, 0.0, 0.0
            else:
                prim[i], t[i] = bits[17 * w + j], packet[8 * w + j]
                u[i], v[i] = packet[15 * w + j], packet[16 * w + j]


@numba.njit(cache=True, nogil=True)
def _occluded(fn, scene, org, shared, dirs, far, packet, valid, args, out):  # pragma: no cover - compiled
    w = WIDTH
    n = dirs.shape[0]
    for start in range(0, n, w):
        _fill_rays(packet, valid, org, shared, dirs, start, far)
        fn(valid.ctypes.data, scene, packet.ctypes.data, args)
        for j in range(min(w, n - start)):
            out[start + j] = packet[8 * w + j] < 0  # Embree 4 marks an occluded ray with tfar = -inf


__all__ = ["PacketScene", "load", "WIDTH"]
