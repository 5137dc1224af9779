"""The state estimator the firmware runs before the controller, as one symbolic program.

From the IMU (specific force along the body's forward and up axes, gyro rate about its left
axis) and the encoder angles (motor shafts against the body, scaled to wheel radians) it
estimates what the controller measures: pitch and pitch rate, wheel angles and rates. At rest,
tilted forward by alpha, the accelerometer reads the specific force -g (gravity's reaction, up):
-g sin(alpha) forward and g cos(alpha) up, so the accelerometer's pitch is
atan2(-a_forward, a_up). Pitch is either a complementary filter, whose coefficient
k = tau / (tau + dt) follows from the period dt and the crossover frequency f_c (tau = 1/(2 pi
f_c)): pitch+ = k (pitch + gyro dt) + (1 - k) atan2(-a_forward, a_up), or a two-state Kalman
filter (angle, gyro bias) with process noises q_angle, q_bias and measurement noise r_angle.
The motors sit on the body, so an encoder counts the wheel's angle relative to the body,
phi - pitch; the wheel angle the model's coordinates (and the controller) use is the encoder
angle plus the pitch estimate, and its rate the low-passed encoder differences (cut-off
wheel_rate_cutoff_hz) plus the body's rate over the same period (the mean of this and the last
gyro sample). Like the controller, the program is a list of assignments lowered by
twsbgen.codegen.ir (CSE, scheduling) and printed by the float32 printers of
twsbgen.codegen.printers, as C (twsb_estimator.c) and as a numpy float32 reference
(twsb_estimator_ref.py), so the two compute the same operations in the same order.

It stays a module of its own, below the board families (twsbgen.boards.stm32f4.context prints
it) and above codegen's ir and printers: the estimator is the robot's (an IMU and two
encoders), not one chip's, so another family reuses it as it is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import sympy as sp

from .codegen.ir import Assignment, lower, temporaries
from .codegen.printers import Float32CPrinter, Float32PythonPrinter

__all__ = ["SENSORS", "OUTPUTS", "EstimatorProgram", "estimator_program", "EstimatorCPrinter",
           "EstimatorPythonPrinter", "complementary_coefficient", "ObserverDesign", "observer_design",
           "ACCEL_NOISE", "GYRO_NOISE"]

# MPU-6050 (datasheet rev. 3.4): accelerometer noise 400 ug/sqrt(Hz), gyro 0.005 deg/s/sqrt(Hz);
# the driver's DLPF setting (184/188 Hz) gives a noise bandwidth of about 1.57 x 188 Hz.
_NOISE_BANDWIDTH_HZ = 1.57 * 188.0
ACCEL_NOISE = 400e-6 * 9.80665 * math.sqrt(_NOISE_BANDWIDTH_HZ)          # m/s^2, 1 sigma
GYRO_NOISE = 0.005 * math.pi / 180 * math.sqrt(_NOISE_BANDWIDTH_HZ)       # rad/s, 1 sigma
# The observer's model errors (1 sigma): unmodelled accelerations of the base (m/s^2) and of
# the body (rad/s^2), so a period of dt adds (error dt)^2 to the speed's and the rate's variance;
# the gyro bias's drift (rad/s per sqrt(s)); the accelerometer's model (m/s^2: the
# linearisation, the IMU's mounting, the wheels' slip). Chosen on SIL of the paper and the
# experiment robot (docs/board.md, "Estimator").
OBSERVER_MODEL_ERROR = {"base": 1.0, "body": 10.0, "bias": 1e-4, "accel": 0.2}

# The estimator's input (twsb_sensors_t), in struct order: m/s^2, m/s^2, rad/s, rad, rad
# (phi_*: the encoder's wheel angle relative to the body).
SENSORS = ("accel_forward", "accel_up", "gyro_pitch", "phi_left", "phi_right")
# Its output: the controller's twsb_measurement_t fields.
OUTPUTS = ("phi_left", "phi_right", "phi_left_dot", "phi_right_dot", "pitch", "pitch_rate")


def complementary_coefficient(period, crossover_hz):
    """k of pitch+ = k (pitch + gyro dt) + (1 - k) pitch_acc: tau / (tau + dt), tau = 1/(2 pi f_c).
    The gyro path is a high-pass and the accelerometer path a low-pass, both at about f_c."""
    tau = 1.0 / (2 * math.pi * crossover_hz)
    return tau / (tau + period)


def low_pass_coefficient(period, cutoff_hz):
    """a of y+ = y + a (x - y): dt / (tau + dt), the backward-Euler first-order low-pass."""
    tau = 1.0 / (2 * math.pi * cutoff_hz)
    return period / (tau + period)


@dataclass(frozen=True)
class ObserverDesign:
    """The observer's step s+ = Phi s + Gamma u + K y on s = [x (m), v (m/s), pitch (rad),
    pitch rate (rad/s), gyro bias (rad/s)], u the common command held over the last period (the
    sum of the two wheels' commands, the robot's input unit), y = [R (phi_left + phi_right) / 2
    (m: the encoders' mean, relative to the body), gyro (rad/s), accel_forward (m/s^2)];
    radius: the wheel radius (m); offset: c of s+ = Phi s + Gamma u + K y + c, which puts the
    linearisation's operating point at the robot's trim (zeros for a robot balanced upright)."""
    Phi: tuple
    Gamma: tuple
    K: tuple
    radius: float
    offset: tuple = (0.0,) * 5


def observer_design(model, period, imu_position, rad_per_count) -> ObserverDesign:
    """The steady-state Kalman filter of the upright linearisation at ``period`` (s), with the
    command as its input: the accelerometer's forward reading is modelled as what it is, the
    base's acceleration, the body's tangential acceleration at the IMU (``imu_position``: m from
    the axle, forward, left, up) and gravity's component, x'' + d_up pitch'' - g pitch, all from
    the model's state and command. So a base that accelerates under the body does not read as a
    lean (the complementary filter's error: up to 0.6 rad on the light paper robot), and the
    wheel rates come from the model, not from differenced encoder counts (``rad_per_count``: a
    0.48 rad/s quantum at 0.01 s on the default board). Noises: the MPU-6050's datasheet
    (ACCEL_NOISE, GYRO_NOISE), the encoders' quantisation (step^2 / 12) and
    OBSERVER_MODEL_ERROR. A robot that rests leaning (model.Trim) gets the filter of its
    linearisation there, on the deviations from the trim: s* = [0, 0, pitch*, 0, 0], the
    holding command u*, the readings y* = [-R pitch*, 0, -g sin pitch*] (``offset`` holds
    what that adds to each row). SpecError when the robot has no rest state near upright."""
    import numpy as np
    import scipy.linalg as sl
    from .analysis.linear import linear_model
    lin = linear_model(model, period)
    radius = float(model.spec.wheel_radius_in(lin.numeric.p0))
    g = float(model.spec.parameter_values.get("g", 9.80665))
    d_up = float(imu_position[2])
    trim = model.trim
    A = np.eye(5)
    A[:4, :4] = lin.Ard
    B = np.zeros((5, 1))
    B[:4] = lin.Brd
    H = np.zeros((3, 5))
    H[0, 0], H[0, 2] = 1.0, -radius
    H[1, 3] = H[1, 4] = 1.0
    # the base's acceleration along the leaning body's forward axis, the body's tangential
    # acceleration at the IMU, and gravity's component (cos(pitch*) = 1, upright)
    H[2, :4] = math.cos(trim.pitch) * lin.Ar[1] + d_up * lin.Ar[3]
    H[2, 2] -= g * math.cos(trim.pitch)
    D = np.zeros((3, 1))
    D[2] = math.cos(trim.pitch) * lin.Br[1] + d_up * lin.Br[3]
    e = OBSERVER_MODEL_ERROR
    Q = np.diag([1e-8, (e["base"] * period) ** 2, 1e-8, (e["body"] * period) ** 2,
                 e["bias"] ** 2 * period])
    R = np.diag([(radius * rad_per_count) ** 2 / 12, GYRO_NOISE ** 2 + 1e-8,
                 ACCEL_NOISE ** 2 + e["accel"] ** 2])
    P = sl.solve_discrete_are(A.T, H.T, Q, R)
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    IKH = np.eye(5) - K @ H
    Phi, Gamma = IKH @ A, IKH @ B - K @ D
    # s+ - s* = Phi (s - s*) + Gamma (u - u*) + K (y - y*)
    s_rest = np.array([0.0, 0.0, trim.pitch, 0.0, 0.0])
    y_rest = np.array([-radius * trim.pitch, 0.0, -g * math.sin(trim.pitch)])
    # the command is the sum of the two wheel commands: those that hold the trim (controllers)
    u_rest = sum(model.spec.structure.wheel_commands(trim.inputs))
    offset = s_rest - Phi @ s_rest - Gamma.ravel() * u_rest - K @ y_rest

    def rows(M):
        return tuple(tuple(float(v) for v in row) for row in np.atleast_2d(M))
    return ObserverDesign(rows(Phi), tuple(float(v) for v in Gamma.ravel()), rows(K), radius,
                          tuple(float(v) for v in offset))


@dataclass
class EstimatorProgram:
    """kind: "complementary" or "kalman"; sensors, state, parameters: symbol lists
    (parameters with values, SI); start, step: assignment lists (start sets the state from the
    first sample, step updates it); updates: [(state symbol, new-value symbol)] written back
    after the step; outputs: {measurement field: symbol} read after the write-back."""
    kind: str
    sensors: list
    state: list
    parameters: list
    start: list
    step: list
    updates: list
    start_updates: list
    outputs: dict


def _sym(name):
    return sp.Symbol(name, real=True)


def estimator_program(kind, period, crossover_hz, wheel_rate_cutoff_hz, kalman=None,
                      observer: ObserverDesign | None = None) -> EstimatorProgram:
    """The estimator of ``kind`` at ``period`` (s) as a program ready to print (``observer``:
    the design of kind "observer", :func:`observer_design`)."""
    s = {n: _sym(n) for n in SENSORS}
    dt, k, a = _sym("dt"), _sym("k_comp"), _sym("rate_alpha")
    params = [(dt, period), (k, complementary_coefficient(period, crossover_hz)),
              (a, low_pass_coefficient(period, wheel_rate_cutoff_hz))]
    pitch, bias = _sym("pitch"), _sym("bias")
    prev_l, prev_r, rate_l, rate_r = (_sym(n) for n in ("phi_left_prev", "phi_right_prev",
                                                         "rate_left", "rate_right"))
    state = [pitch, bias, prev_l, prev_r, rate_l, rate_r]
    # Specific force at rest, tilted forward by alpha: (-g sin alpha, g cos alpha) in body axes.
    pitch_acc = sp.atan2(-s["accel_forward"], s["accel_up"])
    steps = [(_sym("pitch_acc"), pitch_acc)]
    acc = steps[0][0]
    updates = []
    if kind == "observer":
        return _observer_program(s, params, observer, pitch_acc, dt, a,
                                 (prev_l, prev_r, rate_l, rate_r))
    if kind == "complementary":
        new_pitch = _sym("pitch_next")
        steps.append((new_pitch, k * (pitch + s["gyro_pitch"] * dt) + (1 - k) * acc))
        updates.append((pitch, new_pitch))
        rate_out = s["gyro_pitch"]
    elif kind == "kalman":
        kalman = kalman or {}
        qa, qb, ra = _sym("q_angle"), _sym("q_bias"), _sym("r_angle")
        params += [(qa, kalman["q_angle"]), (qb, kalman["q_bias"]), (ra, kalman["r_angle"])]
        p00, p01, p10, p11 = (_sym(n) for n in ("p00", "p01", "p10", "p11"))
        state += [p00, p01, p10, p11]
        rate = s["gyro_pitch"] - bias
        angle_p = pitch + dt * rate
        q00 = p00 + dt * (dt * p11 - p01 - p10 + qa)
        q01, q10, q11 = p01 - dt * p11, p10 - dt * p11, p11 + qb * dt
        names = ["angle_pred", "c00", "c01", "c10", "c11"]
        pred = [_sym(n) for n in names]
        steps += list(zip(pred, [angle_p, q00, q01, q10, q11]))
        ap, c00, c01, c10, c11 = pred
        gain0, gain1, innov = _sym("gain0"), _sym("gain1"), _sym("innovation")
        steps += [(gain0, c00 / (c00 + ra)), (gain1, c10 / (c00 + ra)), (innov, acc - ap)]
        new = {pitch: ap + gain0 * innov, bias: bias + gain1 * innov,
               p00: c00 - gain0 * c00, p01: c01 - gain0 * c01,
               p10: c10 - gain1 * c00, p11: c11 - gain1 * c01}
        for sym, expr in new.items():
            nxt = _sym(f"{sym.name}_next")
            steps.append((nxt, expr))
            updates.append((sym, nxt))
        rate_out = None
    else:
        raise ValueError(f"unknown estimator kind {kind!r}")
    if rate_out is None:
        rate_out = _sym("pitch_rate_est")
        steps.append((rate_out, s["gyro_pitch"] - _sym("bias_next")))
    pitch_next = _sym("pitch_next")
    outputs = {"pitch": pitch, "pitch_rate": rate_out}
    # The encoder difference is the relative rate averaged over the last period; the body's
    # rate added to it must be the same average (the trapezoid of this and the last gyro
    # sample), not this instant's: their half-period mismatch, alpha'' dt / 2, feeds the torque
    # straight back into the measured wheel rate, and SIL showed it alone holding a 0.09 rad
    # p-p cycle on the paper robot with exact sensors (0 with the average: docs/board.md).
    gyro_prev, body_rate = _sym("gyro_prev"), _sym("body_rate")
    state.append(gyro_prev)
    steps.append((body_rate, (s["gyro_pitch"] + gyro_prev) / 2
                  - (_sym("bias_next") if kind == "kalman" else 0)))
    updates.append((gyro_prev, s["gyro_pitch"]))
    for side, prev, rate in (("left", prev_l, rate_l), ("right", prev_r, rate_r)):
        rate_steps, rate_updates, nxt = _encoder_rate(s, side, prev, rate, dt, a)
        # The encoder turns with the body: wheel = encoder + pitch, its rate likewise.
        wheel, wheel_rate = _sym(f"wheel_{side}"), _sym(f"wheel_rate_{side}")
        steps += rate_steps + [(wheel, s[f"phi_{side}"] + pitch_next), (wheel_rate, nxt + body_rate)]
        updates += rate_updates
        outputs[f"phi_{side}"], outputs[f"phi_{side}_dot"] = wheel, wheel_rate
    outputs = {k: outputs[k] for k in OUTPUTS}

    # start: from the first sample, the pitch the accelerometer gives, no bias, wheels at rest.
    start_steps = [(_sym("pitch_start"), pitch_acc)]
    start_updates = [(pitch, start_steps[0][0]), (bias, sp.Integer(0)), (prev_l, s["phi_left"]),
                     (prev_r, s["phi_right"]), (rate_l, sp.Integer(0)), (rate_r, sp.Integer(0))]
    start_updates.append((gyro_prev, s["gyro_pitch"]))
    if kind == "kalman":
        start_updates += [(p00, sp.Integer(0)), (p01, sp.Integer(0)), (p10, sp.Integer(0)),
                          (p11, sp.Integer(0))]
    return _lowered(kind, s, state, params, steps, updates, start_steps, start_updates, outputs)


def _encoder_rate(s, side, prev, rate, dt, a):
    """One encoder's rate relative to the body (rad/s), its difference over the period
    low-passed (y+ = y + a (x - y)): (steps, updates, the new rate's symbol)."""
    raw, nxt = _sym(f"raw_rate_{side}"), _sym(f"rate_{side}_next")
    return ([(raw, (s[f"phi_{side}"] - prev) / dt), (nxt, rate + a * (raw - rate))],
            [(rate, nxt), (prev, s[f"phi_{side}"])], nxt)


def _lowered(kind, s, state, params, steps, updates, start_steps, start_updates, outputs):
    """The program: its assignments lowered (CSE, scheduling) with fresh temporaries."""
    taken = {x.name for x in list(s.values()) + state + [p for p, _ in params]}
    taken |= {x.name for x, _ in steps + start_steps}
    temps = temporaries(taken)
    keep = {v for _, v in updates} | {v for v in outputs.values()}
    step = lower([Assignment(x, e, True) for x, e in steps], temps, keep=keep)
    start = lower([Assignment(x, e, True) for x, e in start_steps], temps, keep=None)
    return EstimatorProgram(kind, [s[n] for n in SENSORS], state, params, start, step,
                            updates, start_updates, outputs)


def _innovations(design, obs, y, steps):
    """Phi with the innovations taken out: where a reading measures a state alone (the
    encoders' mean the position, the gyro the bias beside the rate) and the model leaves that
    state where it is (its column of A a unit vector), Phi's column is the unit vector less
    K's column for the reading, so each row's two terms, Phi_ij s_j and K_ik y_k, are one,
    K_ik (y_k - s_j). Each such reading becomes a local (in ``steps``, and ``y[k]`` the local)
    and the returned Phi has the unit column: 8 multiply-adds fewer a step (1,900 cycles on
    the AVR). A column that is not that to 1e-12 keeps the terms as they are."""
    Phi = [list(row) for row in design.Phi]
    for k, j, name in ((0, 0, "encoder_innovation"), (1, 4, "gyro_innovation")):
        unit = [1 if i == j else 0 for i in range(5)]     # exact: the state itself, or nothing
        if all(abs(Phi[i][j] - (unit[i] - design.K[i][k])) <= 1e-12 for i in range(5)):
            local = _sym(name)
            steps.append((local, y[k] - obs[j]))
            y[k] = local
            for i in range(5):
                Phi[i][j] = unit[i]
    return Phi


def _coefficient(c):
    """A coefficient of the observer's rows: an exact 0 or 1 (int) as such, so x is printed x
    and not 1.0F*x; the design's floats as floats."""
    return sp.Integer(c) if isinstance(c, int) else sp.Float(c)


def _observer_program(s, params, design, pitch_acc, dt, a, encoders):
    """Kind "observer" (:class:`ObserverDesign`): s+ = Phi s + Gamma u + K y, the outputs from
    s+ (the wheels: the model's mean and the encoders' difference, its rate low-passed as in
    the other kinds). ``command``, u, is a state the firmware writes after each step (the sum
    of the wheels' commands, 0 while the motors are off): the program reads it, never writes it."""
    if design is None:
        raise ValueError("the observer needs its design (observer_design)")
    names = ("obs_x", "obs_v", "obs_pitch", "obs_rate", "obs_bias")
    obs = [_sym(n) for n in names]
    command = _sym("command")
    prev_l, prev_r, rate_l, rate_r = encoders
    state = obs + [command, prev_l, prev_r, rate_l, rate_r]
    R = sp.Float(design.radius)
    # the encoders' mean as one local: each row then adds it once, not each wheel's angle
    # (5 multiply-adds fewer a step: 1,300 cycles on the AVR)
    encoder_mean = _sym("encoder_mean")
    y = [encoder_mean, s["gyro_pitch"], s["accel_forward"]]
    steps, updates = [(encoder_mean, R * (s["phi_left"] + s["phi_right"]) / 2)], []
    Phi = _innovations(design, obs, y, steps)
    nxt = [_sym(f"{n}_next") for n in names]
    for i in range(5):
        expr = sum(_coefficient(Phi[i][j]) * obs[j] for j in range(5))
        expr += sp.Float(design.Gamma[i]) * command
        expr += sum(sp.Float(design.K[i][k]) * y[k] for k in range(3))
        if design.offset[i]:
            expr += sp.Float(design.offset[i])
        steps.append((nxt[i], expr))
        updates.append((obs[i], nxt[i]))
    rates = {}
    for side, prev, rate in (("left", prev_l, rate_l), ("right", prev_r, rate_r)):
        rate_steps, rate_updates, rates[side] = _encoder_rate(s, side, prev, rate, dt, a)
        steps += rate_steps
        updates += rate_updates
    half, half_rate = _sym("wheel_half_difference"), _sym("wheel_half_difference_rate")
    mean, mean_rate = _sym("wheel_mean"), _sym("wheel_mean_rate")
    steps += [(half, (s["phi_left"] - s["phi_right"]) / 2),
              (half_rate, (rates["left"] - rates["right"]) / 2),
              (mean, nxt[0] / R), (mean_rate, nxt[1] / R)]
    outputs = {"phi_left": _sym("wheel_left"), "phi_right": _sym("wheel_right"),
               "phi_left_dot": _sym("wheel_rate_left"), "phi_right_dot": _sym("wheel_rate_right"),
               "pitch": nxt[2], "pitch_rate": nxt[3]}
    steps += [(outputs["phi_left"], mean + half), (outputs["phi_right"], mean - half),
              (outputs["phi_left_dot"], mean_rate + half_rate),
              (outputs["phi_right_dot"], mean_rate - half_rate)]
    # start: at rest, the pitch the accelerometer gives
    start_steps = [(_sym("pitch_start"), pitch_acc)]
    p0 = start_steps[0][0]
    start_updates = [(obs[0], R * ((s["phi_left"] + s["phi_right"]) / 2 + p0)),
                     (obs[1], sp.Integer(0)), (obs[2], p0), (obs[3], sp.Integer(0)),
                     (obs[4], sp.Integer(0)), (command, sp.Integer(0)),
                     (prev_l, s["phi_left"]), (prev_r, s["phi_right"]),
                     (rate_l, sp.Integer(0)), (rate_r, sp.Integer(0))]
    return _lowered("observer", s, state, params, steps, updates, start_steps, start_updates,
                    outputs)


class EstimatorCPrinter(Float32CPrinter):
    """The controller's float32 C printer plus atan2 (twsb_atan2f: codegen.fastatan2)."""

    def _print(self, expr, **kwargs):
        if isinstance(expr, sp.atan2):
            return self._call("twsb_atan2f", *expr.args)
        return super()._print(expr, **kwargs)


class EstimatorPythonPrinter(Float32PythonPrinter):
    """The controller's float32 Python printer plus atan2 (twsb_atan2f, the C's ported)."""

    def _print(self, expr, **kwargs):
        if isinstance(expr, sp.atan2):
            return self._call("twsb_atan2f", *expr.args)
        return super()._print(expr, **kwargs)
