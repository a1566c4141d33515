"""The compiled cube -> lat-long resampling against the numpy one and closed forms."""

import numpy as np
import pytest

from usd_shexp.envmap.environment import LATLONG, Environment
from usd_shexp.envmap.cube_kernels import cube_to_latlong


def test_constant_cube_gives_the_constant_and_integrates_to_4pi():
    env = Environment.constant((0.5, 1.0, 2.0), face_size=16)
    ll = env.to_latlong(32)
    assert ll.layout == LATLONG and ll.shape == (32, 64)
    np.testing.assert_allclose(ll.radiance(), np.broadcast_to([0.5, 1.0, 2.0], (32 * 64, 3)), rtol=1e-6)
    np.testing.assert_allclose(ll.solid_angles() @ ll.radiance(), 4 * np.pi * np.array([0.5, 1.0, 2.0]), rtol=1e-6)


@pytest.mark.parametrize("face, height", [(32, 128), (64, 16), (128, 16)])  # lod 0, a fractional lod, lod 2.5
def test_matches_the_numpy_resampling(face, height):
    rng = np.random.default_rng(face)
    env = Environment.from_cube(rng.gamma(0.5, 2.0, (6, face, face, 3)))
    fast = cube_to_latlong(env, height)
    slow = env._resample(LATLONG, (height, 2 * height), 4)
    np.testing.assert_allclose(fast, slow, rtol=1e-6, atol=0)
    np.testing.assert_array_equal(env.to_latlong(height).data, fast)  # what to_latlong of a cube returns


def test_a_linear_radiance_is_reproduced_to_the_sub_texel_quadrature():
    # L(d) = 1 + d.z over the sphere: the lat-long texel mean of a linear field, closed form.
    face = 64
    d = Environment.constant(0.0, face).texel_directions().reshape(6, face, face, 3)
    env = Environment.from_cube(np.repeat(1.0 + d[..., 2:3], 3, axis=-1))
    ll = env.to_latlong(16)
    h, w = 16, 32
    edges = np.pi / 2 - np.arange(h + 1) * np.pi / h
    lon = np.pi - np.arange(w + 1) * 2 * np.pi / w
    # integral of cos(lat) cos(lon) over a texel / its solid angle
    lat_part = 0.5 * ((edges[:-1] - edges[1:]) + 0.5 * (np.sin(2 * edges[:-1]) - np.sin(2 * edges[1:])))
    lon_part = np.sin(lon[:-1]) - np.sin(lon[1:])
    omega = (np.sin(edges[:-1]) - np.sin(edges[1:]))[:, None] * (2 * np.pi / w)
    exact = 1.0 + lat_part[:, None] * lon_part[None, :] / omega
    # 4 x 4 sub-texel midpoint rule on a 16-row lat-long: ~2e-3 in the polar rows; a wrong axis would be ~1
    np.testing.assert_allclose(ll.data[..., 0], exact, atol=3e-3)


def test_the_compiled_lookup_is_environment_lookup_value_for_value():
    from usd_shexp.envmap.cube_kernels import cube_lookup

    rng = np.random.default_rng(11)
    env = Environment.from_cube(rng.gamma(0.5, 2.0, (6, 16, 16, 3)))
    d = rng.normal(size=(500, 3))
    d[:6] = [[1, 0, 0], [0, -1, 0], [0, 0, 1], [1, 1, 0], [1, 1, 1], [0, 1, -1]]  # axis and edge ties
    lod = np.concatenate([[0.0, 4.0, 9.0, -1.0, 2.0, 3.5], rng.uniform(0.0, env.max_lod, 494)])
    lod[6:100] = np.round(lod[6:100])  # whole levels: only one level read
    assert np.array_equal(cube_lookup(env, d, lod), env.lookup(d, lod))
    assert np.array_equal(cube_lookup(env, d, 1.25), env.lookup(d, 1.25))
