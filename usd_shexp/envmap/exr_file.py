"""OpenEXR files encoded here, byte for byte, and written with Python's own file writes.

Why not OpenImageIO's writer: on a full disk (``ENOSPC``) or past a file-size
limit (``EFBIG``), OpenImageIO 3.2's *tiled* OpenEXR write never returns (the
process waits in OpenEXR's ``sem_wait``, whatever ``exr_threads`` says), and
its scanline write can report success for a file whose last buffered block
was never written (its final flush fails unchecked).  Here the file's bytes
are built in memory (:func:`encode`) and written by Python
(:func:`usd_shexp.atomic_write.write_bytes`), whose ``write`` and ``close``
raise ``OSError`` for any failure; nothing can wait.

The file (OpenEXR 2.0, single part, scanline, ``INCREASING_Y``): the magic
number and version 2, a header with ``channels`` (``B``, ``G``, ``R``:
alphabetical, as OpenEXR stores them), ``compression`` (``ZIP``: blocks of 16
scanlines), ``dataWindow`` = ``displayWindow`` = ``(0, 0)-(w-1, h-1)``,
``lineOrder``, ``pixelAspectRatio`` 1, ``screenWindowCenter`` (0, 0),
``screenWindowWidth`` 1 and, for an environment, ``envmap`` (0 lat-long, 1
cube: six faces stacked vertically); then the offset table (one ``uint64``
per block) and the blocks, each ``int32 y``, ``int32 size`` and its data.  A
block's data is, per scanline, each channel's values (little-endian half or
float), ZIP-compressed as OpenEXR does it: the bytes split into their even
and odd halves, delta-coded (``d = b[i] - b[i-1] + 128 mod 256``), then zlib;
a block that does not shrink is stored raw.

Half floats are numpy's ``float32 -> float16`` (round to nearest even, with
subnormals and overflow to infinity), the conversion OpenEXR's (Imath's) is,
so the pixels a reader gets back are exactly ``data.astype(float16)``.  The
same pixels always give the same bytes (no time stamp).
"""

from __future__ import annotations

import struct
import zlib

import numpy as np

#: ZIP compression: 16 scanlines per block (OpenEXR's ``ZIP_COMPRESSION``).
ZIP = 3
LINES_PER_BLOCK = 16
#: zlib level of the blocks: 1, not OpenEXR's default 4: bench_capture's face-64 captures are written in
#: 0.91-0.97x the time of OpenImageIO's tiled write, 38.3 kB instead of its 34.5 (docs/benchmarks.md)
ZIP_LEVEL = 1
#: ``envmap`` attribute values.
ENVMAP = {"latlong": 0, "cube": 1}
_PIXEL_TYPES = {"half": (1, np.dtype("<f2")), "float": (2, np.dtype("<f4"))}


def _attribute(name: str, type_name: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + type_name.encode() + b"\0" + struct.pack("<i", len(value)) + value


def _header(width: int, height: int, pixel_type: int, envmap: str | None) -> bytes:
    channels = b"".join(c + b"\0" + struct.pack("<iB3xii", pixel_type, 0, 1, 1) for c in (b"B", b"G", b"R")) + b"\0"
    window = struct.pack("<iiii", 0, 0, width - 1, height - 1)
    attributes = [
        _attribute("channels", "chlist", channels),
        _attribute("compression", "compression", bytes([ZIP])),
        _attribute("dataWindow", "box2i", window),
        _attribute("displayWindow", "box2i", window),
        _attribute("lineOrder", "lineOrder", b"\0"),
        _attribute("pixelAspectRatio", "float", struct.pack("<f", 1.0)),
        _attribute("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0)),
        _attribute("screenWindowWidth", "float", struct.pack("<f", 1.0)),
    ]
    if envmap is not None:
        attributes.append(_attribute("envmap", "envmap", bytes([ENVMAP[envmap]])))
    return b"\x76\x2f\x31\x01" + struct.pack("<I", 2) + b"".join(attributes) + b"\0"


def _zip(raw: np.ndarray) -> bytes:
    """One block's data (``uint8``) as OpenEXR's ZIP compressor writes it (module doc); raw when that is not
    smaller."""
    reordered = np.concatenate([raw[0::2], raw[1::2]])
    delta = np.empty_like(reordered)
    delta[0] = reordered[0]
    np.subtract(reordered[1:], reordered[:-1], out=delta[1:])
    delta[1:] += np.uint8(128)  # uint8 arithmetic: mod 256
    packed = zlib.compress(delta, ZIP_LEVEL)
    return packed if len(packed) < raw.size else raw.tobytes()


def encode(image: np.ndarray, dtype: str = "half", envmap: str | None = None) -> bytes:
    """The bytes of an RGB OpenEXR file of ``image`` ``(H, W, 3)`` (float), as ``dtype`` ``'half'`` or ``'float'``.

    ``envmap``: ``'latlong'``, ``'cube'`` (``H = 6 W``) or None.
    """
    image = np.asarray(image)
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"an RGB image is (H, W, 3); got {image.shape}")
    if dtype not in _PIXEL_TYPES:
        raise ValueError(f"dtype must be 'half' or 'float', got {dtype!r}")
    height, width = image.shape[:2]
    pixel_type, file_type = _PIXEL_TYPES[dtype]
    with np.errstate(over="ignore"):  # a value past half's range is infinity, as OpenEXR writes it
        pixels = image.astype(np.float32, copy=False).astype(file_type)
    planar = np.ascontiguousarray(pixels[:, :, ::-1].transpose(0, 2, 1))  # (H, B G R, W): a scanline's channels
    header = _header(width, height, pixel_type, envmap)
    blocks = []
    for y in range(0, height, LINES_PER_BLOCK):
        data = _zip(planar[y : y + LINES_PER_BLOCK].reshape(-1).view(np.uint8))
        blocks.append(struct.pack("<ii", y, len(data)) + data)
    offsets, at = [], len(header) + 8 * len(blocks)
    for block in blocks:
        offsets.append(at)
        at += len(block)
    return header + struct.pack(f"<{len(offsets)}Q", *offsets) + b"".join(blocks)


__all__ = ["encode", "ZIP", "LINES_PER_BLOCK", "ZIP_LEVEL", "ENVMAP"]
