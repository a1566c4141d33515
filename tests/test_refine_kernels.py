"""The compiled passes of the refinement against plain numpy and LAPACK."""

import numpy as np
import pytest

from usd_shexp.fitting.refine_kernels import (
    KEPT,
    NO_TAIL,
    TAIL,
    damped_solve,
    error_products,
    normal_weights,
    residual_pass,
    weight_terms,
)

RNG = np.random.default_rng(7)


def _f32(*shape, low=0.1, high=2.0):
    return RNG.uniform(low, high, shape).astype(np.float32)


def test_damped_solve_matches_lapack_and_gives_a_zero_step_for_a_degenerate_matrix():
    a = RNG.normal(size=(5, 9, 30))
    jtj = a @ a.transpose(0, 2, 1)
    jtj[3] = 0.0  # degenerate: no curvature at all
    mu = np.array([1e-7, 1e-3, 1.0, 1e-3, 1e3])
    rhs = RNG.normal(size=(5, 9))
    out = np.full_like(rhs, np.nan)
    damped_solve(jtj, mu, rhs, out)
    for p in (0, 1, 2, 4):
        damped = jtj[p] + mu[p] * (np.diag(np.diag(jtj[p])) + 1e-12 * np.eye(9))
        np.testing.assert_allclose(out[p], np.linalg.solve(damped, rhs[p]), rtol=1e-9, atol=1e-12)
    # (0 + mu 1e-12) is still positive definite: the tiny ridge gives a finite (huge) step;
    # a truly zero matrix with mu = 0 is the breakdown case.
    out0 = np.full((1, 9), np.nan)
    damped_solve(np.zeros((1, 9, 9)), np.zeros(1), rhs[:1], out0)
    assert np.all(out0 == 0.0)


@pytest.mark.parametrize("mode", [NO_TAIL, TAIL, KEPT])
def test_residual_pass_is_the_cost_and_gradient_terms(mode):
    rows, p = 37, 5
    u, w, c11, c22, d1, d2 = (_f32(rows, p) for _ in range(6))
    c12 = (0.5 * np.sqrt(c11 * c22)).astype(np.float32)
    w_in = w.copy()
    gx, gt = np.empty_like(u), np.empty_like(u)
    cost = np.zeros(p)
    residual_pass(u, w, mode, c11, c12, c22, d1, d2, gx, gt, cost)
    u64 = u.astype(np.float64)
    wv = {NO_TAIL: u64, TAIL: w_in.astype(np.float64) * u64, KEPT: w_in.astype(np.float64)}[mode]
    r1 = c11 * u64 + c12 * wv - d1
    r2 = c12 * u64 + c22 * wv - d2
    close = dict(rtol=1e-5, atol=1e-5 * float(np.max(np.abs(r1 * u64))))  # float32 vs float64 rounding
    np.testing.assert_allclose(gt, r2 * wv, **close)
    np.testing.assert_allclose(gx, r1 * u64 + r2 * wv, **close)
    # cost = sum_s u (r1 - d1) + w (r2 - d2), the weighted squared error less its constant
    np.testing.assert_allclose(cost, np.sum(u64 * (r1 - d1) + wv * (r2 - d2), axis=0), rtol=1e-5, atol=close["atol"] * rows)
    if mode == TAIL:
        np.testing.assert_allclose(w, wv, rtol=1e-6)  # w now holds PQ T


def test_weight_error_and_normal_passes_equal_the_numpy_expressions_bit_for_bit():
    m, p, bins = 41, 4, 3
    mixed, root_det = _f32(3, bins, p), _f32(bins, p)
    sample_bin = RNG.integers(0, bins, m)
    emphasis, sa, sb = _f32(m), _f32(m), _f32(m)
    t0, t1 = _f32(m, p), _f32(m, p)
    out = np.empty((6, m, p), np.float32)
    weight_terms(mixed, root_det, sample_bin, emphasis, sa, sb, t0, t1, out)
    o11, o12, o22, od = (v[sample_bin] * emphasis[:, None] for v in (*mixed, root_det))
    sa1, sb1 = sa[:, None], sb[:, None]
    expected = (o11 * (sa1 * sa1), o12 * (sa1 * sb1), o22 * (sb1 * sb1),
                (o11 * t0 + o12 * t1) * sa1, (o12 * t0 + o22 * t1) * sb1, od * (sa1 * sb1))
    for got, want in zip(out, expected):
        np.testing.assert_array_equal(got, want)

    u, uw = _f32(m, p), _f32(m, p)
    prods = np.empty((3, m, p), np.float32)
    error_products(u, uw, sa, sb, t0, t1, prods)
    ea, eb = sa1 * u - t0, sb1 * uw - t1
    for got, want in zip(prods, (ea * ea, ea * eb, eb * eb)):
        np.testing.assert_array_equal(got, want)

    c11, c12, c22 = _f32(m, p), _f32(m, p), _f32(m, p)
    h = np.empty((3, m, p), np.float32)
    normal_weights(u, uw, c11, c12, c22, h)
    h_tt = c22 * uw * uw
    h_xt = c12 * (u * uw) + h_tt
    for got, want in zip(h, (c11 * u * u + c12 * (u * uw) + h_xt, h_xt, h_tt)):
        np.testing.assert_array_equal(got, want)
