"""Baking a stage: find probes, capture the environment at each, fit, write a probe layer.

Data flows one way (``bake_stage``)::

    stage --find_probes--> sites --chunks--> [capture -> EXR -> fit_many] --> journal --> layer

* Captures (``--capture``): ``file`` reads the probe's authored
  ``shexp:capture`` (lat-long or cube, in its colour-space metadata);
  ``raycast`` renders a cube of face ``capture_size`` with
  :class:`usd_shexp.raycast.CaptureRenderer`; ``dome`` uses the stage's
  DomeLight(s) as a distant environment (one capture shared by all probes);
  ``auto`` is ``file`` where a capture is authored, else ``raycast`` when the
  stage has geometry, else ``dome``.
* Every capture is written as a half-float OpenEXR cube map under
  ``<output stem>_captures/`` next to the output layer (one file per prim path,
  mirroring it in folders), and the fit reads that very file back.
* Chunks: the probes, sorted by prim path, are cut into consecutive chunks of
  ``chunk_size``; a chunk is captured and fitted by one worker in one batch
  (:mod:`usd_shexp.usd.bake_worker`).  A fit's bits depend on its batch, so
  the chunks (not ``--jobs`` or the scheduler) fix the result: local, pooled
  and Dask bakes are bit-identical, and refitting a chunk's written captures
  with ``Fitter.fit_many`` reproduces its coefficients bit for bit.  Memory
  is bounded by the chunks in flight, whatever the probe count.
* Where chunks run: :mod:`usd_shexp.usd.bake_executors` (this process,
  ``jobs`` spawned processes, or a Dask cluster).
* Seeds: every fit uses ``seed``; a probe's capture (ray-cast jitter) uses
  :func:`probe_seed` ``(seed, prim path)``, so a probe's result depends on
  neither the order nor the worker that baked it.
* Incremental rebakes and interruptions (:mod:`usd_shexp.usd.bake_journal`):
  every probe prim records its input fingerprint and its chunk's; finished
  chunks are journaled next to the output as they come back; with
  ``incremental`` a chunk whose members all match (in the previous layer or
  the journal) is re-used as is, and a probe that matches but sits in a
  changed chunk re-uses its capture and is only refitted.  So an incremental
  rebake writes the same bits as a full one.
* The output layer (:mod:`usd_shexp.usd.bake_layer`) sublayers the input by a
  relative path, copies its stage metadata, holds ``over``\\ s that apply
  ``ShExpLightProbeAPI`` and author the coefficients, plus ``def Xform``
  children for the generated probes of a volume, and records the settings
  in ``customLayerData["usdShExp"]``.  It is saved to a temporary file in
  the output folder and renamed over the output, only once every chunk is
  back.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import time as _time
import warnings
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from ..fit import FitSettings
from ..probe import ShExpProbe
from .stage_io import open_stage

CAPTURE_MODES = ("auto", "file", "dome", "raycast")
LAYER_EXTENSIONS = (".usda", ".usdc", ".usd")
#: Name of the shared dome capture in the captures folder ('-' never occurs in a prim name).
DOME_CAPTURE = "dome-environment.exr"
#: Options that change where or how a bake runs, never its result (left out of the layer's record).
RUN_OPTIONS = ("jobs", "strict", "incremental", "scheduler")


class BakeInputError(Exception):
    """The bake cannot start: unreadable stage, no probes, unwritable output (CLI exit 2)."""


@dataclass(frozen=True)
class BakeOptions:
    """Settings of one bake (the CLI flags of ``usd-shexp bake``).

    ``time``: bake time code (None: the default time); ``capture_size``: face
    of ray-cast and resampled captures; ``fit_samples``/``target_face``: the
    fit's sample count and target-quadrature cube face (:class:`FitSettings`);
    ``chunk_size``: probes per chunk (captured and fitted together);
    ``incremental``: re-use unchanged probes of an earlier bake of this
    output; ``scheduler``: a Dask scheduler address (``tcp://host:8786``) to
    run the chunks on instead of ``jobs`` local processes.
    """

    capture: str = "auto"
    capture_size: int = 64
    bounces: int = 1
    supersample: int = 2
    p_degree: int = 4
    q_degree: int = 2
    alpha_range: tuple[float, float] = (0.25, 1.0)
    seed: int = 0
    fit_samples: int = 2048
    target_face: int = 32
    chunk_size: int = 64
    jobs: int = 1
    strict: bool = False
    time: float | None = None
    incremental: bool = False
    scheduler: str | None = None

    def fit_settings(self) -> FitSettings:
        lo, hi = self.alpha_range
        return FitSettings(
            self.p_degree, self.q_degree, (float(lo), float(hi)), self.fit_samples, self.seed, self.target_face
        )


@dataclass
class ProbeResult:
    """One probe's outcome; ``capture`` is the written file relative to the output layer.

    ``reused``: for an incremental rebake, ``"coefficients"`` (taken from the
    earlier bake) or ``"capture"`` (its capture re-used, refitted); None when
    baked from scratch.
    """

    path: str
    mode: str | None = None
    generated: bool = False
    ok: bool = False
    reason: str | None = None
    capture: str | None = None
    capture_s: float = 0.0
    fit_s: float = 0.0
    fit_error: float | None = None
    probe: ShExpProbe | None = field(default=None, repr=False)
    reused: str | None = None
    fingerprint: str | None = field(default=None, repr=False)
    chunk: str | None = field(default=None, repr=False)


@dataclass
class BakeReport:
    """What a bake did: per-probe results, timings (seconds), outputs, warnings."""

    stage: str
    output: str | None
    captures_dir: str
    options: BakeOptions
    probes: list[ProbeResult] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    aborted: bool = False
    scene_hash: str | None = None
    chunks: int = 0
    chunks_run: int = 0
    interrupted: str | None = None

    @property
    def failed(self) -> list[ProbeResult]:
        return [p for p in self.probes if not p.ok]

    @property
    def baked(self) -> list[ProbeResult]:
        return [p for p in self.probes if p.ok]

    @property
    def exit_code(self) -> int:
        """0 when every probe baked and the layer was written, else 1."""
        return 0 if (not self.failed and self.output and not self.aborted) else 1

    def to_dict(self) -> dict:
        """JSON-safe summary (the CLI's ``--json``)."""
        return {
            "stage": self.stage,
            "output": self.output,
            "captures_dir": self.captures_dir,
            "found": len(self.probes),
            "baked": len(self.baked),
            "reused": {k: sum(p.reused == k for p in self.probes) for k in ("coefficients", "capture")},
            "chunks": {"total": self.chunks, "run": self.chunks_run},
            "failed": [{"path": p.path, "reason": p.reason} for p in self.failed],
            "aborted": self.aborted,
            "interrupted": self.interrupted,
            "timings": dict(self.timings),
            "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.options).items()},
            "warnings": list(self.warnings),
            "scene_hash": self.scene_hash,
            "probes": [
                {
                    "path": p.path,
                    "mode": p.mode,
                    "generated": p.generated,
                    "ok": p.ok,
                    "reason": p.reason,
                    "capture": p.capture,
                    "capture_s": p.capture_s,
                    "fit_s": p.fit_s,
                    "fit_error": p.fit_error,
                    "reused": p.reused,
                }
                for p in self.probes
            ],
            "exit_code": self.exit_code,
        }


def probe_seed(seed: int, path: str) -> int:
    """Deterministic 63-bit seed of one probe: sha256 of ``"<seed>:<prim path>"``."""
    digest = hashlib.sha256(f"{int(seed)}:{path}".encode()).digest()
    return int.from_bytes(digest[:8], "little") >> 1


def capture_file(captures_dir: str, path: str) -> str:
    """Capture file of prim ``path``: ``captures_dir/<path's names as folders>.exr``."""
    return os.path.join(captures_dir, *path.strip("/").split("/")) + ".exr"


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


def _open_stage(stage_path: str):
    return open_stage(stage_path, BakeInputError)


@contextlib.contextmanager
def _input_errors(stage_path: str):
    """Scene and dome input errors (missing texture, bad geometry) stop the bake with exit 2."""
    from ..environment import EnvironmentInputError
    from ..scene import SceneInputError

    try:
        yield
    except (SceneInputError, EnvironmentInputError) as exc:
        raise BakeInputError(f"{stage_path}: {exc}") from None


def _plan(sites, mode, scene, dome_env, renderer, captures_dir, seed):
    """Capture mode per site -> (tasks, dome_sites, failures)."""
    has_geometry = scene is not None and scene.triangle_count > 0
    tasks, dome_sites, failed = [], [], []
    inside = None
    if renderer is not None:
        ray_points = np.array([s.position for s in sites if not s.generated] or np.zeros((0, 3)))
        inside = dict(zip([s.path for s in sites if not s.generated], renderer.inside_geometry(ray_points)))
    for site in sites:
        m = mode
        if m == "auto":
            m = "file" if site.capture_asset else ("raycast" if has_geometry else "dome")
        result = ProbeResult(site.path, m, site.generated)
        if m == "file" and not site.capture_asset:
            result.reason = "no shexp:capture is authored (--capture file)"
        elif m == "file" and not site.capture:
            result.reason = f"capture unreadable: @{site.capture_asset}@ does not resolve to a file"
        elif m == "dome" and dome_env is None:
            result.reason = "the stage has no DomeLight with an environment (--capture dome)"
        elif m == "raycast" and inside is not None and inside.get(site.path, False):
            result.reason = "probe is inside geometry"
        if result.reason:
            failed.append(result)
        elif m == "dome":
            dome_sites.append(site)
        else:
            out = capture_file(captures_dir, site.path)
            tasks.append(
                {
                    "path": site.path,
                    "mode": m,
                    "position": site.position,
                    "source": site.capture,
                    "color_space": site.capture_color_space,
                    "capture_out": out,
                    "seed": probe_seed(seed, site.path),
                    "generated": site.generated,
                }
            )
    return tasks, dome_sites, failed




# -- fingerprints and chunks -----------------------------------------------------------
def _fingerprint_base(options: BakeOptions) -> dict:
    from .. import __version__

    capture = {"size": options.capture_size, "bounces": options.bounces, "supersample": options.supersample,
               "seed": options.seed}
    return {"version": __version__, "capture": capture, "fit": asdict(options.fit_settings())}


def _task_fingerprint(task: dict, base: dict, scene_hash: str | None) -> str:
    """The probe's input fingerprint (see :mod:`usd_shexp.usd.bake_journal`)."""
    from .bake_journal import file_digest, fingerprint

    record = {**base, "path": task["path"], "mode": task["mode"], "position": list(task["position"])}
    if task["mode"] == "raycast":
        record["scene"] = scene_hash
    elif task["mode"] == "file":
        try:
            record["source"] = file_digest(task["source"])
        except OSError:
            return ""  # never matches: the capture fails and is reported
        record["color_space"] = task["color_space"]
    return fingerprint(record)


def _chunks(tasks: list[dict], size: int) -> list[dict]:
    """Tasks sorted by prim path, cut into consecutive chunks of ``size`` (the last may be shorter)."""
    from .bake_journal import chunk_fingerprint

    ordered = sorted(tasks, key=lambda t: t["path"])
    chunks = []
    for index, start in enumerate(range(0, len(ordered), size)):
        members = ordered[start : start + size]
        fp = chunk_fingerprint([t["fingerprint"] for t in members])
        for t in members:
            t["chunk"] = fp
        chunks.append({"index": index, "probes": members, "fingerprint": fp})
    return chunks


def _reuse(chunk: dict, previous: dict, folder: str) -> bool:
    """Mark the chunk's probes whose earlier bake still holds; True when the whole chunk is re-usable.

    A probe holds when its fingerprint matches and its capture file exists;
    such probes become ``written`` (refit from the capture) unless every
    member holds with the same chunk fingerprint: then the coefficients
    themselves are re-used.
    """
    holds = []
    for t in chunk["probes"]:
        b = previous.get(t["path"])
        ok = (b is not None and b.fingerprint == t["fingerprint"] and b.capture == t["capture_rel"]
              and os.path.isfile(os.path.join(folder, b.capture)))
        holds.append(ok)
    if all(holds) and all(previous[t["path"]].chunk == chunk["fingerprint"] for t in chunk["probes"]):
        return True
    for t, ok in zip(chunk["probes"], holds):
        if ok:
            t["reused"] = "capture"
            t["mode"] = "written"
    return False


def _remote_chunk(chunk: dict) -> dict:
    """The chunk as a farm worker needs it: re-used captures travel as bytes."""
    probes = []
    for t in chunk["probes"]:
        t = dict(t)
        if t["mode"] == "written":
            with open(t["capture_out"], "rb") as fh:
                t["capture_data"] = fh.read()
        probes.append(t)
    return {**chunk, "probes": probes, "remote": True}


def _write_bytes(path: str, data: bytes) -> None:
    os.makedirs(os.path.dirname(path), exist_ok=True)
    tmp = f"{path}.tmp{os.getpid()}.exr"
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def _layer_record(report: BakeReport) -> dict:
    """``customLayerData["usdShExp"]``: bake settings, the full FitSettings, version, scene hash.

    ``FitSettings(**record["fit"])`` rebuilds the fit exactly (the validator's reproduction).
    """
    from pxr import Gf

    from .. import __version__

    def vt(d: dict) -> dict:
        return {k: (Gf.Vec2d(*v) if isinstance(v, tuple) else v) for k, v in d.items() if v is not None}

    bake = {k: v for k, v in asdict(report.options).items() if k not in RUN_OPTIONS}
    return {
        "settings": vt(bake),
        "fit": vt(asdict(report.options.fit_settings())),
        "version": __version__,
        "sceneHash": report.scene_hash or "",
    }


# -- the bake ----------------------------------------------------------------------------
def bake_stage(
    stage_path: str,
    output_path: str,
    options: BakeOptions | None = None,
    progress: Callable[[ProbeResult, int, int], None] | None = None,
) -> BakeReport:
    """Bake every probe of ``stage_path`` into a new layer ``output_path``.

    ``progress(result, done, total)`` is called after each probe (as its
    chunk comes back).  Raises :class:`BakeInputError` when the bake cannot
    start (the stage does not open, it has no probes, the output cannot be
    written, the scheduler cannot be reached).  Failed probes are listed in
    the report (``exit_code`` 1); the others are still written, unless
    ``options.strict``, which stops at the first failure and writes no
    layer.  A lost worker stops the bake without a layer (``interrupted``);
    Ctrl-C raises KeyboardInterrupt; either way the finished chunks are
    journaled for ``incremental``.
    """
    from ..plugins import register_plugins

    register_plugins()
    from pxr import Usd

    from .bake_journal import Journal
    from .dome import dome_environment
    from .probes import find_probes, has_volumes
    from .scene_reader import read_scene

    options = options or BakeOptions()
    if options.capture not in CAPTURE_MODES:
        raise BakeInputError(f"--capture must be one of {', '.join(CAPTURE_MODES)}, got {options.capture!r}")
    lo, hi = options.alpha_range
    if not (0.0 < lo < hi <= 1.0):
        raise BakeInputError(f"--alpha-range must satisfy 0 < lo < hi <= 1, got {lo} {hi}")
    if options.chunk_size < 1:
        raise BakeInputError(f"--chunk-size must be >= 1, got {options.chunk_size}")
    t_start = _time.perf_counter()
    stage = _open_stage(stage_path)
    output = _check_output(output_path, stage)
    folder = os.path.dirname(output)
    captures_dir = os.path.splitext(output)[0] + "_captures"
    report = BakeReport(os.path.abspath(stage_path), None, captures_dir, options)
    when = Usd.TimeCode.Default() if options.time is None else Usd.TimeCode(options.time)

    with warnings.catch_warnings(record=True) as caught, _input_errors(stage_path):
        warnings.simplefilter("always")
        need_scene = options.capture in ("auto", "raycast") or has_volumes(stage)
        scene = read_scene(stage, when) if need_scene else None
        renderer = None
        if scene is not None and scene.triangle_count > 0:
            from ..raycast import CaptureRenderer

            renderer = CaptureRenderer(scene, seed=options.seed)
        report.scene_hash = scene.content_hash() if scene is not None else None
        report.timings["scene_s"] = _time.perf_counter() - t_start
        sites, discovery_failures = find_probes(stage, when, renderer)
        if not sites and not discovery_failures:
            raise BakeInputError(
                f"{stage_path}: no probes found: apply ShExpLightProbeAPI to an Xformable prim "
                "or ShExpProbeVolumeAPI to a boundable prim"
            )
        dome_env = dome_environment(stage, when) if options.capture in ("auto", "dome") else None
        tasks, dome_sites, plan_failed = _plan(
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
    base = _fingerprint_base(options)
    for t in tasks:
        t["fingerprint"] = _task_fingerprint(t, base, report.scene_hash)
        t["capture_rel"] = _relative(t["capture_out"], folder)
        t["planned_mode"] = t["mode"]
    chunks = _chunks(tasks, options.chunk_size)
    if dome_sites:  # one shared capture, fitted alone
        from .bake_journal import chunk_fingerprint, file_digest, fingerprint

        dome_out = os.path.join(captures_dir, DOME_CAPTURE)
        from .bake_worker import write_capture

        write_capture(dome_env.to_cube(options.capture_size), dome_out)
        fp = fingerprint({**base, "mode": "dome", "dome": file_digest(dome_out)})
        chunks.append({"index": len(chunks), "fingerprint": chunk_fingerprint([fp]), "dome": True, "probes": [
            {"path": dome_sites[0].path, "mode": "written", "planned_mode": "dome", "capture_out": dome_out,
             "capture_rel": _relative(dome_out, folder), "fingerprint": fp, "generated": dome_sites[0].generated}
        ]})
    report.chunks = len(chunks)
    journal = Journal(output)
    done = len(report.probes)
    if options.incremental:
        from .bake_layer import read_baked

        previous = read_baked(output)
        previous.update(journal.load())
        pending = []
        for chunk in chunks:
            if chunk.get("dome") or not _reuse(chunk, previous, folder):
                pending.append(chunk)
                continue
            for t in chunk["probes"]:
                b = previous[t["path"]]
                result = ProbeResult(t["path"], t["planned_mode"], t["generated"], True, None, b.capture,
                                     fit_error=b.probe.fit_error, probe=b.probe, reused="coefficients",
                                     fingerprint=b.fingerprint, chunk=b.chunk)
                report.probes.append(result)
                done += 1
                if progress:
                    progress(result, done, total)
    else:
        journal.clear()
        pending = chunks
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
    from .bake_layer import write_layer

    by_path = {s.path: s for s in sites}
    items = []
    for r in report.baked:
        r.probe.extra["capture"] = r.capture
        site = by_path[r.path]
        items.append({"path": r.path, "probe": r.probe, "capture": r.capture, "fingerprint": r.fingerprint or "",
                      "chunk": r.chunk or "", "local_position": site.local_position if site.generated else None})
    write_layer(stage_path, output, _layer_record(report), items)
    journal.clear()
    report.output = output
    report.timings["write_s"] = _time.perf_counter() - t_write
    report.timings["total_s"] = _time.perf_counter() - t_start
    return report


def _relative(path: str, start: str) -> str:
    from .bake_layer import relative

    return relative(path, start)


def _shared_state(options: BakeOptions, scene, renderer, pending: list[dict]) -> dict:
    """What every worker needs once: the scene and its lighting solve (when ray casting), fit settings."""
    from .bake_journal import fingerprint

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
    from . import bake_executors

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
    from .bake_executors import WorkerLost
    from .bake_journal import Baked

    t0 = _time.perf_counter()
    shared = _shared_state(options, scene, renderer, pending)
    report.timings["shared_s"] = _time.perf_counter() - t0
    by_index = {c["index"]: c for c in pending}
    with _executor(options, shared, renderer, pending) as executor:
        jobs = map(_remote_chunk, pending) if executor.remote else pending
        try:
            for raw in executor.run(jobs):
                chunk = by_index[raw["index"]]
                report.chunks_run += 1
                results = []
                for task, r in zip(chunk["probes"], raw["probes"]):
                    if r["ok"] and r.get("capture_data") is not None:
                        _write_bytes(task["capture_out"], r["capture_data"])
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
        except WorkerLost as exc:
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
        )
        for path, generated in targets
    ]
