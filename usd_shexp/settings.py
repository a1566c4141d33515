"""Settings stated once: a dataclass field carries its default, its lower bound and its help text.

:func:`setting` makes such a field; :func:`cli_settings` lists a settings
class's fields that are command-line options (those with help text), which
the ``usd-shexp`` commands turn into ``argparse`` options
(:func:`usd_shexp.commands.add_settings`), and :func:`problems` checks a
settings object against the bounds, naming each option as the user typed
it.  Used by :class:`usd_shexp.usd.bake.options.BakeOptions` and
:class:`usd_shexp.usd.validate.settings.QASettings`.
"""

from __future__ import annotations

from dataclasses import field, fields

_TYPES = {"str": str, "int": int, "bool": bool, "float": float}


def setting(default, help: str, minimum: float | None = None, **cli):
    """A dataclass field: ``default``; the option's ``help``; ``minimum`` (inclusive, None: unbounded);
    ``cli``: ``flags`` (default ``--<name>`` with ``-`` for ``_``) and further ``argparse`` keywords."""
    return field(default=default, metadata={"help": help, "minimum": minimum, "cli": cli})


def flags(f) -> tuple[str, ...]:
    """The option strings of the field ``f``."""
    return tuple(f.metadata["cli"].get("flags", (f"--{f.name.replace('_', '-')}",)))


def cli_settings(cls) -> list[tuple[str, type, tuple[str, ...], dict]]:
    """``(name, type, flags, metadata)`` of each field of ``cls`` that is a CLI option, in field order.

    ``type`` is the field's type without ``| None`` (``int``, ``float``, ``str`` or ``bool``).
    """
    out = []
    for f in fields(cls):
        if "help" in f.metadata:
            kind = _TYPES[str(f.type).split("|")[0].strip()]
            out.append((f.name, kind, flags(f), dict(f.metadata)))
    return out


def problems(settings) -> list[str]:
    """One message per field below its ``minimum`` (``--flag must be >= m, got v``); [] when all are in range."""
    out = []
    for f in fields(settings):
        low = f.metadata.get("minimum")
        value = getattr(settings, f.name)
        if low is not None and value is not None and value < low:
            out.append(f"{flags(f)[-1]} must be >= {low}, got {value}")
    return out


__all__ = ["setting", "flags", "cli_settings", "problems"]
