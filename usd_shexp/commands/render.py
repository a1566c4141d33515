"""``usd-shexp render STAGE -o DIR``: a camera's frame shaded with SHE, split-sum and a per-pixel reference.

Parses options and calls :func:`usd_shexp.usd.render_stage.render_stage`;
what is drawn and measured is docs/render.md."""

from __future__ import annotations

import json

from usd_shexp.commands import UsageError

EPILOG = """Writes DIR/she, splitsum, reference, error_she and error_splitsum as .exr (linear) and .png
(one exposure for all), DIR/samples.npz (the sampled pixels) and DIR/render.json (statistics and timings),
all at once: on any error nothing is written.  Needs moderngl (pip install 'usd-shexp[render]') and a
headless EGL OpenGL 4.3 context (Mesa llvmpipe, or a GPU).  Exit codes: 0 written; 2 usage or input error
(stage does not open, no baked probes, a camera path that is not a camera, a camera that sees no geometry,
no moderngl or EGL context, output not writable)."""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "render",
        help="render a stage's camera view with SHE, split-sum and a per-pixel reference; report their errors",
        description="Rasterise the stage's meshes from a camera and shade the specular term per pixel from the "
        "exported probe buffer through the exported decoder (volume and influence blend as an engine does), "
        "the same frame with split-sum chains prefiltered from the probes' captures, and a reference for a "
        "sample of pixels captured at each pixel's own surface point (docs/render.md).",
        epilog=EPILOG,
    )
    p.add_argument("stage", help="stage with baked probes, e.g. the layer usd-shexp bake wrote (never modified)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder (created if needed)")
    p.add_argument("--camera", metavar="PRIM", help="a UsdGeomCamera prim path (default: the layer's bound camera, "
                   "else the first camera, else a framing view of the whole stage)")
    p.add_argument("--size", nargs=2, type=int, default=(1280, 720), metavar=("W", "H"),
                   help="frame size in pixels (default: 1280 720)")
    p.add_argument("--reference-samples", type=int, default=4096, metavar="N",
                   help="pixels that get a reference (all covered pixels when fewer; default: 4096)")
    p.add_argument("--reference-face", type=int, default=32, metavar="F",
                   help="cube face of each reference capture (default: 32)")
    p.add_argument("--dtype", choices=("float16", "float32"), default="float16",
                   help="scalar type of the exported probe buffer the frame reads (default: float16)")
    p.add_argument("--repeats", type=int, default=1, help="timed draws of each shading pass (median reported)")
    p.add_argument("-j", "--jobs", type=int, default=2, help="threads of the reference captures (default: 2)")
    p.add_argument("--json", action="store_true", help="print the statistics and timings as JSON on stdout")
    p.set_defaults(func=run)


def run(args) -> int:
    from usd_shexp.usd.render_stage import ReferenceSettings, RenderError, render_stage  # pxr, GL: not for --help

    if args.reference_face < 1 or args.repeats < 1 or args.jobs < 1:
        raise UsageError("--reference-face, --repeats and --jobs must be >= 1")
    try:
        result = render_stage(args.stage, args.output, camera=args.camera, size=tuple(args.size),
                              reference_samples=args.reference_samples, dtype=args.dtype, repeats=args.repeats,
                              reference=ReferenceSettings(face_size=args.reference_face, jobs=args.jobs))
    except RenderError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(result.summary(), indent=2))
    else:
        s, d = result.statistics, result.statistics["by_distance"]

        def fmt(x):
            return "-" if x is None else f"{x:.4g}"

        print(f"rendered {result.she.shape[1]} x {result.she.shape[0]} ({s['covered_pixels']} pixels covered, "
              f"{s['reference_pixels']} with a reference) -> {result.output}")
        for name, g in (("all", s), ("at a probe", d["at_probe"]), ("between probes", d["between_probes"])):
            print(f"  {name:15s} {g['pixels']:6d} px  relative MSE SHE {fmt(g['she'])}  split-sum {fmt(g['splitsum'])}"
                  f"  ratio {fmt(g['ratio'])}  SHE closer {fmt(g['she_closer'])}")
        t = result.timings
        print(f"  SHE pass {t['she_pass_s']:.3f} s, split-sum pass {t['splitsum_pass_s']:.3f} s, "
              f"reference {t['reference_capture_s'] + t['reference_quadrature_s']:.1f} s, total {t['total_s']:.1f} s")
    return 0
