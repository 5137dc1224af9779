"""Processor in the loop: the emulated firmware against the CasADi plant, one period at a time.

The board family's PIL recipe (Board.pil, twsbgen.boards) says how: the stm32f4 firmware is built
with its PIL I/O layer (make pil-qemu: the replay layer with -DTWSB_PIL) and booted in QEMU's
netduinoplus2 (an STM32F405: the STM32F407's Cortex-M4F core) with semihosting and -icount
shift=0, so TIM2 counts one per instruction. Every control period
its timer interrupt runs the real twsb_app_step; the I/O layer reads the sensor sample from the
named pipe pil_in, which the host fills from the plant through twsbgen.sil's sensor model, and
writes the step's result to pil_out. The host applies the command, integrates the plant over the
period and writes the next sample: the loop of :func:`twsbgen.sil.closed_loop_through_sensors`
with :class:`QemuFirmware` in place of the Python reference. The firmware's own count of the
step (safety checks, estimator, trajectory, controller, duty map; TIM2) gives the instructions
per period.

This module is the loop only; the use case of `twsbgen pil` is :mod:`twsbgen.app.pil`, what it
writes and prints :mod:`twsbgen.reports.pil`, its click shell :mod:`twsbgen.commands.pil`.
"""

from __future__ import annotations

import os
import select
import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import sil
from .errors import TwsbError
from .progress import note
from .sil.motor import pwm_counts
from .simulate import ClosedLoop

__all__ = ["QemuFirmware", "PilRun", "run_pil", "compare", "replay_commands", "instruction_budget",
           "PITCH_TOLERANCE", "COMMAND_TOLERANCE"]

# rad: PIL against SIL in closed loop over a short run (2 s of case 1). Over longer runs the two
# loops could part at the sensors' resolution: a state difference below an LSB never reaches the
# controller, so it would grow at the plant's unstable pole until the quantised sensors see it,
# and from then on feedback bounds it at that scale. The firmware's arithmetic is the
# references' to the bit (twsb_atan2f, twsb_powf, twsb_madd), so what is left is the plants'.
PITCH_TOLERANCE = 1e-4
# The firmware's commands against the references' on the same samples (PIL's own sensor log):
# |difference| <= COMMAND_TOLERANCE (1 + |command|), the bound of the codegen tests.
COMMAND_TOLERANCE = 1e-5
RECORD = ("tick", "safe", "status", "torque_left", "torque_right", "duty_left", "duty_right",
          "pitch", "pitch_rate", "phi_left_dot", "phi_right_dot", "position", "started", "cycles",
          "stage")


def _tool(name, recipe):
    if shutil.which(name) is None:
        raise TwsbError(f"{name} is not installed (PIL needs {', '.join(recipe.tools)}: "
                        f"{recipe.install})")


def _clean_env():
    # A make inside make (the test suite's) must not inherit the outer jobserver.
    return {k: v for k, v in os.environ.items() if k not in ("MAKEFLAGS", "MAKELEVEL", "MFLAGS")}


class QemuFirmware:
    """The firmware in ``folder`` (emit-c output) built and run as ``recipe`` (a family's
    PilRecipe) says, from ``work``: in QEMU for stm32f4, or whatever emulator the recipe's
    command line starts (PilRecipe.command), as long as it speaks the pipes' protocol.
    step(sensors) has FirmwareReference's interface, plus the step's instruction count
    ("cycles"). ``timeout``: seconds to wait for any one line. With a recipe that reads the
    PWM from the pins (PilRecipe.pwm_top) the step's duties are the pins' (count / pwm_top);
    ``rebuild``: make every target again (make -B) rather than what is out of date; and
    ``pwm_difference`` keeps the largest |pins - the count of the firmware's own duty| over
    the steps that drive the motors (0: the drivers write what the duty map computed)."""

    def __init__(self, folder, work, recipe, timeout=120.0, rebuild=False):
        for tool in recipe.tools:
            _tool(tool, recipe)
        folder, self.work = Path(folder), Path(work)
        # rebuild: every target made again (make -B), whatever the objects' times say
        build = subprocess.run(["make", "-s", *(["-B"] if rebuild else []), "-C", str(folder),
                                recipe.target],
                               capture_output=True, text=True, env=_clean_env())
        if build.returncode:
            raise TwsbError(f"make {recipe.target} failed in {folder}: "
                            f"{build.stderr.strip()[-2000:]}")
        self.work.mkdir(parents=True, exist_ok=True)
        for name in ("pil_in", "pil_out"):
            path = self.work / name
            if path.exists():
                path.unlink()
            os.mkfifo(path)
        self.timeout = timeout
        self.pwm_top = recipe.pwm_top
        self.pwm_difference = 0 if recipe.pwm_top else None
        elf = str((folder / recipe.elf).resolve())
        # a file, not a pipe: an emulator that writes more than a pipe holds would block
        self.errors = open(self.work / "emulator.err", "w+")
        self.process = subprocess.Popen(recipe.command(folder.resolve(), elf),
                                        cwd=self.work, stdout=subprocess.DEVNULL,
                                        stderr=self.errors, text=True)
        # The firmware opens pil_in, then pil_out: open them in the same order.
        self.sensors = open(self.work / "pil_in", "w")
        self.results = open(self.work / "pil_out", "r")
        self.board_status = int(self._line().split()[1])
        self.end = None

    def _error_tail(self):
        """The emulator's last 500 characters of stderr."""
        self.errors.flush()
        self.errors.seek(0)
        return self.errors.read()[-500:]

    def _line(self):
        ready, _, _ = select.select([self.results], [], [], self.timeout)
        line = self.results.readline() if ready else ""
        if not line:
            self.kill()
            err = self._error_tail()
            raise TwsbError(f"the emulated firmware stopped answering ({err.strip()[:500]})")
        return line

    def step(self, sample):
        values = [np.float32(sample[k]) for k in sil.SAMPLE[:5]]
        event = int(sample.get("event", 0))     # the peripheral model's fault event, if any
        text = f" {sample['command']}" if event == sil.EVENT_COMMAND else ""   # a UART line
        self.sensors.write(" ".join(f"{float(v):.9g}" for v in values)
                           + (f" {event}" if event else "") + text + "\n")
        self.sensors.flush()
        fields = self._line().split()
        if fields[0] in ("end", "fault"):
            raise TwsbError(f"the emulated firmware ended early: {' '.join(fields)}")
        row = dict(zip(RECORD, fields))
        # %.9g identifies a float32 but is not it: round back to float32.
        out = {k: float(np.float32(row[k])) for k in ("torque_left", "torque_right", "pitch", "pitch_rate",
                                           "phi_left_dot", "phi_right_dot", "position",
                                           "duty_left", "duty_right")}
        out.update(status=int(row["status"]), safe=int(row["safe"]), cycles=int(row["cycles"]),
                   tick=int(row["tick"]), stage=int(row["stage"]))
        out["motors"] = out["safe"] == 0 and out["stage"] >= sil.STAGE_ARMED
        if self.pwm_top:
            pins = [int(v) for v in fields[len(RECORD):len(RECORD) + 2]]
            if len(pins) != 2:
                raise TwsbError(f"the emulator's record has no PWM: {' '.join(fields)}")
            if out["motors"]:
                self.pwm_difference = max(
                    [self.pwm_difference] + [int(abs(p - pwm_counts(out[k], self.pwm_top)))
                                             for p, k in zip(pins, ("duty_left", "duty_right"))])
            out["duty_left"], out["duty_right"] = (p / self.pwm_top for p in pins)
        return out

    def close(self):
        if self.process.poll() is None and self.end is None:
            try:
                self.sensors.write("end\n")
                self.sensors.flush()
                self.end = self._line().split()
                self.process.wait(timeout=self.timeout)
            except (OSError, TwsbError, subprocess.TimeoutExpired):
                self.kill()
        for f in (self.sensors, self.results, self.errors):
            try:
                f.close()
            except OSError:
                pass

    def kill(self):
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()


@dataclass
class PilRun:
    """The PIL run, the SIL run of the same scenario and sensor noise, and what they show."""
    pil: sil.SilRun
    sil: sil.SilRun
    max_pitch_difference: float      # rad, true plant pitch, PIL against SIL
    max_position_difference: float   # m
    max_command_difference: float    # relative, the references on PIL's own samples
    budget: int                      # cycles at SYSCLK per control period
    board_status: int
    overruns: int | None
    # counts: the pins' PWM against the firmware's duty (QemuFirmware.pwm_difference); None
    # where the emulator reads no pins
    max_pwm_difference: int | None = None


def _holds(path: Path, text: str) -> bool:
    """True when ``path`` is a file of exactly ``text``."""
    try:
        return path.read_text() == text
    except (OSError, UnicodeDecodeError):
        return False


def instruction_budget(board, period) -> int:
    """Cycles per control period at the board's SYSCLK."""
    return int(round(board.clock.sysclk_hz * period))


def compare(a: sil.SilRun, b: sil.SilRun):
    """(max |pitch difference| rad, max |position difference| m) over the common samples."""
    n = min(len(a.t), len(b.t))
    return (float(np.max(np.abs(a.pitch[:n] - b.pitch[:n]))),
            float(np.max(np.abs(a.x[:n] - b.x[:n]))))


def replay_commands(files, board, controller, run: sil.SilRun,
                    twin: sil.SilRun | None = None) -> float:
    """The largest |firmware command - reference command| / (1 + |reference|) when the
    references of ``files`` are fed the samples the emulated firmware got in ``run``, over the
    steps that drive the motors. ``twin``: the references' own run (SIL) of the same scenario;
    where it got the very samples and UART lines ``run`` got, bit for bit, the references'
    commands on them are the ones it recorded (SilRun.commanded), read instead of computed again
    (the references are deterministic: the same inputs give the same outputs)."""
    if twin is not None and _same_inputs(run, twin):
        reference = twin.commanded
    else:
        firmware = sil.FirmwareReference(files, board, controller)
        reference = np.zeros((len(run.sensors), 2))
        for i, row in enumerate(run.sensors):
            sample = dict(zip(sil.SAMPLE, row))
            sample["event"] = int(sample["event"])
            if i in run.commands:
                sample["command"] = run.commands[i]
            cmd = firmware.step(sample)
            reference[i] = cmd["torque_left"], cmd["torque_right"]
    # the motors are off while safe or before arming: the applied torque is 0 on both sides
    on = run.safe == 0
    if run.stage is not None:
        on &= run.stage >= sil.STAGE_ARMED
    got = np.column_stack([run.torque_left, run.torque_right])[on]
    return float(np.max(np.abs(got - reference[on]) / (1 + np.abs(reference[on])), initial=0.0))


def _same_inputs(run: sil.SilRun, twin: sil.SilRun) -> bool:
    """True when ``twin`` recorded its commands and its references got ``run``'s samples and
    UART lines, bit for bit."""
    return (twin.commanded is not None and run.sensors.shape == twin.sensors.shape
            and run.sensors.tobytes() == twin.sensors.tobytes() and run.commands == twin.commands)


def run_pil(model, controller, board, case="1", duration=10.0, seed=0, work=None,
            timeout=120.0, pulse="printed", faults=(), motor=False) -> PilRun:
    """PIL of ``case`` over ``duration`` s and the SIL run it is compared with (the same sensor
    model and seed). ``work``: folder for the firmware build and the pipes (default: a
    temporary folder, removed afterwards); a folder that already holds these very firmware
    files and their ELF is not written again and its build is make's (nothing to do after a
    finished one), any other is written and built from scratch (make -B), so reusing one for
    the runs of one firmware builds it once; ``pulse``: case 2's reading (sil.board_scenario);
    ``faults``: sil.Fault records injected into the sensor samples and the peripheral model's
    events (sil.FaultySensors; the firmware's I/O layer acts the events out), in both runs;
    ``motor``: the board file's bridge and motors between the duty and the plant in both
    (sil.motor_model: the firmware's own duties in PIL, the duty map's reference in SIL)."""
    from . import boards
    recipe = boards.get(board.family).pil
    if recipe is None:
        raise TwsbError(f"the {board.family} board family has no processor-in-the-loop run")
    refused = dict(recipe.refuses)
    for f in faults:
        if f.kind in refused:
            raise TwsbError(f"--fault {f.kind}: the {board.family} board's PIL cannot act it out "
                            f"({refused[f.kind]})")
    loop = ClosedLoop(model, controller)
    files = sil.firmware_files(model, controller, board, loop.law)
    scenario = sil.board_scenario(board, case, duration, pulse, controller.period)
    go, hold = board.start_on == "command", sil.hold_limit(board)
    drive = sil.motor_model(board, controller, model.spec) if motor else None
    latency = sil.sample_latency(board, controller.period)

    def sensors():
        return sil.FaultySensors(sil.SensorModel(sil.ImuModel(model, board.imu.position), board,
                                                 tuple(model.spec.slots), seed=seed), faults)
    reference = sil.closed_loop_through_sensors(
        loop, sensors(), sil.FirmwareReference(files, board, controller), scenario, go, hold,
        motor=drive, latency=latency)
    with tempfile.TemporaryDirectory(prefix="twsb_pil_") as tmp:
        root = Path(work) if work is not None else Path(tmp)
        folder = root / "firmware"
        folder.mkdir(parents=True, exist_ok=True)
        stale = [name for name, text in files.items() if not _holds(folder / name, text)]
        for name in stale:
            (folder / name).write_text(files[name])
        # no ELF: no finished build (one cut short may have left an object half written)
        rebuild = bool(stale) or not (folder / recipe.elf).is_file()
        note("ran the SIL reference; building the firmware")
        firmware = QemuFirmware(folder, root / "run", recipe, timeout=timeout, rebuild=rebuild)
        note("built the firmware; running it in the emulator")
        emulated = sil.closed_loop_through_sensors(loop, sensors(), firmware, scenario, go, hold,
                                                   desc="pil", motor=drive, latency=latency)
    pitch, position = compare(emulated, reference)
    command = replay_commands(files, board, controller, emulated, twin=reference)
    overruns = int(firmware.end[2]) if firmware.end and len(firmware.end) > 2 else None
    return PilRun(pil=emulated, sil=reference, max_pitch_difference=pitch,
                  max_position_difference=position, max_command_difference=command,
                  budget=instruction_budget(board, controller.period),
                  board_status=firmware.board_status, overruns=overruns,
                  max_pwm_difference=firmware.pwm_difference)
