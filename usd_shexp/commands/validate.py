"""``usd-shexp validate STAGE``: options, summary and exit code over
:func:`usd_shexp.usd.validate.validate_stage` (which does the work)."""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile

from usd_shexp.qa.report_html import write_report
from usd_shexp.qa.thresholds import (
    DEFAULT_MAX_MSE_RATIOS,
    DEFAULT_MAX_MSE_RATIOS_UNLIT,
    DEFAULT_MIN_WIN_RATE,
    Thresholds,
)
from usd_shexp.usd.validate.settings import REPORT_RESOLUTION, QASettings
from usd_shexp.commands import UsageError, add_overwrite_option, add_settings

#: QA cost defaults, stated once in QASettings (a module without pxr, which ``--help`` should not wait for).
DEFAULT_QA_SAMPLE = QASettings().sample
DEFAULT_QA_RESOLUTION = QASettings().resolution

EPILOG = """exit codes:
  0  all good (warnings alone, e.g. ShExpNotBaked on a stage not baked yet, pass unless --strict)
  1  a validation error, a warning with --strict, or a failed QA threshold
  2  usage or I/O error: the stage does not open, --fix without -o, an output not writable,
     an output (-o, --report's files) that would replace a file the stage uses (a layer,
     texture, capture, MaterialX document; --overwrite-stage-files allows it, except over a layer for -o)

QA thresholds (on the same-lights comparison: split-sum given the probe's own disc lights):
  --max-mse-ratio R  for every probe QA'd and every alpha, its MSE ratio SHE / split-sum (geometric
                     mean over materials) must be <= R; default: per alpha, from distributions
                     measured on baked stages (docs/validation.md):
                     {ceilings}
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


def _ceilings() -> str:
    """The default ceilings, two lines of the epilog's table."""
    def line(table):
        return " ".join(f"{a:g}:{r:g}" for a, r in table.items())

    return (f"probes with disc lights     {line(DEFAULT_MAX_MSE_RATIOS)}\n"
            f"                     probes without lights       {line(DEFAULT_MAX_MSE_RATIOS_UNLIT)}")


def _fraction(text: str) -> float:
    value = float(text)
    if not 0.0 <= value <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return value


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "validate",
        help="check probe data with OpenUSD's validators and compare reflections with split-sum (for CI)",
        description="Validate a stage's SHE probes: UsdValidation checks (usd-core's and usd-shexp's) and "
        "reflection QA against the exact reference and the split-sum baseline.",
        epilog=EPILOG.format(ceilings=_ceilings()),
        formatter_class=_Formatter,
    )
    p.add_argument("stage", help="stage to validate (never modified)")
    p.add_argument("--no-qa", action="store_true", help="run the checks only, no reflection QA")
    add_settings(p, QASettings)  # --qa-sample, --seed, --qa-resolution, --splitsum-*, --jobs
    p.add_argument("--max-mse-ratio", type=float, default=None, metavar="R",
                   help="fail when a probe's SHE / split-sum MSE ratio (same lights) exceeds this at any alpha "
                        "(default: the per-alpha ceilings below)")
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
    p.add_argument("--report-size", type=int, default=REPORT_RESOLUTION, metavar="PX",
                   help="sphere size of the report's images (one view a probe, with its own reference)")
    p.add_argument("--report-frames", type=int, default=2, metavar="N",
                   help="with --report: render up to N of the stage's cameras (SHE, split-sum, reference; the framing "
                        "default when it has none) into the report's Frames section; 0: none (default: 2)")
    p.add_argument("--report-frame-size", nargs=2, type=int, default=(480, 270), metavar=("W", "H"),
                   help="size of those frames (default: 480 270; 1,024 reference pixels each)")
    p.add_argument("--json", action="store_true", help="print the machine-readable report on stdout")
    add_overwrite_option(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from usd_shexp.usd.validate.run import (  # pxr: not for --help
        ValidateInputError,
        format_summary,
        validate_stage,
    )

    if args.fix != bool(args.output):
        raise UsageError("--fix needs -o/--output (the layer that receives the fixes), and -o is only for --fix")
    settings = QASettings(args.qa_sample, args.seed, args.qa_resolution, args.splitsum_face, args.splitsum_samples,
                          args.jobs)
    problems = settings.problems() + (["--report-probes must be >= 0"] if args.report_probes < 0 else [])
    problems += [f"--report-size must be in [8, 1024], got {args.report_size}"] if not 8 <= args.report_size <= 1024 else []
    if args.report_frames < 0 or min(args.report_frame_size) < 16:
        problems.append("--report-frames must be >= 0 and --report-frame-size at least 16 x 16")
    if problems:
        raise UsageError("; ".join(problems))
    face = args.splitsum_face
    if face is not None and face & (face - 1):
        raise UsageError(f"--splitsum-face must be a power of two, got {face}")
    if args.max_mse_ratio is not None and args.max_mse_ratio <= 0:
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
            report_dir=args.report,
            overwrite_stage_files=args.overwrite_stage_files,
            render_resolution=args.report_size,
        )
        data = report.to_dict()
        if args.report:
            with tempfile.TemporaryDirectory(prefix="usd-shexp-frames-") as tmp:
                extra, data["frames"] = _frames(args, tmp)
                index = write_report(data, [p.render for p in report.qa if p.render is not None], args.report, extra)
    except ValidateInputError as exc:
        raise UsageError(str(exc)) from None
    except OSError as exc:
        raise UsageError(f"cannot write output: {exc}") from None
    print(format_summary(report), file=sys.stderr if args.json else sys.stdout)
    if args.report:
        print(f"report: {index}", file=sys.stderr)
    if args.json:
        json.dump(data, sys.stdout, indent=2)
        print()
    return report.exit_code


def _frames(args, folder: str) -> tuple[list, list]:
    """The report's camera frames (usd_shexp.usd.render_stage.report_frames), rendered into ``folder`` (write_report
    copies them from there); a stage or machine that cannot render them gets a note, not a failure."""
    if not args.report_frames:
        return [], []
    from usd_shexp.usd.render_stage import RenderError, report_frames  # GL: only with --report

    try:
        return report_frames(args.stage, folder, args.report_frames, tuple(args.report_frame_size))
    except RenderError as exc:
        print(f"report: no frames ({exc})", file=sys.stderr)
        return [], [{"skipped": str(exc)}]
