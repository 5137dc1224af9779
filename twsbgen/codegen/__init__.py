"""Code generation: the control law as C99 float firmware and as a numpy float32 reference.

Pipeline: ControlLaw (twsbgen.controllers) -> :mod:`.ir` (validated, CSE'd program) ->
:mod:`.printers` (float32 C and Python) -> :mod:`.render` (Jinja templates of templates/c,
templates/python, and the board family's templates) -> {file name: text}. :mod:`.targets` holds
the per-language configuration (C, Python); the board families (twsbgen.boards) sit above this
package and render through :mod:`.render`. tests/harness.py runs the outputs against each other.
Writing them to a folder is the use case of `twsbgen emit-c` / `emit-py`, :mod:`twsbgen.app.emit`::

    from twsbgen import boards, load_controller, load_robot
    from twsbgen.codegen.render import generate_c
    files = generate_c(load_robot("examples/paper_sim.toml"),
                       load_controller("examples/anpd_gains.toml"), boards.get("stm32f4"))
"""

from __future__ import annotations

__all__: list = []
