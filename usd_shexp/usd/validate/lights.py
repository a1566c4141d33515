"""The QA's fair baseline for probes with disc lights: split-sum given the same separation.

A probe baked with probe lights (``FitSettings.lights``,
:mod:`usd_shexp.model.probe_lights`) was fitted to its capture's *residual*, the
capture with up to ``lights`` peaks split off
(:func:`usd_shexp.fitting.light_separation.extract_lights` with ``light_threshold``
and ``light_radius``), and the renderer draws the probe's disc lights.
``usd-shexp validate`` then makes two comparisons against the reference of
the FULL capture:

* **same lights** (:data:`SAME_LIGHTS`, the fair one): split-sum prefiltered
  from that residual (:func:`usd_shexp.qa.protocol.residual_splitsum`) plus the
  probe's own disc lights (:func:`same_lights_terms`);
* **end to end** (``"splitsum"``): the plain split-sum chain of the full
  capture (what an engine without the lights would ship).

The split is redone with the settings of the layer that authored the probe's
coefficients (``customLayerData["usdShExp"]["fit"]``, the first layer of the
attribute's property stack that records them, read by
:meth:`usd_shexp.fitting.fit.FitSettings.from_record`); a probe whose layers record
none (written through the Python API, say) is split with the
:class:`~usd_shexp.fitting.fit.FitSettings` defaults and as many peaks as it has
lights.  For a probe without lights both comparisons are the same one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usd_shexp.qa import protocol as qa
from usd_shexp.envmap.colorspace import WORKING_SPACE, convert
from usd_shexp.fitting.fit import FitSettings
from usd_shexp.model.probe_lights import light_terms as probe_light_terms
from usd_shexp.usd.probe_io import P

#: The method name of the same-lights split-sum in a QA result (``QAResult.mse``).
SAME_LIGHTS = "splitsum_same_lights"
#: How close (per direction component) a redone split's lights must be to the probe's to count as reproduced.
DIRECTION_TOLERANCE = 1e-3


@dataclass(frozen=True)
class LightSplit:
    """How a capture is split for the same-lights baseline (a dictionary key: captures share it).

    ``count``: peaks at most; ``threshold``: x the capture's mean luminance;
    ``radius``: degrees; ``source``: where the settings come from (``"layer"``
    or ``"defaults"``); ``min_share``: the smallest share of the capture's
    luminance power a peak carries.
    """

    count: int
    threshold: float
    radius: float
    source: str
    min_share: float = 0.0

    def describe(self, lights: int, reproduced: bool | None) -> str:
        """One line for the report: how the same-lights baseline was made."""
        where = "the layer's fit settings" if self.source == "layer" else "the default fit settings (no fit record)"
        text = (f"split-sum of the capture with up to {self.count} peak(s) split off (threshold {self.threshold:g}, "
                f"radius {self.radius:g} deg, {where}) plus the probe's {lights} disc light(s)")
        return text if reproduced is not False else text + "; the split does NOT reproduce the probe's lights"


def fit_settings(prim, cache: dict) -> FitSettings | None:
    """The :class:`FitSettings` recorded by the strongest layer authoring ``prim``'s ``shexp:p`` that has a
    record; None when none has.  ``cache``: layer identifier -> settings (or None), shared between probes.

    A record that does not read (a newer usd-shexp's) counts as none.
    """
    attr = prim.GetAttribute(P)
    for spec in attr.GetPropertyStack() if attr else []:
        layer = spec.layer
        if layer.identifier not in cache:
            record = (dict(layer.customLayerData).get("usdShExp") or {}).get("fit")
            try:
                cache[layer.identifier] = FitSettings.from_record(dict(record)) if record else None
            except (TypeError, ValueError):
                cache[layer.identifier] = None
        if cache[layer.identifier] is not None:
            return cache[layer.identifier]
    return None


def light_split(prim, probe, cache: dict) -> LightSplit | None:
    """The split that gave ``probe`` (read from ``prim``) its lights; None when it has none (module doc)."""
    count = len(probe.lights)
    if not count:
        return None
    settings = fit_settings(prim, cache)
    if settings is None:
        defaults = FitSettings()
        return LightSplit(count, defaults.light_threshold, defaults.light_radius, "defaults", defaults.light_min_share)
    return LightSplit(max(settings.lights, count), settings.light_threshold, settings.light_radius, "layer",
                      settings.light_min_share)


def same_lights_terms(probe, views) -> list:
    """The probe's disc lights on ``views``' samples, per QA alpha, in the working space
    (:func:`usd_shexp.qa.protocol.point_light_terms`; the powers converted from the probe's colour space)."""
    return qa.point_light_terms(working_lights(probe), views)


class WithLights:
    """The same-lights baseline as one method: ``chain``'s ``evaluate`` plus the disc lights ``lights (k, 7)``
    (working space) on the same ``(n, v, alpha)``, :func:`usd_shexp.model.probe_lights.light_terms` (what the
    QA adds with ``lighting``; here for renders)."""

    def __init__(self, chain, lights: np.ndarray):
        self.chain, self.lights = chain, lights

    def evaluate(self, n, v, alpha, *, f0):
        f0 = np.asarray(f0, dtype=np.float64)
        e0, e1 = probe_light_terms(self.lights, n, v, np.broadcast_to(np.asarray(alpha, np.float64), n.shape[:-1]))
        return self.chain.evaluate(n, v, alpha, f0=f0) + f0 * e0 + (1.0 - f0) * e1


def working_lights(probe) -> np.ndarray:
    """``probe.lights`` as float64 with the powers in the working space."""
    lights = probe.lights.astype(np.float64)
    if probe.color_space != WORKING_SPACE:
        lights[:, 3:6] = convert(lights[:, 3:6], probe.color_space, WORKING_SPACE)
    return lights


def reproduced(extracted: np.ndarray, probe) -> bool:
    """Whether the redone split found the probe's lights: as many, directions within :data:`DIRECTION_TOLERANCE`."""
    mine = probe.lights
    return extracted.shape == mine.shape and bool(
        np.all(np.abs(extracted[:, :3].astype(np.float64) - mine[:, :3]) <= DIRECTION_TOLERANCE))


__all__ = ["SAME_LIGHTS", "LightSplit", "WithLights", "fit_settings", "light_split", "same_lights_terms",
           "working_lights", "reproduced"]
