"""Code generation: the control law as C99 float firmware and as a numpy float32 reference.

Pipeline: ControlLaw (twsbgen.controllers) -> :mod:`.ir` (validated, CSE'd program) ->
:mod:`.printers` (float32 C and Python) -> :mod:`.render` (Jinja templates of templates/c,
templates/python, templates/board/<board>) -> files. :mod:`.boards` holds the board profiles
(stm32f4, qemu, host), :mod:`.targets` the per-language configuration (C, Python).
tests/harness.py runs the outputs against each other.

    from twsbgen.codegen import emit_c, emit_python
    emit_c("examples/paper_sim.toml", "examples/anpd_gains.toml", "stm32f4", "out/fw")
"""

from __future__ import annotations

from pathlib import Path

from .boards import BOARDS, board


def emit_c(robot, controller, board_name="stm32f4", out=None, board_file=None):
    """Write the controller and the board layer of ``board_name`` into ``out``
    (default out/<robot name>/emit-c/<board>/), all or nothing; ``board_file``: the board
    description of a firmware board (default: the Discovery defaults of twsbgen.board).
    The board's user files (twsb_user.c) are written only where missing.
    Returns (file names, folder)."""
    from ..board import load_board
    from ..reports.folders import output_dir
    from ..spec import load_controller, load_robot
    from .render import generate_c

    profile = board(board_name)
    spec, control = load_robot(robot), load_controller(controller)
    board_spec = load_board(board_file) if board_file is not None else None
    files = generate_c(spec, control, profile.name, board_spec=board_spec)
    out = Path(out) if out is not None else Path("out") / spec.name / "emit-c" / profile.name
    user = [name for _, name in profile.user_files]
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


__all__ = ["BOARDS", "board", "emit_c", "emit_python"]
