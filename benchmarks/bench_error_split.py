"""Where SHE's error sits at the sharp alphas, against split-sum with the same disc lights, by n.v quarter.

Usage:  python benchmarks/bench_error_split.py [--hdri DIR] [--alphas 0.25,0.36]

For each HDRI of DIR (default samples/hdri) as a face-64 cube, the default fit
(with its probe lights) and a face-128 split-sum chain of the residual it saw
plus the same lights, on the QA protocol's sphere samples (14 views x 32 px):
the MSE ratio, the share of each method's squared error in each quarter of
n.v ([0, .25), [.25, .5), [.5, .75), [.75, 1]), and the ratio within each
quarter.  Split-sum's n = v = r assumption holds at frontal view, so the last
quarters compare SHE's capacity with a prefiltered texture; the first ones
compare the view-dependent models (Fresnel tail and lobe stretch).
"""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))
warnings.simplefilter("ignore")
from usd_shexp import Environment, SplitSum  # noqa: E402
from usd_shexp.qa import protocol as qa
from usd_shexp.fitting.fit import FitSettings, get_fitter  # noqa: E402
import bench_core as bc  # noqa: E402

BANDS = [(0.0, 0.25), (0.25, 0.5), (0.5, 0.75), (0.75, 1.01)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--hdri", default=str(ROOT / "samples" / "hdri"))
    ap.add_argument("--alphas", default="0.25,0.36")
    args = ap.parse_args(argv)
    alphas = tuple(float(a) for a in args.alphas.split(","))
    files = sorted(Path(args.hdri).glob("*.exr"))
    if not files:
        print(f"no .exr files in {args.hdri}", file=sys.stderr)
        return 2
    views = qa.sphere_views(32)
    nv = np.sum(views.n * views.v, axis=1)
    fitter = get_fitter(FitSettings())
    for path in files:
        report(path, alphas, views, nv, fitter)
    return 0


def report(path: Path, alphas, views, nv, fitter) -> None:
    """Print one HDRI's rows (module docstring)."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # negative texels clamped
        cap = Environment.load(path).to_cube(bc.CAPTURE_FACE)
    terms = qa.reference_terms(cap, views, alphas=alphas)
    residual, lights = bc.probe_split(cap, fitter.settings)
    probe = fitter.fit(cap)
    lt = qa.point_light_terms(lights, views, alphas=alphas)
    ss = SplitSum.from_environment(residual, 128, bc.PREFILTER_SAMPLES)
    quarters = [(nv >= lo) & (nv < hi) for lo, hi in BANDS]
    for k, a in enumerate(alphas):
        for mat, f0 in qa.MATERIALS.items():
            f0 = np.asarray(f0)
            ref = f0 * terms[k][0] + (1 - f0) * terms[k][1]
            light = f0 * lt[k][0] + (1 - f0) * lt[k][1]
            e_she = np.sum((probe.evaluate(views.n, views.v, a, f0=f0) - ref) ** 2, axis=1)  # per sample
            e_ss = np.sum((ss.evaluate(views.n, views.v, a, f0=f0) + light - ref) ** 2, axis=1)
            share = lambda e: " ".join(f"{e[q].sum() / e.sum():.2f}" for q in quarters)  # noqa: E731
            within = " ".join(f"{e_she[q].sum() / e_ss[q].sum():.2f}" for q in quarters)
            print(f"{path.stem:10s} alpha {a:.2f} {mat:10s} ratio {e_she.sum() / e_ss.sum():.3f}   share of the "
                  f"error by n.v quarter: SHE {share(e_she)}  split-sum {share(e_ss)}   ratio within {within}")

if __name__ == "__main__":
    sys.exit(main())
