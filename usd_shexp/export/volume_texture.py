"""A probe volume's coefficients and light powers as one 3D texture (docs/engine.md, "Volume textures").

The buffer path blends a volume's 8 corner records in the shader: per pixel
8 records' coefficients are read and summed, so its cost grows with the
blend.  Here the sampler does that blend.  For a volume of ``dims = (nx, ny,
nz)`` grid cells, :func:`volume_texels` lays out an RGBA texture of size
``(nx, ny, L (S + 3 K))`` with ``L = nz + 2`` layers a slice (the grid's
layers between copies of its first and last), texel ``(i, j, k + 1 + L s)``
holding, for
the probe at cell ``(i, j, k)``:

* *coefficient slices* ``s < S``: values ``4 s .. 4 s + 3`` of the record's
  coefficient block flattened triplet by triplet (``c_0.rgb, c_1.rgb, ...``,
  the buffer's order: P, Q, the tail, the alpha terms), followed by the
  *presence* 1, zero-padded: ``S = ceil((3 T + 1) / 4)`` for ``T`` triplets;
* *light slots* ``S + m`` (layout version 3 only), ``m < K``: RGB the probe's
  power of its light source in slot ``m`` (0 when it has none there), A 0;
* *slot lights* ``S + K + 2 m`` and ``S + K + 2 m + 1``, read unfiltered
  at a blend cell's lower corner ``(i, j, k)`` (the cell of corners ``(i,
  j, k) + {0, 1}^3``): the source in slot ``m`` of that cell as the light
  table holds it, ``[d_x, d_y, d_z, angle]`` (unit direction, angular
  diameter in degrees), split as ``hi + lo``: ``hi`` the values rounded to
  float16, ``lo`` the rest, so that a float16 texture keeps the
  direction and angle to about 2e-7 relative (float16 alone moves the direction by up to 5e-4,
  which at a grazing view with the light on the horizon changes a disc's
  term by a percent); all 0 for an unused slot.

Slots are the colours of a greedy colouring of the volume's sources in which
two sources seen within one blend cell (by any of its 8 corners) differ, so
in every cell a slot holds at most one source and its 8 corner texels are
that source's powers (or 0): ``K`` is about the most sources any cell sees,
not the volume's count, and so is a pixel's light work.  A pixel reads its
cell's sources from the texture itself (no light-table lookup: on llvmpipe
that dependent buffer load was a third of the default's texture path); in
an RGBA16F texture they are float16, their directions unit to about 5e-4,
as version 2's float16 light rows.

An empty cell (no baked probe) is all zero, presence included, so one
trilinear fetch at the point's cell coordinates ``g`` returns
``sum_c w_c a_c x_c`` over the 8 corners (``w_c`` the trilinear weights,
``a_c`` the presence), and dividing by the fetched presence
``sum_c w_c a_c`` gives exactly the buffer path's renormalised blend of the
present corners (``shexp_blend_add_volume``): the log-space blend of the
coefficients and the linear blend of each source's power.  The texture
coordinate of slice ``s`` is ``((g_x + 1/2) / nx, (g_y + 1/2) / ny,
(g_z + 3/2 + L s) / (L (S + 3 K)))``, ``g`` clamped to ``[0, dims - 1]``: the
filter never mixes two slices, even where the coordinate's float32 rounding
(about 1e-5 of a texel on llvmpipe) or a GPU's fixed-point texel position
passes the first or last layer of the grid (it reaches the copy, the same
values).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usd_shexp.export.light_table import LightTable

#: GL guarantees 3D textures of 256 texels an edge; llvmpipe and desktop GPUs give 2048 (the export refuses more).
MAX_DEPTH = 2048


@dataclass(frozen=True)
class VolumeTexels:
    """One volume's texture: ``texels (L (S + 3 K), ny, nx, 4)`` float32, ``L = nz + 2`` (GL upload order: x fastest),
    ``slices`` S coefficient slices, ``slots`` K light slots, ``sources`` the light-table indices the volume's
    probes see (ascending)."""

    texels: np.ndarray
    slices: int
    slots: int = 0
    sources: tuple[int, ...] = ()

    @property
    def size(self) -> tuple[int, int, int]:
        """``(width, height, depth)`` of the texture."""
        depth, height, width, _ = self.texels.shape
        return width, height, depth


def coefficient_slices(triplets: int) -> int:
    """``S = ceil((3 T + 1) / 4)``: RGBA slices of ``T`` coefficient triplets and the presence."""
    return -(-(3 * triplets + 1) // 4)


def blend_cells(dims) -> list[tuple[tuple[int, int, int], list[tuple[int, int, int]]]]:
    """``[(lower corner, its corners)]`` of every blend cell: lower corners ``[0, max(d - 2, 0)]`` an axis (as
    ``shexp_blend_add_volume`` picks them), corners ``lower + {0, 1}^3`` clamped to the grid."""
    top = [max(int(d) - 2, 0) for d in dims]
    out = []
    for lo in np.ndindex(*(t + 1 for t in top)):
        corners = {tuple(min(lo[a] + h[a], int(dims[a]) - 1) for a in range(3)) for h in np.ndindex(2, 2, 2)}
        out.append((tuple(int(c) for c in lo), sorted(corners)))
    return out


def light_slots(dims, cells: np.ndarray, index: np.ndarray) -> tuple[dict[int, int], list]:
    """``({source: slot}, [(lower corner, {slot: source})])``: the greedy colouring of the module docstring
    (sources by most conflicts first, then index; each the least slot no conflicting source holds).
    ``cells (nx, ny, nz)`` records or -1; ``index (K, L)`` each record's sources, -1 padding."""
    seen = []
    for lo, corners in blend_cells(dims):
        recs = [cells[c] for c in corners if cells[c] >= 0]
        seen.append((lo, sorted({int(s) for r in recs for s in index[r] if s >= 0})))
    conflicts: dict[int, set[int]] = {}
    for _, group in seen:
        for s in group:
            conflicts.setdefault(s, set()).update(x for x in group if x != s)
    slot: dict[int, int] = {}
    for s in sorted(conflicts, key=lambda x: (-len(conflicts[x]), x)):
        taken = {slot[x] for x in conflicts[s] if x in slot}
        slot[s] = next(k for k in range(len(taken) + 1) if k not in taken)
    return slot, [(lo, {slot[s]: s for s in group}) for lo, group in seen]


def volume_texels(dims, cells, coefficients: np.ndarray, lights: LightTable | None = None) -> VolumeTexels:
    """The texture of one volume (module docstring).

    ``dims (nx, ny, nz)``; ``cells``: record of each cell, x slowest (``(i ny + j) nz + k``), -1 empty;
    ``coefficients (K, T, 3)`` every record's block (:func:`usd_shexp.export.probe_buffer.probe_coefficients`);
    ``lights``: version 3's light table of the buffer (each record's sources and powers), or None.
    ``ValueError`` when the texture would be deeper than :data:`MAX_DEPTH`.
    """
    nx, ny, nz = (int(d) for d in dims)
    cells = np.asarray(cells, np.int64).reshape(nx, ny, nz)
    count, triplets = coefficients.shape[:2]
    slices = coefficient_slices(triplets)
    used = cells[cells >= 0]
    slot, per_cell, sources = {}, [], ()
    if lights is not None and used.size:
        slot, per_cell = light_slots((nx, ny, nz), cells, lights.index)
        sources = tuple(sorted(slot))
    slots = max(slot.values(), default=-1) + 1
    layers = nz + 2
    depth = layers * (slices + 3 * slots)
    if depth > MAX_DEPTH:
        raise ValueError(f"volume texture: depth {layers} layers x {slices + 3 * slots} slices = {depth} exceeds "
                         f"{MAX_DEPTH} texels")
    values = np.zeros((count, 4 * slices), np.float32)  # per record: the flattened block, presence, padding
    values[:, :3 * triplets] = coefficients.reshape(count, -1)
    values[:, 3 * triplets] = 1.0
    texels = np.zeros((slices + 3 * slots, layers, ny, nx, 4), np.float32)
    i, j, k = np.nonzero(cells >= 0)
    rec = cells[i, j, k]
    texels[:slices, k + 1, j, i] = values[rec].reshape(len(rec), slices, 4).transpose(1, 0, 2)
    for n, r in enumerate(rec):
        for s, p in zip(lights.index[r] if slots else (), lights.power[r] if slots else ()):
            if s >= 0:
                texels[slices + slot[int(s)], k[n] + 1, j[n], i[n], :3] = p
    for (a, b, c), held in per_cell:
        for m, s in held.items():
            hi = lights.sources[s].astype(np.float16).astype(np.float32)
            texels[slices + slots + 2 * m, c + 1, b, a] = hi
            texels[slices + slots + 2 * m + 1, c + 1, b, a] = lights.sources[s] - hi
    texels[:, 0], texels[:, -1] = texels[:, 1], texels[:, -2]  # the guard layers
    return VolumeTexels(texels.reshape(depth, ny, nx, 4), slices, slots, sources)


def sample(vt: VolumeTexels, dims, g: np.ndarray) -> np.ndarray:
    """The trilinear fetch of every slice at cell coordinates ``g (N, 3)`` (clamped into the grid), as a
    GL sampler with exact weights returns it: ``(N, S + 3 K, 4)`` float64 (the numpy reference of the shader;
    the slot lights are read unfiltered instead, :func:`slot_lights`)."""
    nx, ny, nz = (int(d) for d in dims)
    tex = vt.texels.reshape(-1, nz + 2, ny, nx, 4)[:, 1:-1].astype(np.float64)
    g = np.clip(np.asarray(g, np.float64), 0.0, np.array([nx, ny, nz], np.float64) - 1.0)
    lo = np.floor(g).astype(np.int64)
    hi = np.minimum(lo + 1, np.array([nx, ny, nz]) - 1)
    f = g - lo
    out = np.zeros((len(g), tex.shape[0], 4))
    for corner in range(8):
        pick = [(corner >> (2 - a)) & 1 for a in range(3)]
        c = [np.where(pick[a], hi[:, a], lo[:, a]) for a in range(3)]
        w = np.prod([np.where(pick[a], f[:, a], 1.0 - f[:, a]) for a in range(3)], axis=0)
        out += w[:, None, None] * tex[:, c[2], c[1], c[0]].transpose(1, 0, 2)
    return out


def slot_lights(vt: VolumeTexels, dims, g: np.ndarray) -> np.ndarray:
    """``(N, K, 4)`` float32: the source ``[d, angle]`` in each slot of the blend cell of ``g (N, 3)`` (all 0:
    unused), read from the slot-light slices at the cell's lower corner (``hi + lo``) as the shader does."""
    nx, ny, nz = (int(d) for d in dims)
    tex = vt.texels.reshape(-1, nz + 2, ny, nx, 4)[:, 1:-1]
    g = np.clip(np.asarray(g, np.float64), 0.0, np.array([nx, ny, nz], np.float64) - 1.0)
    lo = np.minimum(np.floor(g).astype(np.int64), np.maximum(np.array([nx, ny, nz]) - 2, 0))
    parts = tex[vt.slices + vt.slots:, lo[:, 2], lo[:, 1], lo[:, 0]].reshape(vt.slots, 2, len(g), 4)
    return (parts[:, 0] + parts[:, 1]).transpose(1, 0, 2)  # hi + lo


__all__ = ["MAX_DEPTH", "VolumeTexels", "coefficient_slices", "blend_cells", "light_slots", "volume_texels", "sample",
           "slot_lights"]
