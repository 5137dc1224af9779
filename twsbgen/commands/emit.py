"""`twsbgen emit-c` and `twsbgen emit-py`."""

from __future__ import annotations

from pathlib import Path

import click

from . import ROBOT, controller_option, out_option

BOARD_NAMES = ("stm32f4", "qemu", "host")   # twsbgen.codegen.boards.BOARDS, without importing it


@click.command("emit-c")
@ROBOT
@controller_option()
@click.option("--board", default="stm32f4", show_default=True, metavar="BOARD",
              help=f"Target: {', '.join(BOARD_NAMES)}. stm32f4: firmware for the STM32F407VG; "
                   "qemu: the same controller on QEMU's netduinoplus2 with a test harness; "
                   "host: a shared library for tests and SIL.")
@click.option("--board-file", "board_file", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Board description (TOML) for --board stm32f4: clock, control "
                                 "timer, IMU, encoders, motors, telemetry; see docs/board.md "
                                 "(default: the STM32F4 Discovery robot of "
                                 "examples/board_discovery.toml).")
@out_option("Output folder (default: out/<robot name>/emit-c/<board>/).")
def emit_c(robot, controller, board, board_file, out):
    """Emit the controller as C99 float code for a board (stm32f4, qemu, host).

    The controller is --controller GAINS.toml on ROBOT.toml. Writes twsb_controller.h and twsb_controller.c (the API is in the header; docs/firmware.md
    explains it) and the board layer: for stm32f4 the firmware of docs/board.md (clock tree,
    control timer interrupt, drivers, estimator, trajectory, safe state, Makefile and CMake
    project; twsb_user.c is written only if missing); for qemu a test main and Makefile; for
    host a Makefile for a shared library.
    """
    from ..codegen import emit_c as emit
    from ..codegen.boards import board as board_profile

    profile = board_profile(board)        # an unknown board fails before any work
    written, out = emit(robot, controller, profile.name, out, board_file)
    from ..reports.folders import written_line
    click.echo(written_line(out))
    click.echo(f"  build: cd {out} && {profile.build_hint}")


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
    from ..codegen import emit_python as emit

    from ..reports.folders import written_line
    _, out = emit(robot, controller, out)
    click.echo(written_line(out))

