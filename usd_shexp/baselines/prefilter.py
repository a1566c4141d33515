"""Prefiltering one split-sum level with GGX importance samples, in numpy.

For each texel normal ``n`` (lobe frame ``t, b, n`` of
:func:`usd_shexp.model.sampling.tangent_frames`) and GGX sample ``j`` of
:func:`level_samples` (local direction ``l_j``, weight ``n.l_j``, source lod
from filtered importance sampling [Krivanek and Colbert 2008])::

    L(n) = sum_j (n.l_j) [ (1 - f_j) C_{b_j}(R l_j) + f_j C_{b_j + 1}(R l_j) ] / sum_j (n.l_j)

with ``C_k`` the source chain's level ``k`` read bilinearly and seamlessly.
:func:`level_setup` is what both this and the compiled pass
(:mod:`usd_shexp.baselines.prefilter_kernel`) read besides the pixels.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

from usd_shexp.envmap import cubemap
from usd_shexp.envmap.environment import Environment
from usd_shexp.model.brdf import ggx_d, ggx_sample_half_vectors
from usd_shexp.model.sampling import hammersley, tangent_frames

#: Texels per prefiltering batch (bounds the working set).
BATCH_SAMPLES = 1 << 21


@lru_cache(maxsize=64)
def level_samples(alpha: float, samples: int, source_face: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Local-frame sample directions ``(S', 3)``, weights ``n.l`` and source lods.

    ``N = +Z``; samples with ``n.l <= 0`` are dropped.  Shared by every texel
    of a level.
    """
    u = hammersley(samples)
    h = ggx_sample_half_vectors(u[:, 0], u[:, 1], max(alpha, 1e-6))
    nh = h[:, 2]
    l = 2.0 * nh[:, None] * h - np.array([0.0, 0.0, 1.0])
    nl = l[:, 2]
    keep = nl > 0
    pdf = ggx_d(nh, max(alpha, 1e-6)) / 4.0
    omega_s = 1.0 / (samples * pdf)
    omega_p = 4.0 * np.pi / (6.0 * source_face * source_face)
    lod = np.maximum(0.0, 0.5 * np.log2(omega_s / omega_p) + 1.0)
    return l[keep], nl[keep], lod[keep]



def level_setup(source: Environment, face: int, alpha: float, samples: int):
    """What prefiltering one level reads besides the source's pixels: ``local, weight`` of
    :func:`level_samples`, the level's texel ``normals (T, 3)`` and frames ``t, b``, and per
    sample its source ``base`` level and ``frac`` toward the next (also :mod:`usd_shexp.baselines.prefilter_kernel`'s)."""
    local, weight, lod = level_samples(float(alpha), samples, source.shape[1])
    normals = cubemap.texel_directions(face).reshape(-1, 3)
    t, b = tangent_frames(normals)
    lod = np.minimum(lod, source.max_lod)
    base = np.minimum(np.floor(lod).astype(np.int64), max(source.max_lod - 1, 0))
    frac = np.clip(lod - base, 0.0, 1.0)
    return local, weight, normals, t, b, base, frac


def prefilter_level(source: Environment, face: int, alpha: float, samples: int) -> np.ndarray:
    """One prefiltered level ``(6, face, face, 3)`` float32 from a cube ``source``."""
    local, weight, normals, t, b, base, frac = level_setup(source, face, alpha, samples)
    groups = [(lv, np.flatnonzero(base == lv)) for lv in np.unique(base)]
    out = np.zeros((normals.shape[0], 3))
    batch = max(1, BATCH_SAMPLES // max(local.shape[0], 1))
    for start in range(0, normals.shape[0], batch):
        sl = slice(start, start + batch)
        for lv, idx in groups:
            loc = local[idx]
            dirs = (
                loc[None, :, 0:1] * t[sl, None, :]
                + loc[None, :, 1:2] * b[sl, None, :]
                + loc[None, :, 2:3] * normals[sl, None, :]
            ).reshape(-1, 3)
            coords = cubemap.direction_to_face(dirs)
            w_lo = np.tile(weight[idx] * (1.0 - frac[idx]), dirs.shape[0] // idx.size)
            rad = source.cube_bilinear(int(lv), *coords) * w_lo[:, None]
            if lv < source.max_lod:
                w_hi = np.tile(weight[idx] * frac[idx], dirs.shape[0] // idx.size)
                rad += source.cube_bilinear(int(lv) + 1, *coords) * w_hi[:, None]
            out[sl] += rad.reshape(-1, idx.size, 3).sum(axis=1)
    out /= weight.sum()
    return out.reshape(6, face, face, 3).astype(np.float32)


__all__ = ["level_samples", "level_setup", "prefilter_level"]
