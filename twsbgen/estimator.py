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
           "EstimatorPythonPrinter", "complementary_coefficient"]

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


def estimator_program(kind, period, crossover_hz, wheel_rate_cutoff_hz, kalman=None) -> EstimatorProgram:
    """The estimator of ``kind`` at ``period`` (s) as a program ready to print."""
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
        raw = _sym(f"raw_rate_{side}")
        nxt = _sym(f"rate_{side}_next")
        # The encoder turns with the body: wheel = encoder + pitch, its rate likewise.
        wheel, wheel_rate = _sym(f"wheel_{side}"), _sym(f"wheel_rate_{side}")
        steps += [(raw, (s[f"phi_{side}"] - prev) / dt), (nxt, rate + a * (raw - rate)),
                  (wheel, s[f"phi_{side}"] + pitch_next), (wheel_rate, nxt + body_rate)]
        updates += [(rate, nxt), (prev, s[f"phi_{side}"])]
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
    taken = {x.name for x in list(s.values()) + state + [p for p, _ in params]}
    taken |= {x.name for x, _ in steps + start_steps}
    temps = temporaries(taken)
    keep = {v for _, v in updates} | {v for v in outputs.values()}
    step = lower([Assignment(x, e, True) for x, e in steps], temps, keep=keep)
    start = lower([Assignment(x, e, True) for x, e in start_steps], temps, keep=None)
    return EstimatorProgram(kind, [s[n] for n in SENSORS], state, params, start, step,
                            updates, start_updates, outputs)


class EstimatorCPrinter(Float32CPrinter):
    """The controller's float32 C printer plus atan2 (atan2f)."""

    def _print(self, expr, **kwargs):
        if isinstance(expr, sp.atan2):
            return self._call("atan2f", *expr.args)
        return super()._print(expr, **kwargs)


class EstimatorPythonPrinter(Float32PythonPrinter):
    """The controller's float32 Python printer plus atan2 (np.arctan2)."""

    def _print(self, expr, **kwargs):
        if isinstance(expr, sp.atan2):
            return self._call("np.arctan2", *expr.args)
        return super()._print(expr, **kwargs)
