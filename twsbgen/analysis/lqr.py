"""The LQR baseline: its weights, its design on the reduced linearisation, and its simulation.

:class:`LQRWeights` and :func:`load_lqr_weights` / :func:`parse_weights` read the weights
(TOML file, command line); :func:`lqr_design` runs python-control's continuous ``lqr`` on
z = [x, v, pitch, pitch_rate] (optionally with the integral of the position error, through
``lqr``'s ``integral_action``), written u_c = -K z as python-control does; and
:func:`state_feedback_loop` runs that gain on the nonlinear plant as a simulate.ClosedLoop;
:func:`lqr_controller` is the controller of the ``lqr`` law (twsbgen.laws.lqr): the discrete
design at the control period as the clamped cascade's gains.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import TwsbError
from ..model import Model
from .feedback import cascade_form, cascade_gains_from_lqr
from .linear import REDUCED_STATES, Linearisation, command_weight_scale, discretise

__all__ = ["LQRDesign", "lqr_design", "LQRWeights", "load_lqr_weights", "parse_weights",
           "state_feedback_loop", "lqr_controller", "controller_as"]

POSITION = np.array([[1.0, 0.0, 0.0, 0.0]])     # x = POSITION z: the state an integral LQR integrates


@dataclass
class LQRDesign:
    """Continuous LQR on z (optionally with the integral of the position error as a 5th state).

    u_c = -K [z, int (x - x_ref) dt] (u_c the sum of the law's two wheel commands); Q the state
    weights, R the input weight r on the robot's own inputs written on u_c (r s^2,
    linear.command_weight_scale); P the Riccati solution; A, B the (augmented) model, Ad, Bd its
    zero-order hold at the period; S (m x 1) the robot's inputs u = S u_c, so that
    :attr:`K_inputs` is the gain on each declared input.
    """
    states: list
    Q: np.ndarray
    R: np.ndarray
    K: np.ndarray
    P: np.ndarray
    A: np.ndarray
    B: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    integral: bool
    S: np.ndarray | None = None

    @property
    def K_inputs(self):
        """(m x states): u = -K_inputs [z, ...] on the robot's declared inputs (each wheel's row
        where there are two, the one input's otherwise)."""
        return self.K if self.S is None else self.S @ self.K

    @property
    def riccati_residual(self):
        """max |A'P + PA - P B R^-1 B' P + Q| and max |K - R^-1 B' P|."""
        A, B, P, Q, R = self.A, self.B, self.P, self.Q, self.R
        care = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q
        gain = self.K - np.linalg.solve(R, B.T @ P)
        return float(np.max(np.abs(care))), float(np.max(np.abs(gain)))

    @property
    def cascade(self):
        return None if self.integral else cascade_form(-self.K)


def lqr_design(lin: Linearisation, q=(100.0, 1.0, 10.0, 0.1), r=10.0, integral=False) -> LQRDesign:
    """python-control ``lqr`` on the reduced linearisation; q has 4 weights, or 5 with ``integral``.

    With ``integral`` and 4 weights, the integral of the position error gets weight q[0].
    """
    import control
    q = [float(v) for v in q]
    expected = 5 if integral else 4
    if integral and len(q) == 4:
        q = q + [q[0]]
    if len(q) != expected:
        raise TwsbError(f"LQR weights: expected {expected} values for "
                        f"[{', '.join(REDUCED_STATES + (('int_x',) if integral else ()))}], got {len(q)}")
    if min(q) < 0 or not all(map(math.isfinite, q)):
        raise TwsbError(f"LQR weights must be finite and >= 0, got {q}")
    if not (math.isfinite(r) and r > 0):
        raise TwsbError(f"LQR input weight r must be a positive number, got {r}")
    A, B, states = lin.Ar, lin.Br, list(REDUCED_STATES)
    # r weighs the robot's own inputs (their sum), not the law's sum of two wheel commands: the
    # same on two inputs (s = 1), r / 4 on u_c for one input (u = u_c / 2)
    s = command_weight_scale(lin.S)
    Q, R = np.diag(q), np.atleast_2d(float(r) * s * s)
    try:
        if integral:
            # python-control appends int (POSITION z) dt to the state itself: the same K and P
            # as augmenting (A, B) by hand, bit for bit on both example robots.
            plant = control.ss(A, B, np.eye(4), np.zeros((4, 1)))
            K, P, _ = control.lqr(plant, Q, R, integral_action=POSITION)
        else:
            K, P, _ = control.lqr(A, B, Q, R)
    except Exception as exc:     # slycot / scipy raise several types for a non-stabilisable pair
        raise TwsbError(f"LQR design failed for q = {q}, r = {r}: {exc}") from None
    if integral:
        # The augmented model K acts on, kept for the sampled loop and the Riccati residual.
        A = np.block([[A, np.zeros((4, 1))], [POSITION, np.zeros((1, 1))]])
        B = np.vstack([B, [[0.0]]])
        states.append("int_x")
    Ad, Bd = discretise(A, B, lin.period)
    return LQRDesign(states, Q, R, np.asarray(K), np.asarray(P), A, B, Ad, Bd, integral, lin.S)


@dataclass(frozen=True)
class LQRWeights:
    """LQR weights: q on [x, v, pitch, pitch_rate] (and the integral of x with ``integral``), r on
    the robot's own inputs (their sum: u_l + u_r, or the one input)."""
    q: tuple = (100.0, 1.0, 10.0, 0.1)
    r: float = 10.0
    integral: bool = False


def load_lqr_weights(path, q=None, r=None, integral=None) -> LQRWeights:
    """LQR weights from a TOML file (keys q = [...], r = ..., integral = true|false), with the
    command line's values (when not None) taking precedence."""
    from pathlib import Path

    from ..errors import SpecError
    from ..spec import number, read_toml
    data = {}
    if path is not None:
        path = Path(path)
        data, _ = read_toml(path)
        for key in data:
            if key not in ("q", "r", "integral", "description"):
                raise SpecError(path, key, "unknown key (q, r, integral)")
        if "q" in data:
            if not isinstance(data["q"], list):
                raise SpecError(path, "q", "expected a list of numbers")
            data["q"] = [number(v, path, "q") for v in data["q"]]
        if "r" in data:
            data["r"] = number(data["r"], path, "r")
        if "integral" in data and not isinstance(data["integral"], bool):
            raise SpecError(path, "integral", "expected true or false")
    base = LQRWeights()
    return LQRWeights(
        q=tuple(float(v) for v in (q if q is not None else data.get("q", base.q))),
        r=float(r if r is not None else data.get("r", base.r)),
        integral=bool(integral if integral is not None else data.get("integral", base.integral)))


def parse_weights(text):
    """"q1,q2,q3,q4" -> (q1, q2, q3, q4) as floats; TwsbError on anything else."""
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise TwsbError(f"--lqr-q: expected comma-separated numbers, got '{text}'") from None
    return values


def state_feedback_loop(model: Model, controller, gain, integral=False):
    """A simulate.ClosedLoop running u_c = -gain [z - z_ref, int (x - x_ref)] instead of the cascade.

    Same plant, scenarios, measurement noise, guards (fall cut-off latched, each wheel clamped to
    +-torque_limit, each gets u_c / 2) and RK4 substeps as the cascade. z_ref = [x_ref, v_ref, 0, 0];
    the integral of the measured position error is accumulated at each sample (rectangle rule)
    and carried as an extra state. pitch_ref is reported as 0.
    """
    from ..simulate import ClosedLoop

    class StateFeedbackLoop(ClosedLoop):
        # The cascade's plant, guards, delays and scenarios; only the law differs.
        law_states = 1 if integral else 0
        state_holds_when_off = False     # its integral runs on through a cut, as it always has

        def law_outputs(self, measured, ref, cp, state):
            K = np.asarray(gain, float).ravel()
            R = self.model.spec.wheel_radius
            z = [R * (measured[0] + measured[1]) / 2 - ref[0],
                 R * (measured[2] + measured[3]) / 2 - ref[1], measured[4], measured[5]]
            if integral:
                z.append(state[0])
            u_c = 0
            for k_i, z_i in zip(K, z):
                u_c = u_c - float(k_i) * z_i
            # rectangle rule on the measured position error
            next_state = state + self.controller.period * z[0] if integral else state
            return u_c / 2, u_c / 2, 0, next_state

    return StateFeedbackLoop(model, controller.replace(law="pd"))


def lqr_controller(model: Model, controller, weights: LQRWeights = LQRWeights()):
    """``controller`` as the ``lqr`` law: its limits (torque_limit per wheel, N m; the
    pitch_ref_limit clamp and fall_limit, rad), period and integration step kept, its gains
    replaced by the cascade form of the discrete LQR at its period (cascade_gains_from_lqr:
    kp1 rad/m, kd1 rad s/m, kp2 N m/rad, kd2 N m s/rad), its units SI (the gains are), its
    exponents c1 = c2 = 1 (its terms are linear; an ANPD file's 0.5 would only mislead a table).

    The one source of the law's gains: simulate's comparison, tune's reference scales and
    examples/lqr_gains.toml all take them from here. ``weights``: q on [x, v, pitch,
    pitch_rate], r on the robot's own inputs; without integral action (the cascade has none).
    TwsbError when the design has no cascade form with positive gains. The gains are rounded to
    10 significant digits: the Riccati solution's last bits depend on the processor's BLAS
    kernels (OpenBLAS picks them per CPU), and a chaotic run of the law would carry them into
    tune's reference scales; rounded, every machine runs the same gains.
    """
    if weights.integral:
        raise TwsbError("the lqr law's cascade has no integral state: use weights without integral")
    gains = cascade_gains_from_lqr(model, controller.period, weights.q, weights.r)
    return controller.replace(law="lqr", position_unit="m", angle_unit="rad", output_scale=1.0,
                              c1=1.0, c2=1.0, **{k: float(f"{v:.10g}") for k, v in gains.items()})


def controller_as(model: Model, controller, law: str):
    """``controller`` run as law ``law``: its own gains (controller.replace(law=law)), except
    for a law whose gains are a design's (Law.design: lqr) when ``controller`` is another
    law's, which runs with the design's gains on ``model`` (:func:`lqr_controller`), its
    limits and period kept. A controller of law ``law`` runs as it is.
    """
    from ..laws import get
    if controller.law == law:
        return controller
    if not get(law).design:
        return controller.replace(law=law)
    if law != "lqr":
        raise TwsbError(f"law {law}: no design computes its gains here ({get(law).design})")
    return lqr_controller(model, controller)
