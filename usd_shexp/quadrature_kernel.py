"""The texel-quadrature inner loop of :mod:`usd_shexp.reference`, compiled.

For every sample ``i`` (normal ``n_i``, view ``v_i``) and every texel ``t``
(centre direction ``l_t``, radiance times solid angle ``Lw_t``), and every
alpha ``k`` (``a = alpha_k^2``)::

    n.l, v.l                     (texel directions, two dot products)
    1/|v+l|^2 = 1 / (2 + 2 v.l),  (n.h)^2 = (n.v + n.l)^2 / |v+l|^2,
    v.h = (1 + v.l) / |v+l|,     F_w = (1 - v.h)^5
    d     = (n.h)^2 (a - 1) + 1                       (pi D = a / d^2)
    1/2V  = n.v sqrt((n.l)^2 (1-a) + a) + n.l sqrt((n.v)^2 (1-a) + a)
    w     = D V max(n.l, 0) = a / (2 pi) * n.l / (d^2 (1/2V))
    E0_k += w Lw_t,   E1_k += w F_w Lw_t

Texels below the horizon get ``max(n.l, 0) = 0``, an exact zero.  The
per-texel terms and the sums over texels are computed in the dtype of the
inputs (float32 or float64, :mod:`usd_shexp.reference` chooses; vectorised
float32 sums are as accurate as the float32 BLAS products they replace,
about 1e-6 relative) and stored as float64.  Each sample's sums are its own
and run in a fixed order, so the result does not depend on the thread
count: samples are spread over numba's threads (``numba.set_num_threads``,
``NUMBA_NUM_THREADS``).  Compiled by numba on first use and cached on disk
(``cache=True``: ``__pycache__`` beside this file, else numba's user cache
directory).
"""

from __future__ import annotations

import numba
import numpy as np

#: numba fast-math flags: reassociation (vectorised sums), contraction (FMA),
#: reciprocal division and no signed zeros; no finite-math assumptions.
FASTMATH = {"reassoc", "contract", "arcp", "nsz"}
#: Samples per work item of the parallel loop (each item allocates its scratch once).
CHUNK = 16


@numba.njit(parallel=True, fastmath=FASTMATH, cache=True)
def texel_terms(n, v, a2, dirs, lw, e0, e1):  # pragma: no cover - compiled
    """Accumulate E0, E1 for samples ``n, v (N, 3)``, alphas ``a2 (A, N)`` (alpha^2).

    ``dirs, lw``: ``(T, 3)`` texel directions and radiance x solid angle, same
    dtype as ``n, v, a2``; writes ``e0, e1``: ``(A, N, 3)`` float64.
    """
    count, texels, alphas = n.shape[0], dirs.shape[0], a2.shape[0]
    k = np.empty(5, dirs.dtype)
    k[0], k[1], k[2], k[3], k[4] = 0.0, 1.0, 2.0, 1e-4, 1e-12
    zero, one, two, nv_floor, tiny = k[0], k[1], k[2], k[3], k[4]
    dx = dirs[:, 0].copy()
    dy = dirs[:, 1].copy()
    dz = dirs[:, 2].copy()
    lr = lw[:, 0].copy()
    lg = lw[:, 1].copy()
    lb = lw[:, 2].copy()
    chunks = (count + CHUNK - 1) // CHUNK
    for c in numba.prange(chunks):  # scratch per chunk of samples, reused sample to sample
        cnl = np.empty(texels, dirs.dtype)
        cnh2 = np.empty(texels, dirs.dtype)
        cfw = np.empty(texels, dirs.dtype)
        for i in range(c * CHUNK, min(c * CHUNK + CHUNK, count)):
            nx, ny, nz = n[i, 0], n[i, 1], n[i, 2]
            vx, vy, vz = v[i, 0], v[i, 1], v[i, 2]
            nv = min(max(nx * vx + ny * vy + nz * vz, nv_floor), one)
            for t in range(texels):
                nl = nx * dx[t] + ny * dy[t] + nz * dz[t]
                vl = vx * dx[t] + vy * dy[t] + vz * dz[t]
                inv2 = one / max(two + two * vl, tiny)
                fwb = one - min(max((one + vl) * np.sqrt(inv2), zero), one)
                cnl[t] = max(nl, zero)
                cnh2[t] = (nv + nl) * (nv + nl) * inv2
                cfw[t] = fwb * fwb * fwb * fwb * fwb
            for q in range(alphas):
                a = a2[q, i]
                am = a - one
                ac = one - a
                lam_v = np.sqrt(nv * nv * ac + a)
                s0r = zero
                s0g = zero
                s0b = zero
                s1r = zero
                s1g = zero
                s1b = zero
                for t in range(texels):
                    nl = cnl[t]
                    d = cnh2[t] * am + one
                    w = nl / ((nv * np.sqrt(nl * nl * ac + a) + nl * lam_v) * d * d)
                    s0r += w * lr[t]
                    s0g += w * lg[t]
                    s0b += w * lb[t]
                    w *= cfw[t]
                    s1r += w * lr[t]
                    s1g += w * lg[t]
                    s1b += w * lb[t]
                c64 = np.float64(a) * (0.5 / np.pi)
                e0[q, i, 0] = s0r * c64
                e0[q, i, 1] = s0g * c64
                e0[q, i, 2] = s0b * c64
                e1[q, i, 0] = s1r * c64
                e1[q, i, 1] = s1g * c64
                e1[q, i, 2] = s1b * c64
