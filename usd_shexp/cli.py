"""The ``usd-shexp`` command: a thin dispatcher over :mod:`usd_shexp.commands`.

Each sub-command lives in its own module ``usd_shexp.commands.<name>`` that
defines ``register(subparsers)``; the module adds its parser and sets
``func`` to a callable ``func(args) -> int`` (the exit code).  The CLI holds
no maths: commands parse options and call the library.

Exit codes shared by every command: 0 success, 1 the job ran but found
failures (failed probes, validation errors), 2 usage or I/O error.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from usd_shexp import __version__
from usd_shexp.commands import (  # noqa: F401  (re-exported: ``usd_shexp.cli.UsageError`` still works)
    UsageError,
)
from usd_shexp.plugins import register_plugins

COMMANDS = ("bake", "validate", "preview", "export", "render")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usd-shexp",
        description="Spherical Harmonic Exponential (SHE) glossy reflection probes for OpenUSD.",
    )
    parser.add_argument("--version", action="version", version=f"usd-shexp {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMANDS:
        importlib.import_module(f"usd_shexp.commands.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    # Register usd-shexp's USD plugins before anything imports pxr.
    register_plugins()
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except UsageError as exc:
        print(f"usd-shexp {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"usd-shexp {args.command}: interrupted; no partial output was written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
