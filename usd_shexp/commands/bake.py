"""``usd-shexp bake STAGE -o OUT.usda``: options, progress bar and summary over
:func:`usd_shexp.usd.bake.bake_stage` (which does the work)."""

from __future__ import annotations

import argparse
import json
import sys

from usd_shexp.fitting.fit import PRESETS, FitSettings
from usd_shexp.usd.bake.options import BakeOptions
from usd_shexp.usd.diagnostics import classify
from usd_shexp.commands import UsageError, add_overwrite_option, add_settings

_D = FitSettings()  # the default preset, for --help

EPILOG = """exit codes: 0 every probe baked; 1 some probes failed (the others are written,
unless --strict) or a worker was lost (nothing written); 2 usage, input or I/O error
(stage does not open, no probes, output not writable or locked by another bake, the
output layer, its captures folder or journal would replace a file the stage uses
(--overwrite-stage-files allows that, except over one of the stage's layers),
scheduler unreachable, disk full mid-bake: temporary files are removed);
130 interrupted (nothing written).  An interrupted bake keeps its finished chunks
in .OUT.journal/: rerun with --incremental to continue.

Placement: a probe inside geometry (more than 25 % of 96 rays from it first hit a
back face; doubleSided prims have none) or on a surface is moved a short way to the
nearest free position, else it fails; a volume's grid points likewise, else dropped.
The output lists each volume's points kept, moved and dropped by reason; warnings are
one line per cause (every message is in --json)."""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "bake",
        help="find probes, capture their environments, fit SHE coefficients, write a probe layer",
        description="Bake the SHE probes of a stage into a new layer that sublayers it.",
        epilog=EPILOG,
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    p.add_argument("stage", help="input stage (never modified)")
    p.add_argument("-o", "--output", required=True, help="output layer (.usda/.usdc); captures go to <stem>_captures/")
    add_settings(p, BakeOptions)  # stated once, in BakeOptions' fields
    fit = p.add_argument_group(
        "fit", "the fit's settings (usd_shexp.fitting.fit.FitSettings): a preset, and overrides of its fields")
    fit.add_argument("--fit-preset", choices=sorted(PRESETS), default="default",
                     help="'default': the measured model and fit; 'talk': the HPG 2025 talk's model (Lp 4, Lq 2, "
                          "g_l = exp(-l(l+1) alpha/2), no tail factor)")
    fit.add_argument("--p-degree", type=int, default=argparse.SUPPRESS,
                     help=f"SH degree of the reflection term P (default: the preset's: {_D.p_degree} for 'default')")
    fit.add_argument("--q-degree", type=int, default=argparse.SUPPRESS,
                     help=f"SH degree of the half-reflection term Q (default: the preset's: {_D.q_degree})")
    fit.add_argument("--t-degree", type=int, default=argparse.SUPPRESS,
                     help=f"SH degree of the Fresnel-tail factor T, -1 for none (default: the preset's: {_D.t_degree})")
    fit.add_argument("--alpha-range", type=float, nargs=2, default=argparse.SUPPRESS, metavar=("LO", "HI"),
                     help=f"GGX alpha range the fit covers (default: the preset's: {_D.alpha_range})")
    fit.add_argument("--probe-lights", type=int, default=argparse.SUPPRESS, metavar="N",
                     help="brightest peaks of each capture kept on the probe as point lights, 0 for none "
                          f"(default: the preset's: {_D.lights}; docs/method.md)")
    fit.add_argument("--fit-samples", type=int, default=argparse.SUPPRESS,
                     help=f"(n, v, alpha) samples of the fit (default: the preset's: {_D.samples})")
    fit.add_argument("--target-face", type=int, default=argparse.SUPPRESS,
                     help="cube face the capture is resampled to (area-averaged) before the fit's target "
                          f"integrals (default: the preset's: {_D.target_face})")
    p.add_argument("--json", action="store_true", help="print a machine-readable summary on stdout")
    add_overwrite_option(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from usd_shexp.usd.bake import BakeInputError, bake_stage  # pxr: not for --help

    for name in ("p_degree", "q_degree", "t_degree", "alpha_range", "fit_samples", "target_face", "probe_lights"):
        setattr(args, name, getattr(args, name, None))  # None: the preset's value
    options = BakeOptions(
        capture=args.capture,
        capture_size=args.capture_size,
        bounces=args.bounces,
        supersample=args.supersample,
        fit_preset=args.fit_preset,
        p_degree=args.p_degree,
        q_degree=args.q_degree,
        t_degree=args.t_degree,
        alpha_range=None if args.alpha_range is None else tuple(args.alpha_range),
        seed=args.seed,
        fit_samples=args.fit_samples,
        target_face=args.target_face,
        probe_lights=args.probe_lights,
        chunk_size=args.chunk_size,
        jobs=args.jobs,
        strict=args.strict,
        time=args.time,
        incremental=args.incremental,
        scheduler=args.scheduler,
        separate_lights=args.separate_lights,
    )
    problems = options.problems() + [
        f"--{name.replace('_', '-')} must be >= 1, got {value}"
        for name, value in (("fit_samples", args.fit_samples), ("target_face", args.target_face))
        if value is not None and value < 1
    ] + ([f"--probe-lights must be >= 0, got {args.probe_lights}"] if (args.probe_lights or 0) < 0 else [])
    if problems:
        raise UsageError("; ".join(problems))
    bar = None

    def progress(result, done, total):
        nonlocal bar
        if bar is None:
            from tqdm import tqdm

            bar = tqdm(total=total, initial=done - 1, unit="probe", desc="bake", file=sys.stderr, disable=None)
        bar.set_postfix_str(result.path.rsplit("/", 1)[-1], refresh=False)
        bar.update(1)

    try:
        report = bake_stage(args.stage, args.output, options, progress=progress,
                            overwrite_stage_files=args.overwrite_stage_files)
    except BakeInputError as exc:
        raise UsageError(str(exc)) from None
    except ValueError as exc:  # invalid fit settings (degrees, sample count)
        raise UsageError(str(exc)) from None
    except KeyboardInterrupt:
        print("usd-shexp bake: interrupted; the output was not written; finished chunks are journaled: "
              "rerun with --incremental to continue", file=sys.stderr)
        return 130
    finally:
        if bar is not None:
            bar.close()
    for cause in report.diagnostics:  # one line per cause; every message is in --json
        print(f"usd-shexp bake: {cause.line()}", file=sys.stderr)
    for line in _failure_lines(report.failed):
        print(f"usd-shexp bake: failed: {line}", file=sys.stderr)
    out = sys.stderr if args.json else sys.stdout
    for line in _placement_lines(report):
        print(line, file=out)
    if args.json:
        json.dump(report.to_dict(), sys.stdout, indent=2)
        print()
    else:
        print(summary(report, args.incremental))
    return report.exit_code


def summary(report, incremental: bool) -> str:
    """The last line: probes baked, time, and the layer written or why nothing was."""
    if report.output:
        where = report.output
    elif report.interrupted:  # a worker was lost (report.aborted is set too)
        where = "nothing written (a worker was lost; finished chunks are journaled: rerun with --incremental)"
    elif report.aborted:
        where = "nothing written (--strict)"
    else:
        where = "nothing written"
    reused = sum(p.reused == "coefficients" for p in report.probes)
    note = f" ({reused} re-used)" if incremental else ""
    total_s = report.timings.get("total_s", 0.0)
    return f"baked {len(report.baked)}/{len(report.probes)} probes{note} in {total_s:.1f} s -> {where}"


def _failure_lines(failed) -> list[str]:
    """Failed probes, one line per reason (with a count and the first probe as the example)."""
    groups: dict[str, list] = {}
    for f in failed:
        groups.setdefault(classify(f.reason or "")[1], []).append(f)
    lines = []
    for items in groups.values():
        first = items[0]
        more = f" (and {len(items) - 1} more probe(s) for the same reason)" if len(items) > 1 else ""
        lines.append(f"{first.path}: {first.reason}{more}")
    return lines


def _placement_lines(report) -> list[str]:
    """Per volume: grid points kept, moved and dropped by reason; the authored probes that were moved."""
    lines = []
    for path, v in report.volumes.items():
        dropped = sum(v["dropped"].values())
        why = ", ".join(f"{n} {reason}" for reason, n in v["dropped"].items())
        lines.append(f"volume {path}: kept {v['kept']} of {v['grid']} grid points ({v['moved']} moved off geometry)"
                     + (f"; dropped {dropped}: {why}" if dropped else ""))
    moved = [p for p in report.moved if not p.generated]
    if moved:
        import math

        far = max(moved, key=lambda p: math.dist(p.moved_from, p.position))
        lines.append(f"moved {len(moved)} authored probe(s) off geometry (the layer records where they were authored),"
                     f" at most {math.dist(far.moved_from, far.position):.4g} stage units: e.g. {far.path}")
    return lines
