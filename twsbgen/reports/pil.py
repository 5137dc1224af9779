"""What `twsbgen pil` writes and prints: pil.json (the verdicts, the differences, the instruction
counts) and pil.csv (the run, sample by sample), and the summary lines, from an
:class:`~twsbgen.app.pil.PilResult`.

The loops are :mod:`twsbgen.pil` (the emulated firmware) and :mod:`twsbgen.sil` (its
references); the use case is :mod:`twsbgen.app.pil`, the click shell :mod:`twsbgen.commands.pil`.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .folders import header_lines, output_dir

__all__ = ["pil_summary", "pil_csv", "write_pil", "summary_lines"]


def pil_summary(result) -> dict:
    """pil.json's figures: case, duration (s), seed, both verdicts, the largest differences
    (pitch in rad, position in m, commands relative; the PWM read from the pins against the
    firmware's duty in counts, None where the emulator reads no pins), the instruction counts
    per period and the budget at SYSCLK (Hz), the control period (s), overruns and the board's
    status."""
    from ..pil import COMMAND_TOLERANCE
    from ..sil import verdict
    run, options, board = result.run, result.options, result.board
    cycles = run.pil.cycles
    return {
        "case": options.case, **({"pulse": options.pulse} if options.case == "2" else {}),
        "duration": options.duration, "seed": options.seed,
        "pil": verdict(run.pil), "sil": verdict(run.sil),
        "max_pitch_difference": run.max_pitch_difference,
        "max_position_difference": run.max_position_difference,
        "max_command_difference": run.max_command_difference,
        "command_tolerance": COMMAND_TOLERANCE, "agree": result.agree,
        "max_pwm_difference": run.max_pwm_difference,
        "instructions": {"min": int(cycles.min()), "median": float(np.median(cycles)),
                         "max": int(cycles.max())},
        "armed_at": run.pil.release,
        "budget_cycles": run.budget, "sysclk_hz": board.clock.sysclk_hz,
        "period": result.controller.period, "overruns": run.overruns,
        "board_status": run.board_status,
        "faults": [{"kind": f.kind, "start": f.start, "end": f.end, "value": f.value}
                   for f in options.faults],
        "motor": _motor(result),
        "sample_latency_periods": _latency(result),
    }


def _latency(result):
    """Periods from a sample's instant to the step that uses it (twsbgen.sil.sample_latency)."""
    from ..sil import sample_latency
    return sample_latency(result.board, result.controller.period)


def _motor(result):
    """The motor model in the loop as a dict (twsbgen.sil.MotorModel's fields), None without."""
    if not result.options.motor:
        return None
    from dataclasses import asdict
    from ..sil import motor_model
    return asdict(motor_model(result.board, result.controller, result.spec))


def _motor_line(result):
    motor = _motor(result)
    if motor is None:
        return "  motor: not modelled (the command drives the plant; --motor puts the bridge and motors in)"
    from .. import boards
    tm = boards.get(result.board.family).default_description().torque_model
    line = (f"  motor in the loop ({motor['command']} command): supply {motor['supply_voltage']:g} V, "
            f"kt {motor['torque_constant']:g} N m/A, ke {motor['back_emf_constant']:g} V s/rad, "
            f"Ra {motor['resistance']:g} ohm, "
            + (f"{motor['pwm_top']} PWM steps" if motor["pwm_top"] else "continuous duty")
            + f", deadband {motor['deadband']:g} V, supply resistance {motor['supply_resistance']:g} ohm")
    if motor["command"] == "torque" and all(
            motor[k] == tm[k] for k in ("torque_constant", "back_emf_constant", "resistance")):
        line += " (kt, ke, Ra are the board defaults, placeholders: put your motor's in [motors])"
    return line


def pil_csv(result) -> str:
    """pil.csv: per sample, t (s), x, x_ref (m), the PIL and SIL pitch and the firmware's pitch
    estimate (rad), both commands as applied (0 while safe), the safe bits, the step's
    instructions, the injected fault's event (twsbgen.sil.EVENT_*, 0 none) and the start
    sequence's stage (twsbgen.sil.STAGE_*); t from power-on (the robot let go when armed);
    with --motor, the plant's input at each period's start (input_left, input_right: the motors'
    torques in N m, or the bridge's voltages in V); for a robot with a heading and a track width
    (roles.track_width), the plant's heading (rad, positive left: 2 R delta / track)."""
    r, s, cycles = result.run.pil, result.run.sil, result.run.pil.cycles
    n = min(len(r.t), len(s.t))
    applied = r.applied
    heading = _heading(result, r)
    rows = ["t,x,x_ref,pitch,pitch_sil,pitch_estimate,torque_left,torque_right,safe,instructions,"
            "event,stage" + (",input_left,input_right" if applied is not None else "")
            + (",heading" if heading is not None else "")]
    rows += [f"{r.t[i]:.9g},{r.x[i]:.9g},{r.x_ref[i]:.9g},{r.pitch[i]:.9g},{s.pitch[i]:.9g},"
             f"{r.pitch_est[i]:.9g},{r.torque_left[i]:.9g},{r.torque_right[i]:.9g},"
             f"{r.safe[i]},{cycles[i]},{int(r.sensors[i, -1])},{r.stage[i]}"
             + (f",{applied[i, 0]:.9g},{applied[i, 1]:.9g}" if applied is not None else "")
             + (f",{heading[i]:.9g}" if heading is not None else "")
             for i in range(n)]
    return "\n".join(rows) + "\n"


def _heading(result, run):
    """The plant's heading (rad) over ``run``, None without a differential mode or track width."""
    spec = result.spec
    if run.delta is None or not spec.structure.has_differential or spec.track_width is None:
        return None
    return 2 * spec.wheel_radius * run.delta / spec.track_width


def _drive_line(result):
    """The drive commands sent (--fault speed=/turn=) and where they took the robot, or None."""
    run = result.run.pil
    if not run.commands:
        return None
    dt = result.controller.period
    sent = ", ".join(f"{text} at {i * dt:.2f} s" for i, text in sorted(run.commands.items()))
    heading = _heading(result, run)
    return (f"  drive: {sent}; at the end the position reference is {run.x_ref[-1]:.4g} m"
            + (f", the heading {heading[-1]:.4g} rad" if heading is not None else
               " (this robot takes no turn: no heading or no roles.track_width)"))


def write_pil(result, out):
    """OUT/pil.json (with the generator's header lines) and OUT/pil.csv, all or nothing."""
    spec, ctrl, board = result.spec, result.controller, result.board
    summary = pil_summary(result)
    summary["generator"] = header_lines("pil", [(spec.path.name, spec.digest),
                                                (ctrl.path.name, ctrl.digest),
                                                (Path(board.path).name, board.digest)])
    rows = pil_csv(result)
    with output_dir(out) as tmp:
        (tmp / "pil.json").write_text(json.dumps(summary, indent=2) + "\n")
        (tmp / "pil.csv").write_text(rows)


def summary_lines(result):
    """What `twsbgen pil` prints: the run, both verdicts, the firmware's commands against the
    references, PIL - SIL in closed loop, the instructions per period against the budget."""
    from ..pil import COMMAND_TOLERANCE
    from ..sil import verdict
    run, options, board, ctrl = result.run, result.options, result.board, result.controller
    cycles = run.pil.cycles
    yield f"{result.spec.name}, case {options.case}, {options.duration:g} s, {board.name} board"
    armed = run.pil.release
    yield ("  start: held still and upright from power-on, "
           + (f"calibrated and armed at {armed:.2f} s; the scenario's clock starts there"
              if armed is not None else "never armed: let go with the motors off"))
    yield _motor_line(result)
    if _latency(result):
        yield ("  IMU read in the background (imu.read): the firmware uses each sample one period "
               "later, and so does the SIL beside it")
    drive = _drive_line(result)
    if drive:
        yield drive
    yield f"  PIL: {verdict(run.pil)}"
    yield f"  SIL: {verdict(run.sil)}"
    yield (f"  firmware commands against the references on the same samples: "
           f"{run.max_command_difference:.3g} relative: "
           + ("agree" if result.agree else "DIFFER") + f" (tolerance {COMMAND_TOLERANCE:g})")
    if run.max_pwm_difference is not None:
        yield ("  PWM read from the pins against the firmware's duty: "
               + (f"{run.max_pwm_difference} counts apart: DIFFER" if run.max_pwm_difference
                  else "the same counts"))
    yield (f"  PIL - SIL in closed loop: pitch {run.max_pitch_difference:.3g} rad, position "
           f"{run.max_position_difference:.3g} m (the loops part at the sensors' resolution; "
           "docs/board.md)")
    yield ("  instructions per period (safety checks, estimator, trajectory, controller, duty map): "
           f"median {np.median(cycles):.0f}, worst {cycles.max()}, of {run.budget} cycles "
           f"at {board.clock.sysclk_hz / 1e6:g} MHz per {ctrl.period:g} s "
           f"({100 * cycles.max() / run.budget:.2g} %)")
