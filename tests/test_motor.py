"""The H-bridge and DC motors in the loop (twsbgen.sil.MotorModel, `twsbgen pil --motor`):
the model against its formulas (the duty map inverted, the supply's limit and sag, PWM steps,
the deadband, coasting), the board file's keys, and SIL and PIL with the motors in."""

import dataclasses

import casadi as ca
import numpy as np
import pytest

from conftest import EXAMPLES, assert_user_error, require_tool
from twsbgen import boards, sil
from twsbgen.errors import TwsbError
from twsbgen.model import derive
from twsbgen.simulate import ClosedLoop
from twsbgen.spec import load_controller, load_robot

F4 = boards.get("stm32f4")
ROBOT, GAINS = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"
BOARD = EXAMPLES / "board_paper_sim.toml"
KT, KE, RA, VS = 0.35, 0.3, 4.0, 12.0
N, SLOTS = 3, (0, 1, 2)          # q = (phi_left, phi_right, pitch), absolute wheel angles


def _motor(**kw):
    return sil.MotorModel(**{"command": "torque", "supply_voltage": VS, "torque_constant": KT,
                             "back_emf_constant": KE, "resistance": RA, **kw})


def _state(wheel_left, wheel_right, pitch_rate):
    x = np.zeros(2 * N)
    x[N:] = wheel_left, wheel_right, pitch_rate
    return x


def _cmd(torques, x):
    return {"torque_left": torques[0], "torque_right": torques[1], "phi_left_dot": x[N],
            "phi_right_dot": x[N + 1], "pitch_rate": x[N + 2]}


def test_the_motor_gives_the_commanded_torque_where_the_duty_map_knows_the_rate():
    motor = _motor()
    x = _state(3.0, -2.0, 0.5)         # relative rates 2.5 and -2.5 rad/s
    for torques in ((0.2, -0.1), (-0.4, 0.3), (0.0, 0.05)):
        got = motor.inputs(motor.applied(motor.duty(_cmd(torques, x))), x, N, SLOTS)
        np.testing.assert_allclose(got, torques, rtol=2e-6, atol=1e-7)   # float32 duty


def test_the_back_emf_is_on_the_rate_relative_to_the_body():
    motor = _motor()
    drive = motor.applied([0.5, 0.5])
    # the body turning with the wheels: no relative motion, no back-EMF
    together = motor.inputs(drive, _state(2.0, 2.0, 2.0), N, SLOTS)
    np.testing.assert_allclose(together, KT * 0.5 * VS / RA)
    spinning = motor.inputs(drive, _state(2.0, 2.0, 0.0), N, SLOTS)
    np.testing.assert_allclose(spinning, KT * (0.5 * VS - KE * 2.0) / RA)


def test_a_torque_beyond_the_supply_is_clamped_at_it():
    motor = _motor()
    x = _state(10.0, 10.0, 0.0)
    got = motor.inputs(motor.applied(motor.duty(_cmd((5.0, -5.0), x))), x, N, SLOTS)
    np.testing.assert_allclose(got, [KT * (VS - KE * 10) / RA, KT * (-VS - KE * 10) / RA])


def test_the_supply_sags_by_its_resistance_times_the_current_drawn():
    rs = 0.5
    motor = _motor(supply_resistance=rs)
    x, d = _state(4.0, -1.0, 1.0), np.array([0.6, -0.3])
    torques = motor.inputs(motor.applied(d), x, N, SLOTS)
    currents = torques / KT
    supply = VS - rs * float(d @ currents)
    emf = KE * np.array([3.0, -2.0])
    np.testing.assert_allclose(currents, (d * supply - emf) / RA, rtol=1e-12)
    assert supply < VS


def test_pwm_steps_round_as_the_driver_and_the_deadband_coasts():
    motor = _motor(pwm_top=10, deadband=1.0)
    np.testing.assert_array_equal(motor.applied([0.34, -0.35]), [0.3, -0.4, 1, 1])
    np.testing.assert_array_equal(motor.applied([1.0, -1.0]), [1.0, -1.0, 1, 1])
    # 0.05 x 12 V = 0.6 V < 1 V: no current, so no torque, not even the back-EMF's braking
    motor = _motor(deadband=1.0)
    np.testing.assert_array_equal(motor.applied([0.09, -0.07]), [0.09, 0, 1, 0])
    drive = motor.applied([0.05, 0.0])
    np.testing.assert_array_equal(drive, [0, 0, 0, 0])
    assert not motor.inputs(drive, _state(5.0, 5.0, 0.0), N, SLOTS).any()
    # the outputs off: both motors coast
    np.testing.assert_array_equal(motor.applied(None), [0, 0, 0, 0])


def test_pwm_counts_are_the_c_duty_maps():
    """sil.motor.pwm_counts (the motor model's steps, and what PIL checks the pins against) is
    twsb_motors_write's rule: |d| >= 1 -> top, else (uint8_t)(|d| * 255.0f + 0.5f), signed."""
    rng = np.random.default_rng(1)
    duties = np.concatenate([rng.uniform(-1.2, 1.2, 2000), [0.0, 1.0, -1.0, 0.5 / 255,
                                                          1.5 / 255, -254.5 / 255]])
    for d in duties:
        m = np.float32(abs(d))
        want = 255 if m >= 1 else int(m * np.float32(255) + np.float32(0.5))
        assert sil.motor.pwm_counts(d, 255) == np.sign(d) * want, d


def test_the_bias_faults_are_on_the_imus_lsb_grid():
    """gyro-bias and accel-bias are offsets inside the chip: the faulty sample is still a
    whole number of the MPU-6050's LSBs, as a PIL that sends the registers' counts needs."""
    spec, gains = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"
    model = derive(load_robot(spec))
    board = boards.get("stm32f4").default_description()
    sensors = sil.SensorModel(sil.ImuModel(model, board.imu.position), board,
                              tuple(model.spec.slots))
    faulty = sil.FaultySensors(sensors, [sil.parse_fault("gyro-bias=0.0873@0"),
                                         sil.parse_fault("accel-bias=0.4903@0")])
    x, p = np.zeros(2 * len(model.spec.q)), ClosedLoop(model, load_controller(gains)).numeric.p0
    for _ in range(20):
        s = faulty.sample(x, np.zeros(len(model.spec.q)), p, 1.0)
        for key, lsb in (("gyro_pitch", board.imu.gyro_lsb), ("accel_forward", board.imu.accel_lsb)):
            counts = s[key] / np.float32(lsb)
            assert abs(counts - round(counts)) < 1e-3, (key, counts)


def test_casadi_and_numpy_give_the_same_inputs():
    motor = _motor(supply_resistance=0.2)
    xs, ds = ca.SX.sym("x", 2 * N), ca.SX.sym("d", 4)
    f = ca.Function("f", [xs, ds], [motor.inputs(ds, xs, N, SLOTS)])
    x, drive = _state(1.0, 2.0, -0.5), motor.applied([0.4, -0.7])
    np.testing.assert_allclose(np.asarray(f(x, drive)).ravel(), motor.inputs(drive, x, N, SLOTS),
                               rtol=1e-14)


def test_a_voltage_command_is_the_duty_times_the_supply():
    motor = _motor(command="voltage")
    x = _state(3.0, 1.0, 0.0)
    got = motor.inputs(motor.applied(motor.duty(_cmd((6.0, -30.0), x))), x, N, SLOTS)
    np.testing.assert_allclose(got, [6.0, -VS])


def test_the_board_file_gives_the_motor_model(tmp_path):
    spec, ctrl = load_robot(ROBOT), load_controller(GAINS)
    model = sil.motor_model(F4.default_description(), ctrl, spec)
    assert (model.command, model.supply_voltage, model.torque_constant, model.back_emf_constant,
            model.resistance, model.deadband, model.supply_resistance) == \
        ("torque", 12.0, 0.35, 0.35, 4.0, 0.0, 0.0)
    # ARR + 1 of the PWM timer at the nominal clock, as twsb_drivers.c sets it up
    from twsbgen.boards.stm32f4.context import firmware_context
    assert model.pwm_top == firmware_context(F4.default_description(), spec, ctrl)["pwm_arr"] + 1
    path = tmp_path / "board.toml"
    path.write_text("[motors]\ndeadband = 0.4\nsupply_resistance = 0.15\n")
    model = sil.motor_model(F4.load(path), ctrl, spec)
    assert (model.deadband, model.supply_resistance) == (0.4, 0.15)
    # a supply resistance needs the current, which a voltage command does not model
    experiment, experiment_gains = (load_robot(EXAMPLES / "experiment.toml"),
                                    load_controller(EXAMPLES / "experiment_gains.toml"))
    path.write_text("[motors]\nsupply_resistance = 0.15\n[control]\nperiod = 0.001\n")
    with pytest.raises(TwsbError, match="motors.supply_resistance"):
        sil.motor_model(F4.load(path), experiment_gains, experiment)


@pytest.mark.parametrize("key", ["deadband", "supply_resistance"])
def test_a_negative_motor_loss_exits_2(run_cli, tmp_path, key):
    path = tmp_path / "board.toml"
    path.write_text(f"[motors]\n{key} = -0.1\n")
    out = tmp_path / "out"
    status, _, err = run_cli("pil", ROBOT, "--controller", GAINS, "--board-file", path,
                             "--motor", "--out", out)
    assert_user_error(status, err, path, f"motors.{key}", "must not be negative", out)


@pytest.fixture(scope="module")
def paper():
    model, ctrl = derive(load_robot(ROBOT)), load_controller(GAINS)
    return model, ctrl, ClosedLoop(model, ctrl)


@pytest.mark.slow
def test_sil_with_the_motors_balances_and_a_weak_motor_loses_the_push(paper):
    model, ctrl, loop = paper
    board = F4.load(BOARD)
    run = sil.run_sil(model, ctrl, board, case="1", duration=10.0, loop=loop, motor=True)
    assert sil.verdict(run).startswith("balanced"), sil.verdict(run)
    armed = run.stage >= sil.STAGE_ARMED
    # the motors make the commanded torque but for kt ke / Ra (0.031 N m s/rad) times the
    # estimate's error of the relative wheel rate, which the duty map compensates: at rest
    # mostly the encoders' quantum over a period (0.48 rad/s on this board: 0.015 N m)
    assert run.applied.shape == (len(run.t), 2)
    commanded = np.column_stack([run.torque_left, run.torque_right])[armed]
    assert 0 < np.abs(run.applied[armed] - commanded).max() < 0.02
    # a motor whose stall torque (kt Vs / Ra = 0.03 N m) is below the gravity pulse's need
    weak = dataclasses.replace(board, torque_model=dict(board.torque_model, torque_constant=0.01,
                                                        back_emf_constant=0.01))
    pushed = dict(case="2", duration=6.0, loop=loop, pulse="gravity_23deg")
    assert not sil.verdict(sil.run_sil(model, ctrl, weak, **pushed)).startswith("FELL")
    assert sil.verdict(sil.run_sil(model, ctrl, weak, motor=True, **pushed)).startswith("FELL")


@pytest.mark.slow
@pytest.mark.qemu
def test_pil_with_the_motors_follows_sil(paper, tmp_path, run_cli):
    """The firmware's own duties (PIL) and the duty map's reference (SIL) through the same
    motor model: the loops agree as they do without it."""
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    from twsbgen import pil
    model, ctrl, _ = paper
    run = pil.run_pil(model, ctrl, F4.load(BOARD), case="1", duration=2.0, work=tmp_path,
                      motor=True)
    assert run.pil.applied is not None and run.sil.applied is not None
    assert run.max_command_difference <= pil.COMMAND_TOLERANCE
    assert run.max_pitch_difference <= pil.PITCH_TOLERANCE
    assert np.abs(run.pil.applied - run.sil.applied).max() <= 1e-4
    out = tmp_path / "out"
    status, stdout, err = run_cli("pil", ROBOT, "--controller", GAINS, "--board-file", BOARD,
                                  "--duration", "1", "--motor", "--out", out)
    assert status == 0, err
    assert "motor in the loop (torque command): supply 12 V" in stdout
    assert "placeholders" in stdout
    header = (out / "pil.csv").read_text().splitlines()[0]
    assert header.split(",")[12:14] == ["input_left", "input_right"]


def test_the_arduino_family_steps_the_duty_as_its_driver_and_reads_the_motor_losses(tmp_path):
    arduino = boards.get("arduino-uno")
    spec, ctrl = load_robot(EXAMPLES / "hobby_12v.toml"), load_controller(EXAMPLES / "hobby_12v_gains.toml")
    board = arduino.load(EXAMPLES / "board_arduino_uno.toml")
    model = sil.motor_model(board, ctrl, spec)
    assert model.pwm_top == 255 and model.command == "voltage"
    # twsb_motors_write: ocr = (uint8_t)(|d| 255 + 0.5)
    np.testing.assert_array_equal(model.applied([0.5, -1.0])[:2], [128 / 255, -1.0])
    path = tmp_path / "uno.toml"
    path.write_text((EXAMPLES / "board_arduino_uno.toml").read_text().replace(
        "deadband = 0.0", "deadband = 0.7", 1))
    assert sil.motor_model(arduino.load(path), ctrl, spec).deadband == 0.7
