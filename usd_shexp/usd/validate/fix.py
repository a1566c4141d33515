"""``usd-shexp validate --fix``: the fixes go into a new layer over the stage, never into its layers.

:func:`fix_layer` creates that layer (:func:`usd_shexp.usd.sublayer.new_sublayer`:
the stage sublayered by a relative path, its metadata copied) at a
temporary path beside the output, and returns it opened as a stage whose
edit target is the new layer; :func:`apply_fixes` runs the fixers of the
fixable findings there; :func:`save_fixed` saves it and renames it over the
output (a failed validation leaves no half-written output: the caller
deletes the temporary, :func:`discard`).
"""

from __future__ import annotations

import os

from pxr import Usd

from usd_shexp.atomic_write import temporary_path
from usd_shexp.usd import validators
from usd_shexp.usd.sublayer import new_sublayer
from usd_shexp.usd.validate.report import ValidateInputError

#: customLayerData["usdShExp"] of a fix layer.
FIX_RECORD = {"fixes": "usd-shexp validate --fix"}


def fix_layer(stage: Usd.Stage, stage_path: str, output: str) -> tuple[Usd.Stage, str]:
    """A new layer at a temporary path beside ``output`` that sublayers the stage: ``(its stage, the path)``.

    Raises :class:`ValidateInputError` when ``output`` is a layer of the
    stage, its folder does not exist, or USD cannot create the layer.
    """
    output = os.path.abspath(output)
    sources = {os.path.abspath(layer.realPath) for layer in stage.GetUsedLayers() if layer.realPath}
    if output in sources:
        raise ValidateInputError(f"{output}: --fix never writes over a layer of the stage; choose another output")
    folder = os.path.dirname(output)
    if not os.path.isdir(folder):
        raise ValidateInputError(f"{output}: the output folder does not exist")
    if not os.path.splitext(output)[1]:
        output += ".usda"
    tmp = temporary_path(output)
    layer = new_sublayer(tmp, stage_path, {"usdShExp": dict(FIX_RECORD)}, output)
    if layer is None:
        raise ValidateInputError(f"{output}: cannot create the fix layer")
    return Usd.Stage.Open(layer, Usd.Stage.LoadAll), tmp


def apply_fixes(stage: Usd.Stage, findings: list) -> list:
    """Apply the fixers of the fixable ``findings`` in the stage's root layer; returns those fixed."""
    with Usd.EditContext(stage, stage.GetRootLayer()):
        return validators.apply_fixes(stage, [f for f in findings if f.fixable])


def save_fixed(stage: Usd.Stage, tmp: str, output: str) -> None:
    """Save the fix layer (at ``tmp``) and rename it over ``output``."""
    stage.GetRootLayer().Save()
    os.replace(tmp, os.path.abspath(output))


def discard(tmp: str | None) -> None:
    """Delete an unsaved fix layer's temporary file, if any."""
    if tmp and os.path.exists(tmp):
        os.unlink(tmp)


__all__ = ["fix_layer", "apply_fixes", "save_fixed", "discard", "FIX_RECORD"]
