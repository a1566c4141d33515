"""Wall time of ``usd-shexp preview`` (cold and warm cache) and ``usd-shexp validate`` on the sample.

    python benchmarks/bench_preview.py [--runs 3] [--stage BAKED.usda] [--tree DIR ...] [--json]

Bakes ``samples/courtyard/courtyard.usda`` into a temporary folder (or uses
``--stage``, a baked layer), then runs, interleaved ``--runs`` times, each as
its own process at its defaults, exactly as a user would:

* ``preview cold``: ``usd-shexp preview STAGE -o P.png --no-cache`` (no on-disk
  cache: every capture's reference terms and split-sum levels computed);
* ``preview warm``: the same with a cache folder (``$USD_SHEXP_CACHE_DIR``)
  that a first, untimed run filled;
* ``validate``: ``usd-shexp validate STAGE`` (QA on its default sample);
* ``validate --report``: the same writing the HTML report (its pictures: the
  probes QA'd, each one view at the report's sphere size with its own
  reference quadrature).

``--tree DIR`` (repeatable) runs the cases with another copy of the source
tree first on ``PYTHONPATH`` (e.g. ``git archive HEAD~3 | tar -x -C /tmp/before``)
beside this one, interleaved, for a before/after table from one run.
The table shows the median, minimum and maximum wall seconds, and the
process CPU seconds (user + system, children included) of each; the
machine's load average is printed beside them, since a shared machine makes
wall time noisy.  Numba's compiled kernels are cached on disk after their
first use; the untimed warm-up run pays for that.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
SAMPLE = os.path.join(ROOT, "samples", "courtyard", "courtyard.usda")


def _cli(*args: str, env: dict | None = None, tree: str = ROOT) -> tuple[float, float]:
    """Run ``python -m usd_shexp ARGS`` from source ``tree``; wall and CPU seconds (raises on a non-zero exit)."""
    env = dict(os.environ if env is None else env)
    env["PYTHONPATH"] = os.pathsep.join([tree] + [p for p in [env.get("PYTHONPATH")] if p])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-m", "usd_shexp", *args], cwd=tree, env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise SystemExit(f"bench_preview: usd-shexp {' '.join(args)} exited {proc.returncode}:\n{proc.stderr[-2000:]}")
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def bench(stage: str, runs: int, tmp: str, trees: list[str]) -> dict:
    cases = {}
    for k, tree in enumerate(trees):
        cache_env = {**os.environ, "USD_SHEXP_CACHE_DIR": os.path.join(tmp, f"cache{k}")}
        png = os.path.join(tmp, f"preview{k}.png")
        # untimed: compiles the numba kernels once, fills the cache
        _cli("preview", stage, "-o", png, env=cache_env, tree=tree)
        tag = "" if len(trees) == 1 else f" [{tree}]"
        cases[f"preview cold (--no-cache){tag}"] = (tree, cache_env, ("preview", stage, "-o", png, "--no-cache"))
        cases[f"preview warm (cache filled){tag}"] = (tree, cache_env, ("preview", stage, "-o", png))
        cases[f"validate (QA, defaults){tag}"] = (tree, cache_env, ("validate", stage))
        cases[f"validate --report{tag}"] = (tree, cache_env, ("validate", stage, "--report", os.path.join(tmp, f"rep{k}")))
    times = {name: [] for name in cases}
    for _ in range(runs):  # interleaved, so load changes hit every case alike
        for name, (tree, cache_env, args) in cases.items():
            times[name].append(_cli(*args, env=cache_env, tree=tree))
    out = {}
    for name, samples in times.items():
        walls = [w for w, _ in samples]
        out[name] = {"median_s": statistics.median(walls), "min_s": min(walls), "max_s": max(walls),
                     "cpu_s": statistics.median(c for _, c in samples), "runs": runs}
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--runs", type=int, default=3)
    parser.add_argument("--stage", default=None, help="a baked layer (default: bake the sample into a temporary folder)")
    parser.add_argument("--tree", action="append", default=None,
                        help="a source tree to run (repeatable; default: this checkout)")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        stage = args.stage
        if stage is None:
            stage = os.path.join(tmp, "build", "courtyard_probes.usda")
            _cli("bake", SAMPLE, "-o", stage)
        load = os.getloadavg()
        result = bench(stage, args.runs, tmp, [os.path.abspath(t) for t in args.tree or [ROOT]])
    if args.json:
        print(json.dumps({"load_average": load, "cases": result}, indent=1))
        return 0
    print(f"{os.cpu_count()} CPUs, load average {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} before the runs")
    width = max(len(name) for name in result) + 2
    print(f"{'case':<{width}}{'median s':>10}{'min s':>8}{'max s':>8}{'CPU s':>8}")
    for name, r in result.items():
        print(f"{name:<{width}}{r['median_s']:>10.1f}{r['min_s']:>8.1f}{r['max_s']:>8.1f}{r['cpu_s']:>8.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
