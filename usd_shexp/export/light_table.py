"""Shared probe lights: one light table for a group of probes (layout version 3, docs/engine.md).

The same source (the sun, a bright window) is seen by many probes; drawn
per probe, a blend of B probes draws it B times.  :func:`share_lights`
clusters the lights of all records (of the stage; optionally per group)
into *sources* ``[d, angle]`` and gives each record, instead of its own
rows, the ascending list of the sources it sees with its RGB power of each.
The shader merges the blended records' lists (a k-way merge on the source
index), sums each source's powers with the blend weights and draws each
source once (``shexp_shared_lights_add``): lights per pixel = the distinct
sources of the blend.

Clustering, per group, greedy by power (the brightest light first): a
light joins the first source whose seed (its brightest light) is within
``max(DIRECTION_TOLERANCE_DEG, ANGLE_SHARE * diameter)`` degrees in
direction (the larger of the two diameters) and whose diameter is within
``ANGLE_TOLERANCE`` (relative, of the larger), unless that source already
holds a light of the same record; else it seeds a new source.  A source's
direction is the power-weighted mean of its lights' unit directions
(normalised) and its angle their power-weighted mean angle (power: the RGB
sum).  Each light keeps its own power; what moves is its direction and
angle, by at most the tolerances.

Because a light's contribution is linear in its power, the blend of the
shared lights, ``sum_j E_j(sum_k w_k P_kj)``, equals the per-probe blend
``sum_k w_k sum_j E_kj`` exactly whenever the probes' lights coincide in
direction and angle; the difference is the clustering's movement only.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: Two lights are one source when their directions are within this (degrees) or ANGLE_SHARE of the diameter ...
DIRECTION_TOLERANCE_DEG = 0.5
ANGLE_SHARE = 0.125
#: ... and their angular diameters within this share of the larger.
ANGLE_TOLERANCE = 0.1


@dataclass
class LightTable:
    """Shared lights of a buffer.

    ``sources (S, 4)`` float32 ``[d_x, d_y, d_z, angle]`` (unit direction,
    angular diameter in degrees); ``index (K, L)`` int: record k's sources
    in ascending order, -1 padding after them; ``power (K, L, 3)`` float32:
    record k's RGB power of source ``index[k, j]`` (zero on padding).  ``L``:
    the most sources any record sees.
    """

    sources: np.ndarray
    index: np.ndarray
    power: np.ndarray

    @property
    def slots(self) -> int:
        return int(self.index.shape[1])

    def rows(self) -> np.ndarray:
        """Per-record light rows ``(K, L, 7)`` in probe order ``[d, P, angle]`` (zero rows on padding)."""
        out = np.zeros(self.index.shape + (7,), np.float32)
        used = self.index >= 0
        src = self.sources[np.where(used, self.index, 0)]
        out[..., :3], out[..., 3:6], out[..., 6] = src[..., :3], self.power, src[..., 3]
        out[~used] = 0.0
        return out


def _close(a: np.ndarray, b: np.ndarray) -> bool:
    """Whether lights ``a`` and ``b`` (rows ``[d, P, angle]``) are one source (module docstring)."""
    big = max(float(a[6]), float(b[6]))
    if abs(float(a[6]) - float(b[6])) > ANGLE_TOLERANCE * big:
        return False
    cos = float(np.dot(a[:3], b[:3])) / max(float(np.linalg.norm(a[:3]) * np.linalg.norm(b[:3])), 1e-30)
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))) <= max(DIRECTION_TOLERANCE_DEG, ANGLE_SHARE * big)


def share_lights(lights: np.ndarray, groups=None) -> LightTable:
    """Cluster ``lights (K, L, 7)`` (probe-order rows, zero rows padding) into a :class:`LightTable` (module
    docstring); ``groups (K,)`` (any labels; default: one group, the whole buffer) keeps groups' sources apart.
    Deterministic: ties keep record order."""
    lights = np.asarray(lights, np.float64)
    count = len(lights)
    groups = [0] * count if groups is None else list(groups)
    sources: list[np.ndarray] = []
    members: dict[tuple[int, int], int] = {}  # (record, light row) -> source index
    for label in dict.fromkeys(groups):
        recs = [k for k in range(count) if groups[k] == label]
        rows = [(k, j) for k in recs for j in range(lights.shape[1]) if np.any(lights[k, j, :3] != 0)]
        rows.sort(key=lambda kj: -float(lights[kj][3:6].sum()))  # stable: record order among equals
        seeds: list[tuple[np.ndarray, set[int], list[tuple[int, int]]]] = []
        for k, j in rows:
            light = lights[k, j]
            home = next((s for s in seeds if k not in s[1] and _close(s[0], light)), None)
            if home is None:
                home = (light, set(), [])
                seeds.append(home)
            home[1].add(k)
            home[2].append((k, j))
        for _, _, kjs in seeds:
            w = np.array([max(float(lights[kj][3:6].sum()), 1e-30) for kj in kjs])
            d = np.array([lights[kj][:3] / np.linalg.norm(lights[kj][:3]) for kj in kjs])
            mean = (w[:, None] * d).sum(0)
            angle = float((w * np.array([lights[kj][6] for kj in kjs])).sum() / w.sum())
            members.update({kj: len(sources) for kj in kjs})  # a light alone keeps its row's values exactly
            sources.append(lights[kjs[0]][[0, 1, 2, 6]] if len(kjs) == 1 else np.r_[mean / np.linalg.norm(mean), angle])
    seen = [sorted((s, j) for (k2, j), s in members.items() if k2 == k) for k in range(count)]
    slots = max((len(x) for x in seen), default=0)
    index, power = np.full((count, slots), -1, np.int64), np.zeros((count, slots, 3), np.float32)
    for k, pairs in enumerate(seen):
        for slot, (s, j) in enumerate(pairs):
            index[k, slot], power[k, slot] = s, lights[k, j, 3:6]
    return LightTable(np.asarray(sources, np.float32).reshape(-1, 4), index, power)


def encode_table(table: LightTable) -> tuple[np.ndarray, bytes]:
    """The records' light blocks ``(K, 16 L)`` bytes (L rows of u32 source index + 1, 0 on padding, and
    float32 RGB power) and the source table's bytes (S rows of 4 float32 ``[d_x, d_y, d_z, angle]``)."""
    count = len(table.index)
    rows = np.zeros((count, table.slots, 4), "<u4")
    rows[..., 0] = table.index + 1
    rows[..., 1:] = np.ascontiguousarray(table.power, "<f4").view("<u4")
    return rows.view(np.uint8).reshape(count, -1), np.ascontiguousarray(table.sources, "<f4").tobytes()


def decode_table(blocks: np.ndarray, sources: bytes) -> LightTable:
    """Inverse of :func:`encode_table`; ``ValueError`` when a record names a source outside the table or its
    sources are not ascending."""
    rows = np.ascontiguousarray(blocks).reshape(len(blocks), -1, 16).copy().view("<u4")
    table = np.frombuffer(sources, "<f4").reshape(-1, 4).copy()
    index = rows[..., 0].astype(np.int64) - 1
    valid = np.sort(np.where(index >= 0, index, np.iinfo(np.int64).max), axis=1)
    if np.any(index >= len(table)) or np.any(np.where(index >= 0, index, np.iinfo(np.int64).max) != valid) or (
            index.shape[1] > 1 and np.any((np.diff(index, axis=1) == 0) & (index[:, 1:] >= 0))):
        raise ValueError("probe buffer: a record's shared lights are outside the light table or not ascending")
    return LightTable(table, index, rows[..., 1:].copy().view("<f4"))


__all__ = ["DIRECTION_TOLERANCE_DEG", "ANGLE_SHARE", "ANGLE_TOLERANCE", "LightTable", "share_lights", "encode_table",
           "decode_table"]
