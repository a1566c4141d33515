"""The engine probe buffer ``probes.shexp``: layout versions 1, 2 and 3 (docs/engine.md).

Version 3 (``FLAG_SHARED_LIGHTS``; a 112-byte header whose bytes 96-103 are
the u32 byte offset and count S of the light table after the records) is
version 2 with the light rows replaced by rows of 4 words ``[u32 source
index + 1 (0: padding), f32 P_r, P_g, P_b]``, ascending, and the table's S
rows of 4 float32 ``[d_x, d_y, d_z, angle]`` (:mod:`usd_shexp.export.light_table`).

Little-endian throughout.  A header of 64 bytes (version 1) or 96 bytes
(version 2), then one fixed-size record per probe at ``offset + k * stride``::

    bytes   field
    0-7     magic b"SHEXPRB\\0"
    8-11    u32 version (1 or 2)
    12-15   u32 probe count
    16-19   u32 P degree Lp
    20-23   u32 Q degree Lq
    24-27   u32 scalar type: 1 = float32, 2 = float16
    28-31   u32 record stride in bytes (a multiple of 16)
    32-35   u32 byte offset of the first record (64 for version 1, 96 for version 2)
    36-39   f32 alpha min          40-43  f32 alpha max   (the fitted range)
    44-47   u32 flags
    48-59   f32 c_p, c_q, c_t      (flag bit 0, FLAG_ATTENUATION; else zero)
    60-63   u32 tail degree Lt     (flag bit 1, FLAG_TAIL; else zero)
  version 2 only:
    64-67   u32 lights per record L            (0 when FLAG_LIGHTS is clear)
    68-71   u32 light block offset in a record (0 when FLAG_LIGHTS is clear)
    72-75   u32 P alpha order-1 degree L1 + 1  (0: none)
    76-79   u32 P alpha order-2 degree L2 + 1  (0: none)
    80-83   u32 Q alpha degree L'              (0: none)
    84-91   f16 kappa, e, beta, f of P's lobe  (flag bit 4, FLAG_P_LOBE; else zero)
    92-95   zero

    record: f32 x, y, z (world position, stage units), f32 influence radius,
            then RGB triplets in the scalar type: P ((Lp+1)^2 of them, SH
            index order l*l + l + m), Q ((Lq+1)^2 - 1, without its constant
            term), with FLAG_TAIL the tail block t ((Lt+1)^2), with
            FLAG_ALPHA_TERMS P's alpha terms of order 1 ((L1+1)^2) and of
            order 2 ((L2+1)^2) and Q's ((L'+1)^2 - 1, from SH index 1), each
            only when its degree is given; with FLAG_LIGHTS, at the light
            block offset (16 + the coefficient bytes rounded up to a multiple
            of 4), L light rows: float32 buffers 7 float32 ``[d_x, d_y, d_z,
            angle, P_r, P_g, P_b]`` (28 bytes), float16 buffers 4 float16
            ``[d_x, d_y, d_z, angle]`` then 3 float32 ``[P_r, P_g, P_b]`` (20
            bytes): unit direction toward the light, angular diameter in
            degrees (0: a point light), power (float32 whatever the scalar
            type); a probe with fewer lights is padded with rows of zeros;
            zero padding to the stride.

Flag bit 0 (``FLAG_ATTENUATION``): bytes 48-59 hold the band-attenuation
constants of ``g_l(alpha; c) = exp(-l (l+1) c alpha)``; a reader seeing it
clear uses ``c = 0.5`` for all three (the talk's model).  This writer always
sets it.  Flag bit 1 (``FLAG_TAIL``): the records carry the tail block and
bytes 60-63 its degree; clear means ``T = 1``.  Flag bit 2 (``FLAG_LIGHTS``):
the records carry disc probe lights (:mod:`usd_shexp.model.probe_lights`).  Flag
bit 3 (``FLAG_ALPHA_TERMS``): the records carry alpha terms (at most two P
orders), bytes 72-83 their degrees.  Flag bit 4 (``FLAG_P_LOBE``): P and its
alpha terms are evaluated at P's lobe (:mod:`usd_shexp.model.p_lobe`), bytes 84-91
its float16 ``(kappa, e, beta, f)``; clear: ``d = r``, ``alpha_p = alpha``.
A buffer whose probes have no lights, no alpha terms and no P lobe is
version 1, the 64-byte-header layout byte for
byte; any other is version 2.

:func:`pack_probes` packs `ShExpProbe` s (which must share one layout: degrees,
alpha-term degrees, range, attenuation, P's lobe), :func:`pack_records` prepared
arrays.  :func:`unpack_records` reads both versions, and the version-1 buffers with
``FLAG_LIGHTS`` written before version 2 (an 80-byte header, bytes 64-71 as
in version 2, and light rows of 6 float32 ``[d_x, d_y, d_z, P_r, P_g,
P_b]``: point lights, angle 0).  The coefficients are a probe's float32
values, written as they are (float32) or rounded to nearest (float16,
numpy's ``astype``), as are the lights' directions and angles.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np

from usd_shexp.export.light_table import LightTable, decode_table, encode_table
from usd_shexp.model.p_lobe import NO_LOBE
from usd_shexp.model.probe import ShExpProbe, alpha_term_counts
from usd_shexp.model.probe_lights import LIGHT_FLOATS, as_rows

MAGIC = b"SHEXPRB\x00"
VERSION = 3  # the newest (shared lights); without them 2, and 1 without lights and alpha terms
VERSIONS = (1, 2, 3)
HEADER_BYTES = 64
LIGHTS_HEADER_BYTES = 80  # version 1 with FLAG_LIGHTS (read only)
V2_HEADER_BYTES = 96
V3_HEADER_BYTES = 112  # version 3: bytes 96-99 u32 source table offset, 100-103 u32 source count, 104-111 zero
RECORD_HEAD_BYTES = 16  # f32 x, y, z, radius
SCALAR_TYPES = {"float32": 1, "float16": 2}
FLAG_ATTENUATION = 1 << 0
FLAG_TAIL = 1 << 1
FLAG_LIGHTS = 1 << 2
FLAG_ALPHA_TERMS = 1 << 3
FLAG_P_LOBE = 1 << 4
FLAG_SHARED_LIGHTS = 1 << 5  # version 3: the records hold powers of a shared light table (light_table)
MAX_P_ALPHA_ORDERS = 2
_HEADER = struct.Struct("<8s7I2fI3fI")
_V2_HEADER = struct.Struct("<5I4e4x")
_V3_HEADER = struct.Struct("<2I8x")
assert _HEADER.size == HEADER_BYTES and _HEADER.size + _V2_HEADER.size == V2_HEADER_BYTES
#: bytes of one light row: version 1 (6 float32), version 2 by scalar type
_ROW_BYTES = {(1, "float32"): 24, (1, "float16"): 24, (2, "float32"): 28, (2, "float16"): 20, (3, "float32"): 16,
              (3, "float16"): 16}


@dataclass(frozen=True)
class BufferLayout:
    """What the header says: degrees, scalar type, model constants, lights, alpha terms, record size.

    ``t_degree``: -1 when the probes carry no tail block.  ``lights``: light
    rows per record (0: no light block, the flag clear).  ``p_alpha_degrees``
    ``(L1[, L2])`` and ``q_alpha_degree`` (-1: none) as on `ShExpProbe`.
    ``version``: 0 (the default) picks the writer's: 3 with ``shared_lights``
    (``lights``: source rows a record, the most any record sees), else 1
    without lights and alpha terms, else 2; 1 with lights is the older light
    layout (6-float rows).
    """

    p_degree: int
    q_degree: int
    t_degree: int
    alpha_range: tuple[float, float]
    attenuation: tuple[float, float, float]
    dtype: str = "float16"
    lights: int = 0
    p_alpha_degrees: tuple[int, ...] = ()
    q_alpha_degree: int = -1
    version: int = 0
    p_lobe: tuple[float, float, float, float] = NO_LOBE
    shared_lights: bool = False

    def __post_init__(self):
        if self.dtype not in SCALAR_TYPES:
            raise ValueError(f"scalar type must be one of {sorted(SCALAR_TYPES)}, got {self.dtype!r}")
        if self.lights < 0:
            raise ValueError(f"lights per record must be >= 0, got {self.lights}")
        degrees = tuple(int(d) for d in self.p_alpha_degrees)
        if len(degrees) > MAX_P_ALPHA_ORDERS or any(d < 0 for d in degrees):
            raise ValueError(f"a probe buffer holds at most {MAX_P_ALPHA_ORDERS} P alpha-term orders of degree >= 0, "
                             f"got degrees {degrees}")
        object.__setattr__(self, "p_alpha_degrees", degrees)
        object.__setattr__(self, "q_alpha_degree", int(self.q_alpha_degree) if self.q_alpha_degree >= 1 else -1)
        object.__setattr__(self, "p_lobe", tuple(float(c) for c in self.p_lobe))
        if self.version == 0:
            object.__setattr__(self, "version", 3 if self.shared_lights else
                               2 if self.lights or self.has_alpha_terms or self.has_lobe else 1)
        if self.version not in VERSIONS or (self.version == 1 and (self.has_alpha_terms or self.has_lobe)) or (
                (self.version == 3) != (self.shared_lights and self.lights > 0)):
            raise ValueError(f"probe buffer version {self.version} cannot hold this layout (versions {VERSIONS}; "
                             "alpha terms need version 2, and so does P's lobe; shared lights are version 3)")

    @property
    def has_alpha_terms(self) -> bool:
        return bool(self.p_alpha_degrees) or self.q_alpha_degree >= 1

    @property
    def has_lobe(self) -> bool:
        return self.p_lobe != NO_LOBE

    @property
    def triplets(self) -> int:
        """RGB coefficients per record: P + Q (without DC) + T + the alpha terms."""
        tail = (self.t_degree + 1) ** 2 if self.t_degree >= 0 else 0
        return (self.p_degree + 1) ** 2 + (self.q_degree + 1) ** 2 - 1 + tail + sum(
            alpha_term_counts(self.p_alpha_degrees, self.q_alpha_degree))

    @property
    def row_bytes(self) -> int:
        """Bytes of one light row: 28 (float32), 20 (float16), 24 in the version-1 light layout, 16 in version
        3 (u32 source index + 1, f32 RGB power)."""
        return _ROW_BYTES[(self.version, self.dtype)]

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
            raw = self.light_offset + self.row_bytes * self.lights
        return -(-raw // 16) * 16

    @property
    def header_bytes(self) -> int:
        """The first-record offset: 64 (version 1; 80 in its light layout), 96 (version 2) or 112 (version 3)."""
        if self.version >= 2:
            return V2_HEADER_BYTES if self.version == 2 else V3_HEADER_BYTES
        return LIGHTS_HEADER_BYTES if self.lights else HEADER_BYTES

    @property
    def flags(self) -> int:
        return (FLAG_ATTENUATION | (FLAG_TAIL if self.t_degree >= 0 else 0) | (FLAG_LIGHTS if self.lights else 0)
                | (FLAG_ALPHA_TERMS if self.has_alpha_terms else 0) | (FLAG_P_LOBE if self.has_lobe else 0)
                | (FLAG_SHARED_LIGHTS if self.version == 3 else 0))

    def header(self, count: int, sources: int = 0) -> bytes:
        """The header bytes (:attr:`header_bytes` of them) for ``count`` records (and ``sources`` shared
        lights in version 3, their table after the records)."""
        head = _HEADER.pack(
            MAGIC, self.version, count, self.p_degree, self.q_degree, SCALAR_TYPES[self.dtype], self.stride,
            self.header_bytes, *self.alpha_range, self.flags, *self.attenuation, max(self.t_degree, 0),
        )
        if self.version == 1:
            return head + (struct.pack("<2I8x", self.lights, self.light_offset) if self.lights else b"")
        orders = [d + 1 for d in self.p_alpha_degrees] + [0] * (MAX_P_ALPHA_ORDERS - len(self.p_alpha_degrees))
        head += _V2_HEADER.pack(self.lights, self.light_offset if self.lights else 0, *orders,
                                max(self.q_alpha_degree, 0), *(self.p_lobe if self.has_lobe else (0.0,) * 4))
        return head + (_V3_HEADER.pack(self.header_bytes + count * self.stride, sources) if self.version == 3 else b"")


def probe_coefficients(probe) -> np.ndarray:
    """A `ShExpProbe`'s coefficient block ``(triplets, 3)`` float32: P, Q, the tail, then the alpha terms."""
    t = getattr(probe, "t", None)
    blocks = [probe.p, probe.q] + ([t] if getattr(probe, "t_degree", -1) >= 0 else [])
    blocks += [b for b in (getattr(probe, "p_alpha", None), getattr(probe, "q_alpha", None)) if b is not None]
    return np.concatenate([np.asarray(b, dtype=np.float32).reshape(-1, 3) for b in blocks])


def light_rows(probes) -> np.ndarray:
    """The probes' lights ``(K, L, 7)`` float32 (probe order ``[d, P, angle]``), ``L`` the most any probe has,
    zero rows padding."""
    blocks = [as_rows(p.lights) for p in probes]  # rows of 6: angle 0
    out = np.zeros((len(blocks), max((len(b) for b in blocks), default=0), LIGHT_FLOATS), dtype=np.float32)
    for k, block in enumerate(blocks):
        out[k, :len(block)] = block
    return out


def layout_of(probe, dtype: str = "float16", lights: int = 0, shared: bool = False) -> BufferLayout:
    """The layout a buffer of probes like ``probe`` uses (old models: c = 0.5, no tail, no alpha terms).

    ``lights``: light rows per record (the most any probe of the buffer has); ``shared``: version 3, the
    records holding ``lights`` rows of a shared light table.
    Raises ``ValueError`` for more than two P alpha-term orders.
    """
    return BufferLayout(
        p_degree=int(probe.p_degree),
        q_degree=int(probe.q_degree),
        t_degree=int(getattr(probe, "t_degree", -1)),
        alpha_range=tuple(float(a) for a in probe.alpha_range),
        attenuation=tuple(float(c) for c in getattr(probe, "attenuation", (0.5, 0.5, 0.5))),
        dtype=dtype,
        lights=int(lights),
        p_alpha_degrees=tuple(getattr(probe, "p_alpha_degrees", ())),
        q_alpha_degree=int(getattr(probe, "q_alpha_degree", -1)),
        p_lobe=tuple(getattr(probe, "p_lobe", NO_LOBE)),
        shared_lights=bool(shared and lights),
    )


def _encode_lights(layout: BufferLayout, lights: np.ndarray) -> np.ndarray:
    """``(K, L, 7)`` probe-order rows as the records' light block bytes ``(K, L * row_bytes)``."""
    count = len(lights)
    if layout.version == 1:
        if np.any(lights[..., 6] != 0):
            raise ValueError("version-1 light rows have no angle: disc lights need version 2")
        return np.ascontiguousarray(lights[..., :6], "<f4").view(np.uint8).reshape(count, -1)
    if layout.dtype == "float32":
        return np.ascontiguousarray(lights[..., [0, 1, 2, 6, 3, 4, 5]], "<f4").view(np.uint8).reshape(count, -1)
    head = np.ascontiguousarray(lights[..., [0, 1, 2, 6]], "<f2").view(np.uint8)
    power = np.ascontiguousarray(lights[..., 3:6], "<f4").view(np.uint8)
    return np.concatenate([head, power], axis=-1).reshape(count, -1)


def _decode_lights(layout: BufferLayout, block: np.ndarray) -> np.ndarray:
    """Inverse of :func:`_encode_lights`: ``(K, L * row_bytes)`` bytes -> ``(K, L, 7)`` float32 rows."""
    count, rows = len(block), block.reshape(len(block), layout.lights, layout.row_bytes)
    out = np.zeros((count, layout.lights, LIGHT_FLOATS), dtype=np.float32)
    if layout.version == 1:
        out[..., :6] = rows.copy().view("<f4")
    elif layout.dtype == "float32":
        out[..., [0, 1, 2, 6, 3, 4, 5]] = rows.copy().view("<f4")
    else:
        out[..., [0, 1, 2, 6]] = rows[..., :8].copy().view("<f2").astype(np.float32)
        out[..., 3:6] = rows[..., 8:].copy().view("<f4")
    return out


def pack_records(layout: BufferLayout, positions: np.ndarray, radii: np.ndarray, coefficients: np.ndarray,
                 lights: np.ndarray | None = None) -> bytes:
    """The whole buffer: header and records.

    ``positions``: ``(K, 3)`` world positions; ``radii``: ``(K,)`` influence
    radii (stage units); ``coefficients``: ``(K, triplets, 3)`` float32
    (:func:`probe_coefficients`); ``lights``: ``(K, layout.lights, 7)``
    float32 in probe order ``[d, P, angle]`` (:func:`light_rows`), or None
    when ``layout.lights`` is 0; version 3: a
    :class:`~usd_shexp.export.light_table.LightTable` with ``layout.lights`` slots.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    count = positions.shape[0]
    coefficients = np.asarray(coefficients, dtype=np.float32).reshape(count, -1, 3)
    if coefficients.shape[1] != layout.triplets:
        raise ValueError(f"records need {layout.triplets} RGB coefficients each, got {coefficients.shape[1]}")
    table = lights if isinstance(lights, LightTable) else None
    if (table is not None) != (layout.version == 3) or (table is not None and table.slots != layout.lights):
        raise ValueError("a version-3 layout takes a LightTable of as many slots as its lights, other versions rows")
    lights = np.zeros((count, 0, LIGHT_FLOATS)) if lights is None else table.rows() if table else np.asarray(lights)
    if lights.shape != (count, layout.lights, LIGHT_FLOATS):
        raise ValueError(f"records need lights of shape {(count, layout.lights, LIGHT_FLOATS)}, got {lights.shape}")
    head = np.zeros((count, 4), dtype="<f4")
    head[:, :3] = positions
    head[:, 3] = np.asarray(radii, dtype=np.float64).reshape(count)
    body = coefficients.reshape(count, -1).astype("<f4" if layout.dtype == "float32" else "<f2")
    bad = np.flatnonzero(~np.isfinite(body).all(axis=1))
    if bad.size:
        raise ValueError(f"record {int(bad[0])}: a coefficient is not finite as {layout.dtype} (|c| > 65504 overflows float16)")
    bad = np.flatnonzero(~np.isfinite(lights.astype("<f4")).reshape(count, -1).all(axis=1))
    if bad.size:
        raise ValueError(f"record {int(bad[0])}: a probe light is not finite as float32")
    records = np.zeros((count, layout.stride), dtype=np.uint8)
    records[:, :RECORD_HEAD_BYTES] = head.view(np.uint8).reshape(count, RECORD_HEAD_BYTES)
    records[:, RECORD_HEAD_BYTES:RECORD_HEAD_BYTES + body.shape[1] * body.itemsize] = body.view(np.uint8).reshape(count, -1)
    start = layout.light_offset
    if table is not None:
        block, sources = encode_table(table)
        records[:, start:start + block.shape[1]] = block
        return layout.header(count, len(table.sources)) + records.tobytes() + sources
    if layout.lights and count:
        records[:, start:start + layout.row_bytes * layout.lights] = _encode_lights(layout, lights)
    return layout.header(count) + records.tobytes()


def pack_probes(probes, positions: np.ndarray, radii: np.ndarray, dtype: str = "float16", names=None) -> bytes:
    """:func:`pack_records` of `ShExpProbe` s, which must share one layout (degrees, alpha terms, range,
    attenuation, P's lobe); ``ValueError`` naming the first probe that does not (``names[k]``, else its index)."""
    names = [f"probe {k}" for k in range(len(probes))] if names is None else list(names)
    lights = light_rows(probes)
    layout = layout_of(probes[0], dtype, lights.shape[1])
    for name, probe in zip(names[1:], probes[1:]):
        if layout_of(probe, dtype, lights.shape[1]) != layout:
            raise ValueError(f"{name} has a different probe model than {names[0]} (degrees, alpha-term degrees, "
                             f"alpha range, attenuation or P's lobe): {layout_of(probe, dtype)} vs "
                             f"{layout_of(probes[0], dtype)}")
    coefficients = np.stack([probe_coefficients(p) for p in probes])
    return pack_records(layout, positions, radii, coefficients, lights)


@dataclass
class Records:
    """A buffer read back: its layout and per-record arrays (:func:`unpack_records`).

    ``positions (K, 3)`` and ``radii (K,)`` float32; ``coefficients
    (K, triplets, 3)`` float32 (float16 values widened exactly; P, Q, t, the
    alpha terms); ``lights (K, L, 7)`` float32 in probe order ``[d, P,
    angle]``, rows of zeros where a probe has fewer (angle 0 in version 1;
    version 3: slot j as its shared source with the record's power, ``table``
    the shared lights).
    """

    layout: BufferLayout
    positions: np.ndarray
    radii: np.ndarray
    coefficients: np.ndarray
    lights: np.ndarray
    table: LightTable | None = None

    def probe(self, k: int) -> ShExpProbe:
        """Record ``k`` as a `ShExpProbe` (the buffer's values; padding light rows dropped)."""
        lay = self.layout
        pa, qa = alpha_term_counts(lay.p_alpha_degrees, lay.q_alpha_degree)
        sizes = [(lay.p_degree + 1) ** 2, (lay.q_degree + 1) ** 2 - 1, (lay.t_degree + 1) ** 2 if lay.t_degree >= 0 else 0,
                 pa, qa]
        p, q, t, p_alpha, q_alpha = np.split(self.coefficients[k], np.cumsum(sizes)[:-1])
        lights = self.lights[k][np.any(self.lights[k][:, :3] != 0, axis=1)]
        return ShExpProbe(p=p, q=q, p_degree=lay.p_degree, q_degree=lay.q_degree, alpha_range=lay.alpha_range,
                          attenuation=lay.attenuation, t=t, t_degree=lay.t_degree, lights=lights, p_alpha=p_alpha,
                          p_alpha_degrees=lay.p_alpha_degrees, q_alpha=q_alpha, q_alpha_degree=lay.q_alpha_degree,
                          p_lobe=lay.p_lobe)


def _read_layout(data: bytes) -> tuple[BufferLayout, int, int, int]:
    """``(layout, count, stride, offset)`` from a buffer's header; ``ValueError`` when it is not one."""
    if len(data) < HEADER_BYTES or data[:8] != MAGIC:
        raise ValueError("not a usd-shexp probe buffer (bad magic)")
    fields = _HEADER.unpack_from(data)
    version, count, lp, lq, scalar, stride, offset = fields[1:8]
    alpha_range, flags, attenuation, lt = fields[8:10], fields[10], fields[11:14], fields[14]
    if version not in VERSIONS or scalar not in SCALAR_TYPES.values():
        raise ValueError(f"unsupported probe buffer: version {version} (this reader knows {VERSIONS}), "
                         f"scalar type {scalar}")
    size = {2: V2_HEADER_BYTES, 3: V3_HEADER_BYTES}.get(version, LIGHTS_HEADER_BYTES if flags & FLAG_LIGHTS else HEADER_BYTES)
    if len(data) < size:
        raise ValueError(f"probe buffer truncated: {len(data)} bytes, its version-{version} header needs {size}")
    lights, light_offset, p_orders, q_alpha, p_lobe = 0, 0, (), -1, NO_LOBE
    if version >= 2:
        lights, light_offset, order1, order2, q_alpha, *lobe = _V2_HEADER.unpack_from(data, HEADER_BYTES)
        p_lobe = tuple(lobe) if flags & FLAG_P_LOBE else NO_LOBE
        p_orders = tuple(d - 1 for d in (order1, order2) if d)
        if (order2 and not order1) or bool(flags & FLAG_ALPHA_TERMS) != bool(p_orders or q_alpha):
            raise ValueError("probe buffer: the alpha-terms flag and the alpha-term degrees disagree")
    elif flags & FLAG_LIGHTS:
        lights, light_offset = struct.unpack_from("<2I", data, HEADER_BYTES)
    if bool(flags & FLAG_LIGHTS) != bool(lights) or flags & (FLAG_ALPHA_TERMS | FLAG_P_LOBE) and version == 1 or (
            bool(flags & FLAG_SHARED_LIGHTS) != (version == 3)):
        raise ValueError(f"probe buffer: flags {flags:#x} disagree with the version-{version} header")
    dtype = {code: name for name, code in SCALAR_TYPES.items()}[scalar]
    layout = BufferLayout(lp, lq, lt if flags & FLAG_TAIL else -1, alpha_range,
                          attenuation if flags & FLAG_ATTENUATION else (0.5, 0.5, 0.5), dtype, lights, p_orders,
                          q_alpha if q_alpha else -1, version, p_lobe, version == 3)
    if lights and light_offset != layout.light_offset:
        raise ValueError("probe buffer: the light block offset does not follow the coefficients")
    if stride < layout.stride or offset < size or len(data) < offset + count * stride:
        raise ValueError(f"probe buffer truncated or inconsistent: {len(data)} bytes, offset {offset}, stride {stride}, "
                         f"{count} records")
    return layout, count, stride, offset


def unpack_records(data: bytes) -> Records:
    """Read a ``probes.shexp`` buffer of version 1 (with or without the older light rows), 2 or 3;
    ``ValueError`` when it is not one or of an unknown version."""
    layout, count, stride, offset = _read_layout(data)
    records = np.frombuffer(data, np.uint8, count * stride, offset).reshape(count, stride)
    head = records[:, :RECORD_HEAD_BYTES].copy().view("<f4")
    size = np.dtype(layout.dtype).itemsize
    raw = records[:, RECORD_HEAD_BYTES:RECORD_HEAD_BYTES + 3 * layout.triplets * size].copy()
    coefficients = raw.view("<f4" if layout.dtype == "float32" else "<f2").astype(np.float32).reshape(count, -1, 3)
    start = layout.light_offset
    if layout.version == 3:
        table_offset, sources = _V3_HEADER.unpack_from(data, V2_HEADER_BYTES)
        if table_offset < offset + count * stride or len(data) < table_offset + 16 * sources:
            raise ValueError(f"probe buffer truncated: its light table ({sources} sources at byte {table_offset}) "
                             f"does not fit in {len(data)} bytes")
        table = decode_table(records[:, start:start + 16 * layout.lights], data[table_offset:table_offset + 16 * sources])
        return Records(layout, head[:, :3].copy(), head[:, 3].copy(), coefficients, table.rows(), table)
    lights = _decode_lights(layout, records[:, start:start + layout.row_bytes * layout.lights])
    return Records(layout, head[:, :3].copy(), head[:, 3].copy(), coefficients, lights)


__all__ = [
    "MAGIC", "VERSION", "VERSIONS", "HEADER_BYTES", "LIGHTS_HEADER_BYTES", "V2_HEADER_BYTES", "V3_HEADER_BYTES",
    "SCALAR_TYPES", "FLAG_ATTENUATION", "FLAG_TAIL", "FLAG_LIGHTS", "FLAG_ALPHA_TERMS", "FLAG_P_LOBE", "FLAG_SHARED_LIGHTS", "MAX_P_ALPHA_ORDERS", "BufferLayout", "Records",
    "probe_coefficients", "light_rows", "layout_of", "pack_records", "pack_probes", "unpack_records",
]
