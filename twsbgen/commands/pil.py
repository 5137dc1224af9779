"""`twsbgen pil`: the click shell over :func:`twsbgen.app.pil.pil`."""

from __future__ import annotations

from pathlib import Path

import click

from . import ROBOT, controller_option, out_option

__all__ = ["pil"]


@click.command()
@ROBOT
@controller_option()
@click.option("--board", "board_family", default="stm32f4", show_default=True, metavar="BOARD",
              help="Board family whose firmware runs (one with a PIL recipe; see emit-c --help).")
@click.option("--board-file", "board_file", type=click.Path(dir_okay=False, path_type=Path),
              default=None, help="Board description (TOML), as for emit-c --board "
                                 "(default: examples/board_discovery.toml's values).")
@click.option("--case", type=click.Choice(["1", "2"]), default="1", show_default=True,
              help="1: the board file's move, no external force; 2: plus the pitch pulse at 3 s.")
@click.option("--pulse", type=click.Choice(["printed", "gravity_23deg"]), default="printed",
              show_default=True, help="Case 2's pulse: as printed (0.4014 in the pitch disturbance "
              "input's unit), or the gravity torque at 23 deg (a reading, docs/controller.md).")
@click.option("--duration", type=float, default=10.0, show_default=True,
              help="Simulated time (s) of the scenario, from the release: the robot is held "
                   "still and upright until the firmware has calibrated and armed.")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the sensor noise.")
@click.option("--timeout", type=float, default=120.0, show_default=True,
              help="Seconds to wait for the emulated firmware's answer to one sample.")
@click.option("--fault", "faults", multiple=True, metavar="KIND[=X]@T[-T2]",
              help="Inject a fault from T (to T2) s, repeatable: imu-zero, imu-stuck, imu-nan, "
                   "i2c-nack, i2c-hang, gyro-bias=X (X in rad/s), accel-bias=X (forward, m/s^2), "
                   "encoder-stuck, overrun (once), "
                   "rearm (the UART's ARM command, once), go (its GO command, once), speed=X "
                   "and turn=X (the drive commands 'V X', m/s, and 'W X', rad/s positive to the "
                   "left, once); T from power-on. docs/board.md has the firmware's response.")
@click.option("--motor", is_flag=True, default=False,
              help="Put the board file's H-bridge and DC motors between the duty and the plant "
                   "(PWM steps, motors.deadband, the supply's limit and motors.supply_resistance, "
                   "the back-EMF on the wheel's rate relative to the body), in both runs; "
                   "without it the command drives the plant directly. docs/board.md, 'The motor "
                   "in the loop'.")
@out_option("Output folder for pil.csv and pil.json (default: print only).")
def pil(robot, controller, board_family, board_file, case, pulse, duration, seed, timeout, faults,
        motor, out):
    """Run the emulated firmware (the board family's emulator) against the CasADi plant.

    \b
    Each control period the plant's state goes through the IMU and encoder model to the
    firmware, which runs its real control step and sends its command back; the plant is
    integrated over the period and the next sample sent. The same loop with the firmware's
    Python references (SIL) runs alongside: the command prints both verdicts, how far the
    firmware's commands are from the references' on the same samples (exit 1 beyond 1e-5),
    the largest PIL-SIL difference of the plant's pitch and position, and the instructions per
    period against the period's budget at SYSCLK. Needs the family's tools: for stm32f4
    arm-none-eabi-gcc, make and qemu-system-arm (QEMU netduinoplus2); for the ATmega328P
    boards avr-gcc, make, cc and libsimavr (simavr).
    """
    from ..app.pil import PilOptions, parse_faults, pil as run, pil_family
    from ..reports.pil import summary_lines
    from ..spec import load_controller, load_robot

    injected = parse_faults(faults)     # a bad --fault fails before any work
    family = pil_family(board_family)   # a family without a recipe fails before any loading
    spec, ctrl = load_robot(robot), load_controller(controller)
    board = family.description(board_file)
    for line in family.warnings(board):
        click.echo(f"twsbgen: warning: {line}", err=True)
    result = run(spec, ctrl, family, board, PilOptions(case, pulse, duration, seed, timeout, injected, motor),
                 out)
    for line in summary_lines(result):
        click.echo(line)
    if out is not None:
        click.echo(f"wrote {out}")
    if not result.agree:
        raise SystemExit(1)
