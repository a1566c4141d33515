"""The reflection QA's cost settings of ``usd-shexp validate``, stated once (imports no ``pxr``).

Each :class:`QASettings` field carries its default, lower bound and help
text (:func:`usd_shexp.settings.setting`); ``usd-shexp validate``'s options
are built from them, :func:`usd_shexp.usd.validate.validate_stage` takes
their defaults.  The defaults are sized for CI; method.md's full protocol
is ``sample=0, resolution=32, splitsum_face=128``.
"""

from __future__ import annotations

from dataclasses import dataclass

from usd_shexp.settings import problems, setting


@dataclass(frozen=True)
class QASettings:
    """``sample``: QA at most this many probes (0 or None: all); ``seed``: of that sample;
    ``resolution``: sphere pixels per side; ``splitsum_face``: face of a built baseline
    (None: the capture's own, at most 128); ``splitsum_samples``: its GGX samples per
    texel; ``jobs``: worker processes (None: one per CPU; 0 or 1: this process)."""

    sample: int | None = setting(4, "QA a deterministic sample of at most K baked probes (0: all)", 0,
                                 flags=("--qa-sample",), metavar="K")
    seed: int = setting(0, "seed of the --qa-sample selection")
    resolution: int = setting(16, "sphere-render pixels per side (method.md's protocol: 32)", 4,
                              flags=("--qa-resolution",), metavar="R")
    splitsum_face: int | None = setting(None, "cube face of the split-sum chain built from a capture (default: the "
                                        "capture's own, <= 128)", 1, metavar="F")
    splitsum_samples: int = setting(1024, "GGX samples per texel when the split-sum baseline is built from the capture",
                                    1, metavar="N")
    jobs: int | None = setting(None, "worker processes for the per-capture QA work (default: one per CPU; 0 or 1: "
                               "this process)", 0, flags=("-j", "--jobs"), metavar="N")

    def problems(self) -> list[str]:
        """One message per setting below its bound (:func:`usd_shexp.settings.problems`)."""
        return problems(self)


_DEFAULTS = QASettings()
#: Probes QA'd by default (``--qa-sample``); None or 0: all.
DEFAULT_QA_SAMPLE = _DEFAULTS.sample
#: Sphere-render pixels per side by default (method.md's protocol and the benchmarks: 32).
DEFAULT_RESOLUTION = _DEFAULTS.resolution
#: Sphere size of the HTML report's pictures (``--report-probes``; one view each, its own reference).
REPORT_RESOLUTION = 96

__all__ = ["QASettings", "DEFAULT_QA_SAMPLE", "DEFAULT_RESOLUTION", "REPORT_RESOLUTION"]
