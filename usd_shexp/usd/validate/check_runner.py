"""Which validators ``usd-shexp validate`` runs and how their errors become findings.

By default usd-shexp's own validators and the core checks the probes depend
on (:data:`PROBE_CORE_VALIDATORS`: composition errors, the stage metadata
that places the probes, unresolvable dependencies *of probe prims*),
composition errors counted only where they touch the probes or what the bake
reads (:mod:`usd_shexp.usd.validate.scope`; the rest set apart); with
``every`` (``--all``) every registered validator, as ``usdchecker`` would run
them (usdz-only ones only for ``.usdz``).  usd-shexp's validators go through
``UsdValidation``'s registry, or, where that route fails, are called
directly (the route says why).  :func:`validator_family` names the group a
finding is reported under.
"""

from __future__ import annotations

from pxr import Tf, UsdValidation

from usd_shexp.usd import validators as shexp
from usd_shexp.usd.validate.scope import probe_paths, scope_composition

#: usd-core validators that concern probes: run by default (module doc)
PROBE_CORE_VALIDATORS = (
    "usdValidation:CompositionErrorTest",
    "usdValidation:StageMetadataChecker",
    "usdGeomValidators:StageMetadataChecker",
    "usdUtilsValidators:MissingReferenceValidator",
)
#: of those, validators whose findings count by default only on probe and probe-volume prims
PROBE_SCOPED_VALIDATORS = ("usdUtilsValidators:MissingReferenceValidator",)
_USD_SEVERITY = {"Error": "error", "Warn": "warning", "Info": "info", "None": "info"}


def validator_family(name: str) -> str:
    """``usdShadeValidators`` of ``usdShadeValidators:NormalMapTextureValidator``; ``ShExp`` for usd-shexp's."""
    family = name.split(":", 1)[0] if name else "direct"
    return "ShExp" if family == shexp.PLUGIN_NAME else family


def core_validator_names(stage_path: str, every: bool = False) -> list[str]:
    """The non-ShExp validators to run: :data:`PROBE_CORE_VALIDATORS`, or with ``every`` all that apply.

    ``every``: every registered validator but usd-shexp's (which run on
    their own) and, for a stage that is not ``.usdz``, the usdz-only ones.
    """
    usdz = stage_path.lower().endswith(".usdz")
    names = []
    for md in UsdValidation.ValidationRegistry().GetAllValidatorMetadata():
        if md.isSuite or md.name.startswith(shexp.PLUGIN_NAME + ":"):
            continue
        if not every and md.name not in PROBE_CORE_VALIDATORS:
            continue
        if "UsdzValidators" in md.GetKeywords() and not usdz:
            continue
        names.append(md.name)
    return sorted(set(names))


def _finding_from_usd(error, fixable) -> shexp.Finding:
    prim, attr = "/", None
    layer = None
    for site in error.GetSites():
        if site.IsProperty():
            prop = site.GetProperty()
            prim, attr = str(prop.GetPrimPath()), prop.GetName()
            break
        if site.IsPrim():
            prim = str(site.GetPrim().GetPath())
            break
        if site.GetLayer():
            layer = site.GetLayer().identifier
    where = f"<{prim}>" + (f".{attr}" if attr else "")
    message = error.GetMessage()
    if message.startswith(where + ": "):
        message = message[len(where) + 2 :]
    elif layer:
        message = f"layer {layer}: {message}"
    severity = _USD_SEVERITY.get(str(error.GetType()).rsplit(".", 1)[-1], "error")
    name = error.GetName() or error.GetIdentifier()
    validator = error.GetValidator().GetMetadata().name if error.GetValidator() else ""
    return shexp.Finding(name, severity, prim, attr, message, fixable(name, prim), validator)


def _run_registry(stage, names: list[str], fixable) -> list:
    registry = UsdValidation.ValidationRegistry()
    validators = registry.GetOrLoadValidatorsByName(names)
    if len(validators) != len(names):
        raise RuntimeError(f"UsdValidation returned {len(validators)} of {len(names)} validators")
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    return [_finding_from_usd(e, fixable) for e in errors if not e.HasNoError()]


def _fixable_on(stage):
    fixes = {c.errors[i]: c for c in shexp.CHECKS if c.fix for i in range(len(c.errors))}

    def fixable(name: str, prim_path: str) -> bool:
        check = fixes.get(name)
        if check is None or name != "ShExpCoefficientCount":
            return False
        prim = stage.GetPrimAtPath(prim_path)
        return bool(prim) and any(f.fixable for f in check.run(prim) if f.name == name)

    return fixable


def run_checks(stage, stage_path: str, geometry: bool = False, core: bool = True,
               every: bool = False) -> tuple[list, list, str, list[str]]:
    """``(findings, set apart, route, core validator names)``: the core validators (module doc) and usd-shexp's.

    Without ``every`` the composition errors that touch neither the probes
    nor what the bake reads are set apart
    (:func:`usd_shexp.usd.validate.scope.scope_composition`: reported, not
    counted).  usd-shexp's checks go through the UsdValidation registry; if
    that fails (plugin not found, registration refused) they run directly
    and the route says why.  Findings are sorted by prim, attribute and name.
    """
    fixable = _fixable_on(stage)
    core_names = core_validator_names(stage_path, every) if core else []
    findings = _run_registry(stage, core_names, fixable) if core_names else []
    apart = []
    if not every and findings:
        probes = probe_paths(stage)
        findings = [f for f in findings if f.validator not in PROBE_SCOPED_VALIDATORS or f.prim in probes]
        findings, apart = scope_composition(stage, findings)
    shexp.register_with_usd()
    names = [c.validator_name for c in shexp.CHECKS if c.keyword == shexp.KEYWORD or geometry]
    try:
        if not all(UsdValidation.ValidationRegistry().GetValidatorMetadata(n) for n in names):
            raise RuntimeError(f"plugin {shexp.PLUGIN_NAME} is not registered with Plug")
        findings += _run_registry(stage, names, fixable)
        route = "UsdValidation registry"
    except (RuntimeError, Tf.ErrorException) as exc:
        findings += shexp.check_stage(stage, geometry=geometry)
        route = f"direct (UsdValidation route failed: {str(exc).strip()})"
    findings.sort(key=lambda f: (f.prim, f.attribute or "", f.name, f.message))
    apart.sort(key=lambda a: (a.finding.prim, a.finding.name, a.finding.message))
    return findings, apart, route, core_names


__all__ = ["PROBE_CORE_VALIDATORS", "PROBE_SCOPED_VALIDATORS", "validator_family", "core_validator_names", "run_checks"]
