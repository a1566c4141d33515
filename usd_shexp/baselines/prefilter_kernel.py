"""One split-sum prefiltered level, compiled: :func:`usd_shexp.baselines.prefilter.prefilter_level` in one pass.

For every texel direction ``N`` of the level (frame ``t, b`` of
:func:`usd_shexp.model.sampling.tangent_frames`) and every GGX sample ``j`` of
:func:`usd_shexp.baselines.prefilter.level_samples` (local direction ``l_j``, weight
``n.l_j``, source lod split into a base level ``k_j`` and a fraction
``f_j``; :func:`usd_shexp.baselines.prefilter.level_setup`)::

    d_j  = l_jx t + l_jy b + l_jz N
    C(N) = sum_j n.l_j ((1 - f_j) L_k_j(d_j) + f_j L_k_j+1(d_j)) / sum_j n.l_j

with ``L_k`` the seamless bilinear read of the source's box mip ``k``
(:func:`usd_shexp.envmap.cube_kernels.cube_bilinear`).  The numpy version sums
the samples grouped by level; this one in sample order, so the two agree to
float64 rounding before the float32 result.  Texels are spread over numba's
threads, each texel's sum in a fixed order.  Compiled on first use, cached
on disk.
"""

from __future__ import annotations

import numba
import numpy as np

from usd_shexp.baselines.prefilter import level_setup
from usd_shexp.envmap.cube_kernels import cube_bilinear, padded_levels


@numba.njit(parallel=True, cache=True)
def _prefilter(flat, bases, sizes, normals, tang, bitan, local, w_lo, w_hi, level, out):  # pragma: no cover
    """``out (T, 3)`` float64: the weighted sums of the module doc (not yet divided by the weights' sum).

    ``flat``: the padded source levels, flattened one after the other
    (level ``k`` from ``bases[k]``, padded size ``sizes[k]``); ``w_hi[j] == 0``
    where level ``level[j] + 1`` is not read.
    """
    for i in numba.prange(normals.shape[0]):
        nx, ny, nz = normals[i, 0], normals[i, 1], normals[i, 2]
        tx, ty, tz = tang[i, 0], tang[i, 1], tang[i, 2]
        bx, by, bz = bitan[i, 0], bitan[i, 1], bitan[i, 2]
        a0 = 0.0
        a1 = 0.0
        a2 = 0.0
        for j in range(local.shape[0]):
            lx, ly, lz = local[j, 0], local[j, 1], local[j, 2]
            x = lx * tx + ly * bx + lz * nx
            y = lx * ty + ly * by + lz * ny
            z = lx * tz + ly * bz + lz * nz
            k = level[j]
            r0, r1, r2 = cube_bilinear(flat, bases[k], sizes[k], x, y, z)
            wl = w_lo[j]
            r0, r1, r2 = r0 * wl, r1 * wl, r2 * wl
            wh = w_hi[j]
            if wh != 0.0:
                u0, u1, u2 = cube_bilinear(flat, bases[k + 1], sizes[k + 1], x, y, z)
                r0 += u0 * wh
                r1 += u1 * wh
                r2 += u2 * wh
            a0 += r0
            a1 += r1
            a2 += r2
        out[i, 0] = a0
        out[i, 1] = a1
        out[i, 2] = a2


def prefilter_level(source, face: int, alpha: float, samples: int) -> np.ndarray:
    """One prefiltered level ``(6, face, face, 3)`` float32 from a cube ``source``: the values of
    :func:`usd_shexp.baselines.prefilter.prefilter_level` up to float64 rounding."""
    local, weight, normals, t, b, base, frac = level_setup(source, face, alpha, samples)
    w_hi = np.where(base < source.max_lod, weight * frac, 0.0)
    flat, bases, sizes = padded_levels(source)
    out = np.empty((normals.shape[0], 3))
    _prefilter(flat, bases, sizes, np.ascontiguousarray(normals), np.ascontiguousarray(t), np.ascontiguousarray(b),
               np.ascontiguousarray(local), weight * (1.0 - frac), w_hi, base, out)
    out /= weight.sum()
    return out.reshape(6, face, face, 3).astype(np.float32)


__all__ = ["prefilter_level"]
