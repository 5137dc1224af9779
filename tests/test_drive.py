"""Driving the robot over the UART (docs/board.md, "Driving it"): the firmware's V and W lines, the
speed and turn ramps, the timeout, the heading loop that turns, in the host C against its
Python mirror, in SIL and in QEMU."""

from dataclasses import replace

import numpy as np
import pytest

from conftest import EXAMPLES, require_tool
from harness import replay_host
from twsbgen import boards, sil
from twsbgen.codegen.drive import DRIVE_TIMEOUT, drive_limits
from twsbgen.model import derive
from twsbgen.spec import load_controller, load_robot

F4 = boards.get("stm32f4")
BOARD = EXAMPLES / "board_paper_sim.toml"
PERIOD = 0.01
POSITION = 11           # the replay line's column of the reference position (twsb_io_replay.c)


@pytest.fixture(scope="module")
def paper():
    model = derive(load_robot(EXAMPLES / "paper_sim.toml"))
    return model, load_controller(EXAMPLES / "anpd_gains.toml"), F4.load(BOARD)


def _still(n, seed=2):
    """n samples of a robot at rest upright (noise on the IMU, the wheels still): it calibrates
    and arms, then its reference moves only by what the drive commands add."""
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.normal(0, 0.07, n), 9.81 + rng.normal(0, 0.07, n),
                            rng.normal(0, 0.002, n), np.zeros(n), np.zeros(n)])


def _mirror(files, board, ctrl, rows, lines):
    ref = sil.FirmwareReference(files, board, ctrl)
    out = []
    for i, row in enumerate(rows):
        sample = dict(zip(sil.SAMPLE, [*row, sil.EVENT_COMMAND if i in lines else 0]))
        if i in lines:
            sample["command"] = lines[i]
        out.append(ref.step(sample))
    return out


# well-formed lines, then what the firmware drops: too many digits, an exponent, no digit, a
# second dot, no space, a lowercase letter, a line longer than the buffer
GOOD = {"V 0.2": 0.2, "V -0.15": -0.15, "V .05": 0.05, "V 3.": 3.0, "W 0.5": 0.5, "W -12": -12.0,
        "V 0.12345": 0.12345}
BAD = ["V 1234567", "V 1e3", "V -", "V ", "V 1.2.3", "V0.2", "v 0.2", "W 0.000001x", "V 0.1000000001"]


def test_the_reference_reads_the_lines_as_the_c_grammar_says():
    ref = sil.SafetyReference.__new__(sil.SafetyReference)
    ref.drive_enabled, ref.drive_pending = True, 0
    ref.drive_value = [np.float32(0.0), np.float32(0.0)]
    for line, value in GOOD.items():
        ref.command_line(line)
        got, values = ref.drive_command()
        k = 0 if line[0] == "V" else 1
        assert got == 1 << k and values[k] == np.float32(value), line
    for line in BAD:
        ref.command_line(line)
        assert ref.drive_command()[0] == 0, line


def test_the_firmware_takes_the_drive_lines_as_its_mirror_does(paper, tmp_path):
    """Good and bad lines after arming, one a period and some in a burst: the host C's
    reference position and torques equal the Python mirror's to the bit every period, and the
    position moves by what the V lines say (ramped at a_max, back to rest after the timeout)."""
    require_tool("gcc")
    model, ctrl, board = paper
    files = sil.firmware_files(model, ctrl, board)
    rows = _still(900)
    order = list(GOOD) + BAD
    lines = {200 + 7 * i: text for i, text in enumerate(order)}
    out = replay_host(tmp_path, files, rows, lines)
    mirror = _mirror(files, board, ctrl, rows, lines)
    for column, key in ((POSITION, "position"), (3, "torque_left"), (4, "torque_right")):
        assert np.array_equal(out[:, column].astype(np.float32),
                              np.array([m[key] for m in mirror], dtype=np.float32)), key
    stage = out[:, -1].astype(int)
    assert np.all(stage[150:] >= sil.STAGE_ARMED) and not out[:, 1].any()
    # the speed follows its targets at most a_max x period a step, within v_max, and a timeout
    # after the last line it ramps back to rest and the reference stops
    limits = drive_limits(model.spec, board.trajectory, PERIOD)
    speed = np.array([m["speed"] for m in mirror])
    assert np.abs(speed).max() <= limits["speed_max"] + 1e-6 and speed.max() > 0.1
    assert np.abs(np.diff(speed)).max() <= limits["speed_step"] * (1 + 1e-5)
    last = max(i for i, text in lines.items() if text in GOOD)
    rest = last + limits["timeout"] + int(np.ceil(limits["speed_max"] / limits["speed_step"])) + 2
    assert rest < len(rows) and speed[rest] == 0 and np.ptp(out[rest:, POSITION]) == 0
    turn = np.array([m["turn"] for m in mirror])
    assert turn.max() > 0 and turn.min() < 0 and np.abs(turn).max() <= limits["turn_rate_max"]
    assert np.abs(np.diff(turn)).max() <= limits["turn_step"] * (1 + 1e-5)


def test_drive_lines_before_arming_are_dropped(paper, tmp_path):
    require_tool("gcc")
    model, ctrl, board = paper
    files = sil.firmware_files(model, ctrl, board)
    rows = _still(300)
    lines = {10: "V 0.3", 20: "W 0.5"}                  # calibrating: the motors are off
    out = replay_host(tmp_path, files, rows, lines)
    assert np.all(out[:, POSITION] == 0)
    assert all(m["speed"] == 0 and m["turn"] == 0 for m in _mirror(files, board, ctrl, rows, lines))


def test_without_telemetry_drive_the_lines_are_dropped_and_the_code_left_out(paper, tmp_path):
    require_tool("gcc")
    model, ctrl, board = paper
    files = sil.firmware_files(model, ctrl, replace(board, drive=False))
    assert "#define TWSB_DRIVE 0" in files["twsb_safety.h"]
    rows = _still(400)
    lines = {200: "V 0.3", 210: "W 0.5"}
    out = replay_host(tmp_path, files, rows, lines)
    assert np.all(out[:, POSITION] == 0)
    mirror = _mirror(files, replace(board, drive=False), ctrl, rows, lines)
    assert np.array_equal(out[:, 3].astype(np.float32),
                          np.array([m["torque_left"] for m in mirror], dtype=np.float32))


def _heading(model, run):
    return 2 * model.spec.wheel_radius * run.delta / model.spec.track_width


@pytest.mark.slow
@pytest.mark.parametrize("robot, gains", [("paper_sim", "anpd_gains"),
                                          ("experiment", "experiment_gains")])
def test_a_robot_drives_and_turns_on_command_and_stops_when_the_commands_stop(robot, gains):
    """SIL through the estimator with sensor noise: 'V 0.1' and 'W 0.5' sent every 0.5 s for
    4 s. The robot stays up, its heading turns at the commanded rate once the ramp is
    done (3 %), the position reference gains what the speed integrates, and once the lines stop the
    timeout brings both to rest: the heading then holds."""
    model = derive(load_robot(EXAMPLES / f"{robot}.toml"))
    ctrl = load_controller(EXAMPLES / f"{gains}.toml")
    board = F4.default_description() if robot == "experiment" else F4.load(BOARD)
    board = replace(board, trajectory={**board.trajectory, "distance": 0.0})   # no move of its own
    faults = [sil.parse_fault(f"{kind}@{t:.2f}") for t in np.arange(3.0, 7.0, 0.5)
              for kind in ("speed=0.1", "turn=0.5")]
    run = sil.run_sil(model, ctrl, board, case="1", duration=14.0, faults=faults)
    assert run.release is not None and not run.safe.any() and not run.metrics["fallen"]
    heading, dt = _heading(model, run), ctrl.period
    at = lambda s: int(round(s / dt))                          # noqa: E731 (s from power-on)
    rate = (heading[at(7.0)] - heading[at(5.5)]) / 1.5     # 2 s after the ramp: its transient gone
    assert rate == pytest.approx(0.5, rel=0.03)
    end = 7.0 - 0.5 + DRIVE_TIMEOUT + 3.5    # the last line, the timeout, the ramp down, 3 s to settle
    assert abs(heading[-1] - heading[at(end)]) < 0.01          # holds once stopped
    assert run.x_ref[-1] == pytest.approx(run.x_ref[at(end)], abs=1e-9) and run.x_ref[-1] > 0.3
    assert abs(run.x[-1] - run.x_ref[-1]) < 0.02
    assert np.abs(run.pitch[at(3.0):]).max() < 0.1


@pytest.mark.slow
@pytest.mark.qemu
def test_pil_drives_as_sil_and_says_so(run_cli, tmp_path):
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    out = tmp_path / "pil"
    status, text, err = run_cli("pil", EXAMPLES / "paper_sim.toml", "--controller",
                                EXAMPLES / "anpd_gains.toml", "--board-file", BOARD,
                                "--duration", "6", "--fault", "speed=0.2@3", "--fault",
                                "turn=-0.5@3", "--out", out)
    assert status == 0, err
    import re
    assert "drive: V 0.2 at 3.00 s, W -0.5 at 3.01 s" in text
    assert float(re.search(r"the heading (\S+) rad", text).group(1)) == pytest.approx(-0.5, abs=0.01)
    assert "PIL - SIL in closed loop: pitch 0 rad, position 0 m" in text
    assert "0 relative: agree" in text
    header = (out / "pil.csv").read_text().splitlines()[0]
    assert header.endswith(",heading")
