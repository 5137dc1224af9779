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

The files `twsbgen analyze` writes (JSON, Markdown, HTML, PNG) are made by twsbgen.analysis_report.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field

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
    il, ir, ia = spec.slots
    R = spec.wheel_radius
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
    Ad, Bd = discretise(*reduced_linearisation(model), period)
    K, _, _ = control.dlqr(Ad, Bd, np.diag(q), np.atleast_2d(r))
    k = -np.asarray(K).ravel()
    gains = cascade_form(k)
    if gains is None:
        raise TwsbError(f"the LQR feedback {k.round(4).tolist()} has no cascade form with positive gains")
    return gains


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
    slots = spec.slots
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
        self.law = build_law(model, controller)
        law = self.law
        meas = ca.SX.sym("meas", 6)
        ref = ca.SX.sym("ref", 3)
        cp = ca.SX.sym("cp", len(law.parameters))
        r_in = ca.SX.sym("pitch_ref_in")
        out = law.to_casadi([meas[i] for i in range(6)], [ref[i] for i in range(3)],
                            [cp[i] for i in range(cp.numel())], pitch_ref_in=r_in)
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

    def boundary(grid, never):
        """The stability edge between the first unstable gain of ``grid`` and the one before."""
        for prev, k in zip(grid[:-1], grid[1:]):
            if not loop.stable_with_gain(k):
                return edge(prev, k)
        return never

    k_max = boundary(np.logspace(0, math.log10(high), points), math.inf)
    k_min = boundary(np.logspace(0, math.log10(low), points), 0.0)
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

    def at(w):
        return frequency_response(loop, np.array([w]))[0]

    def mag(w):
        return abs(at(w)) - 1

    def imag(w):
        return at(w).imag

    gain_cross = []
    for w in _crossings(mag, omega, np.abs(H) - 1):
        phase = math.degrees(np.angle(at(w)))
        lag = (phase + 180) % 360
        gain_cross.append((w, lag, (360 - lag) % 360))
    phase_cross = []
    for w in _crossings(imag, omega, H.imag):
        value = at(w)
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
    band = band_gains(c)

    def band_cp(effective):
        return jac.cp(**anpd_gains_from_linear({**band, **effective}, c.c1, c.c2, c.delta1, c.delta2))

    def poles_for(effective):
        fb = linear_feedback(lin, jac, band_cp(effective))
        Ac, Acd = closed_loop_matrices(lin, fb)
        return np.linalg.eigvals(Ac), np.linalg.eigvals(Acd)

    ranges = {}                     # gain -> (error, delta, c, k, largest |error|)
    for gain, (error, cexp, delta) in CHANNELS.items():
        d = getattr(c, delta)
        top = max(d, float(max_errors.get(error, d)))
        ranges[gain] = (error, d, getattr(c, cexp), getattr(c, gain), top)
    sweeps = {}
    for gain, (error, d, cx, k, top) in ranges.items():
        mags = np.geomspace(d, top, points) if top > d else np.array([d])
        gains = k * mags ** (cx - 1)
        poles = [poles_for({gain: g}) for g in gains]
        sweeps[gain] = {"error": error, "magnitudes": mags, "gains": gains,
                        "poles": [p for p, _ in poles], "discrete_poles": [q for _, q in poles]}
    frac = np.linspace(0, 1, points)
    joint_gains, joint_poles = [], []
    for f in frac:
        eff = {gain: k * (d * (top / d) ** f) ** (cx - 1) for gain, (_, d, cx, k, top) in ranges.items()}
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
    result = loop.result(t, ref, xi, y)
    xi_t = _disturbance_at_samples(loop, scenario, t)
    return result, X, ref, xi_t


def _disturbance_at_samples(loop, scenario, t):
    k = loop.numeric.k
    xi = np.zeros((len(t), k))
    if scenario.case == "2" and k:
        xi[:, loop.disturbance_slot] = loop.pulse(scenario, t)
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
        # The cascade's plant, guards, delays and scenarios; only the law differs.
        law_states = 1 if integral else 0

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
    il, ir, ia = spec.slots
    x, u, xi, p = nm.x, nm.u, nm.xi, nm.p
    r = ca.SX.sym("r", 3)
    a_ref = ca.SX.sym("a_ref")
    R = p[spec.wheel_radius_index]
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
    from .spec import CONTROLLER_DEFAULTS, controller_defaults
    return controller_defaults(period=period,
                               integration_step=min(CONTROLLER_DEFAULTS["integration_step"], period))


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
    # Case 2 pushes through a disturbance input; a robot without one is analysed on case 1.
    cases = ("1", "2") if model.spec.xi else ("1",)
    for case in cases:
        scenario = Scenario(case=case, duration=duration)
        simulations[case], metrics[case], states[case] = {}, {}, {}
        for law, loop in loops.items():
            res, X, ref, xi_t = simulate_states(loop, scenario)
            simulations[case][law], metrics[case][law] = res, res.metrics
            states[case][law] = (X, ref, xi_t)

    max_errors, locus, lyap = {}, None, {}
    if has:
        for case in cases:
            X, ref, _ = states[case]["anpd"]
            res = simulations[case]["anpd"]
            keep = ~res.fallen
            for key, e in channel_errors(c, lin, X, ref, res.pitch_ref).items():
                if keep.any():
                    max_errors[key] = max(max_errors.get(key, 0.0), float(np.max(np.abs(e[keep]))))
        locus = anpd_locus(lin, jac_anpd, c, max_errors, locus_points)
        anpd = c.replace(law="anpd")
        f = lyapunov_function(model, anpd, nm)
        for case in cases:
            X, ref, xi_t = states[case]["anpd"]
            res = simulations[case]["anpd"]
            trace = lyapunov_trace(f, res, X, ref, xi_t, nm.p0)
            lyap[case] = {"trace": trace, "summary": lyapunov_summary(
                trace, res.t, c.period, res.fallen, ref[2], res.disturbance)}
    class_k = class_k_conditions(c.c1, c.delta1, c.kp1) if has else []
    return Analysis(model, c, has, lin, ctrb, feedback, band_check, design, weights, poles, stable,
                    margins, simulations, metrics, max_errors, locus, class_k, lyap, duration)
