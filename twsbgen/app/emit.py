"""The use cases of `twsbgen emit-c` and `twsbgen emit-py`: a controller printed as files.

This module owns :func:`emit_c` (the controller's C and a board family's layer) and
:func:`emit_py` (the controller's Python reference), the workflows the CLI
(:mod:`twsbgen.commands.emit`) and a script both call, and :class:`Emitted`, what they return.
The printing is :mod:`twsbgen.codegen` (its IR, printers and templates) and the board family's
(:mod:`twsbgen.boards`); the folder is written with :func:`twsbgen.reports.folders.write_files`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..boards import Board
    from ..spec import ControllerSpec, RobotSpec

__all__ = ["Emitted", "emit_c", "emit_py"]


@dataclass(frozen=True)
class Emitted:
    """Generated files: ``files`` {file name: text} as printed (without the user files that
    ``out`` already held, which are never overwritten), ``out`` the folder they were written
    to (None: not written)."""
    files: dict
    out: Path | None = None

    @property
    def names(self) -> list:
        """The file names, sorted."""
        return sorted(self.files)


def emit_c(robot: RobotSpec, controller: ControllerSpec, board: Board, description=None,
           out: str | Path | None = None) -> Emitted:
    """The controller of ``controller`` on ``robot`` as C99 float code, with the board layer
    of the family ``board`` (twsbgen.boards.get(name)) from its ``description`` (what
    board.description(board_file) gives; None: the family's default).

    With ``out``, the files are written there all or nothing; the board's user files
    (twsb_user.c) only where ``out`` does not hold them yet. EmitError (a TwsbError) for a law
    the generator cannot print.
    """
    from ..codegen.render import generate_c
    files = generate_c(robot, controller, board, description=description)
    if out is None:
        return Emitted(files)
    out = Path(out)
    user = [name for _, name in board.user_files]
    files = {name: text for name, text in files.items()
             if not (name in user and (out / name).exists())}   # the user's: never overwritten
    from ..reports.folders import write_files
    write_files(files, out, user)
    return Emitted(files, out)


def emit_py(robot: RobotSpec, controller: ControllerSpec, out: str | Path | None = None) -> Emitted:
    """The controller's Python reference (numpy float32, twsb_controller_ref.py), printed from
    the same program as :func:`emit_c`'s C; with ``out``, written there all or nothing."""
    from ..codegen.render import generate_python
    files = generate_python(robot, controller)
    if out is not None:
        from ..reports.folders import write_files
        write_files(files, Path(out))
    return Emitted(files, None if out is None else Path(out))
