"""The reference of a frame: for each sampled pixel, the GGX integral of what ITS surface point sees (pxr-free).

For a sampled pixel with surface point ``x``, viewer-facing geometric
normal ``n``, view direction ``v``, material ``alpha`` and ``F0``:

1. a cube capture at ``x + offset n`` (``offset`` = :data:`OFFSET` of the
   scene's bounding-box diagonal, off the surface so that the capture does
   not see the surface itself at zero distance) by the bake's own ray caster
   (:meth:`usd_shexp.capture.raycast.CaptureRenderer.capture`: the same
   scene, lighting solve, bounces and separation the bake used);
2. exact quadrature of ``E = F0 E0 + (1 - F0) E1`` over that capture
   (:func:`usd_shexp.baselines.reference.reflectance_terms_batch`, the
   quadrature of :func:`usd_shexp.baselines.reference.reflectance`, each
   pixel at its own alpha; :data:`BATCH` pixels of one
   :func:`~usd_shexp.baselines.reference.quadrature_key` a call, all pairs
   computed and the diagonal kept: cheaper than a call a pixel, and each
   pixel's value the one it gets alone).

So the reference has no probe in it: its difference from a probe-shaded
pixel includes the interpolation between probes.  What it leaves out is in
docs/render.md.  The pixel sample is all covered pixels when there are no
more than ``count``, else ``count`` of them drawn uniformly without
replacement with a fixed seed (deterministic; sorted in raster order).
Captures run on ``jobs`` threads (the ray caster's compiled loops release
the GIL); each capture is deterministic, so the values do not depend on
``jobs``.
"""

from __future__ import annotations

import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from usd_shexp.baselines.reference import quadrature_key, reflectance_terms_batch
from usd_shexp.envmap.environment import CUBE, Environment

#: Capture origin above the surface, as a fraction of the scene's bounding-box diagonal.
OFFSET = 1e-4
#: Pixels whose captures share one quadrature call (all pairs are computed, the diagonal kept).
BATCH = 16


@dataclass(frozen=True)
class ReferenceSettings:
    """How the reference captures are made: cube ``face_size``, ``supersample`` rays per texel edge (the defaults,
    32 and 1, against the bake's 64 and 2: a relative MSE of about 3e-4 between the two references, 150 to 300
    times below SHE's error; docs/render.md),
    diffuse ``bounces`` (the bake's, read from its layer record), capture ``seed``; ``jobs`` threads."""

    face_size: int = 32
    supersample: int = 1
    bounces: int = 1
    seed: int = 0
    jobs: int = 2


def sample_pixels(covered: np.ndarray, count: int, seed: int = 0) -> np.ndarray:
    """``(N, 2)`` int (row, column) of the sampled covered pixels (module doc), raster order."""
    rows, cols = np.nonzero(covered)
    index = np.arange(len(rows))
    if count < len(rows):
        index = np.sort(np.random.default_rng(seed).choice(len(rows), size=int(count), replace=False))
    return np.stack([rows[index], cols[index]], axis=1)


def capture_points(renderer, positions: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``(N, 3)``: where each sampled pixel's reference capture is taken (module doc)."""
    return positions + OFFSET * renderer.scale * normals


def reference_values(renderer, positions, normals, views, alphas, f0, settings: ReferenceSettings):
    """``(E (N, 3), seconds {"lighting_solve_s", "capture_s", "quadrature_s"})``: the reference at each sampled pixel (module doc).

    ``positions, normals, views, f0``: ``(N, 3)`` float64; ``alphas`` ``(N,)``.
    """
    points = capture_points(renderer, positions, normals)
    count = len(points)
    start = time.perf_counter()
    renderer.irradiance(settings.bounces)  # the probe-independent lighting solve, once, before the threads
    solved = time.perf_counter()

    def capture(i):
        cube = renderer.capture(points[i], settings.face_size, settings.bounces, settings.supersample, settings.seed)
        return Environment(cube, CUBE)

    with ThreadPoolExecutor(max_workers=max(1, int(settings.jobs))) as pool:
        envs = list(pool.map(capture, range(count)))
    captured = time.perf_counter()
    out = np.empty((count, 3))
    keys = [quadrature_key(env, float(a)) for env, a in zip(envs, alphas)]
    for key in sorted(set(keys)):
        members = np.array([i for i, k in enumerate(keys) if k == key])
        for lo in range(0, len(members), BATCH):
            part = members[lo:lo + BATCH]
            terms = reflectance_terms_batch([envs[i] for i in part], normals[part], views[part], [alphas[part]])
            for j, i in enumerate(part):
                e0, e1 = terms[j][0]
                out[i] = f0[i] * e0[j] + (1.0 - f0[i]) * e1[j]
    seconds = {"lighting_solve_s": solved - start, "capture_s": captured - solved,
               "quadrature_s": time.perf_counter() - captured}
    return out, seconds


__all__ = ["ReferenceSettings", "sample_pixels", "capture_points", "reference_values", "OFFSET", "BATCH"]
