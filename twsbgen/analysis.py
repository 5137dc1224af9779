"""Linearised analysis at the upright equilibrium, gain design on the linearisation, and the
Lyapunov conditions of the paper's Theorem 1 (`twsbgen analyze`; docs/analysis.md).

States of the full linearisation: x = [q, q'] of the robot description; inputs u.
The cascade of controllers.py sees the reduced state z = [x, v, pitch, pitch_rate] (m, m/s,
rad, rad/s) and one common wheel command (each wheel gets half), so a linear state feedback
u = k . z maps one-to-one onto PD gains: kp2 = k_pitch, kd2 = k_rate, kp1 = k_x / kp2,
kd1 = k_v / kp2 (all SI; see docs/controller.md).

Sign conventions: a law's linear form is written u = K x (torques, robot input units); the LQR
of python-control is written u = -K z. Continuous poles are in rad/s; discrete poles are the
eigenvalues of the sampled loop at the control period (zero-order hold, the command computed at
the sample and held, as simulate.ClosedLoop runs it).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from .errors import TwsbError
from .model import Model
from .numeric import NumericModel

REDUCED_STATES = ("x", "v", "pitch", "pitch_rate")
REDUCED_UNITS = ("m", "m/s", "rad", "rad/s")
COMMON_INPUT = "u_common"
LAWS = ("pd", "anpd_band", "lqr")
GAIN_LIMIT = 1e6                # loop-gain factors beyond this (120 dB) count as an infinite margin
STABILITY_TOLERANCE = 1e-9      # a pole with Re s > -tol (or |z| > 1 - tol) is not asymptotically stable


def upright_linearisation(model: Model, numeric: NumericModel | None = None):
    """A (2n x 2n) and B (2n x m) of x' = f(x, u) at x = 0, u = 0, xi = 0 (exact CasADi Jacobians).

    Raises TwsbError when q = 0, q' = 0, u = 0 is not an equilibrium of the robot description.
    """
    nm = numeric or NumericModel(model)
    x0 = np.zeros(2 * nm.n)
    residual = np.asarray(nm.dynamics(x0, np.zeros(nm.m), np.zeros(nm.k), nm.p0)).ravel()
    if np.max(np.abs(residual)) > 1e-9:
        raise TwsbError(f"{model.spec.path}: the upright state q = 0 is not an equilibrium "
                        f"(x' = {np.round(residual, 6).tolist()} at q = 0, q' = 0, u = 0), so there "
                        "is no upright operating point to linearise about")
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


def cascade_form(k):
    """The cascade PD gains of a linear feedback u = k . z (SI), or None without a positive form."""
    k = np.asarray(k, float).ravel()[:4]
    if k[2] <= 0 or min(k) < 0:
        return None
    return {"kp1": k[0] / k[2], "kd1": k[1] / k[2], "kp2": k[2], "kd2": k[3]}


# --- the upright linearisation ---------------------------------------------------------------

def discretise(A, B, period):
    """Zero-order-hold discretisation (python-control c2d): Ad = e^(A T), Bd = int_0^T e^(A s) ds B."""
    import control
    A, B = np.atleast_2d(A), np.atleast_2d(B)
    sysd = control.c2d(control.ss(A, B, np.eye(len(A)), np.zeros((len(A), B.shape[1]))), period, "zoh")
    return np.asarray(sysd.A), np.asarray(sysd.B)


@dataclass
class Linearisation:
    """The upright linearisation of a robot, full and reduced, continuous and at ``period`` (s).

    Full: x' = A x + B u, x = [q, q'] (2n), u the robot inputs (m). Reduced: z' = Ar z + Br u_c
    with z = T x = [x, v, pitch, pitch_rate] and u = S u_c (each wheel gets half of u_c).
    A_fd, B_fd: python-control's finite-difference ``linearize`` of the same dynamics (a check).
    """
    model: Model
    period: float
    state_names: list
    input_names: list
    A: np.ndarray
    B: np.ndarray
    Ad: np.ndarray
    Bd: np.ndarray
    T: np.ndarray
    S: np.ndarray
    Ar: np.ndarray
    Br: np.ndarray
    Ard: np.ndarray
    Brd: np.ndarray
    A_fd: np.ndarray
    B_fd: np.ndarray
    slots: tuple                     # indices of left wheel, right wheel, pitch in q

    @property
    def n(self):
        return len(self.state_names) // 2

    @property
    def finite_difference_error(self):
        """max |A - A_fd|, max |B - B_fd| (forward differences with step 1e-6: expect ~1e-5)."""
        return float(np.max(np.abs(self.A - self.A_fd))), float(np.max(np.abs(self.B - self.B_fd)))

    @property
    def reduction_residual(self):
        """How far z is from an invariant subspace: |T A - Ar T| + |T B - Br S^+| (0 for a symmetric robot)."""
        return float(np.max(np.abs(self.T @ self.A - self.Ar @ self.T))
                     + np.max(np.abs(self.T @ self.B @ np.array([[1.0], [-1.0]]))))

    def state_space(self, reduced=False, discrete=False):
        """The linearisation as a python-control StateSpace (outputs: the states)."""
        import control
        if reduced:
            A, B = (self.Ard, self.Brd) if discrete else (self.Ar, self.Br)
            states, inputs = list(REDUCED_STATES), [COMMON_INPUT]
        else:
            A, B = (self.Ad, self.Bd) if discrete else (self.A, self.B)
            states, inputs = self.state_names, self.input_names
        return control.ss(A, B, np.eye(len(A)), np.zeros((len(A), B.shape[1])),
                          self.period if discrete else 0, states=states, inputs=inputs,
                          outputs=states)


def finite_difference_linearisation(numeric: NumericModel, eps=1e-6):
    """A, B from python-control's ``linearize`` of a NonlinearIOSystem around NumericModel.dynamics."""
    import control
    nm = numeric
    xi0 = np.zeros(nm.k)

    def update(t, x, u, params):
        return np.asarray(nm.dynamics(x, u, xi0, nm.p0)).ravel()

    system = control.nlsys(update, None, states=2 * nm.n, inputs=nm.m, outputs=2 * nm.n)
    lin = control.linearize(system, np.zeros(2 * nm.n), np.zeros(nm.m), eps=eps)
    return np.asarray(lin.A), np.asarray(lin.B)


def linear_model(model: Model, period: float, numeric: NumericModel | None = None) -> Linearisation:
    """The upright linearisation of ``model`` (see :class:`Linearisation`); TwsbError without upright."""
    spec = model.spec
    nm = numeric or NumericModel(model)
    A, B = upright_linearisation(model, nm)
    T, S = reduction(model)
    Ar, Br = T @ A @ np.linalg.pinv(T), T @ B @ S
    Ad, Bd = discretise(A, B, period)
    Ard, Brd = discretise(Ar, Br, period)
    A_fd, B_fd = finite_difference_linearisation(nm)
    index = {c.name: i for i, c in enumerate(spec.coordinates)}
    slots = tuple(index[spec.roles[r]] for r in ("left_wheel", "right_wheel", "pitch"))
    names = [c.name for c in spec.coordinates]
    return Linearisation(model, period, names + [s + "_dot" for s in names],
                         [i.name for i in spec.inputs], A, B, Ad, Bd, T, S, Ar, Br, Ard, Brd,
                         A_fd, B_fd, slots)


def _rank(M, tol=1e-9):
    s = np.linalg.svd(M, compute_uv=False)
    return int(np.sum(s > tol * max(1.0, s[0]))) if s.size else 0


def controllable_subspace(A, B, tol=1e-9):
    """Orthonormal basis (columns) of the controllable subspace range [B, AB, A^2 B, ...].

    Built one Krylov step at a time with A scaled to unit norm and each new direction
    orthogonalised against the basis, so it does not suffer the scaling of the explicit
    controllability matrix (A^k B spans many decades when A has fast and slow modes).
    """
    A, B = np.atleast_2d(A), np.atleast_2d(B)
    scale = max(1.0, float(np.linalg.norm(A, 2)))

    def orth(M):
        if M.size == 0:
            return M[:, :0]
        U, s, _ = np.linalg.svd(M, full_matrices=False)
        return U[:, s > tol]
    Bn = B / max(1e-300, float(np.linalg.norm(B, 2))) if np.any(B) else B
    Q = orth(Bn)
    frontier = Q
    while frontier.shape[1] and Q.shape[1] < len(A):
        W = A @ frontier / scale
        for _ in range(2):              # twice is enough (Gram-Schmidt "twice is enough")
            W = W - Q @ (Q.T @ W)
        frontier = orth(W)
        Q = np.hstack([Q, frontier])
    return Q


def _uncontrollable_directions(A, B, names, tol=1e-9):
    """Rank of the controllable subspace, and a readable basis of its orthogonal complement
    (the w with w' [B, AB, ...] = 0) written as combinations of the state names."""
    Q = controllable_subspace(A, B, tol)
    rank = Q.shape[1]
    out = []
    if rank < len(A):
        U, _, _ = np.linalg.svd(Q, full_matrices=True)
        null = U[:, rank:]
        # A readable basis: reduced row echelon form of the complement.
        basis = _rref(null.T)
        for w in basis:
            w = w / np.max(np.abs(w))
            terms = [(c, name) for c, name in zip(w, names) if abs(c) > 1e-9]
            out.append(" ".join(("+ " if c > 0 else "- ") + (f"{abs(c):.4g} " if abs(abs(c) - 1) > 1e-9 else "")
                                + name for c, name in terms).lstrip("+ "))
    return rank, out


def _rref(M, tol=1e-9):
    M = np.array(M, float)
    rows, cols = M.shape
    r = 0
    for c in range(cols):
        if r >= rows:
            break
        pivot = r + int(np.argmax(np.abs(M[r:, c])))
        if abs(M[pivot, c]) < tol:
            continue
        M[[r, pivot]] = M[[pivot, r]]
        M[r] /= M[r, c]
        for i in range(rows):
            if i != r:
                M[i] -= M[i, c] * M[r]
        r += 1
    return M[:r]


def controllability(lin: Linearisation) -> dict:
    """Ranks of the controllability matrices, and the uncontrollable directions (as state combinations).

    full: (A, B) with both inputs; common: (A, B S), both wheels given the same command;
    reduced: (Ar, Br) on z.
    """
    out = {}
    for key, (A, B, names) in {
        "full": (lin.A, lin.B, lin.state_names),
        "common": (lin.A, lin.B @ lin.S, lin.state_names),
        "reduced": (lin.Ar, lin.Br, list(REDUCED_STATES)),
    }.items():
        rank, directions = _uncontrollable_directions(A, B, names)
        out[key] = {"rank": rank, "states": len(A), "uncontrollable": directions}
    return out


# --- poles -----------------------------------------------------------------------------------

def _clean(v, digits=10):
    v = float(f"{float(v):.{digits}g}")
    return 0.0 if v == 0 else v


def sorted_poles(poles):
    """Poles sorted by real then imaginary part (deterministic order), as complex numbers."""
    poles = np.asarray(poles, complex).ravel()
    return sorted(poles, key=lambda p: (round(p.real, 8), round(p.imag, 8)))


def pole_list(poles):
    """[[re, im], ...] rounded to 10 significant digits: the poles.json form."""
    return [[_clean(p.real), _clean(p.imag)] for p in sorted_poles(poles)]


def pole_table(poles, period=None):
    """Per pole: re, im, natural frequency wn (rad/s) and damping ratio zeta.

    Discrete poles (``period`` given) are mapped with s = ln(z) / T first; a pole at z = 0 has
    wn = inf. A pole at s = 0 has wn = 0 and no damping ratio (None).
    """
    rows = []
    for p in sorted_poles(poles):
        if period is not None:
            s = complex(-np.inf) if abs(p) == 0 else np.log(p) / period
        else:
            s = p
        wn = abs(s)
        zeta = None if wn == 0 or not np.isfinite(wn) else -s.real / wn
        rows.append({"re": p.real, "im": p.imag, "wn": wn, "zeta": zeta,
                     "magnitude": abs(p) if period is not None else None})
    return rows


def is_stable(poles, discrete=False, tol=STABILITY_TOLERANCE):
    """Asymptotically stable: every Re s < 0 (continuous) or every |z| < 1 (discrete)."""
    poles = np.asarray(poles, complex)
    if discrete:
        return bool(np.all(np.abs(poles) < 1 - tol))
    return bool(np.all(poles.real < -tol))


def stability_figure(poles, discrete=False):
    """Spectral abscissa max Re s (continuous) or spectral radius max |z| (discrete)."""
    poles = np.asarray(poles, complex)
    return float(np.max(np.abs(poles))) if discrete else float(np.max(poles.real))


# --- linear form of a control law --------------------------------------------------------------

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

    def __init__(self, model: Model, controller):
        import casadi as ca

        from .controllers import build_law
        from .numeric import to_casadi
        self.law = build_law(model, controller)
        law = self.law
        meas = ca.SX.sym("meas", 6)
        ref = ca.SX.sym("ref", 3)
        cp = ca.SX.sym("cp", len(law.parameters))
        r_in = ca.SX.sym("pitch_ref_in")
        env = dict(zip(law.measurement, [meas[i] for i in range(6)]))
        env.update(zip(law.reference, [ref[i] for i in range(3)]))
        env.update(zip(law.parameter_symbols, [cp[i] for i in range(cp.numel())]))
        pitch_ref = law.output("pitch_ref")
        out_ref = None
        for s, e in law.derived + law.steps:
            value = to_casadi(e, env)
            if s == pitch_ref:
                out_ref, env[s] = value, r_in
            else:
                env[s] = value
        tau = ca.vertcat(env[law.output("torque_left")], env[law.output("torque_right")])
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

    def at_upright(self, cp=None):
        """(tau0, pitch_ref0, inner, inner_ref, outer) at measurement 0, reference 0."""
        cp = self.cp0 if cp is None else np.asarray(cp, float)
        pr0 = float(self.function(np.zeros(6), np.zeros(3), cp, 0.0)[1])
        out = self.function(np.zeros(6), np.zeros(3), cp, pr0)
        return tuple(np.atleast_2d(np.asarray(o, float)) for o in out)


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
    il, ir, ia = lin.slots
    Cm = np.zeros((6, 2 * n))
    for row, col in enumerate((il, ir, n + il, n + ir, ia, n + ia)):
        Cm[row, col] = 1
    return Cm


def linear_feedback(lin: Linearisation, jac: LawJacobian, cp=None, name="") -> LinearFeedback:
    """The linear form of the law behind ``jac`` with control parameters ``cp`` (see LinearFeedback)."""
    tau0, _, inner, inner_ref, outer = jac.at_upright(cp)
    scale = max(1.0, float(np.max(np.abs(inner))))
    if np.max(np.abs(tau0)) > 1e-9 * scale:
        raise TwsbError(f"the {jac.law.law} law gives torques {tau0.ravel().round(6).tolist()} at "
                        "upright with zero error: upright is not an equilibrium of the closed loop")
    Cm = measurement_map(lin)
    Tpinv = np.linalg.pinv(lin.T)
    K_full = (inner + inner_ref @ outer) @ Cm
    total = np.ones((1, K_full.shape[0]))
    k_x = total @ K_full
    K = k_x @ Tpinv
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


def closed_loop_matrices(lin: Linearisation, fb: LinearFeedback):
    """(Ar + Br K, Ard + Brd K): the reduced closed loop, continuous and sampled."""
    return lin.Ar + lin.Br @ fb.K, lin.Ard + lin.Brd @ fb.K


def full_closed_loop_matrices(lin: Linearisation, fb: LinearFeedback):
    """(A + B K_full, Ad + Bd K_full): the closed loop on the full state (heading modes included)."""
    return lin.A + lin.B @ fb.K_full, lin.Ad + lin.Bd @ fb.K_full


# --- LQR -----------------------------------------------------------------------------------------

@dataclass
class LQRDesign:
    """Continuous LQR on z (optionally with the integral of the position error as a 5th state).

    u_c = -K [z, int (x - x_ref) dt]; Q, R the weights; P the Riccati solution;
    A, B the (augmented) model, Ad, Bd its zero-order hold at the period.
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
    if integral:
        A = np.block([[A, np.zeros((4, 1))], [np.array([[1.0, 0, 0, 0, 0]])]])
        B = np.vstack([B, [[0.0]]])
        states.append("int_x")
    Q, R = np.diag(q), np.atleast_2d(float(r))
    try:
        K, P, _ = control.lqr(A, B, Q, R)
    except Exception as exc:     # slycot / scipy raise several types for a non-stabilisable pair
        raise TwsbError(f"LQR design failed for q = {q}, r = {r}: {exc}") from None
    Ad, Bd = discretise(A, B, lin.period)
    return LQRDesign(states, Q, R, np.asarray(K), np.asarray(P), A, B, Ad, Bd, integral)


def differential_matrices(lin: Linearisation, A_full):
    """The closed loop on the differential wheel mode d = [phi_l - phi_r, phi_l' - phi_r'] (rad, rad/s).

    Returns (Ad2 (2 x 2), residual): Ad2 = D A_full D^+ and how far d is from invariant. Its
    eigenvalues are the heading modes; a double pole at 0 (not controlled) comes out exact here,
    where eig of the full matrix resolves a Jordan block only to sqrt(machine epsilon).
    """
    n = lin.n
    il, ir, _ = lin.slots
    D = np.zeros((2, 2 * n))
    D[0, il], D[0, ir] = 1, -1
    D[1, n + il], D[1, n + ir] = 1, -1
    Dp = np.linalg.pinv(D)
    return D @ A_full @ Dp, float(np.max(np.abs(D @ A_full - D @ A_full @ Dp @ D)))


# --- loop margins --------------------------------------------------------------------------------

@dataclass
class Loop:
    """A loop broken at one point with the others closed: L = ss(A, B, C, 0) in python-control's
    negative-feedback convention (closing the loop gives A - B C). ``period`` None: continuous."""
    name: str
    where: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    period: float | None = None

    def system(self):
        import control
        return control.ss(self.A, self.B, self.C, np.zeros((1, 1)), 0 if self.period is None else self.period)

    def closed(self, gain=1.0):
        return self.A - gain * self.B @ self.C

    def stable_with_gain(self, gain):
        return is_stable(np.linalg.eigvals(self.closed(gain)), self.period is not None)


def cascade_loops(lin: Linearisation, fb: LinearFeedback, discrete=False):
    """The three break points of the cascade (u_c = inner z + inner_ref pitch_ref, pitch_ref = outer z).

    - plant input: the common command (every feedback path passes here);
    - pitch loop: the inner feedback torque broken, the position loop closed;
    - position loop: the pitch reference broken, the pitch loop closed.
    """
    A, B = (lin.Ard, lin.Brd) if discrete else (lin.Ar, lin.Br)
    period = lin.period if discrete else None
    outer_closed = A + B * fb.inner_ref @ fb.outer
    inner_closed = A + B @ fb.inner
    return [
        Loop("plant input", "common command u_c, both loops broken there", A, B, -fb.K, period),
        Loop("pitch loop", "inner feedback torque, position loop closed", outer_closed, B, -fb.inner, period),
        Loop("position loop", "pitch reference, pitch loop closed", inner_closed, B * fb.inner_ref,
             -fb.outer, period),
    ]


def lqr_loops(design: LQRDesign, discrete=False, period=None):
    A, B = (design.Ad, design.Bd) if discrete else (design.A, design.B)
    return [Loop("plant input", "common command u_c", A, B, design.K, period if discrete else None)]


def gain_range(loop: Loop, low=1e-4, high=GAIN_LIMIT, points=241):
    """The interval (k_min, k_max) of loop gains k around 1 for which the closed loop A - k B C is
    stable, from the eigenvalues (an exact gain margin, free of frequency gridding).

    k_min = 0 when the loop stays stable down to ``low``; k_max = inf when stable up to ``high``.
    Returns None when the nominal loop (k = 1) is unstable.
    """
    if not loop.stable_with_gain(1.0):
        return None

    def edge(inside, outside):
        for _ in range(60):
            mid = math.sqrt(inside * outside)
            if loop.stable_with_gain(mid):
                inside = mid
            else:
                outside = mid
        return inside

    grid_up = np.logspace(0, math.log10(high), points)
    grid_down = np.logspace(0, math.log10(low), points)
    k_max = math.inf
    for prev, k in zip(grid_up[:-1], grid_up[1:]):
        if not loop.stable_with_gain(k):
            k_max = edge(prev, k)
            break
    k_min = 0.0
    for prev, k in zip(grid_down[:-1], grid_down[1:]):
        if not loop.stable_with_gain(k):
            k_min = edge(prev, k)
            break
    return k_min, k_max


def _db(k):
    if k is None:
        return None
    if k == 0:
        return -math.inf
    return 20 * math.log10(k) if math.isfinite(k) else math.inf


def frequency_response(loop: Loop, omega):
    """L at s = j omega (continuous) or z = exp(j omega T) (discrete); omega in rad/s."""
    A, B, C = loop.A, loop.B, loop.C
    omega = np.asarray(omega, float)
    pts = np.exp(1j * omega * loop.period) if loop.period is not None else 1j * omega
    resolvent = pts[:, None, None] * np.eye(len(A)) - A
    rhs = np.broadcast_to(B.astype(complex), (len(pts),) + B.shape)
    return (C @ np.linalg.solve(resolvent, rhs))[:, 0, 0]


def _crossings(f, omega, values):
    """Refined roots (bisection in omega) of the real function f where ``values`` changes sign."""
    out = []
    sign = np.sign(values)
    for i in np.nonzero(sign[:-1] * sign[1:] < 0)[0]:
        lo, hi, flo = omega[i], omega[i + 1], values[i]
        for _ in range(60):
            mid = math.sqrt(lo * hi)
            fm = f(mid)
            if np.sign(fm) == np.sign(flo):
                lo, flo = mid, fm
            else:
                hi = mid
        out.append(math.sqrt(lo * hi))
    return out


def frequency_margins(loop: Loop, points=6000):
    """Every gain and phase crossover of L on a dense logarithmic grid, refined by bisection.

    Grid: 1e-4 .. 1e5 rad/s (continuous) or 1e-4 .. pi/T (discrete, the Nyquist frequency
    included as an end point). Returns
    gain_crossovers: [(omega, lag, lead)] where |L| = 1, with the phase lag and lead (deg) that
    would bring L onto -1 there; phase_crossovers: [(omega, k)] where L is real and negative,
    k = -1/L the loop gain that puts it on -1 (an end point at omega = 0 only when L(0) is finite);
    pm: the smallest lag or lead (deg) and which; gm_low, gm_high: the nearest k below and above 1.
    """
    top = math.pi / loop.period if loop.period is not None else 1e5
    omega = np.logspace(-4, math.log10(top), points)
    if loop.period is not None:
        omega[-1] = top * (1 - 1e-12)
    H = frequency_response(loop, omega)

    def mag(w):
        return abs(frequency_response(loop, np.array([w]))[0]) - 1

    def imag(w):
        return frequency_response(loop, np.array([w]))[0].imag

    gain_cross = []
    for w in _crossings(mag, omega, np.abs(H) - 1):
        phase = math.degrees(np.angle(frequency_response(loop, np.array([w]))[0]))
        lag = (phase + 180) % 360
        gain_cross.append((w, lag, (360 - lag) % 360))
    phase_cross = []
    for w in _crossings(imag, omega, H.imag):
        value = frequency_response(loop, np.array([w]))[0]
        if value.real < 0:
            phase_cross.append((w, -1 / value.real))
    # End points where L is real: omega = 0 (when L(0) is finite) and, discrete, the Nyquist frequency.
    I = np.eye(len(loop.A))
    dc_matrix = I - loop.A if loop.period is not None else -loop.A
    ends = []
    if np.linalg.cond(dc_matrix) < 1e12:
        ends.append((0.0, (loop.C @ np.linalg.solve(dc_matrix, loop.B)).item()))
    if loop.period is not None:
        ends.append((top, (loop.C @ np.linalg.solve(-I - loop.A, loop.B)).item()))
    for w, value in ends:
        if value < 0:
            phase_cross.append((w, -1 / value))
    # A loop gain beyond 1e6 (120 dB) to reach -1 is no margin worth the name: treated as infinite.
    phase_cross = [(w, k) for w, k in phase_cross if k <= GAIN_LIMIT]
    pm, side = math.inf, None
    for _, lag, lead in gain_cross:
        if lag < pm:
            pm, side = lag, "lag"
        if lead < pm:
            pm, side = lead, "lead"
    below = [k for _, k in phase_cross if k < 1]
    above = [k for _, k in phase_cross if k > 1]
    return {"gain_crossovers": [[_finite(w), _finite(lag), _finite(lead)] for w, lag, lead in gain_cross],
            "phase_crossovers": [[_finite(w), _finite(k)] for w, k in phase_cross],
            "pm_deg": _finite(pm), "pm_side": side,
            "gm_low": _finite(max(below)) if below else 0.0,
            "gm_high": _finite(min(above)) if above else "inf"}


def loop_margins(loop: Loop) -> dict:
    """Margins of one loop, four ways (docs/analysis.md explains each).

    stability_margins: python-control's SISO margins, every crossing (returnall) and the ones
    it picks, gm as a ratio (< 1 is a lower margin: the loop goes unstable when the gain drops);
    frequency: the crossings found on a dense grid (:func:`frequency_margins`);
    gain_range: the stable interval of the loop gain from the eigenvalues of A - k B C;
    disk: python-control disk_margins (balanced, skew 0): alpha, the gain interval and the
    phase (deg) it guarantees together; nyquist: encirclements N of -1, open-loop unstable poles
    P, Z = N + P closed-loop unstable poles. spurious: the stability_margins values that no
    other method finds (a gain margin at a crossing that is not there, e.g. at omega = 0 where
    the double integrator makes |L| infinite).
    """
    import control
    sys = loop.system()
    discrete = loop.period is not None
    out = {"loop": loop.name, "where": loop.where, "discrete": discrete}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        gm, pm, _, wpc, wgc, _ = control.stability_margins(sys)
        gms, pms, _, wpcs, wgcs, _ = control.stability_margins(sys, returnall=True)
        out["stability_margins"] = {
            "gm": _finite(gm), "pm_deg": _finite(pm), "w_gm": _finite(wpc), "w_pm": _finite(wgc),
            "all_gm": [_finite(v) for v in np.atleast_1d(gms)],
            "all_w_gm": [_finite(v) for v in np.atleast_1d(wpcs)],
            "all_pm_deg": [_finite(v) for v in np.atleast_1d(pms)],
            "all_w_pm": [_finite(v) for v in np.atleast_1d(wgcs)],
        }
        out["frequency"] = frequency_margins(loop)
        rng = gain_range(loop)
        out["gain_range"] = None if rng is None else {
            "k_min": _finite(rng[0]), "k_max": _finite(rng[1]),
            "low_db": _finite(_db(rng[0])), "high_db": _finite(_db(rng[1]))}
        top = math.pi / loop.period if discrete else 1e5
        omega = np.logspace(-4, math.log10(top) - (1e-9 if discrete else 0), 4000)
        dm, dgm, dpm = control.disk_margins(sys, omega, skew=0.0)
        dm = float(dm)
        gamma_min = (1 - dm / 2) / (1 + dm / 2)
        gamma_max = (1 + dm / 2) / (1 - dm / 2) if dm < 2 else math.inf
        out["disk"] = {"alpha": _finite(dm), "gain_interval": [_finite(gamma_min), _finite(gamma_max)],
                       "gm_db": _finite(float(dgm)), "pm_deg": _finite(float(dpm))}
        poles = np.linalg.eigvals(loop.A)
        P = int(np.sum(np.abs(poles) > 1 + 1e-9)) if discrete else int(np.sum(poles.real > 1e-9))
        try:
            count = int(round(float(control.nyquist_response(sys, warn_encirclements=False,
                                                             warn_nyquist=False).count)))
            out["nyquist"] = {"N": count, "P": P, "Z": count + P}
        except Exception as exc:  # pragma: no cover - reported, not fatal
            out["nyquist"] = {"N": None, "P": P, "Z": None, "error": str(exc)}
    out["spurious"] = _spurious(out)
    return out


def _finite(v):
    """JSON-friendly: floats rounded to 10 digits, inf as "inf", nan as None."""
    if v is None:
        return None
    v = float(v)
    if math.isnan(v):
        return None
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return _clean(v)


def _num(v):
    """Back from _finite: "inf" -> inf, None -> nan."""
    if v is None:
        return math.nan
    if isinstance(v, str):
        return math.inf if v == "inf" else -math.inf
    return float(v)


def _spurious(m):
    """stability_margins values that neither the eigenvalue gain range nor the grid confirms.

    A gain margin is confirmed when it is within 1 % of a phase crossover of the grid or of an
    end of the eigenvalue range; a phase margin when |pm| is within 0.5 deg of the lag or lead
    at one of the grid's gain crossovers.
    """
    sm, fr, rng = m["stability_margins"], m["frequency"], m["gain_range"]
    ks = [k for _, k in fr["phase_crossovers"]]
    if rng is not None:
        ks += [_num(rng["k_min"]), _num(rng["k_max"])]
    ks = [k for k in ks if k and math.isfinite(k)]
    bad = []
    for g, w in zip(sm["all_gm"], sm["all_w_gm"]):
        g = _num(g)
        if math.isfinite(g) and g <= GAIN_LIMIT and not any(abs(g - k) <= 0.01 * k for k in ks):
            bad.append({"kind": "gain margin", "value": _finite(g), "omega": w})
    angles = [a for _, lag, lead in fr["gain_crossovers"] for a in (lag, lead)]
    for p, w in zip(sm["all_pm_deg"], sm["all_w_pm"]):
        p = _num(p)
        if math.isfinite(p) and not any(abs(abs(p) - a) <= 0.5 for a in angles):
            bad.append({"kind": "phase margin", "value": _finite(p), "omega": w})
    return bad


# --- ANPD outside its band: the locus of the effective-gain linearisation -----------------------

# ANPD channel -> (gain, error it acts on, exponent, threshold)
CHANNELS = {"kp1": ("e1", "c1", "delta1"), "kd1": ("e1_dot", "c2", "delta2"),
            "kp2": ("e2", "c1", "delta1"), "kd2": ("e2_dot", "c2", "delta2")}


def anpd_locus(lin: Linearisation, jac: LawJacobian, controller, max_errors: dict, points=41):
    """Closed-loop poles of ANPD's linear form with effective gains k |e|^(c-1) as |e| sweeps.

    For each channel (kp1 on e1, kd1 on e1', kp2 on e2, kd2 on e2'), |e| runs geometrically from
    its threshold delta to ``max_errors[error]`` (the largest of the simulations) with the other
    channels at their band gains; "joint" moves all four together (the same fraction of each
    channel's range). The effective gain is the secant k |e|^(c-1) of k |e|^(c-1) e (the slope would
    be c times it). Realised by giving the law k' = k_eff delta^(1-c), so that its band gain is
    k_eff: unit scales and ANPD's model compensation stay in. Returns per sweep the magnitudes,
    the effective gains and the continuous and sampled poles (lists of complex arrays).
    """
    c = controller

    def band_cp(effective):
        over = {}
        for gain, (_, cexp, delta) in CHANNELS.items():
            k_eff = effective.get(gain, getattr(c, gain) * getattr(c, delta) ** (getattr(c, cexp) - 1))
            over[gain] = k_eff * getattr(c, delta) ** (1 - getattr(c, cexp))
        return jac.cp(**over)

    def poles_for(effective):
        fb = linear_feedback(lin, jac, band_cp(effective))
        Ac, Acd = closed_loop_matrices(lin, fb)
        return np.linalg.eigvals(Ac), np.linalg.eigvals(Acd)

    sweeps = {}
    for gain, (error, cexp, delta) in CHANNELS.items():
        d, cx, k = getattr(c, delta), getattr(c, cexp), getattr(c, gain)
        top = max(d, float(max_errors.get(error, d)))
        mags = np.geomspace(d, top, points) if top > d else np.array([d])
        gains = k * mags ** (cx - 1)
        poles = [poles_for({gain: g}) for g in gains]
        sweeps[gain] = {"error": error, "magnitudes": mags, "gains": gains,
                        "poles": [p for p, _ in poles], "discrete_poles": [q for _, q in poles]}
    frac = np.linspace(0, 1, points)
    joint_gains, joint_poles = [], []
    for f in frac:
        eff = {}
        for gain, (error, cexp, delta) in CHANNELS.items():
            d, cx, k = getattr(c, delta), getattr(c, cexp), getattr(c, gain)
            top = max(d, float(max_errors.get(error, d)))
            eff[gain] = k * (d * (top / d) ** f) ** (cx - 1)
        joint_gains.append(eff)
        joint_poles.append(poles_for(eff))
    sweeps["joint"] = {"error": "all", "magnitudes": frac, "gains": joint_gains,
                       "poles": [p for p, _ in joint_poles], "discrete_poles": [q for _, q in joint_poles]}
    for sweep in sweeps.values():
        unstable = [i for i, (p, q) in enumerate(zip(sweep["poles"], sweep["discrete_poles"]))
                    if not (is_stable(p) and is_stable(q, True))]
        sweep["first_unstable"] = unstable[0] if unstable else None
    return sweeps


# --- simulation with the full state recorded, and the LQR loop ----------------------------------

def simulate_states(loop, scenario):
    """Run ``loop`` (a simulate.ClosedLoop) on ``scenario`` keeping the plant state.

    Returns (Result, X (N x 2n) state at the start of each period, ref (3 x N), xi at the
    sample times (N x k)). The same per-period function as ClosedLoop.simulate, chained with
    mapaccum so the carried state comes out.
    """
    import casadi as ca
    t, ref, xi, noise = loop.inputs(scenario)
    cp = loop.control_parameters()
    p = loop.numeric.p0
    steps = len(t)
    f = loop.period_function
    accum = f.mapaccum("periods", steps)
    carry0 = loop.initial_carry(scenario)
    carries, y = accum(carry0, ref, xi, noise, ca.repmat(cp, 1, steps), ca.repmat(p, 1, steps))
    carries, y = np.asarray(carries), np.asarray(y)
    n2 = 2 * loop.numeric.n
    X = np.column_stack([carry0[:, None], carries[:, :-1]])[:n2].T
    result = loop._result(t, ref, xi, y)
    xi_t = _disturbance_at_samples(loop, scenario, t)
    return result, X, ref, xi_t


def _disturbance_at_samples(loop, scenario, t):
    k = loop.numeric.k
    xi = np.zeros((len(t), k))
    if scenario.case == "2" and k:
        amplitude = loop.pulse_amplitude(scenario)
        xi[:, loop._disturbance_slot()] = amplitude * np.exp(
            -(t - scenario.pulse_centre) ** 2 / scenario.pulse_width ** 3)
    return xi


def state_feedback_loop(model: Model, controller, gain, integral=False):
    """A simulate.ClosedLoop running u_c = -gain [z - z_ref, int (x - x_ref)] instead of the cascade.

    Same plant, scenarios, measurement noise, guards (fall cut-off latched, each wheel clamped to
    +-torque_limit, each gets u_c / 2) and RK4 substeps as the cascade. z_ref = [x_ref, v_ref, 0, 0];
    the integral of the measured position error is accumulated at each sample (rectangle rule)
    and carried as an extra state. pitch_ref is reported as 0.
    """
    from .simulate import ClosedLoop

    class StateFeedbackLoop(ClosedLoop):
        # Both names: simulate.ClosedLoop chains ``period_graph`` (the SX graph) and
        # ``period_function`` (the same, JIT-compiled when compile=True; never here).
        @cached_property
        def period_function(self):
            return self.period_graph

        @cached_property
        def period_graph(self):
            import casadi as ca
            nm = self.numeric
            n = nm.n
            K = np.asarray(gain, float).ravel()
            carry = ca.SX.sym("carry", 2 * n + 2)
            ref = ca.SX.sym("ref", 3)
            xi = ca.SX.sym("xi", nm.k * self.substeps)
            noise = ca.SX.sym("noise", 6)
            cp = ca.SX.sym("cp", len(self.law.parameters))
            p = ca.SX.sym("p", len(nm.p0))
            x, fallen, integ = carry[:2 * n], carry[2 * n], carry[2 * n + 1]
            il, ir, ia = self.slots
            meas = [x[il], x[ir], x[n + il], x[n + ir], x[ia], x[n + ia]]
            meas = [meas[i] + noise[i] for i in range(6)]
            R = self.model.spec.parameter_values[self.model.spec.roles["wheel_radius"]]
            z = [R * (meas[0] + meas[1]) / 2 - ref[0], R * (meas[2] + meas[3]) / 2 - ref[1],
                 meas[4], meas[5]]
            if integral:
                z.append(integ)
            u_c = 0
            for k_i, z_i in zip(K, z):
                u_c = u_c - float(k_i) * z_i
            P = dict(zip(self.control_names, [cp[i] for i in range(cp.numel())]))
            cut = ca.fmax(fallen, ca.fabs(meas[4]) > P["fall_limit"])
            limit = P["torque_limit"]
            torque = ca.if_else(cut, 0, ca.fmin(ca.fmax(u_c / 2, -limit), limit))
            u = ca.vertcat(torque, torque)
            xk = x
            for s in range(self.substeps):
                xk = nm.rk4(xk, u, xi[s * nm.k:(s + 1) * nm.k], p, self.dt)
            integ_next = integ + self.controller.period * z[0]
            y = ca.vertcat(self._position(x, p), x[ia], 0, u[0], u[1], cut)
            return ca.Function("period", [carry, ref, xi, noise, cp, p],
                               [ca.vertcat(xk, cut, integ_next), y],
                               ["carry", "ref", "xi", "noise", "cp", "p"], ["carry_next", "y"])

        def initial_carry(self, scenario):
            """[x0 (the initial tilt), not fallen, integral 0]."""
            x0 = np.zeros(2 * self.numeric.n + 2)
            x0[self.slots[2]] = scenario.initial_tilt
            return x0

    return StateFeedbackLoop(model, controller.replace(law="pd"))


def channel_errors(controller, lin: Linearisation, X, ref, pitch_ref):
    """The law's four errors along a run (arrays of N), in the controller's units:
    e1 = sx (x_ref - x), e1' = sx (v_ref - v), e2 = sa (pitch_ref - pitch), e2' = -sa pitch_rate."""
    z = X @ lin.T.T
    sx, sa = controller.position_scale, controller.angle_scale
    return {"e1": sx * (ref[0] - z[:, 0]), "e1_dot": sx * (ref[1] - z[:, 1]),
            "e2": sa * (pitch_ref - z[:, 2]), "e2_dot": -sa * z[:, 3]}


# --- Lyapunov conditions of Theorem 1 -------------------------------------------------------------

def class_k_conditions(c1, delta1, gain):
    """SymPy proofs, for the given numbers, of the conditions Lemma 2 and eq. (37) need.

    c(r) = phi r^c1 for r > delta1, phi delta1^(c1-1) r for 0 <= r <= delta1 (r = |e|), with
    phi = gain / 2 (any 0 < phi < gain will do). Proved: c(0) = 0; c continuous at delta1;
    c' > 0 on both pieces (so c is strictly increasing, hence class K); c(r) -> oo (class K-oo);
    |e| k_p(|e|) - c(|e|) >= 0 (Lemma 2's condition, with k_p(e) of eq. (36)); and the closed-form
    potential P(e) = int_0^|e| k_p(mu) mu dmu > 0 for e != 0 with P -> oo (Lemma 1's conclusion).
    Each entry: (statement, holds, how). c1, delta1, gain are read as the exact decimals written.
    """
    import sympy as sp

    from .controllers import exact
    c, d, k = exact(c1), exact(delta1), exact(gain)
    r, s = sp.symbols("r s", positive=True)
    phi = k / 2
    inside = phi * d ** (c - 1) * r
    outside = phi * r ** c
    checks = []

    def add(statement, holds, how):
        checks.append((statement, bool(holds), how))

    add("c(0) = 0", sp.simplify(inside.subs(r, 0)) == 0, "substitution")
    add("c continuous at |e| = delta1", sp.simplify(inside.subs(r, d) - outside.subs(r, d)) == 0,
        f"both pieces equal `{sp.nsimplify(outside.subs(r, d))}` at delta1 = `{d}`")
    slope_in = sp.simplify(sp.diff(inside, r))
    slope_out = sp.simplify(sp.diff(outside, r).subs(r, d + s))
    add("c strictly increasing on 0 < |e| <= delta1", slope_in.is_positive,
        f"c' = `{slope_in}` > 0")
    add("c strictly increasing on |e| > delta1", slope_out.is_positive,
        f"c'(delta1 + s) = `{slope_out}` > 0 for s > 0")
    add("c(|e|) -> oo as |e| -> oo (class K-infinity)", sp.limit(outside, r, sp.oo) == sp.oo,
        "limit")
    kp_in, kp_out = k * d ** (c - 1), k * r ** (c - 1)
    gap_in = sp.simplify(r * kp_in - inside)
    gap_out = sp.simplify((r * kp_out - outside).subs(r, d + s))
    add("|e| k_p(|e|) >= c(|e|) (Lemma 2, with phi = k_p1 / 2)",
        gap_in.is_nonnegative and gap_out.is_nonnegative,
        f"differences `{gap_in}` (band) and `{sp.simplify(r * kp_out - outside)}` (outside), r = |e|")
    P_in = sp.integrate(kp_in * r, (r, 0, r))
    P_out = P_in.subs(r, d) + sp.integrate(kp_out * r, (r, d, r))
    P_out_s = sp.simplify(P_out.subs(r, d + s))
    add("P(e) = int_0^e k_p(mu) mu dmu > 0 for e != 0 (Lemma 1)",
        sp.simplify(P_in).is_positive and (P_out_s.is_positive or
                                          sp.simplify(sp.diff(P_out, r).subs(r, d + s)).is_positive),
        f"P = `{sp.simplify(P_in)}` in the band, `{sp.simplify(P_out)}` outside, r = |e|; "
        "P is even in e")
    add("P(e) -> oo as |e| -> oo (radially unbounded)", sp.limit(P_out, r, sp.oo) == sp.oo, "limit")
    return checks


def potential_closed_form(e, k, c, delta, law="anpd"):
    """int_0^e k_p(mu) mu dmu for the law's gain k_p (CasADi or numpy expression of e).

    pd: k e^2 / 2; npd: k |e|^(c+1) / (c+1); anpd (fal): k delta^(c-1) e^2 / 2 inside the band,
    k delta^(c+1) / 2 + k (|e|^(c+1) - delta^(c+1)) / (c+1) outside.
    """
    import casadi as ca
    a = ca.fabs(e)
    if law == "pd":
        return k * e ** 2 / 2
    if law == "npd":
        return k * a ** (c + 1) / (c + 1)
    band = k * delta ** (c - 1) * e ** 2 / 2
    out = k * delta ** (c + 1) / 2 + k * (a ** (c + 1) - delta ** (c + 1)) / (c + 1)
    return ca.if_else(a > delta, out, band)


def lyapunov_function(model: Model, controller, numeric: NumericModel | None = None):
    """CasADi (x, r, a_ref, u, xi, p) -> (V, V', kinetic, potential) for eq. (34) along the real loop.

    e = q_d - q with q_d = [x_ref / R, x_ref / R, pitch_ref] (wheels, pitch in their slots),
    e' = q_d' - q' with q_d' = [v_ref / R, v_ref / R, 0] (pitch_ref held, as the law holds it);
    V = 1/2 e'^T M(q) e' + P1(e_pos) + P2(e_pitch), with J_e = M(q) the mass matrix and the
    integral term (35) over the two controlled channels e_pos = sx R (e_l + e_r) / 2 (the
    position error) and e_pitch = sa e_pitch-coordinate, in closed form for the law's gains
    (kp1, kp2, c1, delta1). V' = dV/dx x' + dV/dr r' with x' the plant's forward dynamics at the
    applied torque u and disturbance xi, r = [x_ref, v_ref, pitch_ref], r' = [v_ref, a_ref, 0]:
    the derivative along the flow inside a period (pitch_ref jumps at the samples).
    """
    import casadi as ca
    nm = numeric or NumericModel(model)
    spec = model.spec
    n = nm.n
    index = {c.name: i for i, c in enumerate(spec.coordinates)}
    il, ir, ia = (index[spec.roles[r]] for r in ("left_wheel", "right_wheel", "pitch"))
    x, u, xi, p = nm.x, nm.u, nm.xi, nm.p
    r = ca.SX.sym("r", 3)
    a_ref = ca.SX.sym("a_ref")
    R = p[[q.name for q in spec.parameters].index(spec.roles["wheel_radius"])]
    q_d = [0] * n
    qd_d = [0] * n
    q_d[il] = q_d[ir] = r[0] / R
    q_d[ia] = r[2]
    qd_d[il] = qd_d[ir] = r[1] / R
    e = ca.vertcat(*q_d) - x[:n]
    e_dot = ca.vertcat(*qd_d) - x[n:]
    M = nm.mass(x, p)
    kinetic = 0.5 * ca.mtimes([e_dot.T, M, e_dot])
    c = controller
    e_pos = c.position_scale * R * (e[il] + e[ir]) / 2
    e_pitch = c.angle_scale * e[ia]
    potential = (potential_closed_form(e_pos, c.kp1, c.c1, c.delta1, c.law)
                 + potential_closed_form(e_pitch, c.kp2, c.c1, c.delta1, c.law))
    V = kinetic + potential
    xdot = nm.dynamics(x, u, xi, p)
    rdot = ca.vertcat(r[1], a_ref, 0)
    Vdot = ca.jtimes(V, x, xdot) + ca.jtimes(V, r, rdot)
    return ca.Function("lyapunov", [x, r, a_ref, u, xi, p], [V, Vdot, kinetic, potential],
                       ["x", "r", "a_ref", "u", "xi", "p"], ["V", "Vdot", "kinetic", "potential"])


def lyapunov_trace(function, result, X, ref, xi_t, p):
    """V, V', kinetic and potential terms (arrays of N) at the samples of a simulated run."""
    N = len(result.t)
    r = np.vstack([ref[0], ref[1], result.pitch_ref])
    u = np.vstack([result.torque_left, result.torque_right])
    mapped = function.map(N)
    V, Vdot, kin, pot = (np.asarray(v).ravel() for v in
                         mapped(X.T, r, ref[2][None, :], u, xi_t.T, np.repeat(p[:, None], N, axis=1)))
    return {"V": V, "Vdot": Vdot, "kinetic": kin, "potential": pot}


def positive_intervals(t, mask, period):
    """Runs of True in ``mask`` as [(start, end)] times (s), end = last sample + period."""
    out = []
    start = None
    for ti, m in zip(t, mask):
        if m and start is None:
            start = ti
        if not m and start is not None:
            out.append((float(start), float(prev + period)))
            start = None
        prev = ti
    if start is not None:
        out.append((float(start), float(t[-1] + period)))
    return out


def lyapunov_summary(trace, t, period, fallen, a_ref=None, disturbance=None):
    """Share of samples with V' > 0 (and with V rising from one sample to the next), and when.

    A sample counts as V' > 0 when V' > 1e-9 max |V'| (round-off below that is not a sign).
    Samples after a fall (motors cut) are excluded. With a_ref and disturbance (arrays of N),
    also the share of the V' > 0 samples at which the reference accelerates (a_ref != 0) and at
    which the disturbance is above 1 % of its peak.
    """
    keep = ~np.asarray(fallen, bool)
    Vdot, V = trace["Vdot"], trace["V"]
    tol = 1e-9 * max(1e-300, float(np.max(np.abs(Vdot[keep])) if keep.any() else 1.0))
    positive = (Vdot > tol) & keep
    rising = np.zeros_like(positive)
    rising[:-1] = (np.diff(V) > 1e-9 * max(1e-300, float(np.max(np.abs(V))))) & keep[:-1] & keep[1:]
    count = int(keep.sum())
    return {"samples": count, "positive": int(positive.sum()),
            "share_positive": float(positive.sum() / count) if count else math.nan,
            "intervals": positive_intervals(t, positive, period),
            "share_rising": float(rising.sum() / max(1, count - 1)),
            "V0": float(V[0]), "V_max": float(np.max(V)), "V_end": float(V[-1]),
            "Vdot_max": float(np.max(Vdot[keep])) if count else math.nan,
            "Vdot_min": float(np.min(Vdot[keep])) if count else math.nan,
            "while_accelerating": _share_within(positive, None if a_ref is None else np.abs(a_ref) > 0),
            "while_disturbed": _share_within(positive, None if disturbance is None or not np.any(disturbance)
                                             else np.abs(disturbance) > 0.01 * np.max(np.abs(disturbance)))}


def _share_within(mask, condition):
    if condition is None or not mask.any():
        return None
    return float(np.sum(mask & condition) / np.sum(mask))


# --- the whole analysis ------------------------------------------------------------------------

@dataclass(frozen=True)
class LQRWeights:
    """LQR weights: q on [x, v, pitch, pitch_rate] (and the integral of x with ``integral``), r on u_c."""
    q: tuple = (100.0, 1.0, 10.0, 0.1)
    r: float = 10.0
    integral: bool = False


def load_lqr_weights(path, q=None, r=None, integral=None) -> LQRWeights:
    """LQR weights from a TOML file (keys q = [...], r = ..., integral = true|false), with the
    command line's values (when not None) taking precedence."""
    import tomllib
    from pathlib import Path

    from .errors import SpecError
    data = {}
    if path is not None:
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except OSError as exc:
            raise SpecError(path, None, f"cannot read: {exc.strerror}") from None
        except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
            raise SpecError(path, None, f"malformed TOML: {exc}") from None
        for key in data:
            if key not in ("q", "r", "integral", "description"):
                raise SpecError(path, key, "unknown key (q, r, integral)")
        if "q" in data and (not isinstance(data["q"], list) or
                            not all(isinstance(v, (int, float)) and not isinstance(v, bool)
                                    for v in data["q"])):
            raise SpecError(path, "q", "expected a list of numbers")
        if "r" in data and (isinstance(data["r"], bool) or not isinstance(data["r"], (int, float))):
            raise SpecError(path, "r", "expected a number")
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


def default_controller(period=0.01):
    """Limits and period for an analysis without a controller file (no PD/ANPD gains)."""
    from pathlib import Path

    from .spec import CONTROLLER_DEFAULTS, ControllerSpec
    d = CONTROLLER_DEFAULTS
    return ControllerSpec(path=Path("(no controller)"), law="pd", kp1=0.0, kd1=0.0, kp2=0.0, kd2=0.0,
                          c1=1.0, c2=1.0, delta1=d["delta1"], delta2=d["delta2"], period=period,
                          torque_limit=d["torque_limit"], pitch_ref_limit=d["pitch_ref_limit"],
                          fall_limit=d["fall_limit"], integration_step=min(d["integration_step"], period))


def own_loop(law):
    """The closed loop that --require-stable checks for a controller of law ``law``.

    anpd -> its threshold band (its exact linearisation at upright); pd -> pd; npd -> pd:
    NPD has no linearisation at upright (|e|^(c-1) is unbounded at e = 0 for c < 1 and zero
    for c > 1), so the PD form with the same gains stands in for it.
    """
    return "anpd_band" if law == "anpd" else "pd"


@dataclass
class Analysis:
    """Everything `twsbgen analyze` reports (see :func:`analyse`)."""
    model: Model
    controller: object
    has_controller: bool
    lin: Linearisation
    controllability: dict
    feedback: dict                  # name -> LinearFeedback (pd, anpd_band) or None
    band_check: float | None        # max |K_anpd_band - K_pd(band gains)|
    lqr: LQRDesign
    weights: LQRWeights
    poles: dict                     # the poles.json content before rounding
    stable: dict                    # loop -> {"continuous": bool, "discrete": bool}
    margins: dict                   # loop -> list of loop_margins dicts (continuous, then discrete)
    simulations: dict               # case -> law -> Result
    metrics: dict                   # case -> law -> metrics dict
    max_errors: dict
    locus: dict | None
    class_k: list
    lyapunov: dict                  # case -> {"trace": ..., "summary": ...}
    duration: float

    @property
    def own(self):
        """The loop --require-stable checks: the controller's (own_loop), or the LQR without one."""
        return own_loop(self.controller.law) if self.has_controller else "lqr"

    @property
    def unstable(self):
        """Loops whose linearisation is not asymptotically stable, continuous or sampled."""
        return [name for name, s in self.stable.items()
                if s is not None and not (s["continuous"] and s["discrete"])]

    @property
    def own_stable(self):
        """The own loop (see ``own``) is stable, continuous and sampled."""
        s = self.stable[self.own]
        return s["continuous"] and s["discrete"]


def _full_poles(lin, A_full, reduced_poles):
    """Poles on the full state: the reduced loop's and the differential (heading) mode's, exact
    when both subspaces are invariant (a symmetric robot), else eig of the full matrix."""
    diff, residual = differential_matrices(lin, A_full)
    T = lin.T
    red_residual = float(np.max(np.abs(T @ A_full - T @ A_full @ np.linalg.pinv(T) @ T)))
    if residual < 1e-9 and red_residual < 1e-9:
        return np.concatenate([np.asarray(reduced_poles), np.linalg.eigvals(diff)])
    return np.linalg.eigvals(A_full)


def analyse(model: Model, controller=None, weights: LQRWeights = LQRWeights(), duration=10.0,
            locus_points=81) -> Analysis:
    """Linearise ``model`` at upright and analyse PD, ANPD (in and beyond its band) and an LQR.

    controller: a ControllerSpec (its gains give the PD and ANPD loops; its period, limits and
    integration step are used throughout) or None (LQR only, default limits, 0.01 s period).
    duration: length (s) of the Case 1 and Case 2 simulations. Raises TwsbError when upright is
    not an equilibrium.
    """
    from .simulate import ClosedLoop, Scenario
    has = controller is not None
    c = controller if has else default_controller()
    nm = NumericModel(model)
    lin = linear_model(model, c.period, nm)
    ctrb = controllability(lin)

    feedback = {"pd": None, "anpd_band": None}
    jac_anpd = None
    band_check = None
    if has:
        jac_pd = LawJacobian(model, c.replace(law="pd"))
        feedback["pd"] = linear_feedback(lin, jac_pd, name="pd")
        jac_anpd = LawJacobian(model, c.replace(law="anpd"))
        feedback["anpd_band"] = linear_feedback(lin, jac_anpd, name="anpd_band")
        pd_band = linear_feedback(lin, jac_pd, jac_pd.cp(**band_gains(c)))
        band_check = float(np.max(np.abs(pd_band.K_full - feedback["anpd_band"].K_full)))
    design = lqr_design(lin, weights.q, weights.r, weights.integral)

    poles = {"open_loop": np.linalg.eigvals(lin.A), "open_loop_reduced": np.linalg.eigvals(lin.Ar),
             "closed_loop": {}, "closed_loop_full": {},
             "discrete": {"open_loop": np.linalg.eigvals(lin.Ad),
                          "open_loop_reduced": np.linalg.eigvals(lin.Ard),
                          "closed_loop": {}, "closed_loop_full": {}}}
    stable = {}
    for name in LAWS:
        if name == "lqr":
            Ac, Acd = design.A - design.B @ design.K, design.Ad - design.Bd @ design.K
            K_full = -lin.S @ design.K[:, :4] @ lin.T
        elif feedback[name] is not None:
            Ac, Acd = closed_loop_matrices(lin, feedback[name])
            K_full = feedback[name].K_full
        else:
            poles["closed_loop"][name] = poles["discrete"]["closed_loop"][name] = None
            poles["closed_loop_full"][name] = poles["discrete"]["closed_loop_full"][name] = None
            stable[name] = None
            continue
        pc, pdisc = np.linalg.eigvals(Ac), np.linalg.eigvals(Acd)
        poles["closed_loop"][name], poles["discrete"]["closed_loop"][name] = pc, pdisc
        if name == "lqr" and design.integral:
            poles["closed_loop_full"][name] = np.concatenate(
                [pc, np.linalg.eigvals(differential_matrices(lin, lin.A)[0])])
            poles["discrete"]["closed_loop_full"][name] = np.concatenate(
                [pdisc, np.linalg.eigvals(differential_matrices(lin, lin.Ad)[0])])
        else:
            poles["closed_loop_full"][name] = _full_poles(lin, lin.A + lin.B @ K_full, pc)
            poles["discrete"]["closed_loop_full"][name] = _full_poles(
                lin, lin.Ad + lin.Bd @ K_full, pdisc)
        stable[name] = {"continuous": is_stable(pc), "discrete": is_stable(pdisc, True)}

    margins = {}
    for name in ("pd", "anpd_band"):
        if feedback[name] is not None:
            margins[name] = [loop_margins(L) for d in (False, True)
                             for L in cascade_loops(lin, feedback[name], d)]
    margins["lqr"] = [loop_margins(L) for d in (False, True) for L in lqr_loops(design, d, lin.period)]

    simulations, metrics, states = {}, {}, {}
    loops = {}
    if has:
        for law in ("pd", "npd", "anpd"):
            loops[law] = ClosedLoop(model, c.replace(law=law))
    loops["lqr"] = state_feedback_loop(model, c, design.K, design.integral)
    for case in ("1", "2"):
        scenario = Scenario(case=case, duration=duration)
        simulations[case], metrics[case], states[case] = {}, {}, {}
        for law, loop in loops.items():
            res, X, ref, xi_t = simulate_states(loop, scenario)
            simulations[case][law], metrics[case][law] = res, res.metrics
            states[case][law] = (X, ref, xi_t)

    max_errors, locus, lyap = {}, None, {}
    if has:
        for case in ("1", "2"):
            X, ref, _ = states[case]["anpd"]
            res = simulations[case]["anpd"]
            keep = ~res.fallen
            for key, e in channel_errors(c, lin, X, ref, res.pitch_ref).items():
                if keep.any():
                    max_errors[key] = max(max_errors.get(key, 0.0), float(np.max(np.abs(e[keep]))))
        locus = anpd_locus(lin, jac_anpd, c, max_errors, locus_points)
        anpd = c.replace(law="anpd")
        f = lyapunov_function(model, anpd, nm)
        for case in ("1", "2"):
            X, ref, xi_t = states[case]["anpd"]
            res = simulations[case]["anpd"]
            trace = lyapunov_trace(f, res, X, ref, xi_t, nm.p0)
            lyap[case] = {"trace": trace, "summary": lyapunov_summary(
                trace, res.t, c.period, res.fallen, ref[2], res.disturbance)}
    class_k = class_k_conditions(c.c1, c.delta1, c.kp1) if has else []
    return Analysis(model, c, has, lin, ctrb, feedback, band_check, design, weights, poles, stable,
                    margins, simulations, metrics, max_errors, locus, class_k, lyap, duration)


# --- reports: poles.json, linear.json, analysis.json, analysis.md / .html and plots -------------

LABELS = {"pd": "PD", "anpd_band": "ANPD (band)", "lqr": "LQR", "npd": "NPD", "anpd": "ANPD"}
PLOTS = ("poles.png", "simulations.png", "lyapunov.png")


def _matrix(M):
    return [[_clean(v) for v in row] for row in np.atleast_2d(M)]


def _header(a: Analysis, kind):
    from .outputs import header_lines
    inputs = [(a.model.spec.path.name, a.model.spec.digest)]
    if a.has_controller:
        inputs.append((a.controller.path.name, a.controller.digest))
    return header_lines(kind, inputs)


def linear_dict(a: Analysis) -> dict:
    """linear.json: the upright linearisation, full and reduced, continuous and at the period."""
    lin = a.lin
    fd_A, fd_B = lin.finite_difference_error
    return {
        "generator": _header(a, "upright linearisation"),
        "robot": a.model.spec.name, "period": lin.period,
        "equilibrium": {"x": [0.0] * len(lin.state_names), "u": [0.0] * len(lin.input_names)},
        "state_names": lin.state_names, "input_names": lin.input_names,
        "A": _matrix(lin.A), "B": _matrix(lin.B), "Ad": _matrix(lin.Ad), "Bd": _matrix(lin.Bd),
        "reduced": {"state_names": list(REDUCED_STATES), "state_units": list(REDUCED_UNITS),
                    "input_names": [COMMON_INPUT],
                    "note": "z = T x; each wheel gets half of u_common (u = S u_common)",
                    "T": _matrix(lin.T), "S": _matrix(lin.S),
                    "A": _matrix(lin.Ar), "B": _matrix(lin.Br),
                    "Ad": _matrix(lin.Ard), "Bd": _matrix(lin.Brd)},
        "finite_difference_check": {"method": "python-control linearize, forward differences, eps 1e-6",
                                    "max_abs_error_A": _clean(fd_A), "max_abs_error_B": _clean(fd_B)},
    }


def poles_dict(a: Analysis) -> dict:
    """poles.json: open- and closed-loop poles as [re, im], continuous and under "discrete"."""
    P = a.poles

    def group(d):
        return {k: (None if v is None else pole_list(v)) for k, v in d.items()}
    return {
        "generator": _header(a, "poles"),
        "robot": a.model.spec.name, "period": a.lin.period,
        "closed_loop_state": "z = [x, v, pitch, pitch_rate] (+ int_x for an integral LQR), "
                             "common wheel command; closed_loop_full adds the differential "
                             "(heading) mode on the full state",
        "open_loop": pole_list(P["open_loop"]), "open_loop_reduced": pole_list(P["open_loop_reduced"]),
        "closed_loop": group(P["closed_loop"]), "closed_loop_full": group(P["closed_loop_full"]),
        "discrete": {"period": a.lin.period,
                     "open_loop": pole_list(P["discrete"]["open_loop"]),
                     "open_loop_reduced": pole_list(P["discrete"]["open_loop_reduced"]),
                     "closed_loop": group(P["discrete"]["closed_loop"]),
                     "closed_loop_full": group(P["discrete"]["closed_loop_full"])},
        "stable": a.stable,
    }


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return _finite(v)
    return v


def analysis_dict(a: Analysis) -> dict:
    """analysis.json: gains, margins, metrics, locus and Lyapunov results (everything but trajectories)."""
    fb = {}
    for name, f in a.feedback.items():
        if f is not None:
            fb[name] = {"gains": f.gains, "K": f.K, "K_full": f.K_full, "outer": f.outer,
                        "inner": f.inner, "inner_ref": f.inner_ref, "cascade_si": f.cascade,
                        "acts_on_differential_mode": f.differential, "residual": f.residual}
    care, gain = a.lqr.riccati_residual
    locus = None
    if a.locus is not None:
        locus = {}
        for name, s in a.locus.items():
            worst = [float(np.max(p.real)) for p in s["poles"]]
            radius = [float(np.max(np.abs(q))) for q in s["discrete_poles"]]
            first = s["first_unstable"]
            locus[name] = {
                "error": s["error"],
                "from": s["magnitudes"][0], "to": s["magnitudes"][-1],
                "max_real_part": max(worst), "max_spectral_radius": max(radius),
                "first_unstable_at": None if first is None else s["magnitudes"][first],
                "gains": s["gains"] if name != "joint" else None}
    return _jsonable({
        "generator": _header(a, "analysis"),
        "robot": a.model.spec.name,
        "controller": a.controller.path.name if a.has_controller else None,
        "law": a.controller.law if a.has_controller else None,
        "period": a.lin.period,
        "linearisation": {"finite_difference_error": a.lin.finite_difference_error,
                          "reduction_residual": a.lin.reduction_residual},
        "controllability": a.controllability,
        "feedback": fb,
        "anpd_band_equals_pd_with_band_gains": a.band_check,
        "lqr": {"weights": {"q": list(a.weights.q), "r": a.weights.r, "integral": a.weights.integral},
                "states": a.lqr.states, "K": a.lqr.K, "convention": "u_common = -K z",
                "riccati_residual": care, "gain_residual": gain, "cascade_si": a.lqr.cascade},
        "stable": a.stable, "own_loop": a.own, "own_loop_stable": a.own_stable,
        "unstable": a.unstable,
        "margins": a.margins,
        "metrics": a.metrics,
        "scenario_duration": a.duration,
        "max_errors": a.max_errors,
        "anpd_locus": locus,
        "structural_checks": [{"name": c.name, "holds": c.holds, "method": c.method,
                               "detail": c.detail} for c in a.model.checks],
        "class_k": [{"statement": s, "holds": h, "how": how} for s, h, how in a.class_k],
        "lyapunov": {case: v["summary"] for case, v in a.lyapunov.items()},
    })


def to_json(d) -> str:
    import json
    return json.dumps(_jsonable(d), indent=2) + "\n"


class Doc:
    """A report as a list of blocks, printed as Markdown or as standalone HTML.

    Inline text may use **bold**, `code` and bad(...) (a finding shown in red: in Markdown as
    GitHub math, $\\color{red}{\\textbf{...}}$, so keep it to plain words and digits).
    """
    RED = "\x00red:"

    def __init__(self):
        self.blocks = []

    def h(self, level, text):
        self.blocks.append(("h", level, text))

    def p(self, text):
        self.blocks.append(("p", text))

    def ul(self, items):
        self.blocks.append(("ul", list(items)))

    def table(self, header, rows):
        self.blocks.append(("table", list(header), [list(r) for r in rows]))

    def img(self, path, alt):
        self.blocks.append(("img", path, alt))

    def comment(self, text):
        self.blocks.append(("comment", text))

    @classmethod
    def bad(cls, text):
        import re
        if not re.fullmatch(r"[A-Za-z0-9 .,'()-]*", text):
            raise ValueError(f"red text must be plain words for GitHub math: {text!r}")
        return f"{cls.RED}{text}\x00"

    @classmethod
    def _inline_md(cls, text):
        import re
        return re.sub("\x00red:(.*?)\x00",
                      lambda m: "$\\color{red}{\\textbf{" + m.group(1) + "}}$",
                      str(text))

    @classmethod
    def _inline_html(cls, text):
        import html
        import re
        s = html.escape(str(text), quote=False)
        s = re.sub("\x00red:(.*?)\x00", r'<strong class="bad">\1</strong>', s)
        s = re.sub(r"\*\*(.+?)\*\*", r"<strong>\1</strong>", s)
        s = re.sub(r"`(.+?)`", r"<code>\1</code>", s)
        return s

    def markdown(self):
        out = []
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                out += ["#" * b[1] + " " + self._inline_md(b[2]), ""]
            elif kind == "p":
                out += [self._inline_md(b[1]), ""]
            elif kind == "ul":
                out += ["- " + self._inline_md(i) for i in b[1]] + [""]
            elif kind == "table":
                def cell(c):  # a literal | inside a cell would split it (|e|, |z|)
                    return self._inline_md(c).replace("|", "\\|")
                out.append("| " + " | ".join(cell(c) for c in b[1]) + " |")
                out.append("|" + "---|" * len(b[1]))
                out += ["| " + " | ".join(cell(c) for c in r) + " |" for r in b[2]]
                out.append("")
            elif kind == "img":
                out += [f"![{b[2]}]({b[1]})", ""]
            elif kind == "comment":
                out.append(f"<!-- {b[1]} -->")
        return "\n".join(out).rstrip("\n") + "\n"

    def html(self, title):
        import html
        out = ["<!DOCTYPE html>", '<html lang="en">', "<head>", '<meta charset="utf-8">',
               f"<title>{html.escape(title)}</title>",
               "<style>body{font-family:sans-serif;max-width:60em;margin:2em auto;padding:0 1em;"
               "line-height:1.4}table{border-collapse:collapse;margin:0.5em 0}"
               "td,th{border:1px solid #bbb;padding:2px 6px;text-align:right}"
               "th{background:#eee}.bad{color:#c00}img{max-width:100%}"
               "code{background:#f4f4f4;padding:0 2px}</style>", "</head>", "<body>"]
        for b in self.blocks:
            kind = b[0]
            if kind == "h":
                out.append(f"<h{b[1]}>{self._inline_html(b[2])}</h{b[1]}>")
            elif kind == "p":
                out.append(f"<p>{self._inline_html(b[1])}</p>")
            elif kind == "ul":
                out.append("<ul>" + "".join(f"<li>{self._inline_html(i)}</li>" for i in b[1]) + "</ul>")
            elif kind == "table":
                out.append("<table><tr>" + "".join(f"<th>{self._inline_html(c)}</th>" for c in b[1])
                           + "</tr>")
                out += ["<tr>" + "".join(f"<td>{self._inline_html(c)}</td>" for c in r) + "</tr>"
                        for r in b[2]]
                out.append("</table>")
            elif kind == "img":
                out.append(f'<p><img src="{html.escape(b[1])}" alt="{html.escape(b[2])}"></p>')
            elif kind == "comment":
                out.append(f"<!-- {html.escape(b[1])} -->")
        out += ["</body>", "</html>"]
        return "\n".join(out) + "\n"


def _g(v, digits=4):
    """A number for a table: 4 significant digits, inf, or a dash for None."""
    if v is None:
        return "-"
    if isinstance(v, str):
        return "∞" if v == "inf" else ("-∞" if v == "-inf" else v)
    v = float(v)
    if math.isnan(v):
        return "-"
    if math.isinf(v):
        return "∞" if v > 0 else "-∞"
    text = f"{v:.{digits}g}"
    return "0" if float(text) == 0 else text


def _pole_text(p, digits=5):
    re, im = _clean(p.real, digits), _clean(abs(p.imag), digits)
    if im == 0:
        return f"{re:.{digits}g}"
    return f"{re:.{digits}g} ± {im:.{digits}g}j"


def _pole_rows(poles, period=None):
    """Rows (pole, [|z|], wn, zeta) with each conjugate pair once."""
    rows = []
    for r in pole_table(poles, period):
        if r["im"] < -1e-12:
            continue
        row = [_pole_text(complex(r["re"], r["im"]))]
        if period is not None:
            row.append(_g(r["magnitude"], 6))
        row += [_g(r["wn"]), _g(r["zeta"])]
        rows.append(row)
    return rows


def _verdict(stable):
    return "stable" if stable else Doc.bad("UNSTABLE")


def _matrix_table(doc, M, rows, cols):
    doc.table([""] + list(cols), [[f"**{r}**"] + [_g(v, 5) for v in row]
                                  for r, row in zip(rows, np.atleast_2d(M))])


def _interval_text(intervals, limit=8):
    if not intervals:
        return "never"
    parts = [f"{a:.2f}-{b:.2f} s" for a, b in intervals[:limit]]
    if len(intervals) > limit:
        parts.append(f"and {len(intervals) - limit} more")
    return ", ".join(parts)


def analysis_doc(a: Analysis, command: str = "") -> Doc:
    """The report: linearisation, controllability, poles, margins, metrics, Lyapunov conditions."""
    doc = Doc()
    spec, c, lin = a.model.spec, a.controller, a.lin
    for line in _header(a, "analysis report"):
        doc.comment(line)
    title = f"Stability analysis of `{spec.name}`" + (f" with `{c.path.name}`" if a.has_controller else "")
    doc.h(1, title)
    if command:
        doc.p(f"Made by `{command}`. Sign convention: a law's linear form is u = K x; "
              f"the LQR is u = -K z. Control period T = {_g(lin.period)} s.")

    # -- summary
    doc.h(2, "Summary")
    items = []
    for name in LAWS:
        s = a.stable[name]
        if s is None:
            continue
        cp = a.poles["closed_loop"][name]
        dp = a.poles["discrete"]["closed_loop"][name]
        items.append(f"**{LABELS[name]}** closed loop at upright: continuous {_verdict(s['continuous'])} "
                     f"(max Re s = {_g(stability_figure(cp))} 1/s), sampled at T {_verdict(s['discrete'])} "
                     f"(max |z| = {_g(stability_figure(dp, True), 6)})")
    if a.has_controller:
        own = a.own
        items.append(f"The controller's law is **{c.law}**; its own loop is **{LABELS[own]}** "
                     f"(`--require-stable` checks it): " + _verdict(a.own_stable) + ".")
    if a.locus is not None:
        bad = [k for k, s in a.locus.items() if s["first_unstable"] is not None]
        if bad:
            items.append("ANPD beyond its band: the effective-gain linearisation is "
                         + Doc.bad("unstable") + " for large errors in "
                         + ", ".join(f"{k} ({_locus_onset(a.locus[k])})" for k in bad)
                         + " (a describing-gain argument, not a proof; see the locus below).")
        else:
            items.append("ANPD beyond its band: every effective-gain linearisation up to the "
                         "largest simulated errors is stable.")
    ctr = a.controllability
    items.append(f"Controllability: rank {ctr['full']['rank']}/{ctr['full']['states']} with both wheel "
                 f"inputs, {ctr['common']['rank']}/{ctr['common']['states']} with the common command, "
                 f"{ctr['reduced']['rank']}/{ctr['reduced']['states']} on the reduced state. "
                 "The heading (differential wheel mode) is not controlled by any of these laws.")
    if a.lyapunov:
        shares = " and ".join(f"{100 * v['summary']['share_positive']:.1f} % (case {k})"
                              for k, v in a.lyapunov.items())
        fell = [k for k in a.lyapunov if a.metrics[k]["anpd"]["fallen"]]
        note = (f" (samples before the fall in case {', '.join(fell)})" if fell else "")
        if any(v["summary"]["positive"] for v in a.lyapunov.values()):
            items.append(f"Lyapunov function (34) along the simulated ANPD loops: V' > 0 on {shares} of "
                         f"the samples{note}, so (41) does " + Doc.bad("not hold") + " on this robot "
                         "(it assumes the fully actuated closed loop (39); ERRATA 9).")
        else:
            items.append(f"Lyapunov function (34) along the simulated ANPD loops: V' ≤ 0 at every "
                         f"sample{note}; consistent with (41) on these runs, although (39) is not this "
                         "robot's closed loop.")
    doc.ul(items)

    # -- linearisation
    doc.h(2, "Linearisation at upright")
    fd_A, fd_B = lin.finite_difference_error
    doc.p(f"x' = A x + B u at x = 0, u = 0, ξ = 0 from the exact CasADi Jacobians of the derived "
          f"model; state x = [{', '.join(lin.state_names)}], input u = [{', '.join(lin.input_names)}]. "
          f"Cross-check against python-control's finite-difference `linearize` (forward differences, "
          f"step 1e-6): max |A - A_fd| = {_g(fd_A, 3)}, max |B - B_fd| = {_g(fd_B, 3)}.")
    doc.p("A =")
    _matrix_table(doc, lin.A, lin.state_names, lin.state_names)
    doc.p("B =")
    _matrix_table(doc, lin.B, lin.state_names, lin.input_names)
    doc.p(f"The laws act on the **reduced state** z = [x, v, pitch, pitch_rate] (m, m/s, rad, rad/s), "
          f"z = T x, with one **common command** u_c (N m in all; each wheel gets u_c / 2). The closed "
          f"loops below are analysed on z; the reduced model is exact for this robot "
          f"(invariance residual {_g(lin.reduction_residual, 3)}).")
    doc.p("Ar =")
    _matrix_table(doc, lin.Ar, REDUCED_STATES, REDUCED_STATES)
    doc.p("Br =")
    _matrix_table(doc, lin.Br, REDUCED_STATES, [COMMON_INPUT])
    doc.p(f"Zero-order hold at T = {_g(lin.period)} s (python-control `c2d`): Ad, Bd are in "
          "linear.json.")

    # -- controllability
    doc.h(2, "Controllability")
    rows = []
    for key, label in (("full", "(A, B), both wheel torques"), ("common", "(A, B S), common command"),
                       ("reduced", "(Ar, Br), reduced state")):
        info = ctr[key]
        rows.append([label, f"{info['rank']} / {info['states']}",
                     ", ".join(f"`{d}`" for d in info["uncontrollable"]) or "none"])
    doc.table(["pair", "rank", "uncontrollable directions"], rows)
    doc.p("Plainly: the differential wheel mode (phi_l - phi_r and its rate, i.e. the heading) is "
          "**not controllable by the common command**, and the cascade sends the same command to both "
          "wheels, so the **heading is not controlled at all**: it keeps a double pole at s = 0 "
          "(z = 1) in every closed loop below (`closed_loop_full` in poles.json). Balancing and "
          "position are analysed on the reduced state, which is controllable.")

    # -- poles
    doc.h(2, "Poles")
    doc.img("poles.png", "pole map: open loop, PD, ANPD band, LQR and the ANPD locus")
    doc.h(3, "Open loop")
    doc.table(["pole (1/s)", "wn (rad/s)", "ζ"], _pole_rows(a.poles["open_loop"]))
    doc.p("Sampled at T (z-plane; wn and ζ from s = ln z / T):")
    doc.table(["pole", "|z|", "wn (rad/s)", "ζ"], _pole_rows(a.poles["discrete"]["open_loop"], lin.period))
    for name in LAWS:
        if a.stable[name] is None:
            continue
        doc.h(3, f"{LABELS[name]} closed loop")
        doc.p(_law_text(a, name))
        s = a.stable[name]
        doc.p(f"Continuous: {_verdict(s['continuous'])}.")
        doc.table(["pole (1/s)", "wn (rad/s)", "ζ"], _pole_rows(a.poles["closed_loop"][name]))
        doc.p(f"At T = {_g(lin.period)} s (zero-order hold, the command computed at each sample): "
              f"{_verdict(s['discrete'])}.")
        doc.table(["pole", "|z|", "wn (rad/s)", "ζ"],
                  _pole_rows(a.poles["discrete"]["closed_loop"][name], lin.period))

    # -- locus
    if a.locus is not None:
        doc.h(3, "ANPD beyond its band: the locus of effective gains")
        doc.p("Outside |e| > δ the ANPD gains are k |e|^(c-1). Holding each channel's gain at "
              "k |e|^(c-1) and linearising gives the locus on the pole map as |e| sweeps from δ to the "
              f"largest error of the ANPD runs of cases 1 and 2 ({_g(a.duration)} s each); the other "
              "channels stay at their band gains, and \"joint\" moves all four together. This is a "
              "frozen-gain (describing-gain) picture, not a stability proof for the nonlinear loop.")
        rows = []
        for name, sweep in a.locus.items():
            first = sweep["first_unstable"]
            worst = max(float(np.max(p.real)) for p in sweep["poles"])
            radius = max(float(np.max(np.abs(q))) for q in sweep["discrete_poles"])
            if name == "joint":
                span = "all channels, δ to max"
                gains = "-"
            else:
                span = f"|{sweep['error']}| {_g(sweep['magnitudes'][0])} to {_g(sweep['magnitudes'][-1])}"
                gains = f"{_g(sweep['gains'][0])} to {_g(sweep['gains'][-1])}"
            rows.append([name, span, gains, _g(worst), _g(radius, 6),
                         "stable throughout" if first is None else
                         Doc.bad("unstable") + " " + _locus_onset(sweep)])
        doc.table(["sweep", "error range", "effective gain", "max Re s", "max |z|", "verdict"], rows)

    # -- margins
    doc.h(2, "Margins")
    doc.p("Each loop is broken at one point with the others closed (L in the negative-feedback "
          "convention). Four methods: python-control `stability_margins` (SISO); the crossings on a "
          "dense frequency grid; the exact stable range of the loop gain from the eigenvalues of "
          "A - k B C; python-control `disk_margins` (balanced), and the Nyquist count "
          "Z = N + P (0 when the closed loop is stable). A gain margin below 1 (negative dB) is a "
          "lower margin: these loops are open-loop unstable, so lowering the gain destabilises them. "
          "Phase margins are the smallest lag or lead that puts L on -1. Values that "
          "`stability_margins` reports but no other method finds are flagged spurious.")
    rows = []
    for name in ("pd", "anpd_band", "lqr"):
        for m in a.margins.get(name, []):
            fr, rng, dk, ny, sm = m["frequency"], m["gain_range"], m["disk"], m["nyquist"], m["stability_margins"]
            gain = "nominal unstable" if rng is None else f"{_g(rng['low_db'], 3)} / {_g(rng['high_db'], 3)} dB"
            pm = f"{_g(fr['pm_deg'], 3)}° {fr['pm_side'] or ''}".strip()
            spur = "; ".join(f"{s['kind']} {_g(s['value'], 3)} at {_g(s['omega'], 3)} rad/s"
                             for s in m["spurious"]) or "none"
            rows.append([LABELS[name], m["loop"], "T" if m["discrete"] else "cont.", gain, pm,
                         f"{_g(dk['alpha'], 3)}: {_g(dk['gain_interval'][0], 3)}-{_g(dk['gain_interval'][1], 3)}, "
                         f"±{_g(dk['pm_deg'], 3)}°",
                         f"{ny['Z']}" if ny["Z"] == 0 else Doc.bad(str(ny["Z"])),
                         f"{_g(sm['gm'], 4)} / {_g(sm['pm_deg'], 3)}°", spur])
    doc.table(["law", "loop", "time", "gain margin (eigenvalues, low / high)", "phase margin (grid)",
               "disk: α, gains, phase", "Nyquist Z", "stability_margins gm / pm", "spurious"], rows)
    doc.p("Break points: **plant input** = the common command (all feedback passes there); **pitch "
          "loop** = the inner feedback torque, position loop closed; **position loop** = the pitch "
          "reference, pitch loop closed.")

    # -- simulations
    doc.h(2, "Simulated metrics")
    doc.p(f"Cases 1 and 2 of the paper ({_g(a.duration)} s, the jerk-limited 0.5 m move; case 2 adds "
          "the pitch pulse of ERRATA 6) on the nonlinear plant with the same guards (fall cut-off, "
          "torque clamp) and RK4 substeps. LQR is full-state feedback u_c = -K (z - z_ref) on the "
          "measured state; PD, NPD and ANPD use the controller's gains.")
    doc.img("simulations.png", "position and pitch of each law in cases 1 and 2")
    rows = []
    for case, per_law in a.metrics.items():
        for law, m in per_law.items():
            rows.append([case, LABELS[law], _g(m["position"]["rmse"]), _g(m["position"]["mae"]),
                         _g(m["angle"]["rmse"]), _g(m["angle"]["mae"]), _g(m["max_abs_pitch"]),
                         _g(m["settling_time"]), _g(m["control_effort"]),
                         Doc.bad("fell") if m["fallen"] else "no"])
    doc.table(["case", "law", "position RMSE (m)", "position MAE (m)", "angle RMSE (rad)",
               "angle MAE (rad)", "max |pitch| (rad)", "settling (s)", "effort (N² m² s)", "fallen"], rows)

    # -- Lyapunov
    doc.h(2, "Lyapunov conditions of Theorem 1")
    doc.p("Checked, not assumed. Symbolic conditions first (SymPy, for the given numbers), then the "
          "Lyapunov function (34) along the simulated closed loops.")
    rows = [[ch.name, "yes" if ch.holds else Doc.bad("no"), ch.method + (f" ({ch.detail})" if ch.detail else "")]
            for ch in a.model.checks if ch.name != "upright equilibrium (q = 0, q' = 0, u = 0)"]
    rows += [[s, "yes" if h else Doc.bad("no"), how] for s, h, how in a.class_k]
    doc.table(["condition", "holds", "how"], rows)
    if a.has_controller:
        doc.p(f"The class-K function of eq. (37) is checked as c(|e|) = φ |e|^c1 for |e| > δ1 and "
              f"φ δ1^(c1-1) |e| inside, with c1 = {_g(c.c1)}, δ1 = {_g(c.delta1)} and φ = k_p1 / 2 = "
              f"{_g(c.kp1 / 2)} (any 0 < φ < k_p1 will do). As printed, (37) writes φ e |e|^(c1-1), "
              "which is odd in e and negative for e < 0, so it is not a function of |e|; and Lemma 1 "
              "asks g(λ) ≥ c(|λ|) for every λ, which no odd g can meet for λ < 0. What the integral "
              "needs, and what is checked, is sign(λ) g(λ) ≥ c(|λ|).")
    if a.lyapunov:
        doc.p("V(e, e') = ½ e'ᵀ M(q) e' + ∫₀^e μᵀ K_p(μ) dμ (eq. 34) with J_e = M(q) the mass matrix, "
              "e = q_d - q (wheels at x_ref / R, pitch at the law's pitch reference), e' = q_d' - q' "
              "(the pitch reference held between samples, as the law holds it), and the integral "
              "term (35) in closed form for the fal gains over the two controlled channels: the "
              "position error (k_p1) and the pitch error (k_p2). V' is its exact derivative along "
              "the plant's flow with the applied (guarded) torque and the disturbance. The "
              "differential wheel error has no potential term, so V is only positive semi-definite "
              "in e, and the kinetic (J) and controller (gain × error²) terms have different units.")
        doc.img("lyapunov.png", "V and V' along the ANPD runs of cases 1 and 2")
        rows = []
        for case, v in a.lyapunov.items():
            s = v["summary"]
            share = f"{100 * s['share_positive']:.1f} %"
            rows.append([case, s["samples"], share if s["positive"] == 0 else share + " " + Doc.bad("(violates 41)"),
                         f"{100 * s['share_rising']:.1f} %", _g(s["V_max"]), _g(s["Vdot_max"]),
                         _interval_text(s["intervals"])])
        doc.table(["case", "samples", "V' > 0", "V rising between samples", "max V", "max V'",
                   "when V' > 0"], rows)
    doc.h(3, "What holds and what does not")
    items = [_structure_text(a),
             "Eq. (41) gives V' ≤ 0 only (negative **semi**-definite: V' = 0 whenever e' = 0, "
             "whatever e). That is **stability, not asymptotic stability**: Theorem 1's claim of "
             "asymptotic stability needs an extra argument such as LaSalle's invariance principle "
             "(ERRATA 10).",
             _actuation_text(a)]
    if a.lyapunov:
        share = ", ".join(f"case {k}: {100 * v['summary']['share_positive']:.1f} %"
                          for k, v in a.lyapunov.items())
        where = []
        for k, v in a.lyapunov.items():
            s = v["summary"]
            parts = []
            if s["while_accelerating"] is not None:
                parts.append(f"{100 * s['while_accelerating']:.0f} % while the reference accelerates")
            if s["while_disturbed"] is not None:
                parts.append(f"{100 * s['while_disturbed']:.0f} % during the pulse")
            if parts:
                where.append(f"case {k}: " + ", ".join(parts))
        if any(v["summary"]["positive"] for v in a.lyapunov.values()):
            items.append("Consequently V' > 0 on a share of the simulated samples (" + share + "): "
                         + Doc.bad("the Lyapunov argument of Theorem 1 does not hold for this robot")
                         + "." + (" Of those samples, " + "; ".join(where) + "." if where else ""))
        else:
            items.append("Along the simulated runs V' ≤ 0 at every sample (" + share + "): no "
                         "counter-example here, but that is evidence on two runs, not a proof.")
    if a.has_controller and a.stable["anpd_band"] is not None:
        s = a.stable["anpd_band"]
        items.append("What does hold is local: inside the threshold band ANPD is exactly linear, so "
                     "Lyapunov's indirect method applies to the upright equilibrium; its linearisation "
                     "(the ANPD band loop above) is "
                     + ("asymptotically stable, so upright is locally exponentially stable for the "
                        "balancing and position states (not the heading)" if s["continuous"] and s["discrete"]
                        else Doc.bad("not asymptotically stable")) + ".")
    doc.ul(items)
    return doc


def _structure_text(a: Analysis):
    """What the symbolic checks show, from their outcomes."""
    checks = {c.name: c.holds for c in a.model.checks}
    spd = checks.get("mass matrix symmetric") and checks.get("mass matrix positive definite")
    skew = checks.get("M' - 2C skew-symmetric")
    text = ("M(q) is symmetric positive definite" if spd else
            "M(q) is " + Doc.bad("not shown symmetric positive definite")) + " and M' - 2C is " + (
        "skew-symmetric" if skew else Doc.bad("not skew-symmetric")) + \
        " (the structural properties the proof of Theorem 1 uses)"
    if not a.class_k:
        return text + "; without a controller the class-K conditions of eq. (37) are not checked."
    if all(h for _, h, _ in a.class_k):
        return text + ("; the class-K conditions of eq. (37) hold for the given c1 and δ1, so the "
                       "potential term of (34) is positive definite and radially unbounded.")
    return text + "; the class-K conditions of eq. (37) " + Doc.bad("fail") + " for the given c1 and δ1."


def _actuation_text(a: Analysis):
    """Why (39) is not the robot's closed loop, from the model's input matrix and gravity."""
    import sympy as sp
    model, lin = a.model, a.lin
    n, m = len(model.spec.q), len(model.spec.u)
    ia = lin.slots[2]
    B = model.input_matrix
    if B is None:
        rank, pitch_row_zero = np.linalg.matrix_rank(lin.B[n:]), bool(np.allclose(lin.B[n + ia], 0))
    else:
        rank, pitch_row_zero = B.rank(), all(sp.simplify(v) == 0 for v in B.row(ia))
    gravity = sp.simplify(model.gravity_vector[ia]) != 0
    text = ("The closed loop (39) is the computed-torque law (24) applied to every coordinate, i.e. it "
            f"assumes **full actuation**. This robot has {m} inputs for {n} coordinates (input matrix "
            f"rank {rank})")
    if rank >= n:
        return text + ", so (24) can be applied; the cascade it actually runs still differs from (24)."
    if pitch_row_zero:
        text += ("; τ3 = 0 (ERRATA 9): no motor acts on the pitch, so the pitch row of (24)"
                 + (", which carries the gravity torque G_pitch(q)," if gravity else "")
                 + " cannot be applied")
    else:
        text += ("; the motors act on the pitch only through their reaction torque, tied to the wheel "
                 "torques, so the pitch row of (24) cannot be applied independently (ERRATA 9)")
    return text + (". So (39)-(41) are not the robot's closed loop: the cascade of Fig. 2 that it "
                   "runs moves the pitch reference, saturates it and clamps the torque.")


def _locus_onset(sweep):
    first = sweep["first_unstable"]
    if first == 0:
        return "already at the band (δ)"
    if sweep["error"] == "all":
        return f"from {100 * sweep['magnitudes'][first]:.0f} % of each error range"
    return f"from |{sweep['error']}| = {_g(sweep['magnitudes'][first])}"


def _law_text(a: Analysis, name):
    lin = a.lin
    if name == "lqr":
        d, w = a.lqr, a.weights
        care, gain = d.riccati_residual
        txt = (f"Continuous LQR (python-control `lqr`) on [{', '.join(d.states)}], Q = diag({', '.join(_g(v) for v in np.diag(d.Q))}), "
               f"R = {_g(w.r)}: u_c = -K z with K = [{', '.join(_g(v, 5) for v in d.K.ravel())}]. "
               f"Riccati residual {_g(care, 2)}, |K - R⁻¹BᵀP| = {_g(gain, 2)}.")
        cas = d.cascade
        if cas:
            txt += " As cascade PD gains (SI): " + ", ".join(f"{k} = {_g(v)}" for k, v in cas.items()) + "."
        return txt
    fb = a.feedback[name]
    g = fb.gains
    txt = (f"Linear form from differentiating the {'PD' if name == 'pd' else 'ANPD'} law (CasADi) at upright: "
           f"u_c = K z with K = [{', '.join(_g(v, 5) for v in fb.K.ravel())}] "
           f"(= kp2·kp1, kp2·kd1, kp2, kd2 in SI when the units are SI); pitch_ref = "
           f"[{', '.join(_g(v, 5) for v in fb.outer.ravel())}] z.")
    if name == "pd":
        txt += " Gains: " + ", ".join(f"{k} = {_g(v)}" for k, v in g.items()) + "."
    else:
        bg = band_gains(a.controller)
        txt += (" Inside its band ANPD is exactly linear with gains k δ^(c-1): "
                + ", ".join(f"{k} = {_g(v)}" for k, v in bg.items())
                + f"; its linearisation equals PD's with those gains (max |ΔK| = {_g(a.band_check, 2)})"
                + (" (ANPD's model compensation adds nothing at upright)." if a.band_check < 1e-9 else
                   " (the difference is ANPD's model compensation)."))
    if fb.differential > 1e-12:
        txt += f" It acts on the differential mode too (|d(τl - τr)/dx| = {_g(fb.differential, 3)})."
    return txt


def _figure(width, height):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    fig = Figure(figsize=(width, height), dpi=100)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path):
    fig.savefig(path, format="png", metadata={"Software": None})


COLOURS = {"open_loop": "0.45", "pd": "tab:blue", "anpd_band": "tab:orange", "lqr": "tab:green",
           "npd": "tab:purple", "anpd": "tab:orange",
           "kp1": "tab:red", "kd1": "tab:brown", "kp2": "tab:pink", "kd2": "tab:olive", "joint": "black"}
MARKERS = {"open_loop": "x", "pd": "o", "anpd_band": "s", "lqr": "^"}


def _tracked(pole_sets):
    """Poles of a sweep (list of arrays) reordered so that column j follows one branch."""
    from scipy.optimize import linear_sum_assignment
    out = [np.asarray(pole_sets[0], complex)]
    for poles in pole_sets[1:]:
        poles = np.asarray(poles, complex)
        cost = np.abs(out[-1][:, None] - poles[None, :])
        _, order = linear_sum_assignment(cost)
        out.append(poles[order])
    return np.array(out)


def plot_poles(a: Analysis, path):
    """poles.png: s-plane (left) and z-plane near z = 1 (right): open loop, closed loops, ANPD locus."""
    fig = _figure(11, 5)
    ax_s, ax_z = fig.subplots(1, 2)
    sets = {"open_loop": (a.poles["open_loop_reduced"], a.poles["discrete"]["open_loop_reduced"])}
    for name in LAWS:
        if a.poles["closed_loop"][name] is not None:
            sets[name] = (a.poles["closed_loop"][name], a.poles["discrete"]["closed_loop"][name])
    markers_s = np.concatenate([v[0] for v in sets.values()])
    markers_z = np.concatenate([v[1] for v in sets.values()])
    shown_s, shown_z = markers_s, markers_z
    if a.locus is not None:
        for name, sweep in a.locus.items():
            ps, pz = _tracked(sweep["poles"]), _tracked(sweep["discrete_poles"])
            label = f"locus {name}" + ("" if name == "joint" else f" (|{sweep['error']}|)")
            for j in range(ps.shape[1]):
                ax_s.plot(ps[:, j].real, ps[:, j].imag, "-", color=COLOURS[name], lw=1, alpha=0.8,
                          label=label if j == 0 else None)
                ax_z.plot(pz[:, j].real, pz[:, j].imag, "-", color=COLOURS[name], lw=1, alpha=0.8)
            ax_s.plot(ps[-1].real, ps[-1].imag, ".", color=COLOURS[name], ms=5)
            ax_z.plot(pz[-1].real, pz[-1].imag, ".", color=COLOURS[name], ms=5)
            shown_s = np.concatenate([shown_s, ps.ravel()])
            shown_z = np.concatenate([shown_z, pz.ravel()])
    for name, (ps, pz) in sets.items():
        label = "open loop (reduced)" if name == "open_loop" else LABELS[name]
        ax_s.plot(ps.real, ps.imag, MARKERS[name], color=COLOURS[name], ms=8, mfc="none", mew=1.6, label=label)
        ax_z.plot(pz.real, pz.imag, MARKERS[name], color=COLOURS[name], ms=8, mfc="none", mew=1.6)
    # s-plane window: everything but far-left poles (listed in the title instead).
    left = max(-30.0, float(np.min(shown_s.real)))
    re_hi = max(2.0, float(np.max(shown_s.real)))
    im = max(2.0, float(np.max(np.abs(shown_s[shown_s.real >= left].imag))))
    ax_s.set_xlim(left * 1.05 - 0.5, re_hi * 1.05 + 0.5)
    off = sorted({_pole_text(p, 4) for p in markers_s if p.real < ax_s.get_xlim()[0]})
    ax_s.set_ylim(-1.1 * im, 1.1 * im)
    ax_s.axvline(0, color="0.6", lw=0.8)
    ax_s.axhline(0, color="0.85", lw=0.8)
    ax_s.set_xlabel("Re s (1/s)")
    ax_s.set_ylabel("Im s (rad/s)")
    ax_s.set_title("continuous" + (f" (off chart: {', '.join(off[:3])})" if off else ""), fontsize=9)
    ax_s.legend(fontsize=7, loc="best")
    theta = np.linspace(0, 2 * np.pi, 400)
    ax_z.plot(np.cos(theta), np.sin(theta), color="0.6", lw=0.8)
    near = shown_z[np.abs(shown_z - 1) < 0.5]
    span = max(0.05, float(np.max(np.abs(near - 1)))) * 1.15 if near.size else 0.5
    ax_z.set_xlim(1 - span, 1 + span)
    ax_z.set_ylim(-span, span)
    ax_z.set_aspect("equal")
    ax_z.set_xlabel("Re z")
    ax_z.set_ylabel("Im z")
    far = sorted({_pole_text(p, 4) for p in markers_z if abs(p - 1) >= span})
    ax_z.set_title(f"sampled at T = {_g(a.lin.period)} s, near z = 1"
                   + (f" (off chart: {', '.join(far[:3])})" if far else ""), fontsize=9)
    fig.suptitle(f"{a.model.spec.name}: poles on z = [x, v, pitch, pitch_rate]", fontsize=10)
    fig.tight_layout()
    _save(fig, path)


def plot_simulations(a: Analysis, path):
    """simulations.png: position and pitch of every law in cases 1 and 2."""
    fig = _figure(11, 6.5)
    axes = fig.subplots(2, 2, sharex=True)
    for row, case in enumerate(a.simulations):
        for law, res in a.simulations[case].items():
            axes[row, 0].plot(res.t, res.x, color=COLOURS[law], lw=1.2, label=LABELS[law])
            axes[row, 1].plot(res.t, res.pitch, color=COLOURS[law], lw=1.2, label=LABELS[law])
        any_res = next(iter(a.simulations[case].values()))
        axes[row, 0].plot(any_res.t, any_res.x_ref, "k--", lw=0.8, label="reference")
        axes[row, 0].set_ylabel(f"case {case}: position (m)")
        axes[row, 1].set_ylabel(f"case {case}: pitch (rad)")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=8)
    fig.tight_layout()
    _save(fig, path)


def plot_lyapunov(a: Analysis, path):
    """lyapunov.png: V and V' along the ANPD runs, V' > 0 shaded."""
    fig = _figure(11, 6.5)
    axes = fig.subplots(len(a.lyapunov), 2, sharex=True, squeeze=False)
    for row, (case, v) in enumerate(a.lyapunov.items()):
        t = a.simulations[case]["anpd"].t
        tr, s = v["trace"], v["summary"]
        axes[row, 0].plot(t, tr["V"], color="tab:orange", lw=1.2, label="V")
        axes[row, 0].plot(t, tr["kinetic"], color="0.5", lw=0.8, label="½ e'ᵀ M e'")
        axes[row, 0].plot(t, tr["potential"], color="tab:blue", lw=0.8, label="∫ μᵀ K_p(μ) dμ")
        axes[row, 1].plot(t, tr["Vdot"], color="tab:orange", lw=1.0)
        axes[row, 1].axhline(0, color="0.6", lw=0.8)
        for ax in axes[row]:
            for start, end in s["intervals"]:
                ax.axvspan(start, end, color="tab:red", alpha=0.15, lw=0)
        axes[row, 0].set_ylabel(f"case {case}: V")
        axes[row, 1].set_ylabel(f"case {case}: V' (red: V' > 0)")
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    fig.tight_layout()
    _save(fig, path)


def write_report(a: Analysis, folder, command=""):
    """Write analysis.md, analysis.html, analysis.json, linear.json, poles.json and the PNGs."""
    from pathlib import Path
    folder = Path(folder)
    doc = analysis_doc(a, command)
    (folder / "linear.json").write_text(to_json(linear_dict(a)))
    (folder / "poles.json").write_text(to_json(poles_dict(a)))
    (folder / "analysis.json").write_text(to_json(analysis_dict(a)))
    (folder / "analysis.md").write_text(doc.markdown())
    (folder / "analysis.html").write_text(doc.html(f"twsbgen analysis: {a.model.spec.name}"))
    plot_poles(a, folder / "poles.png")
    plot_simulations(a, folder / "simulations.png")
    if a.lyapunov:
        plot_lyapunov(a, folder / "lyapunov.png")
