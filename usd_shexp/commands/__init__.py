"""The ``usd-shexp`` sub-commands, one module each (``register(subparsers)``):
``bake``, ``validate``, ``preview``, ``export``, ``render``; options, progress and summaries
only, over the library calls that do the work.

Shared by every command: :class:`UsageError` (bad input a user can fix,
reported on stderr with exit code 2; it lives here, not in
:mod:`usd_shexp.cli`, so that the commands never import the dispatcher that
imports them), :func:`add_settings` (options built from a settings
class, :mod:`usd_shexp.settings`) and :func:`add_overwrite_option` (the one
option that lets an output replace a file the stage uses,
:mod:`usd_shexp.usd.stage_files`).
"""

from __future__ import annotations

from usd_shexp.settings import cli_settings
from usd_shexp.usd.stage_files import OVERWRITE_FLAG, OVERWRITE_HELP


class UsageError(Exception):
    """Bad input a user can fix: reported on stderr, exit code 2."""


def add_settings(parser, cls) -> None:
    """Add one option per CLI field of the settings class ``cls`` (its default, help and flags) to ``parser``."""
    defaults = cls()
    for name, kind, flags, meta in cli_settings(cls):
        cli = {k: v for k, v in meta["cli"].items() if k != "flags"}
        if kind is bool:
            parser.add_argument(*flags, action="store_true", help=meta["help"], **cli)
        else:
            parser.add_argument(*flags, type=kind, default=getattr(defaults, name), help=meta["help"], **cli)


def add_overwrite_option(parser) -> None:
    """``--overwrite-stage-files`` (``args.overwrite_stage_files``), the same for every command that writes."""
    parser.add_argument(OVERWRITE_FLAG, action="store_true", help=OVERWRITE_HELP)
