"""The linear form of a control law at upright, and cascade gains from linear designs.

:class:`LawJacobian` differentiates a controllers.ControlLaw (through ControlLaw.to_casadi) at
zero error, cut at its pitch reference; :func:`linear_feedback` writes the result as a
:class:`LinearFeedback` on the full state and on z = [x, v, pitch, pitch_rate] (a law's linear
form is u = K x). Also owned here: ANPD's band gains, the reduced closed-loop matrices, the map
from a linear state feedback to the cascade's PD gains (:func:`cascade_form`) and the gain
helpers examples/design_gains.py uses (:func:`cascade_gains_from_lqr`,
:func:`anpd_gains_from_linear`).
"""

from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np

from .. import laws
from ..errors import TwsbError
from ..model import Model
from ..numeric import NumericModel
from .linear import (Linearisation, command_weight_scale, discretise, linear_model,
                     reduced_linearisation, reduction)

__all__ = ["discrete_lqr", "cascade_gains_from_lqr", "compensation_gains", "anpd_gains_from_linear", "cascade_form", "LawJacobian",
           "LinearFeedback", "measurement_map", "linear_feedback", "band_gains",
           "closed_loop_matrices", "sampled_closed_loops", "sampled_gains"]


def discrete_lqr(Ad, Bd, Q, R):
    """K of u = -K x minimising sum x'Q x + u'R u for x+ = Ad x + Bd u: python-control's dlqr
    without its import (2 s; `tune` seeds its population with this), the same operations as
    its scipy path (solve_discrete_are with a zero cross weight, then solve), so the same bits
    (tests/test_analysis.py compares them)."""
    from scipy.linalg import solve, solve_discrete_are
    Ad, Bd = np.array(Ad, ndmin=2, dtype=float), np.array(Bd, ndmin=2, dtype=float)
    Q, R = np.array(Q, ndmin=2, dtype=float), np.array(R, ndmin=2, dtype=float)
    N = np.zeros((Q.shape[0], R.shape[1]))
    X = solve_discrete_are(Ad, Bd, Q, R, e=None, s=N)
    return solve(Bd.T @ X @ Bd + R, Bd.T @ X @ Ad + N.T)


def cascade_gains_from_lqr(model: Model, period: float, q=(100.0, 1.0, 10.0, 0.1), r=10.0,
                           compensation=None):
    """Linear cascade gains (kp1, kd1, kp2, kd2), SI, from a discrete LQR at ``period`` (s).

    q weighs [x, v, pitch, pitch_rate], r the robot's own inputs (their sum, u_l + u_r, or the one
    input of a one-input robot: linear.command_weight_scale). compensation: the linear form of
    the law's model terms (:func:`compensation_gains`), which the law adds to its PD terms; the
    PD part then gets the LQR's gains less it, so that the whole law's linear form is the LQR's.
    Raises TwsbError when that feedback cannot be written as the cascade (a gain of the wrong sign).
    """
    Ad, Bd = discretise(*reduced_linearisation(model), period)
    s = command_weight_scale(reduction(model)[1])
    k = -discrete_lqr(Ad, Bd, np.diag(q), np.atleast_2d(r * s * s)).ravel()
    if compensation is not None:
        k = k - np.asarray(compensation, float).ravel()
    gains = cascade_form(k)
    if gains is None:
        raise TwsbError(f"the LQR feedback {k.round(4).tolist()} has no cascade form with positive gains")
    return gains


def compensation_gains(model: Model, controller):
    """k_ff of u_c = k_ff . z: the linear form at upright, on z = [x, v, pitch, pitch_rate], of
    the model compensation ``controller``'s law adds to its PD terms (ANPD's eq. (24); zeros for
    a law without one). It needs no gains: it is the law's linear form with its four gains 0.

    On a torque-driven robot whose motors do not act on the pitch it is zero; on a voltage-driven
    one it cancels the back-EMF's damping of the wheel rate and maps gravity's pitch torque onto
    the wheels (the motor torque acts between wheel and body), so a design that left it out
    would not be the law's linear form (docs/robot-spec.md, "Starting gains").
    """
    if not laws.get(controller.law).compensation:
        return np.zeros(4)
    lin = linear_model(model, controller.period, NumericModel(model))
    jac = LawJacobian.of(model, controller)
    return linear_feedback(lin, jac, jac.cp(kp1=0.0, kd1=0.0, kp2=0.0, kd2=0.0)).K.ravel()


def anpd_gains_from_linear(linear: dict, c1: float, c2: float, delta1: float, delta2: float):
    """ANPD gains whose threshold band reproduces ``linear``: k = k_lin delta^(1 - c) (the
    band seed of twsbgen.laws.seeds)."""
    from ..laws.seeds import band_gains
    return band_gains(linear, c1, c2, delta1, delta2)


def cascade_form(k):
    """The cascade PD gains of a linear feedback u = k . z (SI), or None without a positive form."""
    k = np.asarray(k, float).ravel()[:4]
    if k[2] <= 0 or min(k) < 0:
        return None
    return {"kp1": k[0] / k[2], "kd1": k[1] / k[2], "kp2": k[2], "kd2": k[3]}


_JACOBIANS = {}     # id(model) -> {controller: LawJacobian}, while the model lives: LawJacobian.of


class LawJacobian:
    """d(torques)/d(measurement), split at the pitch reference, of a ControlLaw at upright.

    The law is cut at its pitch_ref step: ``pitch_ref_in`` is what the inner loop uses, and
    ``pitch_ref`` what the outer loop computes. At the operating point (measurement 0,
    reference 0) the CasADi derivative of the law gives, as functions of the control-parameter
    vector cp (in law.parameters order):

    - inner (m x 6): d torques / d measurement, pitch_ref_in held;
    - inner_ref (m x 1): d torques / d pitch_ref_in;
    - outer (1 x 6): d pitch_ref / d measurement.

    Unit scales and output_scale are inside the law, so the linear form respects them. The
    Piecewise terms of ANPD select their band branch at zero error.
    """

    @classmethod
    def of(cls, model: Model, controller) -> "LawJacobian":
        """The LawJacobian of ``model`` and ``controller``, made once per pair while the model
        lives (tune's margins and its LQR seed ask for the same law; building it takes SymPy
        some 0.1 s, and its mapped calls are kept inside it)."""
        kept = _JACOBIANS.get(id(model))
        if kept is None:        # (a Model is no dict key: its fields are SymPy matrices)
            kept = _JACOBIANS[id(model)] = {}
            weakref.finalize(model, _JACOBIANS.pop, id(model), None)
        if controller not in kept:
            kept[controller] = cls(model, controller)
        return kept[controller]

    def __init__(self, model: Model, controller):
        import casadi as ca

        from ..controllers import build_law
        self.law = build_law(model, controller)
        law = self.law
        meas = ca.SX.sym("meas", 6)
        ref = ca.SX.sym("ref", 3)
        cp = ca.SX.sym("cp", len(law.parameters))
        r_in = ca.SX.sym("pitch_ref_in")
        out = law.to_casadi([meas[i] for i in range(6)], [ref[i] for i in range(3)],
                            [cp[i] for i in range(cp.numel())], pitch_ref_in=r_in,
                            state=law.rest_state)
        out_ref = out["pitch_ref"]
        tau = ca.vertcat(out["torque_left"], out["torque_right"])
        self.names = [s.name for s in law.parameter_symbols]
        self.cp0 = np.array(law.parameter_values, float)
        self.function = ca.Function(
            "law_jacobian", [meas, ref, cp, r_in],
            [tau, out_ref, ca.jacobian(tau, meas), ca.jacobian(tau, r_in), ca.jacobian(out_ref, meas)],
            ["meas", "ref", "cp", "pitch_ref_in"], ["tau", "pitch_ref", "inner", "inner_ref", "outer"])

    def cp(self, **overrides):
        values = dict(zip(self.names, self.cp0))
        values.update(overrides)
        return np.array([values[k] for k in self.names], float)

    @property
    def rest_measurement(self):
        """The law's measurement at the robot's trim: 0 but the pitch (law.trim_pitch, rad)."""
        meas = np.zeros(6)
        meas[4] = self.law.trim_pitch
        return meas

    def at_upright(self, cp=None):
        """(tau0, pitch_ref0, inner, inner_ref, outer) at the trim (:attr:`rest_measurement`;
        measurement 0 for a robot balanced upright), reference 0."""
        cp = self.cp0 if cp is None else np.asarray(cp, float)
        meas = self.rest_measurement
        pr0 = float(self.function(meas, np.zeros(3), cp, 0.0)[1])
        out = self.function(meas, np.zeros(3), cp, pr0)
        return tuple(np.atleast_2d(np.asarray(o, float)) for o in out)

    def at_upright_sets(self, cp_sets):
        """:meth:`at_upright` of each row of cp_sets (B x ncp) in one mapped call per step:
        arrays (B, rows, cols) of the same values (the map evaluates each column as a call)."""
        import casadi as ca

        from ..numeric import BufferedFunction
        cp_sets = np.atleast_2d(np.asarray(cp_sets, float))
        count = len(cp_sets)
        cache = self.__dict__.setdefault("_maps", {})
        if count not in cache:     # numpy in and out through a buffer (the Jacobians densified)
            f = self.function.map(count)
            args = [ca.MX.sym(f.name_in(i), f.size1_in(i), f.size2_in(i)) for i in range(f.n_in())]
            cache[count] = BufferedFunction(ca.Function("law_jacobians", args,
                                                        [ca.densify(o) for o in f(*args)]))
        f = cache[count]
        meas, ref = np.repeat(self.rest_measurement[:, None], count, axis=1), np.zeros((3, count))
        pr0 = f(meas, ref, cp_sets.T, np.zeros((1, count)))[1]
        out = f(meas, ref, cp_sets.T, pr0)
        # a mapped output is the B per-call results side by side: rows x (B cols)
        return tuple(o.reshape(o.shape[0], count, -1).transpose(1, 0, 2) for o in out)


@dataclass
class LinearFeedback:
    """The linear form of a law at upright (zero reference).

    K_full (m x 2n): torques = K_full x on the full state. On z (common command u_c = sum of
    the wheel torques): K (1 x 4) with u_c = K z, split at the pitch reference into
    outer (1 x 4, pitch_ref = outer z), inner (1 x 4, pitch_ref held) and inner_ref (scalar),
    so K = inner + inner_ref * outer. differential: max |d(tau_l - tau_r)/dx| (0 when the law
    does not act on the differential wheel mode); residual: max |k_x - K T| (0 when the law
    sees the state only through z).
    """
    name: str
    K_full: np.ndarray
    K: np.ndarray
    outer: np.ndarray
    inner: np.ndarray
    inner_ref: float
    differential: float
    residual: float
    gains: dict = field(default_factory=dict)

    @property
    def cascade(self):
        return cascade_form(self.K)


def measurement_map(lin: Linearisation):
    """Cm (6 x 2n): the law's measurement [phi_l, phi_r, phi_l_dot, phi_r_dot, pitch, pitch_rate] = Cm x."""
    n = lin.n
    Cm = np.zeros((6, 2 * n))
    for row, col in enumerate(lin.structure.measurement_indices):
        Cm[row, col] = 1
    return Cm


def linear_feedback(lin: Linearisation, jac: LawJacobian, cp=None, name="") -> LinearFeedback:
    """The linear form of the law behind ``jac`` with control parameters ``cp`` (see LinearFeedback)."""
    tau0, _, inner, inner_ref, outer = jac.at_upright(cp)
    K_full, k_x, K = _upright_gains(lin, jac, tau0, inner, inner_ref, outer)
    Cm, Tpinv = measurement_map(lin), lin.T_pinv
    total = np.ones((1, K_full.shape[0]))
    outer_z = outer @ Cm @ Tpinv
    inner_z = total @ inner @ Cm @ Tpinv
    diff = np.array([[1.0, -1.0]]) @ K_full
    values = dict(zip(jac.names, jac.cp0 if cp is None else cp))
    gains = {k: float(values[k]) for k in ("kp1", "kd1", "kp2", "kd2")}
    return LinearFeedback(name, K_full, K, outer_z, inner_z, float((total @ inner_ref).item()),
                          float(np.max(np.abs(diff))), float(np.max(np.abs(k_x - K @ lin.T))), gains)


def band_gains(controller):
    """ANPD's gains inside its threshold band: k delta^(c-1) (kp with c1, delta1; kd with c2, delta2)."""
    c = controller
    return {"kp1": c.kp1 * c.delta1 ** (c.c1 - 1), "kd1": c.kd1 * c.delta2 ** (c.c2 - 1),
            "kp2": c.kp2 * c.delta1 ** (c.c1 - 1), "kd2": c.kd2 * c.delta2 ** (c.c2 - 1)}


def sampled_closed_loops(lin: Linearisation, jac: LawJacobian, cp_sets):
    """Ard + Brd K (B x 4 x 4) for each row of cp_sets (B x ncp): closed_loop_matrices(lin,
    linear_feedback(lin, jac, cp))[1] of every set at once, the same operations on stacked
    arrays (TwsbError, as linear_feedback, when a set's law is not at equilibrium at upright)."""
    return lin.Ard + lin.Brd @ sampled_gains(lin, jac, cp_sets)


def sampled_gains(lin: Linearisation, jac: LawJacobian, cp_sets):
    """K (B x 1 x 4) of u_c = K z for each row of cp_sets: linear_feedback(lin, jac, cp).K of
    every set at once (TwsbError when a set's law is not at equilibrium at upright)."""
    tau0, _, inner, inner_ref, outer = jac.at_upright_sets(cp_sets)
    return _upright_gains(lin, jac, tau0, inner, inner_ref, outer)[2]


def _upright_gains(lin: Linearisation, jac: LawJacobian, tau0, inner, inner_ref, outer):
    """(K_full, k_x, K) from the law's Jacobians at upright (at_upright's arrays, or
    at_upright_sets' stacked ones: the same operations on a leading axis of sets); TwsbError
    when a set's torques at upright do not vanish."""
    scale = np.maximum(1.0, np.max(np.abs(inner), axis=(-2, -1)))
    hold = np.reshape(jac.law.hold, (2, 1))
    off = np.max(np.abs(tau0 - hold), axis=(-2, -1)) > 1e-9 * scale
    if np.any(off):
        bad = tau0[np.argmax(off)] if tau0.ndim == 3 else tau0
        raise TwsbError(f"the {jac.law.law} law gives torques {bad.ravel().round(6).tolist()} at "
                        f"the trim with zero error, not the holding {list(jac.law.hold)}: the "
                        "trim is not an equilibrium of the closed loop")
    K_full = (inner + inner_ref @ outer) @ measurement_map(lin)
    k_x = np.ones((1, K_full.shape[-2])) @ K_full
    return K_full, k_x, k_x @ lin.T_pinv


def closed_loop_matrices(lin: Linearisation, fb: LinearFeedback):
    """(Ar + Br K, Ard + Brd K): the reduced closed loop, continuous and sampled."""
    return lin.Ar + lin.Br @ fb.K, lin.Ard + lin.Brd @ fb.K
