"""A new layer over a stage: what the bake's probe layer and ``validate --fix``'s layer both are.

:func:`new_sublayer` creates a layer that sublayers the stage's root layer
(by a path relative to the new layer's folder, so the pair can move
together) and carries the stage metadata a reader of the new layer expects
(:data:`STAGE_METADATA`: default prim, up axis, units, time range and
rates), so that opening the new layer alone composes the same stage.
"""

from __future__ import annotations

import os

from pxr import Sdf

#: Stage metadata copied from the sublayered root layer.
STAGE_METADATA = (
    "defaultPrim", "upAxis", "metersPerUnit", "startTimeCode", "endTimeCode", "timeCodesPerSecond", "framesPerSecond",
)


def relative(path: str, start: str) -> str:
    """``path`` relative to the folder ``start``, ``./`` or ``../`` prefixed, with ``/``."""
    rel = os.path.relpath(path, start).replace(os.sep, "/")
    return rel if rel.startswith("../") else f"./{rel}"


def new_sublayer(path: str, stage_path: str, custom: dict, final_path: str | None = None) -> Sdf.Layer | None:
    """A new layer at ``path`` over the stage at ``stage_path`` (None when USD cannot create it).

    ``custom`` becomes its ``customLayerData``; the sublayer path is relative
    to the folder of ``final_path`` (where the layer will live, default
    ``path``: a temporary file beside it shares its folder).
    """
    source = Sdf.Layer.FindOrOpen(stage_path)
    layer = Sdf.Layer.CreateNew(path)
    if layer is None:
        return None
    folder = os.path.dirname(os.path.abspath(final_path or path))
    layer.subLayerPaths.append(relative(os.path.abspath(stage_path), folder))
    for key in STAGE_METADATA:
        if source is not None and source.pseudoRoot.HasInfo(key):
            layer.pseudoRoot.SetInfo(key, source.pseudoRoot.GetInfo(key))
    layer.customLayerData = custom
    return layer


__all__ = ["STAGE_METADATA", "relative", "new_sublayer"]
