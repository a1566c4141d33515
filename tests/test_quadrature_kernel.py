"""The compiled texel quadrature against the BRDF written out with model/brdf.py's own functions."""

import numba
import numpy as np
import pytest

from usd_shexp.model.brdf import ggx_d, schlick_weight, smith_v
from usd_shexp.baselines.quadrature_kernel import texel_terms


def _unit(rng, n):
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _direct(n, v, alpha, dirs, lw):
    """E0, E1 per sample by the textbook formula: sum_t Lw_t D(n.h) V(n.v, n.l) max(n.l, 0) (x F_w for E1)."""
    h = v[:, None, :] + dirs[None, :, :]
    h /= np.linalg.norm(h, axis=-1, keepdims=True)
    nl = np.einsum("ic,tc->it", n, dirs)
    nv = np.clip(np.sum(n * v, axis=1), 1e-4, 1.0)[:, None]
    nh = np.einsum("ic,itc->it", n, h)
    vh = np.einsum("ic,itc->it", v, h)
    nlc = np.maximum(nl, 0.0)
    w = ggx_d(nh, alpha) * smith_v(nv, nlc, alpha) * nlc
    return w @ lw, (w * schlick_weight(vh)) @ lw


@pytest.mark.parametrize("dtype, rtol", [(np.float64, 1e-10), (np.float32, 1e-4)])  # float32: per-texel terms in float32
def test_kernel_matches_the_formula(dtype, rtol):
    rng = np.random.default_rng(3)
    n, v, dirs = _unit(rng, 40), _unit(rng, 40), _unit(rng, 700)
    v = np.where(np.sum(n * v, axis=1, keepdims=True) < 0, -v, v)  # viewers above the surface
    lw = rng.uniform(0.0, 2.0, (700, 3)) / 700
    alphas = np.array([0.25, 0.6, 1.0])
    e0 = np.empty((3, 40, 3))
    e1 = np.empty_like(e0)
    a2 = np.repeat((alphas**2)[:, None], 40, axis=1)
    texel_terms(n.astype(dtype), v.astype(dtype), a2.astype(dtype), dirs.astype(dtype), lw.astype(dtype), e0, e1)
    for i, a in enumerate(alphas):
        w0, w1 = _direct(n, v, a, dirs, lw)
        np.testing.assert_allclose(e0[i], w0, rtol=rtol)
        np.testing.assert_allclose(e1[i], w1, rtol=rtol, atol=rtol * np.abs(w1).max())


def test_result_does_not_depend_on_the_thread_count():
    rng = np.random.default_rng(4)
    n, v, dirs = _unit(rng, 90), _unit(rng, 90), _unit(rng, 500).astype(np.float32)
    lw = rng.uniform(0.0, 1.0, (500, 3)).astype(np.float32)
    a2 = np.full((2, 90), 0.3, np.float32)
    a2[1] = 0.8
    out = []
    before = numba.get_num_threads()
    try:
        for threads in (1, numba.config.NUMBA_NUM_THREADS):
            numba.set_num_threads(threads)
            e0, e1 = np.empty((2, 90, 3)), np.empty((2, 90, 3))
            texel_terms(n.astype(np.float32), v.astype(np.float32), a2, dirs, lw, e0, e1)
            out.append((e0, e1))
    finally:
        numba.set_num_threads(before)
    assert np.array_equal(out[0][0], out[1][0]) and np.array_equal(out[0][1], out[1][1])


def _multi(n, v, a2, dirs, lws, dtype):
    from usd_shexp.baselines.quadrature_kernel import texel_terms_multi

    lw = np.ascontiguousarray(np.stack([l.T for l in lws]), dtype=dtype)
    e0 = np.empty((len(lws),) + a2.shape + (3,))
    e1 = np.empty_like(e0)
    texel_terms_multi(n.astype(dtype), v.astype(dtype), a2.astype(dtype), dirs.astype(dtype), lw, e0, e1)
    return e0, e1


@pytest.mark.parametrize("dtype, rtol", [(np.float64, 1e-10), (np.float32, 1e-4)])
def test_multi_environment_kernel_matches_the_formula(dtype, rtol):
    rng = np.random.default_rng(5)
    n, v, dirs = _unit(rng, 30), _unit(rng, 30), _unit(rng, 900)  # 900 texels: blocks of 256 and a partial one
    v = np.where(np.sum(n * v, axis=1, keepdims=True) < 0, -v, v)
    lws = [rng.uniform(0.0, 2.0, (900, 3)) / 900 for _ in range(2)]
    alphas = np.array([0.3, 0.9])
    e0, e1 = _multi(n, v, np.repeat((alphas**2)[:, None], 30, axis=1), dirs, lws, dtype)
    for c, lw in enumerate(lws):
        for i, a in enumerate(alphas):
            w0, w1 = _direct(n, v, a, dirs, lw)
            np.testing.assert_allclose(e0[c, i], w0, rtol=rtol)
            np.testing.assert_allclose(e1[c, i], w1, rtol=rtol, atol=rtol * np.abs(w1).max())


def test_multi_kernel_values_do_not_depend_on_threads_alphas_or_other_environments():
    rng = np.random.default_rng(6)
    n, v, dirs = _unit(rng, 50), _unit(rng, 50), _unit(rng, 600)
    lws = [rng.uniform(0.0, 1.0, (600, 3)) for _ in range(3)]
    a2 = np.stack([np.full(50, 0.09), np.full(50, 0.64)])
    before = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = _multi(n, v, a2, dirs, lws, np.float32)
    finally:
        numba.set_num_threads(before)
    full = _multi(n, v, a2, dirs, lws, np.float32)
    alone = _multi(n, v, a2[1:], dirs, lws[2:], np.float32)  # the last environment, the second alpha only
    for a, b in zip(one, full):
        assert np.array_equal(a, b)
    assert np.array_equal(alone[0][0, 0], full[0][2, 1]) and np.array_equal(alone[1][0, 0], full[1][2, 1])
