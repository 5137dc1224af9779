"""Euler-Lagrange derivation of a robot description and its structural properties.

The model is  M(q) q'' + C(q, q') q' + G(q) = Q(q, q', u) + B_xi(q) xi  with

- M (n x n, kg m^2 for angles) the mass matrix, the Hessian of T in q',
- C (n x n) the Coriolis matrix in Christoffel form, so that M' - 2C is skew-symmetric,
- G (n) the gravity vector dV/dq (N m),
- Q (n) the generalized forces of the inputs, B = dQ/du the input matrix where Q is linear in u,
- B_xi = dQ_xi/dxi the disturbance matrix.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
import sympy as sp

from . import cache
from .errors import SpecError
from .spec import RobotSpec

# The check whose failure makes a model non-physical (require_physical).
POSITIVE_DEFINITE = "mass matrix positive definite"
# The check that the robot has a rest state to balance about (its trim; require_trim).
EQUILIBRIUM = "equilibrium at rest near upright (the trim)"
# The trim's pitch must stay this far inside +-pi/2 (rad): a robot resting beyond it lies down.
TRIM_PITCH_LIMIT = 1.0


@dataclass
class Check:
    """One structural check: what was checked, whether it holds, and how it was shown."""
    name: str
    holds: bool
    method: str
    detail: str = ""


@dataclass(frozen=True)
class Trim:
    """The rest state a robot balances about: q' = 0, q'' = 0, every coordinate but the pitch
    at 0 (the wheels' angles and a heading are free), and G(q) = Q(q, 0, u), xi = 0.

    pitch: the body's pitch there (rad; 0 for a robot balanced upright); inputs: the holding
    inputs, one per robot input (its unit; 0 on flat ground: a wheel at rest takes no torque,
    nonzero on a slope); residual: max |G - Q| at the solution (the robot's force units).
    """
    pitch: float = 0.0
    inputs: tuple = ()
    residual: float = 0.0

    @property
    def upright(self) -> bool:
        """True when the robot balances at pitch 0 with no input: the law needs no offset."""
        return self.pitch == 0.0 and not any(self.inputs)


@dataclass
class Model:
    """The derived Lagrangian model of one robot. All matrices are sympy.Matrix, parameters symbolic."""
    spec: RobotSpec
    mass_matrix: sp.Matrix          # M(q), n x n
    coriolis_matrix: sp.Matrix      # C(q, q'), n x n
    gravity_vector: sp.Matrix       # G(q), n x 1
    generalized_forces: sp.Matrix   # Q(q, q', u), n x 1
    input_matrix: sp.Matrix | None  # dQ/du, n x m, None if Q is not linear in u
    disturbance_forces: sp.Matrix   # Q_xi(q, q', xi), n x 1
    disturbance_matrix: sp.Matrix   # dQ_xi/dxi, n x k
    checks: list[Check] = field(default_factory=list)
    trim: Trim | None = None        # the rest state near upright (solve_trim); None: none found

    @property
    def name(self):
        return self.spec.name

    @property
    def q(self):
        return sp.Matrix(self.spec.q)

    @property
    def qd(self):
        return sp.Matrix(self.spec.qd)

    def bias(self):
        """C(q, q') q' + G(q): the velocity and gravity terms on the left-hand side."""
        return self.coriolis_matrix * self.qd + self.gravity_vector

    def check(self, name):
        return next(c for c in self.checks if c.name == name)

    def rest_point(self):
        """(q (n,), u (m,)) of the robot's trim, as arrays: the pitch's entry of q set, the
        holding inputs; SpecError (:func:`require_trim`) when it has none."""
        trim = require_trim(self)
        q = np.zeros(len(self.spec.coordinates))
        if trim.pitch:
            q[[c.name for c in self.spec.coordinates].index(self.spec.roles["pitch"])] = trim.pitch
        return q, np.array(trim.inputs, float)

    def __repr__(self):
        s = self.spec
        held = sum(c.holds for c in self.checks)
        return (f"Model('{s.name}': q = [{', '.join(c.name for c in s.coordinates)}], "
                f"u = [{', '.join(i.name for i in s.inputs)}], "
                f"{len(s.disturbances)} disturbance(s), {len(s.parameters)} parameters; "
                f"{held} of {len(self.checks)} structural checks hold)")

    def _repr_latex_(self):
        """The equations of motion in LaTeX, for Jupyter: M(q) q'' + C q' + G = B u + B_xi xi."""
        def tex(m):
            return sp.latex(m, mat_delim="(")
        rows = [r"M(q)\,\ddot q + C(q, \dot q)\,\dot q + G(q) &= "
                + (r"B\,u" if self.input_matrix is not None else r"Q(q, \dot q, u)")
                + (r" + B_\xi\,\xi" if self.disturbance_matrix.shape[1] else ""),
                f"q &= {tex(self.q)}", f"M(q) &= {tex(self.mass_matrix)}",
                f"G(q) &= {tex(self.gravity_vector)}"]
        if self.input_matrix is not None:
            rows.append(f"B &= {tex(self.input_matrix)},\\quad u = {tex(sp.Matrix(self.spec.u))}")
        if self.disturbance_matrix.shape[1]:
            rows.append(f"B_\\xi &= {tex(self.disturbance_matrix)},\\quad \\xi = "
                        f"{tex(sp.Matrix(self.spec.xi))}")
        return "$$\\begin{aligned}" + " \\\\ ".join(rows) + "\\end{aligned}$$"

    @property
    def pitch_disturbance(self) -> int:
        """Index in xi of the first disturbance that acts on the pitch row (Case 2's pulse)."""
        pitch_row = self.spec.slots[2]
        for j in range(self.disturbance_matrix.shape[1]):
            if self.disturbance_matrix[pitch_row, j] != 0:
                return j
        raise SpecError(self.spec.path, "disturbances",
                        "no disturbance of the robot description acts on the pitch")


def _is_zero(expr):
    expr = sp.simplify(expr)
    return expr == 0


def derive(spec: RobotSpec, checks=True) -> Model:
    """Derive M, C, G, Q, B, B_xi from the energies of ``spec`` and run the structural checks.

    Raises SpecError when the energy is not of the form the Christoffel construction needs
    (T quadratic and homogeneous in the velocities, V free of velocities), when M is singular,
    or when the model is not physical (:func:`require_physical`). A model derived before from
    the same description by the same twsbgen and SymPy versions comes from the on-disk cache
    (twsbgen.cache; --no-cache bypasses it).
    """
    name = _cache_key(spec, checks)
    fields = cache.read_value("models", name)
    model = None
    if fields is not None:
        try:
            model = Model(spec, *fields)
        except Exception:   # an entry this version cannot use: derive again
            pass
    if model is None:
        model = _derive(spec, checks)
        cache.write_value("models", name, _cached_fields(model))
    require_physical(model)     # on a cached model too: the entry keeps the checks, not the verdict
    return model


def require_physical(model: Model):
    """SpecError naming energy.kinetic when the structural checks found M(q) not positive
    definite: the kinetic energy is then negative for some velocities (a negative mass or
    inertia, a term with the wrong sign), and no simulation, linearisation, bound or controller
    of such a plant means anything. The one home of this refusal: every command's model comes
    from :func:`derive`. A robot that balances leaning is physical (its :class:`Trim`); one
    with no rest state near upright is refused by :func:`require_trim` where a command needs
    one, and derive's command reports it."""
    failed = next((c for c in model.checks if c.name == POSITIVE_DEFINITE and not c.holds), None)
    if failed is not None:
        how = "; ".join(x for x in (failed.detail, failed.method) if x)
        raise SpecError(model.spec.path, "energy.kinetic",
                        f"the mass matrix is not positive definite ({how}): the kinetic energy "
                        "is negative for some velocities, so the model is not physical (a "
                        "negative mass or inertia, or a term with the wrong sign?)")


def _cache_key(spec, checks):
    """The robot file's hash, the versions, and the very expressions the derivation reads (a
    description changed in memory after loading gets its own entry)."""
    from .version import __version__
    inputs = [spec.kinetic, spec.potential, spec.q, spec.qd, spec.u, spec.xi,
              spec.input_forces, spec.disturbance_forces]
    # The structural checks evaluate at the nominal parameter values: they are part of the key.
    return cache.key("model", spec.digest, __version__, sp.__version__, checks, "with its trim 2",
                     repr([(p.name, p.value) for p in spec.parameters]),
                     *(sp.srepr(x) for x in inputs))


def _cached_fields(model):
    return (model.mass_matrix, model.coriolis_matrix, model.gravity_vector,
            model.generalized_forces, model.input_matrix, model.disturbance_forces,
            model.disturbance_matrix, model.checks, model.trim)


def _derive(spec: RobotSpec, checks=True) -> Model:
    q, qd = spec.q, spec.qd
    n = len(q)
    T, V = sp.expand(spec.kinetic), sp.expand(spec.potential)
    path = spec.path

    if set(qd) & V.free_symbols:
        raise SpecError(path, "energy.potential", "potential energy must not depend on velocities")
    M = sp.Matrix(n, n, lambda i, j: sp.simplify(sp.diff(T, qd[i], qd[j])))
    # T must equal 1/2 q'^T M q' exactly, else Christoffel symbols miss terms.
    residual = sp.simplify(T - (sp.Matrix(qd).T * M * sp.Matrix(qd))[0] / 2)
    if residual != 0:
        raise SpecError(path, "energy.kinetic",
                        "kinetic energy must be a homogeneous quadratic form in the velocities "
                        f"(left over: {residual})")
    if set(qd) & M.free_symbols:
        raise SpecError(path, "energy.kinetic", "the mass matrix depends on velocities")

    C = sp.zeros(n, n)
    for k in range(n):
        for j in range(n):
            C[k, j] = sp.simplify(sum(
                (sp.diff(M[k, j], q[i]) + sp.diff(M[k, i], q[j]) - sp.diff(M[i, j], q[k])) * qd[i]
                for i in range(n)) / 2)
    G = sp.Matrix([sp.simplify(sp.diff(V, qi)) for qi in q])

    Q = sp.Matrix(spec.input_forces)
    u = spec.u
    B = Q.jacobian(u) if u else sp.zeros(n, 0)
    linear = all(_is_zero(sp.diff(B[i, j], uk)) for i in range(n) for j in range(len(u)) for uk in u)
    Qxi = sp.Matrix(spec.disturbance_forces)
    xi = spec.xi
    Bxi = Qxi.jacobian(xi) if xi else sp.zeros(n, 0)

    model = Model(spec, M, C, G, Q, B.applyfunc(sp.simplify) if linear else None, Qxi,
                  Bxi.applyfunc(sp.simplify))
    _require_real_at_upright(model)
    _require_regular(model)
    model.trim = solve_trim(model)
    if checks:
        model.checks = structural_checks(model)
    return model


def _nominal(spec):
    return {spec.symbols[p.name]: p.value for p in spec.parameters}


def _sample_configurations(spec, count=256, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-np.pi, np.pi, size=(count, len(spec.coordinates)))


def _require_real_at_upright(model):
    """The energies, M, G and the force maps must be real and finite at the nominal upright
    state (q = 0, q' = 0.1): sqrt(-1) or log(pitch) in a description is refused here, named."""
    spec = model.spec
    at = _nominal(spec)
    at.update({s: 0 for s in spec.q})
    at.update({s: sp.Rational(1, 10) for s in spec.qd})
    at.update({s: sp.Rational(1, 10) for s in spec.u + spec.xi})
    checks = [("energy.kinetic", "the kinetic energy", spec.kinetic),
              ("energy.potential", "the potential energy", spec.potential)]
    n = len(spec.q)
    checks += [("energy.kinetic", f"mass matrix entry M[{i + 1},{j + 1}]", model.mass_matrix[i, j])
               for i in range(n) for j in range(n)]
    checks += [("energy.potential", f"gravity term G[{i + 1}]", model.gravity_vector[i])
               for i in range(n)]
    checks += [(f"generalized_forces.inputs[{i}]", "the input force", model.generalized_forces[i])
               for i in range(n)]
    checks += [(f"generalized_forces.disturbances[{i}]", "the disturbance force",
                model.disturbance_forces[i]) for i in range(n)]
    for key, what, expr in checks:
        value = complex(sp.N(expr.subs(at)))
        if not (np.isfinite(value.real) and np.isfinite(value.imag)):
            raise SpecError(spec.path, key, f"{what} is infinite or undefined at the nominal "
                            "upright state (a division by zero or log(0)?)")
        if abs(value.imag) > 1e-12 * max(1.0, abs(value.real)):
            raise SpecError(spec.path, key, f"{what} is complex at the nominal upright state "
                            f"({value.real:g}{value.imag:+g}j): a square root or logarithm of a "
                            "negative number?")


def _require_regular(model):
    """A singular M (at the nominal parameters, any configuration) has no forward dynamics."""
    spec = model.spec
    det = sp.simplify(model.mass_matrix.det())
    if det == 0:
        raise SpecError(spec.path, "energy.kinetic", "the mass matrix is singular (det M = 0)")
    f = sp.lambdify(spec.q, det.subs(_nominal(spec)), "numpy")
    values = np.array([f(*row) for row in _sample_configurations(spec, 64)], dtype=float)
    scale = max(1.0, float(np.max(np.abs(values))))
    if np.any(np.abs(values) <= 1e-12 * scale):
        raise SpecError(spec.path, "energy.kinetic",
                        "the mass matrix is singular at the nominal parameters")


def structural_checks(model: Model) -> list[Check]:
    """M symmetric, M positive definite, M' - 2C skew-symmetric, a rest state near upright."""
    spec, M, C = model.spec, model.mass_matrix, model.coriolis_matrix
    q, qd = spec.q, spec.qd
    n = len(q)
    out = [Check("mass matrix symmetric", bool(_is_zero_matrix(M - M.T)), "symbolic")]

    # Positive definiteness: leading principal minors positive, for positive parameters.
    minors = [sp.simplify(M[:k, :k].det()) for k in range(1, n + 1)]
    if all(m.is_positive for m in minors):
        out.append(Check(POSITIVE_DEFINITE, True,
                         "symbolic: leading principal minors positive for positive parameters"))
    elif all(_positive_for_all_angles(m, q) for m in minors):
        out.append(Check(POSITIVE_DEFINITE, True,
                         "symbolic: leading principal minors positive for positive parameters "
                         "and every configuration (multilinear in cos(q)^2, checked at the vertices)"))
    else:
        f = sp.lambdify(q, M.subs(_nominal(spec)), "numpy")
        samples = _sample_configurations(spec, 1000)
        least = min(float(np.linalg.eigvalsh(np.array(f(*row), dtype=float)).min()) for row in samples)
        out.append(Check(POSITIVE_DEFINITE, least > 0,
                         "numeric: 1000 configurations in [-pi, pi]^n at the nominal parameters",
                         f"smallest eigenvalue {least:.6g}"))

    Mdot = sp.zeros(n, n)
    for i in range(n):
        Mdot += sp.diff(M, q[i]) * qd[i]
    N = Mdot - 2 * C
    out.append(Check("M' - 2C skew-symmetric", bool(_is_zero_matrix(N + N.T)), "symbolic identity"))

    out.append(_equilibrium_check(model))
    return out


def _equilibrium_check(model: Model) -> Check:
    """EQUILIBRIUM: the trim found (upright, or leaning with its holding inputs), or none."""
    spec, trim = model.spec, model.trim
    if trim is not None and trim.upright:
        return Check(EQUILIBRIUM, True, "symbolic", "upright: q = 0, q' = 0, u = 0")
    residual = _upright_residual(model)
    if trim is None:
        return Check(EQUILIBRIUM, False, "numeric: Newton's method on G(q) = Q(q, 0, u) from upright",
                     f"none with |pitch| < {TRIM_PITCH_LIMIT} rad; at upright G - Q = {residual}")
    held = ", ".join(f"{v:.6g}" for v in trim.inputs)
    return Check(EQUILIBRIUM, True, "numeric: Newton's method on G(q) = Q(q, 0, u) from upright",
                 f"pitch {trim.pitch:.6g} rad, holding inputs [{held}] {spec.command_unit} "
                 f"(residual {trim.residual:.2g}; at upright G - Q = {residual}): every law "
                 "regulates about it")


def _rest_residual(model: Model) -> sp.Matrix:
    """G(q) - Q(q, 0, u) with xi = 0: zero at a rest state (symbolic in q and u)."""
    spec = model.spec
    at_rest = {**{s: 0 for s in spec.qd}, **{s: 0 for s in spec.xi}}
    return (model.gravity_vector - model.generalized_forces).subs(at_rest)


def _upright_residual(model: Model) -> list:
    """G - Q at upright with no input (q = 0, q' = 0, u = 0): what keeps upright from rest."""
    spec = model.spec
    return list(_rest_residual(model).subs({s: 0 for s in spec.q + spec.u}))


def solve_trim(model: Model) -> Trim | None:
    """The robot's :class:`Trim` at its nominal parameters, None when it has none near upright.

    Upright (G(0) = Q(0, 0, 0), checked exactly) is Trim(). Otherwise the unknowns are the
    pitch and the m inputs, the other coordinates held at 0: n equations in 1 + m unknowns
    (square for every structure the cascade drives, one short for a planar robot with two
    inputs). Newton's method from upright with least-squares steps finds the solution nearest
    it, and the smallest inputs where they act only through their sum (the even split the
    law's compensation also gives). A solution with |pitch| >= TRIM_PITCH_LIMIT, or none, is
    None: the robot has nothing near upright to balance about.
    """
    spec = model.spec
    residual = _rest_residual(model).subs(_nominal(spec))
    at_zero = residual.subs({**{s: 0 for s in spec.q}, **{s: 0 for s in spec.u}})
    if all(sp.simplify(r) == 0 for r in at_zero):
        return Trim(0.0, tuple(0.0 for _ in spec.u), 0.0)
    pitch_name = spec.roles.get("pitch")
    if pitch_name is None:
        return None
    pitch = spec.symbols[pitch_name]
    unknowns = [pitch] + list(spec.u)
    residual = residual.subs({s: 0 for s in spec.q if s != pitch})
    f = sp.lambdify(unknowns, list(residual), "numpy")
    jac = sp.lambdify(unknowns, residual.jacobian(unknowns).tolist(), "numpy")
    z = np.zeros(len(unknowns))
    scale = max(1.0, float(np.max(np.abs(np.asarray(f(*z), float)))))
    for _ in range(50):     # to the last bits: a step of a few ulps ends it
        r = np.asarray(f(*z), float)
        if not np.all(np.isfinite(r)):
            return None
        step = np.linalg.lstsq(np.asarray(jac(*z), float), -r, rcond=None)[0]
        z = z + step
        if np.max(np.abs(step)) <= 4 * np.finfo(float).eps * max(1.0, float(np.max(np.abs(z)))):
            break
    r = float(np.max(np.abs(np.asarray(f(*z), float))))
    if not (r <= 1e-9 * scale and abs(z[0]) < TRIM_PITCH_LIMIT):
        return None
    # a holding input that is Newton's rounding (1e-19 V on flat ground) is none
    inputs = z[1:]
    inputs = np.where(np.abs(inputs) <= 1e-12 * max(1.0, float(np.max(np.abs(inputs), initial=0))),
                      0.0, inputs)
    return Trim(float(z[0]), tuple(float(v) for v in inputs), r)


def require_trim(model: Model) -> Trim:
    """The model's trim; SpecError naming energy.potential when it has none (the check
    EQUILIBRIUM failed): the one refusal every command that regulates or linearises makes."""
    if model.trim is not None:
        return model.trim
    residual = _upright_residual(model)
    raise SpecError(model.spec.path, "energy.potential",
                    f"the robot has no rest state near upright: G(q) = Q(q, 0, u) has no "
                    f"solution with |pitch| < {TRIM_PITCH_LIMIT} rad (at upright G - Q = {residual}), so "
                    "there is nothing to balance about (a constant force larger than gravity "
                    "can hold?)")


def _positive_for_all_angles(expr, q):
    """True if ``expr`` is proved > 0 for every q, with its parameters positive.

    Works when q enters only through cos(q_i)^2 (sin^2 rewritten as 1 - cos^2) and the result
    is affine in each w_i = cos(q_i)^2 in [0, 1]: a multilinear function on a box takes its
    extremes at the vertices, so positivity at all 2^k vertices proves it. False when that
    structure is absent or SymPy cannot decide a vertex (the caller then samples numerically).
    """
    w = {qi: sp.Symbol(f"w_{qi}", nonnegative=True) for qi in q}
    e = sp.expand(sp.expand_trig(expr))
    e = e.subs({sp.sin(qi) ** 2: 1 - sp.cos(qi) ** 2 for qi in q})
    e = sp.expand(e.subs({sp.cos(qi) ** 2: w[qi] for qi in q}))
    if e.free_symbols & set(q):
        return False
    used = [w[qi] for qi in q if w[qi] in e.free_symbols]
    if any(sp.degree(e, wi) > 1 for wi in used) or len(used) > 6:
        return False
    for corner in itertools.product((0, 1), repeat=len(used)):
        if sp.simplify(e.subs(dict(zip(used, corner)))).is_positive is not True:
            return False
    return True


def _is_zero_matrix(mat):
    return all(_is_zero(e) for e in mat)


def lagrange_residual(model: Model):
    """d/dt dL/dq' - dL/dq - (M q'' + C q' + G), as a check of the construction (should be 0)."""
    spec = model.spec
    q, qd = spec.q, spec.qd
    qdd = sp.symbols(" ".join(f"{s}_ddot" for s in q), real=True, seq=True)
    L = spec.kinetic - spec.potential
    el = []
    for i in range(len(q)):
        dLdqd = sp.diff(L, qd[i])
        ddt = sum(sp.diff(dLdqd, q[j]) * qd[j] + sp.diff(dLdqd, qd[j]) * qdd[j] for j in range(len(q)))
        el.append(ddt - sp.diff(L, q[i]))
    lhs = model.mass_matrix * sp.Matrix(qdd) + model.bias()
    return (sp.Matrix(el) - lhs).applyfunc(sp.simplify)
