"""Target quadrature tables without their zeros: the exact targets as a few dense products.

The fit's targets are ``E0 = W0 L`` and ``E1 = W1 L`` (``M x T`` weights,
:func:`usd_shexp.fitting.fit_samples.target_weights`, times the capture's texel radiance
``L``, ``T x C``).  A weight is exactly zero wherever the texel lies below the
sample's surface (``n.l <= 0``), which is about half of every row.  The
samples are grouped by the cube-face cell of their normal ``n`` (``cells x
cells`` cells a face); within a group only the texels that carry a non-zero
weight for some member are kept, so each group is one dense float32 product
``[W0_g; W1_g] L[texels_g]`` (``2 M_g x T_g`` times ``T_g x C``).  Dropping
exact zeros changes only the order of the float32 sums, not what they sum;
the tables hold about two thirds of the dense ones (face-4 cells: normals
within about 20 degrees, so the union of their upper hemispheres is about
(1 + sin 20 deg) / 2 of the sphere).
"""

from __future__ import annotations

import numpy as np

from usd_shexp.envmap.cubemap import direction_to_face
from usd_shexp.fitting.fit_samples import target_weights

#: Cells per cube-face edge of the sample grouping (6 x 4 x 4 = 96 groups).
GROUP_CELLS = 4


def _group_rows(n: np.ndarray, cells: int) -> list[np.ndarray]:
    """The sample rows of each non-empty cube-face cell of the normals ``n (M, 3)`` (``cells x cells`` a face)."""
    face, s, t = direction_to_face(n)
    cs = np.minimum(((s + 1.0) * 0.5 * cells).astype(np.int64), cells - 1)
    ct = np.minimum(((t + 1.0) * 0.5 * cells).astype(np.int64), cells - 1)
    group = (face * cells + ct) * cells + cs
    return [np.flatnonzero(group == g) for g in np.unique(group)]


def _group(rows: np.ndarray, w0: np.ndarray, w1: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(rows, texel columns, stacked [W0_g; W1_g])`` of a group from its rows' dense weights."""
    cols = np.flatnonzero(np.any(w0 != 0.0, axis=0) | np.any(w1 != 0.0, axis=0))
    return rows, cols, np.ascontiguousarray(np.concatenate([w0[:, cols], w1[:, cols]]))


class TargetTables:
    """Grouped, zero-free ``W0, W1`` for samples with normals ``n (M, 3)``.

    ``w0, w1``: the dense ``(M, T)`` float32 weights (not kept).
    """

    def __init__(self, n: np.ndarray, w0: np.ndarray, w1: np.ndarray, cells: int = GROUP_CELLS):
        self.samples, self.texels = w0.shape
        self.groups = [_group(rows, w0[rows], w1[rows]) for rows in _group_rows(n, cells)]

    @classmethod
    def from_samples(cls, n, v, alpha, face_size: int, cells: int = GROUP_CELLS) -> "TargetTables":
        """The tables of the samples ``(n, v, alpha)`` on a face-``face_size`` grid, without the dense
        ``(M, T)`` weights: each group's rows are computed on their own
        (:func:`usd_shexp.fitting.fit_samples.target_weights`), so the build holds one group's rows at a time."""
        tables = cls.__new__(cls)
        tables.samples, tables.texels = n.shape[0], 6 * face_size * face_size
        tables.groups = [_group(rows, *target_weights(n[rows], v[rows], alpha[rows], face_size))
                         for rows in _group_rows(n, cells)]
        return tables

    @property
    def nbytes(self) -> int:
        """Bytes of the grouped tables."""
        return sum(t.nbytes for _, _, t in self.groups)

    def products(self, radiance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(W0 L, W1 L)``, ``(M, C)`` float32 each, for texel radiance ``L`` ``(T, C)``."""
        radiance = np.asarray(radiance, dtype=np.float32)
        e0 = np.empty((self.samples, radiance.shape[1]), dtype=np.float32)
        e1 = np.empty_like(e0)
        for rows, cols, table in self.groups:
            out = table @ radiance[cols]
            e0[rows] = out[: rows.size]
            e1[rows] = out[rows.size :]
        return e0, e1
