"""The use case of `twsbgen pil`: the emulated firmware against the plant (processor in the loop),
beside its Python references (software in the loop), and its folder.

This module owns :func:`pil`, :func:`pil_family` (a board family that has a PIL run, refused
before any loading otherwise), :class:`PilOptions` and :class:`PilResult`. The loops are
:mod:`twsbgen.pil`'s and :mod:`twsbgen.sil`'s (the board family's recipe, twsbgen.boards); what
pil writes (pil.json, pil.csv) and prints is :mod:`twsbgen.reports.pil`; the click shell is
:mod:`twsbgen.commands.pil`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import TwsbError

if TYPE_CHECKING:
    from ..boards import Board
    from ..model import Model
    from ..pil import PilRun
    from ..spec import ControllerSpec, RobotSpec

__all__ = ["PilOptions", "PilResult", "pil_family", "parse_faults", "pil"]


@dataclass(frozen=True)
class PilOptions:
    """The run of `twsbgen pil`.

    case: "1" (the board file's move, no external force) or "2" (plus the pitch pulse at 3 s);
    pulse: case 2's reading ("printed": 0.4014 in the pitch disturbance input's unit,
        "gravity_23deg": the gravity torque at 23 deg); duration: simulated time (s) of the
        scenario, after the start sequence (the robot held still and upright until armed);
    seed: the seed of the sensor noise; timeout: seconds to wait for the emulated firmware's
        answer to one sample; faults: twsbgen.sil.Fault records to inject (sil.parse_fault);
    motor: the board file's H-bridge and DC motors between the firmware's duty and the plant
        (twsbgen.sil.MotorModel), in both runs; else the command drives the plant directly.
    TwsbError (one line) on another case.
    """
    case: str = "1"
    pulse: str = "printed"
    duration: float = 10.0
    seed: int = 0
    timeout: float = 120.0
    faults: tuple = ()
    motor: bool = False

    def __post_init__(self):
        if self.case not in ("1", "2"):
            raise TwsbError(f"unknown case '{self.case}' for pil (choose 1, 2)")


@dataclass(frozen=True)
class PilResult:
    """A PIL run and what it shows.

    spec, controller, board (the family's description: its clock, IMU, ...), options;
    run: the twsbgen.pil.PilRun (the PIL and SIL runs, their largest pitch (rad) and position
    (m) differences, the firmware's commands against the references' on the same samples
    (relative), the instruction budget per period); agree: that command difference is within
    twsbgen.pil.COMMAND_TOLERANCE; out: the folder written, or None.
    """
    spec: RobotSpec
    controller: ControllerSpec
    board: object
    options: PilOptions
    run: PilRun
    agree: bool
    out: Path | None = None


def pil_family(name: str) -> Board:
    """The board family ``name`` (twsbgen.boards.get), refused with one line when it has no
    processor-in-the-loop recipe: before anything is loaded, as it has no description to load."""
    from .. import boards
    family = boards.get(name)
    if family.pil is None:
        with_pil = ", ".join(b.name for b in boards.BOARDS.values() if b.pil is not None)
        raise TwsbError(f"--board {family.name} has no processor-in-the-loop run (boards with "
                        f"one: {with_pil})")
    return family


def parse_faults(texts) -> tuple:
    """The --fault values (KIND[=X]@T[-T2]) as twsbgen.sil.Fault records; TwsbError (one line)
    on the first bad one."""
    from ..sil import parse_fault
    return tuple(parse_fault(text) for text in texts)


def pil(robot: RobotSpec | Model, controller: ControllerSpec, family: Board, board,
        options: PilOptions = PilOptions(), out: str | Path | None = None) -> PilResult:
    """Run the firmware of ``family`` (one with a PIL recipe: :func:`pil_family`) built for the
    description ``board`` (family.description(board_file)) in its emulator against the CasADi
    plant of ``robot`` (a RobotSpec, derived here, or a Model), and the same loop with the
    firmware's Python references; with ``out``, pil.json and pil.csv are written there (all
    or nothing). Needs the recipe's tools (arm-none-eabi-gcc, make, qemu-system-arm for
    stm32f4). The board is checked against the controller and the robot first."""
    from ..pil import COMMAND_TOLERANCE, run_pil
    from .inputs import model_of, spec_of

    from ..simulate import Scenario, require_runs, scenario_steps
    spec = spec_of(robot)
    family.check(board, controller, spec)
    # SIL's and PIL's runs, sized before anything is derived or built (the start sequence aside)
    require_runs(spec, controller, scenario_steps(Scenario(duration=options.duration),
                                                  controller.period), 1, "--duration")
    run = run_pil(model_of(robot), controller, board, case=options.case,
                  duration=options.duration, seed=options.seed, timeout=options.timeout,
                  pulse=options.pulse, faults=options.faults, motor=options.motor)
    result = PilResult(spec, controller, board, options, run,
                       bool(run.max_command_difference <= COMMAND_TOLERANCE),
                       None if out is None else Path(out))
    if out is not None:
        from ..reports.pil import write_pil
        write_pil(result, result.out)
    return result
