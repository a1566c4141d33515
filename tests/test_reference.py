"""Ground-truth reflectance: the published split-sum LUT values and internal consistency."""

import numpy as np
import pytest

from usd_shexp import Environment, reflectance
from usd_shexp.model.brdf import dfg_table
from usd_shexp.baselines.reference import reflectance_terms, reflectance_terms_multi

# method.md: (n.v, perceptual roughness, A, B), computed two independent ways.
TABLE = [
    (1.0, 0.5, 0.91578, 0.00003),
    (0.5, 0.5, 0.83492, 0.02235),
    (0.25, 0.5, 0.75925, 0.08083),
    (1.0, 0.25, 0.99569, 0.00000),
    (1.0, 0.75, 0.62684, 0.00005),
    (1.0, 1.0, 0.30682, 0.00003),
    (0.1, 0.1, 0.41577, 0.57835),
]


def _frame(mu, seed):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=3)
    n /= np.linalg.norm(n)
    t = np.cross(n, rng.normal(size=3))
    t /= np.linalg.norm(t)
    return n[None], (mu * n + np.sqrt(1 - mu * mu) * t)[None]


@pytest.mark.parametrize("mu,r,a_ref,b_ref", TABLE)
def test_constant_environment_reproduces_split_sum_lut(mu, r, a_ref, b_ref):
    env = Environment.constant(1.0)
    for seed in (0, 1):  # arbitrary frames: the answer must not depend on the cube's axes
        n, v = _frame(mu, seed)
        e_f1 = reflectance(env, n, v, r * r, f0=1.0)[0]
        e_f0 = reflectance(env, n, v, r * r, f0=0.0)[0]
        assert abs((e_f1 - e_f0)[0] - a_ref) < 1e-3
        assert abs(e_f0[0] - b_ref) < 1e-3
        np.testing.assert_allclose(e_f1, e_f1[0])  # grey in, grey out


@pytest.mark.parametrize("mu,r,a_ref,b_ref", TABLE)
def test_dfg_table_matches_published_values(mu, r, a_ref, b_ref):
    a, b = dfg_table().scale_bias(np.array([mu]), np.array([r * r]))
    assert abs(a[0] - a_ref) < 1e-3 and abs(b[0] - b_ref) < 1e-3


def test_texel_and_half_vector_quadratures_agree_on_a_real_pattern():
    # alpha near the switch between the two methods: both integrate the same piecewise-constant map.
    rng = np.random.default_rng(0)
    env = Environment.from_cube(rng.random((6, 4, 4, 3)))
    n, v = _frame(0.7, 3)
    from usd_shexp.baselines import reference

    quad = reference._terms(env, n, v, [0.3], 0.3)
    sampled = reference._sampled_terms(env, n, v, np.array([0.3]), nodes=400)
    np.testing.assert_allclose(quad[0][0], sampled[0], rtol=3e-3)
    np.testing.assert_allclose(quad[1][0], sampled[1], rtol=6e-3)  # E1 is small: texel edges converge slower


def test_layout_independence_and_linearity_in_f0():
    d = np.random.default_rng(1).normal(size=(64, 3))
    n = d / np.linalg.norm(d, axis=1, keepdims=True)
    v = np.tile([[0.0, 0.0, 1.0]], (64, 1))
    n[:, 2] = np.abs(n[:, 2])
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    from usd_shexp.envmap import cubemap

    cube = Environment.from_cube(0.2 + np.maximum(cubemap.texel_directions(32), 0))
    ll = cube.to_latlong(128)
    e_cube = reflectance(cube, n, v, 0.5)
    e_ll = reflectance(ll, n, v, 0.5)
    np.testing.assert_allclose(e_ll, e_cube, rtol=5e-3)
    e0, e1 = reflectance_terms(cube, n, v, 0.5)
    f0 = np.array([1.0, 0.766, 0.336])
    np.testing.assert_allclose(reflectance(cube, n, v, 0.5, f0=f0), f0 * e0 + (1 - f0) * e1, rtol=1e-9)


def test_vectorised_alpha_and_multi_alpha_agree():
    rng = np.random.default_rng(2)
    env = Environment.from_latlong(rng.random((64, 128, 3)))
    n, v = _frame(0.6, 4)
    n, v = np.repeat(n, 3, 0), np.repeat(v, 3, 0)
    alphas = np.array([0.25, 0.5, 1.0])
    per_sample = reflectance(env, n, v, alphas)
    multi = reflectance_terms_multi(env, n[:1], v[:1], alphas)
    for i in range(3):
        np.testing.assert_allclose(per_sample[i], multi[i][0][0], rtol=1e-5)


@pytest.mark.slow
def test_the_shipped_dfg_table_is_the_computed_one_bit_for_bit():
    """usd_shexp/dfg_table.npz saves every process seconds; it must equal a fresh computation exactly
    (regenerate with usd_shexp.model.brdf.write_shipped_table() after changing the quadrature)."""
    from usd_shexp.model import brdf

    assert brdf.SHIPPED_TABLE.is_file(), f"{brdf.SHIPPED_TABLE} is missing from the package"
    shipped, fresh = brdf.dfg_table(), brdf.DFGTable()
    assert shipped.s.tobytes() == fresh.s.tobytes() and shipped.b.tobytes() == fresh.b.tobytes()


def test_a_batch_gives_each_environment_its_own_values_bit_for_bit():
    # The shared-weight quadrature of many environments (the preview's captures) against one at a time,
    # and against the one-environment kernel summing every texel in its natural order.
    from usd_shexp.baselines import reference
    from usd_shexp.baselines.quadrature_kernel import texel_terms
    from usd_shexp.baselines.reference import reflectance_terms_batch

    rng = np.random.default_rng(7)
    envs = [Environment.from_latlong(rng.gamma(0.5, 2.0, (32, 64, 3))) for _ in range(3)]
    n = rng.normal(size=(40, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = n + 0.8 * rng.normal(size=(40, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    v = np.where(np.sum(n * v, axis=1, keepdims=True) < 0.05, n, v)  # viewers above the surface
    alphas = (0.3, 0.7)
    batch = reflectance_terms_batch(envs, n, v, alphas)
    for env, terms in zip(envs, batch):
        alone = reflectance_terms_multi(env, n, v, alphas)
        for (b0, b1), (a0, a1) in zip(terms, alone):
            assert np.array_equal(b0, a0) and np.array_equal(b1, a1)
        e0, e1 = np.empty((2, 40, 3)), np.empty((2, 40, 3))
        a2 = np.repeat(np.square(alphas)[:, None], 40, axis=1)
        quad = reference._quadrature_env(env, min(alphas))  # the texels split to resolve alpha 0.3
        lw = quad.radiance().astype(np.float64) * quad.solid_angles()[:, None]
        texel_terms(n, v, a2, quad.texel_directions(), lw, e0, e1)  # float64, all texels, in order
        for k, (b0, b1) in enumerate(terms):
            np.testing.assert_allclose(b0, e0[k], rtol=2e-5)  # float32 terms (alpha >= 0.2), blocked sums
            np.testing.assert_allclose(b1, e1[k], rtol=2e-5, atol=2e-5 * np.abs(e1[k]).max())


def test_batch_with_one_alpha_per_sample_is_each_sample_alone():
    """``reflectance_terms_batch`` with an ``(N,)`` alpha entry: sample i of environment c is the quadrature of
    environment c at sample i's alpha, as a call with it alone gives, when the samples share a
    ``quadrature_key`` (what ``usd-shexp render`` batches its per-pixel references with); a batch that mixes
    keys integrates on its smallest alpha's finer cells, the same integral to 1e-2 (the small Fresnel tail E1 moves most)."""
    from usd_shexp.baselines.reference import quadrature_key, reflectance_terms_batch

    rng = np.random.default_rng(4)
    envs = [Environment.from_cube(rng.random((6, 16, 16, 3)) * 2.0) for _ in range(3)]
    n = rng.standard_normal((4, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    v = n + 0.5 * rng.standard_normal((4, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    for alpha, rtol in ((np.array([0.75, 0.8, 0.9, 1.0]), 1e-12), (np.array([0.3, 0.5, 0.8, 1.0]), 1e-2)):
        same = len({quadrature_key(envs[0], a) for a in alpha}) == 1
        assert same == (rtol < 1e-6)
        terms = reflectance_terms_batch(envs, n, v, [alpha])
        for c, env in enumerate(envs):
            for i in range(4):
                e0, e1 = reflectance_terms(env, n[i:i + 1], v[i:i + 1], alpha[i])
                np.testing.assert_allclose(terms[c][0][0][i], e0[0], rtol=rtol)
                np.testing.assert_allclose(terms[c][0][1][i], e1[0], rtol=rtol)
