"""The SHE fit: exact targets, closed forms, determinism, the dark probe, and QA against split-sum."""

import warnings

import numpy as np
import pytest

from envs import hdri, sun_and_sky
from usd_shexp import Environment, fit, qa, reflectance
from usd_shexp.fit import DARK_E0, Fitter, FitSettings, get_fitter
from usd_shexp.reference import reflectance_terms
from usd_shexp.splitsum import SplitSum


@pytest.fixture(scope="module")
def fitter():
    return get_fitter(FitSettings())


def test_targets_match_exact_reflectance(fitter):
    env = sun_and_sky(32)
    e0, e1 = fitter.targets(env)
    sel = slice(0, 200)
    r0, r1 = reflectance_terms(env, fitter.n[sel], fitter.v[sel], fitter.alpha[sel])
    # Midpoint rule on the 32-face target grid vs the reference's finer cells: within 0.5 %.
    np.testing.assert_allclose(e0[sel], r0, rtol=5e-3, atol=1e-3 * r0.max())
    np.testing.assert_allclose(e1[sel], r1, rtol=5e-3, atol=1e-3 * r1.max())


def test_constant_environment_is_reproduced_exactly(fitter):
    env = Environment.constant([2.0, 1.0, 0.25])
    probe = fitter.fit(env)
    n, v, a = fitter.n[:300], fitter.v[:300], fitter.alpha[:300]
    np.testing.assert_allclose(probe.evaluate(n, v, a), reflectance(env, n, v, a), rtol=2e-3)
    np.testing.assert_allclose(probe.q, 0.0, atol=2e-3)  # only the DFG table's interpolation error is left


def test_same_seed_gives_bit_identical_coefficients():
    env = sun_and_sky(16)
    a = Fitter(FitSettings(samples=512, target_face=16)).fit(env)
    b = Fitter(FitSettings(samples=512, target_face=16)).fit(env)
    c = Fitter(FitSettings(samples=512, target_face=16, seed=1)).fit(env)
    assert a.bit_equal(b)
    assert not a.bit_equal(c)


def test_black_environment_fits_the_documented_dark_probe(fitter):
    with pytest.warns(UserWarning, match="black"):
        probe = fitter.fit(Environment.constant(0.0))
    assert np.all(np.isfinite(probe.p)) and np.all(np.isfinite(probe.q))
    e = probe.evaluate(np.array([[0.0, 1.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]), 0.5)
    s = reflectance(Environment.constant(1.0), np.array([[0.0, 1.0, 0.0]]), np.array([[0.0, 1.0, 0.0]]), 0.5)
    np.testing.assert_allclose(e, DARK_E0 * s, rtol=2e-3)


def test_linear_refinement_beats_the_plain_log_fit():
    env = sun_and_sky(32)
    log_only = Fitter(FitSettings(refine_steps=0, reweight=0)).fit(env)
    refined = Fitter(FitSettings()).fit(env)
    views = qa.sphere_views(8)
    result = qa.compare(env, {"log": log_only, "refined": refined}, views=views)
    for mat in qa.MATERIALS:
        assert np.mean(np.log(result.ratio(mat, "refined", "log"))) < np.log(0.8)


def test_fit_rejects_bad_settings():
    with pytest.raises(ValueError, match="alpha_range"):
        Fitter(FitSettings(alpha_range=(0.5, 0.2)))
    with pytest.raises(ValueError, match="too few"):
        Fitter(FitSettings(samples=16))


def test_fit_function_shares_tables_between_calls():
    env = sun_and_sky(16)
    a = fit(env, samples=512, target_face=16)
    b = fit(env, samples=512, target_face=16)
    assert a.bit_equal(b)
    assert get_fitter(FitSettings(samples=512, target_face=16)) is get_fitter(FitSettings(samples=512, target_face=16))


def test_she_beats_split_sum_at_mid_and_high_roughness_on_a_real_hdri(fitter):
    env = hdri("night")
    views = qa.sphere_views(8)
    alphas = (0.49, 0.64, 0.81, 1.0)
    probe = fitter.fit(env)
    ss = SplitSum.from_environment(env, face_size=64, samples=512)
    result = qa.compare(env, {"she": probe, "splitsum": ss}, alphas=alphas, views=views)
    assert np.all(result.ratio("gold") < 0.8)
    assert np.mean(np.log(result.ratio("dielectric"))) < 0.0
