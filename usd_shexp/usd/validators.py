"""usd-shexp's checks of a stage, as plain functions and as OpenUSD validators.

The checks of positions, files, volumes and domes live in
:mod:`usd_shexp.usd.validate.scene_checks`, registration in
:mod:`usd_shexp.usd.validate.registration`.  Every check is a plain function ``check(prim) -> list[Finding]`` (or
``check(stage, prims) -> list[Finding]`` for stage-wide ones), usable
directly (:func:`check_stage`, what ``usd-shexp validate`` falls back to) and
registered with ``UsdValidation`` as a Python validator plugin
(``plugins/shexpValidators/plugInfo.json``, plugin name
``usd_shexp.usd.validators``, keyword ``ShExp``), so ``usdchecker`` and
usdview's validation panel find them once ``PXR_PLUGINPATH_NAME`` includes
``usd_shexp.plugin_paths()``.  Plug loads a Python plugin by importing the
module its ``Name`` names; this module registers its task functions at import
(:func:`register_with_usd`, idempotent).

Error names are stable (CI may match on them); each finding names the prim
and, where one is at fault, the attribute.

======================================  ========  =================================================
error name                              severity  fires when
======================================  ========  =================================================
``ShExpApiNotXformable``                error     ``ShExpLightProbeAPI`` on a prim that is not Xformable
``ShExpNotBaked``                       warning   both coefficient arrays (P and Q) are empty
``ShExpCoefficientCount``               error     an array length does not match its degree [fix]
``ShExpNonFiniteCoefficient``           error     a coefficient is NaN or infinite
``ShExpInvalidAlphaRange``              error     not ``0 < lo < hi <= 1``
``ShExpModelConstant``                  error     a band attenuation is not finite and >= 0, or ``shexp:pLobe`` is out of range
``ShExpFloat32Range``                   error     exp(log PQ) over/underflows float32 (T, PQ T: overflow)
``ShExpFloat16Range``                   warning   ... over/underflows float16 (a half-float shader)
``ShExpLightCount``                     error     light directions and powers differ in length (or type)
``ShExpNonFiniteLight``                 error     a light direction or power is NaN or infinite
``ShExpLightNotUnit``                   error     a light direction is not unit (tolerance 1e-3)
``ShExpNegativeLightPower``             error     a light power component is negative
``ShExpLightAngle``                     error     a light's angular diameter is not in [0, 180] degrees
``ShExpNonFinitePosition``              error     the probe's world-space position is NaN or infinite
``ShExpUnresolvableCapture``            error     ``shexp:capture`` is authored but does not resolve
``ShExpDamagedCapture``                 error     ``shexp:capture`` resolves but does not read as an image
``ShExpCaptureNotFitted``               error     the capture's sha256 is not the one the bake recorded for the probe
``ShExpUnresolvableSplitSum``           error     ``shexp:legacySplitSum`` authored, not resolvable
``ShExpUnknownColorSpace``              error     the coefficients' or capture's colour space is unknown
``ShExpVolumeNotBoundable``             error     ``ShExpProbeVolumeAPI`` on a prim that is not Boundable
``ShExpVolumeEmptyBounds``              error     the volume's world-space bounds are empty
``ShExpVolumeInvalidSpacing``           error     a spacing component is not a positive number
``ShExpVolumeTooManyProbes``            error     the grid would hold more than ``maxProbes`` (or 100,000) probes
``ShExpDomeTextureUnreadable``          error     a DomeLight texture does not resolve or does not read
``ShExpDomeNotLatLong``                 warning   a DomeLight lat-long texture is not 2:1 (mapped by (u, v))
``ShExpProbeInsideGeometry``            error     (opt-in, ray casts) a probe sits inside geometry (back faces)
======================================  ========  =================================================

Shader range: ``exp(log PQ)`` (and the tail factor) must not over- or
underflow a shader's floats, :mod:`usd_shexp.usd.validate.shader_range` (the numbers;
probe lights are not exponentiated and do not count).  The light checks are
in :mod:`usd_shexp.usd.validate.light_checks`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from pxr import Sdf, Usd, Vt

from usd_shexp.envmap.colorspace import is_known
from usd_shexp.model.probe import WORKING_SPACE, ShExpProbe
from usd_shexp.usd.validate.findings import (  # noqa: F401  (part of this module's interface)
    SEVERITIES,
    Finding,
    applied,
    finding,
)
from usd_shexp.usd.probes import (  # noqa: F401  (probe_prims: part of this module's interface)
    _traverse,
    probe_prims,
)
from usd_shexp.usd.validate.scene_checks import (
    _int_value,
    check_api_target,
    check_assets,
    check_domes,
    check_inside_geometry,
    check_position,
    check_volume_grid,
    check_volume_target,
)
from usd_shexp.usd.validate.light_checks import ERRORS as LIGHT_ERRORS, check_lights
from usd_shexp.usd.validate.shader_range import (  # noqa: F401  (RANGE_RESOLUTION: re-exported)
    LOG_RANGE,
    RANGE_RESOLUTION,
    log_radiance_extent,
)
from usd_shexp.usd.validate.registration import register_checks
from usd_shexp.usd.probe_io import (
    ALPHA_RANGE,
    CAPTURE,
    LIGHT_POWERS,
    LIGHT_PROBE_API,
    P,
    P_DEGREE,
    Q,
    Q_DEGREE,
    VOLUME_API,
    VOLUME_MAX_PROBES,
    VOLUME_SPACING,
    ProbeDataError,
    model_constants,
    read_probe,
)

#: Plug's name for this plugin: the module Plug imports to load it.
PLUGIN_NAME = "usd_shexp.usd.validators"
#: Keyword of every default check (``usdchecker`` / ``ValidationContext([KEYWORD])``).
KEYWORD = "ShExp"
#: Keyword of the costly opt-in checks (ray casts).
GEOMETRY_KEYWORD = "ShExpGeometry"
#: TfType names of the schemas (what plugInfo's ``schemaTypes`` must name).
SCHEMA_TYPES = {LIGHT_PROBE_API: "UsdShExpShExpLightProbeAPI", VOLUME_API: "UsdShExpShExpProbeVolumeAPI"}


_finding = finding


# -- probe checks ----------------------------------------------------------------
def _wrong_types(prim) -> dict[str, str]:
    """Coefficient attributes whose value is not a ``color3f[]``: name -> the value's type.

    Checks the resolved value, not ``GetTypeName()``: for a schema attribute
    that reports the schema's type even where a hand-edited layer authored
    another.
    """
    out = {}
    for name in (P, Q):
        attr = prim.GetAttribute(name)
        value = attr.Get() if attr else None
        if value is not None and not isinstance(value, Vt.Vec3fArray):
            out[name] = type(value).__name__
    return out


def _coefficient_arrays(prim) -> dict[str, np.ndarray | None]:
    """The P and Q coefficient arrays as ``(N, 3)`` float64; None where missing or of another type."""
    wrong = _wrong_types(prim)
    out = {}
    for name in (P, Q):
        attr = prim.GetAttribute(name)
        value = attr.Get() if attr and name not in wrong else None
        out[name] = None if value is None else np.asarray(value, dtype=np.float64).reshape(-1, 3)
    return out


def is_baked(prim: Usd.Prim) -> bool:
    """False when the P and Q coefficient arrays are both empty or missing (authored but not baked yet)."""
    arrays = _coefficient_arrays(prim)
    return any(v is not None and len(v) for v in arrays.values()) or bool(_wrong_types(prim))


def degrees_from_lengths(p_len: int, q_len: int) -> tuple[int, int] | None:
    """``(p_degree, q_degree)`` that array lengths imply, or None if none does.

    ``p`` holds ``(Lp+1)^2`` entries and ``q`` ``(Lq+1)^2 - 1``.
    """
    lp, lq = math.isqrt(p_len), math.isqrt(q_len + 1)
    if p_len < 1 or lp * lp != p_len or lq * lq != q_len + 1 or lq < 1:
        return None
    return lp - 1, lq - 1


def check_coefficients(prim: Usd.Prim) -> list[Finding]:
    """Array types and lengths against the degrees; finite values; "not baked" when both are empty."""
    wrong = _wrong_types(prim)
    if wrong:
        return [
            _finding("ShExpCoefficientCount", "error", prim, name, f"holds a {kind}, expected color3f[]")
            for name, kind in wrong.items()
        ]
    if not is_baked(prim):
        return [
            _finding("ShExpNotBaked", "warning", prim, P, f"{P} and {Q} are empty: the probe is not baked (run usd-shexp bake)")
        ]
    arrays = _coefficient_arrays(prim)
    lengths = {k: (0 if v is None else len(v)) for k, v in arrays.items()}
    found = []
    degrees = {P: _int_value(prim, P_DEGREE), Q: _int_value(prim, Q_DEGREE)}
    fixable = degrees_from_lengths(lengths[P], lengths[Q]) is not None
    for name, degree_name, extra in ((P, P_DEGREE, 0), (Q, Q_DEGREE, 1)):
        degree = degrees[name]
        if degree is None or not 0 <= degree <= 32:
            found.append(
                _finding(
                    "ShExpCoefficientCount", "error", prim, degree_name,
                    f"SH degree must be an int in [0, 32], got {degree}", fixable,
                )
            )
            continue
        want = (degree + 1) ** 2 - extra
        if lengths[name] != want:
            found.append(
                _finding(
                    "ShExpCoefficientCount", "error", prim, name,
                    f"has {lengths[name]} entries, expected {want} for {degree_name} = {degree}"
                    + (" (--fix re-authors the degrees from the lengths)" if fixable else ""),
                    fixable,
                )
            )
    for name, arr in arrays.items():
        if arr is None or not len(arr):
            continue
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
        if bad.size:
            found.append(
                _finding(
                    "ShExpNonFiniteCoefficient", "error", prim, name,
                    f"{bad.size} entr{'y' if bad.size == 1 else 'ies'} hold NaN or inf (first at index {int(bad[0])})",
                )
            )
    return found


def _implied_degrees(prim) -> tuple[int, int] | None:
    """The degrees the prim's array lengths imply (:func:`degrees_from_lengths`), or None."""
    arrays = _coefficient_arrays(prim)
    return degrees_from_lengths(*(0 if arrays[k] is None else len(arrays[k]) for k in (P, Q)))


def fix_degrees(prim: Usd.Prim) -> bool:
    """Re-author the P and Q SH degrees from the array lengths (current edit target).

    Returns False (authoring nothing) when the lengths imply no degrees.
    """
    degrees = _implied_degrees(prim)
    if degrees is None:
        return False
    for name, degree in zip((P_DEGREE, Q_DEGREE), degrees):
        attr = prim.CreateAttribute(name, Sdf.ValueTypeNames.Int, False, Sdf.VariabilityUniform)
        if not attr.Set(int(degree)):
            return False
    return True


def _alpha_range(prim) -> tuple[float, float] | None:
    attr = prim.GetAttribute(ALPHA_RANGE)
    value = attr.Get() if attr else None
    try:
        return (float(value[0]), float(value[1])) if len(value) == 2 else None
    except (TypeError, ValueError):
        return None


def check_alpha_range(prim: Usd.Prim) -> list[Finding]:
    """``shexp:alphaRange`` must satisfy ``0 < lo < hi <= 1``."""
    rng = _alpha_range(prim)
    if rng is not None and all(math.isfinite(x) for x in rng) and 0.0 < rng[0] < rng[1] <= 1.0:
        return []
    return [
        _finding("ShExpInvalidAlphaRange", "error", prim, ALPHA_RANGE, f"must satisfy 0 < lo < hi <= 1, got {rng}")
    ]


def check_model_constants(prim: Usd.Prim) -> list[Finding]:
    """The band attenuation constants and P's lobe must be what the reader accepts (:func:`model_constants`)."""
    try:
        problems = model_constants(prim)[2]
    except ProbeDataError as exc:  # a value of the wrong type: the message names the attribute
        return [_finding("ShExpModelConstant", "error", prim, None, str(exc))]
    return [_finding("ShExpModelConstant", "error", prim, name, message) for _, name, message in problems]


def _probe_if_sound(prim) -> ShExpProbe | None:
    """The prim's probe (:func:`usd_shexp.usd.probe_io.read_probe`) when its arrays, degrees and range are sound,
    else None."""
    if check_coefficients(prim) or check_alpha_range(prim):
        return None
    try:
        return read_probe(prim)
    except ProbeDataError:
        return None


def check_shader_range(prim: Usd.Prim) -> list[Finding]:
    """``exp(log PQ)`` must stay inside float32 (error) and float16 (warning) shaders' range."""
    probe = _probe_if_sound(prim)
    if probe is None:
        return []
    lo, hi = log_radiance_extent(probe)
    found = []
    for dtype, name, severity in (("float32", "ShExpFloat32Range", "error"), ("float16", "ShExpFloat16Range", "warning")):
        tiny, huge = LOG_RANGE[dtype]
        problems = []
        if hi > huge:
            problems.append(f"overflows (its exponent reaches {hi:.4g} > {huge:.4g})")
        if lo < tiny:
            problems.append(f"underflows to zero (its exponent reaches {lo:.4g} < {tiny:.4g})")
        if problems:
            found.append(
                _finding(name, severity, prim, P, f"the reconstruction exp(log PQ) (or its tail factor T) {' and '.join(problems)} in a {dtype} shader")
            )
            break  # float32 out of range implies float16 out of range: report the worse once
    return found


def check_color_space(prim: Usd.Prim) -> list[Finding]:
    """The coefficients' colour space must be one OpenUSD knows (as :func:`write_probe` requires),
    and the capture's ``colorSpace`` one OpenColorIO can convert from.
    """
    found = []
    for name in (P, Q, LIGHT_POWERS):
        attr = prim.GetAttribute(name)
        if not attr:
            continue
        space = Usd.ColorSpaceAPI.ComputeColorSpaceName(attr, None) or WORKING_SPACE
        if not Usd.ColorSpaceAPI.IsValidColorSpaceName(prim, space, None):
            found.append(
                _finding(
                    "ShExpUnknownColorSpace", "error", prim, name,
                    f"unknown colour space {str(space)!r} (use an OpenUSD colour space such as {WORKING_SPACE}, "
                    "or define it with ColorSpaceDefinitionAPI)",
                )
            )
    attr = prim.GetAttribute(CAPTURE)
    space = attr.GetColorSpace() if attr else ""
    if space and not is_known(str(space)):
        found.append(
            _finding(
                "ShExpUnknownColorSpace", "error", prim, CAPTURE,
                f"unknown colour space {str(space)!r} for the capture (not known to OpenColorIO's built-in config)",
            )
        )
    return found


# -- the catalogue -------------------------------------------------------------------
@dataclass(frozen=True)
class Check:
    """One validator: plugInfo key ``name``, doc, the schema it applies to, what it reports, how to fix."""

    name: str
    doc: str
    schema: str | None  # LIGHT_PROBE_API, VOLUME_API, or None for a stage validator
    errors: tuple[str, ...]
    run: Callable
    fix: Callable[[Usd.Prim], bool] | None = None
    keyword: str = KEYWORD
    can_fix: Callable[[Usd.Prim], bool] | None = None  # whether ``fix`` would succeed on the prim
    fix_doc: str = ""  # what ``fix`` does (the UsdValidation fixer's description)

    @property
    def validator_name(self) -> str:
        return f"{PLUGIN_NAME}:{self.name}"


CHECKS: tuple[Check, ...] = (
    Check("ProbeApiTarget", "ShExpLightProbeAPI must be applied to an Xformable prim.", LIGHT_PROBE_API,
          ("ShExpApiNotXformable",), check_api_target),
    Check("ProbeCoefficients", "SHE coefficient arrays must match their SH degrees and be finite.", LIGHT_PROBE_API,
          ("ShExpNotBaked", "ShExpCoefficientCount", "ShExpNonFiniteCoefficient"), check_coefficients, fix_degrees,
          can_fix=lambda prim: _implied_degrees(prim) is not None,
          fix_doc=f"Re-author {P_DEGREE} and {Q_DEGREE} from the coefficient array lengths."),
    Check("ProbeAlphaRange", "shexp:alphaRange must satisfy 0 < lo < hi <= 1.", LIGHT_PROBE_API,
          ("ShExpInvalidAlphaRange",), check_alpha_range),
    Check("ProbeModelConstants", "Band attenuation constants must be finite and >= 0, shexp:pLobe in its ranges.",
          LIGHT_PROBE_API, ("ShExpModelConstant",), check_model_constants),
    Check("ProbeShaderRange", "The SHE reconstruction must not over- or underflow float32/float16 shaders.",
          LIGHT_PROBE_API, ("ShExpFloat32Range", "ShExpFloat16Range"), check_shader_range),
    Check("ProbeLights", "Probe lights: as many powers (and angles, unless none) as unit directions, finite, "
          "powers >= 0, angles in [0, 180] degrees.", LIGHT_PROBE_API,
          tuple(LIGHT_ERRORS.values()), check_lights),
    Check("ProbePosition", "A probe's world-space position must be finite.", LIGHT_PROBE_API,
          ("ShExpNonFinitePosition",), check_position),
    Check("ProbeAssets", "shexp:capture and shexp:legacySplitSum must resolve where authored; a capture must read.",
          LIGHT_PROBE_API, ("ShExpUnresolvableCapture", "ShExpDamagedCapture", "ShExpCaptureNotFitted",
                            "ShExpUnresolvableSplitSum"),
          check_assets),
    Check("ProbeColorSpace", "The coefficients' and the capture's colour spaces must be known.", LIGHT_PROBE_API,
          ("ShExpUnknownColorSpace",), check_color_space),
    Check("VolumeApiTarget", "ShExpProbeVolumeAPI must be applied to a Boundable prim.", VOLUME_API,
          ("ShExpVolumeNotBoundable",), check_volume_target),
    Check("VolumeGrid", "A probe volume needs non-empty bounds, positive spacing and a grid within maxProbes.",
          VOLUME_API, ("ShExpVolumeEmptyBounds", "ShExpVolumeInvalidSpacing", "ShExpVolumeTooManyProbes"),
          check_volume_grid),
    Check("DomeTexture", "A DomeLight texture must resolve and read; a lat-long should be 2:1.", None,
          ("ShExpDomeTextureUnreadable", "ShExpDomeNotLatLong"), check_domes),
    Check("ProbeInsideGeometry", "Probes must not sit inside geometry (back-face rule, ray casts; opt-in).", None,
          ("ShExpProbeInsideGeometry",), check_inside_geometry, keyword=GEOMETRY_KEYWORD),
)
FIXERS = {c.name: c.fix for c in CHECKS if c.fix}
ERROR_NAMES = tuple(e for c in CHECKS for e in c.errors)


def _stamped(check: Check, findings: list[Finding]) -> list[Finding]:
    return [Finding(**{**f.to_dict(), "validator": check.validator_name}) for f in findings]


def check_stage(stage: Usd.Stage, geometry: bool = False) -> list[Finding]:
    """Run every check directly (no UsdValidation registry); ``geometry`` adds the ray-cast check."""
    found = []
    for prim in _traverse(stage):
        for check in CHECKS:
            if check.schema and applied(prim, check.schema):
                found += _stamped(check, check.run(prim))
    for check in CHECKS:
        if check.schema is None and (check.keyword == KEYWORD or geometry):
            found += _stamped(check, check.run(stage))
    return found


def apply_fixes(stage: Usd.Stage, findings: list[Finding]) -> list[Finding]:
    """Apply the fixer of every fixable finding at the stage's edit target; returns those fixed."""
    fixed, done = [], set()
    by_validator = {c.validator_name: c for c in CHECKS}
    for f in findings:
        check = by_validator.get(f.validator)
        if not (f.fixable and check and check.fix) or (check.name, f.prim) in done:
            continue
        done.add((check.name, f.prim))
        if check.fix(stage.GetPrimAtPath(f.prim)):
            fixed.append(f)
    return fixed


def register_with_usd() -> list[str]:
    """Register :data:`CHECKS` with ``UsdValidation`` (:func:`usd_shexp.usd.validate.registration.register_checks`)."""
    return register_checks(CHECKS)


register_with_usd()

__all__ = [
    "Finding", "Check", "CHECKS", "ERROR_NAMES", "PLUGIN_NAME", "KEYWORD", "GEOMETRY_KEYWORD", "SCHEMA_TYPES",
    "check_stage", "probe_prims", "apply_fixes", "register_with_usd", "degrees_from_lengths", "log_radiance_extent",
]
