"""The fit step, in the workers: one *chunk* of probes captured (:mod:`usd_shexp.usd.bake.capture`), then fitted together.

A chunk (:func:`run_chunk`, a :class:`usd_shexp.usd.bake.plan.Chunk`) is a
fixed list of probes (consecutive in prim path order, ``chunk_size`` at
most).  Its sequence:

1. per probe, :func:`usd_shexp.usd.bake.capture.capture_probe`: the capture
   written, and the environment the fit sees (the capture as stored);
2. one :meth:`usd_shexp.fitting.fit.Fitter.fit_many` over the chunk's captures.

The fit's result depends on the batch it is fitted in (BLAS blocking), so a
chunk's composition, not the worker or the ``--jobs`` count, fixes the
coefficients: local pools, ``--jobs 0`` and Dask workers give bit-identical
results.  A failed capture is left out of the batch and reported; the other
probes are still fitted.

Locally (``chunk.remote`` false) captures are written straight to their final
path.  On a farm the worker has no access to the output folder: it writes
each capture to a private temporary folder, reads it back for the fit and
returns the file's bytes, which the client writes.  An ``OSError`` while
writing a capture (disk full) is reported as the probe's ``io_error``, which
stops the bake with one message instead of failing every probe.

No pxr here: workers receive the pickled :class:`usd_shexp.capture.scene.Scene`
in :class:`WorkerSetup`.  State is cached per process (:func:`setup`), keyed
by the bake, so a Dask worker that runs many chunks of one bake builds its
Embree BVH and its fitter once.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time as _time
import warnings
from dataclasses import dataclass, field

from usd_shexp.capture.raycast import CaptureRenderer
from usd_shexp.fitting.fit import FitSettings, get_fitter
from usd_shexp.model.probe import ShExpProbe
from usd_shexp.usd.bake.capture import CaptureSettings, capture_probe, read_capture_bytes
from usd_shexp.usd.bake.plan import Chunk


@dataclass(frozen=True)
class WorkerSetup:
    """What every worker of one bake needs once.

    ``key``: identifies the bake (the per-process cache's key); ``scene``:
    the :class:`usd_shexp.capture.scene.Scene` when a task ray casts (else
    None); ``render_seed``: the renderer's; ``irradiance``: bounces -> the
    renderer's probe-independent lighting solve, computed once by the
    client; ``fit_settings``; ``capture``: how captures are made;
    ``fitter``: prebuilt tables, or None (:func:`usd_shexp.fitting.fit.get_fitter`
    builds them once per process).
    """

    key: str
    scene: object | None
    render_seed: int
    irradiance: dict
    fit_settings: FitSettings
    capture: CaptureSettings
    fitter: object | None = None


@dataclass
class ProbeFit:
    """One probe's outcome in a worker: the fitted ``probe`` when ``ok``, else the ``reason``.

    ``capture_s``: its capture's seconds; ``fit_s``: the chunk's fit time
    shared evenly; ``capture_data``: the capture file's bytes (farm workers
    only); ``capture_digest``: their sha256 hex; ``io_error``: a write failure
    that stops the bake (module doc).
    """

    path: str
    ok: bool = False
    reason: str | None = None
    probe: ShExpProbe | None = None
    capture_s: float = 0.0
    fit_s: float = 0.0
    capture_data: bytes | None = None
    capture_digest: str | None = None
    io_error: str | None = None


@dataclass
class ChunkResult:
    """A finished chunk: its ``index``, one :class:`ProbeFit` per task (in the chunk's order), its warnings."""

    index: int
    probes: list[ProbeFit]
    warnings: list[str] = field(default_factory=list)


class _State:
    """This process's renderer and fitter for the bake ``key`` (or the set-up ``error``)."""

    key: str | None = None
    capture: CaptureSettings | None = None
    renderer = None
    fitter = None
    error: str | None = None


_STATE = _State()


def setup(shared: WorkerSetup, renderer=None) -> None:
    """This process's renderer and fitter for the bake described by ``shared`` (cached by its ``key``).

    ``renderer``: the client's own (``--jobs 0``); else one is built from
    ``shared.scene``, with the client's irradiance solve.  Only the Embree
    BVH is rebuilt here: it cannot be pickled.  A failure is recorded and
    reported by every probe of every chunk instead of raised (an exception
    escaping a pool initialiser makes the pool respawn workers forever).
    """
    if _STATE.key == shared.key and (renderer is None or _STATE.renderer is renderer):
        return
    _STATE.key, _STATE.capture, _STATE.error, _STATE.renderer, _STATE.fitter = (
        shared.key, shared.capture, None, renderer, None)
    try:
        _STATE.fitter = shared.fitter or get_fitter(shared.fit_settings)
        if renderer is None and shared.scene is not None:
            renderer = CaptureRenderer(shared.scene, seed=shared.render_seed)
            for bounces, irradiance in shared.irradiance.items():
                renderer.set_irradiance(bounces, irradiance)
            _STATE.renderer = renderer
    except Exception as exc:
        _STATE.error = f"worker set-up failed: {type(exc).__name__}: {exc}"


def run_chunk(chunk: Chunk) -> ChunkResult:
    """Capture and fit one chunk (module doc); never raises for a probe's failure."""
    results = [ProbeFit(t.path) for t in chunk.tasks]
    out = ChunkResult(chunk.index, results)
    if _STATE.error:
        for r in results:
            r.reason = _STATE.error
        return out
    scratch = tempfile.mkdtemp(prefix="usd-shexp-chunk-") if chunk.remote else None
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            envs, fitted = _capture(chunk, results, scratch)
            t1 = _time.perf_counter()
            try:
                probes = _STATE.fitter.fit_many(envs, return_exceptions=True) if envs else []
            except Exception as exc:
                probes = [exc] * len(envs)
            fit_s = (_time.perf_counter() - t1) / max(len(envs), 1)
            del envs
        for i, probe in zip(fitted, probes):
            result = results[i]
            result.fit_s = fit_s
            if isinstance(probe, Exception):
                result.reason = f"{type(probe).__name__}: {probe}"
                result.capture_data = None
            else:
                result.ok, result.probe = True, probe
        out.warnings = [str(w.message) for w in caught]
    finally:
        if scratch:
            shutil.rmtree(scratch, ignore_errors=True)
    return out


def _capture(chunk: Chunk, results: list[ProbeFit], scratch: str | None) -> tuple[list, list[int]]:
    """Every task's capture (step 1): the environments to fit and the indices of their tasks."""
    envs, fitted = [], []
    for i, (task, result) in enumerate(zip(chunk.tasks, results)):
        t0 = _time.perf_counter()
        target = os.path.join(scratch, f"{i}.exr") if scratch else task.capture_out
        try:
            env, result.capture_digest = capture_probe(task, target, _STATE.renderer, _STATE.capture)
            envs.append(env)
            fitted.append(i)
            if scratch and task.mode != "written":
                result.capture_data = read_capture_bytes(target)
        except OSError as exc:  # disk full, read-only folder: the bake stops (module doc)
            where = exc.filename or task.capture_out
            result.reason = result.io_error = f"{exc.strerror or exc} ({where})" if exc.strerror else str(exc)
            break
        except Exception as exc:  # a failed probe never stops the others
            result.reason = f"{type(exc).__name__}: {exc}"
        result.capture_s = _time.perf_counter() - t0
    return envs, fitted


def run_chunk_with(shared: WorkerSetup, chunk: Chunk) -> ChunkResult:
    """Set up this process for ``shared`` (cached) and run ``chunk``: the Dask task."""
    setup(shared)
    return run_chunk(chunk)


__all__ = ["WorkerSetup", "ProbeFit", "ChunkResult", "setup", "run_chunk", "run_chunk_with"]
