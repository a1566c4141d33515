"""``usd-shexp validate STAGE``: options, summary and exit code over
:func:`usd_shexp.usd.validate.validate_stage` (which does the work)."""

from __future__ import annotations

import argparse
import json
import os
import sys

from . import UsageError

#: QA cost defaults; the same numbers as usd_shexp.usd.validate's (a test keeps them equal;
#: that module imports pxr, which ``--help`` should not wait for).
DEFAULT_QA_SAMPLE = 4
DEFAULT_QA_RESOLUTION = 16

EPILOG = """exit codes:
  0  all good (warnings alone, e.g. ShExpNotBaked on a stage not baked yet, pass unless --strict)
  1  a validation error, a warning with --strict, or a failed QA threshold
  2  usage or I/O error: the stage does not open, --fix without -o, an output not writable

QA thresholds (on the aggregate over every probe QA'd):
  --max-mse-ratio R  at every alpha the geometric-mean MSE ratio SHE / split-sum must be <= R
  --min-win-rate W   SHE must have the lower MSE in at least a share W of the cases

QA cost (defaults sized for CI; the full protocol of method.md is
--qa-sample 0 --qa-resolution 32 --splitsum-face 128, as the benchmarks run it):
  --qa-sample K      QA the K probes with the smallest sha256(seed:path) among the baked,
                     error-free ones (deterministic; 0: all)
  --qa-resolution R  sphere-render pixels per side; the reference costs ~R^2
  --splitsum-face F  face of the split-sum chain built from a capture; default: the capture's
                     own face (at most 128; a larger chain would only upsample it); bytes
                     are reported for the engine's 128 chain either way
  identical captures share one reference and one chain; -j spreads captures over processes"""


class _Formatter(argparse.ArgumentDefaultsHelpFormatter, argparse.RawDescriptionHelpFormatter):
    """Option defaults in the help (but no "default: None"); the epilog's tables as written."""

    def _get_help_string(self, action):
        return action.help if action.default is None else super()._get_help_string(action)


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def register(subparsers) -> None:
    from ..thresholds import DEFAULT_MAX_MSE_RATIO, DEFAULT_MIN_WIN_RATE

    p = subparsers.add_parser(
        "validate",
        help="check probe data with OpenUSD's validators and compare reflections with split-sum (for CI)",
        description="Validate a stage's SHE probes: UsdValidation checks (usd-core's and usd-shexp's) and "
        "reflection QA against the exact reference and the split-sum baseline.",
        epilog=EPILOG,
        formatter_class=_Formatter,
    )
    p.add_argument("stage", help="stage to validate (never modified)")
    p.add_argument("--no-qa", action="store_true", help="run the checks only, no reflection QA")
    p.add_argument("--qa-sample", type=int, default=DEFAULT_QA_SAMPLE, metavar="K",
                   help="QA a deterministic sample of at most K baked probes (0: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the --qa-sample selection")
    p.add_argument("--qa-resolution", type=int, default=DEFAULT_QA_RESOLUTION, metavar="R",
                   help="sphere-render pixels per side (method.md's protocol: 32)")
    p.add_argument("--splitsum-face", type=int, default=None, metavar="F",
                   help="cube face of the split-sum chain built from a capture (default: the capture's own, <= 128)")
    p.add_argument("--splitsum-samples", type=int, default=1024, metavar="N",
                   help="GGX samples per texel when the split-sum baseline is built from the capture")
    p.add_argument("-j", "--jobs", type=int, default=None, metavar="N",
                   help="worker processes for the per-capture QA work (default: one per CPU; 0 or 1: this process)")
    p.add_argument("--max-mse-ratio", type=float, default=DEFAULT_MAX_MSE_RATIO, metavar="R",
                   help="fail when SHE / split-sum MSE ratio exceeds this at any alpha")
    p.add_argument("--min-win-rate", type=_fraction, default=DEFAULT_MIN_WIN_RATE, metavar="W",
                   help="fail when SHE wins fewer than this share of the QA cases")
    p.add_argument("--strict", action="store_true", help="count warnings as errors")
    p.add_argument("--geometry", action="store_true",
                   help="also check that no probe sits inside closed geometry (ray casts)")
    p.add_argument("--no-core", action="store_true", help="skip usd-core's validators (run usd-shexp's only)")
    p.add_argument("--all", dest="every", action="store_true",
                   help="run every registered validator, as usdchecker would (shading, physics, ...); by default "
                        "only usd-shexp's and the core checks the probes depend on (composition, stage metadata, "
                        "probes' unresolvable dependencies)")
    p.add_argument("--fix", action="store_true",
                   help="apply the fixers of fixable findings into the layer given by -o (the stage is untouched)")
    p.add_argument("-o", "--output", help="with --fix: the new layer (it sublayers STAGE) that holds the fixes")
    p.add_argument("--report", metavar="DIR", help="write an HTML report with PNG images into DIR")
    p.add_argument("--report-probes", type=int, default=8, metavar="N", help="how many probes get images in the report")
    p.add_argument("--json", action="store_true", help="print the machine-readable report on stdout")
    p.set_defaults(func=run)


def _summary(report) -> str:
    from ..usd.validate import NOT_BAKED, validator_family

    lines = []
    families = report.families()
    for family, counts in families.items():  # grouped by validator family
        lines.append(f"{family}: {counts['error']} error(s), {counts['warning']} warning(s)")
        lines += [f"  {f}" for f in report.findings if validator_family(f.validator) == family]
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
    agg = report.aggregate
    if agg:
        ratios = "  ".join(f"{a:g}:{r:.3g}" for a, r in zip(agg["alphas"], agg["ratio"]))
        lines.append(f"QA over {agg['cases']} cases: SHE / split-sum MSE ratio by alpha  {ratios}")
        lines.append(f"QA: SHE wins {agg['win_share']:.1%} of the cases")
    if report.bytes:
        b = {k: v["per_probe_mean"] for k, v in report.bytes.items()}
        lines.append(
            "bytes per probe: SHE {she_float32:.0f} (float32) / {she_float16:.0f} (float16); "
            "split-sum {splitsum_bc6h:.0f} (BC6H) / {splitsum_rgba16f:.0f} (RGBA16F)".format(**b)
        )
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


def run(args) -> int:
    from ..thresholds import Thresholds
    from ..usd.validate import ValidateInputError, validate_stage

    if args.fix != bool(args.output):
        raise UsageError("--fix needs -o/--output (the layer that receives the fixes), and -o is only for --fix")
    if args.qa_sample < 0 or (args.jobs is not None and args.jobs < 0):
        raise UsageError("--qa-sample and --jobs must be >= 0")
    face = args.splitsum_face
    if face is not None and (face < 1 or face & (face - 1)):
        raise UsageError(f"--splitsum-face must be a power of two, got {face}")
    if args.qa_resolution < 4 or args.splitsum_samples < 1 or args.report_probes < 0:
        raise UsageError("--qa-resolution must be >= 4, --splitsum-samples >= 1, --report-probes >= 0")
    if args.max_mse_ratio <= 0:
        raise UsageError("--max-mse-ratio must be > 0")
    if args.report and os.path.exists(args.report) and not os.path.isdir(args.report):
        raise UsageError(f"--report {args.report}: exists and is not a folder")
    thresholds = Thresholds(args.max_mse_ratio, args.min_win_rate, args.strict)
    try:
        report = validate_stage(
            args.stage,
            qa_enabled=not args.no_qa,
            qa_sample=args.qa_sample,
            seed=args.seed,
            geometry=args.geometry,
            core=not args.no_core,
            every=args.every,
            thresholds=thresholds,
            fix_output=args.output,
            resolution=args.qa_resolution,
            splitsum_face=args.splitsum_face,
            splitsum_samples=args.splitsum_samples,
            jobs=args.jobs,
            renders=args.report_probes if args.report else 0,
            progress=True,
        )
        if args.report:
            from ..report_html import write_report

            index = write_report(report.to_dict(), [p.render for p in report.qa if p.render is not None], args.report)
    except ValidateInputError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot write output: {exc}") from None
    print(_summary(report), file=sys.stderr if args.json else sys.stdout)
    if args.report:
        print(f"report: {index}", file=sys.stderr)
    if args.json:
        json.dump(report.to_dict(), sys.stdout, indent=2)
        print()
    return report.exit_code
