"""SIL through the estimator (twsbgen.sil) and PIL (twsbgen.pil, `twsbgen pil`): the IMU model
against sympy.physics.vector, the encoder model, the paper robot's cases 1 and 2 through sensors,
estimator and firmware references, and the emulated firmware against that loop."""

import math

import numpy as np
import pytest
import sympy as sp
from sympy.physics.vector import Point, ReferenceFrame

from conftest import EXAMPLES, assert_user_error, require_tool
from twsbgen import sil
from twsbgen import boards
from twsbgen.model import derive
from twsbgen.spec import load_controller, load_robot

ROBOT, GAINS = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"
BOARD = EXAMPLES / "board_paper_sim.toml"
F4 = boards.get("stm32f4")


@pytest.fixture(scope="module")
def paper():
    return derive(load_robot(ROBOT)), load_controller(GAINS)


def _mechanics_imu(position, x, qdd, radius=0.05, g=9.81):
    """The specific force at the IMU from sympy.physics.vector: a frame B pitched about the
    world's left axis, the point's acceleration in the world, plus g up, on B's axes."""
    phi1, phi2, alpha = sp.symbols("phi1 phi2 alpha", cls=sp.Function)
    t = sp.Symbol("t")
    N = ReferenceFrame("N")                   # x forward, y left, z up
    B = N.orientnew("B", "Axis", [alpha(t), N.y])
    O = Point("O")
    O.set_vel(N, 0)
    P = O.locatenew("P", radius * (phi1(t) + phi2(t)) / 2 * N.x + radius * N.z
                    + position[0] * B.x + position[2] * B.z)
    f = P.pos_from(O).dt(N).dt(N) + g * N.z
    subs = {}
    for i, fn in enumerate((phi1, phi2, alpha)):
        subs[fn(t).diff(t, 2)] = qdd[i]
        subs[fn(t).diff(t)] = x[3 + i]
    for i, fn in enumerate((phi1, phi2, alpha)):
        subs[fn(t)] = x[i]
    return [float(f.dot(B.x).subs(subs)), float(f.dot(B.z).subs(subs))]


def test_imu_model_equals_sympy_mechanics(paper):
    model, _ = paper
    p = np.array([q.value for q in model.spec.parameters])
    position = (0.03, 0.0, 0.1)
    imu = sil.ImuModel(model, position)
    rng = np.random.default_rng(4)
    for _ in range(5):
        x, qdd = rng.normal(0, 1, 6), rng.normal(0, 5, 3)
        got = imu(x, qdd, p)
        assert got[:2] == pytest.approx(_mechanics_imu(position, x, qdd), abs=1e-9)
        assert got[2] == x[5]                                  # gyro: the pitch rate


def test_imu_at_rest_and_under_wheel_acceleration(paper):
    model, _ = paper
    p = np.array([q.value for q in model.spec.parameters])
    imu = sil.ImuModel(model, (0.0, 0.0, 0.1))
    theta, a, radius = 0.2, 1.5, 0.05
    tilted = np.array([0, 0, theta, 0, 0, 0.0])
    # at rest, tilted forward: gravity's reaction on the body axes
    assert imu(tilted, np.zeros(3), p)[:2] == pytest.approx([-9.81 * math.sin(theta), 9.81 * math.cos(theta)])
    # a pure wheel acceleration a, upright: a forward, g up
    wheels = np.array([a / radius, a / radius, 0.0])
    assert imu(np.zeros(6), wheels, p)[:2] == pytest.approx([a, 9.81])
    # both: the world's (a, g) rotated into the tilted body
    assert imu(tilted, wheels, p)[:2] == pytest.approx(
        [a * math.cos(theta) - 9.81 * math.sin(theta), a * math.sin(theta) + 9.81 * math.cos(theta)])


def test_encoders_count_the_wheel_against_the_body(paper):
    model, _ = paper
    board = F4.default_description()
    sensors = sil.SensorModel(sil.ImuModel(model, board.imu.position), board, model.spec.slots,
                              accel_noise=0, gyro_noise=0, gyro_bias=0)
    step = board.encoders["left"].rad_per_count
    assert step == pytest.approx(2 * math.pi / (4 * 11 * 30))
    p = np.array([q.value for q in model.spec.parameters])
    x = np.array([10.5 * step, -3.2 * step, 0.0, 0, 0, 0])
    s = sensors.sample(x, np.zeros(3), p)
    assert s["phi_left"] == pytest.approx(10 * step) and s["phi_right"] == pytest.approx(-4 * step)
    x[2] = 2 * step                        # the body leans: the encoders see phi - pitch
    s = sensors.sample(x, np.zeros(3), p)
    assert s["phi_left"] == pytest.approx(8 * step)
    assert abs(s["accel_up"] - 9.81) <= board.imu.accel_lsb     # one MPU-6050 LSB


@pytest.mark.slow
@pytest.mark.parametrize("case", ["1", "2"])
def test_paper_robot_balances_through_sensors_and_estimator(paper, case):
    # Case 2 under the gravity reading: anpd_gains falls under the printed pulse even with ideal
    # sensors (issue 11), so the printed case says nothing about the estimator.
    model, ctrl = paper
    # case 2 settles at 9.6 s: 15 s shows it staying settled (the verdict needs the last 0.5 s)
    run = sil.run_sil(model, ctrl, F4.load(BOARD), case=case,
                      duration=10.0 if case == "1" else 15.0, pulse="gravity_23deg")
    assert not run.metrics["fallen"] and run.metrics["safe"] == 0
    assert run.metrics["settling_time"] is not None, sil.verdict(run)
    assert sil.verdict(run).startswith("balanced, settled")
    assert np.abs(run.pitch - run.pitch_est).max() < 0.1


def test_a_run_that_never_leaves_the_bands_is_not_called_unsettled():
    """tuned_anpd in case 1 on the default board stays inside 0.02 rad and 0.02 m from its
    release on, while the sensors' noise moves the pitch by some 3 mrad, which the classifier's
    1 mrad floor calls a cycle: the verdict said "did not settle" before."""
    from twsbgen.model import derive
    from twsbgen.spec import load_controller, load_robot
    model = derive(load_robot(EXAMPLES / "paper_sim.toml"))
    run = sil.run_sil(model, load_controller(EXAMPLES / "tuned_anpd.toml"),
                      F4.default_description(), case="1", duration=8.0)
    up = run.t >= run.release
    assert np.abs(run.pitch[up]).max() <= 0.02 and np.abs(run.x_ref[up] - run.x[up]).max() <= 0.02
    assert sil.verdict(run).startswith("balanced, never left the 0.02 rad and 0.02 m bands")


def test_the_complementary_filter_at_0p5_hz_does_not_settle_the_paper_robot(paper):
    # docs/board.md: at 0.5 Hz the accelerometer's pitch, corrupted by the base's acceleration,
    # leaks into the estimate and the loop oscillates; the verdict must say so.
    import dataclasses
    model, ctrl = paper
    board = dataclasses.replace(F4.default_description(), estimator="complementary")
    assert board.crossover_hz == 0.5
    run = sil.run_sil(model, ctrl, board, case="1", duration=10.0)
    assert run.metrics["settling_time"] is None
    assert "did not settle" in sil.verdict(run)


# tuned NPD's small outer gains return it to the reference more slowly: 20 s
@pytest.mark.parametrize("gains, duration", [("anpd_gains", 12.0), ("tuned_anpd", 12.0),
                                             ("tuned_pd", 12.0),
                                             pytest.param("tuned_npd", 20.0, marks=pytest.mark.slow)])
def test_the_default_observer_balances_the_paper_robot(paper, gains, duration):
    """Issue 26 item 1: the default board file's estimator (the model-based observer,
    estimator.observer_design) with the committed gains: never near the fall limit, the pitch
    inside 0.01 rad p-p over the last 3 s and the position within 0.01 m of the reference."""
    model, _ = paper
    ctrl = load_controller(EXAMPLES / f"{gains}.toml")
    board = F4.default_description()
    assert board.estimator == "observer"
    run = sil.run_sil(model, ctrl, board, case="1", duration=duration)
    tail = run.t > run.t[-1] - 3
    assert not run.metrics["fallen"] and run.metrics["safe"] == 0
    assert np.ptp(run.pitch[tail]) <= 0.01 and np.abs(run.pitch).max() < 0.1
    assert np.abs(run.x_ref - run.x)[tail].max() <= 0.01


def test_a_sil_run_that_falls_lies_still_on_the_ground(paper):
    """Issue 30 item 1 in the loop SIL and PIL share: a gyro bias of 0.5 rad/s from 1.5 s drives
    the body over (FALL latched, motors off); from the first sample whose |pitch| reaches the
    ground (pi/2: the paper robot gives no body length) the plant lies still there, the
    encoders and the IMU read a body at rest on its side, and the metrics and the verdict say
    it fell, with the fall time, over its upright part."""
    model, ctrl = paper
    run = sil.run_sil(model, ctrl, F4.load(BOARD), case="1", duration=4.0,
                      faults=[sil.parse_fault("gyro-bias=0.5@1.5")])
    ground = model.spec.ground_pitch
    assert ground == math.pi / 2
    down = int(np.argmax(np.abs(run.pitch) >= ground))
    assert 0 < down < len(run.t) - 20                                # it lands, then lies
    assert np.abs(run.pitch).max() == ground and np.all(np.abs(run.pitch[down:]) == ground)
    assert np.all(run.x[down:] == run.x[down])
    sample = dict(zip(sil.SAMPLE, run.sensors[down:].T))
    side = np.sign(run.pitch[down])
    assert np.all(sample["phi_left"] == sample["phi_left"][0])       # the wheels do not turn
    assert np.abs(sample["accel_forward"] + side * 9.81).max() < 0.5  # gravity along the body
    assert np.abs(sample["accel_up"]).max() < 0.5
    assert np.abs(sample["gyro_pitch"] - 0.505).max() < 0.02          # at rest: the biases only
    m = run.metrics
    assert m["fallen"] and m["safe"] & sil.SAFE_FALL
    assert m["fall_time"] is not None and m["fall_time"] < run.t[down] - run.release
    assert sil.verdict(run) == f"FELL at {m['fall_time']:.2f} s (safe state {m['safe']})"
    assert m["max_abs_pitch"] <= ctrl.fall_limit                     # the upright part only


@pytest.mark.slow
@pytest.mark.qemu
def test_pil_follows_sil_on_a_short_case_1(paper, tmp_path):
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    from twsbgen import pil
    model, ctrl = paper
    board = F4.load(BOARD)
    run = pil.run_pil(model, ctrl, board, case="1", duration=2.0, work=tmp_path)
    # the start sequence first (held still and upright: calibrated, then armed), then 2 s
    assert run.pil.release == run.sil.release == pytest.approx(0.98)
    assert len(run.pil.t) == len(run.sil.t) == 98 + 200
    assert np.array_equal(run.pil.stage, run.sil.stage)
    assert run.max_pitch_difference <= pil.PITCH_TOLERANCE
    assert run.max_command_difference <= pil.COMMAND_TOLERANCE
    assert run.overruns == 0 and run.pil.metrics["safe"] == 0
    cycles = run.pil.cycles
    assert run.budget == 1_000_000 and 100 < cycles.min() and cycles.max() < 5_000


@pytest.mark.slow
@pytest.mark.qemu
def test_pil_of_npd_equals_its_references_bit_for_bit(paper, tmp_path):
    """NPD's |e|^0.5 has an unbounded slope at e = 0, and the firmware's observer takes each
    command back in, so a last-bit difference between the C's twsb_powf and the reference's
    power grew into commands 0.52 apart over 2 s of the tuned NPD on the default board (6e-8
    on board_paper_sim's). The reference runs the C's
    twsb_powf (templates/python/fast_pow.py.j2): the commands, the pitch and the position
    agree exactly."""
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    from twsbgen import pil
    model, _ = paper
    run = pil.run_pil(model, load_controller(EXAMPLES / "tuned_npd.toml"),
                      F4.load(EXAMPLES / "board_discovery.toml"), case="1", duration=2.0,
                      work=tmp_path)
    assert run.max_command_difference == 0.0
    assert run.max_pitch_difference == 0.0 and run.max_position_difference == 0.0


@pytest.mark.slow
@pytest.mark.qemu
def test_a_work_folder_kept_for_one_firmware_builds_it_once(paper, tmp_path):
    """run_pil in the same ``work`` folder: the same firmware files are neither written nor
    built again; another controller's are, from scratch, and the firmware then runs them; so
    is everything where the ELF is missing."""
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    from twsbgen import pil
    model, ctrl = paper
    board = F4.load(BOARD)
    elf = tmp_path / "firmware" / F4.pil.elf
    first = pil.run_pil(model, ctrl, board, duration=0.5, work=tmp_path)

    def times():
        return {p: p.stat().st_mtime_ns for p in (tmp_path / "firmware").rglob("*") if p.is_file()}
    built = times()
    again = pil.run_pil(model, ctrl, board, duration=0.5, work=tmp_path)
    assert times() == built
    assert np.array_equal(again.pil.torque_left, first.pil.torque_left)
    other = pil.run_pil(model, load_controller(EXAMPLES / "tuned_anpd.toml"), board, duration=0.5,
                        work=tmp_path)
    assert elf.stat().st_mtime_ns > built[elf]
    assert other.max_command_difference == 0.0 and other.max_pitch_difference == 0.0
    assert not np.array_equal(other.pil.torque_left, first.pil.torque_left)
    # no ELF (a build cut short): every object is made again
    objects = {p: p.stat().st_mtime_ns for p in (tmp_path / "firmware").rglob("*.o")}
    elf.unlink()
    pil.run_pil(model, load_controller(EXAMPLES / "tuned_anpd.toml"), board, duration=0.2,
                work=tmp_path)
    assert objects and all(p.stat().st_mtime_ns > t for p, t in objects.items())


def test_pil_bad_board_file_exits_2(run_cli, tmp_path):
    path = tmp_path / "board.toml"
    path.write_text("[estimator]\nkind = 'magic'\n")
    out = tmp_path / "out"
    status, _, err = run_cli("pil", ROBOT, "--controller", GAINS, "--board-file", path, "--out", out)
    assert_user_error(status, err, path, "estimator.kind", "not one of", out)


def test_a_background_read_hands_each_step_the_sample_of_the_period_before():
    """sil._held: the readings and the IMU's events (NACK, hang) one period late, the UART's
    events (with their text) in their own period, the first sample twice."""
    from twsbgen.sil.loop import _held
    samples = [dict(accel_forward=float(k), accel_up=9.8, gyro_pitch=0.0, phi_left=k / 10,
                    phi_right=-k / 10, event=0) for k in range(5)]
    samples[1]["event"] = sil.EVENT_NACK
    samples[3].update(event=sil.EVENT_COMMAND, command="V 0.1\n")
    got, pending = [], None
    for s in samples:
        out, pending = _held(pending, s)
        got.append(out)
    assert [g["accel_forward"] for g in got] == [0.0, 0.0, 1.0, 2.0, 3.0]
    assert [g["phi_left"] for g in got] == [0.0, 0.0, 0.1, 0.2, 0.3]
    assert [g["event"] for g in got] == [0, 0, sil.EVENT_NACK, sil.EVENT_COMMAND, 0]
    assert got[3]["command"] == "V 0.1\n" and "command" not in got[4]


def test_the_experiment_robot_balances_with_the_imu_read_in_the_background():
    """The default board at the experiment's 1 ms period reads the IMU in the background
    ("auto": the polled read would hold 45 % of the step), so SIL hands the firmware every
    sample a period late; with it, the robot arms, balances and follows the move."""
    board = F4.default_description()
    ctrl = load_controller(EXAMPLES / "experiment_gains.toml")
    assert sil.sample_latency(board, ctrl.period) == 1
    run = sil.run_sil(derive(load_robot(EXAMPLES / "experiment.toml")), ctrl, board, case="1",
                      duration=10.0)
    assert run.release is not None and not run.metrics["fallen"] and run.metrics["safe"] == 0
    tail = run.t > run.t[-1] - 3.0
    assert np.ptp(run.pitch[tail]) <= 0.01 and np.abs(run.x_ref[tail] - run.x[tail]).max() < 0.02
    assert np.array_equal(run.sensors[1], run.sensors[0])   # the first sample twice


@pytest.mark.slow
@pytest.mark.qemu
def test_pil_with_the_imu_read_in_the_background_equals_sil_bit_for_bit(paper, tmp_path):
    """imu.read = "interrupt" forced at the paper robot's 0.01 s: the emulated firmware's I/O
    layer hands the step the samples SIL hands the references, a period late, a NACK's and a
    hang's failed read with them (no wait in the step for the hang): PIL equals SIL."""
    import dataclasses
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    from twsbgen import pil
    model, ctrl = paper
    board = F4.load(BOARD)
    board = dataclasses.replace(board, imu=dataclasses.replace(board.imu, read="interrupt"))
    faults = [sil.parse_fault("i2c-hang@1.5-1.51"), sil.parse_fault("i2c-nack@1.7-1.71")]
    run = pil.run_pil(model, ctrl, board, case="1", duration=1.5, work=tmp_path, faults=faults)
    assert run.max_command_difference == 0.0 and run.max_pitch_difference == 0.0
    assert np.array_equal(run.pil.safe, run.sil.safe) and run.pil.metrics["safe"] == 0
    assert run.overruns == 0
    # the faults' samples reach the step one period late
    assert sil.sample_latency(board, ctrl.period) == 1
    hang = int(round(1.5 / ctrl.period))
    assert run.pil.sensors[hang, 5] == 0 and run.pil.sensors[hang + 1, 5] == sil.EVENT_HANG


def test_the_observers_innovations_are_the_same_filter():
    """estimator._innovations: the paper robot's observer takes the encoders' and the gyro's
    innovations out of Phi (each row's Phi_ij s_j + K_ik y_k is K_ik (y_k - s_j)); the rows are
    the design's s+ = Phi s + K y to 1e-12, and a column that is not the unit vector less K's
    keeps its terms."""
    import dataclasses
    import sympy as sp
    from twsbgen import estimator
    from twsbgen.model import derive
    from twsbgen.spec import load_robot
    model = derive(load_robot(EXAMPLES / "paper_sim.toml"))
    design = estimator.observer_design(model, 0.01, (0.0, 0.0, 0.1), 0.0047599887)
    obs = sp.symbols("x v pitch rate bias")
    y0 = list(sp.symbols("encoder gyro accel"))

    def rows(d):
        y, steps = list(y0), []
        Phi = estimator._innovations(d, obs, y, steps)
        local = {name: value for name, value in steps}
        exprs = [sp.expand((sum(estimator._coefficient(Phi[i][j]) * obs[j] for j in range(5))
                            + sum(sp.Float(d.K[i][k]) * y[k] for k in range(3))).subs(local))
                 for i in range(5)]
        return steps, exprs
    steps, exprs = rows(design)
    assert [str(name) for name, _ in steps] == ["encoder_innovation", "gyro_innovation"]
    for i, e in enumerate(exprs):
        want = [design.Phi[i][j] for j in range(5)] + [design.K[i][k] for k in range(3)]
        got = [float(e.coeff(s)) for s in (*obs, *y0)]
        assert np.allclose(got, want, rtol=0, atol=1e-12), (i, got, want)
    bent = [list(r) for r in design.Phi]
    bent[1][0] += 1e-6                        # the position now moves the speed: not factored
    steps, _ = rows(dataclasses.replace(design, Phi=tuple(tuple(r) for r in bent)))
    assert [str(name) for name, _ in steps] == ["gyro_innovation"]


def test_the_mpu_registers_scale_back_as_numpys_round_and_clip_would():
    """SensorModel._mpu (Python's round on one value, once per axis and period) is
    np.clip(np.round(v / lsb)) in float32 to the bit: ties to even, the range's saturation,
    the sign of a zero, infinities and NaN."""
    import math
    from twsbgen.sil.sensors import SensorModel
    rng = np.random.default_rng(5)
    for lsb in (9.80665 / 16384, math.radians(1 / 131)):
        values = np.concatenate([rng.normal(0, lsb, 20_000), rng.normal(0, 40, 20_000),
                                 np.arange(-70_000, 70_000, 13) * lsb / 2,
                                 [0.0, -0.0, -lsb / 4, lsb / 2, -lsb / 2, 1e300, -1e300,
                                  np.inf, -np.inf, np.nan]])
        for v in values:
            want = np.float32(np.clip(np.round(v / lsb), -32768, 32767)) * np.float32(lsb)
            got = SensorModel._mpu(float(v), lsb)
            assert np.float64(want).tobytes() == np.float64(got).tobytes() or (
                math.isnan(got) and np.isnan(want)), (v, lsb)


def test_the_command_check_reads_the_twins_commands_only_where_its_inputs_are_the_runs(paper):
    """pil.replay_commands against the references' own run (twin=): the same figure as feeding
    the references the samples again, which it then skips; a twin whose samples or commands
    differ is not read."""
    from dataclasses import replace

    from twsbgen import pil
    model, ctrl = paper
    board = F4.load(BOARD)
    run = sil.run_sil(model, ctrl, board, case="2", duration=1.0, pulse="gravity_23deg",
                      faults=[sil.parse_fault("gyro-bias=0.0873@0")])
    files = sil.firmware_files(model, ctrl, board, None)
    assert run.commanded.shape == (len(run.t), 2) and np.any(run.commanded != 0)
    off = replace(run, torque_left=run.torque_left + 1e-3)      # the check sees them move
    replayed = pil.replay_commands(files, board, ctrl, off)
    assert replayed > 1e-5
    assert pil.replay_commands(files, board, ctrl, off, twin=run) == replayed
    assert pil.replay_commands(files, board, ctrl, run) == 0.0
    # a twin with other samples, or another command line, is replayed, not read
    wrong = replace(run, commanded=np.zeros_like(run.commanded))
    assert pil.replay_commands(files, board, ctrl, off, twin=wrong) > 10 * replayed   # read
    moved = run.sensors.copy()
    moved[-1, 0] += 1e-3
    for other in (replace(wrong, sensors=moved), replace(wrong, commands={3: "GO"})):
        assert pil.replay_commands(files, board, ctrl, off, twin=other) == replayed
