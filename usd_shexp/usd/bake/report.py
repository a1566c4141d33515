"""What a bake did: :class:`ProbeResult`, :class:`BakeReport`, and the layer's record of it.

The report's :meth:`BakeReport.to_dict` is ``usd-shexp bake --json``: per
probe outcome, per volume the grid points kept, moved and dropped by reason
(``volumes``), the probes placement moved (``moved``), the lights kept out
of the probes (``separatedLights``), and every warning,
also grouped by cause (``diagnostics``).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from usd_shexp import __version__
from usd_shexp.model.probe import ShExpProbe
from usd_shexp.usd.bake.options import RUN_OPTIONS, BakeOptions
from usd_shexp.usd.bake.separate import layer_value
from usd_shexp.usd.diagnostics import summarise

@dataclass
class ProbeResult:
    """One probe's outcome; ``capture`` is the written file relative to the output layer.

    ``reused``: for an incremental rebake, ``"coefficients"`` (taken from the
    earlier bake) or ``"capture"`` (its capture re-used, refitted); None when
    baked from scratch.  ``position``: where the capture was taken;
    ``moved_from``: the authored (or grid) position when placement moved the probe.
    ``capture_digest``: the capture file's sha256 hex (what the layer records).
    """

    path: str
    mode: str | None = None
    generated: bool = False
    ok: bool = False
    reason: str | None = None
    capture: str | None = None
    capture_s: float = 0.0
    fit_s: float = 0.0
    fit_error: float | None = None
    probe: ShExpProbe | None = field(default=None, repr=False)
    reused: str | None = None
    fingerprint: str | None = field(default=None, repr=False)
    chunk: str | None = field(default=None, repr=False)
    moved_from: tuple | None = None
    position: tuple | None = None
    capture_digest: str | None = field(default=None, repr=False)


@dataclass
class BakeReport:
    """What a bake did: per-probe results, timings (seconds), outputs, warnings."""

    stage: str
    output: str | None
    captures_dir: str
    options: BakeOptions
    probes: list[ProbeResult] = field(default_factory=list)
    timings: dict[str, float] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)
    aborted: bool = False
    scene_hash: str | None = None
    chunks: int = 0
    chunks_run: int = 0
    interrupted: str | None = None
    volumes: dict = field(default_factory=dict)
    separated: dict = field(default_factory=dict)

    @property
    def diagnostics(self) -> list:
        """:attr:`warnings` grouped by cause (:func:`usd_shexp.usd.diagnostics.summarise`)."""
        return summarise(self.warnings)

    @property
    def moved(self) -> list[ProbeResult]:
        return [p for p in self.probes if p.ok and p.moved_from is not None]

    @property
    def failed(self) -> list[ProbeResult]:
        return [p for p in self.probes if not p.ok]

    @property
    def baked(self) -> list[ProbeResult]:
        return [p for p in self.probes if p.ok]

    @property
    def exit_code(self) -> int:
        """0 when every probe baked and the layer was written, else 1."""
        return 0 if (not self.failed and self.output and not self.aborted) else 1

    def to_dict(self) -> dict:
        """JSON-safe summary (the CLI's ``--json``)."""
        return {
            "stage": self.stage,
            "output": self.output,
            "captures_dir": self.captures_dir,
            "found": len(self.probes),
            "baked": len(self.baked),
            "reused": {k: sum(p.reused == k for p in self.probes) for k in ("coefficients", "capture")},
            "chunks": {"total": self.chunks, "run": self.chunks_run},
            "failed": [{"path": p.path, "reason": p.reason} for p in self.failed],
            "aborted": self.aborted,
            "interrupted": self.interrupted,
            "timings": dict(self.timings),
            "options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(self.options).items()},
            "warnings": list(self.warnings),
            "diagnostics": [c.to_dict() for c in self.diagnostics],
            "volumes": self.volumes,
            "moved": [{"path": p.path, "from": list(p.moved_from), "to": list(p.position)} for p in self.moved],
            "scene_hash": self.scene_hash,
            "separatedLights": self.separated,
            "probes": [
                {
                    "path": p.path,
                    "mode": p.mode,
                    "generated": p.generated,
                    "ok": p.ok,
                    "reason": p.reason,
                    "capture": p.capture,
                    "capture_s": p.capture_s,
                    "fit_s": p.fit_s,
                    "fit_error": p.fit_error,
                    "reused": p.reused,
                    "position": list(p.position) if p.position is not None else None,
                    "moved_from": list(p.moved_from) if p.moved_from is not None else None,
                }
                for p in self.probes
            ],
            "exit_code": self.exit_code,
        }


def vt(d: dict) -> dict:
    """``d`` as ``customLayerData`` holds it: tuples (of any length, empty included) as ``double[]``, Nones dropped.

    (``FitSettings.from_record`` turns the arrays back into tuples of its fields' types.)
    """
    from pxr import Vt

    return {k: (Vt.DoubleArray([float(x) for x in v]) if isinstance(v, tuple) else v) for k, v in d.items() if v is not None}


def layer_record(report: BakeReport) -> dict:
    """``customLayerData["usdShExp"]``: bake settings, the full FitSettings, version, scene hash, separated lights.

    ``FitSettings.from_record(record["fit"])`` rebuilds the fit exactly (the validator's reproduction).
    """
    from pxr import Gf

    bake = {k: v for k, v in asdict(report.options).items() if k not in RUN_OPTIONS}
    record = {
        "settings": vt(bake),
        "fit": vt(asdict(report.options.fit_settings())),
        "version": __version__,
        "sceneHash": report.scene_hash or "",
    }
    if report.separated:  # lights kept out of the probes (bake --separate-lights)
        record["separatedLights"] = layer_value(report.separated)
    if report.moved:  # placement moved these probes off geometry: where they were authored, where they were baked
        record["moved"] = {p.path: {"authored": Gf.Vec3d(*p.moved_from), "baked": Gf.Vec3d(*p.position)}
                           for p in report.moved}
    return record


__all__ = ["ProbeResult", "BakeReport", "layer_record"]
