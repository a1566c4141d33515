"""What a smaller coefficient encoding would cost in quality: the QA protocol on rounded probes (issue 23).

Usage:  python benchmarks/bench_precision.py [--hdri DIR] [--preset default] [--bits 6,8,10] [--cache DIR] [--json]

On llvmpipe a probe's time is its coefficient loads (docs/engine.md, "Second pass"), so the one
lever on the default's cost against the talk preset's that is not a smaller model is fewer bytes
for the blocks the talk's model lacks.  For every HDRI in DIR (default samples/hdri) the face-64
capture a bake writes is fitted once with ``--preset``, and the sphere-render protocol of
bench_core.py (14 views, 32 pixels, 6 alphas, dielectric and gold) is run on:

* ``float16``: the probe as the float16 engine buffer stores it (the reference of this table);
* ``extras N-bit``: the tail T and the alpha terms (P's orders 1 and 2, Q') as signed N-bit
  integers with one float16 scale per block and channel (``scale = max |c| / (2^(N-1) - 1)``,
  ``c ~ round(c / scale) scale``), P and Q float16;
* ``alpha terms N-bit``: the alpha-term blocks only;
* ``all N-bit``: every block.

Printed: ``MSE / MSE(float16) - 1`` over all cases (max and median), and the coefficient bytes a
record would hold (3 N-bit values a coefficient, 6 bytes of scales a block).  The encodings are
not in the buffer format (docs/engine.md); this measures whether one would hold its quality.
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

import bench_core as bc  # noqa: E402
from usd_shexp import Environment  # noqa: E402
from usd_shexp.fitting.fit import FitSettings, get_fitter  # noqa: E402
from usd_shexp.qa import protocol as qa  # noqa: E402

EXTRAS = ("t", "p_alpha", "q_alpha")
BLOCKS = ("p", "q") + EXTRAS


def blocks_of(probe, field: str) -> list[np.ndarray]:
    """The (n, 3) blocks of ``field``: P's alpha terms split by order, every other field one block."""
    a = getattr(probe, field)
    if field != "p_alpha" or not probe.p_alpha_degrees:
        return [a] if len(a) else []
    sizes = np.cumsum([(d + 1) ** 2 for d in probe.p_alpha_degrees])[:-1]
    return np.split(a, sizes)


def quantised(block: np.ndarray, bits: int) -> np.ndarray:
    """``block`` (n, 3) as signed ``bits``-bit integers times a float16 scale a channel."""
    top = (1 << (bits - 1)) - 1
    scale = (np.abs(block).max(axis=0) / top).astype(np.float16).astype(np.float32)
    scale = np.where(scale > 0, scale, np.float32(1.0))
    return (np.clip(np.round(block / scale), -top, top) * scale).astype(np.float32)


def encoded(probe16, fields: tuple[str, ...], bits: int):
    """``probe16`` with the blocks of ``fields`` quantised, and the coefficient bytes of the record."""
    changes, nbytes = {}, 0
    for field in BLOCKS:
        parts = blocks_of(probe16, field)
        if field in fields:
            changes[field] = np.concatenate([quantised(b, bits) for b in parts]) if parts else getattr(probe16, field)
            nbytes += sum(int(np.ceil(3 * len(b) * bits / 8)) + 6 for b in parts)
        else:
            nbytes += sum(6 * len(b) for b in parts)
    return replace(probe16, **changes), nbytes


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hdri", default=str(ROOT / "samples" / "hdri"))
    ap.add_argument("--preset", default="default", help="the FitSettings preset fitted")
    ap.add_argument("--bits", default="6,8,10", help="comma-separated integer widths")
    ap.add_argument("--cache", default=str(Path.home() / ".cache" / "usd-shexp" / "bench_core"),
                    help="bench_core's baseline cache (the reference terms)")
    ap.add_argument("--json", action="store_true", help="print the numbers as JSON instead of the table")
    args = ap.parse_args(argv)
    files = sorted(Path(args.hdri).glob("*.exr"))
    try:
        bits = [int(b) for b in args.bits.split(",") if b.strip()]
        settings = FitSettings.preset(args.preset)
    except ValueError as exc:
        print(f"bench_precision: {exc}", file=sys.stderr)
        return 2
    if not files or not all(2 <= b <= 16 for b in bits):
        print(f"bench_precision: no .exr files in {args.hdri}, or --bits outside 2..16", file=sys.stderr)
        return 2
    fitter, views = get_fitter(settings), qa.sphere_views(32)
    encodings = {"float16": ((), 16)}
    for b in bits:
        encodings |= {f"extras {b}-bit": (EXTRAS, b), f"alpha terms {b}-bit": (EXTRAS[1:], b),
                      f"all {b}-bit": (BLOCKS, b)}
    cost: dict[str, list[np.ndarray]] = {name: [] for name in encodings}
    nbytes: dict[str, int] = {}
    for path in files:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # negative texels clamped
            capture = Environment.load(path).to_cube(bc.CAPTURE_FACE)
        terms, _, _, _ = bc.baseline_cache(capture, views, Path(args.cache), 32)
        probe16 = fitter.fit(capture).astype(np.float16)
        ref = bc.case_mse(probe16, views, terms)
        for name, (fields, b) in encodings.items():
            model, nbytes[name] = encoded(probe16, fields, b)
            mse = bc.case_mse(model, views, terms)
            cost[name].append(np.concatenate([mse[m] / ref[m] - 1.0 for m in qa.MATERIALS]))
    out = {name: {"max": float(np.max(c)), "median": float(np.median(c)), "coefficient_bytes": nbytes[name]}
           for name, c in ((n, np.concatenate(v)) for n, v in cost.items())}
    if args.json:
        print(json.dumps({"preset": args.preset, "hdri": [f.name for f in files], "encodings": out}, indent=2))
        return 0
    print(f"preset {args.preset}, {len(files)} HDRIs x 2 materials x 6 alphas: MSE / MSE(float16) - 1")
    print(f"  {'encoding':20s} {'max':>9s} {'median':>9s}  coefficient bytes a record")
    for name, row in out.items():
        print(f"  {name:20s} {100 * row['max']:+8.3f}% {100 * row['median']:+8.3f}%  {row['coefficient_bytes']:5d}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
