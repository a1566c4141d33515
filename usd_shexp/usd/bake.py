"""Baking a stage: find probes, capture the environment at each, fit, write a probe layer.

Data flows one way (``bake_stage``)::

    stage --find_probes--> sites --capture--> cube EXRs --Fitter--> coefficients --> layer

* Captures (``--capture``): ``file`` reads the probe's authored
  ``shexp:capture`` (lat-long or cube, in its colour-space metadata);
  ``raycast`` renders a cube of face ``capture_size`` with
  :class:`usd_shexp.raycast.CaptureRenderer`; ``dome`` uses the stage's
  DomeLight(s) as a distant environment (one capture shared by all probes);
  ``auto`` is ``file`` where a capture is authored, else ``raycast`` when the
  stage has geometry, else ``dome``.
* Every capture is written as a half-float OpenEXR cube map under
  ``<output stem>_captures/`` next to the output layer (one file per prim path,
  mirroring it in folders), and the fit reads that very file back, so the
  validator reproduces the reference from ``shexp:capture`` exactly.
* Probes run in ``jobs`` worker processes (``spawn`` context: neither pxr nor
  Embree survives ``fork``).  Workers never import pxr: each receives the
  pickled :class:`usd_shexp.scene.Scene` once and builds its Embree scene and
  its :class:`usd_shexp.fit.Fitter` tables once, in the pool initialiser.
  BLAS runs single-threaded in workers, so results are bit-identical for any
  ``jobs``.
* Seeds: every fit uses ``seed`` (so the fit's sample set and design matrix
  are shared by all probes); a probe's capture (ray-cast jitter) uses
  :func:`probe_seed` ``(seed, prim path)``, so a probe's result depends on
  neither the order nor the worker that baked it.
* The output layer sublayers the input by a relative path, copies its stage
  metadata (``upAxis``, ``metersPerUnit``, time codes, ``defaultPrim``), holds
  ``over``\\ s that apply ``ShExpLightProbeAPI`` and author the coefficients,
  plus ``def Xform`` children for the generated probes of a volume, and
  records the settings in ``customLayerData["usdShExp"]``.  It is saved to a
  temporary file in the output folder and renamed over the output.
"""

from __future__ import annotations

import concurrent.futures
import contextlib
import hashlib
import multiprocessing
import os
import time as _time
import warnings
from dataclasses import asdict, dataclass, field
from typing import Callable

import numpy as np

from ..environment import Environment
from ..fit import Fitter, FitSettings
from ..probe import ShExpProbe

CAPTURE_MODES = ("auto", "file", "dome", "raycast")
LAYER_EXTENSIONS = (".usda", ".usdc", ".usd")
#: Name of the shared dome capture in the captures folder ('-' never occurs in a prim name).
DOME_CAPTURE = "dome-environment.exr"
#: Environment variables that pin BLAS/OpenMP to one thread in workers.
_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "BLIS_NUM_THREADS")


class BakeInputError(Exception):
    """The bake cannot start: unreadable stage, no probes, unwritable output (CLI exit 2)."""


@dataclass(frozen=True)
class BakeOptions:
    """Settings of one bake (the CLI flags of ``usd-shexp bake``).

    ``time``: bake time code (None: the default time); ``capture_size``: face
    of ray-cast and resampled captures; ``fit_samples``/``target_face``: the
    fit's sample count and target-quadrature cube face (:class:`FitSettings`).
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
    jobs: int = 1
    strict: bool = False
    time: float | None = None

    def fit_settings(self) -> FitSettings:
        lo, hi = self.alpha_range
        return FitSettings(
            self.p_degree, self.q_degree, (float(lo), float(hi)), self.fit_samples, self.seed, self.target_face
        )


@dataclass
class ProbeResult:
    """One probe's outcome; ``capture`` is the written file relative to the output layer."""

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
            "failed": [{"path": p.path, "reason": p.reason} for p in self.failed],
            "aborted": self.aborted,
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


# -- worker side (no pxr) -------------------------------------------------------
_WORKER: dict = {}


def _init_worker(shared: dict, renderer=None) -> None:
    """Pool initialiser: this worker's renderer and fitter, from the bake's shared state.

    ``shared``: ``scene`` (or None), ``render_seed``, ``irradiance``
    (bounces -> the renderer's probe-independent lighting solve, computed
    once in the main process), ``fitter`` (a :class:`Fitter` with its tables
    built) and ``capture_args``.  Only the Embree BVH is rebuilt here: it
    cannot be pickled.
    """
    _WORKER.update(fitter=shared["fitter"], capture_args=shared["capture_args"], error=None)
    try:  # an exception escaping a pool initialiser would make the pool respawn workers forever
        if renderer is None and shared["scene"] is not None:
            from ..raycast import CaptureRenderer

            renderer = CaptureRenderer(shared["scene"], seed=shared["render_seed"])
            for bounces, irradiance in shared["irradiance"].items():  # the main process's lighting solve
                renderer.set_irradiance(bounces, irradiance)
    except Exception as exc:
        _WORKER["error"] = f"worker set-up failed: {type(exc).__name__}: {exc}"
    _WORKER["renderer"] = renderer


def _bake_one(task: dict) -> dict:
    """Capture (unless already written), write, read back and fit one probe.

    Returns a picklable dict; any error becomes ``{"ok": False, "reason": ...}``.
    """
    out = {"path": task["path"], "mode": task["mode"], "generated": task.get("generated", False),
           "dome": task.get("dome", False), "ok": False, "capture_s": 0.0, "fit_s": 0.0}
    args = _WORKER["capture_args"]
    if _WORKER["error"]:
        return {**out, "reason": _WORKER["error"]}
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            t0 = _time.perf_counter()
            if task["mode"] == "raycast":
                faces = _WORKER["renderer"].capture(
                    np.asarray(task["position"]), args["face_size"], args["bounces"], args["supersample"], task["seed"]
                )
                _write_capture(Environment.from_cube(faces), task["capture_out"])
            elif task["mode"] == "file":
                env = Environment.load(task["source"], color_space=task["color_space"])
                _write_capture(env.to_cube(args["face_size"]), task["capture_out"])
            out["capture_s"] = _time.perf_counter() - t0
            t1 = _time.perf_counter()
            env = Environment.load(task["capture_out"])
            probe = _WORKER["fitter"].fit(env)
            out["fit_s"] = _time.perf_counter() - t1
        if not (np.all(np.isfinite(probe.p)) and np.all(np.isfinite(probe.q))):
            raise FloatingPointError("the fit produced non-finite coefficients")
        out.update(ok=True, probe=probe.to_dict(), warnings=[f"{task['path']}: {w.message}" for w in caught])
    except Exception as exc:  # a failed probe never stops the others
        out["reason"] = f"{type(exc).__name__}: {exc}"
    return out


def _write_capture(env: Environment, path: str) -> None:
    """Half-float OpenEXR cube map, atomically (Environment.save renames a temp file)."""
    os.makedirs(os.path.dirname(path), exist_ok=True)
    env.save(path, dtype="half")


class _InProcess:
    """``jobs == 0`` debugging path: the worker functions in this process."""

    def __init__(self, initargs):
        _init_worker(*initargs)

    def imap_unordered(self, fn, tasks, chunksize=1):
        return map(fn, tasks)

    def terminate(self):
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def _pool(jobs: int, initargs):
    if jobs <= 0:
        return _InProcess(initargs)
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    os.environ.update({k: "1" for k in _THREAD_VARS})
    try:
        return multiprocessing.get_context("spawn").Pool(jobs, _init_worker, initargs)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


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
    from pxr import Tf, Usd

    if not os.path.isfile(stage_path):
        raise BakeInputError(f"{stage_path}: no such file")
    try:
        stage = Usd.Stage.Open(stage_path, Usd.Stage.LoadAll)
    except Tf.ErrorException as exc:
        raise BakeInputError(f"{stage_path}: cannot open stage: {str(exc).strip()}") from None
    if stage is None:
        raise BakeInputError(f"{stage_path}: cannot open stage")
    return stage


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


def _relative(path: str, start: str) -> str:
    rel = os.path.relpath(path, start).replace(os.sep, "/")
    return rel if rel.startswith("../") else f"./{rel}"


def _layer_record(report: BakeReport) -> dict:
    """``customLayerData["usdShExp"]``: bake settings, the full FitSettings, version, scene hash.

    ``FitSettings(**record["fit"])`` rebuilds the fit exactly (the validator's reproduction).
    """
    from pxr import Gf

    from .. import __version__

    def vt(d: dict) -> dict:
        return {k: (Gf.Vec2d(*v) if isinstance(v, tuple) else v) for k, v in d.items() if v is not None}

    bake = {k: v for k, v in asdict(report.options).items() if k not in ("jobs", "strict")}
    return {
        "settings": vt(bake),
        "fit": vt(asdict(report.options.fit_settings())),
        "version": __version__,
        "sceneHash": report.scene_hash or "",
    }


def _write_layer(report: BakeReport, stage_path: str, output: str, sites_by_path: dict) -> None:
    """Author the probe layer into a temporary file and rename it over ``output``."""
    from pxr import Gf, Sdf, Usd, UsdGeom

    folder = os.path.dirname(output)
    ext = os.path.splitext(output)[1]
    tmp = os.path.join(folder, f".{os.path.basename(output)}.{os.getpid()}.tmp{ext}")
    source = Sdf.Layer.FindOrOpen(stage_path)
    layer = Sdf.Layer.CreateNew(tmp)
    try:
        layer.subLayerPaths.append(_relative(os.path.abspath(stage_path), folder))
        for key in ("defaultPrim", "upAxis", "metersPerUnit", "startTimeCode", "endTimeCode", "timeCodesPerSecond", "framesPerSecond"):
            if source.pseudoRoot.HasInfo(key):
                layer.pseudoRoot.SetInfo(key, source.pseudoRoot.GetInfo(key))
        layer.customLayerData = {"usdShExp": _layer_record(report)}
        stage = Usd.Stage.Open(layer, Usd.Stage.LoadAll)
        for result in report.baked:
            site = sites_by_path[result.path]
            if site.generated:
                prim = UsdGeom.Xform.Define(stage, site.path).GetPrim()
                UsdGeom.Xformable(prim).AddTranslateOp().Set(Gf.Vec3d(*site.local_position))
            else:
                prim = stage.GetPrimAtPath(site.path)
            result.probe.extra["capture"] = result.capture
            result.probe.write(prim)
        layer.Save()
        os.replace(tmp, output)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    existing = Sdf.Layer.Find(output)
    if existing is not None:
        existing.Reload()


def bake_stage(
    stage_path: str,
    output_path: str,
    options: BakeOptions | None = None,
    progress: Callable[[ProbeResult, int, int], None] | None = None,
) -> BakeReport:
    """Bake every probe of ``stage_path`` into a new layer ``output_path``.

    ``progress(result, done, total)`` is called after each probe.  Raises
    :class:`BakeInputError` when the bake cannot start (the stage does not
    open, it has no probes, the output cannot be written).  Failed probes are
    listed in the report (``exit_code`` 1); the others are still written,
    unless ``options.strict``, which stops at the first failure and writes
    no layer.
    """
    from ..plugins import register_plugins

    register_plugins()
    from pxr import Usd

    from .dome import dome_environment
    from .probes import find_probes, has_volumes
    from .scene_reader import read_scene

    options = options or BakeOptions()
    if options.capture not in CAPTURE_MODES:
        raise BakeInputError(f"--capture must be one of {', '.join(CAPTURE_MODES)}, got {options.capture!r}")
    fit_settings = options.fit_settings()
    lo, hi = fit_settings.alpha_range
    if not (0.0 < lo < hi <= 1.0):
        raise BakeInputError(f"--alpha-range must satisfy 0 < lo < hi <= 1, got {lo} {hi}")
    t_start = _time.perf_counter()
    stage = _open_stage(stage_path)
    output = _check_output(output_path, stage)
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
    if dome_sites:  # one shared capture, fitted once in the pool
        dome_out = os.path.join(captures_dir, DOME_CAPTURE)
        _write_capture(dome_env.to_cube(options.capture_size), dome_out)
        tasks.append({"path": dome_sites[0].path, "mode": "written", "capture_out": dome_out, "dome": True})
    total = len(sites) + len(discovery_failures)
    if report.failed and options.strict:
        report.aborted = True
        return report

    t_bake = _time.perf_counter()
    raycast = any(t["mode"] == "raycast" for t in tasks)
    with concurrent.futures.ThreadPoolExecutor(1) as side:  # fit tables alongside the lighting solve
        fitter = side.submit(Fitter, fit_settings) if tasks else None
        irradiance = {options.bounces: renderer.irradiance(options.bounces)} if raycast and renderer else {}
        shared = {
            "scene": scene if raycast else None,
            "render_seed": options.seed,
            "irradiance": irradiance,
            "fitter": fitter.result() if fitter else None,
            "capture_args": {"face_size": options.capture_size, "bounces": options.bounces, "supersample": options.supersample},
        }
    report.timings["shared_s"] = _time.perf_counter() - t_bake
    jobs = min(options.jobs, len(tasks)) if options.jobs > 0 else 0
    initargs = (shared, renderer) if jobs == 0 else (shared,)
    done = len(report.probes)
    if tasks:
        with _pool(jobs, initargs) as pool:
            for raw in pool.imap_unordered(_bake_one, tasks):
                results = _results(raw, dome_sites, captures_dir, output)
                for result in results:
                    report.probes.append(result)
                    done += 1
                    if progress:
                        progress(result, done, total)
                report.warnings += raw.get("warnings", [])
                if options.strict and not raw["ok"]:
                    pool.terminate()
                    report.aborted = True
                    break
    report.timings["bake_s"] = _time.perf_counter() - t_bake
    order = {s.path: i for i, s in enumerate(sites)}
    report.probes.sort(key=lambda p: order.get(p.path, -1))
    if report.aborted or not report.baked:
        report.timings["total_s"] = _time.perf_counter() - t_start
        return report
    t_write = _time.perf_counter()
    _write_layer(report, stage_path, output, {s.path: s for s in sites})
    report.output = output
    report.timings["write_s"] = _time.perf_counter() - t_write
    report.timings["total_s"] = _time.perf_counter() - t_start
    return report


def _results(raw: dict, dome_sites, captures_dir: str, output: str) -> list[ProbeResult]:
    """Turn a worker's dict into results (the dome task fans out to every dome probe)."""
    folder = os.path.dirname(output)
    probe = ShExpProbe.from_dict(raw["probe"]) if raw["ok"] else None
    if raw["dome"]:
        targets = [(s.path, "dome", s.generated, os.path.join(captures_dir, DOME_CAPTURE)) for s in dome_sites]
    else:
        targets = [(raw["path"], raw["mode"], raw["generated"], capture_file(captures_dir, raw["path"]))]
    return [
        ProbeResult(
            path,
            mode,
            generated,
            raw["ok"],
            raw.get("reason"),
            _relative(capture, folder) if raw["ok"] else None,
            raw["capture_s"],
            raw["fit_s"],
            probe.fit_error if probe else None,
            probe,
        )
        for path, mode, generated, capture in targets
    ]
