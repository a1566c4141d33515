"""The engine probe buffer ``probes.shexp``: layout version 1 (docs/engine.md).

Little-endian throughout.  A header of 64 bytes (80 with probe lights), then
one fixed-size record per probe at ``offset + k * stride``::

    bytes   field
    0-7     magic b"SHEXPRB\\0"
    8-11    u32 version (1)
    12-15   u32 probe count
    16-19   u32 P degree Lp
    20-23   u32 Q degree Lq
    24-27   u32 scalar type: 1 = float32, 2 = float16
    28-31   u32 record stride in bytes (a multiple of 16)
    32-35   u32 byte offset of the first record (64, or 80 with FLAG_LIGHTS)
    36-39   f32 alpha min          40-43  f32 alpha max   (the fitted range)
    44-47   u32 flags
    48-59   f32 c_p, c_q, c_t      (flag bit 0, FLAG_ATTENUATION; else zero)
    60-63   u32 tail degree Lt     (flag bit 1, FLAG_TAIL; else zero)
    64-67   u32 lights per record L          (flag bit 2, FLAG_LIGHTS; only then
    68-71   u32 light block offset in a record  is the header 80 bytes long)
    72-79   zero

    record: f32 x, y, z (world position, stage units), f32 influence radius,
            then RGB triplets in the scalar type: P ((Lp+1)^2 of them, SH
            index order l*l + l + m), Q ((Lq+1)^2 - 1, without its constant
            term), and with FLAG_TAIL the tail block t ((Lt+1)^2); with
            FLAG_LIGHTS, at the light block offset (16 + the coefficient
            bytes rounded up to a multiple of 4), L lights of 6 float32 each
            ``[d_x, d_y, d_z, P_r, P_g, P_b]`` (unit direction toward the
            light, power), always float32 whatever the scalar type; a probe
            with fewer lights is padded with rows of zeros; zero padding to
            the stride.

Flag bit 0 (``FLAG_ATTENUATION``): bytes 48-59 hold the band-attenuation
constants of ``g_l(alpha; c) = exp(-l (l+1) c alpha)``; a reader seeing it
clear uses ``c = 0.5`` for all three (the talk's model).  This writer always
sets it.  Flag bit 1 (``FLAG_TAIL``): the records carry the tail block and
bytes 60-63 its degree; clear means ``T = 1``.  Flag bit 2 (``FLAG_LIGHTS``):
the records carry probe lights (:mod:`usd_shexp.probe_lights`).  It is set
only when some probe has lights: a buffer of probes without lights is the
64-byte-header layout byte for byte.  The lights follow everything a reader
of the older layout reads, and the first-record offset tells it where the
records start, so such a reader still decodes the SHE part correctly (it
misses the lights' radiance): the version stays 1.

The coefficients are a probe's float32 values, written as they are (float32)
or rounded to nearest (float16, numpy's ``astype``).  :func:`unpack_records`
reads a buffer back.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from ..probe_lights import LIGHT_FLOATS

MAGIC = b"SHEXPRB\x00"
VERSION = 1
HEADER_BYTES = 64
LIGHTS_HEADER_BYTES = 80
RECORD_HEAD_BYTES = 16  # f32 x, y, z, radius
SCALAR_TYPES = {"float32": 1, "float16": 2}
FLAG_ATTENUATION = 1 << 0
FLAG_TAIL = 1 << 1
FLAG_LIGHTS = 1 << 2
_HEADER = struct.Struct("<8s7I2fI3fI")
_LIGHTS_HEADER = struct.Struct("<2I8x")
assert _HEADER.size == HEADER_BYTES and _HEADER.size + _LIGHTS_HEADER.size == LIGHTS_HEADER_BYTES


@dataclass(frozen=True)
class BufferLayout:
    """What the header says: degrees, scalar type, model constants, lights, record size.

    ``t_degree``: -1 when the probes carry no tail block.  ``lights``: light
    rows per record (0: no light block, the flag clear).
    """

    p_degree: int
    q_degree: int
    t_degree: int
    alpha_range: tuple[float, float]
    attenuation: tuple[float, float, float]
    dtype: str = "float16"
    lights: int = 0

    def __post_init__(self):
        if self.dtype not in SCALAR_TYPES:
            raise ValueError(f"scalar type must be one of {sorted(SCALAR_TYPES)}, got {self.dtype!r}")
        if self.lights < 0:
            raise ValueError(f"lights per record must be >= 0, got {self.lights}")

    @property
    def triplets(self) -> int:
        """RGB coefficients per record: P + Q (without DC) + T."""
        tail = (self.t_degree + 1) ** 2 if self.t_degree >= 0 else 0
        return (self.p_degree + 1) ** 2 + (self.q_degree + 1) ** 2 - 1 + tail

    @property
    def light_offset(self) -> int:
        """Byte offset of the light block in a record: 16 + coefficient bytes, rounded up to 4."""
        raw = RECORD_HEAD_BYTES + 3 * self.triplets * np.dtype(self.dtype).itemsize
        return -(-raw // 4) * 4

    @property
    def stride(self) -> int:
        """Record size in bytes: 16 + coefficients (+ the aligned light block), rounded up to 16."""
        raw = RECORD_HEAD_BYTES + 3 * self.triplets * np.dtype(self.dtype).itemsize
        if self.lights:
            raw = self.light_offset + 4 * LIGHT_FLOATS * self.lights
        return -(-raw // 16) * 16

    @property
    def header_bytes(self) -> int:
        """64, or 80 with a light block (the first-record offset)."""
        return LIGHTS_HEADER_BYTES if self.lights else HEADER_BYTES

    @property
    def flags(self) -> int:
        return FLAG_ATTENUATION | (FLAG_TAIL if self.t_degree >= 0 else 0) | (FLAG_LIGHTS if self.lights else 0)

    def header(self, count: int) -> bytes:
        """The header bytes (64, or 80 with lights) for ``count`` records."""
        head = _HEADER.pack(
            MAGIC, VERSION, count, self.p_degree, self.q_degree, SCALAR_TYPES[self.dtype], self.stride,
            self.header_bytes, *self.alpha_range, self.flags, *self.attenuation, max(self.t_degree, 0),
        )
        return head + (_LIGHTS_HEADER.pack(self.lights, self.light_offset) if self.lights else b"")


def probe_coefficients(probe) -> np.ndarray:
    """A `ShExpProbe`'s coefficient block ``(triplets, 3)`` float32: P, Q, then the tail."""
    t = getattr(probe, "t", None)
    blocks = [probe.p, probe.q] + ([t] if getattr(probe, "t_degree", -1) >= 0 else [])
    return np.concatenate([np.asarray(b, dtype=np.float32).reshape(-1, 3) for b in blocks])


def light_rows(probes) -> np.ndarray:
    """The probes' lights ``(K, L, 6)`` float32, ``L`` the most any probe has, zero rows padding."""
    blocks = [np.asarray(p.lights, dtype=np.float32).reshape(-1, LIGHT_FLOATS) for p in probes]
    out = np.zeros((len(blocks), max((len(b) for b in blocks), default=0), LIGHT_FLOATS), dtype=np.float32)
    for k, block in enumerate(blocks):
        out[k, :len(block)] = block
    return out


def layout_of(probe, dtype: str = "float16", lights: int = 0) -> BufferLayout:
    """The layout a buffer of probes like ``probe`` uses (old models: c = 0.5, no tail).

    ``lights``: light rows per record (the most any probe of the buffer has).
    """
    return BufferLayout(
        p_degree=int(probe.p_degree),
        q_degree=int(probe.q_degree),
        t_degree=int(getattr(probe, "t_degree", -1)),
        alpha_range=tuple(float(a) for a in probe.alpha_range),
        attenuation=tuple(float(c) for c in getattr(probe, "attenuation", (0.5, 0.5, 0.5))),
        dtype=dtype,
        lights=int(lights),
    )


def pack_records(layout: BufferLayout, positions: np.ndarray, radii: np.ndarray, coefficients: np.ndarray,
                 lights: np.ndarray | None = None) -> bytes:
    """The whole buffer: header and records.

    ``positions``: ``(K, 3)`` world positions; ``radii``: ``(K,)`` influence
    radii (stage units); ``coefficients``: ``(K, triplets, 3)`` float32;
    ``lights``: ``(K, layout.lights, 6)`` float32 (:func:`light_rows`), or
    None when ``layout.lights`` is 0.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    count = positions.shape[0]
    coefficients = np.asarray(coefficients, dtype=np.float32).reshape(count, -1, 3)
    if coefficients.shape[1] != layout.triplets:
        raise ValueError(f"records need {layout.triplets} RGB coefficients each, got {coefficients.shape[1]}")
    lights = np.zeros((count, 0, LIGHT_FLOATS)) if lights is None else np.asarray(lights)
    if lights.shape != (count, layout.lights, LIGHT_FLOATS):
        raise ValueError(f"records need lights of shape {(count, layout.lights, LIGHT_FLOATS)}, got {lights.shape}")
    lights = lights.astype("<f4")
    head = np.zeros((count, 4), dtype="<f4")
    head[:, :3] = positions
    head[:, 3] = np.asarray(radii, dtype=np.float64).reshape(count)
    body = coefficients.reshape(count, -1).astype("<f4" if layout.dtype == "float32" else "<f2")
    bad = np.flatnonzero(~np.isfinite(body).all(axis=1))
    if bad.size:
        raise ValueError(f"record {int(bad[0])}: a coefficient is not finite as {layout.dtype} (|c| > 65504 overflows float16)")
    bad = np.flatnonzero(~np.isfinite(lights).reshape(count, -1).all(axis=1))
    if bad.size:
        raise ValueError(f"record {int(bad[0])}: a probe light is not finite as float32")
    records = np.zeros((count, layout.stride), dtype=np.uint8)
    records[:, :RECORD_HEAD_BYTES] = head.view(np.uint8).reshape(count, RECORD_HEAD_BYTES)
    records[:, RECORD_HEAD_BYTES:RECORD_HEAD_BYTES + body.shape[1] * body.itemsize] = body.view(np.uint8).reshape(count, -1)
    if layout.lights and count:
        start = layout.light_offset
        records[:, start:start + lights[0].nbytes] = lights.view(np.uint8).reshape(count, -1)
    return layout.header(count) + records.tobytes()


@dataclass
class Records:
    """A buffer read back: its layout and per-record arrays (:func:`unpack_records`).

    ``positions (K, 3)`` and ``radii (K,)`` float32; ``coefficients
    (K, triplets, 3)`` float32 (float16 values widened exactly);
    ``lights (K, L, 6)`` float32, rows of zeros where a probe has fewer.
    """

    layout: BufferLayout
    positions: np.ndarray
    radii: np.ndarray
    coefficients: np.ndarray
    lights: np.ndarray


def unpack_records(data: bytes) -> Records:
    """Read a ``probes.shexp`` buffer, with or without probe lights; ``ValueError`` when it is not one."""
    if len(data) < HEADER_BYTES or data[:8] != MAGIC:
        raise ValueError("not a usd-shexp probe buffer (bad magic)")
    fields = _HEADER.unpack_from(data)
    version, count, lp, lq, scalar, stride, offset = fields[1:8]
    alpha_range, flags, attenuation, lt = fields[8:10], fields[10], fields[11:14], fields[14]
    if version != VERSION or scalar not in SCALAR_TYPES.values():
        raise ValueError(f"unsupported probe buffer: version {version}, scalar type {scalar}")
    lights = _LIGHTS_HEADER.unpack_from(data, HEADER_BYTES)[0] if flags & FLAG_LIGHTS else 0
    dtype = {code: name for name, code in SCALAR_TYPES.items()}[scalar]
    layout = BufferLayout(lp, lq, lt if flags & FLAG_TAIL else -1, alpha_range,
                          attenuation if flags & FLAG_ATTENUATION else (0.5, 0.5, 0.5), dtype, lights)
    if flags & FLAG_LIGHTS and _LIGHTS_HEADER.unpack_from(data, HEADER_BYTES)[1] != layout.light_offset:
        raise ValueError("probe buffer: the light block offset does not follow the coefficients")
    if stride < layout.stride or len(data) < offset + count * stride:
        raise ValueError(f"probe buffer truncated or inconsistent: {len(data)} bytes, stride {stride}, {count} records")
    records = np.frombuffer(data, np.uint8, count * stride, offset).reshape(count, stride)
    head = records[:, :RECORD_HEAD_BYTES].copy().view("<f4")
    size = np.dtype(dtype).itemsize
    raw = records[:, RECORD_HEAD_BYTES:RECORD_HEAD_BYTES + 3 * layout.triplets * size].copy()
    coefficients = raw.view("<f4" if dtype == "float32" else "<f2").astype(np.float32).reshape(count, -1, 3)
    start = layout.light_offset
    block = records[:, start:start + 4 * LIGHT_FLOATS * lights].copy().view("<f4")
    return Records(layout, head[:, :3].copy(), head[:, 3].copy(), coefficients,
                   block.astype(np.float32).reshape(count, lights, LIGHT_FLOATS))


__all__ = [
    "MAGIC", "VERSION", "HEADER_BYTES", "LIGHTS_HEADER_BYTES", "SCALAR_TYPES", "FLAG_ATTENUATION", "FLAG_TAIL",
    "FLAG_LIGHTS", "BufferLayout", "Records", "probe_coefficients", "light_rows", "layout_of", "pack_records",
    "unpack_records",
]
