"""Ray casting with Embree and the small sampling helpers the renderer and placement share.

:class:`Tracer` is one Embree scene over world triangles (float32 rays,
first-hit and occlusion queries).  The helpers are pure numpy: the
spherical-Fibonacci point set and the bilinear texture lookup of
UsdUVTexture (Hammersley points and tangent frames are in
:mod:`usd_shexp.model.sampling`).
"""

from __future__ import annotations

import numpy as np

#: primitive id of a ray that escapes
ESCAPE = -1


def fibonacci_sphere(n: int) -> np.ndarray:
    """``(n, 3)`` unit directions spread evenly over the sphere (spherical Fibonacci lattice).

    ``z_i = 1 - (2 i + 1) / n``, ``phi_i = 2 pi i / golden ratio``: equal-area
    bands in ``z``, a low-discrepancy spiral in ``phi`` (Keinert et al. 2015).
    """
    i = np.arange(n, dtype=np.float64)
    z = 1.0 - (2.0 * i + 1.0) / n
    phi = 2.0 * np.pi * i / ((1.0 + 5.0**0.5) / 2.0)
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], -1)


def normalize(v: np.ndarray) -> np.ndarray:
    """``v / |v|`` along the last axis (zero vectors stay zero)."""
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-300)


def _wrap(i: np.ndarray, n: int, mode: str) -> tuple[np.ndarray, np.ndarray]:
    """Texel indices and a 0/1 validity mask for UsdUVTexture wrap ``mode``."""
    if mode == "clamp":
        return np.clip(i, 0, n - 1), np.ones(i.shape, bool)
    if mode == "mirror":
        m = np.mod(i, 2 * n)
        return np.where(m < n, m, 2 * n - 1 - m), np.ones(i.shape, bool)
    if mode == "black":
        return np.clip(i, 0, n - 1), (i >= 0) & (i < n)
    return np.mod(i, n), np.ones(i.shape, bool)


def sample_texture(tex: np.ndarray, st: np.ndarray, wrap=("repeat", "repeat")) -> np.ndarray:
    """Bilinear lookup of ``(H, W, C)`` texture at ``st`` ``(N, 2)``; USD ``t = 0`` is the bottom row."""
    h, w = tex.shape[:2]
    x = st[:, 0] * w - 0.5
    y = (1.0 - st[:, 1]) * h - 0.5
    x0, y0 = np.floor(x).astype(np.int64), np.floor(y).astype(np.int64)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    out = 0.0
    for dx, wx in ((0, 1 - fx), (1, fx)):
        xi, mx = _wrap(x0 + dx, w, wrap[0])
        for dy, wy in ((0, 1 - fy), (1, fy)):
            yi, my = _wrap(y0 + dy, h, wrap[1])
            out = out + tex[yi, xi] * (wx * wy * (mx & my)[:, None])
    return out


class Tracer:
    """One Embree scene over world triangles ``vertices (V, 3)``, ``faces (F, 3)``; float32 rays.

    Traced in packets of 8 (:mod:`usd_shexp.capture.embree_packets`: rays from one
    origin coherently, others with the hits of embreex's single-ray
    ``run``) where embreex's bundled Embree library loads, else with
    embreex's ``run``; ``packets=False`` asks for the latter.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, packets: bool = True):
        self.empty = len(faces) == 0
        self.packets = self.scene = None
        if self.empty:
            return
        from usd_shexp.capture import (  # numba: imported when a scene is traced, not with the module
            embree_packets,
        )

        api = embree_packets.load() if packets else None
        if api is not None:
            self.packets = embree_packets.PacketScene(api, vertices, faces)
            return
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh

        self.scene = rtcore_scene.EmbreeScene()
        self._mesh = TriangleMesh(self.scene, vertices.astype(np.float32), faces.astype(np.int32))

    def intersect(self, origins, dirs):
        """``(prim (N,) int64, t (N,), u (N,), v (N,))`` float64; prim = -1 where the ray escapes."""
        prim, t, u, v = self.first_hits(origins, dirs)
        return prim.astype(np.int64), t, u.astype(np.float64), v.astype(np.float64)

    def first_hits(self, origins, dirs):
        """:meth:`intersect` as Embree returns it: ``prim (N,) int32``, ``t (N,) float64`` (inf: escaped), ``u, v`` float32.

        ``origins``: ``(3,)`` (or ``(1, 3)``) shared by every ray, or ``(N, 3)``."""
        n = len(dirs)
        if self.empty or n == 0:
            z = np.zeros(n, np.float32)
            return np.full(n, ESCAPE, np.int32), np.full(n, np.inf), z, z
        if self.packets is not None:
            prim, t, u, v = self.packets.first_hits(origins, dirs)
            return prim, t.astype(np.float64), u, v
        o = np.broadcast_to(np.asarray(origins, np.float32), dirs.shape)  # embreex reads strided arrays: no copy
        r = self.scene.run(o, np.ascontiguousarray(dirs, np.float32), output=1)
        prim = r["primID"]
        t = np.where(prim >= 0, r["tfar"], np.inf).astype(np.float64)
        return prim, t, r["u"], r["v"]

    def visible(self, origins, dirs, tmax=None) -> np.ndarray:
        """True where nothing is hit within ``tmax`` (default: infinity)."""
        n = len(dirs)
        if self.empty or n == 0:
            return np.ones(n, bool)
        if self.packets is not None:
            return ~self.packets.occluded(origins, dirs, tmax)
        o = np.ascontiguousarray(np.broadcast_to(origins, dirs.shape), np.float32)
        d = np.ascontiguousarray(dirs, np.float32)
        if tmax is None:
            occ = self.scene.run(o, d, query="OCCLUDED")
        else:
            dist = np.ascontiguousarray(np.broadcast_to(tmax, (n,)), np.float32)
            occ = self.scene.run(o, d, dists=dist, query="OCCLUDED")
        return occ < 0


__all__ = ["Tracer", "ESCAPE", "fibonacci_sphere", "normalize", "sample_texture"]
