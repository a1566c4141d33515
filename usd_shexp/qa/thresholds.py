"""QA pass criteria: when the reflection QA of a stage counts as failed (pxr-free).

The gate reads the **same-lights** comparison (SHE against split-sum given
the same disc lights, :mod:`usd_shexp.usd.validate.lights`; for a probe
without lights it is the one comparison there is), the one that can see a
badly fitted SHE part: end to end, split-sum's error is mostly the sun it
blurs, and a probe with disc lights wins by two to three orders of
magnitude whatever its coefficients (docs/validation.md).

* ``max_mse_ratio``: for **every probe QA'd** and every alpha, the geometric
  mean over the probe's materials of MSE_SHE / MSE_split-sum (same lights)
  must not exceed a ceiling.  By default the ceiling depends on alpha and
  on whether the probe has disc lights (:data:`DEFAULT_MAX_MSE_RATIOS`,
  :data:`DEFAULT_MAX_MSE_RATIOS_UNLIT`): 1.5 x the largest per-probe ratio
  measured on baked stages (the two samples, ``../shared/assets/McUsd`` and
  the three ``../shared/hdri`` domes; docs/validation.md, "Thresholds"),
  rounded up to a tenth.  A number given (``--max-mse-ratio R``) is one ceiling for every alpha
  and probe.  A probe, not the aggregate, is gated so that one badly fitted
  probe among many cannot hide in a geometric mean;
* ``min_win_rate``: the share of all same-lights cases in which SHE has the
  lower MSE must reach it (default :data:`DEFAULT_MIN_WIN_RATE`).

``strict`` makes warnings count as errors.
"""

from __future__ import annotations

from dataclasses import dataclass

#: Per-alpha ceilings of a probe's same-lights MSE ratio, probes with disc lights (module doc).
DEFAULT_MAX_MSE_RATIOS = {0.25: 2.0, 0.36: 1.2, 0.49: 0.7, 0.64: 0.5, 0.81: 0.6, 1.0: 0.7}
#: The same for probes without disc lights (same lights = end to end: the sun is in the coefficients), measured on
#: bakes with ``--probe-lights 0`` and with the ``talk`` preset.
DEFAULT_MAX_MSE_RATIOS_UNLIT = {0.25: 7.9, 0.36: 1.7, 0.49: 1.3, 0.64: 1.3, 0.81: 1.2, 1.0: 1.4}
DEFAULT_MIN_WIN_RATE = 0.25


@dataclass(frozen=True)
class Thresholds:
    """``usd-shexp validate``'s ``--max-mse-ratio`` (None: the per-alpha defaults), ``--min-win-rate``, ``--strict``."""

    max_mse_ratio: float | None = None
    min_win_rate: float = DEFAULT_MIN_WIN_RATE
    strict: bool = False

    def ceiling(self, alpha: float, lights: bool = True) -> float:
        """The most a probe's same-lights MSE ratio at ``alpha`` may be (module doc)."""
        if self.max_mse_ratio is not None:
            return float(self.max_mse_ratio)
        table = DEFAULT_MAX_MSE_RATIOS if lights else DEFAULT_MAX_MSE_RATIOS_UNLIT
        key = min(table, key=lambda a: abs(a - float(alpha)))
        return table[key]

    def describe(self) -> str:
        """The ceilings in one line, for the report."""
        if self.max_mse_ratio is not None:
            return f"{self.max_mse_ratio:g} at every alpha (--max-mse-ratio)"
        lit = " ".join(f"{a:g}:{r:g}" for a, r in DEFAULT_MAX_MSE_RATIOS.items())
        unlit = " ".join(f"{a:g}:{r:g}" for a, r in DEFAULT_MAX_MSE_RATIOS_UNLIT.items())
        return lit if lit == unlit else f"{lit} (probes without lights: {unlit})"


def threshold_failures(probes: list[tuple[str, dict, bool]], aggregate: dict | None,
                       thresholds: Thresholds) -> list[str]:
    """One message per criterion missed; [] when all pass (or nothing was QA'd).

    ``probes``: ``(path, same-lights summary, has lights)`` per probe QA'd
    (a summary is :func:`usd_shexp.qa.protocol.aggregate` of one probe);
    ``aggregate``: the same-lights aggregate over them (the win rate).
    """
    failures = []
    for alpha_index in range(len(probes[0][1]["alphas"]) if probes else 0):
        over = [(path, s["ratio"][alpha_index], thresholds.ceiling(s["alphas"][alpha_index], lit))
                for path, s, lit in probes
                if not s["ratio"][alpha_index] <= thresholds.ceiling(s["alphas"][alpha_index], lit)]
        if over:
            alpha = probes[0][1]["alphas"][alpha_index]
            path, ratio, ceiling = max(over, key=lambda o: o[1] / o[2])
            more = f" (and {len(over) - 1} more probe(s))" if len(over) > 1 else ""
            failures.append(f"alpha {alpha:g}: <{path}>: MSE ratio SHE / split-sum with the same lights {ratio:.3g} "
                            f"exceeds {ceiling:g}{more}")
    if aggregate and not aggregate["win_share"] >= thresholds.min_win_rate:
        failures.append(
            f"SHE wins {aggregate['win_share']:.1%} of {aggregate['cases']} same-lights cases, below --min-win-rate "
            f"{thresholds.min_win_rate:.1%}"
        )
    return failures
