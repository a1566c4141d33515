"""Scale benchmark: an 8,192-probe city block baked, refitted, and rebaked incrementally.

    python benchmarks/bench_scale.py [--probes 8192] [--jobs 2] [--workdir DIR] [--skip-light] [--skip-fit-alone] [--json]

Generates a stage (``--workdir``, a temporary folder by default): a ground
plane and a block of buildings (``UsdGeom.Cube`` prims, four
UsdPreviewSurface materials), the ``courtyard`` HDRI (or a generated sky) on
a DomeLight, a sun (DistantLight), a street lamp (SphereLight) and a probe
volume whose grid is exactly ``--probes`` points, every one in the streets
(buildings sit between grid lines, clear of them).  Then, with default
capture and fit settings, into a ``.usdc`` layer:

1. a full bake with ``--jobs``: wall time per stage (set-up, capture + fit
   in the worker chunks, layer write), probes per second, peak memory;
2. fitting alone (unless ``--skip-fit-alone``): every written capture
   re-loaded and fitted with ``Fitter.fit_many`` in the bake's chunks on
   ``--jobs`` processes;
3. the layer: file size and the coefficient floats authored per probe;
4. ``--incremental`` rebakes: unchanged, after moving ten probes, and (unless
   ``--skip-light``) after moving the street lamp (a scene change: every
   ray-cast probe is re-baked).

Peak memory: the largest simultaneous resident set of this process and its
workers (sampled from /proc every 0.1 s; ``peak_rss_parts_gb``: this
process's and each worker's at that moment, shared pages counted in each), and ``ru_maxrss`` of this process
and of its largest worker.  CPU: the bake's processor seconds, this process
and its (finished) workers together (``getrusage``), which a machine shared
with other work inflates much less than the wall time.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import threading
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))

from usd_shexp.plugins import register_plugins  # noqa: E402

register_plugins()

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade  # noqa: E402

from usd_shexp.envmap.environment import Environment  # noqa: E402
from usd_shexp.usd.bake import BakeOptions, bake_stage  # noqa: E402
from usd_shexp.usd.probe_io import P, P_ALPHA, Q, Q_ALPHA, T  # noqa: E402
from usd_shexp.usd.probes import grid_points  # noqa: E402

HDRI = os.path.join(os.path.dirname(HERE), "samples", "hdri", "courtyard.exr")
STREET = 4.0  # grid spacing along x and z (m)
STOREY = 1.5  # grid spacing along y (m)
CLEAR = 0.6  # building faces keep this far from the grid lines
COEFFICIENT_ATTRIBUTES = (P, Q, T, P_ALPHA, Q_ALPHA)  # the SHE coefficients of a probe (lights not counted)


def grid_dims(n: int) -> tuple[int, int, int]:
    """``(nx, ny, nz)`` with ``nx ny nz = n``: 8 levels when possible, a squarish footprint."""
    ny = 8 if n % 8 == 0 and n >= 512 else (2 if n % 2 == 0 else 1)
    rest = n // ny
    nx = max(d for d in range(1, int(np.sqrt(rest)) + 1) if rest % d == 0)
    return nx, ny, rest // nx


def make_city(folder: str, probes: int, seed: int = 0) -> tuple[str, list[str]]:
    """Write ``city.usda`` into ``folder``; returns its path and the generated probe paths."""
    rng = np.random.default_rng(seed)
    nx, ny, nz = grid_dims(probes)
    lo = np.array([0.0, 0.75, 0.0])
    hi = lo + np.array([(nx - 1) * STREET, (ny - 1) * STOREY, (nz - 1) * STREET])
    margin = np.array([0.1 * STREET, 0.1 * STOREY, 0.1 * STREET])  # counts stay exact; grid stays centred
    _, points = grid_points(lo - margin, hi + margin, [STREET, STOREY, STREET])
    assert len(points) == probes, (len(points), probes)
    xs, zs = np.unique(points[:, 0]), np.unique(points[:, 2])
    path = os.path.join(folder, "city.usda")
    stage = Usd.Stage.CreateNew(path)
    UsdGeom.SetStageUpAxis(stage, "Y")
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)  # the city is built in metres (STREET, STOREY)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    if os.path.isfile(HDRI):
        sky = os.path.abspath(HDRI)
    else:
        from usd_shexp.envmap import latlong

        d = latlong.texel_directions(128, 256)
        Environment.from_latlong((0.4 + 0.6 * np.clip(d[..., 1:2], 0, 1)) * np.array([0.6, 0.8, 1.2], np.float32)).save(
            os.path.join(folder, "sky.exr"))
        sky = "./sky.exr"
    dome = UsdLux.DomeLight.Define(stage, "/World/Sky")
    dome.CreateTextureFileAttr(sky)
    sun = UsdLux.DistantLight.Define(stage, "/World/Sun")
    sun.CreateIntensityAttr(3.0)
    sun.AddRotateXYZOp().Set(Gf.Vec3f(-50, 30, 0))
    lamp = UsdLux.SphereLight.Define(stage, "/World/Lamp")
    lamp.CreateRadiusAttr(0.3)
    lamp.CreateIntensityAttr(200.0)
    lamp.AddTranslateOp().Set(Gf.Vec3d(xs[len(xs) // 2], 3.0, zs[len(zs) // 2]))
    materials = []
    for i, colour in enumerate([(0.7, 0.3, 0.2), (0.8, 0.8, 0.75), (0.3, 0.4, 0.6), (0.5, 0.5, 0.3), (0.2, 0.2, 0.2)]):
        mat = UsdShade.Material.Define(stage, f"/World/Looks/M{i}")
        shader = UsdShade.Shader.Define(stage, f"/World/Looks/M{i}/Surface")
        shader.CreateIdAttr("UsdPreviewSurface")
        shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*colour))
        mat.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
        materials.append(mat)
    ground = UsdGeom.Mesh.Define(stage, "/World/Ground")
    x0, x1, z0, z1 = xs[0] - STREET, xs[-1] + STREET, zs[0] - STREET, zs[-1] + STREET
    ground.CreatePointsAttr([(x0, 0, z0), (x1, 0, z0), (x1, 0, z1), (x0, 0, z1)])
    ground.CreateFaceVertexCountsAttr([4])
    ground.CreateFaceVertexIndicesAttr([0, 3, 2, 1])
    UsdShade.MaterialBindingAPI.Apply(ground.GetPrim()).Bind(materials[-1])
    count = 0
    for i in range(len(xs) - 1):
        for k in range(len(zs) - 1):
            if (i + k) % 2:
                continue  # a street crossing
            width = STREET - 2 * CLEAR
            height = rng.uniform(2.0, (ny + 1) * STOREY)
            box = UsdGeom.Cube.Define(stage, f"/World/Block/B{i:03d}_{k:03d}")
            box.AddTranslateOp().Set(Gf.Vec3d(0.5 * (xs[i] + xs[i + 1]), 0.5 * height, 0.5 * (zs[k] + zs[k + 1])))
            box.AddScaleOp().Set(Gf.Vec3f(width, height, width))
            box.CreateSizeAttr(1.0)
            UsdShade.MaterialBindingAPI.Apply(box.GetPrim()).Bind(materials[count % 4])
            count += 1
    volume = UsdGeom.Cube.Define(stage, "/World/Probes")
    volume.CreatePurposeAttr(UsdGeom.Tokens.guide)
    volume.CreateSizeAttr(1.0)
    volume.AddTranslateOp().Set(Gf.Vec3d(*(0.5 * (lo + hi))))
    volume.AddScaleOp().Set(Gf.Vec3f(*(hi - lo + 2 * margin)))
    prim = volume.GetPrim()
    prim.ApplyAPI("ShExpProbeVolumeAPI")
    prim.GetAttribute("shexp:volume:spacing").Set(Gf.Vec3f(STREET, STOREY, STREET))
    prim.GetAttribute("shexp:volume:clearance").Set(0.5)
    prim.GetAttribute("shexp:volume:maxProbes").Set(max(probes, 4096))
    stage.GetRootLayer().Save()
    return path


class PeakRSS:
    """Largest simultaneous resident set (bytes) of this process and its descendants, sampled;
    ``parts``: at that moment, this process's share and each descendant's (largest first)."""

    def __init__(self, interval: float = 0.1):
        self.interval, self.peak, self.parts, self._stop = interval, 0, [], threading.Event()

    @staticmethod
    def _tree_rss() -> tuple[int, list[int]]:
        me, parts, children = os.getpid(), [], {}
        for pid in filter(str.isdigit, os.listdir("/proc")):
            try:
                with open(f"/proc/{pid}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
                children.setdefault(ppid, []).append(int(pid))
            except (OSError, ValueError, IndexError):
                continue
        stack = [me]
        while stack:
            pid = stack.pop()
            stack += children.get(pid, [])
            try:
                with open(f"/proc/{pid}/statm") as fh:
                    parts.append(int(fh.read().split()[1]) * os.sysconf("SC_PAGE_SIZE"))
            except OSError:
                pass
        return sum(parts), parts[:1] + sorted(parts[1:], reverse=True)

    def _run(self):
        while not self._stop.wait(self.interval):
            total, parts = self._tree_rss()
            if total > self.peak:
                self.peak, self.parts = total, parts

    def __enter__(self):
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()


def cpu_seconds() -> float:
    """User + system seconds of this process and of its children that have finished."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def timed_bake(stage: str, out: str, jobs: int, incremental: bool) -> tuple[dict, float, PeakRSS]:
    with PeakRSS() as rss:
        t0, c0 = time.perf_counter(), cpu_seconds()
        report = bake_stage(stage, out, BakeOptions(jobs=jobs, incremental=incremental))
        wall = time.perf_counter() - t0
    report.timings["bench_cpu_s"] = cpu_seconds() - c0
    if report.exit_code != 0:
        raise SystemExit(f"bench_scale: bake failed: {[(p.path, p.reason) for p in report.failed][:5]}")
    return report, wall, rss


def move_probes(stage_path: str, report, count: int = 10) -> list[str]:
    """Author ``count`` generated probes (evenly spread in path order) in the source, 0.3 m up: an artist's tweak."""
    generated = sorted(p.path for p in report.probes if p.generated)
    picked = [generated[i] for i in np.linspace(0, len(generated) - 1, count).astype(int)]
    out = Sdf.Layer.FindOrOpen(report.output)
    stage = Usd.Stage.Open(stage_path)
    to_local = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Probes")).ComputeLocalToWorldTransform(0).GetInverse()
    up = to_local.TransformDir(Gf.Vec3d(0, 0.3, 0))
    for path in picked:
        local = out.GetPrimAtPath(path).attributes["xformOp:translate"].default
        xf = UsdGeom.Xform.Define(stage, path)
        xf.AddTranslateOp().Set(Gf.Vec3d(*local) + up)
        xf.GetPrim().ApplyAPI("ShExpLightProbeAPI")
    stage.GetRootLayer().Save()
    return picked


def _warm(settings) -> None:
    from usd_shexp.fitting.fit import get_fitter

    get_fitter(settings)


def _fit_chunk(settings, files: list[str]):
    """Worker: load captures and fit them as one batch; returns (load_s, fit_s, probes)."""
    from usd_shexp.fitting.fit import get_fitter

    fitter = get_fitter(settings)
    t0 = time.perf_counter()
    envs = [Environment.load(f) for f in files]
    t1 = time.perf_counter()
    fits = fitter.fit_many(envs)
    return t1 - t0, time.perf_counter() - t1, fits


def fit_alone(report, jobs: int) -> dict:
    """Re-load every written capture and fit them in the bake's chunks (``--chunk-size`` probes in prim-path
    order, :func:`usd_shexp.usd.bake.plan.make_chunks`) on ``jobs`` processes: bit-identical to the bake."""
    import concurrent.futures
    import multiprocessing

    from usd_shexp.usd.bake.executors import THREAD_VARS

    folder = os.path.dirname(report.output)
    paths = sorted(p.path for p in report.baked)
    by_path = {p.path: p for p in report.baked}
    settings = report.options.fit_settings()
    chunk = report.options.chunk_size
    chunks = [paths[i : i + chunk] for i in range(0, len(paths), chunk)]
    os.environ.update({k: "1" for k in THREAD_VARS})
    with concurrent.futures.ProcessPoolExecutor(jobs, multiprocessing.get_context("spawn")) as pool:
        warm = [pool.submit(_warm, settings) for _ in range(jobs)]  # each worker imports and builds its tables
        concurrent.futures.wait(warm)
        t0 = time.perf_counter()
        futures = [pool.submit(_fit_chunk, settings, [os.path.join(folder, by_path[p].capture) for p in m]) for m in chunks]
        done = [f.result() for f in futures]
        wall = time.perf_counter() - t0
    identical = sum(f.bit_equal(by_path[p].probe) for m, (_, _, fits) in zip(chunks, done) for f, p in zip(fits, m))
    return {"probes": len(paths), "jobs": jobs, "chunk": chunk, "wall_s": wall, "load_cpu_s": sum(d[0] for d in done),
            "fit_cpu_s": sum(d[1] for d in done), "probes_per_s": len(paths) / wall, "bit_identical_to_bake": identical}


def layer_stats(output: str) -> dict:
    layer = Sdf.Layer.FindOrOpen(output)
    floats, probes = [], 0
    specs = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: specs.append(p) if p.IsPrimPath() else None)
    for path in specs:
        spec = layer.GetPrimAtPath(path)
        if "shexp:p" in spec.attributes:
            probes += 1
            floats.append(3 * sum(len(spec.attributes[name].default or []) for name in COEFFICIENT_ATTRIBUTES
                                  if name in spec.attributes))
    return {"bytes": os.path.getsize(output), "bytes_per_probe": os.path.getsize(output) / max(probes, 1),
            "probes": probes, "max_coefficient_floats_per_probe": max(floats), "coefficient_type": "float32 (color3f[])"}


def bake_row(name: str, report, wall: float, rss: PeakRSS) -> dict:
    t = report.timings
    n = len(report.probes)
    reused = sum(p.reused == "coefficients" for p in report.probes)
    return {
        "run": name,
        "probes": n,
        "rebaked": n - reused,
        "wall_s": wall,
        "cpu_s": t.get("bench_cpu_s", 0),
        "setup_s": t.get("scene_s", 0) + t.get("discover_s", 0) + t.get("plan_s", 0) + t.get("shared_s", 0),
        "chunks_s": t.get("bake_s", 0),
        "capture_cpu_s": t.get("capture_cpu_s", 0),
        "fit_cpu_s": t.get("fit_cpu_s", 0),
        "write_s": t.get("write_s", 0),
        "probes_per_s": n / wall,
        "peak_rss_gb": rss.peak / 2**30,
        "peak_rss_parts_gb": [b / 2**30 for b in rss.parts],  # this process, then its workers
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--probes", type=int, default=8192)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--workdir", default=None)
    ap.add_argument("--skip-light", action="store_true", help="skip the rebake after moving the lamp")
    ap.add_argument("--skip-fit-alone", action="store_true", help="skip refitting every capture on its own")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    work = args.workdir or tempfile.mkdtemp(prefix="bench_scale_")
    os.makedirs(work, exist_ok=True)
    t0 = time.perf_counter()
    stage = make_city(work, args.probes)
    out = os.path.join(work, "build", "city_probes.usdc")
    result = {"probes": args.probes, "jobs": args.jobs, "cpus": os.cpu_count(), "workdir": work,
              "generate_s": time.perf_counter() - t0, "bakes": []}
    report, wall, rss = timed_bake(stage, out, args.jobs, False)
    result["bakes"].append(bake_row("full", report, wall, rss))
    n = len(report.probes)
    result["capture_probes_per_s"] = n / (report.timings["capture_cpu_s"] / args.jobs)
    errors = np.array([p.fit_error for p in report.baked])
    result["fit_error"] = {q: float(np.quantile(errors, v)) for q, v in (("median", 0.5), ("p90", 0.9), ("p99", 0.99))}
    result["fit_error"]["max"] = float(errors.max())
    result["fit_alone"] = None if args.skip_fit_alone else fit_alone(report, args.jobs)
    result["layer"] = layer_stats(out)
    report2, wall, rss = timed_bake(stage, out, args.jobs, True)
    result["bakes"].append(bake_row("incremental, unchanged", report2, wall, rss))
    move_probes(stage, report)
    report3, wall, rss = timed_bake(stage, out, args.jobs, True)
    result["bakes"].append(bake_row("incremental, 10 probes moved", report3, wall, rss))
    if not args.skip_light:
        s = Usd.Stage.Open(stage)
        op = UsdGeom.Xformable(s.GetPrimAtPath("/World/Lamp")).GetOrderedXformOps()[0]
        op.Set(op.Get() + Gf.Vec3d(1.0, 0, 0))
        s.GetRootLayer().Save()
        report4, wall, rss = timed_bake(stage, out, args.jobs, True)
        result["bakes"].append(bake_row("incremental, lamp moved", report4, wall, rss))
    result["ru_maxrss_gb"] = {
        "this_process": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 2**20,
        "largest_worker": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20,
    }
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print(f"{n} probes, --jobs {args.jobs}, {os.cpu_count()} CPUs, stage generated in {result['generate_s']:.1f} s ({work})")
    print(f"{'run':30s} {'rebaked':>7} {'wall s':>8} {'cpu s':>7} {'set-up s':>8} {'chunks s':>8} {'capture cpu s':>13} "
          f"{'fit cpu s':>9} {'write s':>7} {'probes/s':>8} {'peak GB':>7}")
    for r in result["bakes"]:
        print(f"{r['run']:30s} {r['rebaked']:>7} {r['wall_s']:>8.1f} {r['cpu_s']:>7.1f} {r['setup_s']:>8.1f} {r['chunks_s']:>8.1f} "
              f"{r['capture_cpu_s']:>13.1f} {r['fit_cpu_s']:>9.1f} {r['write_s']:>7.2f} {r['probes_per_s']:>8.1f} "
              f"{r['peak_rss_gb']:>7.2f}")
    f = result["fit_alone"]
    print(f"capture: {result['capture_probes_per_s']:.1f} probes/s over {args.jobs} workers")
    print("fit error (full bake): " + ", ".join(f"{k} {v:.5g}" for k, v in result["fit_error"].items()))
    if f is not None:
        print(f"fit alone ({f['jobs']} processes, {f['chunk']}-probe chunks, captures re-loaded): {f['wall_s']:.1f} s wall "
              f"({f['probes_per_s']:.0f} probes/s; {f['fit_cpu_s']:.1f} s fit + {f['load_cpu_s']:.1f} s EXR loading "
              f"CPU), {f['bit_identical_to_bake']}/{f['probes']} bit-identical to the bake")
    lay = result["layer"]
    print(f"layer: {lay['bytes'] / 2**20:.1f} MiB .usdc, {lay['bytes_per_probe']:.0f} bytes/probe, "
          f"{lay['max_coefficient_floats_per_probe']} float32 coefficients per probe")
    m = result["ru_maxrss_gb"]
    print(f"ru_maxrss: this process {m['this_process']:.2f} GB, largest worker {m['largest_worker']:.2f} GB")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
