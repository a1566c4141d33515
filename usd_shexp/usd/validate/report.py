"""What ``usd-shexp validate`` reports: :class:`ValidationReport` (the ``--json`` output) and its parts.

:class:`ProbeQA` is one probe's reflection QA (or why it was skipped);
:class:`ValidationReport` holds the findings, the QA, the thresholds' verdict
and the fixes, and decides the exit code (0 all good, 1 an error finding, a
warning with ``strict``, or a failed threshold); :class:`ValidateInputError`
is the CLI's exit 2.  Filled in by :func:`usd_shexp.usd.validate.validate_stage`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np

from usd_shexp import __version__
from usd_shexp.qa import protocol as qa
from usd_shexp.qa.thresholds import Thresholds
from usd_shexp.usd.validate.check_runner import validator_family
from usd_shexp.usd.validate.findings import SEVERITIES
from usd_shexp.usd.probe_io import P, Q

#: Why a probe has no QA when neither coefficient array holds anything.
NOT_BAKED = f"not baked ({P} and {Q} are empty)"
#: ``ProbeQA.same_lights`` of a probe without disc lights: its two comparisons are one.
NO_LIGHTS = "no probe lights: the same as end to end"


class ValidateInputError(Exception):
    """The stage (or an output path) cannot be used at all: the CLI's exit code 2."""


@dataclass
class ProbeQA:
    """QA of one probe: the :class:`usd_shexp.qa.protocol.QAResult`, its summaries, bytes; or why it was skipped.

    ``summary``: SHE against the end-to-end baseline (``splitsum``, the chain of
    the full capture); ``summary_same_lights``: against split-sum with the same
    lights (:mod:`usd_shexp.usd.validate.lights`, ``splitsum_same_lights`` in
    the result; the same numbers when ``lights`` is 0); ``same_lights`` says
    how that baseline was made; ``lights_reproduced``: whether redoing the split
    found the probe's lights (None without lights).
    """

    path: str
    capture: str | None = None
    splitsum: str | None = None  # "authored: <file>" or "built from the capture"
    splitsum_face: int | None = None  # face of the chain QA compared with
    capture_key: str | None = None  # sha256 prefix of the capture's pixels (identical captures share it)
    result: qa.QAResult | None = None
    summary: dict | None = None  # end to end
    summary_same_lights: dict | None = None
    lights: int = 0  # the probe's disc lights
    same_lights: str | None = None
    lights_reproduced: bool | None = None
    bytes: dict = field(default_factory=dict)
    skipped: str | None = None
    seconds: float = 0.0
    render: object = field(default=None, repr=False)  # preview.ProbeRender for the HTML report

    def to_dict(self) -> dict:
        out = {k: v for k, v in asdict(self).items() if k not in ("result", "render")}
        out["mse"] = self.result.to_dict() if self.result else None
        return out


@dataclass
class ValidationReport:
    """Everything :func:`validate_stage` found; :meth:`to_dict` is the ``--json`` output."""

    stage: str
    findings: list = field(default_factory=list)  # validators.Finding
    set_apart: list = field(default_factory=list)  # scope.SetApart: reported, not counted (without --all)
    route: str = ""  # "UsdValidation registry" or "direct (…)"
    core_validators: list = field(default_factory=list)
    probes: int = 0
    baked: int = 0
    volumes: int = 0
    qa: list = field(default_factory=list)  # ProbeQA
    qa_settings: dict = field(default_factory=dict)
    aggregate: dict | None = None  # end to end
    aggregate_same_lights: dict | None = None
    bytes: dict = field(default_factory=dict)
    thresholds: Thresholds = field(default_factory=Thresholds)
    threshold_failures: list = field(default_factory=list)
    fixed: list = field(default_factory=list)
    fix_output: str | None = None
    timings: dict = field(default_factory=dict)

    def count(self, severity: str) -> int:
        return sum(1 for f in self.findings if f.severity == severity)

    def families(self) -> dict:
        """Finding counts by validator family and severity: ``{family: {"error": n, ...}}``, sorted."""
        out: dict = {}
        for f in self.findings:
            family = validator_family(f.validator)
            out.setdefault(family, {s: 0 for s in SEVERITIES})[f.severity] += 1
        return dict(sorted(out.items()))

    @property
    def exit_code(self) -> int:
        """0 all good; 1 an error finding (or a warning with ``strict``) or a failed threshold."""
        bad = self.count("error") + (self.count("warning") if self.thresholds.strict else 0)
        return 1 if bad or self.threshold_failures else 0

    def to_dict(self) -> dict:
        return {
            "stage": self.stage,
            "version": __version__,
            "exit_code": self.exit_code,
            "route": self.route,
            "counts": {s: self.count(s) for s in SEVERITIES},
            "families": self.families(),
            "findings": [f.to_dict() for f in self.findings],
            "set_apart": [a.to_dict() for a in self.set_apart],
            "core_validators": list(self.core_validators),
            "probes": self.probes,
            "baked": self.baked,
            "volumes": self.volumes,
            "qa_settings": dict(self.qa_settings),
            "qa": [p.to_dict() for p in self.qa],
            "aggregate": self.aggregate,
            "aggregate_same_lights": self.aggregate_same_lights,
            "bytes": self.bytes,
            "thresholds": {**asdict(self.thresholds), "ceilings": {
                "lights": [self.thresholds.ceiling(a, True) for a in qa.QA_ALPHAS],
                "no_lights": [self.thresholds.ceiling(a, False) for a in qa.QA_ALPHAS]}},
            "threshold_failures": list(self.threshold_failures),
            "fixed": [f.to_dict() for f in self.fixed],
            "fix_output": self.fix_output,
            "timings": dict(self.timings),
        }



def bytes_summary(items: list[ProbeQA]) -> dict:
    done = [p for p in items if p.bytes]
    if not done:
        return {}
    keys = done[0].bytes.keys()
    return {k: {"per_probe_mean": float(np.mean([p.bytes[k] for p in done])), "total": int(sum(p.bytes[k] for p in done))}
            for k in keys}


def _ratios(agg: dict) -> str:
    return "  ".join(f"{a:g}:{r:.3g}" for a, r in zip(agg["alphas"], agg["ratio"]))


def _comparison_lines(report: ValidationReport) -> list[str]:
    """The QA numbers: with the same lights and end to end, or one line when no probe QA'd has lights."""
    agg, same = report.aggregate, report.aggregate_same_lights
    if not agg:
        return []
    done = [p for p in report.qa if p.result is not None]
    lit = [p for p in done if p.lights]
    if not lit or not same:
        return [f"QA over {agg['cases']} cases: SHE / split-sum MSE ratio by alpha  {_ratios(agg)}  "
                "(no probe lights: same lights = end to end)",
                f"QA: SHE wins {agg['win_share']:.1%} of the cases"]
    lines = [
        f"QA over {agg['cases']} cases ({len(lit)} of {len(done)} probe(s) with disc lights), SHE / split-sum "
        "MSE ratio by alpha:",
        f"  same lights (split-sum of the capture with the same peaks split off, plus the same disc lights; the gate "
        f"reads this): {_ratios(same)}; SHE wins {same['win_share']:.1%}",
        f"  end to end (split-sum of the full capture): {_ratios(agg)}; SHE wins {agg['win_share']:.1%}",
    ]
    off = [p.path for p in lit if p.lights_reproduced is False]
    if off:
        lines.append(f"QA: redoing the split does not give the disc lights of {len(off)} probe(s) (first <{off[0]}>): "
                     "their same-lights split-sum is not of the residual their fit saw")
    return lines


def _qa_done(report: ValidationReport) -> bool:
    return any(p.result is not None for p in report.qa)


def format_summary(report: ValidationReport) -> str:
    """The human-readable summary ``usd-shexp validate`` prints: findings by family, QA, bytes, verdict."""
    lines = []
    families = report.families()
    for family, counts in families.items():  # grouped by validator family
        lines.append(f"{family}: {counts['error']} error(s), {counts['warning']} warning(s)")
        lines += [f"  {f}" for f in report.findings if validator_family(f.validator) == family]
    if report.set_apart:
        lines.append(f"set apart (reported, not counted; --all counts them): {len(report.set_apart)} finding(s)")
        lines += [f"  {a.finding} [{a.reason}]" for a in report.set_apart]
    skipped = {}
    for item in report.qa:
        if item.skipped and (report.baked or item.skipped != NOT_BAKED):  # nothing baked: one line below says so
            skipped.setdefault(item.skipped, []).append(item.path)
    for reason, paths in skipped.items():
        shown = ", ".join(f"<{p}>" for p in paths[:3]) + (f" and {len(paths) - 3} more" if len(paths) > 3 else "")
        lines.append(f"QA skipped {len(paths)} probe(s): {reason}: {shown}")
    settings = report.qa_settings
    if settings and not report.baked:
        volumes = f" and {report.volumes} probe volume(s)" if report.volumes else ""
        lines.append(f"QA: nothing to compare: none of the {report.probes} authored probe(s){volumes} is baked; "
                     f"run `usd-shexp bake {report.stage} -o OUT.usda` and validate OUT.usda")
    elif settings:
        every = "all" if settings["sampled"] == settings["candidates"] else "a sample of"
        lines.append(
            f"QA: {every} {settings['sampled']} of {settings['candidates']} baked probe(s) "
            f"({settings.get('captures', 0)} distinct capture(s)), spheres {settings['resolution']} px, "
            f"built split-sum face {settings['splitsum_face']}, {settings['jobs']} job(s)"
        )
        for src, lt in settings.get("separated_lights", {}).items():  # bake --separate-lights
            lines.append(f"QA: with the same light separation for both methods: {lt.get('kind')} light of <{src}> "
                         f"(angle {lt.get('angle', 0):.3g} deg) kept out of the captures")
    lines += _comparison_lines(report)
    if report.bytes:
        b = {k: v["per_probe_mean"] for k, v in report.bytes.items()}
        lines.append(
            "bytes per probe: SHE {she_float32:.0f} (float32) / {she_float16:.0f} (float16); "
            "split-sum {splitsum_bc6h:.0f} (BC6H) / {splitsum_rgba16f:.0f} (RGBA16F)".format(**b)
        )
    if settings and report.baked and _qa_done(report):
        lines.append(f"QA gate: each probe's same-lights MSE ratio at most {report.thresholds.describe()}; SHE wins at "
                     f"least {report.thresholds.min_win_rate:.0%} of the same-lights cases")
    lines += [f"QA threshold failed: {m}" for m in report.threshold_failures]
    if report.fixed:
        lines.append(f"fixed {len(report.fixed)} finding(s) -> {report.fix_output}")
    counts = {s: report.count(s) for s in ("error", "warning")}
    qa_done = sum(1 for p in report.qa if p.result is not None)
    verdict = "FAILED" if report.exit_code else "ok"
    lines.append(
        f"{verdict}: {counts['error']} error(s), {counts['warning']} warning(s); {report.probes} probe(s), "
        f"{report.baked} baked, {qa_done} QA'd; {report.timings.get('total_s', 0.0):.1f} s"
    )
    return "\n".join(lines)


__all__ = ["ValidateInputError", "ProbeQA", "ValidationReport", "NOT_BAKED", "bytes_summary", "format_summary"]
