"""The firmware's safety layer (twsb_safety.c, docs/board.md "Safety"): the real C on the host
(the replay build) against the cases of issue 26, the PIL fault table (twsbgen pil --fault) and
the fault handlers' stop in QEMU."""

import subprocess

import numpy as np
import pytest

from conftest import EXAMPLES, require_tool
from harness import assert_fault_latch, replay_host, run_command, write_files
from twsbgen import boards, sil
from twsbgen.model import derive
from twsbgen.spec import load_controller, load_robot

ROBOT, GAINS = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"
BOARD = EXAMPLES / "board_paper_sim.toml"
F4 = boards.get("stm32f4")
PERIOD = 0.01


@pytest.fixture(scope="module")
def paper():
    model, ctrl = derive(load_robot(ROBOT)), load_controller(GAINS)
    return model, ctrl, F4.load(BOARD)


def _falling_body(n, fall_from=100):
    """Samples of a body at rest upright, then tipping over to 1.5 rad with the accelerometer
    reading gravity's tilt (noise on every axis)."""
    rng = np.random.default_rng(5)
    k = np.arange(n)
    pitch = np.where(k < fall_from, 0.0, np.minimum(1.5, 0.5 * ((k - fall_from) * PERIOD) ** 2 * 9))
    rate = np.gradient(pitch, PERIOD)
    return np.column_stack([-9.81 * np.sin(pitch) + rng.normal(0, 0.07, n),
                            9.81 * np.cos(pitch) + rng.normal(0, 0.07, n),
                            rate + rng.normal(0, 0.002, n), np.zeros(n), np.zeros(n)]), pitch


def test_dead_imu_latches_within_two_periods_in_the_c(paper, tmp_path):
    # issue 26: an all-zero IMU while the body falls to 1.5 rad left safe 0 and -1 N m for 300
    # steps. Now the second zero sample latches TWSB_SAFE_SENSOR and both duties are 0.
    require_tool("gcc")
    model, ctrl, board = paper
    files = sil.firmware_files(model, ctrl, board)
    rows, _ = _falling_body(400, fall_from=150)
    rows[150:, :3] = 0.0                              # the IMU dies as the body starts to fall
    out = replay_host(tmp_path, files, rows)
    safe, duty = out[:, 1].astype(int), out[:, 5:7]
    assert not safe[:150].any()
    assert safe[150] == 0 and safe[151] & sil.SAFE_SENSOR      # the 2nd bad sample latches
    assert np.all(duty[151:] == 0) and np.all(safe[151:] != 0)
    # the same samples through the Python mirror: the same bits every period
    ref = sil.FirmwareReference(files, board, ctrl)
    mirror = [ref.step(dict(zip(sil.SAMPLE, [*r, 0])))["safe"] for r in rows]
    assert np.array_equal(mirror, safe)


def test_accelerometer_bound_latches_when_the_estimate_lies(paper, tmp_path):
    # issue 26's stuck estimate: with a 0.5 rad/s gyro bias the estimate stays near 0.2 rad while
    # the controller drives the body past 0.8 rad; the accelerometer's direction reads upright
    # (the base accelerates under the body) but its magnitude does not. Replayed through the C.
    # The bias appears at 1 s, after the calibration (0-0.5 s): the firmware cannot remove it.
    require_tool("gcc")
    model, ctrl, board = paper
    run = sil.run_sil(model, ctrl, board, case="1", duration=4.0,
                      faults=[sil.parse_fault("gyro-bias=0.5@1")])
    files = sil.firmware_files(model, ctrl, board)
    out = replay_host(tmp_path, files, run.sensors)
    safe = out[:, 1].astype(int)
    assert np.array_equal(safe, run.safe)                       # C == the SIL mirror
    latch = int(np.nonzero(safe)[0][0])
    past = int(np.nonzero(np.abs(run.pitch) > 0.8)[0][0])       # the body passes the fall limit
    assert safe[latch] == sil.SAFE_FALL and past <= latch <= past + 8
    assert np.abs(out[past:latch + 1, 7]).max() < 0.3            # the estimate still said upright
    assert np.all(out[latch:, 5:7] == 0)
    # the same fall without the bound (estimate only) latches only much later, if at all
    assert np.abs(out[:latch, 7]).max() < ctrl.fall_limit


def test_rearm_command_needs_the_robot_upright(paper, tmp_path):
    require_tool("gcc")
    model, ctrl, board = paper
    files = sil.firmware_files(model, ctrl, board)
    rng = np.random.default_rng(2)
    n = 400
    rows = np.column_stack([rng.normal(0, 0.07, n), 9.81 + rng.normal(0, 0.07, n),
                            rng.normal(0, 0.002, n), np.zeros(n), np.zeros(n), np.zeros(n)])
    rows[50:52, :3] = 0.0                          # two dead samples: latched
    rows[100, 5] = sil.EVENT_REARM                 # 0.48 s upright: too early, dropped
    rows[200, 5] = sil.EVENT_REARM                 # 1.48 s upright (rearm_hold 1 s): taken
    out = replay_host(tmp_path, files, rows)
    safe = out[:, 1].astype(int)
    assert safe[51] and np.all(safe[51:200] != 0)
    assert np.all(safe[200:] == 0) and np.any(out[200:, 5] != 0)     # driving again
    ref = sil.FirmwareReference(files, board, ctrl)
    mirror = [ref.step(dict(zip(sil.SAMPLE, r)))["safe"] for r in rows]
    assert np.array_equal(mirror, safe)


def test_a_watchdog_reset_keeps_the_motors_off_until_the_rearm_command(paper, tmp_path):
    """A reset by the watchdog (board status 4: a step hung) latches TWSB_SAFE_WATCHDOG (32) at
    init: the robot calibrates and is held upright, but the motors stay off until the re-arm
    command, which is taken once it has been upright for rearm_hold; then it drives. Without
    that reset cause the same samples arm by themselves."""
    require_tool("gcc")
    model, ctrl, board = paper
    files = sil.firmware_files(model, ctrl, board)
    rows = _still(400, np.random.default_rng(3))
    rows[250, 5] = sil.EVENT_REARM
    plain = replay_host(tmp_path / "plain", files, rows)
    reset = replay_host(tmp_path / "reset", files, rows, cflags="-DTWSB_REPLAY_BOARD_STATUS=4u")
    assert not plain[:, 1].any() and np.any(plain[:250, 5] != 0)      # armed, driving
    safe = reset[:, 1].astype(int)
    assert np.all(safe[:250] == sil.SAFE_WATCHDOG) and not reset[:250, 5:7].any()
    assert np.all(safe[250:] == 0) and np.any(reset[250:, 5] != 0)    # re-armed: driving


def _still(n, rng, bias=0.0, tilt=0.0):
    """n samples of a body at rest tilted by ``tilt`` (rad), the gyro reading ``bias``."""
    return np.column_stack([-9.81 * np.sin(tilt) + rng.normal(0, 0.07, n),
                            9.81 * np.cos(tilt) + rng.normal(0, 0.07, n),
                            bias + rng.normal(0, 0.0015, n), np.zeros(n), np.zeros(n), np.zeros(n)])


def test_start_sequence_in_the_c_equals_the_mirror(paper, tmp_path):
    # docs/board.md "Start sequence": calibrate while still (a move restarts the average),
    # then held upright for arm_hold (0.5 s): armed; the move's clock starts on GO.
    require_tool("gcc")
    model, ctrl, board = paper
    files = sil.firmware_files(model, ctrl, board)
    bias = 0.0873                                          # 5 deg/s
    rng = np.random.default_rng(3)
    rows = np.vstack([_still(20, rng, bias), _still(10, rng, bias + 0.3),     # picked up at 0.2 s
                      _still(50, rng, bias), _still(70, rng, bias, tilt=0.3),  # still, then lying
                      _still(450, rng, bias)])                                 # upright
    rows[60, 5] = sil.EVENT_GO                             # before armed: dropped
    rows[300, 5] = sil.EVENT_GO
    out = replay_host(tmp_path, files, rows)
    safe, stage, duty = out[:, 1].astype(int), out[:, -1].astype(int), out[:, 5:7]
    assert not safe.any()
    # the window restarts at the motion (tick 20) and once more as it ends (the 0.3 rad/s step
    # back), then 50 still samples: calibrated at tick 79
    assert np.all(stage[:79] == sil.STAGE_CALIBRATING) and stage[79] == sil.STAGE_CALIBRATED
    # lying at 0.3 rad (beyond arm_band) until tick 150, then upright: armed once the raw tilt
    # and the estimate (which the 0.1 Hz filter brings back slowly) have been inside 0.1 rad for
    # 50 periods
    armed = int(np.nonzero(stage == sil.STAGE_ARMED)[0][0])
    assert 199 <= armed < 260 and np.all(stage[79:armed] == sil.STAGE_CALIBRATED)
    assert np.all(np.abs(out[armed - 49:armed + 1, 7]) < 0.1) and abs(out[armed - 50, 7]) >= 0.1
    assert np.all(stage[armed:300] == sil.STAGE_ARMED) and np.all(stage[300:] == sil.STAGE_MOVING)
    assert np.all(duty[:armed] == 0) and np.any(duty[armed:] != 0)   # the motors only once armed
    position = out[:, 11]
    assert np.all(position[:400] == 0) and position[-1] > 0          # the move: 1 s after GO
    # the bias is measured and subtracted: pitch_rate (the corrected gyro) = raw - bias
    measured = np.float32(rows[100, 2]) - np.float32(out[100, 8])
    assert abs(measured - bias) < 1e-3 and abs(np.mean(out[80:, 8])) < 5e-4
    # the Python mirror: the same safe bits, stages and corrected rates, period by period
    ref = sil.FirmwareReference(files, board, ctrl)
    mirror = [ref.step(dict(zip(sil.SAMPLE, r))) for r in rows]
    assert [m["safe"] for m in mirror] == list(safe) and [m["stage"] for m in mirror] == list(stage)
    assert np.array_equal(np.float32([m["pitch_rate"] for m in mirror]), np.float32(out[:, 8]))
    assert ref.safety.gyro_bias == np.float32(measured) and ref.safety.cal_restarts == 2


def test_calibration_timeout_latches_and_rearm_recalibrates(paper, tmp_path):
    require_tool("gcc")
    model, ctrl, _ = paper
    (tmp_path / "b.toml").write_text('[estimator]\ncrossover_hz = 0.1\n[calibration]\ntimeout = 2.0\n'
                                     '[trajectory]\nstart_on = "time"\n')
    board = F4.load(tmp_path / "b.toml")
    files = sil.firmware_files(model, ctrl, board)
    rng = np.random.default_rng(4)
    shaking = _still(300, rng)
    shaking[:, 2] += 0.2 * np.sin(np.arange(300) * 0.3)   # never still for 0.5 s
    rows = np.vstack([shaking, _still(300, rng)])
    rows[500, 5] = sil.EVENT_REARM                         # 2 s still and upright: taken
    out = replay_host(tmp_path, files, rows)
    safe, stage, duty = out[:, 1].astype(int), out[:, -1].astype(int), out[:, 5:7]
    assert not safe[:200].any() and np.all(safe[200:500] == sil.SAFE_CALIBRATION)
    assert np.all(stage[:550] == sil.STAGE_CALIBRATING) and np.all(duty[:599] == 0)
    # re-armed at tick 500: calibrating again from 501, 50 still samples, then 50 upright;
    # start_on = "time": moving once armed
    assert not safe[500:].any() and stage[550] == sil.STAGE_CALIBRATED
    assert stage[599] == sil.STAGE_MOVING and stage[598] == sil.STAGE_CALIBRATED
    ref = sil.FirmwareReference(files, board, ctrl)
    mirror = [ref.step(dict(zip(sil.SAMPLE, r))) for r in rows]
    assert [m["safe"] for m in mirror] == list(safe) and [m["stage"] for m in mirror] == list(stage)


def test_gyro_bias_from_power_on_is_calibrated_out_in_sil(paper):
    # issue 26: 5 deg/s of gyro bias left the paper robot 0.81 m off. Present from power-on it is
    # measured and removed; appearing after the calibration (1 s) it still leans the robot.
    model, ctrl, board = paper
    runs = {f: sil.run_sil(model, ctrl, board, case="1", duration=6.0,
                           faults=[sil.parse_fault(f)] if f else [])
            for f in ("", "gyro-bias=0.0873@0", "gyro-bias=0.0873@1")}

    def tail(run):
        last = run.t >= run.t[-1] - 3.0
        return float(np.ptp(run.pitch[last])), float(np.mean((run.x_ref - run.x)[last]))
    (pp0, off0), (pp1, off1), (pp2, off2) = (tail(runs[f]) for f in runs)
    assert all(r.release == pytest.approx(0.98) for r in runs.values())
    assert abs(pp1 - pp0) < 0.01 and abs(off1 - off0) < 0.01
    assert sil.verdict(runs["gyro-bias=0.0873@0"]).startswith("balanced")
    assert off2 > 0.3                                      # not calibrated: 0.46 m off by 6 s, 0.71 by 10


@pytest.mark.parametrize("text, problem", [
    ("imu-zero", "expected KIND[=X]@T[-T2]"), ("warp@1", "unknown kind 'warp'"),
    ("gyro-bias@1", "needs a value in rad/s"), ("imu-nan=3@1", "takes no value"),
    ("imu-zero@-1", "times >= 0"), ("imu-zero@2-1", "T2 after T"), ("gyro-bias=nan@1", "X finite"),
    ("accel-bias@0", "needs a value in m/s^2"),
])
def test_bad_fault_exits_2_with_one_line(run_cli, tmp_path, text, problem):
    out = tmp_path / "out"
    status, _, err = run_cli("pil", ROBOT, "--controller", GAINS, "--fault", "imu-zero@1",
                             "--fault", text, "--out", out)
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    assert f"--fault {text!r}" in err and problem in err and "Traceback" not in err
    assert not out.exists()


def test_an_accelerometer_offset_is_added_to_the_forward_reading_only():
    """accel-bias=X@T: X m/s^2 on accel_forward from T (an offset inside the chip: the sum on
    the MPU-6050's LSB grid, in float32 as the sample is), the other readings and the sample
    before T untouched."""
    board = boards.get("stm32f4").default_description()

    class Still:
        def __init__(self):
            self.board = board

        def sample(self, x, qdd, p):
            return {"accel_forward": 0.25, "accel_up": 9.8, "gyro_pitch": 0.01,
                    "phi_left": 0.0, "phi_right": 0.0}
    faulty = sil.FaultySensors(Still(), [sil.parse_fault("accel-bias=0.4903@1")])
    before, after = faulty.sample(None, None, None, 0.99), faulty.sample(None, None, None, 1.0)
    assert before["accel_forward"] == 0.25
    lsb = board.imu.accel_lsb
    assert after["accel_forward"] == float(np.float32(round((0.25 + 0.4903) / lsb))
                                           * np.float32(lsb))
    assert abs(after["accel_forward"] - (0.25 + 0.4903)) <= lsb / 2 + 1e-7
    assert {k: after[k] for k in ("accel_up", "gyro_pitch", "event")} == \
        {"accel_up": 9.8, "gyro_pitch": 0.01, "event": 0}


# -- PIL: the fault table of docs/board.md ----------------------------------------------

# kind, when (s), run (s), the safe bits and the period (from the fault's first sample) they latch in
# (T from power-on: the robot is armed and let go at 0.98 s, the run lasts that plus `run` s)
TABLE = [
    ("imu-zero@1.5", 1.0, sil.SAFE_SENSOR, 2),
    ("imu-nan@1.5", 1.0, sil.SAFE_SENSOR, 2),
    ("imu-stuck@1.5", 1.0, sil.SAFE_SENSOR, 3),    # the reading at T is good; its 2nd repeat latches
    ("i2c-nack@1.5", 1.0, sil.SAFE_SENSOR, 2),
    ("i2c-hang@1.5", 0.7, sil.SAFE_SENSOR, 2),
    ("overrun@1.5", 1.0, sil.SAFE_OVERRUN, 2),
    ("gyro-bias=0.5@1.5", 3.5, sil.SAFE_FALL, None),   # when the body passes the fall limit
    ("encoder-stuck@1.5", 2.0, 0, None),               # not detected: it stays up (drifting)
    ("imu-nan@1.5-1.51", 1.5, 0, None),                # one NaN sample: held, no latch
    ("i2c-nack@1.5-1.51", 1.5, 0, None),
    ("imu-zero@0", 1.0, sil.SAFE_SENSOR, 2),           # dead from power-on: never calibrated
    ("gyro-bias=0.0873@0", 2.0, 0, None),              # from power-on: calibrated out
]


@pytest.mark.slow
@pytest.mark.qemu
@pytest.mark.parametrize("fault, duration, bits, period", TABLE)
def test_pil_fault_table(paper, firmware_work, fault, duration, bits, period):
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    from twsbgen import pil
    model, ctrl, board = paper
    faults = [sil.parse_fault(fault)]
    run = pil.run_pil(model, ctrl, board, case="1", duration=duration,
                      work=firmware_work("paper"), faults=faults)
    r = run.pil
    assert np.array_equal(r.safe, run.sil.safe)            # the mirror agrees period by period
    assert np.abs(r.pitch).max() <= model.spec.ground_pitch   # a fallen body lies on the ground
    first = assert_fault_latch(run, faults[0], bits, period, PERIOD)
    if first is None:
        return
    if period is None:
        past = int(np.nonzero(np.abs(r.pitch) > 0.8)[0][0])
        assert past <= first <= past + 8 and abs(r.pitch_est[first]) < 0.3
    assert np.any(r.torque_left[:first] != 0) or first < 98     # (latched before it was armed)


@pytest.mark.slow
@pytest.mark.qemu
def test_pil_gyro_bias_from_power_on_balances_like_no_bias(paper, firmware_work):
    # the brief of issue 26 item 2: 5 deg/s (0.0873 rad/s) of gyro bias from t = 0 in PIL: the
    # robot balances as without it, pitch peak to peak over the last 3 s within 0.01 rad. On this
    # robot an uncalibrated bias shows in the position (0.71 m off, issue 26: 0.81 m) rather than
    # the swing, so the position offset over the last 3 s must match too (within 0.01 m)
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    from twsbgen import pil
    model, ctrl, board = paper
    swing, offset = [], []
    for faults in ([], [sil.parse_fault("gyro-bias=0.0873@0")]):
        run = pil.run_pil(model, ctrl, board, case="1", duration=6.0, work=firmware_work("paper"),
                          faults=faults)
        r = run.pil
        assert np.array_equal(r.safe, run.sil.safe) and np.array_equal(r.stage, run.sil.stage)
        assert run.max_command_difference <= pil.COMMAND_TOLERANCE and not r.safe.any()
        assert r.release == pytest.approx(0.98) and sil.verdict(r).startswith("balanced")
        last = r.t >= r.t[-1] - 3.0
        swing.append(float(np.ptp(r.pitch[last])))
        offset.append(float(np.mean((r.x_ref - r.x)[last])))
    assert abs(swing[1] - swing[0]) < 0.01, swing
    assert abs(offset[1] - offset[0]) < 0.01, offset


# -- the fault handlers in QEMU ----------------------------------------------------------

# The motors on TIM4 (QEMU models TIM2-TIM5; its TIM1 reads 0); the encoders are off it already
# (TIM3, TIM8). PD12/PD13 are the Discovery's LEDs: the board loads with a warning.
FAULT_BOARD = """
[motors]
timer = "TIM4"
[motors.left]
pwm = "PD12"
[motors.right]
pwm = "PD13"
"""
FAULT_USER = r"""
#include "twsb_board.h"
#include "twsb_stm32f4.h"
void twsb_user_init(void) {}
void twsb_user_step(twsb_app_t *app)
{
    if (app->tick != 5u) {
        return;
    }
    TWSB_TIM4->CCR[0] = 1234u; /* the motors driving */
    TWSB_TIM4->CCR[1] = 2345u;
    if (TWSB_TIM4->CCR[0] != 1234u) {
        return;               /* the timer must read back, or the test proves nothing */
    }
#if FAULT == 3
    TWSB_SCB_SHCSR &= ~(TWSB_SCB_SHCSR_MEMFAULTENA | TWSB_SCB_SHCSR_BUSFAULTENA | TWSB_SCB_SHCSR_USGFAULTENA);
#endif
#if FAULT == 5
    (void)*(volatile uint32_t *)0xA0000000u; /* nothing there: a bus error */
#else
    __asm volatile ("udf #0");                /* undefined instruction */
#endif
}
"""


@pytest.mark.slow
@pytest.mark.qemu
@pytest.mark.parametrize("exception", [3, 5, 6], ids=["HardFault", "BusFault", "UsageFault"])
def test_fault_handler_stops_the_motors_in_qemu(paper, tmp_path, exception):
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    model, ctrl, _ = paper
    (tmp_path / "board.toml").write_text(FAULT_BOARD)
    files = sil.firmware_files(model, ctrl, F4.load(tmp_path / "board.toml"))
    folder = write_files(files, tmp_path / "fw")
    (folder / "twsb_user.c").write_text(FAULT_USER)
    run = tmp_path / "run"
    run.mkdir()
    rng = np.random.default_rng(0)
    np.savetxt(run / "sensors.txt", np.column_stack([rng.normal(0, 0.1, 50), 9.81 + rng.normal(0, 0.1, 50),
                                                     rng.normal(0, 0.01, 50), np.zeros(50), np.zeros(50)]),
               fmt="%.9g")
    run_command(["make", "-s", "-C", str(folder), "replay-qemu", f"EXTRA_CFLAGS=-DFAULT={exception}"])
    proc = subprocess.run(["make", "-s", "-C", str(folder), "run-replay-qemu", f"REPLAY_DIR={run}"],
                          capture_output=True, text=True, timeout=120)
    lines = proc.stdout.strip().splitlines()
    assert lines[-1] == f"fault {exception} 0 0", proc.stdout[-500:]   # CCRs read back 0
    assert len(lines) == 1 + 6                     # board line, ticks 0-5, the fault in tick 5


@pytest.mark.parametrize("split", [False, True])
def test_the_accelerometer_checks_compare_cosines_as_the_angles_would(split):
    """twsb_safety.c tests ||tilt| - acos(g / |f|)| > L and |tilt - trim| < band with cosines
    printed at generation time (no atan2f, acosf): on 20,000 samples of every direction and
    magnitude (0.2 to 3 g), both tests agree with the angles' (float64) wherever the angle is
    more than 1e-3 rad from the boundary, for a zero and a non-zero trim."""
    from twsbgen.codegen.render import fast_sincos_reference
    reference = fast_sincos_reference()
    reference.SPLIT_MADD = split
    madd = reference.madd
    rng = np.random.default_rng(3)
    direction = rng.uniform(-np.pi, np.pi, 20_000)
    magnitude = 9.80665 * rng.uniform(0.2, 3.0, 20_000)
    af, au = -magnitude * np.sin(direction), magnitude * np.cos(direction)
    for fall, band, trim in ((0.8, 0.1, 0.0), (0.5, 0.2, -0.049)):
        header = "\n".join(f"#define {k} {float(v)!r}F" for k, v in {
            "TWSB_FALL_LIMIT_COS": np.cos(fall), "TWSB_FALL_LIMIT_SIN": np.sin(fall),
            "TWSB_REARM_BAND_COS": np.cos(band), "TWSB_ARM_BAND_COS": np.cos(band),
            "TWSB_PITCH_TRIM_COS": np.cos(trim), "TWSB_PITCH_TRIM_SIN": np.sin(trim),
            "TWSB_PITCH_TRIM_RAD": trim, "TWSB_REARM_BAND": band, "TWSB_ARM_BAND": band,
            "TWSB_GRAVITY": 9.80665, "TWSB_ACCEL_SATURATED": 1e9, "TWSB_GYRO_SATURATED": 1e9,
            "TWSB_CAL_GYRO_MOTION": 1.0, "TWSB_CAL_ACCEL_MOTION": 1.0}.items())
        header += "\n" + "\n".join(f"#define {k} {v}u" for k, v in {
            "TWSB_IMU_MAX_MISSED": 2, "TWSB_TILT_HOLD": 1, "TWSB_REARM_HOLD": 1,
            "TWSB_CAL_SAMPLES": 1, "TWSB_CAL_TIMEOUT": 1, "TWSB_ARM_HOLD": 1,
            "TWSB_START_ON_COMMAND": 1, "TWSB_DRIVE": 0}.items())
        ref = sil.SafetyReference(header, np.float32(fall), PERIOD, madd)
        for f, u in zip(af, au):
            used = {}
            ref.sensors({"accel_forward": f, "accel_up": u, "gyro_pitch": 0.001, "phi_left": 0.0,
                         "phi_right": 0.0, "event": 0}, used)
            f64, u64 = float(np.float32(f)), float(np.float32(u))
            norm = np.hypot(f64, u64)
            tilt = np.arctan2(-f64, u64)
            lean = np.arccos(9.80665 / norm) if norm > 9.80665 else 0.0
            bound = abs(abs(tilt) - lean)
            if abs(bound - fall) > 1e-3:
                assert ref.tilt_over == (bound > fall), (f, u, bound)
            off = abs(np.angle(np.exp(1j * (tilt - trim))))
            if abs(off - band) > 1e-3:
                assert (ref.tilt_cos > np.float32(ref.norm * ref.band_cos)) == (off < band), (f, u)
