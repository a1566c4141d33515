"""Image files by *name*, read with OpenImageIO: a plain file, or an asset a reader returns the bytes of.

A name is a file path or whatever the usd side's asset resolution gives for
an asset: ``shot.usdz[textures/sky.exr]`` (a file inside a USDZ package), a
studio resolver's resolved path.  A name that is a plain file is opened in
place (what OpenUSD's default resolver's ``OpenAsset`` reads too); any other
goes to the *reader* installed with :func:`install_reader`, which returns the
asset's bytes and its file extension.  :mod:`usd_shexp.usd.assets` installs
OpenUSD's ``ArResolver.OpenAsset`` when :mod:`usd_shexp.usd` is imported, so
every reader of images in a process that uses a stage (bake, its workers,
validate, preview, the usdview plugin) goes through asset resolution, while
this module imports no ``pxr``.

OpenImageIO reads from memory only through a C++ ``IOProxy``
(``Filesystem::IOMemReader``), which its Python binding (3.2) does not expose:
``ImageInput.open`` and ``ImageBuf`` take a file name only.  So an asset's
bytes are written to a temporary file with the asset's extension (OpenImageIO
picks the format from it), read there, and the file is deleted when the read
ends.
"""

from __future__ import annotations

import os
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Callable, Iterator

import numpy as np

#: ``reader(name) -> (bytes, extension without the dot)``, or None when the asset cannot be opened
Reader = Callable[[str], "tuple[bytes, str] | None"]

_READER: list[Reader | None] = [None]


class ImageFileError(ValueError):
    """An image that is missing or cannot be read; the message names it and the problem."""


def install_reader(reader: Reader | None) -> Reader | None:
    """Make ``reader`` the way names that are not plain files are opened; returns the previous one."""
    previous, _READER[0] = _READER[0], reader
    return previous


@contextmanager
def local_file(name: str | os.PathLike) -> Iterator[str]:
    """A path OpenImageIO can open holding ``name``'s bytes, for the ``with`` block (module doc).

    Raises :class:`ImageFileError` ``"<name>: does not exist"`` when ``name`` is
    no plain file and no reader opens it.
    """
    name = os.fspath(name)
    if os.path.isfile(name):
        yield name
        return
    reader = _READER[0]
    found = reader(name) if reader is not None and not os.path.isdir(name) else None
    if found is None:
        raise ImageFileError(f"{name}: does not exist")
    data, extension = found
    fd, path = tempfile.mkstemp(prefix="usd-shexp-asset-", suffix=f".{extension}" if extension else "")
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
        yield path
    finally:
        os.unlink(path)


@contextmanager
def open_image(name: str | os.PathLike):
    """``oiio.ImageInput`` of ``name`` (plain file or asset), closed after the block; :class:`ImageFileError` if unreadable."""
    import OpenImageIO as oiio

    name = os.fspath(name)
    with local_file(name) as path:
        inp = oiio.ImageInput.open(path)
        if inp is None:
            raise ImageFileError(f"{name}: cannot read it as an image: {oiio.geterror() or 'unknown format'}")
        try:
            yield inp
        finally:
            inp.close()


@dataclass
class Image:
    """A read image: ``pixels`` ``(H, W, C)`` float32, and what the file says about them."""

    pixels: np.ndarray
    #: the file stores float data (half, float, double), not integers
    is_float: bool
    #: OpenImageIO's ``textureformat`` attribute (``"CubeFace Environment"``, ...), or ""
    textureformat: str
    #: channels in the file (``pixels`` may hold fewer)
    file_channels: int

    @property
    def data_color_space(self) -> str:
        """The colour space USD's ``sourceColorSpace = "auto"`` reads: float data linear, integers sRGB."""
        return "lin_rec709_scene" if self.is_float else "sRGB"


def read_image(name: str | os.PathLike, channels: int | None = None, rgb: bool = False) -> Image:
    """Every pixel of ``name``'s first subimage, as float32, its first ``channels`` (None: all).

    Raises :class:`ImageFileError` naming ``name`` when it is missing, not an
    image, damaged or truncated, or (``rgb``) has fewer than 3 channels.
    """
    import OpenImageIO as oiio

    name = os.fspath(name)
    with open_image(name) as inp:
        spec = inp.spec()
        if rgb and spec.nchannels < 3:
            raise ImageFileError(f"{name}: needs RGB; the file has {spec.nchannels} channel(s)")
        count = spec.nchannels if channels is None else min(channels, spec.nchannels)
        pixels = inp.read_image(0, 0, 0, count, oiio.FLOAT)
        err = inp.geterror()
        info = (spec.format.basetype in (oiio.FLOAT, oiio.HALF, oiio.DOUBLE),
                spec.get_string_attribute("textureformat", ""), spec.nchannels)
    if pixels is None or err:
        raise ImageFileError(f"{name}: the image is damaged or truncated: {err or oiio.geterror() or 'no pixels'}")
    pixels = np.asarray(pixels, dtype=np.float32).reshape(spec.height, spec.width, count)
    return Image(pixels, *info)


__all__ = ["ImageFileError", "Image", "install_reader", "local_file", "open_image", "read_image"]
