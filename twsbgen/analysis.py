"""Linearised analysis at the upright equilibrium, and gain design on the linearisation.

States of the full linearisation: x = [q, q'] of the robot description; inputs u.
The cascade of controllers.py sees the reduced state z = [x, v, pitch, pitch_rate] (m, m/s,
rad, rad/s) and one common wheel command (each wheel gets half), so a linear state feedback
u = k . z maps one-to-one onto PD gains: kp2 = k_pitch, kd2 = k_rate, kp1 = k_x / kp2,
kd1 = k_v / kp2 (all SI; see docs/controller.md).
"""

from __future__ import annotations

import numpy as np

from .errors import TwsbError
from .model import Model
from .numeric import NumericModel


def upright_linearisation(model: Model, numeric: NumericModel | None = None):
    """A (2n x 2n) and B (2n x m) of x' = f(x, u) at x = 0, u = 0, xi = 0 (exact CasADi Jacobians)."""
    nm = numeric or NumericModel(model)
    x0 = np.zeros(2 * nm.n)
    residual = np.asarray(nm.dynamics(x0, np.zeros(nm.m), np.zeros(nm.k), nm.p0)).ravel()
    if np.max(np.abs(residual)) > 1e-9:
        raise TwsbError(f"{model.spec.path}: the upright state q = 0 is not an equilibrium "
                        f"(x' = {np.round(residual, 6).tolist()})")
    A, B = nm.jacobians(x0, np.zeros(nm.m), np.zeros(nm.k), nm.p0)
    return np.asarray(A), np.asarray(B)


def reduction(model: Model):
    """T (4 x 2n) with z = T x = [x, v, pitch, pitch_rate], and S (m x 1) splitting the common command."""
    spec = model.spec
    n = len(spec.coordinates)
    index = {c.name: i for i, c in enumerate(spec.coordinates)}
    il, ir, ia = (index[spec.roles[r]] for r in ("left_wheel", "right_wheel", "pitch"))
    R = spec.parameter_values[spec.roles["wheel_radius"]]
    T = np.zeros((4, 2 * n))
    T[0, il] = T[0, ir] = R / 2
    T[1, n + il] = T[1, n + ir] = R / 2
    T[2, ia] = 1
    T[3, n + ia] = 1
    return T, np.array([[0.5], [0.5]])


def reduced_linearisation(model: Model):
    """Ar (4 x 4), Br (4 x 1) on z = [x, v, pitch, pitch_rate] with the common wheel command."""
    A, B = upright_linearisation(model)
    T, S = reduction(model)
    return T @ A @ np.linalg.pinv(T), T @ B @ S


def cascade_gains_from_lqr(model: Model, period: float, q=(100.0, 1.0, 10.0, 0.1), r=10.0):
    """Linear cascade gains (kp1, kd1, kp2, kd2), SI, from a discrete LQR at ``period`` (s).

    q weighs [x, v, pitch, pitch_rate], r the common command. Raises TwsbError when the LQR
    feedback cannot be written as the cascade (a gain of the wrong sign).
    """
    import control
    Ar, Br = reduced_linearisation(model)
    sysd = control.c2d(control.ss(Ar, Br, np.eye(4), np.zeros((4, 1))), period)
    K, _, _ = control.dlqr(sysd.A, sysd.B, np.diag(q), np.atleast_2d(r))
    k = -np.asarray(K).ravel()
    if k[2] <= 0 or min(k) < 0:
        raise TwsbError(f"the LQR feedback {k.round(4).tolist()} has no cascade form with positive gains")
    return {"kp1": k[0] / k[2], "kd1": k[1] / k[2], "kp2": k[2], "kd2": k[3]}


def anpd_gains_from_linear(linear: dict, c1: float, c2: float, delta1: float, delta2: float):
    """ANPD gains whose threshold band reproduces ``linear``: k = k_lin delta^(1 - c)."""
    return {"kp1": linear["kp1"] * delta1 ** (1 - c1), "kd1": linear["kd1"] * delta2 ** (1 - c2),
            "kp2": linear["kp2"] * delta1 ** (1 - c1), "kd2": linear["kd2"] * delta2 ** (1 - c2)}
