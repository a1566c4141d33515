"""The bake's output layer, authored at the Sdf level, and the probes it already holds.

:func:`write_layer` authors exactly what :func:`usd_shexp.usd.probe_io.write_probe`
would through a stage (``ShExpLightProbeAPI`` prepended to ``apiSchemas``,
the same attribute names, types, variability and ``colorSpace`` metadata),
but with Sdf specs inside one ``Sdf.ChangeBlock``: the Usd-level path
recomposes per attribute and takes minutes for thousands of probes.
Each probe prim also carries ``customData = {"usdShExp": {"fingerprint",
"chunk"}}`` (see :mod:`usd_shexp.usd.bake_journal`), what ``--incremental``
compares.  The layer is saved to a temporary file in the output folder and
renamed over the output.

:func:`read_baked` reads those probes back (for ``--incremental``).
"""

from __future__ import annotations

import os

import numpy as np
from pxr import Gf, Sdf, Vt

from .bake_journal import Baked
from .probe_io import (
    ALPHA_RANGE,
    CAPTURE,
    FIT_ERROR,
    FIT_SAMPLES,
    FIT_SEED,
    LIGHT_PROBE_API,
    MODEL_FALLBACKS,
    P,
    P_ATTENUATION,
    P_DEGREE,
    Q,
    Q_ATTENUATION,
    Q_DEGREE,
    T,
    T_ATTENUATION,
    T_DEGREE,
)
from ..probe import ShExpProbe

STAGE_METADATA = ("defaultPrim", "upAxis", "metersPerUnit", "startTimeCode", "endTimeCode", "timeCodesPerSecond", "framesPerSecond")
#: customData key of a probe prim's bake record.
RECORD_KEY = "usdShExp"
_UNKNOWN_FIT_ERROR = -1.0


def relative(path: str, start: str) -> str:
    """``path`` relative to the folder ``start``, ``./`` or ``../`` prefixed, with ``/``."""
    rel = os.path.relpath(path, start).replace(os.sep, "/")
    return rel if rel.startswith("../") else f"./{rel}"


def _attr(prim_spec, name: str, type_name, value, uniform: bool, color_space: str | None = None) -> None:
    variability = Sdf.VariabilityUniform if uniform else Sdf.VariabilityVarying
    spec = Sdf.AttributeSpec(prim_spec, name, type_name, variability, False)
    spec.default = value
    if color_space:
        spec.SetInfo("colorSpace", color_space)


def _author_probe(spec, probe: ShExpProbe, capture: str | None) -> None:
    vt = Sdf.ValueTypeNames
    fit_error = float(probe.fit_error)
    fit_error = _UNKNOWN_FIT_ERROR if np.isnan(fit_error) else fit_error
    _attr(spec, P_DEGREE, vt.Int, int(probe.p_degree), True)
    _attr(spec, Q_DEGREE, vt.Int, int(probe.q_degree), True)
    _attr(spec, P, vt.Color3fArray, Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(probe.p, np.float32)), False, probe.color_space)
    _attr(spec, Q, vt.Color3fArray, Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(probe.q, np.float32)), False, probe.color_space)
    _attr(spec, T_DEGREE, vt.Int, int(probe.t_degree), True)
    _attr(spec, T, vt.Color3fArray, Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(probe.t, np.float32)), False, probe.color_space)
    for name, c in zip((P_ATTENUATION, Q_ATTENUATION, T_ATTENUATION), probe.attenuation):
        _attr(spec, name, vt.Float, float(c), True)
    _attr(spec, ALPHA_RANGE, vt.Float2, Gf.Vec2f(*probe.alpha_range), True)
    _attr(spec, FIT_SAMPLES, vt.Int, int(probe.samples), True)
    _attr(spec, FIT_SEED, vt.Int64, int(probe.seed), True)
    _attr(spec, FIT_ERROR, vt.Double, fit_error, True)
    if capture is not None:
        _attr(spec, CAPTURE, vt.Asset, Sdf.AssetPath(capture), False)


def write_layer(stage_path: str, output: str, record: dict, probes: list[dict]) -> None:
    """Author the probe layer into a temporary file and rename it over ``output``.

    ``record``: ``customLayerData["usdShExp"]``; ``probes``: in prim order,
    dicts with ``path``, ``probe``, ``capture`` (relative asset path),
    ``fingerprint``, ``chunk``, and for generated probes ``local_position``
    (the ``xformOp:translate`` of a new ``def Xform``).
    """
    folder = os.path.dirname(output)
    ext = os.path.splitext(output)[1]
    tmp = os.path.join(folder, f".{os.path.basename(output)}.{os.getpid()}.tmp{ext}")
    source = Sdf.Layer.FindOrOpen(stage_path)
    layer = Sdf.Layer.CreateNew(tmp)
    try:
        layer.subLayerPaths.append(relative(os.path.abspath(stage_path), folder))
        for key in STAGE_METADATA:
            if source.pseudoRoot.HasInfo(key):
                layer.pseudoRoot.SetInfo(key, source.pseudoRoot.GetInfo(key))
        layer.customLayerData = {RECORD_KEY: record}
        schemas = Sdf.TokenListOp.Create(prependedItems=[LIGHT_PROBE_API])
        with Sdf.ChangeBlock():
            for item in probes:
                spec = Sdf.CreatePrimInLayer(layer, item["path"])
                if item.get("local_position") is not None:
                    spec.specifier = Sdf.SpecifierDef
                    spec.typeName = "Xform"
                    translate = Sdf.AttributeSpec(spec, "xformOp:translate", Sdf.ValueTypeNames.Double3)
                    translate.default = Gf.Vec3d(*item["local_position"])
                    order = Sdf.AttributeSpec(
                        spec, "xformOpOrder", Sdf.ValueTypeNames.TokenArray, Sdf.VariabilityUniform
                    )
                    order.default = Vt.TokenArray(["xformOp:translate"])
                spec.SetInfo("apiSchemas", schemas)
                spec.customData = {RECORD_KEY: {"fingerprint": item["fingerprint"], "chunk": item["chunk"]}}
                _author_probe(spec, item["probe"], item["capture"])
        if not layer.Save():
            raise OSError(f"{output}: USD could not save the layer")
        os.replace(tmp, output)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    existing = Sdf.Layer.Find(output)
    if existing is not None:
        existing.Reload()


def _value(spec, name: str):
    attr = spec.attributes.get(name) if spec else None
    return None if attr is None else attr.default


def _model_value(spec, name: str):
    """A model attribute added after the first release, else its schema fallback (talk's model)."""
    value = _value(spec, name)
    return MODEL_FALLBACKS[name] if value is None else value


def read_baked(output: str) -> dict[str, Baked]:
    """The probes of an earlier bake's layer ``output`` that carry a bake record, by prim path.

    A missing or unreadable layer, or a prim whose data is incomplete, gives
    nothing for it (an incremental rebake redoes those probes).
    """
    if not os.path.isfile(output):
        return {}
    try:
        layer = Sdf.Layer.OpenAsAnonymous(output)
    except Exception:
        return {}
    if layer is None:
        return {}
    found: dict[str, Baked] = {}
    specs = []
    layer.Traverse(Sdf.Path.absoluteRootPath, lambda p: specs.append(p) if p.IsPrimPath() else None)
    for path in specs:
        spec = layer.GetPrimAtPath(path)
        record = dict(spec.customData).get(RECORD_KEY)
        if not record or "fingerprint" not in record:
            continue
        try:
            p = np.asarray(_value(spec, P), dtype=np.float32).reshape(-1, 3)
            q = np.asarray(_value(spec, Q), dtype=np.float32).reshape(-1, 3)
            fit_error = float(_value(spec, FIT_ERROR))
            capture = _value(spec, CAPTURE)
            probe = ShExpProbe(
                p=p,
                q=q,
                p_degree=int(_value(spec, P_DEGREE)),
                q_degree=int(_value(spec, Q_DEGREE)),
                t=np.asarray(_value(spec, T) or [], dtype=np.float32).reshape(-1, 3),
                t_degree=int(_model_value(spec, T_DEGREE)),
                attenuation=tuple(float(_model_value(spec, n)) for n in (P_ATTENUATION, Q_ATTENUATION, T_ATTENUATION)),
                alpha_range=tuple(float(x) for x in _value(spec, ALPHA_RANGE)),
                color_space=str(spec.attributes[P].GetInfo("colorSpace")),
                samples=int(_value(spec, FIT_SAMPLES)),
                seed=int(_value(spec, FIT_SEED)),
                fit_error=float("nan") if fit_error < 0 else fit_error,
            )
        except (TypeError, ValueError, KeyError):
            continue
        found[str(path)] = Baked(str(path), record["fingerprint"], record.get("chunk", ""), probe, capture.path if capture else None)
    return found


__all__ = ["write_layer", "read_baked", "relative", "RECORD_KEY"]
