"""QA pass criteria: when the reflection QA of a stage counts as failed (pxr-free).

Both criteria read the aggregate of :func:`usd_shexp.qa.protocol.aggregate` over every
probe checked (method.md, "QA protocol"):

* ``max_mse_ratio``: at every alpha, the geometric mean over that alpha's
  cases of MSE_SHE / MSE_split-sum must not exceed it (default 4: SHE's MSE
  may be at most four times that of the split-sum chain it replaces.  Today's
  fit on the sample stage peaks at about 2.3, at alpha 0.25, the sharpest
  lobe; a broken probe is off by one to three orders of magnitude);
* ``min_win_rate``: the share of all cases in which SHE has the lower MSE
  must reach it (default 0.25).

``strict`` makes warnings count as errors.
"""

from __future__ import annotations

from dataclasses import dataclass

DEFAULT_MAX_MSE_RATIO = 4.0
DEFAULT_MIN_WIN_RATE = 0.25


@dataclass(frozen=True)
class Thresholds:
    """``usd-shexp validate``'s ``--max-mse-ratio``, ``--min-win-rate`` and ``--strict``."""

    max_mse_ratio: float = DEFAULT_MAX_MSE_RATIO
    min_win_rate: float = DEFAULT_MIN_WIN_RATE
    strict: bool = False


def threshold_failures(aggregate: dict | None, thresholds: Thresholds) -> list[str]:
    """One message per criterion the aggregate misses; [] when it passes (or there is no QA)."""
    if not aggregate:
        return []
    failures = []
    for alpha, ratio in zip(aggregate["alphas"], aggregate["ratio"]):
        if not ratio <= thresholds.max_mse_ratio:
            failures.append(
                f"alpha {alpha:g}: MSE ratio SHE / split-sum {ratio:.3g} exceeds --max-mse-ratio {thresholds.max_mse_ratio:g}"
            )
    if not aggregate["win_share"] >= thresholds.min_win_rate:
        failures.append(
            f"SHE wins {aggregate['win_share']:.1%} of {aggregate['cases']} cases, below --min-win-rate "
            f"{thresholds.min_win_rate:.1%}"
        )
    return failures
