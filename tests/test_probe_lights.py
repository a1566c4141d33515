"""Probe lights: the disc-light terms, their extraction before the fit, and what they buy on the QA protocol."""

import numpy as np
import pytest

from usd_shexp import Environment
from usd_shexp.qa import protocol as qa
from usd_shexp.fitting.fit import FitSettings, Fitter
from usd_shexp.model.disc_light import disc_nodes as exact_disc_nodes, light_terms as exact_disc_terms
from usd_shexp.envmap.environment import CUBE, LATLONG
from usd_shexp.fitting.light_separation import (
    LUMINANCE,
    SeparatedLight,
    _grid_neighbours,
    _PeakSearch,
    extract_lights,
)
from usd_shexp.model.probe import ShExpProbe
from usd_shexp.model.probe_lights import SPREAD, clipped_cosine, disc_cosines, disc_directions, light_terms
from usd_shexp.baselines.quadrature_kernel import texel_terms
from usd_shexp.baselines.reference import reflectance_terms
from usd_shexp.model.sampling import tangent_frames

SUN = np.array([0.48, 0.6, 0.64]) / np.linalg.norm([0.48, 0.6, 0.64])


def _views(count: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    n = rng.normal(size=(count, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    t1, t2 = tangent_frames(n)
    mu = np.sqrt(rng.random(count))  # n.v down to grazing
    phi = 2 * np.pi * rng.random(count)
    s = np.sqrt(1 - mu * mu)
    v = mu[:, None] * n + s[:, None] * (np.cos(phi)[:, None] * t1 + np.sin(phi)[:, None] * t2)
    return n, v


def _sun_sky(face: int = 32, sun_deg: float = 2.0, sun_radiance=(4000.0, 3000.0, 2000.0)) -> Environment:
    """A dim sky (0.2 up, 0.05 down) with a small uniform sun disc around ``SUN``."""
    env = Environment.constant((1.0, 1.0, 1.0), face_size=face)
    dirs = env.texel_directions()
    sky = np.where(dirs[:, 1:2] > 0, 0.2, 0.05) * np.array([0.6, 0.8, 1.0])
    disc = dirs @ SUN >= np.cos(np.radians(sun_deg))
    sky[disc] = sun_radiance
    return Environment.from_cube(sky.reshape(6 * face, face, 3).astype(np.float32))


def test_light_terms_are_the_reference_integrand_for_one_direction():
    n, v = _views(400)
    lights = np.array([[*SUN, 2.0, 1.0, 0.5], [0.0, -1.0, 0.0, 0.3, 0.3, 0.3]])
    for alpha in (0.25, 0.6, 1.0):
        e0, e1 = light_terms(lights, n, v, np.full(400, alpha))
        k0, k1 = np.zeros((1, 400, 3)), np.zeros((1, 400, 3))
        texel_terms(n, v, np.full((1, 400), alpha * alpha), lights[:, :3].copy(), lights[:, 3:].copy(), k0, k1)
        np.testing.assert_allclose(e0, k0[0], rtol=1e-9, atol=1e-12)
        np.testing.assert_allclose(e1, k1[0], rtol=1e-9, atol=1e-12)
    below = (n @ SUN) < 0
    assert np.all(light_terms(lights[:1], n[below], v[below], np.full(below.sum(), 0.5))[0] == 0.0)
    # angle 0 in a 7-float row is the same point light
    seven = np.concatenate([lights, np.zeros((2, 1))], axis=1)
    np.testing.assert_array_equal(light_terms(seven, n, v, np.full(400, 0.5))[0], light_terms(lights, n, v, np.full(400, 0.5))[0])


def test_the_clipped_cosine_is_the_disc_s_cosine_integral_by_quadrature():
    """``clipped_cosine``: the closed form against 64 x 128 quadrature of max(n.l, 0) over the disc, above,
    across and below the horizon, narrow (a sun) to wide."""
    n = np.array([0.0, 0.0, 1.0])
    for angle in (0.5, 0.87, 5.0, 30.0, 120.0):
        half = np.radians(angle) / 2
        for elevation in (-1.2, -0.5, -0.1, 0.0, 0.3, 0.9, 1.5, 4.0):  # n.d in units of sin(half), clipped to [-1, 1]
            ct = float(np.clip(elevation * np.sin(half), -1, 1))
            d = np.array([0.0, np.sqrt(1 - ct * ct), ct])
            dirs, w = exact_disc_nodes(SeparatedLight(d, np.full(3, 2 * np.pi * (1 - np.cos(half))), angle), 64, 128)
            want = float(np.sum(np.maximum(dirs @ n, 0.0) * w[:, 0]))
            got = float(clipped_cosine(np.array([ct]), half)[0])
            assert got == pytest.approx(want, rel=2e-4, abs=1e-12 * angle), (angle, elevation, got, want)


#: relative RMS error of (E0, E1) against the 512-node disc allowed per angular diameter, at every alpha
#: (measured at most .0039/.0029, .053/.090, .053/.090; the rule with the chord and V on the second
#: moments measured .0036/.0058, .044/.077, .076/.181)
TWO_NODE_TOLERANCE = {3.0: (0.006, 0.005), 8.0: (0.07, 0.12), 14.0: (0.07, 0.12)}


def test_the_two_node_disc_rule_is_close_to_the_exact_disc_at_every_alpha():
    """Two BRDF evaluations a disc: the nodes lie inside the disc on a chord parallel to the horizon, and the
    rule is within TWO_NODE_TOLERANCE of the 512-node disc (disc_light, 16 x 32 nodes) at every alpha, with
    E0 at most half the point form's error (E1 at most the point form's up to alpha 0.81)."""
    n, v = _views(2000, seed=3)
    for angle in (2.0, 10.0, 30.0):
        plus, minus = disc_directions(SUN, angle, n)
        c = np.cos(np.radians(angle / 2))
        np.testing.assert_allclose(np.linalg.norm(plus, axis=1), 1.0, atol=1e-12)
        assert np.all(plus @ SUN >= c - 1e-12) and np.all(minus @ SUN >= c - 1e-12)
        # the chord is parallel to the horizon: both nodes have the same n.l, and their midpoint lies in the plane of d and n
        np.testing.assert_allclose(np.sum(n * plus, axis=1), np.sum(n * minus, axis=1), atol=1e-12)
        np.testing.assert_allclose(np.sum(np.cross(SUN, n) * (plus + minus), axis=1), 0.0, atol=1e-12)
        # V's two cosines: the disc's n.l spread (its standard deviation by 512-node quadrature) times SPREAD
        # about the centroid's, for normals that see the whole disc; the rule leaves out the spread of
        # n.d cos(l, d) (at most (1 - c) / sqrt(12), cos(l, d) uniform on [c, 1]), the absolute tolerance
        up = (n @ SUN) > np.sin(np.radians(angle / 2)) + 0.05
        dirs, w = exact_disc_nodes(SeparatedLight(SUN, np.ones(3), angle), 16, 32)
        nl, w = n[up] @ dirs.T, w[:, 0] / w[:, 0].sum()
        sd = np.sqrt(np.maximum(nl ** 2 @ w - (nl @ w) ** 2, 0.0))
        hi, lo = (c[up] for c in disc_cosines(SUN, angle, n))
        np.testing.assert_allclose((hi - lo) / 2, SPREAD * sd, rtol=2e-3 + (angle / 60) ** 2, atol=SPREAD * (1 - c) / np.sqrt(12))
    power = np.array([2.0, 1.0, 0.5])
    alphas = (0.18, 0.25, 0.36, 0.49, 0.64, 0.81, 1.0)
    rms = lambda got, want: np.sqrt(np.mean((got - want) ** 2) / np.mean(want ** 2))  # noqa: E731
    for angle, (tol0, tol1) in TWO_NODE_TOLERANCE.items():
        exact = exact_disc_terms(SeparatedLight(SUN, power, angle), n, v, alphas)
        for alpha, (e0, e1) in zip(alphas, exact):
            m0, m1 = light_terms(np.array([[*SUN, *power, angle]]), n, v, np.full(2000, alpha))
            p0, p1 = light_terms(np.array([[*SUN, *power, 0.0]]), n, v, np.full(2000, alpha))
            err0, err1 = rms(m0, e0), rms(m1, e1)
            assert err0 < tol0 and err1 < tol1 and err0 < 0.5 * rms(p0, e0), (angle, alpha, err0, err1)
            assert alpha > 0.81 or err1 < rms(p1, e1), (angle, alpha, err1, rms(p1, e1))


def test_extraction_finds_the_sun_and_leaves_an_overcast_sky_alone():
    env = _sun_sky()
    residual, lights = extract_lights(env, 4, threshold=20.0, radius=12.0)
    assert lights.shape == (1, 7)  # one peak; the sky never reaches 20x the mean
    assert np.degrees(np.arccos(np.clip(lights[0, :3] @ SUN, -1, 1))) < 0.5
    w = env.solid_angles()
    # power is conserved: what left the capture is in the light
    np.testing.assert_allclose((env.radiance() - residual.radiance()).T.astype(np.float64) @ w, lights[0, 3:6], rtol=1e-5)
    # the angle: a uniform 2-degree-radius disc (4 degrees across), up to the face-32 texels along its rim
    assert 3.4 < lights[0, 6] < 4.6, lights[0]
    overcast = Environment.constant((0.3, 0.3, 0.3), face_size=16)
    same, none = extract_lights(overcast, 4, threshold=20.0, radius=12.0)
    assert none.shape == (0, 7) and same is overcast


def test_a_peak_below_the_minimum_share_of_the_power_stays_in_the_residual():
    """A sun and a faint lamp: with min_share 0 both become lights; with a share above the lamp's (its
    power over the capture's, from the texels), only the sun does and the lamp's texels are untouched."""
    env = _sun_sky()
    dirs, w = env.texel_directions(), env.solid_angles()
    lamp = np.array([-0.6, 0.0, 0.8])
    data = env.radiance().copy()
    spot = dirs @ lamp >= np.cos(np.radians(3.0))
    data[spot] = 60.0  # 300 x the sky, far from the sun
    env = Environment.from_cube(data.reshape(env.data.shape))
    luminance = env.radiance().astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])
    level = 20.0 * float(luminance @ w / w.sum())
    share = float(((luminance - level) * w)[spot].sum() / (luminance @ w))  # the lamp's excess, as a share
    assert 0.0005 < share < 0.05
    both = extract_lights(env, 4, 20.0, 12.0, min_share=0.0)[1]
    assert both.shape == (2, 7) and np.degrees(np.arccos(both[1, :3] @ lamp)) < 1.0
    residual, only_sun = extract_lights(env, 4, 20.0, 12.0, min_share=1.5 * share)
    np.testing.assert_array_equal(only_sun, both[:1])
    np.testing.assert_array_equal(residual.radiance()[spot], env.radiance()[spot])
    assert extract_lights(env, 4, 20.0, 12.0, min_share=0.5 * share)[1].shape == (2, 7)


def test_a_probe_with_lights_reproduces_a_sunny_sky_far_better_than_without():
    env = _sun_sky()
    n, v = _views(3000, seed=1)
    settings = FitSettings(samples=2048, target_face=8)
    with_lights = Fitter(settings).fit(env)
    without = Fitter(FitSettings(samples=2048, target_face=8, lights=0)).fit(env)
    assert with_lights.lights.shape == (1, 7) and without.lights.shape == (0, 7)
    gold = np.asarray(qa.MATERIALS["gold"])
    for alpha in (0.25, 0.49, 1.0):
        e0, e1 = reflectance_terms(env, n, v, alpha)
        truth = gold * e0 + (1 - gold) * e1
        err = [np.mean((p.evaluate(n, v, alpha, f0=gold) - truth) ** 2) / np.mean(truth ** 2) for p in (with_lights, without)]
        assert err[0] < 0.1 * err[1], (alpha, err)  # measured: 0.003-0.03 of the error without lights


def test_lights_round_trip_and_bad_lights_are_refused():
    probe = ShExpProbe(p=np.zeros((1, 3)), q=np.zeros((0, 3)), p_degree=0, q_degree=0,
                       lights=[[*SUN, 1.5, 2.5, 1e6, 7.3]])
    back = ShExpProbe.from_json(probe.to_json())
    assert back.bit_equal(probe) and back.lights.dtype == np.float32
    half = probe.astype(np.float16).lights
    assert half[0, 3:6].tobytes() == probe.lights[0, 3:6].tobytes()  # powers stay float32 (1e6 > float16's range)
    np.testing.assert_array_equal(half[0, [0, 1, 2, 6]], probe.lights[0, [0, 1, 2, 6]].astype(np.float16))
    assert probe.nbytes() == 3 * 4 + 7 * 4 and probe.nbytes("float16") == 3 * 2 + 4 * 2 + 3 * 4
    for bad in ([[0.0, 0.0, 2.0, 1.0, 1.0, 1.0]], [[*SUN, -1.0, 0.0, 0.0]], [[*SUN, np.nan, 0.0, 0.0]],
                [[*SUN, 1.0, 1.0, 1.0, 181.0]], [[*SUN, 1.0, 1.0, 1.0, -1.0]]):
        with pytest.raises(ValueError, match="lights"):
            ShExpProbe(p=np.zeros((1, 3)), q=np.zeros((0, 3)), p_degree=0, q_degree=0, lights=bad)


def _extract_by_brute_force(env: Environment, count: int, threshold: float, radius: float, smooth: float = 3.0):
    """The algorithm of light_separation's module doc, written out with dense dot products per peak."""
    dirs, w = env.texel_directions(), env.solid_angles()
    rad = env.radiance().astype(np.float32).copy()
    lum = rad.astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])
    level = threshold * float(lum @ w / w.sum())
    lights = []
    for _ in range(count):
        cand = np.flatnonzero(lum > level * (1.0 + 1e-6))
        if cand.size == 0:
            break
        weight = (lum[cand] - level) * w[cand]
        near = dirs[cand] @ dirs[cand].T >= np.cos(np.radians(smooth))
        smoothed = near.astype(np.float64) @ weight
        order = np.argsort(-lum[cand], kind="stable")
        centre = cand[order[int(np.argmax(smoothed[order]))]]
        pick = cand[dirs[cand] @ dirs[centre] >= np.cos(np.radians(radius))]
        original = rad[pick].astype(np.float64)
        excess = original - (original * (level / lum[pick])[:, None]).astype(np.float32).astype(np.float64)
        rad[pick] = (original - excess).astype(np.float32)
        lum[pick] = rad[pick].astype(np.float64) @ np.array([0.2126, 0.7152, 0.0722])
        u = (excess @ np.array([0.2126, 0.7152, 0.0722])) * w[pick]
        d = u @ dirs[pick] / np.linalg.norm(u @ dirs[pick])
        mean_cos = u @ ((dirs[pick] @ d) * (1.0 - w[pick] / (4.0 * np.pi))) / u.sum()  # texels as caps
        angle = 2.0 * np.degrees(np.arccos(np.clip(2.0 * mean_cos - 1.0, -1.0, 1.0)))
        lights.append(np.concatenate([d, excess.T @ w[pick], [angle]]))
    return rad, np.asarray(lights, np.float32).reshape(-1, 7)


def test_extraction_at_a_low_threshold_is_the_brute_force_algorithm():
    """Many peaks over a bright, noisy sky at 2 x the mean (thousands of candidates, where the
    incremental k-d tree search matters): the same lights and residual as the dense algorithm."""
    rng = np.random.default_rng(4)
    env = _sun_sky(face=32, sun_deg=5.0, sun_radiance=(3.0, 2.5, 2.0))
    data = env.radiance().copy() * rng.uniform(0.5, 6.0, (env.texel_count, 1)).astype(np.float32)
    env = Environment.from_cube(data.reshape(env.data.shape))
    residual, lights = extract_lights(env, 8, threshold=2.0, radius=10.0)
    want_rad, want = _extract_by_brute_force(env, 8, 2.0, 10.0)
    assert lights.shape == want.shape and lights.shape[0] == 8
    np.testing.assert_allclose(lights, want, rtol=1e-6, atol=1e-9)
    np.testing.assert_array_equal(residual.radiance(), want_rad)


def test_grid_neighbour_table_holds_the_pairs_within_the_smoothing_radius():
    """The neighbour table of a grid (shared by every capture with its layout and shape) holds exactly
    the texel pairs that pass the smoothing test by dense dot products, both orders, no texel with
    itself; a grid too fine for a table gets none (each capture is then searched with k-d trees)."""
    cube = Environment.from_cube(np.ones((6, 12, 12, 3), np.float32))
    latlong = Environment(np.ones((16, 32, 3), np.float32), LATLONG)
    for env in (cube, latlong):
        indptr, indices = _grid_neighbours(env.layout, tuple(env.shape), 12.0)
        dirs = env.texel_directions()
        want = dirs @ dirs.T >= np.cos(np.radians(12.0))
        np.fill_diagonal(want, False)
        got = np.zeros_like(want)
        got[np.repeat(np.arange(env.texel_count), np.diff(indptr)), indices] = True
        assert want.sum() > 4 * env.texel_count  # the test sees many pairs a texel
        assert np.diff(indptr).sum() == want.sum() and np.array_equal(got, want)
    assert _grid_neighbours(LATLONG, (2048, 4096), 3.0) is None


def test_table_and_tree_searches_find_the_same_peaks():
    """A capture's candidate pairs selected from its grid's table are the k-d tree's pairs: the same
    smoothed excess, so the same centres and lights."""
    rng = np.random.default_rng(5)
    env = _sun_sky(face=32, sun_deg=5.0, sun_radiance=(3.0, 2.5, 2.0))
    data = env.radiance() * rng.uniform(0.5, 6.0, (env.texel_count, 1)).astype(np.float32)
    lum = data.astype(np.float64) @ LUMINANCE
    omega, dirs = env.solid_angles(), env.texel_directions()
    level = 2.0 * float(lum @ omega / omega.sum())
    table = _grid_neighbours(CUBE, (6, 32, 32), 3.0)
    searches = [_PeakSearch(lum.copy(), omega, dirs, level, 3.0, t) for t in (table, None)]
    pairs = [set(zip(s.i.tolist(), s.j.tolist())) for s in searches]
    assert len(pairs[0]) > 1000 and pairs[0] == pairs[1]
    np.testing.assert_allclose(searches[0].smoothed, searches[1].smoothed, rtol=1e-12)
    picks = [s.peak(lum, 10.0) for s in searches]
    np.testing.assert_array_equal(picks[0], picks[1])
