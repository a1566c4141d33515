"""``usd-shexp validate``'s library side: checks, reflection QA, thresholds, fixes.

:func:`validate_stage` opens a stage and answers two questions:

1. Is the probe data well-formed?  usd-shexp's validators
   (:mod:`usd_shexp.usd.validators`) and the core checks the probes depend
   on (:data:`PROBE_CORE_VALIDATORS`: composition errors, the stage metadata
   that places them, unresolvable dependencies of probe prims) -- through
   ``UsdValidation``'s registry, or, where that route fails, by calling the
   same check functions directly (the report says which route ran).  With
   ``every`` (``--all``) every registered validator runs, as ``usdchecker``
   would (usdz-only ones only for ``.usdz``), shading and all.  Findings are
   counted by validator family (the part of the name before ``:``).
2. Do the reflections hold up?  For a deterministic sample of the baked,
   error-free probes (``qa_sample``, default :data:`DEFAULT_QA_SAMPLE`; 0 or
   None: all), the QA protocol of method.md (:mod:`usd_shexp.qa.protocol`): sphere
   renders from 14 views, exact quadrature over the capture as the
   reference, SHE and the split-sum baseline compared with it.  The
   baseline is the probe's authored ``shexp:legacySplitSum`` where there is
   one, else built from the capture with
   :meth:`usd_shexp.baselines.splitsum.SplitSum.from_environment` at the capture's own
   face size (at most :data:`ENGINE_FACE`; its bytes are reported for the
   engine's 128 chain).  A bake with ``--separate-lights`` wrote residual
   captures (the separated lights are the renderer's): SHE and the baseline
   are then both of the residual, i.e. compared with the same separation (the
   identical light term would cancel from both errors), and the report's
   ``qa_settings["separated_lights"]`` says what was separated.  A probe
   with disc lights (``FitSettings.lights``) is compared twice
   (:mod:`usd_shexp.usd.validate.lights`): with the same lights (split-sum
   of the capture with the same peaks split off, plus the probe's lights;
   ``summary_same_lights``, ``aggregate_same_lights``) and end to end (the
   plain chain above; ``summary``, ``aggregate``).  The thresholds read the
   same-lights numbers of every probe QA'd (:mod:`usd_shexp.qa.thresholds`).

Cost (what makes it fit CI): the sphere samples are computed once; the
reference and the built baseline once per distinct capture *content*
(identical captures, e.g. dome-only probes, share them), in ``jobs`` worker
processes; the sphere resolution defaults to :data:`DEFAULT_RESOLUTION`
(the protocol's 32 is ``resolution=32``, about 4x the reference cost).

Thresholds (:class:`Thresholds`) turn QA numbers into pass/fail; with
``fix_output`` the fixable findings are fixed in a new layer that sublayers
the stage (the source is never modified) and the fixed stage is what gets
validated.  Exit codes (:attr:`ValidationReport.exit_code`): 0 all good, 1
validation errors or a failed threshold; :class:`ValidateInputError` is the
CLI's exit 2.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass, field

import numpy as np

from usd_shexp.qa import preview
from usd_shexp.qa import protocol as qa
from usd_shexp import task_pool
from usd_shexp.envmap.capture_cache import content_hash
from usd_shexp.envmap.environment import Environment, EnvironmentInputError
from usd_shexp.plugins import register_plugins
from usd_shexp.baselines.splitsum import SplitSum
from usd_shexp.baselines.splitsum import capture_face as _capture_face

register_plugins()  # before pxr: the schemas and validators must be known when OpenUSD starts

from pxr import Usd  # noqa: E402

from usd_shexp.envmap.colorspace import WORKING_SPACE, convert  # noqa: E402
from usd_shexp.qa.report_html import IMAGES, REPORT_FILES  # noqa: E402
from usd_shexp.qa.thresholds import Thresholds, threshold_failures  # noqa: E402
from usd_shexp.usd import validators as shexp  # noqa: E402
from usd_shexp.usd import stage_io  # noqa: E402
from usd_shexp.usd.stage_files import check_outputs  # noqa: E402
from usd_shexp.usd.bake.separate import read_separated  # noqa: E402
from usd_shexp.usd.validate.check_runner import (
    PROBE_CORE_VALIDATORS,
    core_validator_names,
    run_checks,
    validator_family,
)
from usd_shexp.usd.probe_io import CAPTURE, LEGACY_SPLIT_SUM, ProbeDataError, read_probe  # noqa: E402
from usd_shexp.usd.probes import probe_prims, volume_prims  # noqa: E402
from usd_shexp.usd.validate.lights import (  # noqa: E402
    SAME_LIGHTS,
    WithLights,
    light_split,
    working_lights,
    reproduced,
    same_lights_terms,
)
from usd_shexp.usd.validate.fix import apply_fixes, discard, fix_layer, save_fixed  # noqa: E402
from usd_shexp.usd.validate.settings import DEFAULT_QA_SAMPLE, DEFAULT_RESOLUTION, REPORT_RESOLUTION  # noqa: E402
from usd_shexp.usd.validate.report import (
    NO_LIGHTS,
    NOT_BAKED,
    ProbeQA,
    ValidateInputError,
    ValidationReport,
    bytes_summary,
    format_summary,
)

#: Why a probe whose capture is black everywhere has no QA.
BLACK_CAPTURE = "the capture is black: the reflection is 0 and both methods give 0 or next to it; nothing to compare"
#: Split-sum encodings whose bytes per probe the report lists.
SPLITSUM_ENCODINGS = ("bc6h", "rgba16f")
#: The prefiltered chain engines ship: a built baseline's bytes are reported for this face.
ENGINE_FACE = 128
# -- opening -----------------------------------------------------------------------
def open_stage(path: str) -> Usd.Stage:
    """Open ``path`` with every payload loaded; :class:`ValidateInputError` if it cannot be."""
    return stage_io.open_stage(path, ValidateInputError)


# -- QA ------------------------------------------------------------------------------------
def sample_probes(paths: list[str], k: int | None, seed: int = 0) -> list[str]:
    """A deterministic sample of ``k`` probe paths (all when ``k`` is None or large enough).

    A path is in the sample when its ``sha256(seed:path)`` is among the ``k``
    smallest, so adding probes elsewhere changes the sample only a little;
    traversal order is kept.
    """
    if k is None or k >= len(paths):
        return list(paths)
    key = {p: hashlib.sha256(f"{seed}:{p}".encode()).hexdigest() for p in paths}
    chosen = set(sorted(paths, key=key.__getitem__)[: max(int(k), 0)])
    return [p for p in paths if p in chosen]


class _InWorkingSpace:
    """A probe whose coefficients are in another colour space, evaluated in the working space."""

    def __init__(self, probe):
        self.probe = probe

    def evaluate(self, n, v, alpha, f0=None):
        return convert(self.probe.evaluate(n, v, alpha, f0=f0), self.probe.color_space, WORKING_SPACE)


def _asset(prim, name: str):
    attr = prim.GetAttribute(name)
    value = attr.Get() if attr and attr.HasAuthoredValue() else None
    if value is None or not value.path:
        return None, None
    return value.resolvedPath or None, (str(attr.GetColorSpace()) or None)


def capture_face(env) -> int:
    """The split-sum face a capture supports (:func:`usd_shexp.baselines.splitsum.capture_face`, at most :data:`ENGINE_FACE`)."""
    return _capture_face(env, ENGINE_FACE)


def _content_key(env) -> str:
    """Identical captures (dome-only probes, say) share one key (:func:`usd_shexp.envmap.capture_cache.content_hash`)."""
    return content_hash(env)


@dataclass
class _Capture:
    """One distinct capture (by content) and the probe-independent QA work on it."""

    env: object
    face: int
    files: set = field(default_factory=set)
    terms: list | None = None
    built: object = None
    needs_built: bool = False
    splits: dict = field(default_factory=dict)  # LightSplit -> (residual chain, lights) for the same-lights baseline
    black: bool = False  # every texel 0: nothing to compare (BLACK_CAPTURE)
    rendered: bool = False  # a probe of it is drawn in the report: the reference on the report's view too
    render_terms: list | None = None
    error: str | None = None


def _compute(tasks: list, jobs: int, progress: bool) -> list:
    """Run ``(function, args)`` tasks here or in a pool (:func:`usd_shexp.task_pool.run_tasks`).

    The functions are the maths core's own (:func:`usd_shexp.qa.protocol.reference_terms`,
    :meth:`usd_shexp.baselines.splitsum.SplitSum.from_environment`): workers import no pxr.
    Each result is the value or the exception it raised.
    """
    return task_pool.run_tasks(tasks, jobs, progress, desc="QA")


def default_jobs() -> int:
    """The CPUs this process may use (:func:`usd_shexp.task_pool.default_jobs`)."""
    return task_pool.default_jobs()


def run_qa(stage, paths: list[str], *, resolution: int = DEFAULT_RESOLUTION, splitsum_face: int | None = None,
           splitsum_samples: int = 1024, jobs: int = 1, renders: int = 0, progress: bool = False,
           stats: dict | None = None, render_resolution: int = REPORT_RESOLUTION) -> list[ProbeQA]:
    """QA of the probes at ``paths``; the first ``renders`` QA'd probes also get a render for the report
    (the ``+z`` view at ``render_resolution`` pixels: its reference is one more task per capture rendered).

    Probe-independent work is shared: captures are grouped by content
    (:func:`_content_key`), and each distinct capture gets one reference
    (:func:`usd_shexp.qa.protocol.reference_terms`) and, when a probe of it has no
    authored split-sum, one built chain of face ``splitsum_face`` (None: the
    capture's own, :func:`capture_face`; only the levels the QA alphas
    read are prefiltered) and, per split its probes' disc lights need
    (:func:`usd_shexp.usd.validate.lights.light_split`), one chain of the
    residual (:func:`usd_shexp.qa.protocol.residual_splitsum`); these run in ``jobs`` processes when there are
    more than :data:`usd_shexp.task_pool.MIN_ITEMS_PER_JOB` distinct captures per job,
    else in this process.  ``stats`` (a dict) receives the counts of
    captures, tasks and ``workers`` (processes used) and the
    wall time of that shared work (``shared_s``); a probe's ``seconds`` is
    its own comparison only.
    """
    views = qa.sphere_views(resolution)
    render_views = preview.view_samples(render_resolution, "+z") if renders else None
    out, loaded, captures, authored_chains, records = {}, {}, {}, {}, {}
    todo = []  # (item, probe, capture key, authored split-sum or None, LightSplit or None)
    for path in paths:
        prim = stage.GetPrimAtPath(path)
        item = out[path] = ProbeQA(path)
        capture, space = _asset(prim, CAPTURE)
        item.capture = capture
        if not shexp.is_baked(prim):
            item.skipped = NOT_BAKED
            continue
        try:
            probe = read_probe(prim)
        except ProbeDataError as exc:
            item.skipped = f"QA not possible: {exc}"
            continue
        if not capture:
            item.skipped = "no resolvable shexp:capture (nothing to compare with)"
            continue
        try:
            if (capture, space) not in loaded:
                env = Environment.load(capture, color_space=space or None)
                key = _content_key(env)
                face = splitsum_face or capture_face(env)
                loaded[(capture, space)] = key
                captures.setdefault(key, _Capture(env, face, black=not np.any(env.radiance())))
            key = loaded[(capture, space)]
            if captures[key].black:  # both methods give ~0 (SHE exp(...) > 0): a ratio of two zeros says nothing
                item.skipped = BLACK_CAPTURE
                continue
            authored, _ = _asset(prim, LEGACY_SPLIT_SUM)
            if authored and authored not in authored_chains:
                authored_chains[authored] = SplitSum.load(authored)
        except (EnvironmentInputError, OSError, ValueError) as exc:
            item.skipped = f"QA not possible: {exc}"
            continue
        split = light_split(prim, probe, records)  # None: no probe lights, same lights = end to end
        captures[key].files.add(capture)
        captures[key].needs_built |= not authored
        if split:
            captures[key].splits[split] = None
        todo.append((item, probe, key, authored, split))

    for _, _, key, _, _ in todo[:renders]:  # the probes the report draws (unless their capture's work fails)
        captures[key].rendered = True
    tasks, owners = [], []
    for key, cap in captures.items():
        if cap.black:
            continue
        if cap.rendered:
            tasks.append((qa.reference_terms, (cap.env, render_views)))
            owners.append((key, "render_terms"))
        tasks.append((qa.reference_terms, (cap.env, views)))
        owners.append((key, "terms"))
        if cap.needs_built:
            # the levels the QA alphas read, built in the worker (the others are never looked up)
            tasks.append((SplitSum.from_environment, (cap.env, cap.face, splitsum_samples, qa.QA_ALPHAS)))
            owners.append((key, "built"))
        for split in cap.splits:  # the same-lights baselines: the residual's chain (and the lights split off)
            tasks.append((qa.residual_splitsum, (cap.env, split.count, split.threshold, split.radius, cap.face,
                                                 splitsum_samples, qa.QA_ALPHAS, split.min_share)))
            owners.append((key, split))
    t0 = time.perf_counter()
    # A spawn worker costs seconds of imports; few captures run here (the quadrature is multi-threaded).
    workers = task_pool.pool_size(len(captures), jobs)
    computed = _compute(tasks, workers, progress)
    shared_s = time.perf_counter() - t0
    for (key, what), value in zip(owners, computed):
        if isinstance(value, Exception):
            captures[key].error = f"{'same-lights split-sum' if what in captures[key].splits else what} failed: {value}"
        elif what in captures[key].splits:
            captures[key].splits[what] = value
        else:
            setattr(captures[key], what, value)
    if stats is not None:
        stats.update(captures=sum(not c.black for c in captures.values()), capture_files=len(loaded), tasks=len(tasks),
                     workers=workers, shared_s=shared_s)

    for item, probe, key, authored, split in todo:
        start = time.perf_counter()
        cap = captures[key]
        if cap.error:
            item.skipped = f"QA not possible: {cap.error}"
            continue
        if authored:
            splitsum, item.splitsum = authored_chains[authored], f"authored: {authored}"
            engine_face = splitsum.face_size
        else:
            splitsum, item.splitsum = cap.built, "built from the capture"
            engine_face = max(ENGINE_FACE, splitsum.face_size)
        item.splitsum_face = splitsum.face_size
        item.capture_key = key[:16]
        model = probe if probe.color_space == WORKING_SPACE else _InWorkingSpace(probe)
        methods, lighting = {"she": model, "splitsum": splitsum}, {}
        if split:  # same lights: split-sum of the residual plus the probe's own lights, vs the full capture
            methods[SAME_LIGHTS], extracted = cap.splits[split]
            lighting[SAME_LIGHTS] = same_lights_terms(probe, views)
            item.lights_reproduced = reproduced(extracted, probe)
            item.same_lights = split.describe(len(probe.lights), item.lights_reproduced)
        item.result = qa.compare(cap.env, methods, views=views, terms=cap.terms, lighting=lighting)
        if not split:  # no probe lights: one comparison, reported under both names
            item.result.mse[SAME_LIGHTS] = item.result.mse["splitsum"]
            item.same_lights = NO_LIGHTS
        item.lights = len(probe.lights)
        item.summary = qa.aggregate([item.result])
        item.summary_same_lights = qa.aggregate([item.result], baseline=SAME_LIGHTS)
        item.bytes = {"she_float32": probe.nbytes("float32"), "she_float16": probe.nbytes("float16")}
        item.bytes.update({f"splitsum_{enc}": int(SplitSum.nbytes_chain(engine_face, enc)) for enc in SPLITSUM_ENCODINGS})
        if renders > sum(1 for p in out.values() if p.render is not None) and cap.render_terms is not None:
            drawn = {"she": model}
            if split:
                drawn[SAME_LIGHTS] = WithLights(methods[SAME_LIGHTS], working_lights(probe))
            drawn["splitsum"] = splitsum
            item.render = preview.render_from_terms(probe, item.path, drawn, render_views, cap.render_terms)
        item.seconds = time.perf_counter() - start
    return [out[p] for p in paths]


# -- the entry point ------------------------------------------------------------------------
def validate_stage(
    stage_path: str,
    *,
    qa_enabled: bool = True,
    qa_sample: int | None = DEFAULT_QA_SAMPLE,
    seed: int = 0,
    geometry: bool = False,
    core: bool = True,
    every: bool = False,
    thresholds: Thresholds = Thresholds(),
    fix_output: str | None = None,
    resolution: int = DEFAULT_RESOLUTION,
    splitsum_face: int | None = None,
    splitsum_samples: int = 1024,
    jobs: int | None = None,
    renders: int = 0,
    progress: bool = False,
    report_dir: str | None = None,
    overwrite_stage_files: bool = False,
    render_resolution: int = REPORT_RESOLUTION,
) -> ValidationReport:
    """Validate ``stage_path``; see the module doc.  Never modifies the stage's layers.

    ``qa_sample``: QA at most this many of the baked, error-free probes
    (deterministic in ``seed``; None or 0: all); ``resolution``: sphere-render
    pixels per side (the protocol's is 32); ``splitsum_face``: face of the
    built baseline (None: each capture's own, at most 128); ``jobs``: worker
    processes for the per-capture work (None: one per CPU; 0 or 1: this
    process); ``renders``: how many probes get images for the HTML report, at
    ``render_resolution`` pixels a sphere;
    ``every``: run every registered validator, not only the probes' (module doc).
    ``report_dir``: where the caller will write the HTML report; it and
    ``fix_output`` may not replace a file the stage uses, unless
    ``overwrite_stage_files`` (:mod:`usd_shexp.usd.stage_files`; checked before any work).
    """
    t0 = time.perf_counter()
    stage = open_stage(stage_path)
    layers = [fix_output, fix_output + ".usda"] if fix_output and not os.path.splitext(fix_output)[1] else [fix_output]
    check_outputs(stage, [os.path.join(report_dir, name) for name in REPORT_FILES] if report_dir else [],
                  [os.path.join(report_dir, IMAGES)] if report_dir else [], overwrite=overwrite_stage_files,
                  error=ValidateInputError, new_layers=[f for f in layers if f])
    report = ValidationReport(stage=stage_path, thresholds=thresholds)
    findings, report.set_apart, report.route, report.core_validators = run_checks(stage, stage_path, geometry, core,
                                                                                   every)
    fix_tmp = None
    try:
        if fix_output:
            stage, fix_tmp = fix_layer(stage, stage_path, fix_output)
            report.fixed = apply_fixes(stage, findings)
            findings, report.set_apart, report.route, report.core_validators = run_checks(stage, stage_path, geometry,
                                                                                           core, every)
        report.findings = findings
        t1 = time.perf_counter()
        prims = probe_prims(stage)
        baked = {str(p.GetPath()) for p in prims if shexp.is_baked(p)}
        report.probes, report.baked = len(prims), len(baked)
        report.volumes = len(volume_prims(stage))
        if qa_enabled:
            jobs = default_jobs() if jobs is None else jobs
            broken = {f.prim for f in findings if f.severity == "error" and f.validator.startswith(shexp.PLUGIN_NAME)}
            every = [str(p.GetPath()) for p in prims]
            candidates = [p for p in every if p in baked and p not in broken]
            chosen = set(sample_probes(candidates, qa_sample or None, seed))
            stats = {}
            done = run_qa(stage, [p for p in every if p in chosen], resolution=resolution, splitsum_face=splitsum_face,
                          splitsum_samples=splitsum_samples, jobs=jobs, renders=renders, progress=progress, stats=stats,
                          render_resolution=render_resolution)
            done = {p.path: p for p in done}
            for path in every:
                if path in done:
                    report.qa.append(done[path])
                elif path not in baked:
                    report.qa.append(ProbeQA(path, skipped=NOT_BAKED))
                elif path in broken:
                    report.qa.append(ProbeQA(path, skipped="validation errors on this probe"))
            report.qa_settings = {
                "sample": qa_sample or None, "seed": seed, "sampled": len(chosen), "candidates": len(candidates),
                "resolution": resolution, "splitsum_face": splitsum_face or "capture", "splitsum_samples": splitsum_samples,
                "engine_face": ENGINE_FACE, "jobs": jobs,
                # bake --separate-lights: the captures are residuals, both methods see the same separation
                "separated_lights": read_separated(stage),
                **{k: v for k, v in stats.items() if k != "shared_s"},
            }
            report.timings["qa_shared_s"] = stats.get("shared_s", 0.0)
            results = [p.result for p in report.qa if p.result is not None]
            report.aggregate = qa.aggregate(results) if results else None  # end to end
            report.aggregate_same_lights = qa.aggregate(results, baseline=SAME_LIGHTS) if results else None
            report.bytes = bytes_summary(report.qa)
            gated = [(p.path, p.summary_same_lights, bool(p.lights)) for p in report.qa if p.result is not None]
            report.threshold_failures = threshold_failures(gated, report.aggregate_same_lights, thresholds)
        if fix_tmp:
            save_fixed(stage, fix_tmp, fix_output)
            fix_tmp = None
            report.fix_output = fix_output
    finally:
        discard(fix_tmp)
    report.timings.update(checks_s=t1 - t0, qa_s=time.perf_counter() - t1, total_s=time.perf_counter() - t0)
    return report


__all__ = [
    "ValidateInputError", "Thresholds", "ProbeQA", "ValidationReport", "validate_stage", "run_checks", "run_qa",
    "sample_probes", "core_validator_names", "open_stage", "capture_face", "default_jobs", "ENGINE_FACE",
    "DEFAULT_RESOLUTION", "DEFAULT_QA_SAMPLE",
]
