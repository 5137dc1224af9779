"""The upright linearisation of a robot (owns :class:`Linearisation`).

x' = A x + B u at the robot's trim (q = 0, q' = 0, u = 0 for a robot that balances upright; the
leaning rest state and its holding inputs otherwise: model.Trim) from the exact CasADi Jacobians of the derived model
(cross-checked by python-control's finite-difference ``linearize``), its reduction to the
cascade's state z = T x = [x, v, pitch, pitch_rate] (m, m/s, rad, rad/s) with one common wheel
command u_c (u = S u_c: each wheel gets half; a robot with one common input gets that half), the zero-order hold at the control period
(python-control ``c2d``), the controllability of the full, common-command and reduced pairs,
and the differential (heading) wheel mode of a full-state closed loop.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from ..errors import TwsbError
from ..model import Model
from ..numeric import NumericModel

__all__ = ["REDUCED_STATES", "REDUCED_UNITS", "COMMON_INPUT", "upright_linearisation", "reduction",
           "reduced_linearisation", "discretise", "Linearisation", "finite_difference_linearisation",
           "linear_model", "linearise", "controllable_subspace", "controllability",
           "differential_matrices", "command_weight_scale"]

REDUCED_STATES = ("x", "v", "pitch", "pitch_rate")
REDUCED_UNITS = ("m", "m/s", "rad", "rad/s")
COMMON_INPUT = "u_common"


def upright_linearisation(model: Model, numeric: NumericModel | None = None):
    """A (2n x 2n) and B (2n x m) of x' = f(x, u) at the robot's trim (exact CasADi Jacobians):
    q = [0, ..., pitch, ...], q' = 0, u the holding inputs, xi = 0 (model.Trim; upright, all
    zero, for a robot that balances at pitch 0). The deviations from that point are the state
    and input the linearisation acts on.

    Raises SpecError (model.require_trim) when the robot has no rest state near upright (a
    model with M not positive definite never gets here: model.derive refuses it).
    """
    nm = numeric or NumericModel(model)
    q0, u0 = model.rest_point()
    x0 = np.concatenate([q0, np.zeros(nm.n)])
    residual = np.asarray(nm.dynamics(x0, u0, np.zeros(nm.k), nm.p0)).ravel()
    if np.max(np.abs(residual)) > 1e-9:
        raise TwsbError(f"{model.spec.path}: the trim (pitch {model.trim.pitch:.6g} rad) is not "
                        f"a rest state of the numeric model (x' = {np.round(residual, 6).tolist()})")
    A, B = nm.jacobians(x0, u0, np.zeros(nm.k), nm.p0)
    return np.asarray(A), np.asarray(B)


def reduction(model: Model):
    """T (4 x 2n) with z = T x = [x, v, pitch, pitch_rate], and S (m x 1) splitting the common command.

    x = R (phi_l + phi_r) / 2 on a robot with both wheels, x = R theta on a mean-wheel robot
    (both wheels read theta: the two halves add up); S = U [1/2, 1/2]^T with U the input map."""
    spec = model.spec
    n = len(spec.coordinates)
    st = spec.structure
    il, ir, ia = st.slots
    R = spec.wheel_radius
    T = np.zeros((4, 2 * n))
    for slot in (il, ir):
        T[0, slot] += R / 2
        T[1, n + slot] += R / 2
    T[2, ia] = 1
    T[3, n + ia] = 1
    return T, st.input_map @ np.array([[0.5], [0.5]])


def command_weight_scale(S) -> float:
    """s, the sum of the robot's inputs per unit of the common command (sum of S): 1 for two
    inputs (u_l + u_r = u_c), 1/2 for one common input (u = u_c / 2, the mean of the law's two
    wheel commands). An LQR weight r on the robot's own inputs, r (sum u)^2, is r s^2 on u_c."""
    return float(np.sum(S))


def reduced_linearisation(model: Model):
    """Ar (4 x 4), Br (4 x 1) on z = [x, v, pitch, pitch_rate] with the common wheel command."""
    A, B = upright_linearisation(model)
    T, S = reduction(model)
    return T @ A @ np.linalg.pinv(T), T @ B @ S


def discretise(A, B, period):
    """Zero-order-hold discretisation: Ad = e^(A T), Bd = int_0^T e^(A s) ds B, from the exponential
    of [[A, B], [0, 0]] T. These are the operations of scipy.signal.cont2discrete's 'zoh', which
    python-control's c2d calls, so the bits are the same (tests/test_analysis.py), without
    importing either: python-control takes 2 s to import, which `tune` paid for this alone."""
    from scipy.linalg import expm
    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    n, m = A.shape[0], B.shape[1]
    em = np.vstack((np.hstack((A, B)), np.zeros((m, n + m))))
    ms = expm(period * em)[:n, :]
    return ms[:, :n], ms[:, n:]


@dataclass
class Linearisation:
    """The upright linearisation of a robot, full and reduced, continuous and at ``period`` (s).

    Full: x' = A x + B u, x = [q, q'] (2n), u the robot inputs (m). Reduced: z' = Ar z + Br u_c
    with z = T x = [x, v, pitch, pitch_rate] and u = S u_c (each wheel gets half of u_c).
    A_fd, B_fd: python-control's finite-difference ``linearize`` of the same dynamics (a check,
    computed when first read: `tune` never reads it).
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
    slots: tuple                     # indices of left wheel, right wheel, pitch in q
    structure: object = None         # the robot's spec.Structure
    numeric: NumericModel | None = field(default=None, repr=False)   # for the check below

    @cached_property
    def T_pinv(self) -> np.ndarray:
        """pinv(T): z back to x (kept: tune's figures ask for it every generation)."""
        return np.linalg.pinv(self.T)

    @cached_property
    def _finite_differences(self):
        return finite_difference_linearisation(self.numeric or NumericModel(self.model))

    @property
    def A_fd(self):
        return self._finite_differences[0]

    @property
    def B_fd(self):
        return self._finite_differences[1]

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
        differential_input = self.structure.input_map @ np.array([[1.0], [-1.0]])
        return float(np.max(np.abs(self.T @ self.A - self.Ar @ self.T))
                     + np.max(np.abs(self.T @ self.B @ differential_input)))

    def state_space(self, reduced=False, discrete=False):
        """The linearisation as a python-control StateSpace (outputs: the states)."""
        if reduced:
            A, B = (self.Ard, self.Brd) if discrete else (self.Ar, self.Br)
            states, inputs = list(REDUCED_STATES), [COMMON_INPUT]
        else:
            A, B = (self.Ad, self.Bd) if discrete else (self.A, self.B)
            states, inputs = self.state_names, self.input_names
        return _state_space(A, B, states, inputs, self.period if discrete else 0)


def _state_space(A, B, states, inputs, period=0):
    import control
    return control.ss(A, B, np.eye(len(A)), np.zeros((len(A), B.shape[1])), period,
                      states=states, inputs=inputs, outputs=states)


def linearise(model: Model, period: float | None = None, reduced: bool = False):
    """The upright linearisation of ``model`` as a python-control StateSpace (outputs: the states).

    Continuous x' = A x + B u on x = [q, q'] and the robot's inputs; with ``period`` (s), its
    zero-order-hold discretisation x[k+1] = Ad x[k] + Bd u[k]. ``reduced``: the cascade's
    z = [x, v, pitch, pitch_rate] (m, m/s, rad, rad/s) with the common wheel command u_common
    (each wheel gets half). State and input names are set, e.g. ``sys.state_labels``.
    SpecError when the robot has no rest state near upright (model.require_trim).
    """
    if period is not None and not (np.isfinite(period) and period > 0):
        raise TwsbError(f"period must be a positive number of seconds, got {period}")
    A, B = upright_linearisation(model)
    spec = model.spec
    names = [c.name for c in spec.coordinates]
    states, inputs = names + [s + "_dot" for s in names], [i.name for i in spec.inputs]
    if reduced:
        T, S = reduction(model)
        A, B = T @ A @ np.linalg.pinv(T), T @ B @ S
        states, inputs = list(REDUCED_STATES), [COMMON_INPUT]
    if period is None:
        return _state_space(A, B, states, inputs)
    Ad, Bd = discretise(A, B, period)
    return _state_space(Ad, Bd, states, inputs, period)


def finite_difference_linearisation(numeric: NumericModel, eps=1e-6):
    """A, B from python-control's ``linearize`` of a NonlinearIOSystem around NumericModel.dynamics,
    at the robot's trim as :func:`upright_linearisation`."""
    import control
    nm = numeric
    xi0 = np.zeros(nm.k)

    def update(t, x, u, params):
        return np.asarray(nm.dynamics(x, u, xi0, nm.p0)).ravel()

    system = control.nlsys(update, None, states=2 * nm.n, inputs=nm.m, outputs=2 * nm.n)
    q0, u0 = nm.model.rest_point()
    lin = control.linearize(system, np.concatenate([q0, np.zeros(nm.n)]), u0, eps=eps)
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
    slots = spec.slots
    names = [c.name for c in spec.coordinates]
    return Linearisation(model, period, names + [s + "_dot" for s in names],
                         [i.name for i in spec.inputs], A, B, Ad, Bd, T, S, Ar, Br, Ard, Brd,
                         slots, spec.structure, nm)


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


def differential_matrices(lin: Linearisation, A_full):
    """The closed loop on the differential wheel mode d = [phi_l - phi_r, phi_l' - phi_r'] (rad, rad/s).

    Returns (Ad2 (2 x 2), residual): Ad2 = D A_full D^+ and how far d is from invariant. Its
    eigenvalues are the heading modes; a double pole at 0 (not controlled) comes out exact here,
    where eig of the full matrix resolves a Jordan block only to sqrt(machine epsilon).
    A mean-wheel robot has no differential mode: (0 x 0, 0.0).
    """
    n = lin.n
    if not lin.structure.has_differential:
        return np.zeros((0, 0)), 0.0
    il, ir, _ = lin.slots
    D = np.zeros((2, 2 * n))
    D[0, il], D[0, ir] = 1, -1
    D[1, n + il], D[1, n + ir] = 1, -1
    Dp = np.linalg.pinv(D)
    return D @ A_full @ Dp, float(np.max(np.abs(D @ A_full - D @ A_full @ Dp @ D)))
