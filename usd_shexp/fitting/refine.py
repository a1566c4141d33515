"""Batched Levenberg-Marquardt on the linear-space error of the SHE model.

Every problem ``p`` (one probe's colour channel) has coefficients ``x``
(``[p; q]``, ``K``) and, with a tail block, ``t`` (``Kt``).  At fit sample
``s`` with design rows ``a_s`` (``K``) and ``b_s`` (``Kt``,
:func:`usd_shexp.model.probe.tail_matrix`)::

    u = exp(a_s.x)           PQ
    w = u exp(b_s.t)         PQ T        (w = u without a tail block)
    pred_m = k1_m u + k2_m w,   k1_m = F0_m S,  k2_m = (1 - F0_m) B
    cost   = sum_{s, m} W_m (pred_m - E_m)^2

for the materials ``m`` (their F0 in channel c), with ``E_m = F0_m E0 +
(1 - F0_m) E1`` the exact targets.  The materials collapse into six
per-sample arrays before the iterations, ``c11 = sum_m W k1^2``,
``c12 = sum_m W k1 k2``, ``c22 = sum_m W k2^2``, ``d1 = sum_m W k1 E``,
``d2 = sum_m W k2 E``, ``c0 = sum_m W E^2``, so that::

    h_xx = c11 u^2 + 2 c12 u w + c22 w^2      (sum_m W pred_m^2)
    h_xt = c12 u w + c22 w^2                  (sum_m W pred_m k2_m w)
    h_tt = c22 w^2
    J^T J = [[sum_s h_xx a a^T, sum_s h_xt a b^T], [., sum_s h_tt b b^T]]
    g     = [sum_s (h_xx - d1 u - d2 w) a,  sum_s (h_xt - d2 w) b]
    cost  = sum_s h_xx - 2 (d1 u + d2 w) + c0

The outer products ``a a^T``, ``a b^T``, ``b b^T`` depend only on the sample
set: for a large batch (at least :data:`TABLE_MIN_PROBLEMS` problems)
:class:`Refiner` tabulates them once (float32, packed), and one matrix
product per block gives ``J^T J`` for every problem at once.  For a few
problems it factors the per-sample 2 x 2 weights instead and forms each
``J^T J`` with one float32 symmetric rank-k product (BLAS syrk) from the
float32 design, which stays in cache (see :meth:`Refiner._normal_matrix`).
So a problem's result depends on which of the two paths its batch takes
(as it did before), never on the BLAS thread count.
"""

from __future__ import annotations

import numpy as np


#: Exponents are capped here before exp() (exp(80) ~ 5.5e34, still float32-finite).
EXP_CAP = 80.0
#: Batches with at least this many problems (probe-channel pairs) use the outer-product table.
TABLE_MIN_PROBLEMS = 48


def kernels():
    """:mod:`usd_shexp.fitting.refine_kernels`, imported on first use (numba, and the scipy it loads, cost a
    second at import: usdview and the commands that never fit do not pay it)."""
    from usd_shexp.fitting import refine_kernels  # numba: see the docstring

    return refine_kernels


#: Samples per block of the cost and gradient evaluation (a fixed size: results never depend on the batch).
EVAL_ROWS = 1024


class Refiner:
    """Probe-independent tables of the Levenberg-Marquardt steps.

    ``a``: ``(M, K)`` design of log PQ; ``b``: ``(M, Kt)`` design of log T
    (``Kt = 0``: no tail).
    """

    def __init__(self, a: np.ndarray, b: np.ndarray):
        self.a = np.ascontiguousarray(a, dtype=np.float64)
        self.b = np.ascontiguousarray(b, dtype=np.float64)
        k, kt = a.shape[1], b.shape[1]
        self.k, self.kt = k, kt
        self._iu = np.triu_indices(k)
        self._iut = np.triu_indices(kt)
        self._a32 = self.a.astype(np.float32)
        self._b32 = self.b.astype(np.float32)
        self._ab32t = np.ascontiguousarray(np.concatenate([self._a32, self._b32], axis=1).T)  # (K + Kt, M)
        self._tables = None

    def _outer_tables(self):
        """Packed float32 tables of ``a a^T``, ``a b^T``, ``b b^T`` per sample (built on first use)."""
        if self._tables is None:
            m, k, kt = self.a.shape[0], self.k, self.kt
            tables = tuple(np.empty((m, n), np.float32) for n in (self._iu[0].size, k * kt, self._iut[0].size))
            for start in range(0, m, EVAL_ROWS):  # float64 products, rounded block by block: no (M, K^2) float64
                rows = slice(start, start + EVAL_ROWS)
                a, b = self.a[rows], self.b[rows]
                tables[0][rows] = a[:, self._iu[0]] * a[:, self._iu[1]]
                tables[1][rows] = (a[:, :, None] * b[:, None, :]).reshape(a.shape[0], -1)
                tables[2][rows] = b[:, self._iut[0]] * b[:, self._iut[1]]
            self._tables = tables
        return self._tables

    def predict32(self, x: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(u, w) = (PQ, PQ T)`` at the samples, ``(M, P)`` float32 each.

        Exponents from float32 products of the float32-rounded coefficients
        (the precision a probe stores), capped at :data:`EXP_CAP`."""
        u = self._a32 @ x.astype(np.float32)
        np.exp(np.minimum(u, EXP_CAP, out=u), out=u)
        if self.kt == 0:
            return u, u
        w = self._b32 @ t.astype(np.float32)
        np.exp(np.minimum(w, EXP_CAP, out=w), out=w)
        w *= u
        return u, w

    def _normal_matrix(self, u, w, c11, c12, c22, sqrt_det) -> np.ndarray:
        """``J^T J`` per problem, ``(P, K + Kt, K + Kt)`` float64, at the point ``(u, w)`` ``(M, P)``.

        The weights are ``h_xx = c11 u^2 + 2 c12 u w + c22 w^2``, ``h_xt =
        c12 u w + c22 w^2``, ``h_tt = c22 w^2`` (module docstring).  For a
        large batch (at least :data:`TABLE_MIN_PROBLEMS` problems) one matrix
        product per block with the outer-product tables gives every problem
        at once.  For a few problems the per-sample 2 x 2 weight matrix is
        factored, ``[[h_xx, h_xt], [h_xt, h_tt]] = L L^T`` with ``L = [[l11,
        0], [l21, l22]]``, ``l11 = sqrt(h_xx)``, ``l21 = h_xt / l11``, ``l22 =
        sqrt(c11 c22 - c12^2) u w / l11``, so that ``J^T J = J1^T J1 + [[0,
        0], [0, J2^T J2]]`` with ``J1 = [l11 a, l21 b]`` and ``J2 = l22 b``:
        one float32 symmetric rank-k product (BLAS syrk) per problem.
        """
        k, kt = self.k, self.kt
        count = u.shape[1]
        h_xx, h_xt, h_tt = h = np.empty((3,) + u.shape, dtype=np.float32)
        kernels().normal_weights(u, w, c11, c12, c22, h)
        jtj = np.empty((count, k + kt, k + kt))
        if count >= TABLE_MIN_PROBLEMS:
            outer_aa, outer_ab, outer_bb = self._outer_tables()
            packed = (h_xx.T @ outer_aa).astype(np.float64)
            jtj[:, self._iu[0], self._iu[1]] = packed
            jtj[:, self._iu[1], self._iu[0]] = packed
            if kt:
                cross = (h_xt.T @ outer_ab).astype(np.float64).reshape(count, k, kt)
                jtj[:, :k, k:] = cross
                jtj[:, k:, :k] = cross.transpose(0, 2, 1)
                packed = (h_tt.T @ outer_bb).astype(np.float64)
                jtj[:, k + self._iut[0], k + self._iut[1]] = packed
                jtj[:, k + self._iut[1], k + self._iut[0]] = packed
            return jtj
        l11 = np.sqrt(h_xx)
        inv = np.divide(1.0, l11, out=np.zeros_like(l11), where=l11 > 0.0)
        factors = [np.ascontiguousarray(v.T) for v in (l11, h_xt * inv, sqrt_det * (u * w) * inv)]  # (P, M) each
        ab = self._ab32t
        j1 = np.empty_like(ab)  # (K + Kt, M): samples contiguous
        j2 = j1[k:]
        for p in range(count):
            np.multiply(ab[:k], factors[0][p], out=j1[:k])
            if kt:
                np.multiply(ab[k:], factors[1][p], out=j1[k:])
            jtj[p] = j1 @ j1.T  # syrk
            if kt:
                np.multiply(ab[k:], factors[2][p], out=j2)
                jtj[p, k:, k:] += j2 @ j2.T
        return jtj

    def run(self, x, t, terms, steps: int, start: tuple | None = None):
        """``steps`` damped Gauss-Newton steps per problem, each with its own damping.

        ``x (K, P)``, ``t (Kt, P)``: start; ``terms``: the float32 ``(M, P)``
        arrays ``c11, c12, c22, d1, d2`` of the module docstring and
        ``sqrt(c11 c22 - c12^2)``; ``start``: the prediction ``(u, w)`` at
        ``(x, t)`` if the caller has it (:meth:`predict32`, or the last
        return of this method), else it is computed.  Returns the refined
        ``(x, t)`` and the prediction ``(u, w)`` there (``(M, P)`` float32;
        ``w is u`` without a tail block); a step is kept only where it
        lowers the cost.  The gradient of an accepted trial is carried into
        the next step.  ``J^T J`` is formed once, at the start point, and
        reused by all the steps (the gradient is exact at every step): the
        normal matrix is the costly part, it changes little over a few
        steps, and the damping and the acceptance test keep every step a
        descent.  Measured on the QA protocol: 4 such steps per round match
        5 with a fresh matrix each.
        """
        u, w = start if start is not None else self.predict32(x, t)
        if steps <= 0:
            return x, t, u, w
        c11, c12, c22, d1, d2, sqrt_det = terms
        k, kt = self.k, self.kt
        count = x.shape[1]
        kern = kernels()
        mu = np.full(count, 1e-3)
        blocks = [slice(i, i + EVAL_ROWS) for i in range(0, c11.shape[0], EVAL_ROWS)]
        scratch = np.empty((2, min(EVAL_ROWS, c11.shape[0]), count), dtype=np.float32)

        def evaluate(x, t, u, w, predicted: bool):
            """Cost per problem (less the constant sum W E^2) and the gradient ``g`` ``(P, K + Kt)``.

            With ``r1 = c11 u + c12 w - d1`` and ``r2 = c12 u + c22 w - d2``:
            ``g = sum_s [u r1 + w r2, w r2] [a, b]`` and
            ``cost = sum_s u (r1 - d1) + w (r2 - d2)``; summed over blocks of
            :data:`EVAL_ROWS` samples so the per-sample terms stay in cache.
            ``u, w`` ``(M, P)``: the prediction at ``(x, t)`` if
            ``predicted``, else written here (:func:`residual_pass`).
            """
            x32, t32 = x.astype(np.float32), t.astype(np.float32)
            cost = np.zeros(count)
            grad = np.zeros((count, k + kt))
            for rows in blocks:
                a, b = self._a32[rows], self._b32[rows]
                ub, wb = u[rows], w[rows]
                mode = kern.KEPT
                if not predicted:
                    np.matmul(a, x32, out=ub)
                    np.exp(np.minimum(ub, EXP_CAP, out=ub), out=ub)
                    mode = kern.NO_TAIL
                    if kt:
                        np.matmul(b, t32, out=wb)
                        np.exp(np.minimum(wb, EXP_CAP, out=wb), out=wb)
                        mode = kern.TAIL
                gx, gt = scratch[0][: ub.shape[0]], scratch[1][: ub.shape[0]]
                kern.residual_pass(ub, wb, mode, c11[rows], c12[rows], c22[rows], d1[rows], d2[rows], gx, gt, cost)
                grad[:, :k] += gx.T @ a
                if kt:
                    grad[:, k:] += gt.T @ b
            return cost, grad

        current, grad = evaluate(x, t, u, w, True)
        jtj = self._normal_matrix(u, w, c11, c12, c22, sqrt_det)  # at the start point, reused by every step
        step = np.empty((count, k + kt))
        tu = np.empty_like(u)
        tw = np.empty_like(w) if kt else tu
        for _ in range(steps):
            kern.damped_solve(jtj, mu, -grad, step)  # (J^T J + mu (diag + 1e-12)) step = -g, per problem
            tx, tt = x + step.T[:k], t + step.T[k:]
            trial, trial_grad = evaluate(tx, tt, tu, tw, False)
            better = trial < current
            if not better.all():  # keep the current point (and its prediction) for the others
                keep = ~better
                for new, old in ((tx, x), (tt, t), (tu, u)) + (((tw, w),) if kt else ()):
                    np.copyto(new, old, where=keep[None, :])
                np.copyto(trial_grad, grad, where=keep[:, None])
            x, t, grad = tx, tt, trial_grad
            u, tu = tu, u
            if kt:
                w, tw = tw, w
            else:
                w, tw = u, tu
            current = np.where(better, trial, current)
            mu = np.clip(np.where(better, mu * 0.3, mu * 10.0), 1e-7, 1e8)
        return x, t, u, w
