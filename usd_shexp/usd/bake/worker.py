"""The worker side of a bake: one *chunk* of probes, captured then fitted together.

A chunk (:func:`run_chunk`) is a fixed list of probes (consecutive in prim
path order, ``chunk_size`` at most; see :mod:`usd_shexp.usd.bake`).  Its task:

1. per probe, the capture: ``raycast`` (this worker's
   :class:`usd_shexp.capture.raycast.CaptureRenderer`), ``file`` (the authored image
   resampled to a cube) or ``written`` (an existing capture re-used by an
   incremental rebake); written as a half-float OpenEXR cube map, and the
   fit sees the capture exactly as it is stored: the pixels rounded to half
   floats as the file holds them (:func:`stored`, bit for bit what reading
   the file back gives, without the read), or the file itself for a
   re-used capture;
2. one :meth:`usd_shexp.fitting.fit.Fitter.fit_many` over the chunk's captures.

The fit's result depends on the batch it is fitted in (BLAS blocking), so a
chunk's composition, not the worker or the ``--jobs`` count, fixes the
coefficients: local pools, ``--jobs 0`` and Dask workers give bit-identical
results.  A failed capture is left out of the batch and reported; the other
probes are still fitted.

Locally (``remote=False``) captures are written straight to their final
path.  On a farm (``remote=True``) the worker has no access to the output
folder: it writes each capture to a private temporary folder, reads it back
for the fit and returns the file's bytes, which the client writes.

A worker whose parent dies (the bake killed with SIGKILL, or by the
kernel for memory) exits too (:func:`exit_with_parent`: ``PR_SET_PDEATHSIG``
on Linux, and a thread that watches ``os.getppid()`` everywhere).  An
``OSError`` while writing a capture (disk full) is reported as the chunk's
``io_error``, which stops the bake with one message instead of failing
every probe.

No pxr here: workers receive the pickled :class:`usd_shexp.capture.scene.Scene`.
State is cached per process (:func:`setup`), keyed by the bake, so a Dask
worker that runs many chunks of one bake builds its Embree BVH and its
fitter once.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import tempfile
import threading
import time as _time
import warnings

import numpy as np

from usd_shexp.envmap.environment import Environment
from usd_shexp.fitting.fit import get_fitter
from usd_shexp.capture.raycast import CaptureRenderer

#: Per-process state: the bake key, renderer, fitter, capture arguments, set-up error.
_WORKER: dict = {}


def exit_with_parent(poll_s: float = 1.0) -> None:
    """End this process when its parent dies (module doc).  Call once, in a spawned worker."""
    parent = os.getppid()
    if sys.platform.startswith("linux"):
        try:
            import ctypes

            libc = ctypes.CDLL(None, use_errno=True)
            libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # PR_SET_PDEATHSIG = 1
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died before the signal was armed
        os._exit(1)

    def watch():
        while True:
            _time.sleep(poll_s)
            if os.getppid() != parent:
                os._exit(1)

    threading.Thread(target=watch, name="usd-shexp-parent-watch", daemon=True).start()


def setup(shared: dict, renderer=None, ignore_sigint: bool = False) -> None:
    """This process's renderer and fitter for the bake described by ``shared``.

    ``shared``: ``key`` (identifies the bake), ``scene`` (or None),
    ``render_seed``, ``irradiance`` (bounces -> the renderer's
    probe-independent lighting solve, computed once by the client),
    ``fit_settings``, optionally ``fitter`` (prebuilt tables; else
    :func:`usd_shexp.fitting.fit.get_fitter` builds them once per process) and
    ``capture_args``.  Only the Embree BVH is rebuilt here: it cannot be
    pickled.  A failure is recorded and reported by every probe of every
    chunk instead of raised (an exception escaping a pool initialiser makes
    the pool respawn workers forever).
    """
    if ignore_sigint:  # a pool worker: Ctrl-C is the client's to handle (it cancels the pool)
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        if not _WORKER.get("watched"):
            exit_with_parent()
            _WORKER["watched"] = True
        import OpenImageIO as oiio

        # one thread per worker, as for BLAS: the pool already fills the cores, and OpenEXR's
        # compression threads cost a worker ~20 % more CPU per capture (same bytes either way)
        oiio.attribute("threads", 1)
        oiio.attribute("exr_threads", 1)
    if _WORKER.get("key") == shared["key"] and (renderer is None or _WORKER.get("renderer") is renderer):
        return
    watched = _WORKER.get("watched", False)
    _WORKER.clear()
    _WORKER.update(watched=watched, key=shared["key"], capture_args=shared["capture_args"], error=None, renderer=renderer, fitter=None)
    try:
        _WORKER["fitter"] = shared.get("fitter") or get_fitter(shared["fit_settings"])
        if renderer is None and shared["scene"] is not None:
            renderer = CaptureRenderer(shared["scene"], seed=shared["render_seed"])
            for bounces, irradiance in shared["irradiance"].items():
                renderer.set_irradiance(bounces, irradiance)
            _WORKER["renderer"] = renderer
    except Exception as exc:
        _WORKER["error"] = f"worker set-up failed: {type(exc).__name__}: {exc}"


def _capture(task: dict, target: str) -> Environment:
    """Write ``task``'s capture to ``target`` (a half-float EXR cube map); the environment the fit sees."""
    args = _WORKER["capture_args"]
    mode = task["mode"]
    if mode == "raycast":
        faces = _WORKER["renderer"].capture(
            np.asarray(task["position"]), args["face_size"], args["bounces"], args["supersample"], task["seed"]
        )
        env = Environment.from_cube(faces)
    elif mode == "file":
        env = Environment.load(task["source"], color_space=task["color_space"]).to_cube(args["face_size"])
    elif mode == "written":
        if task.get("capture_data") is not None:
            with open(target, "wb") as fh:
                fh.write(task["capture_data"])
        return Environment.load(target)
    else:
        raise ValueError(f"unknown capture mode {mode!r}")
    write_capture(env, target)
    return stored(env, target)


def write_capture(env: Environment, path: str) -> None:
    """Half-float OpenEXR cube map, atomically (Environment.save renames a temp file)."""
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    env.save(path, dtype="half")


#: The first four bytes of every OpenEXR file.
EXR_MAGIC = b"\x76\x2f\x31\x01"


def check_capture_bytes(data: bytes, what: str) -> bytes:
    """``data`` if it looks like a whole OpenEXR file, else :class:`OSError` naming ``what``."""
    if len(data) < 8 or data[:4] != EXR_MAGIC:
        raise OSError(f"{what}: the capture is not an OpenEXR file ({len(data)} bytes, starting {data[:8]!r})")
    return data


def read_capture_bytes(path: str) -> bytes:
    """The bytes of the capture file ``path`` (a farm worker sends them back), checked whole."""
    with open(path, "rb") as fh:
        data = fh.read()
    size = os.path.getsize(path)
    if len(data) != size:
        raise OSError(f"{path}: read {len(data)} of the capture's {size} bytes")
    return check_capture_bytes(data, path)


def stored(env: Environment, path: str) -> Environment:
    """``Environment.load(path)`` of the half-float cube :func:`write_capture` wrote from ``env``, without the read.

    float32 -> float16 -> float32 in numpy rounds to nearest even, with
    half's subnormals and overflow to infinity, as OpenEXR's (Imath) float
    to half conversion does, so the pixels are bit for bit those of the
    file.  A cube whose half values ``load`` would reject or change (an
    overflow to infinity, a negative pixel) is read from the file, so the
    error or warning is the file's.
    """
    with np.errstate(over="ignore"):
        data = env.data.astype(np.float16).astype(np.float32)
    if not np.isfinite(data).all() or (data < 0).any():
        return Environment.load(path)
    return Environment(data, env.layout, path)


def run_chunk(chunk: dict) -> dict:
    """Capture and fit one chunk; never raises for a probe's failure.

    ``chunk``: ``index``, ``probes`` (task dicts: ``path``, ``mode``,
    ``position``, ``seed``, ``source``, ``color_space``, ``capture_out``,
    ``capture_data``), ``remote``.  Returns ``{"index", "probes": [...],
    "warnings": [...]}`` where each probe is ``{"path", "ok", "reason",
    "probe" (ShExpProbe), "capture_s", "fit_s", "capture_data" (remote
    only)}``; ``fit_s`` is the chunk's fit time shared evenly.
    """
    remote = chunk.get("remote", False)
    results = [{"path": t["path"], "ok": False, "reason": None, "probe": None, "capture_s": 0.0, "fit_s": 0.0}
               for t in chunk["probes"]]
    out = {"index": chunk["index"], "probes": results, "warnings": []}
    if _WORKER.get("error"):
        for r in results:
            r["reason"] = _WORKER["error"]
        return out
    scratch = tempfile.mkdtemp(prefix="usd-shexp-chunk-") if remote else None
    try:
        envs, fitted = [], []
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            for i, (task, result) in enumerate(zip(chunk["probes"], results)):
                t0 = _time.perf_counter()
                target = os.path.join(scratch, f"{i}.exr") if remote else task["capture_out"]
                try:
                    envs.append(_capture(task, target))
                    fitted.append(i)
                    if remote and task["mode"] != "written":
                        result["capture_data"] = read_capture_bytes(target)
                except OSError as exc:  # disk full, read-only folder: the bake stops (module doc)
                    result["reason"] = result["io_error"] = str(exc)
                    break
                except Exception as exc:  # a failed probe never stops the others
                    result["reason"] = f"{type(exc).__name__}: {exc}"
                result["capture_s"] = _time.perf_counter() - t0
            t1 = _time.perf_counter()
            try:
                probes = _WORKER["fitter"].fit_many(envs, return_exceptions=True) if envs else []
            except Exception as exc:
                probes = [exc] * len(envs)
            fit_s = (_time.perf_counter() - t1) / max(len(envs), 1)
            del envs
        for i, probe in zip(fitted, probes):
            result = results[i]
            result["fit_s"] = fit_s
            if isinstance(probe, Exception):
                result["reason"] = f"{type(probe).__name__}: {probe}"
                result.pop("capture_data", None)
            else:
                result.update(ok=True, probe=probe)
        out["warnings"] = [str(w.message) for w in caught]
    finally:
        if scratch:
            shutil.rmtree(scratch, ignore_errors=True)
    return out


def run_chunk_with(shared: dict, chunk: dict) -> dict:
    """Set up this process for ``shared`` (cached) and run ``chunk``: the Dask task."""
    setup(shared)
    return run_chunk(chunk)


__all__ = ["setup", "run_chunk", "check_capture_bytes", "read_capture_bytes", "run_chunk_with", "write_capture", "stored", "exit_with_parent"]
