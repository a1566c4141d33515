"""The engine probe buffer ``probes.shexp``: layout version 1 (docs/engine.md).

Little-endian throughout.  A 64-byte header, then one fixed-size record per
probe at ``offset + k * stride``::

    bytes   field
    0-7     magic b"SHEXPRB\\0"
    8-11    u32 version (1)
    12-15   u32 probe count
    16-19   u32 P degree Lp
    20-23   u32 Q degree Lq
    24-27   u32 scalar type: 1 = float32, 2 = float16
    28-31   u32 record stride in bytes (a multiple of 16)
    32-35   u32 byte offset of the first record (64)
    36-39   f32 alpha min          40-43  f32 alpha max   (the fitted range)
    44-47   u32 flags
    48-59   f32 c_p, c_q, c_t      (flag bit 0, FLAG_ATTENUATION; else zero)
    60-63   u32 tail degree Lt     (flag bit 1, FLAG_TAIL; else zero)

    record: f32 x, y, z (world position, stage units), f32 influence radius,
            then RGB triplets in the scalar type: P ((Lp+1)^2 of them, SH
            index order l*l + l + m), Q ((Lq+1)^2 - 1, without its constant
            term), and with FLAG_TAIL the tail block t ((Lt+1)^2); zero
            padding to the stride.

Flag bit 0 (``FLAG_ATTENUATION``): bytes 48-59 hold the band-attenuation
constants of ``g_l(alpha; c) = exp(-l (l+1) c alpha)``; a reader seeing it
clear uses ``c = 0.5`` for all three (the talk's model).  This writer always
sets it.  Flag bit 1 (``FLAG_TAIL``): the records carry the tail block and
bytes 60-63 its degree; clear means ``T = 1``.  Further model terms would
follow the tail under a new flag bit; anything that breaks a version-1 reader
bumps the version.

The coefficients are a probe's float32 values, written as they are (float32)
or rounded to nearest (float16, numpy's ``astype``).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

MAGIC = b"SHEXPRB\x00"
VERSION = 1
HEADER_BYTES = 64
RECORD_HEAD_BYTES = 16  # f32 x, y, z, radius
SCALAR_TYPES = {"float32": 1, "float16": 2}
FLAG_ATTENUATION = 1 << 0
FLAG_TAIL = 1 << 1
_HEADER = struct.Struct("<8s7I2fI3fI")
assert _HEADER.size == HEADER_BYTES


@dataclass(frozen=True)
class BufferLayout:
    """What the header says: degrees, scalar type, model constants, record size.

    ``t_degree``: -1 when the probes carry no tail block.
    """

    p_degree: int
    q_degree: int
    t_degree: int
    alpha_range: tuple[float, float]
    attenuation: tuple[float, float, float]
    dtype: str = "float16"

    def __post_init__(self):
        if self.dtype not in SCALAR_TYPES:
            raise ValueError(f"scalar type must be one of {sorted(SCALAR_TYPES)}, got {self.dtype!r}")

    @property
    def triplets(self) -> int:
        """RGB coefficients per record: P + Q (without DC) + T."""
        tail = (self.t_degree + 1) ** 2 if self.t_degree >= 0 else 0
        return (self.p_degree + 1) ** 2 + (self.q_degree + 1) ** 2 - 1 + tail

    @property
    def stride(self) -> int:
        """Record size in bytes: 16 + 3 * triplets * scalar size, rounded up to 16."""
        raw = RECORD_HEAD_BYTES + 3 * self.triplets * np.dtype(self.dtype).itemsize
        return -(-raw // 16) * 16

    @property
    def flags(self) -> int:
        return FLAG_ATTENUATION | (FLAG_TAIL if self.t_degree >= 0 else 0)

    def header(self, count: int) -> bytes:
        """The 64 header bytes for ``count`` records."""
        return _HEADER.pack(
            MAGIC, VERSION, count, self.p_degree, self.q_degree, SCALAR_TYPES[self.dtype], self.stride,
            HEADER_BYTES, *self.alpha_range, self.flags, *self.attenuation, max(self.t_degree, 0),
        )


def probe_coefficients(probe) -> np.ndarray:
    """A `ShExpProbe`'s coefficient block ``(triplets, 3)`` float32: P, Q, then the tail."""
    t = getattr(probe, "t", None)
    blocks = [probe.p, probe.q] + ([t] if getattr(probe, "t_degree", -1) >= 0 else [])
    return np.concatenate([np.asarray(b, dtype=np.float32).reshape(-1, 3) for b in blocks])


def layout_of(probe, dtype: str = "float16") -> BufferLayout:
    """The layout a buffer of probes like ``probe`` uses (old models: c = 0.5, no tail)."""
    return BufferLayout(
        p_degree=int(probe.p_degree),
        q_degree=int(probe.q_degree),
        t_degree=int(getattr(probe, "t_degree", -1)),
        alpha_range=tuple(float(a) for a in probe.alpha_range),
        attenuation=tuple(float(c) for c in getattr(probe, "attenuation", (0.5, 0.5, 0.5))),
        dtype=dtype,
    )


def pack_records(layout: BufferLayout, positions: np.ndarray, radii: np.ndarray, coefficients: np.ndarray) -> bytes:
    """The whole buffer: header and records.

    ``positions``: ``(K, 3)`` world positions; ``radii``: ``(K,)`` influence
    radii (stage units); ``coefficients``: ``(K, triplets, 3)`` float32.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    count = positions.shape[0]
    coefficients = np.asarray(coefficients, dtype=np.float32).reshape(count, -1, 3)
    if coefficients.shape[1] != layout.triplets:
        raise ValueError(f"records need {layout.triplets} RGB coefficients each, got {coefficients.shape[1]}")
    head = np.zeros((count, 4), dtype="<f4")
    head[:, :3] = positions
    head[:, 3] = np.asarray(radii, dtype=np.float64).reshape(count)
    body = coefficients.reshape(count, -1).astype("<f4" if layout.dtype == "float32" else "<f2")
    bad = np.flatnonzero(~np.isfinite(body).all(axis=1))
    if bad.size:
        raise ValueError(f"record {int(bad[0])}: a coefficient is not finite as {layout.dtype} (|c| > 65504 overflows float16)")
    records = np.zeros((count, layout.stride), dtype=np.uint8)
    records[:, :RECORD_HEAD_BYTES] = head.view(np.uint8).reshape(count, RECORD_HEAD_BYTES)
    records[:, RECORD_HEAD_BYTES:RECORD_HEAD_BYTES + body.shape[1] * body.itemsize] = body.view(np.uint8).reshape(count, -1)
    return layout.header(count) + records.tobytes()


__all__ = [
    "MAGIC", "VERSION", "HEADER_BYTES", "SCALAR_TYPES", "FLAG_ATTENUATION", "FLAG_TAIL",
    "BufferLayout", "probe_coefficients", "layout_of", "pack_records",
]
