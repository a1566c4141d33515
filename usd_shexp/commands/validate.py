"""``usd-shexp validate STAGE``: options, summary and exit code over
:func:`usd_shexp.usd.validate.validate_stage` (which does the work)."""

from __future__ import annotations

import argparse
import json
import os
import sys

from ..cli import UsageError

EPILOG = """exit codes: 0 all good; 1 validation errors (or warnings with --strict) or a failed
QA threshold; 2 usage or I/O error (the stage does not open, an output is not writable).

QA thresholds apply to the aggregate over all probes checked: at every alpha the
geometric-mean MSE ratio SHE / split-sum must be <= --max-mse-ratio, and SHE must
have the lower MSE in at least --min-win-rate of the cases."""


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
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("stage", help="stage to validate (never modified)")
    p.add_argument("--no-qa", action="store_true", help="run the checks only, no reflection QA")
    p.add_argument("--qa-sample", type=int, default=None, metavar="K",
                   help="QA a deterministic sample of at most K probes (default: all)")
    p.add_argument("--seed", type=int, default=0, help="seed of the --qa-sample selection")
    p.add_argument("--qa-resolution", type=int, default=32,
                   help="sphere-render pixels per side (method.md's protocol: 32)")
    p.add_argument("--splitsum-face", type=int, default=128,
                   help="cube face size when the split-sum baseline is built from the capture")
    p.add_argument("--splitsum-samples", type=int, default=1024,
                   help="GGX samples per texel when the split-sum baseline is built from the capture")
    p.add_argument("--max-mse-ratio", type=float, default=DEFAULT_MAX_MSE_RATIO,
                   help="fail when SHE / split-sum MSE ratio exceeds this at any alpha")
    p.add_argument("--min-win-rate", type=_fraction, default=DEFAULT_MIN_WIN_RATE,
                   help="fail when SHE wins fewer than this share of the QA cases")
    p.add_argument("--strict", action="store_true", help="count warnings as errors")
    p.add_argument("--geometry", action="store_true",
                   help="also check that no probe sits inside closed geometry (ray casts)")
    p.add_argument("--no-core", action="store_true", help="skip usd-core's own validators")
    p.add_argument("--fix", action="store_true",
                   help="apply the fixers of fixable findings into the layer given by -o (the stage is untouched)")
    p.add_argument("-o", "--output", help="with --fix: the new layer (it sublayers STAGE) that holds the fixes")
    p.add_argument("--report", metavar="DIR", help="write an HTML report with PNG images into DIR")
    p.add_argument("--report-probes", type=int, default=8, help="how many probes get images in the report")
    p.add_argument("--json", action="store_true", help="print the machine-readable report on stdout")
    p.set_defaults(func=run)


def _summary(report) -> str:
    lines = [str(f) for f in report.findings]
    for item in report.qa:
        if item.skipped:
            lines.append(f"QA skipped: <{item.path}>: {item.skipped}")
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
        f"{qa_done} QA'd; {report.timings.get('total_s', 0.0):.1f} s"
    )
    return "\n".join(lines)


def run(args) -> int:
    from ..thresholds import Thresholds
    from ..usd.validate import ValidateInputError, validate_stage

    if args.fix != bool(args.output):
        raise UsageError("--fix needs -o/--output (the layer that receives the fixes), and -o is only for --fix")
    if args.qa_sample is not None and args.qa_sample < 0:
        raise UsageError("--qa-sample must be >= 0")
    if args.qa_resolution < 4 or args.splitsum_face < 1 or args.splitsum_samples < 1 or args.report_probes < 0:
        raise UsageError("--qa-resolution must be >= 4, --splitsum-face and --splitsum-samples >= 1, "
                         "--report-probes >= 0")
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
            thresholds=thresholds,
            fix_output=args.output,
            resolution=args.qa_resolution,
            splitsum_face=args.splitsum_face,
            splitsum_samples=args.splitsum_samples,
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
