"""The bake's output layer, authored at the Sdf level, and the probes it already holds.

:func:`write_layer` authors exactly what :func:`usd_shexp.usd.probe_io.write_probe`
would through a stage (``ShExpLightProbeAPI`` prepended to ``apiSchemas``,
and :func:`usd_shexp.usd.bake.probe_specs.author_spec`: the same attribute names,
types, variability and ``colorSpace`` metadata), but with Sdf specs inside
one ``Sdf.ChangeBlock``: the Usd-level path recomposes per attribute and
takes minutes for thousands of probes.  Each probe prim also carries
``customData = {"usdShExp": {"fingerprint", "chunk"}}`` (see
:mod:`usd_shexp.usd.bake.journal`), what ``--incremental`` compares.  The
layer (:func:`usd_shexp.usd.sublayer.new_sublayer`) is saved to a temporary
file in the output folder and renamed over the output
(:func:`usd_shexp.atomic_write.atomic_path`).

:func:`read_baked` reads those probes back (for ``--incremental``).
"""

from __future__ import annotations

import os

from pxr import Gf, Sdf, Vt

from usd_shexp.atomic_write import atomic_path
from usd_shexp.usd.bake.journal import Baked
from usd_shexp.usd.probe_io import LIGHT_PROBE_API
from usd_shexp.usd.bake.probe_specs import author_spec, read_spec
from usd_shexp.usd.sublayer import (  # noqa: F401  (relative: part of this interface)
    STAGE_METADATA,
    new_sublayer,
    relative,
)

#: customData key of a probe prim's bake record.
RECORD_KEY = "usdShExp"


def write_layer(stage_path: str, output: str, record: dict, probes: list[dict]) -> None:
    """Author the probe layer into a temporary file and rename it over ``output``.

    ``record``: ``customLayerData["usdShExp"]``; ``probes``: in prim order,
    dicts with ``path``, ``probe``, ``capture`` (relative asset path),
    ``fingerprint``, ``chunk``, and for generated probes ``local_position``
    (the ``xformOp:translate`` of a new ``def Xform``).
    """
    with atomic_path(output) as tmp:
        layer = new_sublayer(tmp, stage_path, {RECORD_KEY: record}, final_path=output)
        if layer is None:
            raise OSError(f"{output}: USD could not create the layer")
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
                author_spec(spec, item["probe"], item["capture"])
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
        found[str(path)] = Baked(str(path), record["fingerprint"], record.get("chunk", ""), probe, capture)
    return found


__all__ = ["write_layer", "read_baked", "relative", "RECORD_KEY"]
