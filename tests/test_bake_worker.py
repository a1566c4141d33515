"""The bake worker's fast paths: the stored capture without a read-back, and the capture kernels.

Real components: captures written and read through OpenImageIO (half-float
OpenEXR), an Embree-backed :class:`usd_shexp.capture.raycast.CaptureRenderer`.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from usd_shexp.envmap.environment import Environment, EnvironmentInputError
from usd_shexp.capture.hit_shading import texel_means
from usd_shexp.capture.raycast import CaptureRenderer
from usd_shexp.capture.scene import DomeLight, Material, Mesh, Scene
from usd_shexp.usd.bake.capture import read_capture_bytes, stored, write_capture


def _cube_with_edge_values(face: int = 8) -> np.ndarray:
    """A cube of float32 radiance spanning half's range: subnormals, ties, values that round up to 65504."""
    rng = np.random.default_rng(3)
    data = (rng.random((6, face, face, 3)) * 10.0 ** rng.uniform(-9, 4.5, (6, face, face, 1))).astype(np.float32)
    special = np.array([0.0, 5.96e-8, 2.98e-8, 2.99e-8, 6.1e-5, 1.0 / 3.0, 0.1, 2049.0, 65504.0, 65519.0], np.float32)
    data.reshape(-1)[: len(special)] = special
    return data


def test_stored_capture_is_the_written_file_bit_for_bit(tmp_path):
    env = Environment.from_cube(_cube_with_edge_values())
    path = str(tmp_path / "c.exr")
    write_capture(env, path)
    mine, read = stored(env, path), Environment.load(path)
    assert mine.data.dtype == np.float32 and mine.layout == read.layout and mine.source == path
    assert np.array_equal(mine.data.view(np.uint32), read.data.view(np.uint32))
    assert not np.array_equal(mine.data, env.data)  # the rounding to half is really there


def test_capture_bytes_a_farm_worker_sends_are_checked_whole(tmp_path):
    path = str(tmp_path / "c.exr")
    write_capture(Environment.from_cube(_cube_with_edge_values()), path)
    data = read_capture_bytes(path)
    with open(path, "rb") as fh:
        assert data == fh.read() and len(data) > 100
    open(path, "wb").close()  # an empty capture (what a failed write leaves) is refused, naming the file
    with pytest.raises(OSError, match=r"c\.exr: the capture is not an OpenEXR file \(0 bytes"):
        read_capture_bytes(path)
    with open(path, "wb") as fh:
        fh.write(b"P6\n8 8\n255\n" + bytes(192))
    with pytest.raises(OSError, match="not an OpenEXR file"):
        read_capture_bytes(path)


def test_stored_capture_defers_to_the_file_where_loading_would_object(tmp_path):
    data = _cube_with_edge_values()
    data[0, 0, 0] = 70000.0  # overflows half: the file holds infinity
    path = str(tmp_path / "inf.exr")
    write_capture(Environment.from_cube(data), path)
    with pytest.raises(EnvironmentInputError, match="NaN or Inf"):
        stored(Environment.from_cube(data), path)
    data = _cube_with_edge_values()
    data[1, 2, 3, 0] = -1.0  # a negative pixel: load clamps it and says so
    path = str(tmp_path / "neg.exr")
    write_capture(Environment(data, "cube"), path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        got = stored(Environment(data, "cube"), path)
    assert any("clamped negative" in str(w.message) for w in caught)
    assert got.data[1, 2, 3, 0] == 0.0 and np.array_equal(got.data, Environment.load(path).data)


@pytest.mark.parametrize("kk", [1, 4, 9])
def test_texel_means_kernel_is_the_strided_float32_sum(kk):
    rng = np.random.default_rng(kk)
    rad = (rng.random((50 * kk, 3)) * 10.0 ** rng.uniform(-6, 6, (50 * kk, 1))).astype(np.float32)
    r = rad.reshape(-1, kk, 3)
    total = r[:, 0].copy()
    for j in range(1, kk):
        total += r[:, j]
    expected = (total.astype(np.float64) / kk).astype(np.float32)
    out = np.empty((50, 3), np.float32)
    texel_means(rad, kk, out)
    assert np.array_equal(out, expected)
    assert np.allclose(out, rad.reshape(-1, kk, 3).astype(np.float64).mean(1), rtol=1e-6)


def test_captures_share_one_sky_whatever_their_seed():
    """Without jitter a capture's seed changes nothing: one primary-ray set and sky per face size."""
    ground = np.array([[-5, 0, -5], [5, 0, -5], [5, 0, 5], [-5, 0, 5]], float)
    sky = np.ones((16, 32, 3), np.float32) * np.linspace(2.0, 0.5, 16, dtype=np.float32)[:, None, None]
    scene = Scene(meshes=[Mesh("/Ground", ground, [[0, 2, 1], [0, 3, 2]], 1)],
                  materials=[Material("<default>"), Material("/Grey", diffuse=(0.5, 0.5, 0.5))],
                  domes=[DomeLight("/Dome", Environment.from_latlong(sky))])
    renderer = CaptureRenderer(scene, spacing=4.0, gather_samples=8)  # a cheap lighting solve: the sky is the point
    caps = [renderer.capture([0.3, 1.0, -0.2], 8, 1, 2, seed) for seed in (0, 11, 2**61)]
    assert len(renderer._sky_cache) == 1
    assert all(np.array_equal(c, caps[0]) for c in caps[1:])
    fresh = CaptureRenderer(scene, spacing=4.0, gather_samples=8).capture([0.3, 1.0, -0.2], 8, 1, 2, 5)
    assert np.array_equal(fresh, caps[0])
    jittered = [renderer.capture([0.3, 1.0, -0.2], 8, 1, 2, seed, jitter=True) for seed in (1, 2)]
    assert not np.array_equal(jittered[0], jittered[1])  # with jitter the seed does matter
