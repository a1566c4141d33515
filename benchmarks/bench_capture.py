"""Micro-benchmark: ray-cast capture throughput against raw Embree, at face 64.

A pxr-free scene of a few thousand triangles (a ground plane, spheres and
boxes; one textured), lit by a dome, a distant light and a sphere light.
Prints the one-off renderer build (BVH + irradiance cache), the median
``CaptureRenderer.capture`` time per probe (each probe with its own seed,
as a bake gives it), and, on the same scene and the same primary rays in
the same run, the raw first-hit throughput of Embree: embreex's ``run``
(one ray at a time, on a BVH of the same triangles built by embreex;
``output=1``: primID, t, u, v, what the capture reads), trimesh's
``RayMeshIntersector.intersects_first`` on the same triangles, and the
capture's own query, coherent packets of 8 (:mod:`usd_shexp.capture.embree_packets`).
``capture_vs_raw`` = capture rays/s / embreex's raw rays/s (shading, lights
and the cube average included), ``packets_vs_raw`` the packets' speed-up
over embreex, ``capture_vs_packets`` the capture against its own first
hits; medians over the probes.  Also the
bake worker's cost per probe after the capture: writing the half-float
EXR (``write_ms``: :func:`usd_shexp.usd.bake.capture.write_capture`, bytes
encoded by :mod:`usd_shexp.envmap.exr_file` and written by Python), the
same capture as the tiled OpenImageIO write the bake used before issue 25
(``tiled_write_ms``, which hangs on a full disk; ``write_vs_tiled`` the
ratio, interleaved per probe) and the fit's view of it without reading it
back (``stored_ms``, :func:`usd_shexp.usd.bake.capture.stored`).

    python benchmarks/bench_capture.py [--probes 32] [--face-size 64] [--supersample 2] [--bounces 1] [--json]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import numpy as np
import OpenImageIO as oiio
import trimesh

from usd_shexp.atomic_write import atomic_path
from usd_shexp.envmap.environment import Environment
from usd_shexp.capture.raycast import CaptureRenderer
from usd_shexp.capture.scene import DistantLight, DomeLight, Material, Mesh, Scene, SphereLight
from usd_shexp.capture.tracer import Tracer
from usd_shexp.envmap import cubemap
from usd_shexp.usd.bake.capture import stored, write_capture


def bench_scene(seed: int = 0) -> Scene:
    rng = np.random.default_rng(seed)
    checker = np.kron((np.indices((8, 8)).sum(0) % 2)[..., None] * 0.6 + 0.2, np.ones((16, 16, 1)))
    materials = [
        Material("<default>"),
        Material("/Ground", texture=np.repeat(checker, 3, axis=-1)),
        Material("/Red", diffuse=(0.7, 0.1, 0.1)),
        Material("/White", diffuse=(0.8, 0.8, 0.8), emissive=(0.0, 0.0, 0.0)),
    ]
    ground = np.array([[-10, 0, -10], [10, 0, -10], [10, 0, 10], [-10, 0, 10]], float)
    st = np.array([[[0, 0], [1, 1], [1, 0]], [[0, 0], [0, 1], [1, 1]]], np.float32) * 4
    meshes = [Mesh("/Ground", ground, [[0, 2, 1], [0, 3, 2]], 1, st)]
    for i in range(6):
        s = trimesh.creation.icosphere(subdivisions=3, radius=rng.uniform(0.5, 1.2))
        c = np.array([rng.uniform(-6, 6), 1.2, rng.uniform(-6, 6)])
        meshes.append(Mesh(f"/Sphere{i}", s.vertices + c, s.faces, 2 + i % 2))
    for i in range(6):
        b = trimesh.creation.box(extents=rng.uniform(0.5, 2.5, 3))
        c = np.array([rng.uniform(-7, 7), 1.0, rng.uniform(-7, 7)])
        meshes.append(Mesh(f"/Box{i}", b.vertices + c, b.faces, 3))
    sky = np.ones((32, 64, 3), np.float32) * np.linspace(1.5, 0.3, 32, dtype=np.float32)[:, None, None]
    return Scene(
        meshes=meshes,
        materials=materials,
        domes=[DomeLight("/Dome", Environment.from_latlong(sky))],
        distant_lights=[DistantLight("/Sun", [0.3, 0.8, 0.2], [20.0, 18.0, 15.0], angle=0.53)],
        sphere_lights=[SphereLight("/Bulb", [0, 4, 0], 0.3, [40.0, 40.0, 40.0])],
    )


def tiled_write(env: Environment, path: str) -> None:
    """The capture write before issue 25 (``Environment.save`` then): OpenImageIO, half, ZIP, one 64 x 64 tile
    a face, into a temporary file renamed over ``path``."""
    img = cubemap.to_image(env.data)
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], 3, oiio.HALF)
    spec.attribute("textureformat", "CubeFace Environment")
    spec.attribute("compression", "zip")
    spec.tile_width = spec.tile_height = min(env.shape[1], 64)
    spec.attribute("DateTime", "")
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(path)
        ok = out.open(tmp, spec) and out.write_image(np.ascontiguousarray(img, dtype=np.float32))
        ok = out.close() and ok
        del out  # OIIO 3.2 finishes a cube EXR when the writer dies
        assert ok and os.path.getsize(tmp) > 0, oiio.geterror()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--probes", type=int, default=32)
    ap.add_argument("--face-size", type=int, default=64)
    ap.add_argument("--supersample", type=int, default=2)
    ap.add_argument("--bounces", type=int, default=1)
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    args = ap.parse_args(argv)
    scene = bench_scene()
    t0 = time.perf_counter()
    renderer = CaptureRenderer(scene)
    renderer.irradiance(args.bounces)
    build = time.perf_counter() - t0
    rng = np.random.default_rng(1)
    probes = np.stack([rng.uniform(-8, 8, args.probes), rng.uniform(0.5, 4, args.probes), rng.uniform(-8, 8, args.probes)], -1)
    renderer.capture(probes[0], args.face_size, args.bounces, args.supersample)  # warm the direction cache
    dirs = renderer._sky(args.face_size, args.supersample, False, 0)[0]
    rays = len(dirs)
    mesh = trimesh.Trimesh(renderer.vertices, renderer.faces, process=False)
    intersector = trimesh.ray.ray_pyembree.RayMeshIntersector(mesh)
    embreex_scene = Tracer(renderer.vertices, renderer.faces, packets=False).scene  # embreex's own BVH and loop
    packets = renderer.tracer.packets  # None where embreex bundles no libembree4: the capture uses embreex too
    seeds = rng.integers(0, 2**62, args.probes)  # a bake seeds every probe's capture differently
    times, cpu, raw, tm, pk, write, tiled, keep, sizes = [], [], [], [], [], [], [], [], []
    scratch = tempfile.mkdtemp(prefix="bench_capture_")
    for i, p in enumerate(probes):  # interleaved, so that a busy machine slows all three alike
        t, c = time.perf_counter(), time.process_time()
        cube = renderer.capture(p, args.face_size, args.bounces, args.supersample, int(seeds[i]))
        times.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
        env, path = Environment.from_cube(cube), os.path.join(scratch, f"{i}.exr")
        t = time.perf_counter()
        write_capture(env, path)
        write.append(time.perf_counter() - t)
        t = time.perf_counter()
        tiled_write(env, path + ".tiled.exr")
        tiled.append(time.perf_counter() - t)
        sizes.append((os.path.getsize(path), os.path.getsize(path + ".tiled.exr")))
        os.unlink(path + ".tiled.exr")
        t = time.perf_counter()
        stored(env, path)
        keep.append(time.perf_counter() - t)
        os.unlink(path)
        o = np.ascontiguousarray(np.broadcast_to(p.astype(np.float32), dirs.shape))
        t = time.perf_counter()
        embreex_scene.run(o, dirs, output=1)
        raw.append(time.perf_counter() - t)
        if packets is not None:
            t = time.perf_counter()
            packets.first_hits(p, dirs)
            pk.append(time.perf_counter() - t)
        t = time.perf_counter()
        intersector.intersects_first(o, dirs)
        tm.append(time.perf_counter() - t)
    capture_rps = rays / float(np.median(times))
    raw_rps = rays / float(np.median(raw))
    result = {
        "triangles": scene.triangle_count,
        "render_triangles": int(len(renderer.faces)),
        "irradiance_samples": int(len(renderer.sample_pos)),
        "build_s": round(build, 3),
        "face_size": args.face_size,
        "supersample": args.supersample,
        "bounces": args.bounces,
        "rays_per_probe": rays,
        "median_ms_per_probe": round(1000 * float(np.median(times)), 2),
        "capture_rays_per_s": round(capture_rps),
        "embree_raw_rays_per_s": round(raw_rps),
        "trimesh_first_hit_rays_per_s": round(rays / float(np.median(tm))),
        "capture_vs_raw": round(capture_rps / raw_rps, 3),
        "embree_packets_rays_per_s": round(rays / float(np.median(pk))) if pk else None,
        "packets_vs_raw": round(float(np.median(raw)) / float(np.median(pk)), 3) if pk else None,
        "capture_vs_packets": round(float(np.median(pk)) / float(np.median(times)), 3) if pk else None,
        "median_cpu_ms_per_probe": round(1000 * float(np.median(cpu)), 2),
        "write_ms": round(1000 * float(np.median(write)), 2),
        "tiled_write_ms": round(1000 * float(np.median(tiled)), 2),
        "write_vs_tiled": round(float(np.median(write)) / float(np.median(tiled)), 3),
        "write_kb": round(float(np.median([a for a, _ in sizes])) / 1000, 1),
        "tiled_kb": round(float(np.median([b for _, b in sizes])) / 1000, 1),
        "stored_ms": round(1000 * float(np.median(keep)), 2),
    }
    os.rmdir(scratch)
    if args.json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:22s} {v}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
