"""The split-sum baseline: faithful to exact prefiltering, engine memory figures, EXR MIP I/O."""

import numpy as np
import OpenImageIO as oiio
import pytest

from envs import sun_and_sky
from usd_shexp import SplitSum
from usd_shexp.qa import protocol as qa
from usd_shexp.baselines.splitsum import IdealSplitSum, exact_prefiltered_radiance, hammersley
from usd_shexp.baselines.reference import reflectance_terms_multi


@pytest.fixture(scope="module")
def env_and_chain():
    env = sun_and_sky(64)
    return env, SplitSum.from_environment(env, face_size=64, samples=1024)


def test_hammersley_points():
    np.testing.assert_allclose(hammersley(4), [[0, 0], [0.25, 0.5], [0.5, 0.25], [0.75, 0.75]])


@pytest.mark.slow
def test_mip_aligned_mse_within_10_percent_of_exact_prefiltering(env_and_chain):
    env, chain = env_and_chain
    views = qa.sphere_views(8)
    m = chain.level_count
    # Mip-aligned roughness inside SHE's range; the sharpest levels are limited
    # by their own storage resolution (face / 2^k), as in every engine's chain.
    alphas = [(k / (m - 1)) ** 2 for k in range(1, m) if (k / (m - 1)) ** 2 >= 0.25]
    terms = reflectance_terms_multi(env, views.n, views.v, alphas)
    ideal = IdealSplitSum(env)
    for a, (e0, e1) in zip(alphas, terms):
        for f0 in qa.MATERIALS.values():
            f0 = np.asarray(f0)
            truth = f0 * e0 + (1 - f0) * e1
            mse = np.mean((chain.evaluate(views.n, views.v, a, f0) - truth) ** 2)
            mse_ideal = np.mean((ideal.evaluate(views.n, views.v, a, f0) - truth) ** 2)
            assert mse <= 1.10 * mse_ideal, f"alpha={a:.3f} f0={f0}"


def test_prefiltered_levels_match_exact_prefiltering(env_and_chain):
    env, chain = env_and_chain
    k = 3
    a = (k / (chain.level_count - 1)) ** 2
    face = chain.levels[k]
    from usd_shexp.envmap import cubemap

    dirs = cubemap.texel_directions(face.shape[1]).reshape(-1, 3)
    exact = exact_prefiltered_radiance(env, dirs, a)
    rel = np.sqrt(np.mean((face.reshape(-1, 3) - exact) ** 2) / np.mean(exact**2))
    assert rel < 0.03


def test_memory_figures():
    # Full chain to 1x1 for face 128: 131,070 texels; method.md's 131,064 stops at 2x2.
    assert SplitSum.texel_count(128) == 131070
    assert SplitSum.texel_count(128) - 6 == 131064
    assert SplitSum.nbytes_chain(128, "rgba16f") == 131070 * 8
    # BC6H: 16 B per 4x4 block; the 2x2 and 1x1 levels still take one block per face.
    assert SplitSum.nbytes_chain(128, "bc6h") == 6 * 16 * (1024 + 256 + 64 + 16 + 4 + 1 + 1 + 1)
    with pytest.raises(ValueError, match="unknown encoding"):
        SplitSum.nbytes_chain(128, "astc")


def test_save_load_round_trip_as_mipmapped_openexr_cube(tmp_path, env_and_chain):
    _, chain = env_and_chain
    path = tmp_path / "chain.exr"
    chain.save(path)
    inp = oiio.ImageInput.open(str(path))
    spec = inp.spec()
    assert spec.get_string_attribute("textureformat") == "CubeFace Environment"
    assert spec.tile_width > 0 and (spec.width, spec.height) == (64, 384)
    levels = 0
    while inp.seek_subimage(0, levels):
        levels += 1
    inp.close()
    assert levels >= chain.level_count  # OpenEXR continues below 1x6; those are padding
    back = SplitSum.load(path)
    assert back.level_count == chain.level_count
    for a, b in zip(back.levels, chain.levels):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-3 * b.max())  # half floats


def test_face_size_must_be_a_power_of_two(env_and_chain):
    with pytest.raises(ValueError, match="power of two"):
        SplitSum.from_environment(env_and_chain[0], face_size=48)


def test_lazy_chain_builds_only_the_levels_lookups_read_and_matches_the_full_chain():
    env = sun_and_sky(16)
    views = qa.sphere_views(8)
    lazy = SplitSum.from_environment(env, face_size=16, samples=64)
    full = SplitSum(SplitSum.from_environment(env, face_size=16, samples=64).levels)  # every level, eagerly
    assert lazy.built_levels() == {}
    for a in qa.QA_ALPHAS:
        for f0 in qa.MATERIALS.values():
            got = lazy.evaluate(views.n, views.v, a, np.asarray(f0))
            assert np.array_equal(got, full.evaluate(views.n, views.v, a, np.asarray(f0)))
    # 5 levels: lod = sqrt(alpha) * 4 = 2, 2.4, 2.8, 3.2, 3.6, 4 reads levels 2, 3 and 4 only.
    assert sorted(lazy.built_levels()) == [2, 3, 4]
    assert lazy.levels_for([0.0, 1 / 16, 0.3]) == [0, 1, 2, 3]  # lod 0, 1 exactly, 2.19


def test_prefiltered_levels_can_be_handed_back_and_must_fit():
    env = sun_and_sky(16)
    views = qa.sphere_views(8)
    first = SplitSum.from_environment(env, face_size=16, samples=64, alphas=qa.QA_ALPHAS)
    again = SplitSum.from_environment(env, face_size=16, samples=64, levels=first.built_levels())
    for a in qa.QA_ALPHAS:
        assert np.array_equal(again.evaluate(views.n, views.v, a), first.evaluate(views.n, views.v, a))
    assert again.built_levels().keys() == first.built_levels().keys()  # nothing new had to be built
    with pytest.raises(ValueError, match="does not fit a 16 chain"):
        SplitSum.from_environment(env, face_size=16, levels={2: np.zeros((6, 8, 8, 3), np.float32)})
