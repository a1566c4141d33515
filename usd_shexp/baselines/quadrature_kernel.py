"""The texel-quadrature inner loop of :mod:`usd_shexp.baselines.reference`, compiled.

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
inputs (float32 or float64, :mod:`usd_shexp.baselines.reference` chooses; vectorised
float32 sums are as accurate as the float32 BLAS products they replace,
about 1e-6 relative) and stored as float64.  Each sample's sums are its own
and run in a fixed order, so the result does not depend on the thread
count: samples are spread over numba's threads (``numba.set_num_threads``,
``NUMBA_NUM_THREADS``).  Compiled by numba on first use and cached on disk
(``cache=True``: ``__pycache__`` beside this file, else numba's user cache
directory).

:func:`texel_terms_multi` is the same integrand for ``C`` environments on one
texel grid (the reference lat-longs of many captures): the weights ``w`` and
``w F_w`` depend on the samples, the alphas and the texel directions only, so
they are computed once and applied to every environment's ``Lw``.  Texels
are taken in blocks of :data:`BLOCK` (the caller orders them so that a block
is a compact patch of the sphere): a block wholly below a sample's horizon
is skipped (its terms are exact zeros), and each block's float-``dtype`` sums
are added into float64 totals.  A value does not depend on the other
environments or alphas of the call, nor on the thread count.
"""

from __future__ import annotations

import numba
import numpy as np

#: numba fast-math flags: reassociation (vectorised sums), contraction (FMA),
#: reciprocal division and no signed zeros; no finite-math assumptions.
FASTMATH = {"reassoc", "contract", "arcp", "nsz"}
#: Samples per work item of the parallel loop (each item allocates its scratch once).
CHUNK = 16
#: Texels per block of :func:`texel_terms_multi` (a block below the horizon is skipped).
BLOCK = 256


def texel_terms(n, v, a2, dirs, lw, e0, e1) -> None:
    """Accumulate E0, E1 for samples ``n, v (N, 3)``, alphas ``a2 (A, N)`` (alpha^2).

    ``dirs, lw``: ``(T, 3)`` texel directions and radiance x solid angle, same
    dtype as ``n, v, a2``; writes ``e0, e1``: ``(A, N, 3)`` float64 (C-contiguous).
    :func:`texel_terms_multi` with one environment.
    """
    if not (e0.flags.c_contiguous and e1.flags.c_contiguous):
        raise ValueError("texel_terms writes into C-contiguous e0, e1")
    texel_terms_multi(n, v, a2, dirs, np.ascontiguousarray(np.asarray(lw).T[None]), e0[None], e1[None])


@numba.njit(fastmath=FASTMATH, cache=True, inline="always")
def _accumulate(w0, w1, lr, lg, lb, m, zero, out):  # pragma: no cover - compiled
    """``out[0:3] += sum_j w0_j L_j``, ``out[3:6] += sum_j w1_j L_j`` over ``j < m`` (sums in ``zero``'s dtype)."""
    s0r = zero
    s0g = zero
    s0b = zero
    s1r = zero
    s1g = zero
    s1b = zero
    for j in range(m):
        s0r += w0[j] * lr[j]
        s0g += w0[j] * lg[j]
        s0b += w0[j] * lb[j]
        s1r += w1[j] * lr[j]
        s1g += w1[j] * lg[j]
        s1b += w1[j] * lb[j]
    out[0] += s0r
    out[1] += s0g
    out[2] += s0b
    out[3] += s1r
    out[4] += s1g
    out[5] += s1b


@numba.njit(parallel=True, fastmath=FASTMATH, cache=True)
def texel_terms_multi(n, v, a2, dirs, lw, e0, e1):  # pragma: no cover - compiled
    """E0, E1 of ``C`` environments sharing texel directions ``dirs (T, 3)``.

    ``n, v (N, 3)``, ``a2 (A, N)`` (alpha^2), ``dirs`` and ``lw (C, 3, T)``
    (radiance x solid angle per environment and channel) in one dtype;
    writes ``e0, e1``: ``(C, A, N, 3)`` float64.
    """
    count, texels, alphas, envs = n.shape[0], dirs.shape[0], a2.shape[0], lw.shape[0]
    k = np.empty(5, dirs.dtype)
    k[0], k[1], k[2], k[3], k[4] = 0.0, 1.0, 2.0, 1e-4, 1e-12
    zero, one, two, nv_floor, tiny = k[0], k[1], k[2], k[3], k[4]
    dx = dirs[:, 0].copy()
    dy = dirs[:, 1].copy()
    dz = dirs[:, 2].copy()
    blocks = (texels + BLOCK - 1) // BLOCK
    chunks = (count + CHUNK - 1) // CHUNK
    for c in numba.prange(chunks):
        lo = c * CHUNK
        hi = min(lo + CHUNK, count)
        cnl = np.empty(BLOCK, dirs.dtype)
        cnh2 = np.empty(BLOCK, dirs.dtype)
        cfw = np.empty(BLOCK, dirs.dtype)
        w0 = np.empty((alphas, BLOCK), dirs.dtype)
        w1 = np.empty((alphas, BLOCK), dirs.dtype)
        acc = np.zeros((CHUNK, envs, alphas, 6))
        for b in range(blocks):
            t0 = b * BLOCK
            m = min(BLOCK, texels - t0)
            bx = dx[t0:t0 + m]
            by = dy[t0:t0 + m]
            bz = dz[t0:t0 + m]
            for i in range(lo, hi):
                nx, ny, nz = n[i, 0], n[i, 1], n[i, 2]
                vx, vy, vz = v[i, 0], v[i, 1], v[i, 2]
                nv = min(max(nx * vx + ny * vy + nz * vz, nv_floor), one)
                top = zero
                for j in range(m):
                    nl = nx * bx[j] + ny * by[j] + nz * bz[j]
                    cnl[j] = nl
                    top = max(top, nl)
                if top <= zero:
                    continue  # the whole block is below the horizon: max(n.l, 0) = 0
                for j in range(m):
                    nl = cnl[j]
                    vl = vx * bx[j] + vy * by[j] + vz * bz[j]
                    inv2 = one / max(two + two * vl, tiny)
                    fwb = one - min(max((one + vl) * np.sqrt(inv2), zero), one)
                    cnl[j] = max(nl, zero)
                    cnh2[j] = (nv + nl) * (nv + nl) * inv2
                    cfw[j] = fwb * fwb * fwb * fwb * fwb
                for q in range(alphas):
                    a = a2[q, i]
                    am = a - one
                    ac = one - a
                    lam_v = np.sqrt(nv * nv * ac + a)
                    w0q = w0[q]
                    w1q = w1[q]
                    for j in range(m):
                        nl = cnl[j]
                        d = cnh2[j] * am + one
                        w = nl / ((nv * np.sqrt(nl * nl * ac + a) + nl * lam_v) * d * d)
                        w0q[j] = w
                        w1q[j] = w * cfw[j]
                out = acc[i - lo]
                for e in range(envs):
                    lr = lw[e, 0, t0:t0 + m]
                    lg = lw[e, 1, t0:t0 + m]
                    lb = lw[e, 2, t0:t0 + m]
                    for q in range(alphas):  # one loop per alpha: a value does not depend on the other alphas
                        _accumulate(w0[q], w1[q], lr, lg, lb, m, zero, out[e, q])
        for i in range(lo, hi):
            for q in range(alphas):
                c64 = np.float64(a2[q, i]) * (0.5 / np.pi)
                for e in range(envs):
                    for ch in range(3):
                        e0[e, q, i, ch] = acc[i - lo, e, q, ch] * c64
                        e1[e, q, i, ch] = acc[i - lo, e, q, 3 + ch] * c64
