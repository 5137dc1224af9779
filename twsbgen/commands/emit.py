"""`twsbgen emit-c` and `twsbgen emit-py`: the click shells over :func:`twsbgen.app.emit.emit_c`
and :func:`twsbgen.app.emit.emit_py`."""

from __future__ import annotations

from pathlib import Path

import click

from . import ROBOT, controller_option, default_out, out_option

__all__ = ["BoardOption", "emit_c", "emit_py"]


class BoardOption(click.Option):
    """--board, whose help lists the registered board families (twsbgen.boards) when it is
    shown, so a family registered after this module was imported is listed too."""

    def get_help_record(self, ctx):
        from .. import boards      # cheap: no SymPy, CasADi or Jinja (tests/test_cli.py)
        self.help = "Board family, one of: " + "; ".join(
            f"{name}: {summary}" for name, summary in boards.summaries()) + "."
        return super().get_help_record(ctx)


@click.command("emit-c")
@ROBOT
@controller_option()
@click.option("--board", cls=BoardOption, default="stm32f4", show_default=True, metavar="BOARD")
@click.option("--board-file", "board_file", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Board description (TOML) the board family reads (stm32f4: "
                                 "clock, control timer, IMU, encoders, motors, telemetry; see "
                                 "docs/board.md; default: the STM32F4 Discovery robot of "
                                 "examples/board_discovery.toml).")
@out_option("Output folder (default: out/<robot name>/emit-c/<board>/).")
def emit_c(robot, controller, board, board_file, out):
    """Emit the controller as C99 float code for a board (see --board).

    The controller is --controller GAINS.toml on ROBOT.toml. Writes twsb_controller.h and
    twsb_controller.c (the API is in the header; docs/firmware.md explains it) and the board
    layer of the --board family: for stm32f4 the firmware of docs/board.md (clock tree, control
    timer interrupt, drivers, estimator, trajectory, safe state, Makefile and CMake project;
    twsb_user.c is written only if missing); for qemu and simavr a test main and Makefile (the
    Cortex-M4F in QEMU, the ATmega328P in simavr); for host a Makefile for a shared library.
    """
    from .. import boards
    from ..app.emit import emit_c as run
    from ..reports.folders import written_line
    from ..spec import load_controller, load_robot

    family = boards.get(board)        # an unknown board fails before any work
    spec, ctrl = load_robot(robot), load_controller(controller)
    description = family.description(board_file)
    for line in family.warnings(description):
        click.echo(f"twsbgen: warning: {line}", err=True)
    out = out if out is not None else default_out(None, spec, "emit-c") / family.name
    run(spec, ctrl, family, description, out)
    click.echo(written_line(out))
    click.echo(f"  build: cd {out} && {family.build_hint}")


@click.command("emit-py")
@ROBOT
@controller_option()
@out_option("Output folder (default: out/<robot name>/emit-py/).")
def emit_py(robot, controller, out):
    """Emit the controller's Python reference (numpy float32).

    Writes twsb_controller_ref.py, printed from the same program as emit-c's C; it computes
    the same operations in the same order. Controller(params).step(measurement, reference)
    returns the torques and the status bits.
    """
    from ..app.emit import emit_py as run
    from ..reports.folders import written_line
    from ..spec import load_controller, load_robot

    spec, ctrl = load_robot(robot), load_controller(controller)
    out = default_out(out, spec, "emit-py")
    run(spec, ctrl, out)
    click.echo(written_line(out))

