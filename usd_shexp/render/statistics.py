"""A frame's error statistics over the sampled pixels (pxr-free).

Relative MSE of a shader against the reference over a set of pixels:
``sum_pixels sum_rgb (x - ref)^2 / sum_pixels sum_rgb ref^2``.  Reported for
SHE and split-sum over all sampled pixels, by material (the material prim
path) and by distance to the nearest probe record (authored or volume
probe, at the position it was captured at):

* **at a probe**: ``d <= AT_PROBE h``, ``h`` the distance from that probe to
  its nearest other probe (a lone probe: its influence radius);
* **between probes**: the rest;

and in finer bins of ``d / h`` (edges :data:`DISTANCE_BINS`).

``she_closer``: the share of sampled pixels where SHE's squared error
(summed over RGB) is below split-sum's.  Ratios are SHE / split-sum.
"""

from __future__ import annotations

import numpy as np

#: "At a probe": within this fraction of the probe's distance to its nearest neighbour.
AT_PROBE = 0.25
#: Edges of the finer distance bins, in units of that distance (``by_distance["bins"]``).
DISTANCE_BINS = (0.25, 0.5, 1.0)


def probe_spacing(positions: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """``(K,)``: each probe's distance to its nearest other probe (a lone probe: its radius)."""
    if len(positions) < 2:
        return np.asarray(radii, np.float64).copy()
    d = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return d.min(axis=1)


def nearest_probe(points: np.ndarray, positions: np.ndarray, radii: np.ndarray):
    """``(record (N,), distance (N,), relative (N,))`` for ``points`` ``(N, 3)``: the nearest record, the distance
    to it and that distance over the record's :func:`probe_spacing` ``h`` (module doc)."""
    spacing = probe_spacing(positions, radii)
    record, distance = np.empty(len(points), np.int64), np.empty(len(points))
    for lo in range(0, len(points), 4096):
        d = np.linalg.norm(points[lo:lo + 4096, None] - positions[None], axis=-1)
        record[lo:lo + 4096] = d.argmin(axis=1)
        distance[lo:lo + 4096] = d.min(axis=1)
    return record, distance, distance / spacing[record]


def relative_mse(x: np.ndarray, ref: np.ndarray) -> float | None:
    """``sum (x - ref)^2 / sum ref^2`` over ``(N, 3)`` arrays; None for no pixels or a black reference."""
    den = float(np.sum(ref * ref))
    return float(np.sum((x - ref) ** 2)) / den if len(ref) and den > 0 else None


def _group(she, ss, ref) -> dict:
    a, b = relative_mse(she, ref), relative_mse(ss, ref)
    closer = np.sum((she - ref) ** 2, axis=1) < np.sum((ss - ref) ** 2, axis=1)
    return {"pixels": int(len(ref)), "she": a, "splitsum": b, "ratio": a / b if a is not None and b else None,
            "she_closer": float(closer.mean()) if len(ref) else None}


def frame_statistics(she, ss, ref, material_names: list[str], relative: np.ndarray) -> dict:
    """The statistics (module doc) of SHE ``she`` and split-sum ``ss`` against ``ref``, all ``(N, 3)``;
    ``material_names`` ``(N,)``: each pixel's material; ``relative`` ``(N,)``: distance to the nearest probe
    over its spacing (:func:`nearest_probe`)."""
    names = np.asarray(material_names, dtype=object)
    at_probe = relative <= AT_PROBE
    edges = (0.0, *DISTANCE_BINS, np.inf)
    out = _group(she, ss, ref)
    out["by_material"] = {str(m): _group(she[names == m], ss[names == m], ref[names == m])
                          for m in sorted(set(names.tolist()))}
    out["by_distance"] = {"at_probe": _group(she[at_probe], ss[at_probe], ref[at_probe]),
                          "between_probes": _group(she[~at_probe], ss[~at_probe], ref[~at_probe]),
                          "bins": [{"relative_distance": [lo, hi if np.isfinite(hi) else None],
                                    **_group(she[sel], ss[sel], ref[sel])}
                                   for lo, hi in zip(edges[:-1], edges[1:])
                                   for sel in [(relative >= lo) & (relative < hi)]]}
    return out


__all__ = ["AT_PROBE", "probe_spacing", "nearest_probe", "relative_mse", "frame_statistics"]
