"""Light separation: exact split of a capture's peak, the disc it becomes, and what a renderer draws for it.

Independent references: the known disc of a synthetic environment, the
closed-form point light ``E_n D V n.l`` (GGX and height-correlated Smith
written out here from method.md), and exact texel quadrature
(:func:`usd_shexp.reflectance`) of an environment holding just the disc.
"""

import numpy as np
import pytest

from usd_shexp import Environment, reflectance
from usd_shexp.envmap import latlong
from usd_shexp.baselines.reference import reflectance_terms_multi
from usd_shexp.model.disc_light import light_reflectance, light_terms
from usd_shexp.fitting.light_separation import SeparatedLight, from_distant_light, peak_excess, separate_peak
from usd_shexp.capture.scene import DistantLight, distant_light_illuminance

from envs import sun_and_sky

SUN = np.array([0.3, 0.5, -0.81]) / np.linalg.norm([0.3, 0.5, -0.81])


def _disc_env(height, direction, half_angle, radiance, background, supersample=4):
    """Lat-long: ``background`` plus a uniform disc, area-averaged over ``supersample^2`` sub-texels."""
    h, k = height, supersample
    d = latlong.texel_directions(h * k, 2 * h * k)
    w = latlong.texel_solid_angles(h * k, 2 * h * k)
    inside = (d @ direction >= np.cos(half_angle)).astype(np.float64) * w
    cover = inside.reshape(h, k, 2 * h, k).sum((1, 3)) / w.reshape(h, k, 2 * h, k).sum((1, 3))
    data = np.asarray(background, np.float64) + cover[..., None] * np.asarray(radiance, np.float64)
    return Environment.from_latlong(data.astype(np.float32))


def _total(env):
    return env.solid_angles() @ env.radiance().astype(np.float64)


def test_residual_plus_excess_is_the_capture_exactly_and_power_is_conserved():
    env = sun_and_sky(32)
    pick, excess = peak_excess(env)
    residual, light = separate_peak(env)
    orig = env.radiance().astype(np.float64)
    res = residual.radiance().astype(np.float64)
    assert pick.size > 3
    np.testing.assert_array_equal(res[pick] + excess, orig[pick])  # exact
    rest = np.setdiff1d(np.arange(env.texel_count), pick)
    np.testing.assert_array_equal(res[rest], orig[rest])
    np.testing.assert_allclose(_total(residual) + light.power, _total(env), rtol=1e-12)
    assert np.all(excess >= 0)
    # the clamped texels sit at the threshold, colour ratios kept
    lum = res[pick] @ [0.2126, 0.7152, 0.0722]
    mean = (env.solid_angles() @ orig @ [0.2126, 0.7152, 0.0722]) / (4 * np.pi)
    np.testing.assert_allclose(lum, 20.0 * mean, rtol=1e-6)
    np.testing.assert_allclose(res[pick] / res[pick].sum(1, keepdims=True), orig[pick] / orig[pick].sum(1, keepdims=True),
                               rtol=1e-5)
    assert 0.0 < light.share < 1.0
    assert np.degrees(np.arccos(light.direction @ (np.array([0.4, 0.6, -0.69]) / np.linalg.norm([0.4, 0.6, -0.69])))) < 1.0


def test_a_known_disc_comes_back_with_its_direction_angle_and_power():
    half = np.radians(2.5)
    radiance = np.array([1.0, 0.8, 0.6]) * 2e4
    env = _disc_env(128, SUN, half, radiance, [0.5, 0.6, 0.7])
    residual, light = separate_peak(env)
    texel = np.degrees(np.pi / 128)
    assert np.degrees(np.arccos(min(1.0, light.direction @ SUN))) < 0.05 * texel
    assert abs(light.angle - 5.0) < 0.5 * texel
    omega = 2 * np.pi * (1 - np.cos(half))
    level = 20.0 * (env.solid_angles() @ env.radiance().astype(np.float64) @ [0.2126, 0.7152, 0.0722]) / (4 * np.pi)
    expected = (radiance + [0.5, 0.6, 0.7]) * omega * (1 - level / ((radiance + [0.5, 0.6, 0.7]) @ [0.2126, 0.7152, 0.0722]))
    np.testing.assert_allclose(light.power, expected, rtol=0.01)
    # the capture's texels blur the disc's edge by about a texel: the angle is good to half a texel (above)
    np.testing.assert_allclose(light.radiance * light.solid_angle, light.power, rtol=1e-12)
    assert light.share > 0.9


@pytest.mark.parametrize("case", ["constant", "overcast", "studio"])
def test_no_peak_gives_the_capture_back_unchanged(case):
    if case == "constant":
        env = Environment.constant([1.0, 0.9, 0.8], 16)
    elif case == "overcast":
        d = latlong.texel_directions(32, 64)
        env = Environment.from_latlong((0.2 + 0.8 * np.maximum(d[..., 1:2], 0)) * np.ones(3))
    else:  # three broad softboxes, each at about 8x the mean
        d = latlong.texel_directions(64, 128)
        boxes = [np.array(b) / np.linalg.norm(b) for b in ([1, 0.3, 0], [-1, 0.3, 0.2], [0, 1, 0.1])]
        lum = 0.05 + sum(2.0 * (d @ b > np.cos(np.radians(25))) for b in boxes)
        env = Environment.from_latlong(lum[..., None] * np.ones(3))
    residual, light = separate_peak(env)
    assert light is None
    assert residual is env


def _point_form(n, v, l, alpha, e_n, f0):
    """``E_n D V max(n.l, 0) (F0 + (1 - F0)(1 - v.h)^5)`` written out from method.md."""
    h = (v + l) / np.linalg.norm(v + l, axis=-1, keepdims=True)
    nh, nl, nv, vh = (np.sum(a * b, -1) for a, b in ((n, h), (n, l), (n, v), (v, h)))
    a2 = alpha * alpha
    d = a2 / (np.pi * (nh * nh * (a2 - 1) + 1) ** 2)
    vis = 0.5 / (nl * np.sqrt(nv * nv * (1 - a2) + a2) + nv * np.sqrt(nl * nl * (1 - a2) + a2))
    f = f0 + (1 - f0) * (1 - vh)[:, None] ** 5
    return e_n * (d * vis * np.maximum(nl, 0))[:, None] * f


def _views(count, seed=0):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(count, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    # views spread around the mirror direction of the sun, so the lobe sees it
    v = 2 * (n @ SUN)[:, None] * n - SUN + 0.3 * rng.normal(size=(count, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    keep = (np.sum(n * v, 1) > 0.05) & (n @ SUN > 0.05)
    return n[keep], v[keep]


@pytest.mark.parametrize("alpha", [0.25, 0.49, 1.0])
def test_a_small_disc_converges_to_the_point_light_closed_form(alpha):
    n, v = _views(64)
    f0 = np.array([1.0, 0.766, 0.336])
    errors = []
    for angle in (2.0, 0.5):
        light = SeparatedLight(SUN, [3.0, 2.0, 1.0], angle)
        got = light_reflectance(light, n, v, alpha, f0)
        ref = _point_form(n, v, np.broadcast_to(SUN, n.shape), alpha, light.illuminance, f0)
        errors.append(np.max(np.abs(got - ref)) / np.max(ref))
    assert errors[1] < 5e-4
    assert errors[1] < errors[0] / 8  # O(theta^2)
    delta = SeparatedLight(SUN, [3.0, 2.0, 1.0], 0.0)
    np.testing.assert_allclose(light_reflectance(delta, n, v, alpha, f0),
                               _point_form(n, v, np.broadcast_to(SUN, n.shape), alpha, delta.power, f0),
                               rtol=1e-9, atol=1e-12)


def test_a_wide_disc_matches_exact_quadrature_of_an_environment_holding_it():
    half = np.radians(8.0)
    radiance = np.array([2.0, 1.5, 1.0])
    env = _disc_env(256, SUN, half, radiance, [0.0, 0.0, 0.0], supersample=8)
    light = SeparatedLight(SUN, radiance * 2 * np.pi * (1 - np.cos(half)), 16.0)
    n, v = _views(40, seed=3)
    alphas = [0.25, 0.49, 1.0]
    terms = light_terms(light, n, v, alphas)
    for a, (e0, e1) in zip(alphas, terms):
        ref0 = reflectance(env, n, v, a)
        ref = reflectance(env, n, v, a, f0=0.04)
        got = 0.04 * e0 + 0.96 * e1
        assert np.max(np.abs(e0 - ref0)) < 1e-3 * np.max(ref0), a
        assert np.max(np.abs(got - ref)) < 1e-3 * np.max(ref), a


def test_a_stage_distant_light_is_a_disc_of_its_illuminance():
    for angle, normalize in ((0.53, True), (10.0, False), (0.0, False)):
        e_n = distant_light_illuminance([2.0, 1.0, 0.5], normalize, angle)
        lt = DistantLight("/World/Sun", SUN, e_n, angle)
        light = from_distant_light(lt)
        assert light.kind == "distant" and light.source == "/World/Sun"
        np.testing.assert_allclose(light.illuminance, e_n, rtol=1e-12)
        if angle > 0:
            np.testing.assert_allclose(light.radiance, lt.disc_radiance, rtol=1e-12)
        rec = light.to_record()
        back = SeparatedLight.from_record(rec)
        np.testing.assert_allclose(back.power, light.power)
        assert back.angle == light.angle and back.source == light.source


class _Exact:
    """Exact quadrature of an environment as a QA method (what a perfect probe would give)."""

    def __init__(self, env):
        from usd_shexp.qa.protocol import reference_environment

        self.env = reference_environment(env)
        self.terms = {}

    def evaluate(self, n, v, alpha, f0):
        if alpha not in self.terms:
            self.terms[alpha] = reflectance_terms_multi(self.env, n, v, [alpha])[0]
        e0, e1 = self.terms[alpha]
        return f0 * e0 + (1.0 - f0) * e1


def test_qa_adds_the_same_light_to_the_separated_methods_and_judges_them_on_the_full_capture():
    from usd_shexp.qa import protocol as qa

    env = sun_and_sky(16)
    residual, light = separate_peak(env)
    views = qa.sphere_views(6)
    alphas = (0.25, 1.0)
    exact = _Exact(residual)
    lighting = light_terms(light, views.n, views.v, alphas)
    result = qa.compare(env, {"lit": exact, "unlit": exact}, alphas=alphas, views=views, lighting={"lit": lighting})
    for mat in qa.MATERIALS:
        # residual + the disc is close to the full capture (the reference); the residual alone is not
        assert np.all(result.mse["lit"][mat] < 0.05 * result.mse["unlit"][mat])
    agg = qa.aggregate([result], "lit", "unlit")
    assert agg["win_share"] == 1.0 and agg["cases"] == 2 * len(alphas)
    # lights add: two halves of the disc's power are the disc
    half = SeparatedLight(light.direction, light.power / 2, light.angle)
    halves = light_terms(half, views.n, views.v, alphas)
    for (a0, a1), (b0, b1) in zip(qa.add_terms(halves, None, halves), lighting):
        np.testing.assert_allclose(a0, b0, rtol=1e-12)
        np.testing.assert_allclose(a1, b1, rtol=1e-12)


def test_a_probe_point_light_is_the_delta_disc():
    """qa.point_light_terms (usd_shexp.model.probe_lights, brdf's D and V) against a delta disc through the reference's kernel."""
    from usd_shexp.qa import protocol as qa

    views = qa.sphere_views(6)
    power = np.array([2.0, 1.0, 0.5])
    lights = np.concatenate([SUN, power])[None].astype(np.float32)
    delta = SeparatedLight(lights[0, :3].astype(np.float64), lights[0, 3:].astype(np.float64), 0.0)
    for (p0, p1), (d0, d1) in zip(qa.point_light_terms(lights, views, (0.25, 1.0)),
                                  light_terms(delta, views.n, views.v, (0.25, 1.0))):
        np.testing.assert_allclose(p0, d0, rtol=1e-6, atol=1e-9 * d0.max())
        np.testing.assert_allclose(p1, d1, rtol=1e-6, atol=1e-9 * d1.max())
    assert qa.point_light_terms(np.zeros((0, 6)), views) is None
