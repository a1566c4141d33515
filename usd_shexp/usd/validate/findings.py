"""One validation finding, as every usd-shexp check reports it (:class:`Finding`)."""

from __future__ import annotations

from dataclasses import asdict, dataclass

from usd_shexp.usd.probes import applied  # noqa: F401  (the finder's test, re-exported for the checks)

SEVERITIES = ("error", "warning", "info")


@dataclass(frozen=True)
class Finding:
    """One problem: stable ``name``, ``severity``, where (``prim``, ``attribute``), what (``message``).

    ``fixable``: a fixer exists (applied with ``usd-shexp validate --fix``);
    ``validator``: the validator that reported it (``plugin:Name``).
    """

    name: str
    severity: str
    prim: str
    attribute: str | None
    message: str
    fixable: bool = False
    validator: str = ""

    def __str__(self) -> str:
        where = f"<{self.prim}>" + (f".{self.attribute}" if self.attribute else "")
        return f"{self.severity}: {self.name}: {where}: {self.message}"

    def to_dict(self) -> dict:
        return asdict(self)


def finding(name, severity, prim, attribute, message, fixable=False) -> Finding:
    """A :class:`Finding` on ``prim`` (a ``Usd.Prim``)."""
    return Finding(name, severity, str(prim.GetPath()), attribute, message, fixable)


__all__ = ["Finding", "SEVERITIES", "finding", "applied"]
