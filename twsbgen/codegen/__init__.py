"""Code generation: the control law as C99 float firmware and as a numpy float32 reference.

Pipeline: ControlLaw (twsbgen.controllers) -> :mod:`.ir` (validated, CSE'd program) ->
:mod:`.printers` (float32 C and Python) -> :mod:`.render` (Jinja templates of templates/c,
templates/python, and the board family's templates) -> files. :mod:`.targets` holds the
per-language configuration (C, Python); the board families (twsbgen.boards) sit above this
package and render through :mod:`.render`. tests/harness.py runs the outputs against each other.

    from twsbgen import boards
    from twsbgen.codegen import emit_c, emit_python
    emit_c("examples/paper_sim.toml", "examples/anpd_gains.toml", boards.get("stm32f4"), "out/fw")
"""

from __future__ import annotations

from pathlib import Path


def emit_c(robot, controller, board, out=None, board_file=None):
    """Write the controller and the board layer of the family ``board`` (a twsbgen.boards
    Board) into ``out`` (default out/<robot name>/emit-c/<board>/), all or nothing;
    ``board_file``: the board file the family reads (default: its default description).
    The board's user files (twsb_user.c) are written only where missing.
    Returns (file names, folder)."""
    from ..reports.folders import output_dir
    from ..spec import load_controller, load_robot
    from .render import generate_c

    spec, control = load_robot(robot), load_controller(controller)
    description = board.description(board_file)
    files = generate_c(spec, control, board, description=description)
    out = Path(out) if out is not None else Path("out") / spec.name / "emit-c" / board.name
    user = [name for _, name in board.user_files]
    for name in user:
        if (out / name).exists():
            del files[name]     # the user's: never overwritten
    _write(files, out, output_dir, user)
    return sorted(files), out


def emit_python(robot, controller, out=None):
    """Write twsb_controller_ref.py into ``out`` (default out/<robot name>/emit-py/).
    Returns (file names, folder)."""
    from ..reports.folders import output_dir
    from ..spec import load_controller, load_robot
    from .render import generate_python

    spec, control = load_robot(robot), load_controller(controller)
    files = generate_python(spec, control)
    out = Path(out) if out is not None else Path("out") / spec.name / "emit-py"
    _write(files, out, output_dir)
    return sorted(files), out


def _write(files, out, output_dir, user_files=()):
    with output_dir(out, user_files) as tmp:
        for name, text in files.items():
            (tmp / name).write_text(text)


__all__ = ["emit_c", "emit_python"]
