"""Registering usd-shexp's checks with OpenUSD's ``UsdValidation`` (task functions and fixers).

:func:`register_checks` is called (through ``validators.register_with_usd``)
when Plug imports :mod:`usd_shexp.usd.validators` (the plugin's module) with
that module's catalogue of checks; it registers a task
function for every check plugInfo.json declares, wrapping the plain check
functions so that their findings become ``UsdValidation.ValidationError`` objects.
"""

from __future__ import annotations

from pxr import Sdf, Usd, UsdValidation

_SEVERITY_TO_USD = {"error": "Error", "warning": "Warn", "info": "Info"}


def _to_usd_errors(findings: list, stage):
    errors = []
    for f in findings:
        path = Sdf.Path(f.prim)
        site = UsdValidation.ValidationErrorSite(stage, path.AppendProperty(f.attribute) if f.attribute else path)
        kind = getattr(UsdValidation.ValidationErrorType, _SEVERITY_TO_USD[f.severity])
        where = f"<{f.prim}>" + (f".{f.attribute}" if f.attribute else "")
        errors.append(UsdValidation.ValidationError(f.name, kind, [site], f"{where}: {f.message}"))
    return errors


def _prim_task(check):
    def task(prim, time_range=None):
        return _to_usd_errors(check.run(prim), prim.GetStage())

    return task


def _stage_task(check):
    def task(stage, time_range=None):
        return _to_usd_errors(check.run(stage), stage)

    return task


def _usd_fixer(check):
    def prim_of(error, edit_target):
        for site in error.GetSites():
            prim = site.GetProperty().GetPrim() if site.IsProperty() else site.GetPrim()
            if prim:
                return prim
        return None

    def can_apply(error, edit_target, time_code):
        prim = prim_of(error, edit_target)
        if prim is None:
            return False
        return check.can_fix is None or bool(check.can_fix(prim))

    def apply(error, edit_target, time_code):
        prim = prim_of(error, edit_target)
        if prim is None:
            return False
        with Usd.EditContext(prim.GetStage(), edit_target):
            return check.fix(prim)

    return UsdValidation.ValidationFixer(
        name=f"{check.name}Fix",
        description=check.fix_doc,
        fixerImplFn=apply,
        canApplyFn=can_apply,
        keywords=[check.keyword],
        errorName="ShExpCoefficientCount",
    )


def register_checks(checks) -> list[str]:
    """Register the task functions of the ``checks`` (``validators.Check``) plugInfo.json declares (idempotent).

    A no-op (returning []) when the plugin is not registered with Plug: the
    registry only accepts validators whose metadata it has.  Returns the
    validator names registered by this call.
    """
    registry = UsdValidation.ValidationRegistry()
    done = []
    for check in checks:
        name = check.validator_name
        if registry.HasValidator(name) or not registry.GetValidatorMetadata(name):
            continue
        fixers = [_usd_fixer(check)] if check.fix else []
        if check.schema is None:
            registry.RegisterPluginStageValidator(name, _stage_task(check), fixers=fixers)
        else:
            registry.RegisterPluginPrimValidator(name, _prim_task(check), fixers=fixers)
        done.append(name)
    return done


__all__ = ["register_checks"]
