"""Quality of the shared light table (layout version 3) against each probe's own lights (version 2), issue 23.

    python benchmarks/bench_shared_lights.py [--scene courtyard|city] [--city-probes 64] [--layer BAKED.usda] [--json]

Bakes the scene (the shipped courtyard, or the ray-cast city of
``bench_scale.make_city`` with ``--city-probes`` grid probes; captures of
face 32, supersample 1; or takes ``--layer``, a layer baked before), exports
it as float32 twice, with shared lights (version 3) and with per-probe light
rows (version 2, the probes' lights bit for bit), and compares, in numpy
(``ShExpProbe.evaluate``, which the shader tests hold the decoders to):

* at every probe centre (blend weight 1): version 3's record against the
  baked probe, at random views (n uniform, v over n's hemisphere) and at
  each light's mirror peak;
* in 8-probe volume blends at random points of the volume's full cells:
  the blended coefficients with each source at its blended power (version 3)
  against the blended coefficients plus each probe's lights with its weight
  (version 2).

Per alpha of the fair protocol (0.25 ... 1; F0 0.04 and 1): the relative RMS
``sqrt(mean (a - b)^2 / mean b^2)`` and the largest relative difference, and
the lights drawn per 8-probe blend (distinct sources against rows).  The
single-probe fair protocol itself is unchanged by construction: the lights
of one probe never merge (a source holds at most one light of a record, and a
light alone keeps its values), so ``bench_core``'s numbers stand as they are.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from usd_shexp.export.probe_buffer import unpack_records  # noqa: E402
from usd_shexp.model.probe_lights import light_terms  # noqa: E402
from usd_shexp.plugins import register_plugins  # noqa: E402

ALPHAS = (0.25, 0.36, 0.49, 0.64, 0.81, 1.0)
F0 = (0.04, 1.0)


def bake(scene: str, folder: Path, city_probes: int) -> Path:
    from usd_shexp.usd.bake import BakeOptions, bake_stage  # pxr only when run

    if scene == "city":
        from bench_scale import make_city

        stage = make_city(str(folder), city_probes)
    else:
        stage = str(ROOT / "samples" / "courtyard" / "courtyard.usda")
    layer = folder / "baked.usda"
    report = bake_stage(stage, str(layer), BakeOptions(capture_size=32, supersample=1, jobs=0))
    if report.exit_code != 0:
        raise SystemExit(f"bake of {scene} failed")
    return layer


def views(rng, count: int, peaks: np.ndarray):
    """``(n, v)``: ``count`` random pairs, then 16 at the mirror peak of each direction in ``peaks``."""
    n = rng.standard_normal((count + 16 * len(peaks), 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = rng.standard_normal(n.shape)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for j, d in enumerate(peaks):
        sl = slice(count + 16 * j, count + 16 * (j + 1))
        n[sl] = d + 0.5 * rng.standard_normal((16, 3))
        n[sl] /= np.linalg.norm(n[sl], axis=1, keepdims=True)
        n[sl] *= np.sign(np.sum(n[sl] * d, 1, keepdims=True))
        v[sl] = 2 * np.sum(n[sl] * d, 1, keepdims=True) * n[sl] - d
    v = np.where(np.sum(n * v, 1, keepdims=True) < 0, -v, v)
    return n, v


class Stats:
    """Per alpha: sums for the relative RMS and the largest relative difference."""

    def __init__(self):
        self.num, self.den, self.worst = (dict.fromkeys(ALPHAS, 0.0) for _ in range(3))

    def add(self, alpha: float, got: np.ndarray, want: np.ndarray) -> None:
        self.num[alpha] += float(np.sum((got - want) ** 2))
        self.den[alpha] += float(np.sum(want ** 2))
        self.worst[alpha] = max(self.worst[alpha], float(np.max(np.abs(got - want) / np.maximum(np.abs(want), 1e-30))))

    def row(self) -> dict:
        return {"rms": [float(np.sqrt(self.num[a] / self.den[a])) for a in ALPHAS], "max": [self.worst[a] for a in ALPHAS]}


def evaluate_all(probe, n, v, alpha):
    m = len(n)
    return np.concatenate([probe.evaluate(n, v, np.full(m, alpha), np.full((m, 3), f0)) for f0 in F0])


def cells(manifest: dict):
    """``(volume, corner records)`` of every full cell."""
    for vol in manifest["volumes"]:
        nx, ny, nz = vol["dims"]
        for i, j, k in np.ndindex(nx - 1, ny - 1, nz - 1):
            recs = [vol["cells"][((i + a) * ny + j + b) * nz + k + c] for a, b, c in np.ndindex(2, 2, 2)]
            if min(recs) >= 0:
                yield recs


def compare(v3: Path, v2: Path, seed: int = 0, points: int = 48) -> dict:
    shared, own = unpack_records((v3 / "probes.shexp").read_bytes()), unpack_records((v2 / "probes.shexp").read_bytes())
    manifest = json.loads((v3 / "probes.json").read_text())
    rng = np.random.default_rng(seed)
    centre = Stats()
    for k in range(len(own.positions)):
        probe = own.probe(k)
        n, v = views(rng, 256, probe.lights[:, :3])
        for alpha in ALPHAS:
            centre.add(alpha, evaluate_all(shared.probe(k), n, v, alpha), evaluate_all(probe, n, v, alpha))
    blend, drawn, rows = Stats(), [], []
    full = list(cells(manifest))
    for _ in range(points if full else 0):
        recs = full[rng.integers(len(full))]
        f = rng.uniform(0, 1, 3)
        w = np.array([np.prod(np.where(np.array(c, bool), f, 1 - f)) for c in np.ndindex(2, 2, 2)])
        base = own.probe(recs[0])
        coeffs = np.einsum("k,kij->ij", w, own.coefficients[recs])
        split = np.cumsum([len(base.p), len(base.q), len(base.t), len(base.p_alpha)])
        p, q, t, pa, qa = np.split(coeffs, split)
        unlit = dataclasses.replace(base, p=p, q=q, t=t, p_alpha=pa, q_alpha=qa, lights=np.zeros((0, 7)))
        table = shared.table
        power = np.zeros((len(table.sources), 3))
        for wk, r in zip(w, recs):
            used = table.index[r] >= 0
            power[table.index[r][used]] += wk * table.power[r][used]
        seen = np.flatnonzero(power.sum(1) > 0)
        drawn.append(len(seen))
        rows.append(sum(len(own.probe(r).lights) for r in recs))
        lit = dataclasses.replace(unlit, lights=np.c_[table.sources[seen, :3], power[seen], table.sources[seen, 3]])
        peaks = np.concatenate([own.probe(r).lights[:, :3] for r in recs])
        n, v = views(rng, 64, peaks[:4])
        for alpha in ALPHAS:
            got = evaluate_all(lit, n, v, alpha)
            e0, e1 = unlit.terms(n, v, alpha)
            for wk, r in zip(w, recs):  # version 2: each probe's own lights with its weight
                l0, l1 = light_terms(own.lights[r], n, v, np.full(len(n), alpha))
                e0, e1 = e0 + wk * l0, e1 + wk * l1
            blend.add(alpha, got, np.concatenate([f0 * e0 + (1 - f0) * e1 for f0 in F0]))
    return {"probes": len(own.positions), "sources": len(shared.table.sources),
            "light rows": int(sum(len(own.probe(k).lights) for k in range(len(own.positions)))),
            "centre": centre.row(), "blend": blend.row(),
            "lights per 8-probe blend": {"shared": float(np.mean(drawn)) if drawn else None,
                                         "per-probe rows": float(np.mean(rows)) if rows else None}}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scene", choices=("courtyard", "city"), default="courtyard")
    ap.add_argument("--city-probes", type=int, default=64, help="grid probes of the ray-cast city (--scene city)")
    ap.add_argument("--layer", help="a layer baked before (skips the bake)")
    ap.add_argument("--points", type=int, default=48, help="random 8-probe blends")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    register_plugins()
    from usd_shexp.usd.export_stage import export_stage  # pxr only when run

    with tempfile.TemporaryDirectory(prefix="bench_shared_lights_") as tmp:
        layer = Path(args.layer) if args.layer else bake(args.scene, Path(tmp), args.city_probes)
        for name, shared in (("v3", True), ("v2", False)):
            export_stage(str(layer), str(Path(tmp) / name), dtype="float32", shared_lights=shared)
        result = compare(Path(tmp) / "v3", Path(tmp) / "v2", points=args.points)
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    print(f"{args.layer or args.scene}: {result['probes']} probes, {result['light rows']} light rows -> {result['sources']} sources; "
          f"lights drawn per 8-probe blend {result['lights per 8-probe blend']}")
    print("| case | alpha " + " | ".join(str(a) for a in ALPHAS) + " |")
    print("|---|---" + "|---" * len(ALPHAS) + "|")
    for case in ("centre", "blend"):
        for key in ("rms", "max"):
            print(f"| {case} | relative {key} | " + " | ".join(f"{x:.2e}" for x in result[case][key]) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
