"""Looking at the probes of a stage: finding them, statistics, previews.

Shared by ``usd-shexp preview`` and the usdview plugin (the plugin only adds
Qt windows around what these functions return).

* A *probe prim* is any prim with ``ShExpLightProbeAPI`` in its authored
  ``apiSchemas`` (read as :func:`usd_shexp.usd.probe_io.read_probe` does, so
  it works even where the schema plugin is not loaded).  Traversal visits
  instance proxies (their probes can be inspected, not baked) and skips
  inactive and unloaded prims.
* A selection resolves to probes as a user expects: a selected probe is
  itself, any other selected prim stands for the probes below it.
* Reading is per probe: a prim whose data is missing or invalid becomes a
  :class:`Unreadable` with the message of
  :class:`~usd_shexp.usd.probe_io.ProbeDataError`, and the others go on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

from pxr import Usd
from tqdm import tqdm

from usd_shexp.envmap.environment import Environment
from usd_shexp.qa.preview import (  # noqa: F401  (the first two: for usdview)
    compose,
    format_error_table,
    render_probe,
)
from usd_shexp.usd.probe_io import CAPTURE, LIGHT_PROBE_API, VOLUME_API, ProbeDataError, read_probe
from usd_shexp.usd.probes import (  # noqa: F401  (is_probe: part of this interface)
    applied,
    authored_capture,
    is_probe,
)
from usd_shexp.usd.probes import (  # the one probe finder, under the name the previews know
    probe_prims as find_probe_prims,
)
from usd_shexp.usd.validators import CHECKS


@dataclass(frozen=True)
class Unreadable:
    """A probe prim that could not be read or rendered, and why."""

    path: str
    reason: str

    def __str__(self) -> str:
        where = f"<{self.path}>"
        return self.reason if self.reason.startswith(where) else f"{where}: {self.reason}"


def _in_selection(prims, wanted) -> list[Usd.Prim]:
    """Selected prims for which ``wanted(prim)`` holds, else the wanted prims below them."""
    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    found, seen = [], set()
    for prim in prims:
        if not prim:
            continue
        for p in [prim] if wanted(prim) else Usd.PrimRange(prim, predicate):
            if wanted(p) and p.GetPath() not in seen:
                seen.add(p.GetPath())
                found.append(p)
    return found


def probes_in_selection(prims) -> list[Usd.Prim]:
    """The probes a selection stands for: selected probes, and probes below other prims.

    Order follows the selection, then traversal; each probe appears once.
    """
    return _in_selection(prims, is_probe)


def validate_prims(prims) -> list:
    """Findings (:class:`usd_shexp.usd.validators.Finding`) of the per-prim ShExp checks.

    Runs on the probes and probe volumes the selection ``prims`` stands for
    (as :func:`probes_in_selection`); the opt-in ray-cast check is not run.
    """
    targets = _in_selection(prims, lambda p: applied(p, LIGHT_PROBE_API) or applied(p, VOLUME_API))
    found = []
    for prim in targets:
        for check in CHECKS:
            if check.schema and applied(prim, check.schema):
                found += [replace(f, validator=check.validator_name) for f in check.run(prim)]
    return found


def read_probes(prims, time=Usd.TimeCode.Default()) -> tuple[list[tuple[Usd.Prim, object]], list[Unreadable]]:
    """``([(prim, ShExpProbe)], [Unreadable])`` for ``prims``; bad probes do not stop good ones."""
    good, bad = [], []
    for prim in prims:
        try:
            good.append((prim, read_probe(prim, time)))
        except ProbeDataError as exc:
            bad.append(Unreadable(str(prim.GetPath()), str(exc)))
    return good, bad


def load_capture(prim, time=Usd.TimeCode.Default()):
    """The probe's capture as an :class:`~usd_shexp.envmap.environment.Environment`, or None.

    None when no ``shexp:capture`` is authored.  Raises ``ValueError`` naming
    the prim when it is authored but does not resolve or cannot be read.
    """
    resolved, asset, space = authored_capture(prim, time)
    if asset is None:
        return None
    if resolved is None:
        raise ValueError(f"<{prim.GetPath()}>.{CAPTURE}: {asset!r} does not resolve to a file")
    try:
        return Environment.load(resolved, color_space=space)
    except ValueError as exc:
        raise ValueError(f"<{prim.GetPath()}>.{CAPTURE}: {exc}") from None


def render_prims(prims, *, reference: bool = True, progress: bool = False, time=Usd.TimeCode.Default(), **options):
    """Preview renders of probe prims: ``([ProbeRender], [Unreadable])``.

    ``reference``: add reference and split-sum rows (and error numbers) for
    probes with a capture.  ``progress``: a tqdm bar over the probes (on a
    terminal).  ``options`` go to
    :func:`usd_shexp.qa.preview.render_probe` (``alphas``, ``materials``,
    ``resolution``, ``view``, ``splitsum``, ``splitsum_face``, ...).
    A capture that cannot be loaded makes that probe's preview SHE-only and
    is reported as an :class:`Unreadable` too, as is a probe whose render
    fails (the others are still rendered).
    """
    good, bad = read_probes(prims, time)
    renders = []
    for prim, probe in tqdm(good, desc="preview", unit="probe", disable=not progress or None, leave=False):
        path = str(prim.GetPath())
        env = None
        if reference:
            try:
                env = load_capture(prim, time)
            except ValueError as exc:
                bad.append(Unreadable(path, f"{exc}; showing SHE only"))
        try:
            renders.append(render_probe(probe, path, env, **options))
        except (ValueError, OSError) as exc:  # one probe's failure leaves the others
            bad.append(Unreadable(path, f"preview failed: {exc}"))
    return renders, bad


# -- statistics ----------------------------------------------------------------
def _median(values: list[float]) -> float:
    s = sorted(values)
    mid = len(s) // 2
    return s[mid] if len(s) % 2 else 0.5 * (s[mid - 1] + s[mid])


def probe_statistics(prims, time=Usd.TimeCode.Default()) -> dict:
    """Counts, degrees, storage and fit errors of ``prims`` (probe prims).

    Returns a JSON-safe dict: ``count``, ``readable``, ``unreadable``
    (``[{path, reason}]``), ``degrees`` (``"P4/Q2" -> count``), ``bytes``
    (``{float32, float16}``: coefficient storage of the readable probes),
    ``with_capture``, ``lights`` (``{total, probes, max}``: probe lights in
    all, probes that carry any, most on one probe), and ``fit_error`` (``min, median, max`` of the relative
    RMS fit errors that are known, ``unknown``: how many are not).
    """
    good, bad = read_probes(prims, time)
    degrees: dict[str, int] = {}
    errors, unknown, captures = [], 0, 0
    for _, probe in good:
        key = f"P{probe.p_degree}/Q{probe.q_degree}" + (f"/T{probe.t_degree}" if probe.t_degree >= 0 else "")
        degrees[key] = degrees.get(key, 0) + 1
        if math.isnan(probe.fit_error):
            unknown += 1
        else:
            errors.append(float(probe.fit_error))
        captures += "capture" in probe.extra
    return {
        "count": len(good) + len(bad),
        "readable": len(good),
        "unreadable": [{"path": b.path, "reason": b.reason} for b in bad],
        "degrees": dict(sorted(degrees.items())),
        "bytes": {d: sum(p.nbytes(d) for _, p in good) for d in ("float32", "float16")},
        "with_capture": captures,
        "lights": {"total": sum(len(p.lights) for _, p in good), "probes": sum(len(p.lights) > 0 for _, p in good),
                   "max": max((len(p.lights) for _, p in good), default=0)},
        "fit_error": {
            "min": min(errors) if errors else None,
            "median": _median(errors) if errors else None,
            "max": max(errors) if errors else None,
            "unknown": unknown,
        },
    }


def format_statistics(stats: dict) -> str:
    """Human-readable lines for :func:`probe_statistics`."""
    lines = [f"probes: {stats['count']} ({stats['readable']} readable, {len(stats['unreadable'])} unreadable)"]
    if stats["degrees"]:
        lines.append("degrees: " + ", ".join(f"{k} x {v}" for k, v in stats["degrees"].items()))
    b = stats["bytes"]
    lines.append(f"coefficient storage: {b['float32']} bytes as float32, {b['float16']} as float16")
    lines.append(f"with a capture: {stats['with_capture']}")
    lights = stats.get("lights", {})
    if lights.get("total"):
        lines.append(f"probe lights: {lights['total']} on {lights['probes']} probes (at most {lights['max']} on one)")
    fe = stats["fit_error"]
    if fe["min"] is not None:
        lines.append(f"fit error (relative RMS): min {fe['min']:.4g}, median {fe['median']:.4g}, max {fe['max']:.4g}")
    if fe["unknown"]:
        lines.append(f"fit error unknown: {fe['unknown']}")
    lines.extend(f"unreadable: {Unreadable(**u)}" for u in stats["unreadable"])
    return "\n".join(lines)


__all__ = [
    "Unreadable",
    "is_probe",
    "find_probe_prims",
    "probes_in_selection",
    "validate_prims",
    "read_probes",
    "load_capture",
    "render_prims",
    "probe_statistics",
    "format_statistics",
]
