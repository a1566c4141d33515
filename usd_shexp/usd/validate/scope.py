"""Which core findings count by default: those that touch the probes or what the bake reads.

``usd-shexp validate`` guards probe data, so by default (without ``--all``) a
usd-core composition error (``usdValidation:CompositionErrorTest``) counts
only where it can change the probes or their captures:

* on a probe or probe volume, above one (its composition shapes the probe)
  or below one;
* on a prim the bake reads (:mod:`usd_shexp.usd.scene.scene_reader`):
  renderable gprims and point instancers (purpose ``default`` or ``render``,
  not invisible), UsdLux lights, the materials bound to those gprims -- or
  above or below such a prim;
* on a renderable typeless prim, ``Xform`` or ``Scope`` that holds none of
  those: the arc that failed may have been what would bring geometry or
  lights in, so it counts (the conservative reading).

Two kinds are set apart (:class:`SetApart`: reported, never failing):

* a reference to a MaterialX document (``.mtlx``) anywhere but on a probe:
  usd-core ships no MaterialX file-format plugin, so every such reference is
  a composition error, and the bake reads UsdPreviewSurface only (a
  MaterialX-only material is its default grey either way, as the bake's
  note says, :func:`usd_shexp.usd.diagnostics.classify`): the bake's input
  is the same whether or not the document could be read;
* any other composition error on a prim none of the above touches
  (an unbound material, a camera, render settings, a guide or invisible
  subtree).

usdUtils' ``MissingReferenceValidator`` reports a layer, not a prim; its
findings count by default only where they name a probe or probe volume
(:data:`usd_shexp.usd.validate.check_runner.PROBE_SCOPED_VALIDATORS`).  The
captures themselves are usd-shexp's checks (``ShExpUnresolvableCapture``,
``ShExpDamagedCapture``), which always count.
"""

from __future__ import annotations

from dataclasses import dataclass

from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdShade

from usd_shexp.usd import validators as shexp
from usd_shexp.usd.diagnostics import mentions_materialx
from usd_shexp.usd.validate.findings import Finding

#: The composition validator whose findings are scoped (module doc).
COMPOSITION_VALIDATOR = "usdValidation:CompositionErrorTest"
_RENDERABLE = (UsdGeom.Tokens.default_, UsdGeom.Tokens.render)
_CONTAINERS = ("", "Xform", "Scope")
MATERIALX_REASON = ("a MaterialX (.mtlx) reference: usd-core has no MaterialX file-format plugin, and the bake reads "
                    "UsdPreviewSurface only, so its input is the same either way")
UNRELATED_REASON = "on a prim that neither the probes nor the bake read"


@dataclass(frozen=True)
class SetApart:
    """A core finding reported apart from the counted ones, and why (module doc)."""

    finding: Finding
    reason: str

    def to_dict(self) -> dict:
        return {**self.finding.to_dict(), "reason": self.reason}


def probe_paths(stage) -> set[str]:
    """Paths of every prim with ``ShExpLightProbeAPI`` or ``ShExpProbeVolumeAPI`` (instance proxies included)."""
    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    return {str(p.GetPath()) for p in Usd.PrimRange.Stage(stage, predicate)
            if shexp.applied(p, shexp.LIGHT_PROBE_API) or shexp.applied(p, shexp.VOLUME_API)}


def _renderable(prim) -> bool:
    image = UsdGeom.Imageable(prim)
    return (image.ComputePurpose() in _RENDERABLE
            and image.ComputeVisibility(Usd.TimeCode.Default()) != UsdGeom.Tokens.invisible)


def bake_read_paths(stage) -> set[str]:
    """Paths of what the bake reads (module doc): renderable gprims and instancers, lights, bound materials."""
    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    out = set()
    for prim in Usd.PrimRange.Stage(stage, predicate):
        if prim.IsA(UsdLux.BoundableLightBase) or prim.IsA(UsdLux.NonboundableLightBase):
            out.add(str(prim.GetPath()))
        elif (prim.IsA(UsdGeom.Gprim) or prim.IsA(UsdGeom.PointInstancer)) and _renderable(prim):
            out.add(str(prim.GetPath()))
            material, _ = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()
            if material:
                out.add(str(material.GetPath()))
    return out


def _touches(path: str, paths: set[str]) -> bool:
    """Whether ``path`` is one of ``paths``, above one or below one."""
    p = Sdf.Path(path)
    return any(Sdf.Path(q).HasPrefix(p) or p.HasPrefix(Sdf.Path(q)) for q in paths)


def _may_hold_scene(prim) -> bool:
    """A renderable container prim (typeless, ``Xform``, ``Scope``) outside any material: a failed arc on it
    may be what would have brought geometry or lights in."""
    if not prim or prim.GetTypeName() not in _CONTAINERS or not _renderable(prim):
        return False
    parent = prim
    while parent and not parent.IsPseudoRoot():
        if parent.IsA(UsdShade.Material) or parent.IsA(UsdShade.NodeGraph):
            return False
        parent = parent.GetParent()
    return True


def scope_composition(stage, findings: list[Finding]) -> tuple[list[Finding], list[SetApart]]:
    """``(counted, set apart)``: the composition findings split as the module doc says; others pass through."""
    kept, apart = [], []
    probes = read = None
    for f in findings:
        if f.validator != COMPOSITION_VALIDATOR:
            kept.append(f)
            continue
        if probes is None:
            probes = probe_paths(stage)
        if _touches(f.prim, probes):
            kept.append(f)
        elif mentions_materialx(f.message):
            apart.append(SetApart(f, MATERIALX_REASON))
        else:
            if read is None:
                read = bake_read_paths(stage)
            if _touches(f.prim, read) or _may_hold_scene(stage.GetPrimAtPath(f.prim)):
                kept.append(f)
            else:
                apart.append(SetApart(f, UNRELATED_REASON))
    return kept, apart


__all__ = ["COMPOSITION_VALIDATOR", "SetApart", "probe_paths", "bake_read_paths", "scope_composition"]
