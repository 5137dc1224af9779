"""The arduino family's firmware on simavr's ATmega328P (16 MHz) with an MPU-6050 on its TWI
(tests/arduino_sim.c): the bare build as flashed, run for a few emulated seconds.

It shows the chip's side working together: Timer1's period (telemetry lines 10 periods apart,
to the cycle), the TWI driver reading the MPU-6050 and retrying a NACK (issue 26's
robustness), the start sequence reaching ARMED, the safety layer latching an absent or a
vanishing IMU and an overrun, and the watchdog resetting a hung step with the reset cause
reported (MCUSR WDRF). simavr's TWI is a message model, so a bus held low or a lost
arbitration cannot be made there; tests/test_i2c.py's register-level fake covers those for
the F4's driver, whose sequence this one follows.
"""

import subprocess
from pathlib import Path

import pytest

from conftest import EXAMPLES, require_file, require_tool
from twsbgen import boards
from twsbgen.codegen.render import generate_c
from twsbgen.spec import load_controller, load_robot

RUNNER = Path(__file__).with_name("arduino_sim.c")
SIMAVR_HEADER = "/usr/include/simavr/sim_avr.h"
F_CPU = 16_000_000
UNO = boards.get("arduino-uno")
EXAMPLE = EXAMPLES / "board_arduino_uno.toml"
PAPER = (EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml")        # 10 ms
HOBBY = (EXAMPLES / "hobby_12v.toml", EXAMPLES / "hobby_12v_gains.toml")   # 10 ms
# telemetry fields (twsb_drivers.c): tick safe status pitch pitch_rate phi_l phi_r tau_l tau_r
# cycles cycles_max overruns board_status stage gyro_bias cal_restarts
TICK, SAFE, CYCLES, CYCLES_MAX, OVERRUNS, BOARD, STAGE = 0, 1, 9, 10, 11, 12, 13
SAFE_SENSOR, SAFE_OVERRUN = 2, 4
BOARD_IMU_FAULT, BOARD_WATCHDOG_RESET = 2, 4
STAGE_ARMED = 2

pytestmark = pytest.mark.avr


@pytest.fixture(scope="module")
def runner(tmp_path_factory):
    for tool in ("avr-gcc", "avr-nm", "make", "cc"):
        require_tool(tool)
    require_file(SIMAVR_HEADER, "libsimavr-dev")
    out = tmp_path_factory.mktemp("arduino_sim") / "arduino_sim"
    subprocess.run(["cc", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-isystem",
                    "/usr/include/simavr", str(RUNNER), "-lsimavr", "-o", str(out)], check=True)
    return out


def build(folder, robot=PAPER, board_text=None, user_c=None):
    folder.mkdir(parents=True, exist_ok=True)
    board_file = EXAMPLE
    if board_text is not None:
        board_file = folder.parent / f"{folder.name}.toml"
        board_file.write_text(board_text)
    files = generate_c(load_robot(robot[0]), load_controller(robot[1]), UNO,
                       description=UNO.load(board_file))
    for name, text in files.items():
        (folder / name).write_text(text)
    if user_c is not None:
        (folder / "twsb_user.c").write_text(user_c)
    subprocess.run(["make", "-s", "-C", str(folder)], check=True, capture_output=True)
    return folder / "twsb_firmware.elf"


def symbol(elf, name):
    """The SRAM address of ``name`` (avr-nm's data-space value less 0x800000)."""
    out = subprocess.run(["avr-nm", str(elf)], check=True, capture_output=True, text=True).stdout
    value = next(line.split()[0] for line in out.splitlines() if line.split()[-1] == name)
    return int(value, 16) - 0x800000


def run(runner, elf, seconds, mode="mpu", n=0):
    """(telemetry lines as (cycle, fields)), the TWI counts, the resets, the stack's peak."""
    out = subprocess.run([str(runner), str(elf), str(seconds), mode, str(n),
                          str(symbol(elf, "twsb_i2c_counts"))], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
    lines, counts, resets, stack = [], None, None, None
    for line in out.stdout.splitlines():
        words = line.split()
        if words[0] == "counts":
            counts = dict(zip(("nacks", "bus_errors", "arbitration_lost", "busy", "timeouts",
                               "retries", "recoveries", "failed"), map(int, words[1:])))
        elif words[0] == "resets":
            resets = int(words[1])
        elif words[0] == "stack":
            stack = int(words[1])
        elif words[0] != "cycles" and len(words) == 17:
            lines.append((int(words[0]), [int(w) for w in words[1:]]))
    return lines, counts, resets, stack


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    return build(tmp_path_factory.mktemp("paper") / "fw")


def test_the_period_the_imu_and_the_start_sequence(runner, paper):
    """Timer1: a line every 10 steps, 10 x 160,000 cycles apart; the MPU-6050 read every
    period without an error; calibration (0.5 s) and the arming hold (0.5 s) pass, the robot
    is ARMED."""
    lines, counts, resets, stack = run(runner, paper, 2.0)
    assert len(lines) >= 15 and resets == 0
    ticks = [f[TICK] for _, f in lines]
    assert ticks == list(range(0, 10 * len(lines), 10))
    # the line leaves at the end of its step, whose length varies by some 10,000 cycles; the
    # periods do not: no drift over the run
    ten = 10 * F_CPU // 100
    gaps = [b[0] - a[0] for a, b in zip(lines[1:], lines[2:])]
    assert all(abs(g - ten) < 30_000 for g in gaps), gaps
    assert abs(lines[-1][0] - lines[1][0] - ten * (len(lines) - 2)) < 30_000
    last = lines[-1][1]
    assert last[SAFE] == 0 and last[BOARD] == 0 and last[OVERRUNS] == 0
    assert last[STAGE] >= STAGE_ARMED
    assert counts == dict.fromkeys(counts, 0)
    # the step (IMU read, estimator, controller, safety, telemetry) within the 10 ms period
    assert max(f[CYCLES_MAX] for _, f in lines) < F_CPU // 100
    # SRAM: the static part (avr-size's data + bss) and the stack's peak in the run fit 2 KiB
    size = subprocess.run(["avr-size", str(paper)], check=True, capture_output=True,
                          text=True).stdout.splitlines()[1].split()
    assert int(size[1]) + int(size[2]) + stack < 2048 - 256, (size, stack)


def test_a_nack_at_init_is_counted_and_retried(runner, paper):
    lines, counts, _, _ = run(runner, paper, 1.2, "nack", 2)
    assert counts["nacks"] == 2 and counts["retries"] == 2 and counts["failed"] == 0
    assert lines[-1][1][SAFE] == 0 and lines[-1][1][BOARD] == 0


def test_an_absent_imu_is_an_init_fault_and_the_motors_stay_off(runner, paper):
    """Every try of WHO_AM_I NACKed: the board reports the IMU fault, the app latches SENSOR,
    and the steps go on at the period (a failing read stays within its deadline)."""
    lines, counts, _, _ = run(runner, paper, 1.0, "absent")
    assert counts["failed"] >= 1 and counts["nacks"] >= 3
    for _, f in lines:
        assert f[BOARD] & BOARD_IMU_FAULT and f[SAFE] & SAFE_SENSOR
        assert f[OVERRUNS] == 0 and f[CYCLES_MAX] < F_CPU // 100
    assert [f[TICK] for _, f in lines] == list(range(0, 10 * len(lines), 10))


def test_an_imu_that_vanishes_latches_the_sensor_fault(runner, paper):
    """Armed and reading, then the MPU stops answering at 1.3 s: each read fails its three
    tries within the deadline, and after imu.max_missed (1) held samples SENSOR latches."""
    lines, counts, _, _ = run(runner, paper, 2.0, "vanish", 1300)
    before = [f for c, f in lines if c < 1.3 * F_CPU]
    after = [f for c, f in lines if c > 1.35 * F_CPU]
    assert before and after and before[-1][SAFE] == 0 and before[-1][STAGE] >= STAGE_ARMED
    assert all(f[SAFE] & SAFE_SENSOR for f in after)
    assert counts["failed"] >= 2 and counts["nacks"] >= counts["failed"]
    assert all(f[OVERRUNS] == 0 for f in after)


HANG = '''#include "twsb_board.h"

void twsb_user_init(void)
{
}

/* The test's hang: the step stops returning at tick 30 of the first run after power-on, so
 * the watchdog is no longer fed. */
void twsb_user_step(twsb_app_t *app)
{
    if (app->tick == 30u && (twsb_board.status & TWSB_BOARD_WATCHDOG_RESET) == 0u) {
        for (;;) {
        }
    }
}
'''


def test_the_watchdog_resets_a_hung_step_and_says_so(runner, tmp_path):
    """The AVR watchdog (64 ms for a 10 ms period) resets the chip when a step hangs; after the
    reset MCUSR's WDRF shows as the board status bit 4, and the steps start again."""
    elf = build(tmp_path / "hang", user_c=HANG)
    lines, _, resets, _ = run(runner, elf, 1.5)
    assert resets == 1
    ticks = [f[TICK] for _, f in lines]
    restart = ticks.index(0, 1)
    assert ticks[:restart] == [0, 10, 20, 30] or ticks[:restart] == [0, 10, 20]
    hung = lines[restart - 1][0]
    assert lines[restart][0] - hung > 0.064 * F_CPU       # the watchdog's time, then the reset
    assert all(f[BOARD] & BOARD_WATCHDOG_RESET for _, f in lines[restart:])
    assert not any(f[BOARD] & BOARD_WATCHDOG_RESET for _, f in lines[:restart])


@pytest.mark.slow
def test_the_observer_does_not_fit_4_ms_and_the_overrun_latches(runner, tmp_path):
    """The AVR's limit (docs/board.md): with the observer hobby_12v's longest step (a telemetry
    line's) takes about 67,000 cycles (of it about 44,000 the checks, estimator and controller),
    so at a 4 ms period (64,000) it overruns and the safety layer latches OVERRUN (its shipped
    gains are for 10 ms, which fits; 5 ms is at the limit: 79,824 of 80,000 at most, one
    overrun in 2 s); the complementary filter's step fits in 5 ms with no overrun."""
    gains = tmp_path / "hobby_4ms.toml"
    gains.write_text(HOBBY[1].read_text().replace("period = 0.01\n", "period = 0.004\n"))
    assert load_controller(gains).period == 0.004
    observer = build(tmp_path / "observer", (HOBBY[0], gains))
    lines, _, _, _ = run(runner, observer, 1.5)
    assert lines[-1][1][SAFE] & SAFE_OVERRUN and lines[-1][1][OVERRUNS] > 0
    gains = tmp_path / "hobby_5ms.toml"
    gains.write_text(HOBBY[1].read_text().replace("period = 0.01\n", "period = 0.005\n"))
    hobby = (HOBBY[0], gains)
    text = EXAMPLE.read_text().replace('kind = "observer"', 'kind = "complementary"')
    complementary = build(tmp_path / "complementary", hobby, text)
    lines, counts, _, _ = run(runner, complementary, 2.0)
    last = lines[-1][1]
    assert last[SAFE] == 0 and last[OVERRUNS] == 0 and last[STAGE] >= STAGE_ARMED
    assert max(f[CYCLES_MAX] for _, f in lines) < F_CPU // 200
    assert counts["failed"] == 0

