"""The write step: the bake's output layer, authored at the Sdf level, and the probes it already holds.

:func:`write_layer` authors exactly what :func:`usd_shexp.usd.probe_io.write_probe`
would through a stage (``ShExpLightProbeAPI`` prepended to ``apiSchemas``,
and :func:`author_spec`: the same attribute names,
types, variability and ``colorSpace`` metadata), but with Sdf specs inside
one ``Sdf.ChangeBlock``: the Usd-level path recomposes per attribute and
takes minutes for thousands of probes.  Each probe prim also carries
``customData = {"usdShExp": {"fingerprint", "chunk", "captureSha256"}}`` (see
:mod:`usd_shexp.usd.bake.journal`), what ``--incremental`` compares;
``captureSha256`` (the sha256 of the capture the probe was fitted from) is
what ``validate`` checks the capture file against.  The
layer (:func:`usd_shexp.usd.sublayer.new_sublayer`) is saved to a temporary
file in the output folder and renamed over the output
(:func:`usd_shexp.atomic_write.atomic_path`).

:func:`read_baked` reads those probes back (for ``--incremental``).

A probe as ``Sdf`` prim specs: :func:`author_spec` authors on an
``Sdf.PrimSpec`` exactly what :func:`usd_shexp.usd.probe_io.write_probe`
authors on a prim (the same :func:`~usd_shexp.usd.probe_io.probe_values`);
:func:`read_spec` reads a spec's own opinions back (no composition).
"""

from __future__ import annotations

import os

import numpy as np
from pxr import Gf, Sdf, Vt

from usd_shexp.atomic_write import atomic_path
from usd_shexp.model.probe import ShExpProbe
from usd_shexp.model.probe_lights import join_lights
from usd_shexp.usd.bake.journal import CAPTURE_DIGEST, Baked
from usd_shexp.usd.probe_io import (
    ALPHA_RANGE,
    CAPTURE,
    COLOR_ATTRIBUTES,
    FIT_ERROR,
    FIT_SAMPLES,
    FIT_SEED,
    LIGHT_PROBE_API,
    LIGHT_ANGLES,
    LIGHT_DIRECTIONS,
    LIGHT_POWERS,
    MODEL_FALLBACKS,
    P,
    P_ALPHA,
    P_ALPHA_DEGREES,
    P_ATTENUATION,
    P_DEGREE,
    Q,
    Q_ALPHA,
    Q_ALPHA_DEGREE,
    P_LOBE,
    Q_ATTENUATION,
    Q_DEGREE,
    T,
    T_ATTENUATION,
    T_DEGREE,
    probe_values,
)
from usd_shexp.usd.sublayer import (  # noqa: F401  (relative: part of this interface)
    STAGE_METADATA,
    new_sublayer,
    relative,
)

#: customData key of a probe prim's bake record.
RECORD_KEY = "usdShExp"


def write_layer(stage_path: str, output: str, record: dict, probes: list[Baked]) -> None:
    """Author the probe layer into a temporary file and rename it over ``output``.

    ``record``: ``customLayerData["usdShExp"]``; ``probes``: in prim order,
    each with its ``capture`` (relative asset path), fingerprints, and for
    a generated probe its ``local_position`` (the ``xformOp:translate`` of a
    new ``def Xform``).
    """
    with atomic_path(output) as tmp:
        layer = new_sublayer(tmp, stage_path, {RECORD_KEY: record}, final_path=output)
        if layer is None:
            raise OSError(f"{output}: USD could not create the layer")
        schemas = Sdf.TokenListOp.Create(prependedItems=[LIGHT_PROBE_API])
        with Sdf.ChangeBlock():
            for item in probes:
                spec = Sdf.CreatePrimInLayer(layer, item.path)
                if item.local_position is not None:
                    spec.specifier = Sdf.SpecifierDef
                    spec.typeName = "Xform"
                    translate = Sdf.AttributeSpec(spec, "xformOp:translate", Sdf.ValueTypeNames.Double3)
                    translate.default = Gf.Vec3d(*item.local_position)
                    order = Sdf.AttributeSpec(
                        spec, "xformOpOrder", Sdf.ValueTypeNames.TokenArray, Sdf.VariabilityUniform
                    )
                    order.default = Vt.TokenArray(["xformOp:translate"])
                spec.SetInfo("apiSchemas", schemas)
                record = {"fingerprint": item.fingerprint, "chunk": item.chunk}
                if item.capture_digest:
                    record[CAPTURE_DIGEST] = item.capture_digest
                spec.customData = {RECORD_KEY: record}
                author_spec(spec, item.probe, item.capture)
        if not layer.Save():
            raise OSError(f"{output}: USD could not save the layer")
        del layer
    existing = Sdf.Layer.Find(output)
    if existing is not None:
        existing.Reload()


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
            probe, capture = read_spec(spec)
        except (TypeError, ValueError, KeyError):
            continue
        found[str(path)] = Baked(str(path), record["fingerprint"], record.get("chunk", ""), probe, capture,
                                 capture_digest=record.get(CAPTURE_DIGEST))
    return found


def author_spec(spec, probe: ShExpProbe, capture: str | None = None) -> None:
    """Author on ``spec`` (an ``Sdf.PrimSpec``) the attributes :func:`write_probe` authors.

    Same names, types, variability and ``colorSpace`` metadata as
    :func:`write_probe`, from the same :func:`probe_values`; ``capture``
    (an asset path as it should be authored) replaces ``probe.extra``.  The
    caller adds ``ShExpLightProbeAPI`` to the spec's ``apiSchemas``.
    """
    extra = {} if capture is None else {"capture": capture}
    for name, type_name, value, variability, _ in probe_values(probe, spec, extra=extra):
        attr = Sdf.AttributeSpec(spec, name, type_name, variability, False)
        attr.default = Gf.Vec2f(*value) if type_name == Sdf.ValueTypeNames.Float2 else value
        if name in COLOR_ATTRIBUTES:
            attr.SetInfo("colorSpace", probe.color_space)


def _spec_value(spec, name: str):
    attr = spec.attributes.get(name) if spec else None
    return None if attr is None else attr.default


def _spec_lights(value) -> np.ndarray:
    """``(k, 7)`` lights from a spec's values (angles 0 where ``shexp:lightAngles`` is empty)."""
    arrays = [np.asarray(value(n) or [], dtype=np.float32).reshape(-1, 3) for n in (LIGHT_DIRECTIONS, LIGHT_POWERS)]
    return join_lights(*arrays, np.asarray(value(LIGHT_ANGLES) or [], dtype=np.float32).reshape(-1))


def read_spec(spec) -> tuple[ShExpProbe, str | None]:
    """``(probe, capture asset path or None)`` from an ``Sdf.PrimSpec`` :func:`author_spec` wrote.

    Reads the spec's own opinions only (no composition, no schema
    fallbacks but those of the model attributes and lights added after the
    first release).  Raises ``ValueError``/``TypeError``/``KeyError`` when a value is
    missing or malformed.
    """
    value = lambda name: _spec_value(spec, name)  # noqa: E731
    model = lambda name: MODEL_FALLBACKS[name] if value(name) is None else value(name)  # noqa: E731
    fit_error = float(value(FIT_ERROR))
    capture = value(CAPTURE)
    probe = ShExpProbe(
        p=np.asarray(value(P), dtype=np.float32).reshape(-1, 3),
        q=np.asarray(value(Q), dtype=np.float32).reshape(-1, 3),
        p_degree=int(value(P_DEGREE)),
        q_degree=int(value(Q_DEGREE)),
        t=np.asarray(value(T) or [], dtype=np.float32).reshape(-1, 3),
        t_degree=int(model(T_DEGREE)),
        lights=_spec_lights(value),
        p_alpha=np.asarray(value(P_ALPHA) or [], dtype=np.float32).reshape(-1, 3),
        p_alpha_degrees=tuple(int(d) for d in model(P_ALPHA_DEGREES)),
        q_alpha=np.asarray(value(Q_ALPHA) or [], dtype=np.float32).reshape(-1, 3),
        q_alpha_degree=int(model(Q_ALPHA_DEGREE)),
        attenuation=tuple(float(model(n)) for n in (P_ATTENUATION, Q_ATTENUATION, T_ATTENUATION)),
        p_lobe=tuple(float(x) for x in model(P_LOBE)),
        alpha_range=tuple(float(x) for x in value(ALPHA_RANGE)),
        color_space=str(spec.attributes[P].GetInfo("colorSpace")),
        samples=int(value(FIT_SAMPLES)),
        seed=int(value(FIT_SEED)),
        fit_error=float("nan") if fit_error < 0 else fit_error,
    )
    return probe, (capture.path if capture else None)


__all__ = ["write_layer", "read_baked", "author_spec", "read_spec", "relative", "RECORD_KEY", "CAPTURE_DIGEST"]
