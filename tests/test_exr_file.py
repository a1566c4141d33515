"""OpenEXR files made by :mod:`usd_shexp.envmap.exr_file` (OpenImageIO into memory): read back bit for bit,
the bytes of a direct write, and a write that cannot complete fails at once instead of waiting.

The reference is the real reader: OpenImageIO 3.2 with OpenEXR 3.5, whose
float16 -> float32 is exact, so the pixels it returns must equal numpy's
``astype(float16)`` of what was written.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import numpy as np
import OpenImageIO as oiio
import pytest

from conftest import small_tmpfs
from usd_shexp.envmap import exr_file
from usd_shexp.envmap.environment import Environment


def _read(path):
    inp = oiio.ImageInput.open(str(path))
    assert inp is not None, oiio.geterror()
    spec = inp.spec()
    pixels = inp.read_image(0, 0, 0, 3, oiio.FLOAT)
    err = inp.geterror()
    inp.close()
    assert pixels is not None and not err, err
    return spec, np.asarray(pixels, np.float32).reshape(spec.height, spec.width, 3)


@pytest.mark.parametrize("dtype", ["half", "float"])
@pytest.mark.parametrize("shape,envmap", [((384, 64, 3), "cube"), ((30, 5, 3), "cube"), ((17, 34, 3), "latlong"),
                                          ((1, 1, 3), None)])
def test_openexr_reads_back_exactly_what_was_encoded(tmp_path, dtype, shape, envmap):
    rng = np.random.default_rng(sum(shape))
    smooth = np.linspace(0.0, 3.0, shape[0] * shape[1] * 3, dtype=np.float32).reshape(shape)  # compresses
    image = np.where(rng.random(shape) < 0.5, smooth, rng.random(shape, np.float32) * 100)  # half of it noise
    image.flat[:4] = [70000.0, 3e-6, -0.0, 1e-8][: image.size]  # past half's range, a subnormal, -0, underflow
    path = tmp_path / "x.exr"
    path.write_bytes(exr_file.encode(image, dtype, envmap))
    spec, back = _read(path)
    with np.errstate(over="ignore"):
        want = image.astype(np.float16).astype(np.float32) if dtype == "half" else image.astype(np.float32)
    assert back.tobytes() == want.tobytes()  # bit for bit, infinity and -0 included
    assert spec.format == (oiio.HALF if dtype == "half" else oiio.FLOAT)
    assert spec.get_string_attribute("compression") == "zip"
    kind = {"cube": "CubeFace Environment", "latlong": "LatLong Environment", None: ""}[envmap]
    assert spec.get_string_attribute("textureformat") == kind


def test_the_bytes_are_those_openimageio_writes_to_disk(tmp_path):
    """encode() is OpenImageIO's own OpenEXR writer, into memory: the bytes equal a direct write of the same
    spec to a file (so captures baked before this module keep their digests)."""
    image = np.random.default_rng(2).random((384, 64, 3)).astype(np.float32)
    spec = oiio.ImageSpec(64, 384, 3, oiio.HALF)
    spec.attribute("textureformat", "CubeFace Environment")
    spec.attribute("compression", "zip")
    spec.tile_width = spec.tile_height = 64
    spec.attribute("DateTime", "")
    out = oiio.ImageOutput.create(str(tmp_path / "direct.exr"))
    assert out.open(str(tmp_path / "direct.exr"), spec) and out.write_image(image) and out.close()
    del out
    assert exr_file.encode(image, "half", "cube") == (tmp_path / "direct.exr").read_bytes()
    assert inspect_tiles(tmp_path / "direct.exr") == (64, 64)


def inspect_tiles(path):
    spec = oiio.ImageInput.open(str(path)).spec()
    return spec.tile_width, spec.tile_height


def test_the_same_pixels_give_the_same_bytes():
    env = Environment.from_cube(np.random.default_rng(1).random((6, 16, 16, 3)))
    assert env.to_exr() == Environment(env.data.copy(), env.layout, "other").to_exr()


_WRITE_PAST_LIMIT = textwrap.dedent("""
    import resource, signal, sys
    import numpy as np
    from usd_shexp.envmap.environment import Environment
    env = Environment.from_cube(np.random.default_rng(0).random((6, 64, 64, 3)).astype(np.float32))
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a write past the limit fails with EFBIG
    resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))
    try:
        env.save(sys.argv[1])
    except OSError as exc:
        print("OSError", exc.errno)
""")


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="RLIMIT_FSIZE as Linux applies it")
def test_a_write_past_a_file_size_limit_fails_at_once_and_leaves_nothing(tmp_path):
    # OpenImageIO's tiled writer never returns here (OpenEXR waits in sem_wait); a timeout fails the test
    out = tmp_path / "cube.exr"
    proc = subprocess.run([sys.executable, "-c", _WRITE_PAST_LIMIT, str(out)], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["OSError", "27"]  # EFBIG
    assert os.listdir(tmp_path) == []  # no capture, no temporary file


_WRITE_TO_FULL_DISK = textwrap.dedent("""
    import errno, os, sys
    import numpy as np
    from usd_shexp.baselines.splitsum import SplitSum
    from usd_shexp.envmap.environment import Environment
    from usd_shexp.export.dfg_files import write_dfg
    folder = sys.argv[1]
    rng = np.random.default_rng(0)
    with open(os.path.join(folder, "filler"), "wb") as fh:  # fill the disk but a few kB
        try:
            fh.write(rng.integers(0, 255, 1 << 20, dtype=np.uint8).tobytes())
        except OSError:
            pass
    env = Environment.from_cube(rng.random((6, 64, 64, 3)).astype(np.float32))
    chain = SplitSum.from_environment(env, 16, 64)
    for name, write in (("capture", lambda: env.save(os.path.join(folder, "c.exr"))),
                        ("chain", lambda: chain.save(os.path.join(folder, "s.exr"))),
                        ("dfg", lambda: write_dfg(folder))):
        try:
            write()
            print(name, "written")
        except OSError as exc:
            print(name, errno.errorcode.get(exc.errno, exc.errno))
""")


def test_every_openexr_write_on_a_full_disk_raises_instead_of_waiting(tmp_path):
    """A capture, a split-sum chain and the DFG table onto a full tmpfs (root only): each write fails with
    ENOSPC at once (OpenImageIO's own writer waited forever there) and leaves no file."""
    with small_tmpfs(tmp_path / "disk", "64k") as disk:
        proc = subprocess.run([sys.executable, "-c", _WRITE_TO_FULL_DISK, str(disk)], capture_output=True, text=True,
                              timeout=120)
        assert proc.returncode == 0, proc.stderr
        assert proc.stdout.split("\n")[:3] == ["capture ENOSPC", "chain ENOSPC", "dfg ENOSPC"], proc.stdout
        assert sorted(os.listdir(disk)) == ["filler"]  # nothing half-written, no temporary file
