"""usd_shexp.atomic_write: a file is replaced whole or not at all, and no temporary is left."""

import os

import pytest

from usd_shexp.atomic_write import atomic_path, temporary_path, write_bytes, write_text


def test_temporary_is_beside_the_target_and_keeps_its_extension(tmp_path):
    tmp = temporary_path(tmp_path / "probe.exr")
    assert os.path.dirname(tmp) == str(tmp_path)
    assert os.path.basename(tmp) == f".probe.exr.{os.getpid()}.tmp.exr"


def test_write_replaces_and_a_failure_keeps_the_old_file(tmp_path):
    target = tmp_path / "out.json"
    write_text(target, "old")
    write_bytes(target, b"new")
    assert target.read_bytes() == b"new"
    with pytest.raises(RuntimeError):
        with atomic_path(target) as tmp:
            with open(tmp, "w") as fh:
                fh.write("half")
            raise RuntimeError("the writer failed")
    assert target.read_bytes() == b"new"
    assert sorted(os.listdir(tmp_path)) == ["out.json"]
