"""The compiled per-ray shading of captures, bit for bit against the numpy expressions it replaces."""

import numpy as np
import pytest

from usd_shexp.capture.hit_shading import WRAP_CODES, hit_st, shade_rays, texture_bilinear
from usd_shexp.capture.tracer import sample_texture


@pytest.mark.parametrize("tex_dtype", [np.float32, np.float64])
@pytest.mark.parametrize("st_dtype", [np.float32, np.float64])
def test_texture_lookup_is_sample_texture_for_every_wrap_mode(tex_dtype, st_dtype):
    rng = np.random.default_rng(0)
    tex = rng.random((7, 5, 3)).astype(tex_dtype)
    st = (rng.random((3000, 2)) * 6 - 3).astype(st_dtype)  # far outside [0, 1]: every wrap rule is used
    for ws in WRAP_CODES:
        for wt in WRAP_CODES:
            out = np.empty((len(st), 3))
            texture_bilinear(tex, st, WRAP_CODES[ws], WRAP_CODES[wt], out)
            assert np.array_equal(out, sample_texture(tex, st, (ws, wt))), (ws, wt)
    # Texel centres read exactly their texel; "black" is zero one texel beyond the edge.
    out = np.empty((1, 3))
    texture_bilinear(tex, np.array([[0.5 / 5, 1 - 0.5 / 7]], st_dtype), 0, 0, out)
    np.testing.assert_allclose(out[0], tex[0, 0], rtol=1e-5, atol=1e-6)  # float32 st: nearly the centre
    texture_bilinear(tex, np.array([[-1.5 / 5, 0.5]], st_dtype), WRAP_CODES["black"], 1, out)
    assert np.all(out == 0)


def test_shading_is_the_numpy_blend_of_corner_irradiance():
    rng = np.random.default_rng(1)
    faces, samples, rays = 50, 40, 5000
    normals = rng.normal(size=(faces, 3)).astype(np.float32)
    corners = rng.integers(0, samples, (faces, 3)).astype(np.int32)
    irradiance = rng.random((2 * samples, 3)).astype(np.float32)
    emissive = (rng.random((faces, 3)) * (rng.random((faces, 1)) < 0.2)).astype(np.float32)
    albedo = rng.random((faces, 3)).astype(np.float32)
    prim = np.where(rng.random(rays) < 0.3, -1, rng.integers(0, faces, rays))
    u = (rng.random(rays) * 0.5).astype(np.float32)
    v = (rng.random(rays) * 0.5).astype(np.float32)
    dirs = rng.normal(size=(rays, 3)).astype(np.float32)
    sky = rng.random((rays, 3)).astype(np.float32)
    out, e_hit = np.empty((rays, 3), np.float32), np.empty((rays, 3), np.float32)
    shade_rays(prim, u, v, dirs, sky, normals, corners, samples, irradiance, emissive, albedo, out, e_hit)

    hit, miss = prim >= 0, prim < 0
    hp, hu, hv = prim[hit], u[hit], v[hit]
    side = np.einsum("nc,nc->n", normals[hp], dirs[hit]) > 0
    cs = corners[hp] + (side * samples)[:, None]
    eh = np.einsum("nk,nkc->nc", np.stack([1 - hu - hv, hu, hv], -1), irradiance[cs])
    assert np.array_equal(e_hit[hit], eh) and np.all(e_hit[miss] == 0)
    assert np.array_equal(out[hit], emissive[hp] + albedo[hp] * (eh * np.float32(1 / np.pi)))
    assert np.array_equal(out[miss], sky[miss])

    face_st = rng.random((faces, 3, 2)).astype(np.float32)
    for dtype in (np.float32, np.float64):  # captures pass float32, the irradiance gather float64
        uu, vv = u[hit].astype(dtype), v[hit].astype(dtype)
        st = np.empty((len(hp), 2), dtype)
        hit_st(hp, uu, vv, face_st, st)
        assert np.array_equal(st, np.einsum("nk,nkc->nc", np.stack([1 - uu - vv, uu, vv], -1), face_st[hp]))
