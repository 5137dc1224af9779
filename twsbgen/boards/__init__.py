"""The board registry: every --board value, each a :class:`~.base.Board` family of its own folder.

Each subpackage of twsbgen/boards/ is one family (host, qemu, simavr, stm32f4, ...) and registers itself when
imported; this module imports them all, so adding a family is adding a folder (docs/
architecture.md, "How to add a board"). A family elsewhere (a plug-in, a test) calls
``register`` itself. Importing the registry is cheap (the CLI's --help lists it): a family
imports SymPy, Jinja and the like only inside its methods.
"""

from __future__ import annotations

import importlib
import pkgutil

from ..errors import TwsbError
from .base import Board, PilRecipe

__all__ = ["BOARDS", "Board", "PilRecipe", "get", "register", "summaries"]

BOARDS: dict = {}    # name -> Board, in registration order


def register(board: Board) -> Board:
    """Add ``board`` to the registry under its name (a second family of that name replaces the
    first, so a plug-in can override a shipped family); returns it."""
    if not isinstance(board, Board) or not board.name or not board.summary:
        raise TypeError(f"{board!r}: a board is a Board instance with a name and a summary")
    BOARDS[board.name] = board
    return board


def get(name: str) -> Board:
    """The family registered as ``name``; a TwsbError naming the choices if there is none."""
    try:
        return BOARDS[name]
    except KeyError:
        raise TwsbError(f"unknown board '{name}' (choose {', '.join(BOARDS)})") from None


def summaries() -> list:
    """[(name, one-line summary)] of every registered family, for help texts."""
    return [(b.name, b.summary) for b in BOARDS.values()]


for _family in pkgutil.iter_modules(__path__):
    if _family.ispkg:
        importlib.import_module(f"{__name__}.{_family.name}")
