"""The element-wise passes and the small solves of :mod:`usd_shexp.fitting.refine`, compiled.

The refinement's matrix products stay with BLAS (float32 GEMM is as fast as
this machine allows); what is left between them is element-wise arithmetic
on ``(samples, problems)`` float32 arrays, which numpy runs as a dozen
separate passes over memory, and ``P`` small positive-definite solves per
Levenberg-Marquardt step, which ``numpy.linalg.solve`` pays ~0.1 ms each
for in call overhead.  The kernels here do each in one pass.

Every kernel performs the *same float32 operations in the same order* as
the numpy expressions they replace (spelled out in each docstring; no
fast-math, so no FMA contraction or reassociation; only the solve
vectorises its dot products), so the refinement's terms are bit-identical
to the numpy formulation, and each
problem's sums run over the samples in a fixed order, so a problem's result
never depends on the batch it is in or on a thread count (the kernels are
serial: a bake runs one fit per worker process).  ``exp`` stays with numpy
(its SIMD exp is ~8x faster than the compiled scalar one without SVML).

Compiled by numba on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import numba
import numpy as np


#: :func:`residual_pass` modes: what ``w`` holds on entry.
NO_TAIL, TAIL, KEPT = 0, 1, 2


@numba.njit(cache=True)
def residual_pass(u, w, mode, c11, c12, c22, d1, d2, gx, gt, cost):  # pragma: no cover - compiled
    """One block of :meth:`usd_shexp.fitting.refine.Refiner.run`'s cost and gradient terms.

    All arrays ``(rows, P)`` float32 except ``cost (P,)`` float64.  On entry
    ``u = PQ`` and ``w`` is, by ``mode``: :data:`NO_TAIL`, ignored (no tail
    block, ``w = u``); :data:`TAIL`, ``T``, and on exit ``PQ T``;
    :data:`KEPT`, already ``PQ T``.  Per element, in float32::

        w  = w u                                  (TAIL)
        r2 = (c12 u + c22 w) - d2,   r1 = (c11 u + c12 w) - d1
        gt = r2 w,                   gx = r1 u + gt
        cost += float64(gx - (d1 u + d2 w))

    ``gx, gt`` are written for the gradient products ``gx^T a`` and ``gt^T b``.
    """
    rows, count = u.shape
    for i in range(rows):
        for j in range(count):
            uv = u[i, j]
            if mode == 1:
                wv = w[i, j] * uv
                w[i, j] = wv
            elif mode == 2:
                wv = w[i, j]
            else:
                wv = uv
            r2 = (c12[i, j] * uv + c22[i, j] * wv) - d2[i, j]
            r1 = (c11[i, j] * uv + c12[i, j] * wv) - d1[i, j]
            g2 = r2 * wv
            g1 = r1 * uv + g2
            gt[i, j] = g2
            gx[i, j] = g1
            cost[j] += np.float64(g1 - (d1[i, j] * uv + d2[i, j] * wv))


@numba.njit(cache=True)
def weight_terms(mixed, root_det, sample_bin, emphasis, sa, sb, t0, t1, out):  # pragma: no cover - compiled
    """The six per-sample arrays of a refinement round, ``out (6, M, P)`` float32.

    ``mixed (3, bins, P)`` and ``root_det (bins, P)`` float32: the per-bin
    material mixes of the weights; ``sample_bin (M,)`` int; ``emphasis, sa,
    sb (M,)`` float32 (alpha emphasis, ``S``, ``B``); ``t0, t1 (M, P)``
    float32 targets.  With ``o_k = mixed[k, bin] emphasis`` and
    ``od = root_det[bin] emphasis``, in float32::

        out = (o_11 (sa sa), o_12 (sa sb), o_22 (sb sb),
               (o_11 t0 + o_12 t1) sa, (o_12 t0 + o_22 t1) sb, od (sa sb))
    """
    samples, count = t0.shape
    for i in range(samples):
        b = sample_bin[i]
        e = emphasis[i]
        s_a, s_b = sa[i], sb[i]
        aa, ab, bb = s_a * s_a, s_a * s_b, s_b * s_b
        for j in range(count):
            o11 = mixed[0, b, j] * e
            o12 = mixed[1, b, j] * e
            o22 = mixed[2, b, j] * e
            od = root_det[b, j] * e
            out[0, i, j] = o11 * aa
            out[1, i, j] = o12 * ab
            out[2, i, j] = o22 * bb
            out[3, i, j] = (o11 * t0[i, j] + o12 * t1[i, j]) * s_a
            out[4, i, j] = (o12 * t0[i, j] + o22 * t1[i, j]) * s_b
            out[5, i, j] = od * ab


@numba.njit(cache=True)
def error_products(u, uw, sa, sb, t0, t1, out):  # pragma: no cover - compiled
    """Products of the E0 and E1 errors, ``out (3, M, P)`` float32.

    ``u, uw, t0, t1 (M, P)``, ``sa, sb (M,)`` float32; with
    ``ea = sa u - t0`` and ``eb = sb uw - t1``: ``out = (ea ea, ea eb, eb eb)``.
    """
    samples, count = u.shape
    for i in range(samples):
        s_a, s_b = sa[i], sb[i]
        for j in range(count):
            ea = s_a * u[i, j] - t0[i, j]
            eb = s_b * uw[i, j] - t1[i, j]
            out[0, i, j] = ea * ea
            out[1, i, j] = ea * eb
            out[2, i, j] = eb * eb


@numba.njit(cache=True)
def normal_weights(u, w, c11, c12, c22, out):  # pragma: no cover - compiled
    """The per-sample weights of ``J^T J``, ``out (3, M, P)`` float32 = ``(h_xx, h_xt, h_tt)``.

    In float32: ``uw = u w``, ``h_tt = (c22 w) w``, ``h_xt = c12 uw + h_tt``,
    ``h_xx = ((c11 u) u + c12 uw) + h_xt`` (see :mod:`usd_shexp.fitting.refine`).
    """
    samples, count = u.shape
    for i in range(samples):
        for j in range(count):
            uv, wv = u[i, j], w[i, j]
            uw = uv * wv
            h_tt = (c22[i, j] * wv) * wv
            h_xt = c12[i, j] * uw + h_tt
            out[0, i, j] = ((c11[i, j] * uv) * uv + c12[i, j] * uw) + h_xt
            out[1, i, j] = h_xt
            out[2, i, j] = h_tt


@numba.njit(cache=True, fastmath={"reassoc", "contract"})
def damped_solve(jtj, mu, rhs, out):  # pragma: no cover - compiled
    """Solve ``(J^T J + mu (diag(J^T J) + 1e-12 I)) x = rhs`` per problem by Cholesky.

    ``jtj (P, n, n)`` float64 symmetric positive semi-definite, ``mu (P,)``,
    ``rhs (P, n)``; writes ``out (P, n)``.  The damped matrix is positive
    definite (Marquardt's scaling plus the tiny ridge), so the factorisation
    ``L L^T`` needs no pivoting; a problem whose factorisation still breaks
    down (a non-positive pivot from a degenerate, e.g. all-zero, matrix)
    gets the zero step, which the caller's acceptance test treats as no move.
    Fast-math reassociation lets the compiler vectorise the inner dot
    products: the rounding depends on the machine's instruction set, as a
    BLAS's does, never on the batch or a thread count.
    """
    count, n = rhs.shape
    lower = np.empty((n, n))
    y = np.empty(n)
    for p in range(count):
        m = mu[p]
        ok = True
        for i in range(n):
            for j in range(i + 1):
                s = jtj[p, i, j]
                if i == j:
                    s += m * (jtj[p, i, i] + 1e-12)
                for k in range(j):
                    s -= lower[i, k] * lower[j, k]
                if i == j:
                    if not s > 0.0:
                        ok = False
                        break
                    lower[i, i] = np.sqrt(s)
                else:
                    lower[i, j] = s / lower[j, j]
            if not ok:
                break
        if not ok:
            for i in range(n):
                out[p, i] = 0.0
            continue
        for i in range(n):  # L y = rhs
            s = rhs[p, i]
            for k in range(i):
                s -= lower[i, k] * y[k]
            y[i] = s / lower[i, i]
        for i in range(n - 1, -1, -1):  # L^T x = y
            s = y[i]
            for k in range(i + 1, n):
                s -= lower[k, i] * out[p, k]
            out[p, i] = s / lower[i, i]
