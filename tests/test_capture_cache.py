"""The on-disk cache of per-capture arrays: keys by content and settings, atomic entries, bad entries ignored."""

import numpy as np
import pytest

from usd_shexp.envmap.capture_cache import ArrayCache, content_hash, default_dir
from usd_shexp.envmap.environment import Environment


def _env(value: float) -> Environment:
    data = np.full((6, 4, 4, 3), value, np.float32)
    data[2, 1, 1] = (3.0, 2.0, 1.0)
    return Environment.from_cube(data)


def test_content_hash_is_the_pixels_not_the_name():
    a, b = _env(0.5), _env(0.5)
    b.source = "elsewhere.exr"
    assert content_hash(a) == content_hash(b)
    assert content_hash(a) != content_hash(_env(0.25))
    # Same pixels as a lat-long of another shape: another key.
    assert content_hash(Environment.from_latlong(np.full((4, 8, 3), 0.5, np.float32))) != content_hash(a)


def test_round_trip_and_keys_by_kind_and_settings(tmp_path):
    cache = ArrayCache(tmp_path / "c")
    h = content_hash(_env(0.5))
    key = cache.key("reference", h, resolution=16, alphas=[0.25, 1.0])
    assert key == cache.key("reference", h, alphas=[0.25, 1.0], resolution=16)  # order of settings is irrelevant
    assert len({key, cache.key("reference", h, resolution=32, alphas=[0.25, 1.0]),
                cache.key("splitsum", h, resolution=16, alphas=[0.25, 1.0])}) == 3
    assert cache.load(key) is None and cache.misses == 1
    arrays = {"e0": np.arange(12.0).reshape(2, 2, 3), "e1": np.float32([1.5, -2.0])}
    cache.store(key, arrays)
    assert sorted(p.name for p in (tmp_path / "c").iterdir()) == [f"{key}.npz"]  # no temporary left behind
    back = ArrayCache(tmp_path / "c").load(key)  # a new process's view: from disk
    assert back.keys() == arrays.keys()
    for name in arrays:
        assert back[name].dtype == arrays[name].dtype and np.array_equal(back[name], arrays[name])


def test_unreadable_entries_are_misses_and_memory_only_writes_nothing(tmp_path):
    cache = ArrayCache(tmp_path)
    key = cache.key("splitsum", "0" * 64, face=8)
    (tmp_path / f"{key}.npz").write_bytes(b"not a zip file")
    assert cache.load(key) is None
    memory = ArrayCache(None)
    memory.store(key, {"a": np.ones(3)})
    assert np.array_equal(memory.load(key)["a"], np.ones(3)) and memory.hits == 1
    assert [p.name for p in tmp_path.iterdir()] == [f"{key}.npz"]


def test_default_location(monkeypatch, tmp_path):
    monkeypatch.setenv("USD_SHEXP_CACHE_DIR", str(tmp_path / "x"))
    assert default_dir() == tmp_path / "x"
    monkeypatch.delenv("USD_SHEXP_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert default_dir() == tmp_path / "xdg" / "usd-shexp"
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    assert default_dir() == tmp_path / "home" / ".cache" / "usd-shexp"


def test_a_folder_that_cannot_be_written_warns_and_keeps_the_entry_in_memory(tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("a file where the cache folder should be")
    cache = ArrayCache(blocker / "cache")
    with pytest.warns(UserWarning, match="cannot write"):
        cache.store("k", {"a": np.zeros(2)})
    assert np.array_equal(cache.load("k")["a"], np.zeros(2))
