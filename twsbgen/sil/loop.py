"""The firmware's step closed around the CasADi plant through the sensor model (SIL with the
references, PIL with the emulated firmware: twsbgen.pil), its runs and their verdicts."""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ..numeric import BufferedFunction
from ..progress import bar
from ..simulate import (SETTLE_PITCH, SETTLE_POSITION, ClosedLoop, Scenario, limit_cycle_floor,
                       metrics, transient_end)
from ..simulate.ground import lying, touches
from .firmware import FirmwareReference
from .motor import MotorModel, motor_model
from .sensors import (EVENT_GO, EVENT_HANG, EVENT_NACK, SAMPLE, STAGE_ARMED, STAGE_MOVING,
                      FaultySensors, ImuModel, SensorModel)

__all__ = ["SilRun", "board_scenario", "hold_limit", "sample_latency", "closed_loop_through_sensors", "verdict",
           "firmware_files", "run_sil"]


def board_scenario(board, case: str, duration: float, pulse: str = "printed",
                   period: float = 0.0) -> Scenario:
    """The simulation scenario the firmware runs: case 1 or 2 with the board file's move;
    ``pulse``: case 2's reading (twsbgen.simulate.Scenario: "printed" or "gravity_23deg").
    Its clock starts when the robot is armed and let go (:func:`closed_loop_through_sensors`);
    with the board's ``start_on = "command"`` the harness sends GO in the next period, so the
    firmware's move, and the scenario's, start one ``period`` later."""
    tr = board.trajectory
    start = tr["start"] + (period if getattr(board, "start_on", "time") == "command" else 0.0)
    return Scenario(case=case, duration=duration, reference="profile", distance=tr["distance"],
                    start=start, v_max=tr["v_max"], a_max=tr["a_max"], j_max=tr["j_max"],
                    pulse=pulse).validate()


def sample_latency(board, period: float) -> int:
    """Periods from a sample's instant to the step that uses it, on ``board`` at ``period`` (s):
    the family's imu_latency (stm32f4: 1 with the IMU read in the background), else 0."""
    latency = getattr(board, "imu_latency", None)
    return 0 if latency is None else latency(period)


def _held(pending, sample):
    """(what the step gets, what the next one will): ``sample``'s readings and IMU events one
    period late, its UART events (and their text) now."""
    imu_event = sample["event"] in (EVENT_NACK, EVENT_HANG)
    now = {k: v for k, v in sample.items() if k in SAMPLE[:5]}
    now["event"] = sample["event"] if imu_event else 0
    if pending is None:
        pending = now
    out = dict(pending)
    if not imu_event and sample["event"]:
        out["event"] = sample["event"]             # a UART event is this period's
        if "command" in sample:
            out["command"] = sample["command"]
    return out, now


def hold_limit(board) -> float:
    """s: how long the harness holds the robot for the firmware to arm before it lets go anyway:
    the calibration's timeout, the arming hold and half a second."""
    cal = getattr(board, "calibration", None) or {"timeout": 0.0}
    return cal["timeout"] + board.safety.get("arm_hold", 0.0) + 0.5


@dataclass
class SilRun:
    """One run, sampled at each period's start from power-on: true plant values (t, x, pitch), the
    estimate (pitch_est), the reference position, the applied torques, the firmware's status,
    safe bits and start-sequence stage and, from the emulated firmware, its instructions per step
    (cycles, else None); sensors: the samples sent (N x 6: SAMPLE, the fault event last);
    release: the time (s from power-on) the robot was armed and let go, where the scenario's clock
    starts (None: not armed within hold_limit, let go with the motors off); metrics as
    twsbgen.simulate.metrics gives them, on the scenario's part and clock; applied: with a motor
    model, the plant's input at each period's start (N x 2: the motors' torques, N m, or the
    bridge's voltages, V), else None (the input is the command); commands: {sample index: the
    UART line of a drive command sent with it (EVENT_COMMAND)}; delta: the plant's differential
    wheel mode (phi_right - phi_left)/2 (rad) at each period's start (the heading is
    2 R delta / track); commanded: the firmware's torque commands (N x 2, N m), before the
    safe state and the start sequence keep them from the motors."""
    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    pitch: np.ndarray
    pitch_est: np.ndarray
    torque_left: np.ndarray
    torque_right: np.ndarray
    status: np.ndarray
    safe: np.ndarray
    sensors: np.ndarray
    cycles: np.ndarray | None
    metrics: dict
    stage: np.ndarray | None = None
    release: float | None = 0.0
    applied: np.ndarray | None = None
    commands: dict = field(default_factory=dict)
    delta: np.ndarray | None = None
    commanded: np.ndarray | None = None


def closed_loop_through_sensors(loop: ClosedLoop, sensors, firmware,
                                scenario: Scenario, go: bool = False,
                                hold: float = 15.0, desc: str | None = None,
                                motor: MotorModel | None = None, latency: int = 0) -> SilRun:
    """``firmware`` (an object with step(sensors) -> command dict, like FirmwareReference)
    closed around the plant of ``loop`` through ``sensors`` (a SensorModel, or FaultySensors)
    over ``scenario``, after the firmware's start sequence.

    From power-on the robot is held upright and still at the scenario's initial state (a hand
    holds it: no motion, the samples read the state at rest) while the firmware calibrates and
    arms; in the period its stage reaches ARMED (or after ``hold`` s, armed or not) it is let go
    and the scenario's clock starts. ``go``: the board starts its move on the UART's GO, which
    the harness sends in the period after the release (board_scenario moves the scenario's
    start by that period). Fault times are from power-on.

    Each sample at t_k is taken before the new command: the accelerations it reads come from the
    command still held (the previous one) and the disturbance at t_k. The plant then integrates
    the period with the new command held (zero unless the firmware drives the motors: armed, no
    safe bit), in loop.substeps RK4 steps with the disturbance at each substep's middle, as
    ClosedLoop does. From the first sample whose |pitch| reaches the ground (loop.ground) the
    body lies still there (twsbgen.simulate.ground.lying: pitch +-ground, rates 0, the wheels
    held) and the samples read it at rest, whatever the command. ``desc``: a progress bar of
    that name over the scenario's time (the emulated seconds; twsbgen.progress), none without.
    ``motor``: the plant's input is what the bridge and motors make of the firmware's duty (the
    command's "duty_left"/"duty_right", else MotorModel.duty of it), the input recomputed at
    each RK4 stage from the state (the back-EMF and the sag move within the period); None: the
    command itself, held over the period. ``latency`` (0 or 1 period: the board's
    sample_latency): with 1, each step gets the sample of the period before, as a driver that
    reads in the background hands it over (the readings and the IMU's events, NACK and hang;
    the UART's events stay in their period), and the first step the first sample.
    """
    t, ref, xi, _ = loop.inputs(scenario)
    nm = loop.numeric
    n, k = nm.n, nm.k
    p = nm.p0
    il, ir, ia = loop.slots
    radius = loop.model.spec.wheel_radius_in(p)
    xs, xis = ca.SX.sym("x", 2 * n), ca.SX.sym("xi", k * loop.substeps)
    us = ca.SX.sym("u", nm.m if motor is None else 4)
    xk, h = xs, loop.dt
    for s in range(loop.substeps):
        xi_s = xis[s * k:(s + 1) * k]
        if motor is None:
            xk = nm.rk4(xk, us, xi_s, p, h)
            continue

        def rate(x):            # us: the applied duties; the motors' input follows the state
            return nm.dynamics(x, motor.inputs(us, x, n, (il, ir, ia)), xi_s, p)
        k1 = rate(xk)
        k2 = rate(xk + h / 2 * k1)
        k3 = rate(xk + h / 2 * k2)
        k4 = rate(xk + h * k3)
        xk = xk + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    # called once a period: through a buffer, numpy in and out (a sixth of a call's time)
    period = BufferedFunction(ca.Function("plant_period", [xs, us, xis], [ca.cse(xk)]))
    state = np.asarray(loop.initial_carry(scenario)[:2 * n], dtype=float)
    u = np.zeros(nm.m)
    dt = loop.controller.period
    N, most = len(t), int(round(hold / dt))
    rows = {name: [] for name in ("x", "x_ref", "pitch", "pitch_est", "torque_left", "torque_right",
                                  "status", "safe", "stage", "cycles", "sample", "applied",
                                  "delta", "firmware_ref", "commanded")}
    commands = {}
    drive = np.zeros(4)         # with a motor model: MotorModel.applied, held over the period
    pulse = loop.pulse(scenario, t) if scenario.case == "2" else np.zeros(N)
    release, armed, i, step, down = None, None, 0, 0, False
    pending = None              # with latency: the sample the next step gets
    progress = bar(desc or "", N * dt, wanted=False if desc is None else None,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} emulated s "
                              "[{elapsed}<{remaining}]")
    try:
        while i < N:
            held = release is None
            if not held and not down and touches(state[ia], loop.ground):
                state, down = lying(state, ia, loop.ground), True
            xi_now = np.zeros(k)
            if not held and k and scenario.case == "2":
                xi_now[loop.disturbance_slot] = pulse[i]
            if motor is not None:
                u = motor.inputs(drive, state, n, (il, ir, ia))
            qdd = np.zeros(n) if held or down else nm.forward_dynamics(state, u, xi_now)[n:]
            now = step * dt
            sample = (sensors.sample(state, qdd, p, now) if isinstance(sensors, FaultySensors)
                      else dict(sensors.sample(state, qdd, p), event=0))
            if latency:
                sample, pending = _held(pending, sample)
            if go and armed is not None and step == armed + 1 and not sample["event"]:
                sample["event"] = EVENT_GO
            if "command" in sample:
                commands[len(rows["sample"])] = sample["command"]
            cmd = firmware.step(sample)
            stage = cmd.get("stage", STAGE_MOVING)
            if held and (stage >= STAGE_ARMED or step + 1 >= most):
                release = now
                armed = step if stage >= STAGE_ARMED else None
                held = False
            motors = not cmd["safe"] and stage >= STAGE_ARMED
            u = np.array([cmd["torque_left"], cmd["torque_right"]]) if motors else np.zeros(2)
            if motor is not None:
                duty = (np.array([cmd["duty_left"], cmd["duty_right"]]) if "duty_left" in cmd
                        else motor.duty(cmd))
                drive = motor.applied(duty if motors else None)
                rows["applied"].append(motor.inputs(drive, state, n, (il, ir, ia)))
            for name, value in (("x", radius * (state[il] + state[ir]) / 2),
                                ("x_ref", 0.0 if held else ref[0][i]), ("pitch", state[ia]),
                                ("firmware_ref", 0.0 if held else cmd["position"]),
                                ("pitch_est", cmd["pitch"]), ("torque_left", u[0]),
                                ("torque_right", u[1]), ("status", cmd["status"]),
                                ("safe", cmd["safe"]), ("stage", stage),
                                ("cycles", cmd.get("cycles")),
                                ("delta", (state[ir] - state[il]) / 2),
                                ("commanded", (cmd["torque_left"], cmd["torque_right"])),
                                ("sample", [sample[s] for s in SAMPLE])):
                rows[name].append(value)
            if not held:
                if not down:
                    state = period(state, u if motor is None else drive, xi[:, i])[0].ravel()
                i += 1
                progress.update(min(dt, progress.total - progress.n))   # no float overshoot
            step += 1
    finally:
        progress.close()
        firmware.close()
    out = {name: np.array(rows[name], dtype=float) for name in
           ("x", "x_ref", "pitch", "pitch_est", "torque_left", "torque_right")}
    status, safe, stages = (np.array(rows[name], dtype=np.int64) for name in ("status", "safe", "stage"))
    first = int(round(release / dt))
    c = loop.controller
    # on the scenario's part and clock; the tail from the end of the move and push, as simulate's
    part = slice(first, first + N)
    quiet, x_ref = transient_end(t, ref, pulse), ref[0]
    if commands:
        # driven over the UART: the reference is the firmware's own (the move and the drive's
        # offset), quiet once it stops moving
        out["x_ref"] = np.array(rows["firmware_ref"], dtype=float)
        x_ref = out["x_ref"][part]
        moved = np.nonzero(np.diff(x_ref) != 0)[0]
        quiet = max(quiet, float(t[min(len(t) - 1, moved[-1] + 1)]) if len(moved) else 0.0)
    m = metrics(t, out["x"][part], x_ref, out["pitch"][part], out["torque_left"][part],
                out["torque_right"][part], c.period, c.fall_limit,
                quiet_from=quiet, floor=limit_cycle_floor(scenario),
                ground=loop.ground, trim=loop.pitch_trim)
    m["safe"] = int(safe.max(initial=0))
    m["released_at"] = release
    cycles = rows["cycles"]
    cyc = None if any(v is None for v in cycles) else np.array(cycles, dtype=np.int64)
    times = np.arange(len(status)) * dt
    applied = np.array(rows["applied"], dtype=float) if motor is not None else None
    return SilRun(t=times, status=status, safe=safe, sensors=np.array(rows["sample"], dtype=float),
                  cycles=cyc, metrics=m, stage=stages, release=release if armed is not None else None,
                  applied=applied, commands=commands, delta=np.array(rows["delta"], dtype=float),
                  commanded=np.array(rows["commanded"], dtype=float).reshape(-1, 2), **out)


def verdict(run: SilRun) -> str:
    """One honest line: fell (and when), settled (and when), never left the bands, or stayed up
    without settling, with the peak-to-peak pitch of the last 3 s (oscillating or not)."""
    m = run.metrics
    if run.release is None:
        return (f"NOT ARMED within {m['released_at']:.2f} s of power-on (safe state {m['safe']}: "
                "let go with the motors off)")
    if m["fallen"] or m["safe"]:
        when = m["fall_time"] if m["fall_time"] is not None else \
            float(run.t[np.nonzero(run.safe)[0][0]]) - run.release
        return f"FELL at {when:.2f} s (safe state {m['safe']})"
    if m["settling_time"] is not None:
        return f"balanced, settled at {m['settling_time']:.2f} s"
    last = run.pitch[run.t >= run.t[-1] - 3.0]
    swing = float(last.max() - last.min())
    # The sensors' noise keeps the pitch moving by a few mrad, which the classifier's 1 mrad
    # floor may call a cycle: a run that never left the bands says so, with its swing.
    up = run.t >= run.release
    if (np.all(np.abs(run.pitch[up]) <= SETTLE_PITCH)
            and np.all(np.abs(run.x_ref[up] - run.x[up]) <= SETTLE_POSITION)):
        return (f"balanced, never left the {SETTLE_PITCH:g} rad and {SETTLE_POSITION:g} m bands "
                f"(pitch peak to peak {swing:.3g} rad over the last 3 s)")
    crossings = int(np.sum(np.diff(np.sign(last - last.mean())) != 0))
    kind = "oscillating" if crossings >= 2 and swing > 0.01 else "not oscillating"
    return (f"stayed up but did not settle within 0.02 rad and 0.02 m ({kind}: pitch peak to "
            f"peak {swing:.3g} rad over the last 3 s)")


def firmware_files(model, controller, board, law=None) -> dict:
    """The firmware's files for the description ``board`` (what emit-c writes for its family,
    board.family) plus the controller's Python reference (what emit-py writes), from one
    printed program."""
    from .. import boards
    from ..codegen.render import board_files, generate
    from ..controllers import build_law
    generated = generate(model.spec, controller, law or build_law(model, controller))
    files = dict(generated.controller)
    files.update(board_files(model.spec, controller, boards.get(board.family), board))
    files.update(generated.reference)
    return files


def run_sil(model, controller, board, case="1", duration=10.0, seed=0, sensors=None,
            loop=None, pulse="printed", faults=(), motor=False) -> SilRun:
    """The SIL run of ``case`` ("1" or "2") with the board file's move and the firmware's Python
    references: the start sequence with the robot held (closed_loop_through_sensors), then
    ``duration`` s of the scenario; sensors: a SensorModel (default: the MPU-6050 figures
    above); faults: Fault records injected into it (FaultySensors), times from power-on;
    motor: the bridge and motors of the board file in the loop (motor_model), else the command
    drives the plant directly."""
    loop = loop or ClosedLoop(model, controller)
    scenario = board_scenario(board, case, duration, pulse, controller.period)
    sensors = sensors or SensorModel(ImuModel(model, board.imu.position), board,
                                     tuple(model.spec.slots), seed=seed)
    files = firmware_files(model, controller, board, loop.law)
    firmware = FirmwareReference(files, board, controller)
    return closed_loop_through_sensors(loop, FaultySensors(sensors, faults), firmware, scenario,
                                       go=board.start_on == "command", hold=hold_limit(board),
                                       motor=motor_model(board, controller, model.spec) if motor else None,
                                       latency=sample_latency(board, controller.period))
