"""Baking a stage: find probes, capture the environment at each, fit, write a probe layer.

:func:`bake_stage` is one sequence, each step a function of the module named for it::

    open/check (options, guard) -> plan (plan) -> capture and separate in this process
    (capture, separate) -> the chunks, captured and fitted in the workers (executors -> fit,
    capture) and journaled (journal) -> write (layer) -> report (report)

Records travel between the steps: :class:`usd_shexp.usd.bake.plan.ProbeTask`
and :class:`~usd_shexp.usd.bake.plan.Chunk` (planned), :class:`usd_shexp.usd.bake.fit.ChunkResult`
(fitted), :class:`usd_shexp.usd.bake.journal.Baked` (journaled, written),
:class:`usd_shexp.usd.bake.report.ProbeResult` (reported).

* Probes: :func:`usd_shexp.usd.probes.find_probes` (volumes placed with
  :mod:`usd_shexp.capture.placement`; their drops are counted by reason in
  ``report.volumes``); :func:`usd_shexp.usd.bake.plan.plan` gives each
  probe its capture mode and moves an authored ray-cast probe off
  geometry (the authored position is kept in the layer's record,
  ``customLayerData["usdShExp"]["moved"]``).
* Captures (``--capture``): ``file`` reads the probe's authored
  ``shexp:capture`` (lat-long or cube, in its colour-space metadata);
  ``raycast`` renders a cube of face ``capture_size`` with
  :class:`usd_shexp.capture.raycast.CaptureRenderer`; ``dome`` uses the stage's
  DomeLight(s) as a distant environment (one capture shared by all probes);
  ``auto`` is ``file`` where a capture is authored, else ``raycast`` when the
  stage has geometry, else ``dome``.
* Every capture is written as a half-float OpenEXR cube map under
  ``<output stem>_captures/`` next to the output layer (one file per prim path,
  mirroring it in folders; the folder's manifest names the layer), and the
  fit sees exactly the pixels that file holds; its sha256 goes into the
  probe's record.
* Chunks: the probes, sorted by prim path, are cut into consecutive chunks of
  ``chunk_size``; a chunk is captured and fitted by one worker in one batch
  (:mod:`usd_shexp.usd.bake.fit`).  A fit's bits depend on its batch, so
  the chunks (not ``--jobs`` or the scheduler) fix the result: local, pooled
  and Dask bakes are bit-identical, and refitting a chunk's written captures
  with ``Fitter.fit_many`` reproduces its coefficients bit for bit.  Memory
  is bounded by the chunks in flight, whatever the probe count.
* Where chunks run: :mod:`usd_shexp.usd.bake.executors` (this process,
  ``jobs`` spawned processes, or a Dask cluster).
* Seeds: every fit uses ``seed``; a probe's capture (ray-cast jitter) uses
  :func:`probe_seed` ``(seed, prim path)``, so a probe's result depends on
  neither the order nor the worker that baked it.
* Incremental rebakes and interruptions (:mod:`usd_shexp.usd.bake.journal`):
  every probe prim records its input fingerprint and its chunk's; finished
  chunks are journaled next to the output as they come back; with
  ``incremental`` a chunk whose members all match (in the previous layer or
  the journal) is re-used as is, and a probe that matches but sits in a
  changed chunk re-uses its capture and is only refitted.  So an incremental
  rebake writes the same bits as a full one.
* The output layer (:mod:`usd_shexp.usd.bake.layer`) sublayers the input by a
  relative path, copies its stage metadata, holds ``over``\\ s that apply
  ``ShExpLightProbeAPI`` and author the coefficients, plus ``def Xform``
  children for the generated probes of a volume, and records the settings
  in ``customLayerData["usdShExp"]``.  It is saved to a temporary file in
  the output folder and renamed over the output, only once every chunk is
  back.
* Faults (:mod:`usd_shexp.usd.bake.guard`): a lock on the output and its
  captures folder (a second bake of it, or of ``X.usdc`` beside ``X.usda``,
  fails naming the holder); a captures folder that belongs to another layer
  is refused; temporaries an interrupted bake left are removed; any I/O
  failure (disk full, a read-only folder) is one :class:`BakeIOError` (CLI
  exit 2) with the temporary files removed; usd-core's diagnostics are trapped and, like
  every warning, summarised by cause (:mod:`usd_shexp.usd.diagnostics`).
"""

from __future__ import annotations

import contextlib
import os
import time as _time
import warnings
from dataclasses import asdict, dataclass
from typing import Callable

from pxr import Tf, Usd

from usd_shexp.capture.raycast import CaptureRenderer
from usd_shexp.capture.scene import SceneInputError
from usd_shexp.envmap.environment import EnvironmentInputError
from usd_shexp.atomic_write import write_bytes
from usd_shexp.plugins import register_plugins
from usd_shexp.usd.bake.capture import CaptureSettings, capture_dome, check_capture_bytes, write_capture
from usd_shexp.usd.bake.executors import WorkerLost, executor
from usd_shexp.usd.bake.fit import ChunkResult, WorkerSetup
from usd_shexp.usd.bake.guard import (
    BakeInputError,
    BakeIOError,
    LockHeld,
    OutputLock,
    captures_dir,
    check_captures,
    check_output,
    claim_captures,
    io_message,
    remove_leftovers,
    remove_temporaries,
)
from usd_shexp.usd.bake.journal import Baked, Journal, fingerprint
from usd_shexp.usd.bake.layer import read_baked, write_layer
from usd_shexp.usd.bake.options import BakeOptions, check
from usd_shexp.usd.bake.plan import (  # noqa: F401  (probe_seed, capture_file: public here since the first release)
    Chunk,
    ProbeTask,
    capture_file,
    fingerprint_base,
    fingerprinted,
    make_chunks,
    plan,
    probe_seed,
    remote_chunk,
    reuse,
)
from usd_shexp.usd.bake.report import BakeReport, ProbeResult, layer_record
from usd_shexp.usd.bake.separate import records_of, separate_dome, separate_file_captures, separate_scene
from usd_shexp.usd.diagnostics import trap_usd
from usd_shexp.usd.probes import find_probes, has_volumes
from usd_shexp.usd.scene.dome import dome_environment
from usd_shexp.usd.scene.scene_reader import read_scene
from usd_shexp.usd.stage_files import check_outputs
from usd_shexp.usd.stage_io import open_stage


@dataclass
class _Bake:
    """One bake in progress: what it reads and writes, what it is asked, its report and progress."""

    stage: Usd.Stage
    stage_path: str
    output: str
    options: BakeOptions
    report: BakeReport
    progress: Callable[[ProbeResult, int, int], None] | None
    t_start: float
    total: int = 0
    done: int = 0

    @property
    def folder(self) -> str:
        return os.path.dirname(self.output)

    def add(self, result: ProbeResult) -> None:
        """Report one finished probe (and tell ``progress``)."""
        self.report.probes.append(result)
        self.done += 1
        if self.progress:
            self.progress(result, self.done, self.total)

    def lap(self, name: str, since: float) -> float:
        """``timings[name]`` = seconds since ``since``; returns now."""
        now = _time.perf_counter()
        self.report.timings[name] = now - since
        return now


@dataclass
class _Planned:
    """The plan step's outcome: the probes found (``sites``), the tasks, the dome probes, the scene."""

    sites: list
    tasks: list[ProbeTask]
    dome_sites: list
    dome_env: object | None
    scene: object | None
    renderer: CaptureRenderer | None


# -- the bake ----------------------------------------------------------------------------
def bake_stage(
    stage_path: str,
    output_path: str,
    options: BakeOptions | None = None,
    progress: Callable[[ProbeResult, int, int], None] | None = None,
    overwrite_stage_files: bool = False,
) -> BakeReport:
    """Bake every probe of ``stage_path`` into a new layer ``output_path``.

    ``progress(result, done, total)`` is called after each probe (as its
    chunk comes back).  Raises :class:`BakeInputError` when the bake cannot
    start (the stage does not open, it has no probes, the output cannot be
    written, would replace a file the stage uses (unless
    ``overwrite_stage_files``) or another bake holds its lock, the scheduler cannot be
    reached) and :class:`BakeIOError` when reading or writing fails midway
    (temporary files removed).  Failed probes are listed in the report
    (``exit_code`` 1); the others are still written, unless
    ``options.strict``, which stops at the first failure and writes no
    layer.  A lost worker stops the bake without a layer (``interrupted``);
    Ctrl-C raises KeyboardInterrupt; either way the finished chunks are
    journaled for ``incremental``.
    """
    register_plugins()
    options = options or BakeOptions()
    check(options)
    t_start = _time.perf_counter()
    opening: list[str] = []
    with trap_usd(opening):
        stage = open_stage(stage_path, BakeInputError)
    output = check_output(output_path, stage)
    captures = captures_dir(output)
    check_outputs(stage, [OutputLock(output).path], [captures, Journal(output).folder],  # stage_files
                  overwrite=overwrite_stage_files, error=BakeInputError, new_layers=[output])
    report = BakeReport(os.path.abspath(stage_path), None, captures, options)
    report.warnings += opening
    lock = OutputLock(output)
    try:
        lock.acquire()
    except LockHeld as exc:
        raise BakeInputError(str(exc)) from None
    usd_messages = []
    try:
        check_captures(output)
        left = remove_leftovers(output, Journal(output).folder)
        if left:
            report.warnings.append(f"removed {len(left)} temporary file(s) an interrupted bake of {output_path} left "
                                   f"(e.g. {left[0]})")
        with trap_usd(usd_messages):
            _bake(_Bake(stage, stage_path, output, options, report, progress, t_start))
        return report
    except OSError as exc:
        remove_temporaries(report.captures_dir, Journal(output).folder)
        raise BakeIOError(f"{output_path}: the bake stopped: {io_message(exc)}; nothing was written "
                          "(finished chunks are journaled: rerun with --incremental)") from None
    finally:
        report.warnings[:0] = usd_messages
        lock.release()


def _bake(job: _Bake) -> None:
    """The sequence (module doc), once the stage is open and the output checked and locked."""
    report = job.report
    planned = _plan(job)
    if report.failed and job.options.strict:
        report.aborted = True
        return
    t_plan = _time.perf_counter()
    chunks = _chunks(job, planned)
    pending = _earlier_bake(job, chunks) if job.options.incremental else _fresh(job, chunks)
    separated, pending = separate_file_captures(chunks, pending, job.options.separate_lights,
                                                job.options.capture_size, write_capture)
    report.separated.update(separated)
    t_bake = job.lap("plan_s", t_plan)
    if pending:
        _run_chunks(job, planned, pending)
    job.lap("bake_s", t_bake)
    report.timings["capture_cpu_s"] = sum(p.capture_s for p in report.probes)
    report.timings["fit_cpu_s"] = sum(p.fit_s for p in report.probes)
    order = {s.path: i for i, s in enumerate(planned.sites)}
    report.probes.sort(key=lambda p: order.get(p.path, -1))
    if not report.aborted and report.baked:
        _write(job, planned.sites)
    job.lap("total_s", job.t_start)


# -- plan ------------------------------------------------------------------------------------
def _plan(job: _Bake) -> _Planned:
    """The scene (its separated lights recorded), the probes, and how each is captured (:func:`plan`)."""
    options, report = job.options, job.report
    when = Usd.TimeCode.Default() if options.time is None else Usd.TimeCode(options.time)
    with warnings.catch_warnings(record=True) as caught, _input_errors(job.stage_path):
        warnings.simplefilter("always")
        need_scene = options.capture in ("auto", "raycast") or has_volumes(job.stage)
        scene = read_scene(job.stage, when) if need_scene else None
        if scene is not None:  # --separate-lights: what probes do not see directly
            report.separated.update(records_of(separate_scene(scene, options.separate_lights)))
        renderer = None
        if scene is not None and scene.triangle_count > 0:
            renderer = CaptureRenderer(scene, seed=options.seed)
        report.scene_hash = scene.content_hash() if scene is not None else None
        t_scene = job.lap("scene_s", job.t_start)
        sites, discovery_failures = find_probes(job.stage, when, renderer, report.volumes)
        if not sites and not discovery_failures:
            raise BakeInputError(f"{job.stage_path}: no probes found: " + (_volumes_left_nothing(report.volumes) or (
                "apply ShExpLightProbeAPI to an Xformable prim or ShExpProbeVolumeAPI to a boundable prim")))
        dome_env = dome_environment(job.stage, when) if options.capture in ("auto", "dome") else None
        tasks, dome_sites, plan_failed = plan(sites, options.capture, scene, dome_env, renderer,
                                              report.captures_dir, options.seed)
    report.warnings += [str(w.message) for w in caught]
    report.probes += [ProbeResult(f.path, reason=f.reason) for f in discovery_failures] + plan_failed
    job.lap("discover_s", t_scene)
    job.total = len(sites) + len(discovery_failures)
    job.done = len(report.probes)
    return _Planned(sites, tasks, dome_sites, dome_env, scene, renderer)


@contextlib.contextmanager
def _input_errors(stage_path: str):
    """Scene and dome input errors (missing texture, bad geometry) stop the bake with exit 2."""
    try:
        yield
    except (SceneInputError, EnvironmentInputError) as exc:
        raise BakeInputError(f"{stage_path}: {exc}") from None


def _volumes_left_nothing(volumes: dict) -> str:
    """Why the probe volumes gave no probe (every grid point dropped, by reason), or "" without volumes."""
    return "; ".join(
        f"probe volume {path}: none of its {r['grid']} grid points is usable ("
        + ", ".join(f"{why}: {n}" for why, n in sorted(r["dropped"].items())) + "; check its bounds, "
        "shexp:volume:spacing and shexp:volume:clearance against the scene's units)" for path, r in volumes.items())


def _chunks(job: _Bake, planned: _Planned) -> list[Chunk]:
    """The tasks fingerprinted and chunked; the dome's capture (its peak separated) written, in a chunk of its own."""
    claim_captures(job.output)  # the captures folder is this layer's (guard)
    base = fingerprint_base(job.options)
    chunks = make_chunks(fingerprinted(planned.tasks, base, job.report.scene_hash), job.options.chunk_size)
    if planned.dome_sites:  # one shared capture, fitted alone
        dome_env, separated = separate_dome(planned.dome_env, job.options.separate_lights)
        job.report.separated.update(separated)
        chunks.append(capture_dome(dome_env, planned.dome_sites, base, job.report.captures_dir,
                                   job.options.capture_size, len(chunks)))
    job.report.chunks = len(chunks)
    return chunks


def _earlier_bake(job: _Bake, chunks: list[Chunk]) -> list[Chunk]:
    """``--incremental``: report what an earlier bake (layer or journal) still holds; the chunks left to run."""
    previous = read_baked(job.output)
    previous.update(Journal(job.output).load())
    pending = []
    for chunk in chunks:
        left = chunk if chunk.dome else reuse(chunk, previous, job.folder)
        if left is not None:
            pending.append(left)
            continue
        for t in chunk.tasks:
            b = previous[t.path]
            job.add(ProbeResult(t.path, t.planned_mode, t.generated, True, None, b.capture,
                                fit_error=b.probe.fit_error, probe=b.probe, reused="coefficients",
                                fingerprint=b.fingerprint, chunk=b.chunk, moved_from=t.moved_from,
                                position=tuple(t.position) if t.position is not None else None,
                                capture_digest=b.capture_digest))
    return pending  # the earlier bake's records: those re-used live on in the report, the rest go now


def _fresh(job: _Bake, chunks: list[Chunk]) -> list[Chunk]:
    """A full bake runs every chunk; a journal of an interrupted one is kept (``--incremental`` can still use it)."""
    journal = Journal(job.output)
    left = journal.chunk_count()
    if left:
        job.report.warnings.append(
            f"{journal.folder}: {left} finished chunk(s) of an interrupted bake are journaled; this bake starts "
            "over (rerun with --incremental to re-use them)")
    return chunks


# -- capture and fit: the chunks in the workers ------------------------------------------
def _worker_setup(options: BakeOptions, planned: _Planned, pending: list[Chunk]) -> WorkerSetup:
    """What every worker needs once: the scene and its lighting solve (when ray casting), fit settings."""
    raycast = any(t.mode == "raycast" for c in pending for t in c.tasks)
    capture = CaptureSettings(options.capture_size, options.bounces, options.supersample)
    renderer = planned.renderer
    irradiance = {options.bounces: renderer.irradiance(options.bounces)} if raycast and renderer else {}
    key = fingerprint({"scene": planned.scene.content_hash() if raycast else None, "seed": options.seed,
                       "capture": asdict(capture), "fit": asdict(options.fit_settings())})
    return WorkerSetup(key, planned.scene if raycast else None, options.seed, irradiance, options.fit_settings(),
                       capture)


def _run_chunks(job: _Bake, planned: _Planned, pending: list[Chunk]) -> None:
    """Run the pending chunks; journal each as it comes back; report its probes."""
    report, options = job.report, job.options
    t0 = _time.perf_counter()
    shared = _worker_setup(options, planned, pending)
    job.lap("shared_s", t0)
    by_index = {c.index: c for c in pending}
    journal = Journal(job.output)
    with executor(options, shared, planned.renderer, len(pending)) as chunks_run:
        jobs = map(remote_chunk, pending) if chunks_run.remote else pending
        try:
            for done in chunks_run.run(jobs):
                chunk = by_index[done.index]
                results = _finished(chunk, done, planned.dome_sites)
                report.chunks_run += 1
                if not chunk.dome:
                    journal.write(chunk.index, chunk.fingerprint, [
                        Baked(p.path, p.fingerprint, p.chunk, p.probe, p.capture, capture_digest=p.capture_digest)
                        for p in results if p.ok
                    ])
                report.warnings += done.warnings
                for result in results:
                    job.add(result)
                if options.strict and any(not p.ok for p in results):
                    chunks_run.cancel()
                    report.aborted = True
                    break
        except WorkerLost as exc:
            report.aborted = True
            report.interrupted = f"{exc}; {report.chunks_run} finished chunks are journaled: rerun with --incremental"
            report.warnings.append(report.interrupted)


def _finished(chunk: Chunk, done: ChunkResult, dome_sites: list) -> list[ProbeResult]:
    """A chunk back from a worker: a farm's captures written, its probes as ProbeResults (the dome chunk's fit
    goes to every dome probe).  An I/O failure in the worker stops the bake (``OSError``)."""
    failed_io = next((r.io_error for r in done.probes if r.io_error), None)
    if failed_io:
        raise OSError(failed_io)
    results = []
    for task, fit in zip(chunk.tasks, done.probes):
        if fit.ok and fit.capture_data is not None:
            os.makedirs(os.path.dirname(task.capture_out), exist_ok=True)
            write_bytes(task.capture_out, check_capture_bytes(fit.capture_data, task.capture_out))
        targets = [(s.path, s.generated) for s in dome_sites] if chunk.dome else [(task.path, task.generated)]
        results += [
            ProbeResult(path, task.planned_mode, generated, fit.ok, fit.reason, task.capture_rel if fit.ok else None,
                        fit.capture_s, fit.fit_s, fit.probe.fit_error if fit.probe is not None else None, fit.probe,
                        task.reused, task.fingerprint, chunk.fingerprint, task.moved_from,
                        tuple(task.position) if task.position is not None else None,
                        fit.capture_digest if fit.ok else None)
            for path, generated in targets
        ]
    return results


# -- write ---------------------------------------------------------------------------------
def _write(job: _Bake, sites: list) -> None:
    """The layer of every baked probe, its record (:func:`layer_record`); the journal is no longer needed."""
    t_write = _time.perf_counter()
    report = job.report
    by_path = {s.path: s for s in sites}
    probes = []
    for r in report.baked:
        r.probe.extra["capture"] = r.capture
        site = by_path[r.path]
        probes.append(Baked(r.path, r.fingerprint or "", r.chunk or "", r.probe, r.capture,
                            site.local_position if site.generated else None, r.capture_digest))
    try:
        write_layer(job.stage_path, job.output, layer_record(report), probes)
    except Tf.ErrorException as exc:
        raise OSError(f"USD could not save the layer: {str(exc).strip().splitlines()[-1]}") from None
    Journal(job.output).clear()
    report.output = job.output
    job.lap("write_s", t_write)


__all__ = ["bake_stage", "probe_seed", "capture_file", "BakeInputError", "BakeIOError"]
