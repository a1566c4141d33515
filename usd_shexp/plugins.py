"""Where usd-shexp's USD plugins live, and registering them with OpenUSD.

One folder registers everything: its ``plugInfo.json`` includes the schema
plugin (``usdShExp/resources/``) and, where they exist, the validator and
usdview plugins.  That folder is ``usd_shexp/_plugins`` in an installed wheel
and ``plugins/`` beside the package in a source checkout.

OpenUSD reads ``PXR_PLUGINPATH_NAME`` once, when its plugin registry is first
used, and builds its schema registry once, on the first use of a schema.  So
:func:`register_plugins` must run before either: usd-shexp's own entry points
(the CLI, the validator) call it before they import ``pxr``.  This module
imports no ``pxr`` itself.
"""

from __future__ import annotations

import os
import sys
from pathlib import Path

#: Environment variable OpenUSD searches for plugInfo.json files.
PLUGIN_PATH_VAR = "PXR_PLUGINPATH_NAME"
#: Name of the schema plugin in plugInfo.json (the schema's libraryName).
SCHEMA_PLUGIN = "usdShExp"
#: An applied API schema the schema plugin defines, used to check registration.
PROBE_API = "ShExpLightProbeAPI"

_PACKAGE_DIR = Path(__file__).resolve().parent


class PluginRegistrationError(RuntimeError):
    """usd-shexp's schemas cannot be made available in this process."""


def plugin_root() -> Path:
    """The folder whose ``plugInfo.json`` includes all of usd-shexp's plugins.

    ``usd_shexp/_plugins`` (installed wheel) or ``<checkout>/plugins``
    (source checkout, editable install).
    """
    for candidate in (_PACKAGE_DIR / "_plugins", _PACKAGE_DIR.parent / "plugins"):
        if (candidate / "plugInfo.json").is_file():
            return candidate
    raise PluginRegistrationError(
        f"usd-shexp's USD plugins were not found: neither {_PACKAGE_DIR / '_plugins'} (installed wheel) nor "
        f"{_PACKAGE_DIR.parent / 'plugins'} (source checkout) has a plugInfo.json; reinstall usd-shexp"
    )


def plugin_paths() -> list[str]:
    """Folders to put on ``PXR_PLUGINPATH_NAME`` for usdview, usdchecker, DCCs.

    A single folder today (its plugInfo.json includes the rest), returned as
    a list so hosts can join it with ``os.pathsep`` like any search path.
    """
    return [str(plugin_root())]


def _on_search_path(paths: list[str]) -> bool:
    current = [p for p in os.environ.get(PLUGIN_PATH_VAR, "").split(os.pathsep) if p]
    resolved = {str(Path(p).resolve()) for p in current}
    return all(str(Path(p).resolve()) in resolved for p in paths)


def _export_search_path(paths: list[str]) -> None:
    """Prepend ``paths`` to ``PXR_PLUGINPATH_NAME`` (child processes see it too)."""
    if _on_search_path(paths):
        return
    current = os.environ.get(PLUGIN_PATH_VAR, "")
    os.environ[PLUGIN_PATH_VAR] = os.pathsep.join(paths + ([current] if current else []))


def register_plugins() -> list[str]:
    """Make usd-shexp's schemas (and validators, usdview plugin) known to OpenUSD.

    Before ``pxr`` is imported this only exports ``PXR_PLUGINPATH_NAME``
    (so OpenUSD finds the plugins when it starts, and so do worker
    processes).  After, it registers them with ``Plug.Registry`` and checks
    that ``ShExpLightProbeAPI`` has a prim definition: if OpenUSD's schema
    registry was built before this call, the schemas cannot be added any more
    and a :class:`PluginRegistrationError` says how to fix it.

    Idempotent; returns the registered folders.
    """
    paths = plugin_paths()
    _export_search_path(paths)
    if not any(name == "pxr" or name.startswith("pxr.") for name in sys.modules):
        return paths

    from pxr import Plug, Usd

    Plug.Registry().RegisterPlugins(paths)
    if Plug.Registry().GetPluginWithName(SCHEMA_PLUGIN) is None:
        raise PluginRegistrationError(f"OpenUSD did not register the {SCHEMA_PLUGIN} plugin from {paths}")
    if Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(PROBE_API) is None:
        raise PluginRegistrationError(
            f"usd-shexp's schemas ({PROBE_API}, ...) were registered after OpenUSD had built its schema registry, "
            "so they would be invalid in this process. Call usd_shexp.plugins.register_plugins() before the first "
            "use of pxr.Usd (before opening any stage), or start the process with "
            f"{PLUGIN_PATH_VAR}={os.pathsep.join(paths)} (see usd_shexp.plugin_paths())."
        )
    return paths
