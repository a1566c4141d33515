"""Quiet output: a command's warnings grouped by cause, one line each, the details kept for ``--json``.

A bake collects its messages as strings: Python warnings (the scene
reader's :class:`~usd_shexp.usd.scene.scene_reader.SceneWarning`, the
environment loader's) and OpenUSD's own diagnostics, trapped with
``Tf.DiagnosticTrap`` while the stage is opened and read (:func:`trap_usd`)
instead of printed by usd-core's default handler.  :func:`summarise` groups
them:

* identical messages count once each time they differ (a dome read twice
  warns once);
* a *cause* is the message with its specifics (prim paths, ``@asset@``
  paths, numbers) blanked out, so "texture file not found" on 40 prims is
  one cause with a count and the first message as its example;
* severity ``note`` for what needs no action (MaterialX references that
  usd-core cannot read: those prims fall back to their UsdPreviewSurface or
  the default grey), ``warning`` for the rest (a missing texture).
"""

from __future__ import annotations

import contextlib
import re
from dataclasses import asdict, dataclass, field

#: prefix of OpenUSD diagnostics in a message list
USD_PREFIX = "USD: "
_MTLX = re.compile(r"@[^@]*\.mtlx[^@]*@")
_SPECIFICS = [
    (re.compile(r"@[^@]*@"), "@…@"),
    (re.compile(r"<[^<>]*>"), "<…>"),
    (re.compile(r"(?<![\w.])/[\w./:-]+"), "…"),
    (re.compile(r"\b0x[0-9a-f]+\b"), "…"),
    (re.compile(r"[-+]?\d+(\.\d+)?([eE][-+]?\d+)?"), "#"),
    (re.compile(r"\[[^\]]*\]"), "[…]"),
]


@dataclass
class Cause:
    """One cause: ``severity`` (``note`` | ``warning``), the ``cause`` text, how many distinct messages, one example."""

    severity: str
    cause: str
    count: int
    example: str
    messages: list = field(default_factory=list)

    def line(self) -> str:
        """One line: a single warning as it is; a note, or a repeated cause, as its text, count and an example."""
        if self.count == 1 and self.severity == "warning":
            return f"{self.severity}: {self.example}"
        times = f"{self.count} times; " if self.count > 1 else ""
        return f"{self.severity}: {self.cause} ({times}e.g. {self.example})"

    def to_dict(self) -> dict:
        return asdict(self)


def mentions_materialx(text: str) -> bool:
    """Whether ``text`` names a MaterialX document as an ``@asset@`` (``@...mtlx...@``)."""
    return bool(_MTLX.search(text))


def classify(message: str) -> tuple[str, str]:
    """``(severity, cause text)`` of one message (module doc)."""
    if message.startswith(USD_PREFIX) and mentions_materialx(message):
        return "note", ("MaterialX (.mtlx) references cannot be read by usd-core (no MaterialX plugin); those prims "
                        "keep their UsdPreviewSurface or the default grey")
    if "using the default grey" in message:
        return "note", "materials with no UsdPreviewSurface are read as the default 18 % grey"
    text = message
    for pattern, blank in _SPECIFICS:
        text = pattern.sub(blank, text)
    return "warning", text


def summarise(messages: list[str]) -> list[Cause]:
    """Distinct messages grouped by cause, in order of first appearance; warnings before notes."""
    causes: dict[tuple[str, str], Cause] = {}
    seen = set()
    for message in messages:
        if message in seen:
            continue
        seen.add(message)
        severity, text = classify(message)
        cause = causes.get((severity, text))
        if cause is None:
            causes[(severity, text)] = Cause(severity, text, 1, message, [message])
        else:
            cause.count += 1
            cause.messages.append(message)
    return sorted(causes.values(), key=lambda c: c.severity == "note")


@contextlib.contextmanager
def trap_usd(sink: list):
    """Collect OpenUSD's warnings and status messages raised inside the block into ``sink`` (strings).

    Errors are left alone (they become exceptions or are reported as usual).
    """
    from pxr import Tf

    with Tf.DiagnosticTrap() as trap:
        try:
            yield sink
        finally:
            for w in trap.GetWarnings():
                sink.append(USD_PREFIX + _tidy(w.commentary))
            trap.ClearWarnings()
            trap.ClearStatuses()


def _tidy(text: str) -> str:
    """One line of a Tf message, without the ``(instantiating stage on stage @x@ <0x..>)`` tail."""
    return re.sub(r"\s*\(instantiating stage on stage [^)]*\)\s*$", "", " ".join(str(text).split()))


__all__ = ["Cause", "classify", "mentions_materialx", "summarise", "trap_usd", "USD_PREFIX"]
