"""OpenEXR files made by OpenImageIO in memory, and written to disk by Python.

Why not let OpenImageIO write the file where it goes: on a full disk
(``ENOSPC``) or past a file-size limit (``EFBIG``), OpenImageIO 3.2's *tiled*
OpenEXR write never returns (the process waits in OpenEXR's ``sem_wait``,
whatever ``exr_threads`` says), and its scanline write can report success for
a file whose last buffered block was never written (its final flush fails
unchecked).  So :func:`encode` has OpenImageIO write the file into an
anonymous in-memory file (Linux ``memfd_create``, named to OpenImageIO as
``/proc/self/fd/N``), where no such failure can happen, and returns its
bytes; the caller writes them with :func:`usd_shexp.atomic_write.write_bytes`,
whose ``write`` and ``close`` raise ``OSError`` for any failure.  Nothing can
wait, and OpenImageIO stays the only OpenEXR writer.

The file: RGB, ``half`` or ``float``, ZIP compression, no time stamp (the
same pixels always give the same bytes); an environment is marked
``envmap=cube`` (six faces stacked vertically, in tiles of up to 64 x 64: a
face-64 face is one tile) or ``envmap=latlong`` (scanlines).  These are the
bytes OpenImageIO wrote to disk before this module, so captures baked
before keep their digests.

An in-memory file still obeys the process's file-size limit
(``RLIMIT_FSIZE``), and past it OpenImageIO would wait as on a full disk: a
limit below the file's largest size (the raw pixels plus headers) is refused
up front with ``EFBIG``, as the write to disk would be.

Where ``memfd_create`` is missing (not Linux), the file is made in the
system's temporary folder instead (:func:`tempfile.mkstemp`) and read back:
the same bytes, and the same hazard as before only if that folder fills.
"""

from __future__ import annotations

import errno
import os
import tempfile
from pathlib import Path

import numpy as np

#: ``envmap`` layouts and OpenImageIO's ``textureformat`` for each.
TEXTURE_FORMATS = {"cube": "CubeFace Environment", "latlong": "LatLong Environment"}
#: Largest tile edge of a cube's faces.
CUBE_TILE = 64
#: Bytes an OpenEXR file may take beyond its raw pixels (header, offset tables, block headers).
OVERHEAD = 64 * 1024


def _check_size_limit(pixel_bytes: int) -> None:
    """``EFBIG`` now if the process's file-size limit is below what a file of ``pixel_bytes`` raw pixel bytes
    may take (module doc)."""
    try:
        import resource
    except ImportError:  # not POSIX: no such limit
        return
    soft, _ = resource.getrlimit(resource.RLIMIT_FSIZE)
    largest = pixel_bytes + OVERHEAD
    if soft != resource.RLIM_INFINITY and soft < largest:
        raise OSError(errno.EFBIG, f"the file-size limit ({soft} bytes) is below what this OpenEXR file may "
                                   f"take ({largest} bytes)")


def _spec(oiio, width: int, height: int, dtype: str, envmap: str | None):
    spec = oiio.ImageSpec(width, height, 3, oiio.HALF if dtype == "half" else oiio.FLOAT)
    if envmap is not None:
        spec.attribute("textureformat", TEXTURE_FORMATS[envmap])
    spec.attribute("compression", "zip")
    if envmap == "cube":  # tiles of up to 64 x 64: 12 % less CPU than scanlines
        spec.tile_width = spec.tile_height = min(width, CUBE_TILE)
    spec.attribute("DateTime", "")  # no time stamp: same pixels, same bytes
    return spec


def _write(oiio, name: str, image: np.ndarray, spec) -> None:
    out = oiio.ImageOutput.create("image.exr")
    if out is None or not out.open(name, spec):
        raise OSError(f"cannot make an OpenEXR file: {oiio.geterror()}")
    ok = out.write_image(image)
    ok = out.close() and ok
    del out  # OIIO 3.2 finishes a cube/lat-long EXR when the writer dies, not at close()
    if not ok:
        raise OSError(f"cannot make an OpenEXR file: {oiio.geterror() or 'the writer failed'}")


def encode(image: np.ndarray, dtype: str = "half", envmap: str | None = None) -> bytes:
    """The bytes of an RGB OpenEXR file of ``image`` ``(H, W, 3)`` (float), as ``dtype`` ``'half'`` or ``'float'``
    (module doc).  ``envmap``: ``'latlong'``, ``'cube'`` (``H = 6 W``) or None."""
    import OpenImageIO as oiio

    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"an RGB image is (H, W, 3); got {image.shape}")
    if dtype not in ("half", "float"):
        raise ValueError(f"dtype must be 'half' or 'float', got {dtype!r}")
    if envmap is not None and envmap not in TEXTURE_FORMATS:
        raise ValueError(f"envmap must be one of {sorted(TEXTURE_FORMATS)} or None, got {envmap!r}")
    pixels = np.ascontiguousarray(image, dtype=np.float32)
    _check_size_limit(pixels.size * (2 if dtype == "half" else 4))
    spec = _spec(oiio, image.shape[1], image.shape[0], dtype, envmap)
    return in_memory(lambda name: _write(oiio, name, pixels, spec))


def in_memory(write, largest: int | None = None) -> bytes:
    """The bytes ``write(name)`` writes into the file ``name``, an anonymous in-memory file (module doc).

    For any OpenImageIO writer (a MIP chain, a two-channel table): the caller writes the bytes to disk
    with :func:`usd_shexp.atomic_write.write_bytes`.  ``largest``: the file's largest size in bytes,
    checked against the file-size limit first (None: not checked).
    """
    if largest is not None:
        _check_size_limit(largest)
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create("usd-shexp.exr")
        name = f"/proc/self/fd/{fd}"
    else:
        fd, name = tempfile.mkstemp(suffix=".exr")
    try:
        write(name)
        data = os.pread(fd, os.fstat(fd).st_size, 0) if hasattr(os, "pread") else Path(name).read_bytes()
    finally:
        os.close(fd)
        if not hasattr(os, "memfd_create"):
            os.unlink(name)
    if len(data) < 8:
        raise OSError("cannot make an OpenEXR file: OpenImageIO wrote nothing")
    return data

__all__ = ["encode", "in_memory", "TEXTURE_FORMATS", "CUBE_TILE"]
