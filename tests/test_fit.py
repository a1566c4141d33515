"""The SHE fit: exact targets, closed forms, determinism, the dark probe, and QA against split-sum."""

import warnings
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from envs import HDRI, sun_and_sky
from usd_shexp import Environment, fit, reflectance
from usd_shexp.qa import protocol as qa
from usd_shexp.fitting.fit import DARK_E0, TALK, Fitter, FitSettings, get_fitter
from usd_shexp.baselines.reference import reflectance_terms
from usd_shexp.baselines.splitsum import SplitSum


@pytest.fixture(scope="module")
def fitter():
    return get_fitter(FitSettings())


@pytest.mark.parametrize("face, rtol", [(16, 1.2e-2), (32, 5e-3)])
def test_targets_match_exact_reflectance(face, rtol):
    fitter = get_fitter(FitSettings(samples=512, target_face=face))
    env = sun_and_sky(32)
    e0, e1 = fitter.targets(env)
    sel = slice(0, 200)
    r0, r1 = reflectance_terms(env, fitter.n[sel], fitter.v[sel], fitter.alpha[sel])
    # Midpoint rule on the target grid (face 16: also the 32 -> 16 box average) vs the reference's finer cells.
    np.testing.assert_allclose(e0[sel], r0, rtol=rtol, atol=1e-3 * r0.max())
    np.testing.assert_allclose(e1[sel], r1, rtol=rtol, atol=1e-3 * r1.max())


def test_constant_environment_is_reproduced_exactly(fitter):
    env = Environment.constant([2.0, 1.0, 0.25])
    probe = fitter.fit(env)
    n, v, a = fitter.n[:300], fitter.v[:300], fitter.alpha[:300]
    # only the DFG table's interpolation error (and the targets' quadrature error) is left; P's bands above 0,
    # sharpened at grazing views (P's lobe), carry a little of it there
    np.testing.assert_allclose(probe.evaluate(n, v, a), reflectance(env, n, v, a), rtol=2.5e-3)
    np.testing.assert_allclose(probe.q, 0.0, atol=2e-3)
    # E1 = B exactly: T = 1 but for the face-16 targets' quadrature error (largest at the range's alpha 0.18)
    assert np.max(np.abs(probe.log_tail(n, v, a))) < 4e-3
    f0 = np.array([0.04, 0.5, 1.0])
    np.testing.assert_allclose(probe.evaluate(n, v, a, f0=f0), reflectance(env, n, v, a, f0=f0), rtol=2.5e-3)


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
    # The log fit leaves T = 1 (the talk's tail) and the Jensen bias; the refinement fits both away.
    # (Without probe lights, so that SHE has the sun to fit.)
    env = sun_and_sky(32)
    log_only = Fitter(FitSettings(samples=2048, refine_steps=0, reweight=0, lights=0)).fit(env)
    refined = Fitter(FitSettings(samples=2048, lights=0)).fit(env)
    views = qa.sphere_views(8)
    result = qa.compare(env, {"log": log_only, "refined": refined}, views=views)
    assert np.mean(np.log(result.ratio("dielectric", "refined", "log"))) < np.log(0.6)
    assert np.mean(np.log(result.ratio("gold", "refined", "log"))) < np.log(0.9)


def test_fitted_tail_factor_beats_the_talks_tail():
    env = sun_and_sky(32)
    base = FitSettings(samples=1024, lights=0)
    no_tail = Fitter(replace(base, t_degree=-1)).fit(env)
    tail = Fitter(base).fit(env)
    assert no_tail.t.shape == (0, 3) and tail.t.shape == ((base.t_degree + 1) ** 2, 3)
    result = qa.compare(env, {"tail": tail, "none": no_tail}, views=qa.sphere_views(8), materials={"dielectric": qa.MATERIALS["dielectric"]})
    assert np.mean(np.log(result.ratio("dielectric", "tail", "none"))) < np.log(0.9)


def test_talk_preset_is_the_talks_model():
    assert FitSettings.preset("talk") is TALK and FitSettings.preset("default") == FitSettings()
    assert (TALK.p_degree, TALK.q_degree, TALK.t_degree, TALK.attenuation) == (4, 2, -1, (0.5, 0.5, 0.5))
    probe = fit(Environment.constant(1.0), settings=replace(TALK, samples=512, target_face=16))
    assert probe.nbytes() == 396 and probe.attenuation == (0.5, 0.5, 0.5) and probe.t_degree == -1
    with pytest.raises(ValueError, match="unknown fit preset 'fast'"):
        FitSettings.preset("fast")


def test_coefficients_do_not_depend_on_the_blas_thread_count():
    from threadpoolctl import threadpool_limits

    env = sun_and_sky(16)
    probes = []
    for threads in (1, 2, 4):
        with threadpool_limits(limits=threads):
            probes.append(Fitter(FitSettings(samples=512, target_face=16)).fit(env))
    assert all(p.bit_equal(probes[0]) for p in probes[1:])


def test_fit_rejects_bad_settings():
    with pytest.raises(ValueError, match="alpha_range"):
        Fitter(FitSettings(alpha_range=(0.5, 0.2)))
    with pytest.raises(ValueError, match="too few"):
        Fitter(FitSettings(samples=16))
    with pytest.raises(ValueError, match="t_degree"):
        Fitter(FitSettings(t_degree=-2))
    with pytest.raises(ValueError, match="attenuation"):
        Fitter(FitSettings(q_attenuation=-0.1))
    with pytest.raises(ValueError, match=r"light_min_share in \[0, 1\), got 6, 1.5, 8.0, 1.0"):
        Fitter(FitSettings(light_min_share=1.0))


def test_fit_function_shares_tables_between_calls():
    env = sun_and_sky(16)
    a = fit(env, samples=512, target_face=16)
    b = fit(env, samples=512, target_face=16)
    assert a.bit_equal(b)
    assert get_fitter(FitSettings(samples=512, target_face=16)) is get_fitter(FitSettings(samples=512, target_face=16))




def test_she_beats_split_sum_at_every_roughness_on_a_real_hdri(fitter):
    path = HDRI / "night.exr"
    assert path.is_file(), f"{path} is missing: the QA HDRIs ship with the repository (samples/hdri)"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # negative texels clamped
        env = Environment.load(path)
    views = qa.sphere_views(8)
    alphas = qa.QA_ALPHAS
    probe = fitter.fit(env)
    assert len(probe.lights) == fitter.settings.lights  # the night's lamps and moon become probe lights
    ss = SplitSum.from_environment(env, face_size=64, samples=512)
    result = qa.compare(env, {"she": probe, "splitsum": ss}, alphas=alphas, views=views)
    # measured (8 px views, face-64 split-sum): gold 0.02-0.11, dielectric 0.03-0.12 of split-sum's MSE
    assert np.all(result.ratio("gold") < 0.3) and np.all(result.ratio("dielectric") < 0.3)


def test_alpha_emphasis_closed_form():
    """max(1, (alpha / knee)^-e), or (alpha / alpha_lo)^-e without a knee (the form layers before the knee had)."""
    from usd_shexp.fitting.fit import FitSettings

    alpha = np.array([0.18, 0.25, 0.49, 0.64, 0.81, 1.0])
    s = FitSettings()
    assert (s.alpha_emphasis, s.alpha_emphasis_knee) == (2.0, 0.64)
    np.testing.assert_allclose(s.emphasis(alpha), [(0.64 / 0.18) ** 2, (0.64 / 0.25) ** 2, (0.64 / 0.49) ** 2, 1, 1, 1])
    old = FitSettings(alpha_range=(0.25, 1.0), alpha_emphasis=1.0, alpha_emphasis_knee=0.0)
    np.testing.assert_allclose(old.emphasis(alpha), 0.25 / alpha)
    with pytest.raises(ValueError, match="alpha_emphasis_knee in \\[0, 1\\]"):
        Fitter(FitSettings(alpha_emphasis_knee=1.5))


def test_fit_settings_round_trip_through_a_layer(tmp_path):
    """customLayerData holds every preset's settings (empty and 4-long tuples included) and gives them back."""
    from dataclasses import asdict

    from pxr import Sdf

    from usd_shexp.fitting.fit import PRESETS, FitSettings
    from usd_shexp.usd.bake.report import vt

    path = str(tmp_path / "record.usda")
    layer = Sdf.Layer.CreateNew(path)
    layer.customLayerData = {name: vt(asdict(settings)) for name, settings in PRESETS.items()}
    layer.Save()
    back = Sdf.Layer.OpenAsAnonymous(path).customLayerData
    for name, settings in PRESETS.items():
        assert FitSettings.from_record(dict(back[name])) == settings, name
    assert FitSettings.from_record(dict(back["talk"])).p_alpha_degrees == ()


def test_a_record_from_before_the_tail_and_attenuation_reads_as_the_model_it_was():
    """Layers baked before issue 10 record no t_degree / attenuation: they were the talk's model."""
    from usd_shexp.fitting.fit import TALK, FitSettings

    old = {"p_degree": 4, "q_degree": 2, "alpha_range": [0.25, 1.0], "samples": 2048, "seed": 3, "target_face": 32,
           "refine_steps": 5, "reweight": 2, "reweight_power": 0.5, "alpha_bins": 6}
    settings = FitSettings.from_record(old)
    assert settings.t_degree == -1 and settings.attenuation == (0.5, 0.5, 0.5) and settings.alpha_emphasis == 0.0
    assert settings.seed == 3 and settings.alpha_range == (0.25, 1.0)
    assert settings == FitSettings(**{**old, "alpha_range": (0.25, 1.0)}, t_degree=TALK.t_degree,
                                   p_attenuation=0.5, q_attenuation=0.5, t_attenuation=0.5, alpha_emphasis=0.0,
                                   lights=0, p_alpha_degrees=(), q_alpha_degree=-1, p_lobe=(0.0, 1.0, 0.0, 1.0),
                                   alpha_emphasis_knee=0.0, work_face=0)
    # a layer from before the working cube was fitted at its capture's resolution (its captures: face-64 cubes)
    assert FitSettings.from_record(old).working_face() == 0 and FitSettings().working_face() == 64
    # a layer from before the probe lights (tail and attenuation recorded) was fitted without lights
    tail_era = {**old, "t_degree": 2, "p_attenuation": 0.25, "q_attenuation": 0.1, "t_attenuation": 0.0}
    assert FitSettings.from_record(tail_era).lights == 0
    # ... and one from before the alpha terms (lights recorded) without them; a recorded list reads as a tuple
    light_era = {**tail_era, "lights": 6, "light_threshold": 3.0, "light_radius": 8.0, "light_min_share": 0.005}
    assert (FitSettings.from_record(light_era).p_alpha_degrees, FitSettings.from_record(light_era).q_alpha_degree) == ((), -1)
    assert FitSettings.from_record({**light_era, "p_alpha_degrees": [2, 1]}).p_alpha_degrees == (2, 1)
    with pytest.raises(ValueError, match="unknown fit settings"):
        FitSettings.from_record({**old, "lobes": 2})


def test_grouped_target_tables_equal_the_dense_products():
    from usd_shexp.fitting.fit_samples import fit_samples, target_weights
    from usd_shexp.fitting.target_tables import TargetTables

    n, v, alpha = fit_samples(512, (0.25, 1.0), seed=3)
    w0, w1 = target_weights(n, v, alpha, 8)
    tables = TargetTables(n, w0, w1)
    built = TargetTables.from_samples(n, v, alpha, 8)  # group by group, never the dense tables
    assert (built.samples, built.texels) == (tables.samples, tables.texels) == w0.shape
    for (rows, cols, table), (rows_b, cols_b, table_b) in zip(tables.groups, built.groups, strict=True):
        np.testing.assert_array_equal(rows, rows_b)
        np.testing.assert_array_equal(cols, cols_b)
        np.testing.assert_allclose(table_b, table, rtol=1e-6, atol=0)
    assert sorted(np.concatenate([rows for rows, _, _ in tables.groups]).tolist()) == list(range(512))
    assert tables.nbytes < 0.8 * (w0.nbytes + w1.nbytes)  # the exact zeros below the surface are gone
    radiance = np.random.default_rng(0).random((w0.shape[1], 5)).astype(np.float32)
    e0, e1 = tables.products(radiance)
    np.testing.assert_allclose(e0, w0.astype(np.float64) @ radiance, rtol=1e-5)
    np.testing.assert_allclose(e1, w1.astype(np.float64) @ radiance, rtol=1e-5)


def test_factored_and_tabulated_normal_matrices_agree_with_the_dense_sum():
    from usd_shexp.fitting.refine import TABLE_MIN_PROBLEMS, Refiner

    rng = np.random.default_rng(1)
    a, b = rng.normal(size=(300, 6)), rng.normal(size=(300, 3))
    refiner = Refiner(a, b)
    p = TABLE_MIN_PROBLEMS
    u, w = (rng.random((300, p)).astype(np.float32) + 0.5 for _ in range(2))
    c11, c22 = (rng.random((300, p)).astype(np.float32) + 0.1 for _ in range(2))
    c12 = (0.9 * np.sqrt(c11 * c22) * rng.uniform(-1, 1, (300, p))).astype(np.float32)  # a PSD 2 x 2 per sample
    sqrt_det = np.sqrt(c11 * c22 - c12 * c12)
    table = refiner._normal_matrix(u, w, c11, c12, c22, sqrt_det)  # p problems: the outer-product table
    factored = refiner._normal_matrix(u[:, :3], w[:, :3], c11[:, :3], c12[:, :3], c22[:, :3], sqrt_det[:, :3])
    for q in range(3):  # J^T J = sum_s [h_xx a a^T, h_xt a b^T; ., h_tt b b^T]
        u64, w64 = u[:, q].astype(np.float64), w[:, q].astype(np.float64)
        h_tt = c22[:, q] * w64 * w64
        h_xt = c12[:, q] * u64 * w64 + h_tt
        h_xx = c11[:, q] * u64 * u64 + c12[:, q] * u64 * w64 + h_xt
        dense = np.block([[(a * h_xx[:, None]).T @ a, (a * h_xt[:, None]).T @ b],
                          [(b * h_xt[:, None]).T @ a, (b * h_tt[:, None]).T @ b]])
        np.testing.assert_allclose(table[q], dense, rtol=1e-4, atol=1e-4 * np.abs(dense).max())
        np.testing.assert_allclose(factored[q], dense, rtol=1e-4, atol=1e-4 * np.abs(dense).max())
