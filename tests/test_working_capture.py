"""The fit's working cube: the lat-long splat's closed forms, and a finer capture's lights and QA error
against the fine search (the fit before), the truth of a synthetic sun and the same environment as a cube."""

from dataclasses import replace

import numpy as np
import pytest

from envs import SMALL_SUN, hdri, sky_and_small_sun
from usd_shexp import Environment
from usd_shexp.envmap import cubemap, latlong
from usd_shexp.envmap.cube_kernels import latlong_splat, splat_subdivision
from usd_shexp.fitting.fit import FitSettings, get_fitter
from usd_shexp.fitting.light_separation import LUMINANCE, extract_lights
from usd_shexp.fitting.working_capture import finer, split_lights
from usd_shexp.qa import protocol as qa

DEFAULT = FitSettings()
SPLIT = (DEFAULT.lights, DEFAULT.light_threshold, DEFAULT.light_radius, DEFAULT.light_min_share)


@pytest.mark.parametrize("height, face", [(512, 64), (1024, 64), (96, 64), (64, 16)])
def test_splat_keeps_a_constant_and_its_weights_are_the_cube_texels_solid_angles(height, face):
    rgb = np.array([0.5, 1.0, 2.0], np.float32)
    sums, weights = latlong_splat(height, np.broadcast_to(rgb, (height, 2 * height, 3)), face)
    np.testing.assert_allclose(sums / weights[:, None], np.broadcast_to(rgb, sums.shape), rtol=1e-12)
    np.testing.assert_allclose(weights.sum(), 4 * np.pi, rtol=1e-12)  # the sub-texels' exact solid angles
    # every sub-texel lands in the texel that holds its centre: the weights are the texels' solid angles up to
    # the sub-texels cut by a texel's edge (at least four sub-texels across the smallest texel)
    ratio = weights / cubemap.texel_solid_angles(face).reshape(-1)
    assert splat_subdivision(height, face) == max(1, -(-16 * face // height))
    assert 0.75 < ratio.min() and ratio.max() < 1.33


def test_splat_of_a_linear_field_is_the_texel_mean_to_a_sub_texel():
    """L = 1 + d.z: the cube texel's mean is 1 + z of its mean direction (closed form: a finer cube's texel
    directions averaged with their solid angles, face 64 x 16), to half a lat-long texel (pi / 1024 rad: a
    sub-texel carries its texel's centre value; measured 0.0018)."""
    height, face, k = 512, 64, 16
    d = latlong.texel_directions(height, 2 * height)
    sums, weights = latlong_splat(height, np.repeat(1.0 + d[..., 2:3], 3, axis=-1), face)
    fine = cubemap.texel_directions(face * k)[..., 2] * cubemap.texel_solid_angles(face * k)
    omega = cubemap.texel_solid_angles(face * k).reshape(6, face, k, face, k).sum(axis=(2, 4))
    want = 1.0 + fine.reshape(6, face, k, face, k).sum(axis=(2, 4)) / omega
    got = (sums[:, 0] / weights).reshape(6, face, face)
    assert np.max(np.abs(got - want)) < np.pi / 1024


def test_splat_of_some_texels_is_their_share_of_the_image():
    """The texel path (a peak's texels) and the image path put every sub-texel in the same cube texel."""
    rng = np.random.default_rng(3)
    img = rng.gamma(0.5, 2.0, (128, 256, 3)).astype(np.float32)
    some = np.sort(rng.choice(img.shape[0] * img.shape[1], 5000, replace=False))
    rest = np.setdiff1d(np.arange(img.shape[0] * img.shape[1]), some)
    whole, weights = latlong_splat(128, img, 32)
    parts = [latlong_splat(128, img.reshape(-1, 3)[idx], 32, idx) for idx in (some, rest)]
    np.testing.assert_allclose(parts[0][0] + parts[1][0], whole, rtol=1e-12, atol=1e-12 * whole.max())
    np.testing.assert_allclose(parts[0][1] + parts[1][1], weights, rtol=1e-12)


def test_a_latlong_is_reduced_and_a_cube_is_not():
    ll, cube = Environment(np.ones((8, 16, 3), np.float32), "latlong"), Environment.constant(1.0, 128)
    assert finer(ll, 64) and not finer(ll, 0) and not finer(cube, 64)
    reduced_ll, lights = split_lights(ll, 16, *SPLIT)
    assert reduced_ll.shape == (6, 16, 16) and lights.shape == (0, 7)
    np.testing.assert_allclose(reduced_ll.radiance(), 1.0, rtol=1e-6)  # a constant stays that constant
    assert split_lights(cube, 64, *SPLIT)[0] is cube  # no peak: the capture itself, as extract_lights gives it


def _sun(lights: np.ndarray) -> np.ndarray:
    """The light nearest the synthetic sun's direction."""
    return lights[int(np.argmax(lights[:, :3] @ SMALL_SUN[0]))]


def _angle(a, b) -> float:
    return float(np.degrees(np.arccos(np.clip(np.dot(a, b) / np.linalg.norm(a) / np.linalg.norm(b), -1, 1))))


def test_a_sun_much_smaller_than_a_working_texel_keeps_its_direction_size_and_power():
    """A 0.5 degree sun on a 1024 x 512 lat-long (texels 0.35 degrees), searched on the face-64 working cube
    (texels 0.8 to 1.8 degrees): the light of the fine search (the fit before), which is the truth to the
    fine texels' size; the face-64 cube's own search smears it over its texels."""
    env = sky_and_small_sun("latlong", 512)
    residual, lights = split_lights(env, 64, *SPLIT)
    _, fine = extract_lights(env, *SPLIT)
    assert residual.layout == "cube" and residual.shape == (6, 64, 64) and lights.shape == fine.shape == (1, 7)
    np.testing.assert_allclose(lights, fine, rtol=1e-6, atol=1e-7)  # the same texels: the same sums
    direction, diameter, power = SMALL_SUN
    sun = _sun(lights)
    assert _angle(sun[:3], direction) < 0.02  # degrees (measured 0.0095)
    np.testing.assert_allclose(sun[3:6], power, rtol=1e-4)  # the excess above the level: all but 2e-5 of it
    assert abs(sun[6] - diameter) < 0.3  # measured 0.74: a sun 1.4 texels across, its texels taken as caps
    _, coarse = extract_lights(sky_and_small_sun("cube", 64), *SPLIT)
    assert _angle(coarse[0, :3], direction) > 0.1 and coarse[0, 6] - diameter > 0.6  # measured 0.19, 0.72
    # power is kept: the residual cube's and the light's add up to the capture's (to the splat's weights)
    total = env.solid_angles() @ env.radiance().astype(np.float64)
    np.testing.assert_allclose(residual.solid_angles() @ residual.radiance().astype(np.float64) + lights[0, 3:6],
                               total, rtol=1e-5)


def _qa_mse(env: Environment, probes: dict) -> dict:
    result = qa.compare(env, probes, views=qa.sphere_views(16))
    return {name: np.concatenate([result.mse[name][m] for m in qa.MATERIALS]) for name in probes}


@pytest.mark.slow
def test_a_latlong_fits_as_the_same_environment_given_as_a_cube():
    """The synthetic sun and sky as a 1024 x 512 lat-long (on the face-64 working cube) and as a face-256
    cube (on its own texels, 0.2 to 0.45 degrees, like the lat-long's 0.35): the same light and the same QA
    error; and the lat-long as the fit before saw it (the fine search and targets, ``work_face = 0``)."""
    ll, cube = sky_and_small_sun("latlong", 512), sky_and_small_sun("cube", 256)
    fitter, before = get_fitter(DEFAULT), get_fitter(replace(DEFAULT, work_face=0))
    probes = {"latlong": fitter.fit(ll), "cube": fitter.fit(cube), "before": before.fit(ll)}
    a, b, c = (_sun(probes[k].lights) for k in ("latlong", "cube", "before"))
    assert _angle(a[:3], b[:3]) < 0.03 and _angle(a[:3], c[:3]) < 1e-4  # degrees; measured 0.020 and 0
    np.testing.assert_allclose(a[3:6], b[3:6], rtol=1e-4)
    np.testing.assert_allclose(a[3:6], c[3:6], rtol=1e-6)
    assert abs(a[6] - b[6]) < 0.1 and abs(a[6] - c[6]) < 1e-4  # measured 0.07 (the fine texels differ), 0
    mse = _qa_mse(ll, probes)  # against the lat-long's reference, each alpha and material
    np.testing.assert_allclose(mse["latlong"], mse["before"], rtol=0.01)  # measured within 0.24 %
    np.testing.assert_allclose(mse["latlong"], mse["cube"], rtol=0.06)  # measured within 4.3 %
    np.testing.assert_allclose(probes["latlong"].fit_error, probes["cube"].fit_error, rtol=1e-3)


def test_the_bakes_face_64_captures_fit_as_before():
    env = sky_and_small_sun("cube", 64)
    assert get_fitter(DEFAULT).fit(env).bit_equal(get_fitter(replace(DEFAULT, work_face=0)).fit(env))


@pytest.mark.slow
@pytest.mark.parametrize("name", ["courtyard", "night", "studio"])
def test_a_real_hdri_fits_as_at_its_own_resolution(name):
    """Each 1024 x 512 HDRI on the working cube against the fit before (the fine search and targets): as many
    lights, carrying the same power to 2.5 % (measured: courtyard 1.8 %, the others 0.05 %); the strongest
    is the same light, its direction within a tenth of its diameter and its luminance power within 8 % (courtyard, whose
    lights are pieces of a bright sky 9 to 14 degrees wide that the coarser search cuts elsewhere: 1.4 degrees
    of 13.2 and 6.3 %; night 0.02 degrees and 0.15 %; studio 0 and 0.05 %); and the QA error (MSE against the
    full capture's reference, each alpha and material) within 0.6 to 1.05 of the fine fit's (measured 0.77
    to 1.02 with the first two-node disc rule, 0.69 to 1.02 with the tuned one: studio at alpha 0.25, whose
    grazing softboxes the rule draws better from the working cube's lights).  Against the face-64 cube of the same environment (the bake's capture, searched on its own
    texels): the same strongest light to a third of a working texel (measured 0 to 0.23 degrees) and 10 % of
    its power (measured 0.1 to 6.7 %), no wider (the cube's is 0 to 0.65 degrees wider), the lights' power to
    5 % (measured 0.2 to 4 %), and a QA error at most 1.05 x the cube's (measured 0.56 to 1.003)."""
    env = hdri(name)
    cube = env.to_cube(64)
    probes = {"new": get_fitter(DEFAULT).fit(env), "before": get_fitter(replace(DEFAULT, work_face=0)).fit(env),
              "cube": get_fitter(DEFAULT).fit(cube)}
    new, old = probes["new"].lights, probes["before"].lights
    assert len(new) == len(old)
    np.testing.assert_allclose(new[:, 3:6].sum(axis=0), old[:, 3:6].sum(axis=0), rtol=0.025)
    strongest = [lights[int(np.argmax(lights[:, 3:6] @ LUMINANCE))] for lights in (new, old)]
    assert _angle(strongest[0][:3], strongest[1][:3]) < 0.11 * strongest[1][6]
    np.testing.assert_allclose(strongest[0][3:6] @ LUMINANCE, strongest[1][3:6] @ LUMINANCE, rtol=0.08)
    mse = _qa_mse(env, probes)
    ratio = mse["new"] / mse["before"]
    assert np.all((0.6 < ratio) & (ratio < 1.05)), ratio
    coarse = probes["cube"].lights
    np.testing.assert_allclose(new[:, 3:6].sum(axis=0), coarse[:, 3:6].sum(axis=0), rtol=0.05)
    cube_strongest = coarse[int(np.argmax(coarse[:, 3:6] @ LUMINANCE))]
    assert _angle(strongest[0][:3], cube_strongest[:3]) < 0.5 and strongest[0][6] < cube_strongest[6] + 0.05
    np.testing.assert_allclose(strongest[0][3:6] @ LUMINANCE, cube_strongest[3:6] @ LUMINANCE, rtol=0.1)
    assert np.all(mse["new"] < 1.05 * mse["cube"]), mse["new"] / mse["cube"]
