"""The probe-light check: ``shexp:lightDirections``, ``shexp:lightPowers`` and ``shexp:lightAngles`` as a renderer needs them.

A probe's disc lights (:mod:`usd_shexp.model.probe_lights`) are arrays of one
entry per light, paired by index: unit directions toward the lights
(stage frame), RGB powers (radiance x sr, >= 0) and angular diameters
(degrees in [0, 180]; an empty array: every light a point light).  :func:`check_lights`
reports every problem :func:`usd_shexp.usd.probe_io.light_problems` finds
(the rules the reader enforces), each naming the prim and the attribute:

=============================  ========  ===========================================================
error name                     severity  fires when
=============================  ========  ===========================================================
``ShExpLightCount``            error     the arrays differ in length (the angles may be empty), or one has the wrong type
``ShExpNonFiniteLight``        error     a direction or power holds NaN or inf
``ShExpLightNotUnit``          error     ``| |d| - 1 | > 1e-3`` for a direction ``d``
``ShExpNegativeLightPower``    error     a power component is negative
``ShExpLightAngle``            error     an angle is not finite or outside [0, 180] degrees
=============================  ========  ===========================================================

No attribute authored (a probe baked before lights existed) reads as
no lights and is fine.
"""

from __future__ import annotations

import numpy as np
from pxr import Usd, Vt

from usd_shexp.usd.validate.findings import Finding, finding
from usd_shexp.usd.probe_io import LIGHT_ANGLES, LIGHT_DIRECTIONS, LIGHT_POWERS, light_problems

#: Error name of each kind of :func:`usd_shexp.usd.probe_io.light_problems`.
ERRORS = {
    "count": "ShExpLightCount",
    "finite": "ShExpNonFiniteLight",
    "unit": "ShExpLightNotUnit",
    "negative": "ShExpNegativeLightPower",
    "angle": "ShExpLightAngle",
}
_TYPES = {LIGHT_DIRECTIONS: "vector3f[]", LIGHT_POWERS: "color3f[]"}


def check_lights(prim: Usd.Prim) -> list[Finding]:
    """Findings on the prim's lights: wrong value types first, else every problem of their values."""
    arrays, found = {}, []
    for name, type_label in _TYPES.items():
        attr = prim.GetAttribute(name)
        value = attr.Get() if attr else None
        if value is not None and not isinstance(value, Vt.Vec3fArray):  # the resolved value, as a hand edit left it
            found.append(finding(ERRORS["count"], "error", prim, name,
                                 f"holds a {type(value).__name__}, expected {type_label}"))
        arrays[name] = np.asarray([] if value is None or found else value, dtype=np.float64).reshape(-1, 3)
    attr = prim.GetAttribute(LIGHT_ANGLES)
    angles = attr.Get() if attr else None
    if angles is not None and not isinstance(angles, Vt.FloatArray):
        found.append(finding(ERRORS["count"], "error", prim, LIGHT_ANGLES,
                             f"holds a {type(angles).__name__}, expected float[]"))
    if found:
        return found
    angles = np.asarray([] if angles is None else angles, dtype=np.float64)
    return [finding(ERRORS[kind], "error", prim, name, message)
            for kind, name, message in light_problems(arrays[LIGHT_DIRECTIONS], arrays[LIGHT_POWERS], angles)]


__all__ = ["ERRORS", "check_lights"]
