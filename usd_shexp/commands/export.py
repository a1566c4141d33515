"""``usd-shexp export STAGE -o DIR``: a stage's baked probes as an engine bundle.

Parses options and calls :func:`usd_shexp.usd.export_stage.export_stage`;
the format is docs/engine.md."""

from __future__ import annotations

import json

from usd_shexp.commands import UsageError, add_overwrite_option

EPILOG = """Writes DIR/probes.shexp (the probe buffer), DIR/probes.json (the manifest),
DIR/dfg.f32 and DIR/dfg.exr (the DFG table) and DIR/shexp.glsl (the reference decoder),
all at once: on any error nothing is written.  Exit codes: 0 written; 2 usage or input
error (stage does not open, no baked probes, unbaked probes, output not writable, a
bundle file would replace a file the stage uses; --overwrite-stage-files allows that)."""


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "export",
        help="write a stage's baked probes as an engine bundle (buffer, manifest, DFG table, GLSL)",
        description="Export every baked probe of a stage (authored probes and probe volumes) as a "
        "little-endian probe buffer an engine loads as is, with its manifest, the DFG table and the "
        "reference GLSL decoder (docs/engine.md).",
        epilog=EPILOG,
    )
    p.add_argument("stage", help="stage with baked probes, e.g. the layer usd-shexp bake wrote (never modified)")
    p.add_argument("-o", "--output", required=True, metavar="DIR", help="output folder (created if needed)")
    p.add_argument("--dtype", choices=("float16", "float32"), default="float16",
                   help="scalar type of the coefficients (default: float16)")
    p.add_argument("--per-probe-lights", action="store_true",
                   help="keep each record's own light rows (layout version 2) instead of one shared light table "
                   "(version 3: each source drawn once per pixel in a blend; docs/engine.md)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    add_overwrite_option(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from usd_shexp.usd.export_stage import ExportError, export_stage  # pxr: not for --help

    try:
        summary = export_stage(args.stage, args.output, dtype=args.dtype,
                               overwrite_stage_files=args.overwrite_stage_files,
                               shared_lights=not args.per_probe_lights)
    except ExportError as exc:
        raise UsageError(str(exc)) from None
    if args.json:
        print(json.dumps(summary.to_dict(), indent=2))
    else:
        grids = ", ".join(f"{v['prim']} {'x'.join(map(str, v['dims']))} ({v['probes']} probes)" for v in summary.volumes)
        print(f"exported {summary.probes} probes ({summary.authored} authored"
              + (f"; volumes {grids}" if grids else "") + f") as {summary.dtype}, "
              f"{summary.record_stride} bytes per probe, {summary.binary_bytes} bytes -> {summary.output}")
    return 0
