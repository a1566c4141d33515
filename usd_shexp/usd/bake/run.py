"""Baking a stage: find probes, capture the environment at each, fit, write a probe layer.

Data flows one way (``bake_stage``)::

    stage --find_probes--> sites --chunks--> [capture -> EXR -> fit_many] --> journal --> layer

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
  mirroring it in folders), and the fit reads that very file back.
* Chunks: the probes, sorted by prim path, are cut into consecutive chunks of
  ``chunk_size``; a chunk is captured and fitted by one worker in one batch
  (:mod:`usd_shexp.usd.bake.worker`).  A fit's bits depend on its batch, so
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
* Faults (:mod:`usd_shexp.usd.bake.guard`): a lock on the output (a second
  bake of it fails naming the holder); any I/O failure (disk full, a
  read-only folder) is one :class:`BakeIOError` (CLI exit 2) with the
  temporary files removed; usd-core's diagnostics are trapped and, like
  every warning, summarised by cause (:mod:`usd_shexp.usd.diagnostics`).
"""

from __future__ import annotations

import contextlib
import os
import time as _time
import warnings
from dataclasses import asdict
from typing import Callable

from pxr import Tf, Usd

from usd_shexp.atomic_write import write_bytes
from usd_shexp.envmap.environment import EnvironmentInputError
from usd_shexp.plugins import register_plugins
from usd_shexp.capture.raycast import CaptureRenderer
from usd_shexp.capture.scene import SceneInputError
from usd_shexp.usd.bake import executors as bake_executors
from usd_shexp.usd.bake.guard import LockHeld, OutputLock, remove_temporaries
from usd_shexp.usd.bake.journal import Baked, Journal, chunk_fingerprint, file_digest, fingerprint
from usd_shexp.usd.bake.layer import read_baked, write_layer
from usd_shexp.usd.bake.plan import (  # noqa: F401  (public here since the first release)
    capture_file,
    probe_seed,
)
from usd_shexp.usd.bake.plan import fingerprint_base, make_chunks, plan, remote_chunk, reuse, task_fingerprint
from usd_shexp.usd.bake.report import (  # noqa: F401
    CAPTURE_MODES,
    RUN_OPTIONS,
    BakeOptions,
    BakeReport,
    ProbeResult,
    layer_record,
)
from usd_shexp.usd.bake.separate import (
    SEPARATE_MODES,
    records_of,
    separate_environment,
    separate_file_captures,
    separate_scene,
)
from usd_shexp.usd.bake.worker import check_capture_bytes, write_capture
from usd_shexp.usd.diagnostics import trap_usd
from usd_shexp.usd.scene.dome import dome_environment
from usd_shexp.usd.probes import find_probes, has_volumes
from usd_shexp.usd.scene.scene_reader import read_scene
from usd_shexp.usd.stage_files import check_outputs
from usd_shexp.usd.stage_io import open_stage
from usd_shexp.usd.sublayer import relative

LAYER_EXTENSIONS = (".usda", ".usdc", ".usd")
#: Name of the shared dome capture in the captures folder ('-' never occurs in a prim name).
DOME_CAPTURE = "dome-environment.exr"


class BakeInputError(Exception):
    """The bake cannot start: unreadable stage, no probes, unwritable output (CLI exit 2)."""


class BakeIOError(BakeInputError):
    """Reading or writing failed mid-bake (disk full, read-only folder): one line, exit 2, temporaries removed."""


# -- main side (pxr) -----------------------------------------------------------------
def _check_output(output_path: str, stage) -> str:
    output = os.path.abspath(output_path)
    if os.path.splitext(output)[1].lower() not in LAYER_EXTENSIONS:
        raise BakeInputError(f"{output_path}: the output layer must end in {', '.join(LAYER_EXTENSIONS)}")
    used = {os.path.realpath(layer.realPath) for layer in stage.GetUsedLayers() if layer.realPath}
    if os.path.realpath(output) in used:
        raise BakeInputError(f"{output_path}: is a layer of the input stage; source layers are never modified")
    folder = os.path.dirname(output)
    try:
        os.makedirs(folder, exist_ok=True)
        probe_file = os.path.join(folder, f".usd-shexp-write-test.{os.getpid()}")
        with open(probe_file, "w"):
            pass
        os.unlink(probe_file)
    except OSError as exc:
        raise BakeInputError(f"{output_path}: cannot write the output layer there ({exc.strerror or exc})") from None
    if os.path.isdir(output):
        raise BakeInputError(f"{output_path}: is a directory")
    return output


def _open_stage(stage_path: str, sink: list):
    with trap_usd(sink):
        return open_stage(stage_path, BakeInputError)


@contextlib.contextmanager
def _input_errors(stage_path: str):
    """Scene and dome input errors (missing texture, bad geometry) stop the bake with exit 2."""
    try:
        yield
    except (SceneInputError, EnvironmentInputError) as exc:
        raise BakeInputError(f"{stage_path}: {exc}") from None


def _write_bytes(path: str, data: bytes) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    write_bytes(path, data)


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
    if options.capture not in CAPTURE_MODES:
        raise BakeInputError(f"--capture must be one of {', '.join(CAPTURE_MODES)}, got {options.capture!r}")
    try:
        fit_settings = options.fit_settings()
    except ValueError as exc:  # an unknown preset
        raise BakeInputError(str(exc)) from None
    lo, hi = fit_settings.alpha_range
    if not (0.0 < lo < hi <= 1.0):
        raise BakeInputError(f"--alpha-range must satisfy 0 < lo < hi <= 1, got {lo} {hi}")
    if options.chunk_size < 1:
        raise BakeInputError(f"--chunk-size must be >= 1, got {options.chunk_size}")
    if options.separate_lights not in SEPARATE_MODES:
        raise BakeInputError(f"--separate-lights must be one of {', '.join(SEPARATE_MODES)}, "
                             f"got {options.separate_lights!r}")
    t_start = _time.perf_counter()
    opening: list[str] = []
    stage = _open_stage(stage_path, opening)
    output = _check_output(output_path, stage)
    captures_dir = os.path.splitext(output)[0] + "_captures"
    check_outputs(stage, [OutputLock(output).path], [captures_dir, Journal(output).folder],  # stage_files
                  overwrite=overwrite_stage_files, error=BakeInputError, new_layers=[output])
    report = BakeReport(os.path.abspath(stage_path), None, captures_dir, options)
    report.warnings += opening
    lock = OutputLock(output)
    try:
        lock.acquire()
    except LockHeld as exc:
        raise BakeInputError(str(exc)) from None
    usd_messages = []
    try:
        with trap_usd(usd_messages):
            _bake(stage, stage_path, output, report, options, progress, t_start)
        return report
    except OSError as exc:
        remove_temporaries(captures_dir, Journal(output).folder)
        raise BakeIOError(f"{output_path}: the bake stopped: {_io_message(exc)}; nothing was written "
                          "(finished chunks are journaled: rerun with --incremental)") from None
    finally:
        report.warnings[:0] = usd_messages
        lock.release()


def _io_message(exc: OSError) -> str:
    """One line for an I/O failure: what failed on which file."""
    where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
    return f"{exc.strerror or exc}{where}"


def _bake(stage, stage_path, output, report, options, progress, t_start) -> BakeReport:
    folder = os.path.dirname(output)
    captures_dir = report.captures_dir
    when = Usd.TimeCode.Default() if options.time is None else Usd.TimeCode(options.time)
    with warnings.catch_warnings(record=True) as caught, _input_errors(stage_path):
        warnings.simplefilter("always")
        need_scene = options.capture in ("auto", "raycast") or has_volumes(stage)
        scene = read_scene(stage, when) if need_scene else None
        if scene is not None:  # --separate-lights: what probes do not see directly (bake_separation)
            report.separated.update(records_of(separate_scene(scene, options.separate_lights)))
        renderer = None
        if scene is not None and scene.triangle_count > 0:
            renderer = CaptureRenderer(scene, seed=options.seed)
        report.scene_hash = scene.content_hash() if scene is not None else None
        report.timings["scene_s"] = _time.perf_counter() - t_start
        sites, discovery_failures = find_probes(stage, when, renderer, report.volumes)
        if not sites and not discovery_failures:
            raise BakeInputError(f"{stage_path}: no probes found: " + (_volumes_left_nothing(report.volumes) or (
                "apply ShExpLightProbeAPI to an Xformable prim or ShExpProbeVolumeAPI to a boundable prim")))
        dome_env = dome_environment(stage, when) if options.capture in ("auto", "dome") else None
        tasks, dome_sites, plan_failed = plan(
            sites, options.capture, scene, dome_env, renderer, captures_dir, options.seed
        )
    report.warnings += [str(w.message) for w in caught]
    report.probes += [ProbeResult(f.path, reason=f.reason) for f in discovery_failures] + plan_failed
    report.timings["discover_s"] = _time.perf_counter() - t_start - report.timings["scene_s"]
    total = len(sites) + len(discovery_failures)
    if report.failed and options.strict:
        report.aborted = True
        return report

    # Fingerprints, chunks, and what an earlier bake of this output still holds.
    t_plan = _time.perf_counter()
    base = fingerprint_base(options)
    for t in tasks:
        t["fingerprint"] = task_fingerprint(t, base, report.scene_hash)
        t["capture_rel"] = relative(t["capture_out"], folder)
        t["planned_mode"] = t["mode"]
    chunks = make_chunks(tasks, options.chunk_size)
    if dome_sites:  # one shared capture, fitted alone
        dome_out = os.path.join(captures_dir, DOME_CAPTURE)
        dome_env, dome_light = separate_environment(dome_env, options.separate_lights, dome_env.source)
        if dome_light is not None:
            report.separated.update(records_of([dome_light]))
        write_capture(dome_env.to_cube(options.capture_size), dome_out)
        fp = fingerprint({**base, "mode": "dome", "dome": file_digest(dome_out)})
        chunks.append({"index": len(chunks), "fingerprint": chunk_fingerprint([fp]), "dome": True, "probes": [
            {"path": dome_sites[0].path, "mode": "written", "planned_mode": "dome", "capture_out": dome_out,
             "capture_rel": relative(dome_out, folder), "fingerprint": fp, "generated": dome_sites[0].generated}
        ]})
    report.chunks = len(chunks)
    journal = Journal(output)
    done = len(report.probes)
    if options.incremental:
        previous = read_baked(output)
        previous.update(journal.load())
        pending = []
        for chunk in chunks:
            if chunk.get("dome") or not reuse(chunk, previous, folder):
                pending.append(chunk)
                continue
            for t in chunk["probes"]:
                b = previous[t["path"]]
                result = ProbeResult(t["path"], t["planned_mode"], t["generated"], True, None, b.capture,
                                     fit_error=b.probe.fit_error, probe=b.probe, reused="coefficients",
                                     fingerprint=b.fingerprint, chunk=b.chunk, moved_from=t.get("moved_from"),
                                     position=tuple(t["position"]) if t.get("position") is not None else None)
                report.probes.append(result)
                done += 1
                if progress:
                    progress(result, done, total)
        del previous  # the earlier bake's records: those re-used live on in the report, the rest go before the chunks run
    else:
        left = journal.chunk_count()
        if left:  # kept: an --incremental rerun can still use them
            report.warnings.append(
                f"{journal.folder}: {left} finished chunk(s) of an interrupted bake are journaled; this bake starts "
                "over (rerun with --incremental to re-use them)")
        pending = chunks
    convert = {t["path"] for c in pending for t in c["probes"]}
    report.separated.update(separate_file_captures([t for c in chunks for t in c["probes"]], convert,
                                                   options.separate_lights, options.capture_size, write_capture))
    report.timings["plan_s"] = _time.perf_counter() - t_plan

    t_bake = _time.perf_counter()
    if pending:
        done = _run_chunks(pending, report, options, scene, renderer, dome_sites, journal, folder, progress, done, total)
    report.timings["bake_s"] = _time.perf_counter() - t_bake
    report.timings["capture_cpu_s"] = sum(p.capture_s for p in report.probes)
    report.timings["fit_cpu_s"] = sum(p.fit_s for p in report.probes)
    order = {s.path: i for i, s in enumerate(sites)}
    report.probes.sort(key=lambda p: order.get(p.path, -1))
    if report.aborted or not report.baked:
        report.timings["total_s"] = _time.perf_counter() - t_start
        return report
    t_write = _time.perf_counter()
    by_path = {s.path: s for s in sites}
    items = []
    for r in report.baked:
        r.probe.extra["capture"] = r.capture
        site = by_path[r.path]
        items.append({"path": r.path, "probe": r.probe, "capture": r.capture, "fingerprint": r.fingerprint or "",
                      "chunk": r.chunk or "", "local_position": site.local_position if site.generated else None})
    try:
        write_layer(stage_path, output, layer_record(report), items)
    except Tf.ErrorException as exc:
        raise OSError(f"USD could not save the layer: {str(exc).strip().splitlines()[-1]}") from None
    journal.clear()
    report.output = output
    report.timings["write_s"] = _time.perf_counter() - t_write
    report.timings["total_s"] = _time.perf_counter() - t_start
    return report


def _volumes_left_nothing(volumes: dict) -> str:
    """Why the probe volumes gave no probe (every grid point dropped, by reason), or "" without volumes."""
    return "; ".join(
        f"probe volume {path}: none of its {r['grid']} grid points is usable ("
        + ", ".join(f"{why}: {n}" for why, n in sorted(r["dropped"].items())) + "; check its bounds, "
        "shexp:volume:spacing and shexp:volume:clearance against the scene's units)" for path, r in volumes.items())


def _shared_state(options: BakeOptions, scene, renderer, pending: list[dict]) -> dict:
    """What every worker needs once: the scene and its lighting solve (when ray casting), fit settings."""
    raycast = any(t["mode"] == "raycast" for c in pending for t in c["probes"])
    capture_args = {"face_size": options.capture_size, "bounces": options.bounces, "supersample": options.supersample}
    irradiance = {options.bounces: renderer.irradiance(options.bounces)} if raycast and renderer else {}
    key = fingerprint({"scene": scene.content_hash() if raycast else None, "seed": options.seed,
                       "capture": capture_args, "fit": asdict(options.fit_settings())})
    return {
        "key": key,
        "scene": scene if raycast else None,
        "render_seed": options.seed,
        "irradiance": irradiance,
        "fit_settings": options.fit_settings(),
        "capture_args": capture_args,
    }


def _executor(options: BakeOptions, shared: dict, renderer, pending: list[dict]):
    if options.scheduler:
        try:
            return bake_executors.DaskCluster(shared, options.scheduler)
        except (ConnectionError, ValueError) as exc:
            raise BakeInputError(f"--scheduler {options.scheduler}: {exc}") from None
    jobs = min(options.jobs, len(pending))
    if jobs <= 0:
        return bake_executors.InProcess(shared, renderer)
    return bake_executors.LocalPool(shared, jobs)


def _run_chunks(pending, report, options, scene, renderer, dome_sites, journal, folder, progress, done, total) -> int:
    """Run the pending chunks; journal each as it comes back; fill ``report``.  Returns ``done``."""
    t0 = _time.perf_counter()
    shared = _shared_state(options, scene, renderer, pending)
    report.timings["shared_s"] = _time.perf_counter() - t0
    by_index = {c["index"]: c for c in pending}
    with _executor(options, shared, renderer, pending) as executor:
        jobs = map(remote_chunk, pending) if executor.remote else pending
        try:
            for raw in executor.run(jobs):
                chunk = by_index[raw["index"]]
                failed_io = next((r["io_error"] for r in raw["probes"] if r.get("io_error")), None)
                if failed_io:
                    raise OSError(failed_io)
                report.chunks_run += 1
                results = []
                for task, r in zip(chunk["probes"], raw["probes"]):
                    if r["ok"] and r.get("capture_data") is not None:
                        _write_bytes(task["capture_out"], check_capture_bytes(r["capture_data"], task["capture_out"]))
                    results += _results(task, r, chunk, dome_sites)
                if not chunk.get("dome"):
                    journal.write(chunk["index"], chunk["fingerprint"], [
                        Baked(p.path, p.fingerprint, p.chunk, p.probe, p.capture) for p in results if p.ok
                    ])
                report.warnings += raw["warnings"]
                for result in results:
                    report.probes.append(result)
                    done += 1
                    if progress:
                        progress(result, done, total)
                if options.strict and any(not p.ok for p in results):
                    executor.cancel()
                    report.aborted = True
                    break
        except bake_executors.WorkerLost as exc:
            report.aborted = True
            report.interrupted = f"{exc}; {report.chunks_run} finished chunks are journaled: rerun with --incremental"
            report.warnings.append(report.interrupted)
    return done


def _results(task: dict, raw: dict, chunk: dict, dome_sites) -> list[ProbeResult]:
    """One worker result as ProbeResults (the dome chunk fans out to every dome probe)."""
    probe = raw["probe"]
    targets = [(s.path, s.generated) for s in dome_sites] if chunk.get("dome") else [(task["path"], task["generated"])]
    return [
        ProbeResult(
            path,
            task["planned_mode"],
            generated,
            raw["ok"],
            raw["reason"],
            task["capture_rel"] if raw["ok"] else None,
            raw["capture_s"],
            raw["fit_s"],
            probe.fit_error if probe is not None else None,
            probe,
            task.get("reused"),
            task["fingerprint"],
            chunk["fingerprint"],
            task.get("moved_from"),
            tuple(task["position"]) if task.get("position") is not None else None,
        )
        for path, generated in targets
    ]
