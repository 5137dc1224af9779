"""The law registry: every control law twsbgen knows, one module each (pd, npd, anpd, pid, lqr).

Every command reads laws from here: their names for validation and --compare, their labels
and colours for reports and plots, their terms for the program twsbgen.controllers builds,
their linear form for analyze, their seeds and bounds for tune. A new law is a module with a
:class:`Law` record and a :func:`register` call (docs/architecture.md, "How to add a law").
"""

from __future__ import annotations

from ..errors import TwsbError
from . import anpd, lqr, npd, pd, pid
from .base import INPUT_UNIT, TABLE1_BOUNDS, Cascade, Field, Law

__all__ = ["LAWS", "Law", "Field", "Cascade", "register", "unregister", "get", "names", "run_label",
           "INPUT_UNIT", "TABLE1_BOUNDS"]

#: name -> Law, in the order commands list them
LAWS: dict[str, Law] = {}


def register(law: Law) -> Law:
    """Add ``law`` to the registry (a name taken by another law is refused)."""
    if law.name in LAWS and LAWS[law.name] is not law:
        raise TwsbError(f"a law named '{law.name}' is registered already")
    if not law.name.isidentifier() or law.name != law.name.lower():
        raise TwsbError(f"law name '{law.name}' must be a lower-case identifier")
    LAWS[law.name] = law
    return law


def unregister(name: str) -> None:
    """Remove law ``name`` (tests that register a law of their own)."""
    LAWS.pop(name, None)


def get(name: str) -> Law:
    """The law ``name``; TwsbError naming the choices when there is none."""
    try:
        return LAWS[name]
    except KeyError:
        raise TwsbError(f"unknown law '{name}' (choose {', '.join(LAWS)})") from None


def names() -> tuple:
    """The registered laws' names."""
    return tuple(LAWS)


def run_label(law: str, gains: str | None = None, table: bool = False) -> str:
    """How a run of ``law`` is named: its label (``table``: with its reference, as simulate's
    tables print it), and "on ANPD's gains" when ``gains``, the law of the controller file
    whose gains it runs with, is another registered law (the PD reading of an ANPD file)."""
    if law not in LAWS:
        return law
    name = LAWS[law].table_label if table else LAWS[law].label
    if gains is not None and gains in LAWS and gains != law:
        return f"{name} on {LAWS[gains].label}'s gains"
    return name


for _module in (pd, npd, anpd, pid, lqr):
    register(_module.LAW)
