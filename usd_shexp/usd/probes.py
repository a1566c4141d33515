"""Finding the probes of a stage: authored probes and probe-volume grids.

Two sources of probe sites, both at a bake time code:

* every prim with ``ShExpLightProbeAPI`` applied: the probe sits at the
  prim's world-space origin, ``localToWorld(time) * (0, 0, 0)``;
* every prim with ``ShExpProbeVolumeAPI`` applied: a regular grid over the
  prim's world-space axis-aligned bounds (see :func:`grid_points`).  A point
  inside geometry or closer than ``shexp:volume:clearance`` to it is moved
  to the nearest free position within a quarter of the spacing
  (:meth:`usd_shexp.capture.placement.Placement.relocate`: the back-face rule, so
  the open air of a closed room is free), else dropped; the drops are
  counted by reason (``stats`` of :func:`find_probes`).  Generated probes
  are named ``probe_<i>_<j>_<k>`` after their grid indices (zero-padded), so
  a name never depends on which neighbours were dropped or moved.  A grid
  is counted in Python integers and capped at :data:`GRID_LIMIT` points
  whatever ``shexp:volume:maxProbes`` says.

Traversal honours composition as a user sees it: payloads must be loaded by
the caller (``Usd.Stage.LoadAll``), inactive prims are skipped, and instance
proxies are visited, but a probe inside an instance cannot be baked (opinions
below an instance are ignored by composition), so it is reported as a
failure that names the fix.  Positions are in the stage's own frame, whatever
its ``upAxis``: the captures use the same frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pxr import Gf, Usd, UsdGeom

from usd_shexp.usd.probe_io import (
    LIGHT_PROBE_API,
    VOLUME_API,
    CAPTURE,
    VOLUME_SPACING,
    VOLUME_CLEARANCE,
    VOLUME_MAX_PROBES,
)

#: no volume grid may hold more points than this, whatever its shexp:volume:maxProbes
GRID_LIMIT = 100_000
#: a volume point is moved at most this fraction of its smallest spacing
VOLUME_MAX_SHIFT = 0.25
#: reason of a grid point left out because an authored probe has its name
NAME_TAKEN = "an authored probe has its name"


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
    volume's transform; ``moved_from``: the grid point (or authored
    position) when placement moved the probe off geometry, else None.
    """

    path: str
    position: tuple[float, float, float]
    capture: str | None = None
    capture_asset: str | None = None
    capture_color_space: str | None = None
    generated: bool = False
    volume: str | None = None
    local_position: tuple[float, float, float] | None = None
    moved_from: tuple[float, float, float] | None = None


@dataclass(frozen=True)
class Failure:
    """A probe (or probe volume) that could not be baked, and why."""

    path: str
    reason: str


class Geometry(Protocol):
    """What volume filling needs from the scene: :class:`usd_shexp.capture.placement.Placement`'s relocation."""

    def relocate(self, points: np.ndarray, clearance: float, max_shift: float): ...  # -> placement.Relocation


def grid_counts(lo, hi, spacing) -> np.ndarray:
    """Grid points per axis ``(3,)`` (Python ints): ``floor((hi - lo) / spacing) + 1``.

    Counted in Python integers, so a huge extent over a tiny spacing gives its
    true (huge) count instead of wrapping around int64; a count that is not
    finite raises OverflowError.  Shared with the validator, so that both
    count a volume the same way.
    """
    lo, hi, spacing = (np.asarray(x, dtype=np.float64) for x in (lo, hi, spacing))
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        ratio = np.maximum(hi - lo, 0.0) / spacing + 1e-9
    return np.array([math.floor(float(r)) + 1 for r in ratio], dtype=object)


def grid_total(counts) -> int:
    """Exact number of points of a grid of ``counts`` (a Python int)."""
    return math.prod(int(c) for c in counts)


def grid_points(lo, hi, spacing) -> tuple[np.ndarray, np.ndarray]:
    """A grid centred in the box ``[lo, hi]``: ``(indices (N, 3) int, points (N, 3))``.

    Along each axis ``n = grid_counts(...)`` points ``spacing`` apart, the
    leftover ``(hi - lo) - (n - 1) spacing`` split evenly at both ends.
    Order: lexicographic in ``(i, j, k)`` (x slowest).
    """
    lo, hi, spacing = (np.asarray(x, dtype=np.float64) for x in (lo, hi, spacing))
    counts = grid_counts(lo, hi, spacing)
    if grid_total(counts) > GRID_LIMIT:
        raise ValueError(f"a grid of {grid_total(counts)} points exceeds the limit of {GRID_LIMIT}")
    counts = counts.astype(np.int64)
    start = lo + 0.5 * ((hi - lo) - (counts - 1) * spacing)
    idx = np.stack(np.meshgrid(*[np.arange(c) for c in counts], indexing="ij"), axis=-1).reshape(-1, 3)
    return idx, start + idx * spacing


def _name(index: np.ndarray, counts: np.ndarray) -> str:
    width = max(2, len(str(int(counts.max()) - 1)))
    return "probe_" + "_".join(str(int(i)).zfill(width) for i in index)


def _traverse(stage: Usd.Stage):
    """The stage's prims as a user sees them: active, loaded, instance proxies included."""
    return Usd.PrimRange.Stage(stage, Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate))


def applied(prim: Usd.Prim, schema: str) -> bool:
    """True when ``schema`` is in the prim's applied API schemas (registered with Plug or not)."""
    return schema in prim.GetPrimTypeInfo().GetAppliedAPISchemas()


def is_probe(prim: Usd.Prim) -> bool:
    """True when ``prim`` is a valid prim with ``ShExpLightProbeAPI`` applied."""
    return bool(prim) and applied(prim, LIGHT_PROBE_API)


def probe_prims(stage: Usd.Stage) -> list[Usd.Prim]:
    """Every prim with ``ShExpLightProbeAPI`` applied, in traversal order (instance proxies included).

    The one probe finder: the bake (:func:`find_probes`), validation,
    inspection, export, preview and the usdview plugin all list probes with it.
    """
    return [p for p in _traverse(stage) if applied(p, LIGHT_PROBE_API)]


def volume_prims(stage: Usd.Stage) -> list[Usd.Prim]:
    """Every prim with ``ShExpProbeVolumeAPI`` applied, in traversal order (instance proxies included)."""
    return [p for p in _traverse(stage) if applied(p, VOLUME_API)]


def authored_capture(prim: Usd.Prim, time=Usd.TimeCode.Default()) -> tuple[str | None, str | None, str | None]:
    """``(resolved file or None, asset path as authored, colour space or None)`` of the probe's capture.

    ``(None, None, None)`` when no capture is authored.
    """
    attr = prim.GetAttribute(CAPTURE)
    if not attr or not attr.HasAuthoredValue():
        return None, None, None
    value = attr.Get(time)
    if value is None or not value.path:
        return None, None, None
    space = attr.GetColorSpace() or None
    return (value.resolvedPath or None), value.path, (str(space) if space else None)


def world_bounds(prim: Usd.Prim, time) -> tuple[np.ndarray, np.ndarray] | None:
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


def _volume_setting(prim, name: str, time, default, shape: tuple) -> np.ndarray | str:
    """A volume attribute's value at ``time`` as float64 of ``shape`` (``default`` when not authored),
    or what is wrong with it (a value of another type, as authored under a wrong type name)."""
    attr = prim.GetAttribute(name)
    raw = attr.Get(time) if attr else None
    if raw is None:
        return np.array(default, dtype=np.float64)
    try:
        value = np.array(raw, dtype=np.float64)
    except (TypeError, ValueError):
        value = None
    if value is None or value.shape != shape:
        want = "three numbers" if shape else "a number"
        definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(VOLUME_API)
        schema_type = definition.GetSchemaAttributeSpec(name).typeName
        specs = attr.GetPropertyStack(time)
        authored = f" (authored as {specs[0].typeName} in {specs[0].layer.identifier})" if specs else ""
        return f"{name} must be {want} ({schema_type}), got {raw!r}{authored}"
    return value


def _volume_sites(prim, time, xcache, geometry, taken, stats) -> tuple[list[ProbeSite], list[Failure]]:
    path = str(prim.GetPath())
    values = [_volume_setting(prim, name, time, default, shape) for name, default, shape in (
        (VOLUME_SPACING, (1.0, 1.0, 1.0), (3,)), (VOLUME_CLEARANCE, 0.1, ()), (VOLUME_MAX_PROBES, 4096, ()))]
    problems = [v for v in values if isinstance(v, str)]
    if problems:
        return [], [Failure(path, problems[0])]
    spacing, clearance, max_probes = values[0], float(values[1]), values[2]
    if not np.all(np.isfinite(spacing)) or np.any(spacing <= 0):
        return [], [Failure(path, f"{VOLUME_SPACING} must be three positive numbers, got {tuple(spacing.tolist())}")]
    if not np.isfinite(clearance) or clearance < 0:
        return [], [Failure(path, f"{VOLUME_CLEARANCE} must be >= 0, got {clearance}")]
    if not (np.isfinite(max_probes) and max_probes == int(max_probes)):
        return [], [Failure(path, f"{VOLUME_MAX_PROBES} must be an integer, got {float(max_probes)}")]
    max_probes = int(max_probes)
    bounds = world_bounds(prim, time)
    if bounds is None:
        return [], [Failure(path, "probe volume has empty or invalid world-space bounds")]
    lo, hi = bounds
    failure = grid_failure(lo, hi, spacing, max_probes)
    if failure:
        return [], [Failure(path, failure)]
    counts = grid_counts(lo, hi, spacing).astype(np.int64)
    idx, points = grid_points(lo, hi, spacing)
    record = {"grid": len(points), "kept": 0, "moved": 0, "dropped": {}}
    stats[path] = record
    moved = np.zeros(len(points), bool)
    if geometry is not None and len(points):
        placed = geometry.relocate(points, clearance, VOLUME_MAX_SHIFT * float(spacing.min()))
        keep, moved, original = placed.ok, placed.moved, points
        for reason in placed.reason[~keep]:
            record["dropped"][reason] = record["dropped"].get(reason, 0) + 1
        points = placed.points
    else:
        keep, original = np.ones(len(points), bool), points
    to_local = xcache.GetLocalToWorldTransform(prim).GetInverse()
    sites = []
    for i in np.flatnonzero(keep):
        child = f"{path}/{_name(idx[i], counts)}"
        if child in taken:  # already an authored probe (for example a re-bake)
            record["dropped"][NAME_TAKEN] = record["dropped"].get(NAME_TAKEN, 0) + 1
            continue
        local = to_local.Transform(Gf.Vec3d(*points[i]))
        sites.append(ProbeSite(child, tuple(map(float, points[i])), generated=True, volume=path,
                               local_position=tuple(local),
                               moved_from=tuple(map(float, original[i])) if moved[i] else None))
        record["moved"] += bool(moved[i])
    record["kept"] = len(sites)
    return sites, []


def grid_failure(lo, hi, spacing, max_probes: int) -> str | None:
    """Why a volume's grid cannot be baked (too many points for ``max_probes`` or :data:`GRID_LIMIT`), or None."""
    try:
        counts = grid_counts(lo, hi, spacing)
        total = grid_total(counts)
        shape = "x".join(map(str, counts))
    except (OverflowError, ValueError):
        total, shape = math.inf, "an unbounded number of"
    if total > GRID_LIMIT:
        return (f"grid of {shape} = {total} probes exceeds the limit of {GRID_LIMIT} probes per volume "
                f"(whatever {VOLUME_MAX_PROBES} says); raise the spacing")
    if total > max_probes:
        return (f"grid of {shape} = {total} probes exceeds {VOLUME_MAX_PROBES} = {max_probes}; "
                "raise the spacing or the maximum")
    return None


def find_probes(
    stage: Usd.Stage, time=Usd.TimeCode.Default(), geometry: Geometry | None = None, stats: dict | None = None
) -> tuple[list[ProbeSite], list[Failure]]:
    """All probe sites of ``stage`` at ``time``, and the prims that cannot be baked.

    ``geometry`` (a :class:`usd_shexp.capture.placement.Placement`, or anything with
    a ``placement`` of one, such as a CaptureRenderer) places the volumes'
    grid points; None keeps every grid point (a stage without geometry).
    ``stats``, when given, receives per volume path ``{"grid", "kept",
    "moved", "dropped": {reason: count}}``.  Authored probes come first in
    traversal order, then each volume's grid in index order.
    """
    geometry = getattr(geometry, "placement", geometry)
    stats = {} if stats is None else stats
    xcache = UsdGeom.XformCache(time)
    sites: list[ProbeSite] = []
    failures: list[Failure] = []
    volumes = []
    for prim in _traverse(stage):
        if applied(prim, VOLUME_API):
            volumes.append(prim)
        if not applied(prim, LIGHT_PROBE_API):
            continue
        path = str(prim.GetPath())
        if prim.IsInstanceProxy():
            failures.append(Failure(path, "probe is inside an instance; make its ancestor non-instanceable to bake it"))
            continue
        if not prim.IsA(UsdGeom.Xformable):
            failures.append(Failure(path, f"{LIGHT_PROBE_API} is applied to a prim that is not Xformable"))
            continue
        origin = xcache.GetLocalToWorldTransform(prim).ExtractTranslation()
        if not all(math.isfinite(x) for x in origin):
            failures.append(Failure(path, f"probe position {tuple(origin)} is not finite (NaN or inf in its "
                                          "transform); fix its xformOps"))
            continue
        capture, asset, space = authored_capture(prim, time)
        sites.append(ProbeSite(path, tuple(map(float, origin)), capture, asset, space))
    taken = {s.path for s in sites}
    for prim in volumes:
        if prim.IsInstanceProxy():
            failures.append(Failure(str(prim.GetPath()), "probe volume is inside an instance; make it non-instanceable"))
            continue
        found, bad = _volume_sites(prim, time, xcache, geometry, taken, stats)
        sites.extend(found)
        failures.extend(bad)
    return sites, failures


def has_volumes(stage: Usd.Stage) -> bool:
    """True when any prim (instance proxies included) has ``ShExpProbeVolumeAPI``."""
    return any(applied(p, VOLUME_API) for p in _traverse(stage))


__all__ = ["ProbeSite", "Failure", "Geometry", "grid_counts", "grid_total", "grid_points", "grid_failure",
           "find_probes", "has_volumes", "probe_prims", "volume_prims", "is_probe", "applied", "authored_capture",
           "world_bounds", "GRID_LIMIT"]
