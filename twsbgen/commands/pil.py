"""`twsbgen pil`."""

from __future__ import annotations

from pathlib import Path

import click

from . import ROBOT, controller_option, out_option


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
@click.option("--duration", type=float, default=10.0, show_default=True, help="Simulated time (s).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the sensor noise.")
@click.option("--timeout", type=float, default=120.0, show_default=True,
              help="Seconds to wait for the emulated firmware's answer to one sample.")
@out_option("Output folder for pil.csv and pil.json (default: print only).")
def pil(robot, controller, board_family, board_file, case, pulse, duration, seed, timeout, out):
    """Run the emulated firmware (QEMU netduinoplus2) against the CasADi plant.

    \b
    Each control period the plant's state goes through the IMU and encoder model to the
    firmware, which runs its real control step and sends its command back; the plant is
    integrated over the period and the next sample sent. The same loop with the firmware's
    Python references (SIL) runs alongside: the command prints both verdicts, how far the
    firmware's commands are from the references' on the same samples (exit 1 beyond 1e-5),
    the largest PIL-SIL difference of the plant's pitch and position, and the instructions per
    period against the period's budget at SYSCLK. Needs arm-none-eabi-gcc, make and
    qemu-system-arm.
    """
    import json

    import numpy as np

    from .. import boards
    from ..errors import TwsbError
    from ..model import derive
    from ..pil import COMMAND_TOLERANCE, run_pil
    from ..reports.folders import header_lines, output_dir
    from ..sil import verdict
    from ..spec import load_controller, load_robot

    family = boards.get(board_family)
    if family.pil is None:     # before any loading: a family without a recipe has no description
        with_pil = ", ".join(b.name for b in boards.BOARDS.values() if b.pil is not None)
        raise TwsbError(f"--board {family.name} has no processor-in-the-loop run (boards with "
                        f"one: {with_pil})")
    spec, ctrl = load_robot(robot), load_controller(controller)
    board = family.description(board_file)
    family.check(board, ctrl, spec)
    run = run_pil(derive(spec), ctrl, board, case=case, duration=duration, seed=seed,
                  timeout=timeout, pulse=pulse)
    cycles = run.pil.cycles
    agree = bool(run.max_command_difference <= COMMAND_TOLERANCE)
    summary = {
        "case": case, **({"pulse": pulse} if case == "2" else {}), "duration": duration,
        "seed": seed,
        "pil": verdict(run.pil), "sil": verdict(run.sil),
        "max_pitch_difference": run.max_pitch_difference,
        "max_position_difference": run.max_position_difference,
        "max_command_difference": run.max_command_difference,
        "command_tolerance": COMMAND_TOLERANCE, "agree": agree,
        "instructions": {"min": int(cycles.min()), "median": float(np.median(cycles)),
                         "max": int(cycles.max())},
        "budget_cycles": run.budget, "sysclk_hz": board.clock.sysclk_hz,
        "period": ctrl.period, "overruns": run.overruns, "board_status": run.board_status,
    }
    click.echo(f"{spec.name}, case {case}, {duration:g} s, {board.name} board")
    click.echo(f"  PIL: {summary['pil']}")
    click.echo(f"  SIL: {summary['sil']}")
    click.echo(f"  firmware commands against the references on the same samples: "
               f"{run.max_command_difference:.3g} relative: "
               + ("agree" if agree else "DIFFER") + f" (tolerance {COMMAND_TOLERANCE:g})")
    click.echo(f"  PIL - SIL in closed loop: pitch {run.max_pitch_difference:.3g} rad, position "
               f"{run.max_position_difference:.3g} m (the loops part at the sensors' resolution; "
               "docs/board.md)")
    click.echo(f"  instructions per period (estimator + trajectory + controller + duty map): "
               f"median {np.median(cycles):.0f}, worst {cycles.max()}, of {run.budget} cycles "
               f"at {board.clock.sysclk_hz / 1e6:g} MHz per {ctrl.period:g} s "
               f"({100 * cycles.max() / run.budget:.2g} %)")
    if out is not None:
        summary["generator"] = header_lines("pil", [(spec.path.name, spec.digest),
                                                    (ctrl.path.name, ctrl.digest),
                                                    (Path(board.path).name, board.digest)])
        r, s = run.pil, run.sil
        n = min(len(r.t), len(s.t))
        rows = ["t,x,x_ref,pitch,pitch_sil,pitch_estimate,torque_left,torque_right,safe,instructions"]
        rows += [f"{r.t[i]:.9g},{r.x[i]:.9g},{r.x_ref[i]:.9g},{r.pitch[i]:.9g},{s.pitch[i]:.9g},"
                 f"{r.pitch_est[i]:.9g},{r.torque_left[i]:.9g},{r.torque_right[i]:.9g},"
                 f"{r.safe[i]},{cycles[i]}" for i in range(n)]
        with output_dir(out) as tmp:
            (tmp / "pil.json").write_text(json.dumps(summary, indent=2) + "\n")
            (tmp / "pil.csv").write_text("\n".join(rows) + "\n")
        click.echo(f"wrote {out}")
    if not agree:
        raise SystemExit(1)
