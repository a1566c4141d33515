"""Finding the probes of a stage: authored probes and probe-volume grids.

Two sources of probe sites, both at a bake time code:

* every prim with ``ShExpLightProbeAPI`` applied: the probe sits at the
  prim's world-space origin, ``localToWorld(time) * (0, 0, 0)``;
* every prim with ``ShExpProbeVolumeAPI`` applied: a regular grid over the
  prim's world-space axis-aligned bounds (see :func:`grid_points`), minus the
  points inside geometry or closer than ``shexp:volume:clearance`` to it.
  Generated probes are named ``probe_<i>_<j>_<k>`` after their grid indices
  (zero-padded), so a name never depends on which neighbours were dropped.

Traversal honours composition as a user sees it: payloads must be loaded by
the caller (``Usd.Stage.LoadAll``), inactive prims are skipped, and instance
proxies are visited, but a probe inside an instance cannot be baked (opinions
below an instance are ignored by composition), so it is reported as a
failure that names the fix.  Positions are in the stage's own frame, whatever
its ``upAxis``: the captures use the same frame.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pxr import Gf, Usd, UsdGeom

from .probe_io import LIGHT_PROBE_API, VOLUME_API, CAPTURE, VOLUME_SPACING, VOLUME_CLEARANCE, VOLUME_MAX_PROBES


@dataclass(frozen=True)
class ProbeSite:
    """One probe to bake.

    ``path``: the probe prim's path (for generated probes, a child of
    ``volume``); ``position``: world-space origin ``(3,)`` in stage units;
    ``capture``: resolved file of the authored ``shexp:capture`` (None when
    nothing is authored), ``capture_asset`` the path as authored (for
    messages; set even when it does not resolve) and ``capture_color_space``
    its colour-space metadata; ``local_position``: for generated probes, the
    translate that puts the child prim's origin at ``position`` under the
    volume's transform.
    """

    path: str
    position: tuple[float, float, float]
    capture: str | None = None
    capture_asset: str | None = None
    capture_color_space: str | None = None
    generated: bool = False
    volume: str | None = None
    local_position: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Failure:
    """A probe (or probe volume) that could not be baked, and why."""

    path: str
    reason: str


class Geometry(Protocol):
    """What volume filling needs from the scene (``points``: ``(N, 3)``)."""

    def inside_geometry(self, points: np.ndarray) -> np.ndarray: ...  # (N,) bool

    def distance_to_geometry(self, points: np.ndarray) -> np.ndarray: ...  # (N,) float


def grid_counts(lo, hi, spacing) -> np.ndarray:
    """Grid points per axis ``(3,)`` int: ``floor((hi - lo) / spacing) + 1``.

    Shared with the validator, so that both count a volume the same way.
    """
    lo, hi, spacing = (np.asarray(x, dtype=np.float64) for x in (lo, hi, spacing))
    return (np.floor(np.maximum(hi - lo, 0.0) / spacing + 1e-9) + 1).astype(np.int64)


def grid_points(lo, hi, spacing) -> tuple[np.ndarray, np.ndarray]:
    """A grid centred in the box ``[lo, hi]``: ``(indices (N, 3) int, points (N, 3))``.

    Along each axis ``n = grid_counts(...)`` points ``spacing`` apart, the
    leftover ``(hi - lo) - (n - 1) spacing`` split evenly at both ends.
    Order: lexicographic in ``(i, j, k)`` (x slowest).
    """
    lo, hi, spacing = (np.asarray(x, dtype=np.float64) for x in (lo, hi, spacing))
    counts = grid_counts(lo, hi, spacing)
    start = lo + 0.5 * ((hi - lo) - (counts - 1) * spacing)
    idx = np.stack(np.meshgrid(*[np.arange(c) for c in counts], indexing="ij"), axis=-1).reshape(-1, 3)
    return idx, start + idx * spacing


def _name(index: np.ndarray, counts: np.ndarray) -> str:
    width = max(2, len(str(int(counts.max()) - 1)))
    return "probe_" + "_".join(str(int(i)).zfill(width) for i in index)


def _authored_capture(prim: Usd.Prim, time) -> tuple[str | None, str | None, str | None]:
    attr = prim.GetAttribute(CAPTURE)
    if not attr or not attr.HasAuthoredValue():
        return None, None, None
    value = attr.Get(time)
    if value is None or not value.path:
        return None, None, None
    space = attr.GetColorSpace() or None
    return (value.resolvedPath or None), value.path, (str(space) if space else None)


def _world_bounds(prim: Usd.Prim, time) -> tuple[np.ndarray, np.ndarray] | None:
    """World-space AABB of a volume prim, whatever its purpose or visibility."""
    xf = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(time)
    boundable = UsdGeom.Boundable(prim)
    extent = UsdGeom.Boundable.ComputeExtentFromPlugins(boundable, time, xf) if boundable else None
    if extent is None or len(extent) != 2:
        purposes = [UsdGeom.Tokens.default_, UsdGeom.Tokens.render, UsdGeom.Tokens.proxy, UsdGeom.Tokens.guide]
        box = UsdGeom.BBoxCache(time, purposes).ComputeWorldBound(prim).ComputeAlignedRange()
        if box.IsEmpty():
            return None
        extent = [box.GetMin(), box.GetMax()]
    lo, hi = np.array(extent[0], dtype=np.float64), np.array(extent[1], dtype=np.float64)
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(hi >= lo)):
        return None
    return lo, hi


def _volume_sites(prim, time, xcache, geometry, taken) -> tuple[list[ProbeSite], list[Failure]]:
    path = str(prim.GetPath())
    spacing = np.array(prim.GetAttribute(VOLUME_SPACING).Get(time) or (1, 1, 1), dtype=np.float64)
    clearance = prim.GetAttribute(VOLUME_CLEARANCE).Get(time)
    clearance = 0.1 if clearance is None else float(clearance)
    max_probes = prim.GetAttribute(VOLUME_MAX_PROBES).Get(time)
    max_probes = 4096 if max_probes is None else int(max_probes)
    if spacing.shape != (3,) or not np.all(np.isfinite(spacing)) or np.any(spacing <= 0):
        return [], [Failure(path, f"{VOLUME_SPACING} must be three positive numbers, got {tuple(spacing)}")]
    if not np.isfinite(clearance) or clearance < 0:
        return [], [Failure(path, f"{VOLUME_CLEARANCE} must be >= 0, got {clearance}")]
    bounds = _world_bounds(prim, time)
    if bounds is None:
        return [], [Failure(path, "probe volume has empty or invalid world-space bounds")]
    lo, hi = bounds
    counts = grid_counts(lo, hi, spacing)
    total = int(np.prod(counts))
    if total > max_probes:
        return [], [
            Failure(
                path,
                f"grid of {'x'.join(map(str, counts))} = {total} probes exceeds {VOLUME_MAX_PROBES} = {max_probes}; "
                "raise the spacing or the maximum",
            )
        ]
    idx, points = grid_points(lo, hi, spacing)
    keep = np.ones(len(points), dtype=bool)
    if geometry is not None and len(points):
        keep &= ~np.asarray(geometry.inside_geometry(points), dtype=bool)
        if clearance > 0 and keep.any():
            dist = np.asarray(geometry.distance_to_geometry(points[keep]), dtype=np.float64)
            keep[np.flatnonzero(keep)[dist < clearance]] = False
    to_local = xcache.GetLocalToWorldTransform(prim).GetInverse()
    sites = []
    for index, point in zip(idx[keep], points[keep]):
        child = f"{path}/{_name(index, counts)}"
        if child in taken:  # already an authored probe (for example a re-bake)
            continue
        local = to_local.Transform(Gf.Vec3d(*point))
        sites.append(
            ProbeSite(child, tuple(map(float, point)), generated=True, volume=path, local_position=tuple(local))
        )
    return sites, []


def find_probes(
    stage: Usd.Stage, time=Usd.TimeCode.Default(), geometry: Geometry | None = None
) -> tuple[list[ProbeSite], list[Failure]]:
    """All probe sites of ``stage`` at ``time``, and the prims that cannot be baked.

    ``geometry`` answers the inside / distance queries of volume filling;
    None keeps every grid point (a stage without geometry).  Authored probes
    come first in traversal order, then each volume's grid in index order.
    """
    xcache = UsdGeom.XformCache(time)
    sites: list[ProbeSite] = []
    failures: list[Failure] = []
    volumes = []
    for prim in Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)):
        applied = prim.GetAppliedSchemas()
        if VOLUME_API in applied:
            volumes.append(prim)
        if LIGHT_PROBE_API not in applied:
            continue
        path = str(prim.GetPath())
        if prim.IsInstanceProxy():
            failures.append(Failure(path, "probe is inside an instance; make its ancestor non-instanceable to bake it"))
            continue
        if not prim.IsA(UsdGeom.Xformable):
            failures.append(Failure(path, f"{LIGHT_PROBE_API} is applied to a prim that is not Xformable"))
            continue
        origin = xcache.GetLocalToWorldTransform(prim).ExtractTranslation()
        capture, asset, space = _authored_capture(prim, time)
        sites.append(ProbeSite(path, tuple(map(float, origin)), capture, asset, space))
    taken = {s.path for s in sites}
    for prim in volumes:
        if prim.IsInstanceProxy():
            failures.append(Failure(str(prim.GetPath()), "probe volume is inside an instance; make it non-instanceable"))
            continue
        found, bad = _volume_sites(prim, time, xcache, geometry, taken)
        sites.extend(found)
        failures.extend(bad)
    return sites, failures


def has_volumes(stage: Usd.Stage) -> bool:
    """True when any prim (instance proxies included) has ``ShExpProbeVolumeAPI``."""
    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    return any(VOLUME_API in p.GetAppliedSchemas() for p in Usd.PrimRange.Stage(stage, predicate))


__all__ = ["ProbeSite", "Failure", "Geometry", "grid_counts", "grid_points", "find_probes", "has_volumes"]
