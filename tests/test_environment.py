"""Environments: geometry, I/O through OpenImageIO, colour through OpenColorIO, lookups."""

import sys
from pathlib import Path

import numpy as np
import OpenImageIO as oiio
import pytest

from conftest import SHARED_ASSETS
from usd_shexp import Environment
from usd_shexp.envmap import cubemap
from usd_shexp.envmap import latlong
from usd_shexp.envmap.environment import EnvironmentInputError

DATA = Path(__file__).parent / "data"


def write_image(path, pixels, fmt=oiio.FLOAT, **attrs):
    spec = oiio.ImageSpec(pixels.shape[1], pixels.shape[0], pixels.shape[2], fmt)
    for k, v in attrs.items():
        spec.attribute(k, v)
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec), oiio.geterror()
    assert out.write_image(np.ascontiguousarray(pixels, dtype=np.float32))
    out.close()
    del out
    return path


@pytest.mark.parametrize("h", [1, 3, 16, 128])
def test_latlong_solid_angles_sum_to_4pi(h):
    assert abs(latlong.texel_solid_angles(h, 2 * h).sum() / (4 * np.pi) - 1) < 1e-12


@pytest.mark.parametrize("f", [1, 3, 16, 64])
def test_cube_solid_angles_sum_to_4pi(f):
    assert abs(cubemap.texel_solid_angles(f).sum() / (4 * np.pi) - 1) < 1e-12


def test_cube_solid_angle_matches_direct_integration():
    # One texel of a face 4 cube: integrate dA / r^3 over its face square numerically.
    f = 4
    omega = cubemap.texel_solid_angles(f)[0, 1, 2]
    s0, s1 = -1 + 2 * 2 / f, -1 + 2 * 3 / f
    t0, t1 = -1 + 2 * 1 / f, -1 + 2 * 2 / f
    g, w = np.polynomial.legendre.leggauss(40)
    s = 0.5 * (s1 - s0) * g + 0.5 * (s1 + s0)
    t = 0.5 * (t1 - t0) * g + 0.5 * (t1 + t0)
    S, T = np.meshgrid(s, t)
    integrand = (1 + S**2 + T**2) ** -1.5
    ref = 0.25 * (s1 - s0) * (t1 - t0) * (w[None, :] * w[:, None] * integrand).sum()
    assert abs(omega / ref - 1) < 1e-12


def test_constant_integrates_to_4pi_in_both_layouts(tmp_path):
    for env in (Environment.constant(1.0), Environment.from_latlong(np.ones((32, 64, 3)))):
        assert abs(env.solid_angles() @ env.radiance()[:, 0] / (4 * np.pi) - 1) < 1e-6


def test_cube_orientation_matches_openexr_exrenvmap():
    # Written by OpenEXR's exrenvmap from a lat-long whose colour is 0.5 + 0.5 d.
    env = Environment.load(DATA / "exrenvmap_cube16.exr")
    assert env.layout == "cube" and env.shape == (6, 16, 16)
    expected = 0.5 + 0.5 * cubemap.texel_directions(16)
    assert np.abs(env.data - expected).max() < 0.02  # filtering only; a wrong face or flip is ~1


def test_direction_face_round_trip():
    d = np.random.default_rng(3).normal(size=(1000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    face, s, t = cubemap.direction_to_face(d)
    back = np.stack([cubemap.face_directions(f, si, ti) for f, si, ti in zip(face, s, t)])
    back /= np.linalg.norm(back, axis=1, keepdims=True)
    np.testing.assert_allclose(back, d, atol=1e-12)


def test_latlong_convention_points():
    # Row 0 is +Y; column 0 is longitude +pi (-Z); the centre column is +Z; lon +pi/2 is +X.
    h = 64
    d = latlong.texel_directions(h, 2 * h)
    assert d[0, 0, 1] > 0.999
    np.testing.assert_allclose(d[h // 2, h], [0, 0, 1], atol=0.05)
    np.testing.assert_allclose(d[h // 2, h // 2], [1, 0, 0], atol=0.05)
    np.testing.assert_allclose(d[h // 2, 0], [0, 0, -1], atol=0.05)


@pytest.mark.parametrize("layout", ["latlong", "cube"])
def test_bilinear_lookup_is_exact_at_texel_centres(layout):
    rng = np.random.default_rng(0)
    env = (
        Environment.from_latlong(rng.random((16, 32, 3)))
        if layout == "latlong"
        else Environment.from_cube(rng.random((6, 8, 8, 3)))
    )
    np.testing.assert_allclose(env.lookup(env.texel_directions()), env.radiance(), atol=1e-5)


@pytest.mark.parametrize("layout", ["latlong", "cube"])
def test_mip_chain_is_area_weighted_box_filter(layout):
    rng = np.random.default_rng(1)
    env = (
        Environment.from_latlong(rng.random((16, 32, 3)))
        if layout == "latlong"
        else Environment.from_cube(rng.random((6, 8, 8, 3)))
    )
    lvl0, lvl1 = env.mips[0].astype(np.float64), env.mips[1]
    w = (env.solid_angles().reshape(env.shape))[..., None]
    if layout == "latlong":
        ref = (lvl0 * w).reshape(8, 2, 16, 2, 3).sum((1, 3)) / w.reshape(8, 2, 16, 2, 1).sum((1, 3))
    else:
        ref = (lvl0 * w).reshape(6, 4, 2, 4, 2, 3).sum((2, 4)) / w.reshape(6, 4, 2, 4, 2, 1).sum((2, 4))
    np.testing.assert_allclose(lvl1, ref, rtol=1e-5)
    # Every level keeps the mean radiance exactly.
    for m in env.mips:
        e = Environment(m, env.layout)
        np.testing.assert_allclose(e.mean_radiance(), env.mean_radiance(), rtol=1e-5)


def test_cube_to_a_quarter_face_is_the_area_weighted_4x4_mean():
    """to_cube(F / 4) of a cube of face F (the fit's 64 -> 16) is one 4 x 4 box step, weighted by solid angle."""
    rng = np.random.default_rng(3)
    env = Environment.from_cube(rng.random((6, 16, 16, 3)) * 3)
    w = env.solid_angles().reshape(env.shape)[..., None]
    lvl0 = env.data.astype(np.float64)
    ref = (lvl0 * w).reshape(6, 4, 4, 4, 4, 3).sum((2, 4)) / w.reshape(6, 4, 4, 4, 4, 1).sum((2, 4))
    quarter = env.to_cube(4)
    assert quarter.data.shape == (6, 4, 4, 3)
    np.testing.assert_allclose(quarter.data, ref, rtol=1e-5)
    np.testing.assert_allclose(quarter.data, env.mips[2], rtol=1e-5)  # the 2 x 2 chain, two steps down


def test_seamless_cube_filtering_across_face_edges():
    # A smooth function of direction: bilinear lookups near edges and corners stay close.
    f = 16
    d = cubemap.texel_directions(f)
    env = Environment.from_cube(0.5 + 0.5 * d)
    probe = np.array([[1, 1, 0.999], [1, 0.999, -1], [-1, 1e-4, 1]], dtype=np.float64)
    probe /= np.linalg.norm(probe, axis=1, keepdims=True)
    np.testing.assert_allclose(env.lookup(probe), 0.5 + 0.5 * probe, atol=0.03)


def test_resampling_preserves_mean_radiance():
    rng = np.random.default_rng(2)
    env = Environment.from_latlong(rng.random((32, 64, 3)) * 4)
    cube = env.to_cube(16)
    back = cube.to_latlong(16)
    np.testing.assert_allclose(cube.mean_radiance(), env.mean_radiance(), rtol=2e-3)
    np.testing.assert_allclose(back.mean_radiance(), env.mean_radiance(), rtol=4e-3)


def test_save_and_load_round_trip_both_layouts(tmp_path):
    rng = np.random.default_rng(4)
    for env in (Environment.from_cube(rng.random((6, 8, 8, 3))), Environment.from_latlong(rng.random((8, 16, 3)))):
        path = tmp_path / f"{env.layout}.exr"
        env.save(path, dtype="float")
        back = Environment.load(path)
        assert back.layout == env.layout
        np.testing.assert_array_equal(back.data, env.data)
        spec = oiio.ImageInput.open(str(path)).spec()  # a cube is written one tile a face (up to 64 x 64)
        assert (spec.tile_width, spec.tile_height) == ((8, 8) if env.layout == "cube" else (0, 0))
        assert spec.get_string_attribute("compression") == "zip"
        assert spec.get_string_attribute("textureformat") == (
            "CubeFace Environment" if env.layout == "cube" else "LatLong Environment")
    big = Environment.from_cube(rng.random((6, 128, 128, 3)))
    big.save(tmp_path / "big.exr")
    assert oiio.ImageInput.open(str(tmp_path / "big.exr")).spec().format == oiio.HALF
    np.testing.assert_array_equal(Environment.load(tmp_path / "big.exr").data,
                                  big.data.astype(np.float16).astype(np.float32))


def test_radiance_hdr_format_loads(tmp_path):
    px = np.random.default_rng(5).random((16, 32, 3)).astype(np.float32) * 10
    path = tmp_path / "env.hdr"
    assert oiio.ImageBuf(px).write(str(path)), oiio.geterror()
    env = Environment.load(path)
    # RGBE shares one exponent per pixel: 8 mantissa bits relative to the largest channel.
    tol = px.max(axis=-1, keepdims=True) / 128
    assert np.all(np.abs(env.data - px) <= tol)


def test_layout_can_be_forced_and_is_detected_from_metadata(tmp_path):
    px = np.ones((48, 8, 3), np.float32)
    path = write_image(tmp_path / "c.exr", px)
    assert Environment.load(path).layout == "cube"
    with pytest.raises(EnvironmentInputError, match="twice as wide"):
        Environment.load(path, layout="latlong")


def test_colour_space_conversion_matches_published_ap1_to_rec709_matrix(tmp_path):
    rng = np.random.default_rng(6)
    px = rng.random((8, 16, 3)).astype(np.float32)
    path = write_image(tmp_path / "acescg.exr", px)
    env = Environment.load(path, color_space="lin_ap1_scene")
    ap1_to_709 = np.array(
        [[1.70505, -0.62179, -0.08326], [-0.13026, 1.14080, -0.01055], [-0.02400, -0.12897, 1.15297]]
    )
    expected = np.maximum(px @ ap1_to_709.T, 0.0)
    np.testing.assert_allclose(env.data, expected, atol=3e-3)


def test_working_space_can_be_chosen(tmp_path):
    px = np.random.default_rng(7).random((8, 16, 3)).astype(np.float32)
    path = write_image(tmp_path / "rec709.exr", px)
    env = Environment.load(path, color_space="lin_rec709_scene", working_space="lin_ap1_scene")
    back = Environment.load(write_image(tmp_path / "ap1.exr", env.data), color_space="lin_ap1_scene")
    np.testing.assert_allclose(back.data, px, atol=1e-5)


def test_unknown_colour_space_names_the_file(tmp_path):
    path = write_image(tmp_path / "e.exr", np.ones((8, 16, 3), np.float32))
    with pytest.raises(EnvironmentInputError, match=r"e\.exr.*unknown colour space 'not_a_space'"):
        Environment.load(path, color_space="not_a_space")


def test_bad_files_raise_clear_errors(tmp_path):
    with pytest.raises(EnvironmentInputError, match="does not exist"):
        Environment.load(tmp_path / "missing.exr")
    garbage = tmp_path / "garbage.exr"
    garbage.write_bytes(b"v/1\x01" + b"\x00garbage" * 50)
    with pytest.raises(EnvironmentInputError, match="garbage.exr"):
        Environment.load(garbage)
    good = write_image(tmp_path / "good.exr", np.ones((64, 128, 3), np.float32))
    truncated = tmp_path / "truncated.exr"
    truncated.write_bytes(good.read_bytes()[: len(good.read_bytes()) // 2])
    with pytest.raises(EnvironmentInputError, match="truncated.exr"):
        Environment.load(truncated)
    with pytest.raises(EnvironmentInputError, match="twice as wide"):
        Environment.load(write_image(tmp_path / "square.exr", np.ones((16, 16, 3), np.float32)))
    with pytest.raises(EnvironmentInputError, match="needs RGB"):
        Environment.load(write_image(tmp_path / "gray.exr", np.ones((8, 16, 1), np.float32)))


def test_non_finite_rejected_or_replaced(tmp_path):
    px = np.ones((8, 16, 3), np.float32)
    px[2, 3, 1] = np.nan
    px[4, 5, 0] = np.inf
    path = write_image(tmp_path / "nan.exr", px)
    with pytest.raises(EnvironmentInputError, match=r"nan\.exr: 2 pixel\(s\) hold NaN or Inf"):
        Environment.load(path)
    with pytest.warns(UserWarning, match="replaced NaN/Inf in 2 pixel"):
        env = Environment.load(path, nonfinite="zero")
    assert env.data[2, 3, 1] == 0 and env.data[4, 5, 0] == 0


def test_negative_radiance_clamped_with_count(tmp_path):
    px = np.ones((8, 16, 3), np.float32)
    px[0, :3, 2] = -1.0
    with pytest.warns(UserWarning, match="clamped negative radiance to 0 in 3 pixel"):
        env = Environment.load(write_image(tmp_path / "neg.exr", px))
    assert env.data.min() == 0.0


def test_wrong_array_shapes_rejected():
    with pytest.raises(EnvironmentInputError):
        Environment.from_latlong(np.ones((8, 8, 3)))
    with pytest.raises(EnvironmentInputError):
        Environment.from_cube(np.ones((5, 8, 8, 3)))


def test_a_square_latlong_is_mapped_by_uv_with_one_warning(tmp_path):
    """A 16 x 16 lat-long (McUsd authors a 128 x 128 one) read as renderers read it: by (u, v).

    The image is linear in v (row) and in u (column) away from the seam, so
    bilinear resampling onto the 32 x 16 grid is exact there: a texel at
    (u, v) of the result holds what the source holds at (u, v).
    """
    from usd_shexp.envmap.latlong import stretch_latlong

    h = w = 16
    u = (np.arange(w) + 0.5) / w
    v = (np.arange(h) + 0.5) / h
    src = np.stack(np.broadcast_arrays(u[None, :], v[:, None], np.full((h, w), 0.5)), -1).astype(np.float32)
    path = write_image(tmp_path / "square.exr", src)
    with pytest.warns(UserWarning, match=r"16 x 16 is not twice as wide as tall; mapped by its \(u, v\)"):
        env = Environment.load(path, layout="latlong", stretch=True)
    assert env.layout == "latlong" and env.data.shape == (16, 32, 3)
    u2 = (np.arange(32) + 0.5) / 32
    inner = (u2 > 0.5 / w) & (u2 < 1 - 0.5 / w)  # away from the wrap-around seam
    np.testing.assert_allclose(env.data[:, inner, 0], np.broadcast_to(u2[inner], (16, inner.sum())), atol=1e-6)
    np.testing.assert_allclose(env.data[:, :, 1], np.broadcast_to(v[:, None], (16, 32)), atol=1e-6)
    np.testing.assert_array_equal(stretch_latlong(src), env.data)
    with pytest.raises(EnvironmentInputError, match="twice as wide"):
        Environment.load(path, layout="latlong")  # without stretch it stays an error


def test_mcusd_dome_texture_is_stretched_not_refused():
    """The real exporter's dome: a 128 x 128 PNG marked latlong, as shipped in shared/assets/McUsd."""
    from usd_shexp.plugins import register_plugins

    register_plugins()
    from pxr import Usd

    from usd_shexp.usd.scene.dome import dome_lights

    path = SHARED_ASSETS / "McUsd" / "McUsd.usda"
    if not path.is_file():
        pytest.skip(f"{path}: the public USD assets are not beside this checkout (CI has them; a clone does not)")
    with pytest.warns(UserWarning, match="128 x 128 is not twice as wide as tall") as caught:
        (dome,) = dome_lights(Usd.Stage.Open(str(path)))
    assert len([w for w in caught if "twice as wide" in str(w.message)]) == 1
    assert dome.environment.data.shape == (128, 256, 3)


def test_a_cube_mip_taken_as_a_cube_keeps_its_box_chain():
    rng = np.random.default_rng(9)
    env = Environment.from_cube(rng.random((6, 16, 16, 3)))
    half = env.to_cube(8)
    fresh = Environment(half.data, "cube")  # its own box chain, computed from the level
    assert len(half.mips) == len(fresh.mips) == 4
    for a, b in zip(half.mips, fresh.mips):
        assert np.array_equal(a, b)


def test_a_saved_cube_is_whole_when_save_returns_even_while_its_frame_is_held(tmp_path):
    """OpenImageIO 3.2 writes a cube-map EXR when its writer is destroyed, not at close(); a profiler that
    holds the frame of ``save`` (Dask's does) kept the writer alive past the rename: an empty capture."""
    env = Environment.from_cube(np.random.default_rng(2).random((6 * 8, 8, 3), dtype=np.float32))
    held = []

    def profiler(frame, event, arg):
        if event == "call" and frame.f_code is Environment.save.__code__:
            held.append(frame)

    path = tmp_path / "held.exr"
    sys.setprofile(profiler)
    try:
        env.save(path, dtype="float")
    finally:
        sys.setprofile(None)
    try:
        assert held and path.stat().st_size > 1000
        assert np.array_equal(Environment.load(path).data, env.data)
    finally:
        held.clear()
