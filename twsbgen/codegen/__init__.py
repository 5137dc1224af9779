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


def emit_c(robot, controller, board_name="stm32f4", out=None):
    """Write the controller and the board layer of ``board_name`` into ``out``
    (default out/<robot name>/emit-c/<board>/), all or nothing. Returns (file names, folder)."""
    from ..reports.folders import output_dir
    from ..spec import load_controller, load_robot
    from .render import generate_c

    profile = board(board_name)
    spec, control = load_robot(robot), load_controller(controller)
    files = generate_c(spec, control, profile.name)
    out = Path(out) if out is not None else Path("out") / spec.name / "emit-c" / profile.name
    _write(files, out, output_dir)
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


def _write(files, out, output_dir):
    with output_dir(out) as tmp:
        for name, text in files.items():
            (tmp / name).write_text(text)


__all__ = ["BOARDS", "board", "emit_c", "emit_python"]
