"""Processor in the loop on the Arduino Uno: the arduino family's firmware on simavr's
ATmega328P (16 MHz) against the CasADi plant, as `twsbgen pil` runs the stm32f4 one in QEMU.

`make pil-simavr` builds twsb_pil.elf (the firmware and its drivers as flashed, with
twsb_pil_probe.c publishing each step's record at a marker on GPIOR0) and the host runner
twsb_pil_simavr (libsimavr), the board around the chip: the MPU-6050 answering on the TWI, the
encoders' quadrature lines, the UART's far end, and the motors' PWM read from Timer2 and the
bridge's pins; it bridges the pipes pil_in/pil_out of twsbgen.pil.QemuFirmware. Timer1's
compare interrupt runs the real step every period. twsbgen.pil.run_pil closes the loop and runs
SIL (sil.FirmwareReference) beside it.
"""

import json
import subprocess

import numpy as np
import pytest

from conftest import EXAMPLES, require_file, require_tool
from harness import assert_fault_latch
from twsbgen import boards, pil, sil
from twsbgen.errors import TwsbError
from twsbgen.spec import load_controller, load_robot

SIMAVR_HEADER = "/usr/include/simavr/sim_avr.h"
UNO = boards.get("arduino-uno")
BOARD_FILE = EXAMPLES / "board_arduino_uno.toml"
ROBOTS = {"paper": ("paper_sim.toml", "anpd_gains.toml"),          # 10 ms
          "hobby": ("hobby_12v.toml", "hobby_12v_gains.toml")}     # 10 ms
PERIOD = 0.01

pytestmark = pytest.mark.avr


def require_simavr():
    for tool in ("avr-gcc", "make", "cc"):
        require_tool(tool)
    require_file(SIMAVR_HEADER, "libsimavr-dev")


_MODELS = {}


def robot(name):
    """(model, controller, description) of a robot on the example Uno board file."""
    if name not in _MODELS:
        from twsbgen.model import derive
        spec, gains = ROBOTS[name]
        _MODELS[name] = (derive(load_robot(EXAMPLES / spec)), load_controller(EXAMPLES / gains),
                         UNO.load(BOARD_FILE))
    return _MODELS[name]


def test_the_recipe_builds_the_firmware_and_its_runner(tmp_path):
    """The family's PIL recipe: make pil-simavr, the runner's command line from {folder} and
    {elf}; the PIL build leaves the flashed one's objects alone (its own pil_*.o)."""
    require_simavr()
    from twsbgen.codegen.render import generate_c
    recipe = UNO.pil
    assert recipe is boards.get("arduino-nano").pil and recipe.target == "pil-simavr"
    assert recipe.command("/f", "/f/twsb_pil.elf") == ["/f/twsb_pil_simavr", "/f/twsb_pil.elf"]
    model_spec = load_robot(EXAMPLES / ROBOTS["paper"][0])
    files = generate_c(model_spec, load_controller(EXAMPLES / ROBOTS["paper"][1]), UNO,
                       description=UNO.load(BOARD_FILE))
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    out = subprocess.run(["make", "-s", "-C", str(tmp_path), "pil-simavr"], capture_output=True,
                         text=True)
    assert out.returncode == 0, out.stderr
    assert (tmp_path / "twsb_pil.elf").exists() and (tmp_path / "twsb_pil_simavr").exists()
    assert not (tmp_path / "twsb_drivers.o").exists() and (tmp_path / "pil_twsb_app.o").exists()
    # the flashed drivers, and the probe beside them
    assert (tmp_path / "pil_twsb_drivers.o").exists() and (tmp_path / "pil_twsb_pil_probe.o").exists()
    nm = subprocess.run(["avr-nm", str(tmp_path / "twsb_pil.elf")], capture_output=True,
                        text=True, check=True).stdout
    assert all(s in nm for s in ("twsb_pil_box", "twsb_encoder_skips", "twsb_telemetry_dropped"))


@pytest.mark.slow
def test_a_dead_imu_stops_the_motors_within_2_periods(tmp_path):
    """`twsbgen pil --board arduino-uno --fault imu-zero@1.5` (the paper robot armed and let go
    at 0.98 s): the firmware in simavr latches SENSOR on the 2nd zero sample (1.51 s), both
    commands 0 from then on; PIL's safe bits equal SIL's period by period; pil.json and pil.csv
    are written by the report as for the stm32f4."""
    require_simavr()
    from click.testing import CliRunner
    from twsbgen.cli import cli
    spec, gains = ROBOTS["paper"]
    out = tmp_path / "out"
    result = CliRunner().invoke(cli, [
        "pil", str(EXAMPLES / spec), "--controller", str(EXAMPLES / gains), "--board",
        "arduino-uno", "--board-file", str(BOARD_FILE), "--duration", "1.0", "--fault",
        "imu-zero@1.5", "--out", str(out)])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "pil.json").read_text())
    assert summary["agree"] and summary["max_command_difference"] == 0.0
    assert summary["max_pwm_difference"] == 0
    assert "PWM read from the pins against the firmware's duty: the same counts" in result.output
    assert summary["max_pitch_difference"] == 0.0
    assert summary["sysclk_hz"] == 16_000_000 and summary["budget_cycles"] == 160_000
    assert summary["instructions"]["max"] < 160_000 and summary["overruns"] == 0
    rows = [line.split(",") for line in (out / "pil.csv").read_text().splitlines()[1:]]
    t = np.array([float(r[0]) for r in rows])
    safe = np.array([int(r[8]) for r in rows])
    torque = np.array([[float(r[6]), float(r[7])] for r in rows])
    k = int(round(1.5 / PERIOD))
    assert t[k] == pytest.approx(1.5)
    first = int(np.nonzero(safe)[0][0])
    assert first - k + 1 <= 2 and safe[first] == sil.SAFE_SENSOR       # within 2 periods
    assert np.all(safe[first:] == sil.SAFE_SENSOR) and np.all(torque[first:] == 0)
    assert np.any(torque[:first] != 0)


RUNS = [(name, case, pulse) for name in ROBOTS for case, pulse in (("1", "printed"),
                                                                   ("2", "gravity_23deg"))]


@pytest.mark.slow
@pytest.mark.parametrize("name, case, pulse", RUNS)
def test_pil_in_simavr_balances_for_30_s(firmware_work, name, case, pulse):
    """30 s of case 1, and of case 2 under the gravity_23deg pulse, on the paper robot and the
    hobby robot: the firmware in simavr keeps the robot up with no safe bit and no overrun
    (settled or not: docs/board.md has the verdicts, the same in PIL and SIL); its
    commands equal the references' on the same samples (run_pil's check) and the closed loops
    agree with SIL (the same start, safe bits and stages; pitch within the sensors' parting);
    its compute per step stays within a quarter of the period."""
    require_simavr()
    model, ctrl, board = robot(name)
    run = pil.run_pil(model, ctrl, board, case=case, duration=30.0, pulse=pulse,
                      work=firmware_work("uno", name))
    r, s = run.pil, run.sil
    assert run.max_command_difference <= pil.COMMAND_TOLERANCE
    assert run.max_pwm_difference == 0          # the pins carry the duty map's counts
    assert r.release == s.release and r.release is not None
    assert not r.safe.any() and not r.metrics["fallen"] and run.overruns == 0
    assert not sil.verdict(r).startswith(("FELL", "NOT ARMED")), sil.verdict(r)
    assert sil.verdict(r).split(" (")[0] == sil.verdict(s).split(" (")[0]
    n = min(len(r.t), len(s.t))
    assert np.array_equal(r.safe[:n], s.safe[:n]) and np.array_equal(r.stage[:n], s.stage[:n])
    assert run.max_pitch_difference <= 0.05
    # issue 29's step budget, the safety checks included: at most 25 % of the 10 ms period
    # (with atan2f and acosf in the checks hobby_12v's worst step took 27 %)
    assert r.cycles.max() <= 0.25 * run.budget, (r.cycles.max(), run.budget)


# The stm32f4's fault table (tests/test_safety.py) on the Uno: kind, run (s), the safe bits and
# the period (from the fault's first sample) they latch in. The overrun latches a period earlier
# than on the F4 (docs/board.md): the AVR's control interrupt nests, so the late step itself
# counts the missed compare, and SIL's mirror does the same (the description's overrun_nests).
FAULTS = [
    ("imu-zero@1.5", 1.0, sil.SAFE_SENSOR, 2),
    ("imu-stuck@1.5", 1.0, sil.SAFE_SENSOR, 3),
    ("i2c-nack@1.5", 1.0, sil.SAFE_SENSOR, 2),
    ("i2c-hang@1.5", 0.7, sil.SAFE_SENSOR, 2),
    ("overrun@1.5", 1.0, sil.SAFE_OVERRUN, 1),
    ("encoder-stuck@1.5", 2.0, 0, None),
    ("i2c-nack@1.5-1.51", 1.5, 0, None),
    ("i2c-hang@1.5-1.51", 1.5, 0, None),
    ("imu-zero@0", 1.0, sil.SAFE_SENSOR, 2),
]


@pytest.mark.slow
@pytest.mark.parametrize("fault, duration, bits, period", FAULTS)
def test_the_fault_kinds_in_simavr(firmware_work, fault, duration, bits, period):
    """The kinds of `--fault` in simavr PIL: the latch, its period and the commands 0 after;
    PIL's safe bits equal SIL's period by period."""
    require_simavr()
    model, ctrl, board = robot("paper")
    faults = [sil.parse_fault(fault)]
    run = pil.run_pil(model, ctrl, board, case="1", duration=duration,
                      work=firmware_work("uno", "paper"), faults=faults)
    r = run.pil
    n = min(len(r.safe), len(run.sil.safe))
    assert np.array_equal(r.safe[:n], run.sil.safe[:n])
    assert (period is None) == (not bits)       # every latching row states its period
    assert_fault_latch(run, faults[0], bits, period, PERIOD)


@pytest.mark.slow
def test_the_drive_commands_in_simavr(firmware_work):
    """'V 0.1' and 'W 0.5' every 0.5 s from 3 s to 6.5 s reach the emulated ATmega328P as UART
    bytes into USART0.s receiver: the hobby robot drives and turns as in SIL, bit for bit, and
    stops on the timeout (docs/board.md, "Driving it"); while it drives, the step's compute stays
    within issue 29's quarter of the period (the drive's errors take the ANPD's sqrtf branches)."""
    require_simavr()
    model, ctrl, board = robot("hobby")
    faults = [sil.parse_fault(f"{kind}@{t:g}") for t in np.arange(3.0, 7.0, 0.5)
              for kind in ("speed=0.1", "turn=0.5")]
    run = pil.run_pil(model, ctrl, board, duration=10.0, work=firmware_work("uno", "hobby"),
                      faults=faults)
    r, s = run.pil, run.sil
    assert run.max_command_difference == 0 and run.max_pitch_difference == 0
    assert not r.safe.any() and len(r.commands) == len(faults)
    heading = 2 * model.spec.wheel_radius * r.delta / model.spec.track_width
    assert heading[-1] == pytest.approx(2 * model.spec.wheel_radius * s.delta[-1] / model.spec.track_width)
    assert 2.0 < heading[-1] < 2.5 and r.x_ref[-1] > 0.5 + 0.3     # the move's 0.5 m and the drive's
    assert r.cycles.max() <= 0.25 * run.budget, (r.cycles.max(), run.budget)


def test_a_nan_sample_is_refused_in_one_line(tmp_path):
    """The MPU-6050's registers are int16 counts: imu-nan cannot cross the TWI, and run_pil
    says so before it builds anything (the QEMU PIL and the host replay test the NaN path)."""
    model, ctrl, board = robot("paper")
    with pytest.raises(TwsbError, match=r"^--fault imu-nan: the arduino-uno board's PIL cannot "
                                        r"act it out \(.*int16.*\)$"):
        pil.run_pil(model, ctrl, board, duration=0.1, work=tmp_path,
                    faults=[sil.parse_fault("imu-nan@0.5")])


@pytest.mark.slow
def test_the_motor_model_runs_on_the_pins_pwm(firmware_work):
    """With --motor the plant takes the bridge's voltage from the PWM the runner reads off
    Timer2 and the direction pins (count / 255), and SIL from the duty map's reference rounded
    to the same counts: the loops agree to the bit, and the pins carry the firmware's counts."""
    require_simavr()
    model, ctrl, board = robot("hobby")
    run = pil.run_pil(model, ctrl, board, case="2", duration=3.0, pulse="gravity_23deg",
                      work=firmware_work("uno", "hobby"), motor=True)
    assert run.max_pwm_difference == 0
    assert run.max_pitch_difference == 0 and run.max_position_difference == 0
    assert run.pil.applied is not None and np.array_equal(run.pil.applied, run.sil.applied)
    assert not run.pil.safe.any()


@pytest.mark.slow
def test_the_mpu_model_holds_the_firmware_to_its_ranges(tmp_path):
    """The runner's MPU-6050 checks what the firmware wrote at init against the board file's
    ranges before it answers a data read: a driver that set another gyro range is a "fault" line,
    not a quietly scaled run."""
    require_simavr()
    model, ctrl, board = robot("paper")
    from twsbgen.codegen.render import generate_c
    files = generate_c(model.spec, ctrl, UNO, description=board)
    drivers = files["twsb_drivers.c"]
    wrong = drivers.replace("twsb_i2c_write(0x1Bu, ", "twsb_i2c_write(0x1Bu, 16u ^ ", 1)
    assert wrong != drivers
    for name, text in {**files, "twsb_drivers.c": wrong}.items():
        (tmp_path / name).write_text(text)
    firmware = pil.QemuFirmware(tmp_path, tmp_path / "run", UNO.pil, timeout=60)
    try:
        with pytest.raises(TwsbError, match="FS_SEL"):
            firmware.step(dict.fromkeys(sil.SAMPLE[:5], 0.0))
    finally:
        firmware.kill()
