"""Batched Levenberg-Marquardt on the linear-space error of the SHE model.

Every problem ``p`` (one probe's colour channel) has coefficients ``x``
(``[p; q]``, ``K``) and, with a tail block, ``t`` (``Kt``).  At fit sample
``s`` with design rows ``a_s`` (``K``) and ``b_s`` (``Kt``,
:func:`usd_shexp.probe.tail_matrix`)::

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
set: for a large batch :class:`Refiner` tabulates them once (float32,
packed), and one matrix product per block gives ``J^T J`` for every problem
at once (memory-bound: the table is ``M (K+Kt)(K+Kt+1)/2`` floats).  For a
few problems (fewer than :data:`TABLE_MIN_PROBLEMS`) it is cheaper to form
``A^T diag(h) A`` directly from the float32 design, which stays in cache.
"""

from __future__ import annotations

import numpy as np

#: Exponents are capped here before exp() (exp(80) ~ 5.5e34, still float32-finite).
EXP_CAP = 80.0
#: Batches with at least this many problems (probe-channel pairs) use the outer-product table.
TABLE_MIN_PROBLEMS = 48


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
        self._tables = None

    def _outer_tables(self):
        """Packed float32 tables of ``a a^T``, ``a b^T``, ``b b^T`` per sample (built on first use)."""
        if self._tables is None:
            a, b = self.a, self.b
            self._tables = (
                (a[:, self._iu[0]] * a[:, self._iu[1]]).astype(np.float32),
                (a[:, :, None] * b[:, None, :]).reshape(a.shape[0], -1).astype(np.float32),
                (b[:, self._iut[0]] * b[:, self._iut[1]]).astype(np.float32),
            )
        return self._tables

    def predict(self, x: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(u, w) = (PQ, PQ T)`` at the samples, ``(M, P)`` each."""
        u = np.exp(np.minimum(self.a @ x, EXP_CAP))
        if self.kt == 0:
            return u, u
        return u, u * np.exp(np.minimum(self.b @ t, EXP_CAP))

    def predict32(self, x: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` in float32 (the exponents are summed in float64)."""
        u = np.exp(np.minimum(self.a @ x, EXP_CAP).astype(np.float32))
        if self.kt == 0:
            return u, u
        return u, u * np.exp(np.minimum(self.b @ t, EXP_CAP).astype(np.float32))

    def _normal_matrix(self, h_xx, h_xt, h_tt) -> np.ndarray:
        """``J^T J`` per problem, ``(P, K + Kt, K + Kt)``, from the weights ``h`` ``(M, P)``."""
        k, kt = self.k, self.kt
        count = h_xx.shape[1]
        jtj = np.empty((count, k + kt, k + kt))
        if count < TABLE_MIN_PROBLEMS:
            a, b = self._a32, self._b32
            for p in range(count):
                ha = a * h_xx[:, p : p + 1]
                jtj[p, :k, :k] = ha.T @ a
                if kt:
                    cross = (a * h_xt[:, p : p + 1]).T @ b
                    jtj[p, :k, k:] = cross
                    jtj[p, k:, :k] = cross.T
                    jtj[p, k:, k:] = (b * h_tt[:, p : p + 1]).T @ b
            return jtj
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

    def run(self, x, t, k1, k2, target, weight, steps: int):
        """``steps`` damped Gauss-Newton steps per problem, each with its own damping.

        ``x (K, P)``, ``t (Kt, P)``: start; ``k1, k2, target, weight``:
        ``(m, M, P)`` (see the module docstring).  Returns the refined
        ``(x, t)``; a step is kept only where it lowers the cost.  The
        per-sample terms of an accepted trial are carried into the next step.
        ``J^T J`` is formed once, at the start point, and reused by all the
        steps (the gradient is exact at every step): the normal matrix is the
        costly part, it changes little over a few steps, and the damping and
        the acceptance test keep every step a descent.  Measured on the QA
        protocol: 4 such steps per round match 5 with a fresh matrix each.
        """
        wk1, wk2 = weight * k1, weight * k2
        # float32 per-sample terms (the cost sums accumulate in float64): half the memory traffic.
        c11 = np.einsum("msp,msp->sp", wk1, k1).astype(np.float32)
        c12 = np.einsum("msp,msp->sp", wk1, k2).astype(np.float32)
        c22 = np.einsum("msp,msp->sp", wk2, k2).astype(np.float32)
        d1 = np.einsum("msp,msp->sp", wk1, target).astype(np.float32)
        d2 = np.einsum("msp,msp->sp", wk2, target).astype(np.float32)
        del wk1, wk2
        k, kt = self.k, self.kt
        mu = np.full(x.shape[1], 1e-3)
        eye = np.eye(k + kt)

        def evaluate(x, t):
            """Per-sample terms at ``(x, t)`` and the cost per problem (less the constant sum W E^2)."""
            u, w = self.predict32(x, t)
            ww = w * w
            h_xt = c12 * u
            h_xt *= w
            h_tt = c22 * ww
            h_xt += h_tt
            h_xx = c11 * u
            h_xx *= u
            h_xx += h_xt
            h_xx += c12 * u * w
            e2 = d2 * w
            e = d1 * u
            e += e2
            cost = np.sum(h_xx, axis=0, dtype=np.float64) - 2.0 * np.sum(e, axis=0, dtype=np.float64)
            e -= h_xx  # minus the gradient weights: g = J^T r = sum_s (h - e) [a, b]
            e2 -= h_xt
            return cost, (h_xx, h_xt, h_tt, e, e2)

        current, terms = evaluate(x, t)
        jtj = None
        for _ in range(steps):
            h_xx, h_xt, h_tt, neg_gx, neg_gt = terms
            neg_g = (neg_gx.T @ self._a32).astype(np.float64)  # (P, K)
            if kt:
                neg_g = np.concatenate([neg_g, (neg_gt.T @ self._b32).astype(np.float64)], axis=1)
            if jtj is None:  # formed once at the start point, reused by every step of this run
                jtj = self._normal_matrix(h_xx, h_xt, h_tt)
            diag = np.diagonal(jtj, axis1=1, axis2=2)
            damped = jtj + (mu[:, None] * (diag + 1e-12))[:, :, None] * eye
            step = np.linalg.solve(damped, neg_g[:, :, None])[:, :, 0].T  # (K + Kt, P)
            tx, tt = x + step[:k], t + step[k:]
            trial, trial_terms = evaluate(tx, tt)
            better = trial < current
            rejected = np.flatnonzero(~better)
            if rejected.size:  # keep the current point for these problems
                tx[:, rejected], tt[:, rejected] = x[:, rejected], t[:, rejected]
                for new, old in zip(trial_terms, terms):
                    new[:, rejected] = old[:, rejected]
            x, t, terms = tx, tt, trial_terms
            current = np.where(better, trial, current)
            mu = np.clip(np.where(better, mu * 0.3, mu * 10.0), 1e-7, 1e8)
        return x, t
