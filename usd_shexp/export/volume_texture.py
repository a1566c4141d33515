"""A probe volume's coefficients and light powers as one 3D texture (docs/engine.md, "Volume textures").

The buffer path blends a volume's 8 corner records in the shader: per pixel
8 records' coefficients are read and summed, so its cost grows with the
blend.  Here the sampler does that blend.  For a volume of ``dims = (nx, ny,
nz)`` grid cells, :func:`volume_texels` lays out an RGBA texture of size
``(nx, ny, nz * (S + L))``, texel ``(i, j, k + nz * s)`` holding, for the
probe at cell ``(i, j, k)``:

* *coefficient slices* ``s < S``: values ``4 s .. 4 s + 3`` of the record's
  coefficient block flattened triplet by triplet (``c_0.rgb, c_1.rgb, ...``,
  the buffer's order: P, Q, the tail, the alpha terms), followed by the
  *presence* 1, zero-padded: ``S = ceil((3 T + 1) / 4)`` for ``T`` triplets;
* *light slices* ``S + j`` (layout version 3 only): RGB the probe's power of
  the volume's ``j``-th light source (0 when it does not see it), A the
  source's index in the buffer's light table + 1, the same at every texel.

An empty cell (no baked probe) is all zero, presence included, so one
trilinear fetch at the point's cell coordinates ``g`` returns
``sum_c w_c a_c x_c`` over the 8 corners (``w_c`` the trilinear weights,
``a_c`` the presence), and dividing by the fetched presence
``sum_c w_c a_c`` gives exactly the buffer path's renormalised blend of the
present corners (``shexp_blend_add_volume``): the log-space blend of the
coefficients and the linear blend of the light powers.  The texture
coordinate of slice ``s`` is ``((g_x + 1/2) / nx, (g_y + 1/2) / ny,
(g_z + 1/2 + nz s) / (nz (S + L)))``, ``g`` clamped to ``[0, dims - 1]``,
so the filter never mixes two slices.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

#: GL guarantees 3D textures of 256 texels an edge; llvmpipe and desktop GPUs give 2048 (the export refuses more).
MAX_DEPTH = 2048
#: A light slice's A holds the source index + 1 exactly as float16 up to this.
MAX_SOURCES = 2048


@dataclass(frozen=True)
class VolumeTexels:
    """One volume's texture: ``texels (nz * (S + L), ny, nx, 4)`` float32 (GL upload order: x fastest),
    ``slices`` S coefficient slices, ``sources (L,)`` the light-table index of each light slice."""

    texels: np.ndarray
    slices: int
    sources: tuple[int, ...]

    @property
    def size(self) -> tuple[int, int, int]:
        """``(width, height, depth)`` of the texture."""
        depth, height, width, _ = self.texels.shape
        return width, height, depth


def coefficient_slices(triplets: int) -> int:
    """``S = ceil((3 T + 1) / 4)``: RGBA slices of ``T`` coefficient triplets and the presence."""
    return -(-(3 * triplets + 1) // 4)


def volume_texels(dims, cells, coefficients: np.ndarray, index: np.ndarray | None = None,
                  power: np.ndarray | None = None) -> VolumeTexels:
    """The texture of one volume (module docstring).

    ``dims (nx, ny, nz)``; ``cells``: record of each cell, x slowest (``(i ny + j) nz + k``), -1 empty;
    ``coefficients (K, T, 3)`` every record's block (:func:`usd_shexp.export.probe_buffer.probe_coefficients`);
    ``index (K, L)`` / ``power (K, L, 3)``: version 3's sources of each record and their powers
    (:class:`usd_shexp.export.light_table.LightTable`), or None.  ``ValueError`` when the texture would be
    deeper than :data:`MAX_DEPTH` or the light table longer than :data:`MAX_SOURCES`.
    """
    nx, ny, nz = (int(d) for d in dims)
    cells = np.asarray(cells, np.int64).reshape(nx, ny, nz)
    count, triplets = coefficients.shape[:2]
    slices = coefficient_slices(triplets)
    used = cells[cells >= 0]
    sources: tuple[int, ...] = ()
    if index is not None and used.size:
        sources = tuple(int(s) for s in np.unique(index[used]) if s >= 0)
        if sources and sources[-1] + 1 > MAX_SOURCES:
            raise ValueError(f"volume texture: light source {sources[-1]} exceeds the {MAX_SOURCES} a float16 "
                             "slice can name")
    depth = nz * (slices + len(sources))
    if depth > MAX_DEPTH:
        raise ValueError(f"volume texture: depth {nz} cells x {slices + len(sources)} slices = {depth} exceeds "
                         f"{MAX_DEPTH} texels")
    values = np.zeros((count, 4 * slices), np.float32)  # per record: the flattened block, presence, padding
    values[:, :3 * triplets] = coefficients.reshape(count, -1)
    values[:, 3 * triplets] = 1.0
    texels = np.zeros((slices + len(sources), nz, ny, nx, 4), np.float32)
    i, j, k = np.nonzero(cells >= 0)
    rec = cells[i, j, k]
    texels[:slices, k, j, i] = values[rec].reshape(len(rec), slices, 4).transpose(1, 0, 2)
    for slot, s in enumerate(sources):
        hit = index[rec] == s  # (n, L): at most one slot a record
        texels[slices + slot, k, j, i, :3] = np.einsum("nl,nlc->nc", hit.astype(np.float32), power[rec])
        texels[slices + slot, ..., 3] = s + 1
    return VolumeTexels(texels.reshape(depth, ny, nx, 4), slices, sources)


def sample(vt: VolumeTexels, dims, g: np.ndarray) -> np.ndarray:
    """The trilinear fetch of every slice at cell coordinates ``g (N, 3)`` (clamped into the grid), as a
    GL sampler with exact weights returns it: ``(N, S + L, 4)`` float64 (the numpy reference of the shader)."""
    nx, ny, nz = (int(d) for d in dims)
    tex = vt.texels.reshape(-1, nz, ny, nx, 4).astype(np.float64)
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


__all__ = ["MAX_DEPTH", "MAX_SOURCES", "VolumeTexels", "coefficient_slices", "volume_texels", "sample"]
