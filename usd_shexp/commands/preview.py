"""``usd-shexp preview STAGE [--prim PATH ...] -o preview.png``: the sphere strips of
:mod:`usd_shexp.qa.preview` for a stage's probes, without usdview.  The work is
:func:`usd_shexp.usd.inspect.render_prims` and :func:`usd_shexp.qa.preview.compose`."""

from __future__ import annotations

import json
import sys

from usd_shexp.envmap.capture_cache import ArrayCache, default_dir
from usd_shexp.qa.preview import VIEWS, compose, format_error_table, legend_path, view_samples, write_png
from usd_shexp.qa.preview_captures import precompute
from usd_shexp.task_pool import default_jobs
from usd_shexp.qa.protocol import MATERIALS, QA_ALPHAS
from usd_shexp.usd.stage_files import check_outputs
from usd_shexp.usd.stage_io import open_stage
from usd_shexp.commands import UsageError, add_overwrite_option

EPILOG = """Writes the PNG and, beside it, a JSON legend (<stem>.json: tile positions,
exposures, error numbers).  Exit codes: 0 every requested probe previewed; 1 some
probes could not be read (the others are in the preview) or a capture could not be
loaded; 2 usage or input error (stage does not open, a --prim is not a probe, no
probes, output not writable, the PNG or its legend is a file the stage uses: a
texture, a layer, a capture; --overwrite-stage-files allows that)."""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "preview",
        help="render sphere strips of probes across roughness into a PNG",
        description="Render, per probe, spheres across GGX alpha for a dielectric and gold: the SHE "
        "reconstruction and, for probes with a capture, the exact reference and the split-sum baseline "
        "with their per-alpha error numbers.",
        epilog=EPILOG,
    )
    p.add_argument("stage", help="input stage (never modified)")
    p.add_argument("--prim", action="append", default=None, metavar="PATH",
                   help="probe prim (or a prim above probes) to preview; repeatable (default: every probe)")
    p.add_argument("-o", "--output", required=True, help="output PNG")
    p.add_argument("--alpha", type=float, action="append", default=None,
                   help="GGX alpha of a column; repeatable (default: the QA alphas 0.25 ... 1.0)")
    p.add_argument("--material", action="append", choices=("dielectric", "gold"), default=None,
                   help="material rows; repeatable (default: both)")
    p.add_argument("--resolution", type=int, default=96, help="sphere size in pixels (default: 96)")
    p.add_argument("--view", choices=tuple(VIEWS), default="+z", help="camera side of the orthographic view (default: +z)")
    p.add_argument("--exposure", type=float, default=None,
                   help="exposure in stops for every tile (default: automatic per probe and material)")
    p.add_argument("--no-reference", action="store_true", help="SHE rows only, even for probes with a capture")
    p.add_argument("--splitsum-face", type=int, default=None,
                   help="face size of the split-sum baseline (default: the capture's own face, at most 128; "
                   "128 is the method's full chain, a 128 chain from a 64-face capture only upsamples it)")
    p.add_argument("--splitsum-samples", type=int, default=1024, help="GGX samples per texel of the split-sum baseline (default: 1024)")
    p.add_argument("--no-cache", action="store_true",
                   help="do not read or write the on-disk cache of per-capture work (reference terms, split-sum "
                   "levels; keyed by the capture's pixels, in $USD_SHEXP_CACHE_DIR, else $XDG_CACHE_HOME/usd-shexp, "
                   "else ~/.cache/usd-shexp)")
    p.add_argument("-j", "--jobs", type=int, default=None,
                   help="threads for the per-capture work, the compiled reference quadrature and prefilter "
                        "(default: one per CPU)")
    p.add_argument("--time", type=float, default=None, help="time code (default: the default time)")
    p.add_argument("--json", action="store_true", help="print the legend (layout, exposures, errors) on stdout")
    add_overwrite_option(p)
    p.set_defaults(func=run)


def _probe_prims(stage, args, inspect) -> list:
    if not args.prim:
        probes = inspect.find_probe_prims(stage)
        if not probes:
            raise UsageError(f"{args.stage}: no prim has ShExpLightProbeAPI applied; nothing to preview")
        return probes
    prims = []
    for path in args.prim:
        prim = stage.GetPrimAtPath(path) if path.startswith("/") else None
        if not prim:
            raise UsageError(f"{args.stage}: --prim {path}: no such prim (give an absolute prim path)")
        if not inspect.probes_in_selection([prim]):
            raise UsageError(f"{args.stage}: --prim {path}: neither a probe nor above one (no ShExpLightProbeAPI)")
        prims.append(prim)
    return inspect.probes_in_selection(prims)


def run(args) -> int:
    from pxr import Usd

    from usd_shexp.usd import inspect  # pxr: not for --help

    alphas = tuple(args.alpha) if args.alpha else QA_ALPHAS
    if any(not 0.0 < a <= 1.0 for a in alphas):
        raise UsageError(f"--alpha must be in (0, 1], got {list(alphas)}")
    if args.resolution < 8 or args.resolution > 1024:
        raise UsageError(f"--resolution must be in [8, 1024], got {args.resolution}")
    if (args.splitsum_face is not None and args.splitsum_face < 1) or args.splitsum_samples < 1:
        raise UsageError("--splitsum-face and --splitsum-samples must be >= 1")
    if not args.output.lower().endswith(".png"):
        raise UsageError(f"-o {args.output}: the preview is a PNG; name a .png file")
    materials = {m: MATERIALS[m] for m in dict.fromkeys(args.material or MATERIALS)}
    stage = open_stage(args.stage, UsageError)
    check_outputs(stage, [args.output, str(legend_path(args.output))], overwrite=args.overwrite_stage_files,
                  error=UsageError)  # before the renders: nothing is written over a file the stage uses
    prims = _probe_prims(stage, args, inspect)
    time = Usd.TimeCode.Default() if args.time is None else Usd.TimeCode(args.time)
    cache = ArrayCache(None if args.no_cache else default_dir())
    if not args.no_reference:  # the captures' work first, spread over processes; rendering finds it cached
        envs = []
        for prim in prims:
            try:
                env = inspect.load_capture(prim, time)
            except ValueError:
                env = None  # render_prims reports it
            if env is not None:
                envs.append(env)
        precompute(envs, cache, view_samples(args.resolution, args.view), args.view, alphas,
                   face=args.splitsum_face, samples=args.splitsum_samples,
                   jobs=default_jobs() if args.jobs is None else max(1, args.jobs), progress=True)
    renders, bad = inspect.render_prims(
        prims, reference=not args.no_reference, progress=True, time=time, alphas=alphas, materials=materials,
        resolution=args.resolution, view=args.view, splitsum_face=args.splitsum_face,
        splitsum_samples=args.splitsum_samples, cache=cache,
    )
    for b in bad:
        print(f"usd-shexp preview: failed: {b}", file=sys.stderr)
    if not renders:
        print("usd-shexp preview: no probe could be read; nothing written", file=sys.stderr)
        return 1
    preview = compose(renders, exposure=args.exposure)
    try:
        write_png(preview, args.output)
    except OSError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        json.dump({**preview.legend(), "failed": [b.__dict__ for b in bad]}, sys.stdout, indent=2)
        print()
    else:
        print(format_error_table(renders))
        print(f"previewed {len(renders)} probe{'s' if len(renders) != 1 else ''} -> {args.output} "
              f"(legend {legend_path(args.output)})")
    return 1 if bad else 0
