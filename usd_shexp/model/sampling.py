"""Sampling kernels shared by the capture, the fit, the reference and the split-sum baseline.

* :func:`hammersley`: the 2-D Hammersley point set ``(x_i, radical_inverse_2(i))``
  with ``x_i = i / n`` (or ``(i + 1/2) / n``, centred);
* :func:`tangent_frames`: an orthonormal tangent frame ``(t1, t2)`` about each
  unit normal, so that ``(t1, t2, n)`` is right-handed
  (``t1 = normalize(n x h)``, ``t2 = n x t1``, helper ``h = x`` unless ``n``
  is within ``acos(0.9)`` of the x axis, then ``h = y``).

Pure numpy, no state.
"""

from __future__ import annotations

import numpy as np


def radical_inverse_2(i: np.ndarray) -> np.ndarray:
    """Van der Corput radical inverse in base 2 of the integers ``i`` (< 2^32): their 32 bits mirrored, in [0, 1)."""
    bits = np.asarray(i, dtype=np.uint64) & np.uint64(0xFFFFFFFF)
    bits = ((bits << np.uint64(16)) | (bits >> np.uint64(16))) & np.uint64(0xFFFFFFFF)
    bits = ((bits & np.uint64(0x55555555)) << np.uint64(1)) | ((bits & np.uint64(0xAAAAAAAA)) >> np.uint64(1))
    bits = ((bits & np.uint64(0x33333333)) << np.uint64(2)) | ((bits & np.uint64(0xCCCCCCCC)) >> np.uint64(2))
    bits = ((bits & np.uint64(0x0F0F0F0F)) << np.uint64(4)) | ((bits & np.uint64(0xF0F0F0F0)) >> np.uint64(4))
    bits = ((bits & np.uint64(0x00FF00FF)) << np.uint64(8)) | ((bits & np.uint64(0xFF00FF00)) >> np.uint64(8))
    return bits.astype(np.float64) / 2.0**32


def hammersley(n: int, centred: bool = False) -> np.ndarray:
    """``(n, 2)`` Hammersley points in [0, 1)^2: ``(i / n, radical_inverse_2(i))``, ``i = 0 .. n-1``.

    ``centred``: the first coordinate is ``(i + 1/2) / n`` (midpoints of ``n``
    equal strata: no point on the boundary).
    """
    i = np.arange(n, dtype=np.uint64)
    first = (np.arange(n) + 0.5) / n if centred else i / n
    return np.stack([first, radical_inverse_2(i)], axis=-1)


def tangent_frames(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal ``(t1, t2)`` ``(N, 3)`` about unit normals ``n`` ``(N, 3)``; ``(t1, t2, n)`` is right-handed."""
    n = np.asarray(n, dtype=np.float64)
    helper = np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=-1, keepdims=True)
    return t1, np.cross(n, t1)


__all__ = ["radical_inverse_2", "hammersley", "tangent_frames"]
