"""A `ShExpProbe` on a prim: ``ShExpLightProbeAPI`` (schemas/usdShExp/schema.usda).

:func:`write_probe` applies the API and authors every value the probe has,
fallbacks included, so a layer stays readable as plain attributes where the
schema plugin is not loaded.  :func:`read_probe` reads it back bit-identically
(coefficients are ``color3f[]``, i.e. float32 both in the probe and in USD) and
checks what a renderer relies on: array lengths against the degrees, finite
coefficients, ``0 < lo < hi <= 1``, sound lights (:func:`light_problems`).
Any problem is a :class:`ProbeDataError` naming the prim and the attribute.

Where `ShExpProbe` fields go (attribute, type):

* ``p_degree``, ``q_degree``, ``t_degree``: ``shexp:pDegree``, ``shexp:qDegree``,
  ``shexp:tDegree`` (fallback -1: no tail), uniform int
* ``p`` ``(P, 3)``, ``q`` ``(Q, 3)``, ``t`` ``(T, 3)``: ``shexp:p``, ``shexp:q``,
  ``shexp:t`` (fallback []), color3f[]
* ``lights`` ``(k, 7)``: ``[:, :3]`` (unit directions toward the lights, stage frame)
  ``shexp:lightDirections``, vector3f[], ``[:, 3:6]`` (RGB powers, radiance x sr)
  ``shexp:lightPowers``, color3f[] (fallback [] each: no lights, k = 0), and ``[:, 6]``
  (angular diameters, degrees) ``shexp:lightAngles``, float[] (fallback []: every light
  a point light, angle 0, as probes baked before the lights had an angle)
* ``p_alpha_degrees``, ``q_alpha_degree``, ``p_alpha``, ``q_alpha``: ``shexp:pAlphaDegrees`` (uniform int[],
  fallback []), ``shexp:qAlphaDegree`` (uniform int, fallback -1), ``shexp:pAlpha``, ``shexp:qAlpha`` (color3f[])
* ``attenuation`` ``(c_p, c_q, c_t)``: ``shexp:pAttenuation``, ``shexp:qAttenuation``,
  ``shexp:tAttenuation``, uniform float (fallback 0.5, the talk's model)
* ``p_lobe`` ``(kappa, e, beta, f)``: ``shexp:pLobe``, uniform float4 (fallback (0, 1, 0, 1): none)
* ``alpha_range``: ``shexp:alphaRange``, uniform float2
* ``color_space``: ``colorSpace`` metadata of ``shexp:p``, ``shexp:q``, ``shexp:t``
  and ``shexp:lightPowers`` (read back as USD resolves it: the metadata, else ColorSpaceAPI, else
  lin_rec709_scene)
* ``samples``, ``seed``, ``fit_error`` (NaN: unknown): ``shexp:fit:samples``, ``shexp:fit:seed``,
  ``shexp:fit:error`` (-1: unknown), uniform int, int64, double
* ``extra["capture"]``, ``extra["influence_radius"]``, ``extra["legacy_split_sum"]``: ``shexp:capture``
  (asset), ``shexp:influenceRadius`` (uniform float), ``shexp:legacySplitSum`` (asset)

Asset paths are stored and read back as authored (not resolved).  Other
``extra`` keys are not stored on the prim.  ``alpha_range`` is float32 in USD:
it reads back exactly when its values are float32 numbers (0.25 and 1 are).
"""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
from pxr import Gf, Sdf, Usd, Vt

from usd_shexp.plugins import register_plugins
from usd_shexp.model.p_lobe import NO_LOBE, lobe_problem, rounded
from usd_shexp.model.probe import WORKING_SPACE, ShExpProbe, alpha_term_counts
from usd_shexp.model.probe_lights import as_rows, join_lights
from usd_shexp.model.sh import num_coefficients

# -- schema tokens (shared with the bake and the validator) ------------------
LIGHT_PROBE_API = "ShExpLightProbeAPI"
VOLUME_API = "ShExpProbeVolumeAPI"
P_DEGREE = "shexp:pDegree"
Q_DEGREE = "shexp:qDegree"
P = "shexp:p"
Q = "shexp:q"
T_DEGREE = "shexp:tDegree"
T = "shexp:t"
P_ATTENUATION = "shexp:pAttenuation"
Q_ATTENUATION = "shexp:qAttenuation"
T_ATTENUATION = "shexp:tAttenuation"
LIGHT_DIRECTIONS = "shexp:lightDirections"
LIGHT_POWERS = "shexp:lightPowers"
LIGHT_ANGLES = "shexp:lightAngles"
P_ALPHA_DEGREES = "shexp:pAlphaDegrees"
P_ALPHA = "shexp:pAlpha"
Q_ALPHA_DEGREE = "shexp:qAlphaDegree"
Q_ALPHA = "shexp:qAlpha"
P_LOBE = "shexp:pLobe"
#: Fallbacks of the model attributes added after the first release (probes baked before read as the talk's model).
MODEL_FALLBACKS = {T_DEGREE: -1, P_ATTENUATION: 0.5, Q_ATTENUATION: 0.5, T_ATTENUATION: 0.5, P_ALPHA_DEGREES: (),
                   Q_ALPHA_DEGREE: -1, P_LOBE: NO_LOBE}
ALPHA_RANGE = "shexp:alphaRange"
CAPTURE = "shexp:capture"
FIT_SAMPLES = "shexp:fit:samples"
FIT_SEED = "shexp:fit:seed"
FIT_ERROR = "shexp:fit:error"
INFLUENCE_RADIUS = "shexp:influenceRadius"
LEGACY_SPLIT_SUM = "shexp:legacySplitSum"
VOLUME_SPACING = "shexp:volume:spacing"
VOLUME_CLEARANCE = "shexp:volume:clearance"
VOLUME_MAX_PROBES = "shexp:volume:maxProbes"

#: The same tokens as one namespace: ``names.P``, ``names.VOLUME_SPACING``, ...
names = SimpleNamespace(
    **{k: v for k, v in dict(globals()).items() if k.isupper() and isinstance(v, str) and v.startswith(("shexp:", "ShExp"))}
)

#: ``extra`` keys of a `ShExpProbe` that live on the prim, and their attributes.
EXTRA_ATTRIBUTES = {
    "capture": (CAPTURE, Sdf.ValueTypeNames.Asset, Sdf.VariabilityVarying),
    "influence_radius": (INFLUENCE_RADIUS, Sdf.ValueTypeNames.Float, Sdf.VariabilityUniform),
    "legacy_split_sum": (LEGACY_SPLIT_SUM, Sdf.ValueTypeNames.Asset, Sdf.VariabilityVarying),
}

_INT32, _INT64 = (-(2**31), 2**31 - 1), (-(2**63), 2**63 - 1)
_UNKNOWN_FIT_ERROR = -1.0
#: Largest ``| |d| - 1 |`` of a light direction (as `ShExpProbe` requires).
UNIT_TOLERANCE = 1e-3
#: Attributes that carry the coefficients' ``colorSpace`` metadata.
COLOR_ATTRIBUTES = (P, Q, T, P_ALPHA, Q_ALPHA, LIGHT_POWERS)


class ProbeDataError(ValueError):
    """A probe prim's data is missing or invalid; the message names prim and attribute."""


def _where(prim, name: str) -> str:
    """``<path>.name`` of a ``Usd.Prim`` or an ``Sdf.PrimSpec``."""
    return f"<{prim.GetPath() if hasattr(prim, 'GetPath') else prim.path}>.{name}"


# -- writing -------------------------------------------------------------------
def _require_schema() -> None:
    """The schema must be registered to apply it; if it is not, say how to fix it."""
    if Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(LIGHT_PROBE_API) is None:
        register_plugins()  # succeeds, or raises PluginRegistrationError with the fix


def _checked_int(prim, name: str, value: int, bounds: tuple[int, int]) -> int:
    value = int(value)
    if not bounds[0] <= value <= bounds[1]:
        raise ProbeDataError(f"{_where(prim, name)}: {value} is outside [{bounds[0]}, {bounds[1]}]")
    return value


def light_problems(directions: np.ndarray, powers: np.ndarray, angles=()) -> list[tuple[str, str, str]]:
    """What is wrong with a probe's lights: ``[(kind, attribute, message)]``, empty when nothing.

    ``directions (k, 3)``, ``powers (k', 3)``, ``angles (k'',)`` (empty: all
    point lights).  Kinds: ``"count"`` (k != k', or k'' neither 0 nor k),
    ``"finite"`` (NaN or inf), ``"unit"`` (``| |d| - 1 | > UNIT_TOLERANCE``),
    ``"negative"`` (a power component < 0), ``"angle"`` (an angular diameter
    outside [0, 180] degrees).  Shared by the reader, the writer and the
    validators.
    """
    directions = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
    powers = np.asarray(powers, dtype=np.float64).reshape(-1, 3)
    angles = np.asarray(angles, dtype=np.float64).reshape(-1)
    if len(directions) != len(powers):
        return [("count", LIGHT_POWERS, f"has {len(powers)} entries, {LIGHT_DIRECTIONS} has {len(directions)} "
                 "(one power per light direction)")]
    if len(angles) not in (0, len(directions)):
        return [("count", LIGHT_ANGLES, f"has {len(angles)} entries, {LIGHT_DIRECTIONS} has {len(directions)} "
                 "(one angle per light, or none: point lights)")]
    found = []
    with np.errstate(invalid="ignore"):
        bad = np.flatnonzero(~(np.isfinite(angles) & (angles >= 0.0) & (angles <= 180.0)))
    if bad.size:
        found.append(("angle", LIGHT_ANGLES, f"light {int(bad[0])} has angle {angles[bad[0]]:.6g}, expected an "
                      "angular diameter in [0, 180] degrees"))
    for name, arr in ((LIGHT_DIRECTIONS, directions), (LIGHT_POWERS, powers)):
        bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
        if bad.size:
            found.append(("finite", name, f"non-finite value (NaN or inf) at light {int(bad[0])}"))
    with np.errstate(invalid="ignore"):
        norms = np.linalg.norm(directions, axis=1)
        bad = np.flatnonzero(np.isfinite(norms) & ~(np.abs(norms - 1.0) <= UNIT_TOLERANCE))
        if bad.size:
            found.append(("unit", LIGHT_DIRECTIONS, f"light {int(bad[0])} has length {norms[bad[0]]:.6g}, "
                          f"expected a unit vector (within {UNIT_TOLERANCE:g})"))
        bad = np.flatnonzero((powers < 0.0).any(axis=1))
        if bad.size:
            found.append(("negative", LIGHT_POWERS, f"light {int(bad[0])} has a negative power "
                          f"{powers[bad[0]].tolist()} (powers must be >= 0)"))
    return found


def _checked_lights(prim, lights: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(directions, powers, angles)`` of ``lights (k, 7)`` as contiguous float32; :class:`ProbeDataError` if unsound."""
    lights = as_rows(lights)
    directions, powers = np.ascontiguousarray(lights[:, :3]), np.ascontiguousarray(lights[:, 3:6])
    angles = np.ascontiguousarray(lights[:, 6])
    _refuse(prim, light_problems(directions, powers, angles))
    return directions, powers, angles


def _refuse(prim, problems: list[tuple[str, str, str]]) -> None:
    """Raise :class:`ProbeDataError` for the first of ``problems`` (:func:`light_problems`, :func:`model_constants`), if any."""
    if problems:
        raise ProbeDataError(f"{_where(prim, problems[0][1])}: {problems[0][2]}")


def probe_values(probe: ShExpProbe, prim, time=Usd.TimeCode.Default(), extra: dict | None = None) -> list[tuple]:
    """What :func:`write_probe` authors: ``[(name, type, value, variability, time)]``, checked.

    ``prim`` (a ``Usd.Prim`` or ``Sdf.PrimSpec``) only names the place in
    errors; ``extra`` replaces ``probe.extra`` for the optional attributes.
    Raises :class:`ProbeDataError` for a value USD cannot hold.
    """
    extra = probe.extra if extra is None else extra
    fit_error = float(probe.fit_error)
    if math.isnan(fit_error):
        fit_error = _UNKNOWN_FIT_ERROR
    elif not (math.isfinite(fit_error) and fit_error >= 0.0):
        raise ProbeDataError(f"{_where(prim, FIT_ERROR)}: fit error must be finite and >= 0 (or NaN), got {fit_error}")
    vt, uniform, varying = Sdf.ValueTypeNames, Sdf.VariabilityUniform, Sdf.VariabilityVarying
    default = Usd.TimeCode.Default()
    directions, powers, angles = _checked_lights(prim, probe.lights)
    values = [  # (name, type, value, variability, time)
        (P_DEGREE, vt.Int, _checked_int(prim, P_DEGREE, probe.p_degree, _INT32), uniform, default),
        (Q_DEGREE, vt.Int, _checked_int(prim, Q_DEGREE, probe.q_degree, _INT32), uniform, default),
        (P, vt.Color3fArray, Vt.Vec3fArray.FromNumpy(probe.p), varying, time),
        (Q, vt.Color3fArray, Vt.Vec3fArray.FromNumpy(probe.q), varying, time),
        (T_DEGREE, vt.Int, _checked_int(prim, T_DEGREE, probe.t_degree, (-1, 32)), uniform, default),
        (T, vt.Color3fArray, Vt.Vec3fArray.FromNumpy(probe.t), varying, time),
        (P_ALPHA_DEGREES, vt.IntArray, Vt.IntArray([_checked_int(prim, P_ALPHA_DEGREES, d, (0, 32))
                                                    for d in probe.p_alpha_degrees]), uniform, default),
        (P_ALPHA, vt.Color3fArray, Vt.Vec3fArray.FromNumpy(probe.p_alpha), varying, time),
        (Q_ALPHA_DEGREE, vt.Int, _checked_int(prim, Q_ALPHA_DEGREE, probe.q_alpha_degree, (-1, 32)), uniform, default),
        (Q_ALPHA, vt.Color3fArray, Vt.Vec3fArray.FromNumpy(probe.q_alpha), varying, time),
        (LIGHT_DIRECTIONS, vt.Vector3fArray, Vt.Vec3fArray.FromNumpy(directions), varying, time),
        (LIGHT_POWERS, vt.Color3fArray, Vt.Vec3fArray.FromNumpy(powers), varying, time),
        (LIGHT_ANGLES, vt.FloatArray, Vt.FloatArray.FromNumpy(angles), varying, time),
        (P_ATTENUATION, vt.Float, float(probe.attenuation[0]), uniform, default),
        (Q_ATTENUATION, vt.Float, float(probe.attenuation[1]), uniform, default),
        (T_ATTENUATION, vt.Float, float(probe.attenuation[2]), uniform, default),
        (P_LOBE, vt.Float4, probe.p_lobe, uniform, default),
        (ALPHA_RANGE, vt.Float2, probe.alpha_range, uniform, default),
        (FIT_SAMPLES, vt.Int, _checked_int(prim, FIT_SAMPLES, probe.samples, (0, _INT32[1])), uniform, default),
        (FIT_SEED, vt.Int64, _checked_int(prim, FIT_SEED, probe.seed, _INT64), uniform, default),
        (FIT_ERROR, vt.Double, fit_error, uniform, default),
    ]
    for key, (name, type_name, variability) in EXTRA_ATTRIBUTES.items():
        if key not in extra:
            continue
        value = extra[key]
        if type_name == vt.Asset:
            value = Sdf.AssetPath(str(value))
        else:
            value = float(value)
            if not (math.isfinite(value) and value >= 0.0):
                raise ProbeDataError(f"{_where(prim, name)}: must be finite and >= 0, got {value!r}")
        values.append((name, type_name, value, variability, default))

    return values


def write_probe(probe: ShExpProbe, prim, time=Usd.TimeCode.Default()) -> None:
    """Apply ``ShExpLightProbeAPI`` to ``prim`` (an Xformable) and author ``probe``.

    Coefficients are authored at ``time`` (default time unless given), the
    rest as uniform values; the colour space goes into the ``colorSpace``
    metadata of ``shexp:p`` and ``shexp:q``.  Optional attributes the probe
    does not carry in ``extra`` are left as they are (a capture authored as
    the bake's input stays).  Everything is checked before anything is
    authored, so a refused probe leaves the prim untouched.
    """
    _require_schema()
    can_apply = prim.CanApplyAPI(LIGHT_PROBE_API)
    if not can_apply:
        raise ProbeDataError(f"<{prim.GetPath()}>: cannot apply {LIGHT_PROBE_API}: {can_apply.whyNot}")
    if not Usd.ColorSpaceAPI.IsValidColorSpaceName(prim, probe.color_space, None):
        raise ProbeDataError(
            f"{_where(prim, P)}: unknown colour space {probe.color_space!r} "
            "(use an OpenUSD colour space name such as lin_rec709_scene, or define it with ColorSpaceDefinitionAPI)"
        )
    values = probe_values(probe, prim, time)

    if not prim.ApplyAPI(LIGHT_PROBE_API):
        raise ProbeDataError(f"<{prim.GetPath()}>: could not apply {LIGHT_PROBE_API} (is the edit target writable?)")
    for name, type_name, value, variability, at in values:
        attr = prim.CreateAttribute(name, type_name, False, variability)
        if not attr.Set(value, at):
            raise ProbeDataError(f"{_where(prim, name)}: USD refused the value {value!r}")
        if name in COLOR_ATTRIBUTES:
            attr.SetColorSpace(probe.color_space)


# -- reading -------------------------------------------------------------------
def _value(prim, name: str, type_name, time, required: bool = True):
    """The attribute's value (authored or schema fallback), type-checked.

    Returns None for an optional attribute with no value.
    """
    attr = prim.GetAttribute(name)
    if not attr or not attr.HasValue():
        if required:
            raise ProbeDataError(f"{_where(prim, name)}: no value (author it, or load usd-shexp's schema plugin)")
        return None
    # With the schema loaded, GetTypeName() is the schema's type whatever a layer says: check each spec.
    for spec in [attr] + list(attr.GetPropertyStack(time)):
        got = spec.GetTypeName() if spec is attr else spec.typeName
        if got.type != type_name.type:
            where = "" if spec is attr else f" in @{spec.layer.identifier}@"
            raise ProbeDataError(f"{_where(prim, name)}: has type {got}{where}, expected {type_name}")
    return attr.Get(time)


def _coefficients(prim, name: str, count: int, degree_name: str, degree: int, time) -> np.ndarray:
    value = _value(prim, name, Sdf.ValueTypeNames.Color3fArray, time)
    arr = np.asarray(value, dtype=np.float32).reshape(-1, 3)
    if arr.shape[0] != count:
        raise ProbeDataError(
            f"{_where(prim, name)}: has {arr.shape[0]} entries, expected {count} for {degree_name} = {degree}"
            + (" (the probe is not baked)" if arr.shape[0] == 0 else "")
        )
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        raise ProbeDataError(f"{_where(prim, name)}: non-finite coefficient (NaN or inf) at entry {int(bad[0])}")
    return arr


def _degree(prim, name: str) -> int:
    degree = int(_value(prim, name, Sdf.ValueTypeNames.Int, Usd.TimeCode.Default()))
    if not 0 <= degree <= 32:
        raise ProbeDataError(f"{_where(prim, name)}: SH degree must be in [0, 32], got {degree}")
    return degree


def _model_value(prim, name: str, type_name):
    """A model attribute added after the first release: its value, else its schema fallback."""
    value = _value(prim, name, type_name, Usd.TimeCode.Default(), required=False)
    return MODEL_FALLBACKS[name] if value is None else value


def _tail(prim, time) -> tuple[int, np.ndarray]:
    """``(t_degree, t)``: -1 and an empty array for a probe without a tail block."""
    t_degree = int(_model_value(prim, T_DEGREE, Sdf.ValueTypeNames.Int))
    if t_degree == -1:
        attr = prim.GetAttribute(T)
        if attr and attr.HasValue():
            _coefficients(prim, T, 0, T_DEGREE, t_degree, time)  # must be empty
        return t_degree, np.zeros((0, 3), dtype=np.float32)
    if not 0 <= t_degree <= 32:
        raise ProbeDataError(f"{_where(prim, T_DEGREE)}: must be -1 (no tail) or an SH degree in [0, 32], got {t_degree}")
    return t_degree, _coefficients(prim, T, num_coefficients(t_degree), T_DEGREE, t_degree, time)


def _alpha_terms(prim, time) -> tuple[tuple[int, ...], np.ndarray, int, np.ndarray]:
    """``(p_alpha_degrees, p_alpha, q_alpha_degree, q_alpha)``; ``()``, -1 and empty arrays where none."""
    p_degrees = tuple(int(d) for d in _model_value(prim, P_ALPHA_DEGREES, Sdf.ValueTypeNames.IntArray))
    if any(not 0 <= d <= 32 for d in p_degrees):
        raise ProbeDataError(f"{_where(prim, P_ALPHA_DEGREES)}: every entry must be an SH degree in [0, 32], "
                             f"got {list(p_degrees)}")
    q_degree = int(_model_value(prim, Q_ALPHA_DEGREE, Sdf.ValueTypeNames.Int))
    if q_degree != -1 and not 1 <= q_degree <= 32:
        raise ProbeDataError(f"{_where(prim, Q_ALPHA_DEGREE)}: must be -1 (no alpha term) or an SH degree in "
                             f"[1, 32], got {q_degree}")
    (n_pa, n_qa), empty = alpha_term_counts(p_degrees, q_degree), np.zeros((0, 3), np.float32)
    authored = lambda name: bool(prim.GetAttribute(name)) and prim.GetAttribute(name).HasValue()  # noqa: E731
    p_alpha = (_coefficients(prim, P_ALPHA, n_pa, P_ALPHA_DEGREES, list(p_degrees), time)
               if n_pa or authored(P_ALPHA) else empty)
    q_alpha = (_coefficients(prim, Q_ALPHA, n_qa, Q_ALPHA_DEGREE, q_degree, time)
               if n_qa or authored(Q_ALPHA) else empty)
    return p_degrees, p_alpha, q_degree, q_alpha


def model_constants(prim) -> tuple[tuple[float, float, float], tuple, list[tuple[str, str, str]]]:
    """``((c_p, c_q, c_t), p_lobe, problems)`` (fallbacks 0.5 each, no lobe); ``problems`` as :func:`light_problems`'
    (kind ``"constant"``): a constant not finite and >= 0, an unsound ``p_lobe`` (:func:`usd_shexp.model.p_lobe.lobe_problem`)."""
    names = (P_ATTENUATION, Q_ATTENUATION, T_ATTENUATION)
    values = tuple(float(_model_value(prim, name, Sdf.ValueTypeNames.Float)) for name in names)
    problems = [("constant", name, f"band attenuation constant must be finite and >= 0, got {c}")
                for name, c in zip(names, values) if not (math.isfinite(c) and c >= 0.0)]
    lobe = rounded(float(x) for x in _model_value(prim, P_LOBE, Sdf.ValueTypeNames.Float4))
    problems += [("constant", P_LOBE, lobe_problem(lobe))] if lobe_problem(lobe) else []
    return values, lobe, problems


def read_lights(prim, time=Usd.TimeCode.Default()) -> np.ndarray:
    """The prim's lights ``(k, 7)`` float32 (``k = 0`` where none are authored; angle 0 where
    ``shexp:lightAngles`` is empty); :class:`ProbeDataError` if unsound."""
    arrays = []
    for name, type_name in ((LIGHT_DIRECTIONS, Sdf.ValueTypeNames.Vector3fArray), (LIGHT_POWERS, Sdf.ValueTypeNames.Color3fArray)):
        value = _value(prim, name, type_name, time, required=False)
        arrays.append(np.asarray([] if value is None else value, dtype=np.float32).reshape(-1, 3))
    value = _value(prim, LIGHT_ANGLES, Sdf.ValueTypeNames.FloatArray, time, required=False)
    angles = np.asarray([] if value is None else value, dtype=np.float32).reshape(-1)
    _refuse(prim, light_problems(*arrays, angles))
    return join_lights(*arrays, angles)


def _color_space(prim, lights: bool = False) -> str:
    """The colour space of ``shexp:p``; ``shexp:q`` (and ``shexp:lightPowers`` when ``lights``) must agree."""
    spaces = {name: Usd.ColorSpaceAPI.ComputeColorSpaceName(prim.GetAttribute(name), None) or WORKING_SPACE
              for name in (P, Q) + ((LIGHT_POWERS,) if lights else ())}
    for name, space in spaces.items():
        if space != spaces[P]:
            raise ProbeDataError(f"{_where(prim, name)}: colour space {space!r} differs from {P}'s {spaces[P]!r}")
    return spaces[P]


def read_probe(prim, time=Usd.TimeCode.Default()) -> ShExpProbe:
    """Read the `ShExpProbe` authored on ``prim`` (see the module doc for the mapping).

    Raises :class:`ProbeDataError` when the API is not applied, a required
    value is missing or has the wrong type, an array's length does not match
    its degree, a coefficient is not finite, the alpha range is not
    ``0 < lo < hi <= 1``, or the lights are unsound (:func:`light_problems`).  Works without the schema plugin when the values
    are authored (which :func:`write_probe` guarantees).
    """
    if not prim:
        raise ProbeDataError(f"cannot read a probe from an {prim!r} (is its stage still open?)")
    if LIGHT_PROBE_API not in prim.GetPrimTypeInfo().GetAppliedAPISchemas():
        raise ProbeDataError(f"<{prim.GetPath()}>: {LIGHT_PROBE_API} is not applied")
    vt, default = Sdf.ValueTypeNames, Usd.TimeCode.Default()
    p_degree, q_degree = _degree(prim, P_DEGREE), _degree(prim, Q_DEGREE)
    p = _coefficients(prim, P, num_coefficients(p_degree), P_DEGREE, p_degree, time)
    q = _coefficients(prim, Q, num_coefficients(q_degree) - 1, Q_DEGREE, q_degree, time)
    t_degree, t = _tail(prim, time)
    p_alpha_degrees, p_alpha, q_alpha_degree, q_alpha = _alpha_terms(prim, time)
    lights = read_lights(prim, time)
    attenuation, p_lobe, problems = model_constants(prim)
    _refuse(prim, problems)
    lo, hi = (float(x) for x in _value(prim, ALPHA_RANGE, vt.Float2, default))
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo < hi <= 1.0):
        raise ProbeDataError(f"{_where(prim, ALPHA_RANGE)}: must satisfy 0 < lo < hi <= 1, got ({lo}, {hi})")
    samples = _value(prim, FIT_SAMPLES, vt.Int, default, required=False) or 0
    if samples < 0:
        raise ProbeDataError(f"{_where(prim, FIT_SAMPLES)}: sample count must be >= 0, got {samples}")
    seed = _value(prim, FIT_SEED, vt.Int64, default, required=False) or 0
    fit_error = _value(prim, FIT_ERROR, vt.Double, default, required=False)
    if fit_error is None or fit_error < 0.0:
        fit_error = float("nan")
    elif not math.isfinite(fit_error):
        raise ProbeDataError(f"{_where(prim, FIT_ERROR)}: must be finite (negative for unknown), got {fit_error}")
    extra = {}
    for key, (name, type_name, _) in EXTRA_ATTRIBUTES.items():
        attr = prim.GetAttribute(name)
        if attr and attr.HasAuthoredValue():
            value = _value(prim, name, type_name, default)
            if type_name != vt.Asset and not (math.isfinite(value) and value >= 0.0):
                raise ProbeDataError(f"{_where(prim, name)}: must be finite and >= 0, got {value}")
            extra[key] = value.path if type_name == vt.Asset else float(value)
    return ShExpProbe(
        p=p, q=q, p_degree=p_degree, q_degree=q_degree, alpha_range=(lo, hi),
        color_space=_color_space(prim, lights=len(lights) > 0),
        samples=int(samples),
        seed=int(seed),
        fit_error=float(fit_error),
        extra=extra,
        attenuation=attenuation,
        p_lobe=p_lobe,
        t=t,
        t_degree=t_degree,
        lights=lights,
        p_alpha=p_alpha,
        p_alpha_degrees=p_alpha_degrees,
        q_alpha=q_alpha,
        q_alpha_degree=q_alpha_degree,
    )
