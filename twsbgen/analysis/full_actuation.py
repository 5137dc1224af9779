"""Theorem 1 where it applies: a fully actuated variant of the robot, and the check of eq. (41).

The paper's proof needs the closed loop (39), J_e e'' + F_e e' + K_p(.) e + K_d(.) e' = 0, which
only a robot with an independent input on every coordinate can have: the paper robot has none
on the pitch (tau3 = 0, ERRATA 9). The variant here keeps the derived model (M, C, G, the
disturbance forces) and replaces its input forces by one generalized force per coordinate
(B = identity), M(q) q'' + C(q, q') q' + G(q) = Q(q, q', 0) + tau + Q_xi. The law is (24) on
every coordinate:

    tau = M(q) q_d'' + C(q, q') q_d' + G(q) - Q(q, q', 0) + P(e) + D(e'),   e = q_d - q,

with q_d = [x_ref / R on each wheel coordinate, 0 on the pitch], q_d' and q_d'' its rates, and
P_i(e_i) = K_p,i(e_i) e_i, D_i(e_i') = K_d,i(e_i') e_i' the law's terms (PD, NPD or ANPD's fal)
per coordinate: (kp1, kd1) on the wheel coordinates and (kp2, kd2) on the pitch, with c1, delta1
and c2, delta2, in the coordinates' own units (rad, rad/s; tau in J per unit of q).
Substituted, this gives exactly (39) with J_e = M, F_e = C, and -Q_xi on the right-hand side
in case 2.

:func:`fully_actuated_run` integrates it in **continuous time**: the law is evaluated inside the
integrator, at every RK4 stage with the reference and the disturbance at that stage's time, not
sampled and held at the control period, because (39) is a continuous-time statement (a held
command does not cancel the model terms between samples). No torque clamp and no fall cut-off
either: both would break (39). :func:`check_41` then checks, at every integration step, V' <= 0
(case 1) and V' <= -e'^T K_d(.) e' - e'^T Xi (case 2, Xi = Q_xi, the pulse on the pitch row),
with V of eq. (34) over all coordinates and V' its exact derivative along the flow.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import TwsbError
from ..model import Model
from ..numeric import NumericModel, casadi_matrix, jit
from .lyapunov import potential_closed_form

__all__ = ["TOLERANCE", "INITIAL_TILT", "FORMS", "STIFFNESS", "HALVINGS", "FullyActuated",
           "fully_actuated", "fully_actuated_run", "check_41", "full_actuation_check"]

#: A sample violates (41) when V' exceeds its bound by more than TOLERANCE times the largest
#: |V'| or |bound| along the run: round-off is far below that.
TOLERANCE = 1e-9
#: The variant's runs start tilted (rad), outside the ANPD band of the paper's delta1 = 0.1: from
#: rest a compensated law keeps e = 0 and V = 0 for ever ((39) with zero initial error), and a
#: check of V' <= 0 along V = 0 would check nothing.
INITIAL_TILT = 0.2
#: What check_41 checks: case 1 (no disturbance) and case 2 (Xi, the generalized disturbance force).
FORMS = {"1": "V' <= -e'^T K_d e' <= 0", "2": "V' <= -e'^T K_d e' - e'^T Xi"}
#: The RK4 step is at most STIFFNESS / max |eig| of the closed loop's Jacobian at the start (and
#: never above the controller's integration step): RK4 is stable to 2.78 on the real axis, and
#: fal's derivative gain grows with the error (c2 > 1), so 1 leaves room. A high-gain law on light
#: wheels (nxtway_gs: -4.9e3 1/s) needs a finer step than its controller's.
STIFFNESS = 1.0
#: ... and halved up to HALVINGS times while the run still blows up (non-finite states).
HALVINGS = 4
#: Steps per CasADi call: a mapaccum or map takes seconds to build at 10^5 steps and more (a
#: stiff variant takes 8e5), so a long run is evaluated in chunks of this many, the same bits.
CHUNK = 10_000
#: From this many steps on, the step and the Lyapunov functions are compiled (numeric.jit: the
#: same bits, measured, 4x faster than CasADi's virtual machine, after a compile of a few s).
JIT_STEPS = 200_000


def _law_term(e, k, c, delta, law):
    """k e (pd), k |e|^c sign(e) (npd) or k fal(e, c, delta) (anpd), as in controllers.build_law."""
    if law == "pd":
        return k * e
    if law == "npd":
        return k * ca.sign(e) * ca.fabs(e) ** c
    return ca.if_else(ca.fabs(e) > delta, k * e * ca.fabs(e) ** (c - 1), k * delta ** (c - 1) * e)


@dataclass(frozen=True)
class FullyActuated:
    """The variant's CasADi functions (see the module docstring).

    closed_loop(x, r, xi, p) -> (x', tau): the closed-loop flow and the applied generalized
    forces (n; J per unit of each coordinate: N m for an angle), r = [x_ref, v_ref, a_ref]
    (m, m/s, m/s^2);
    jacobian(x, r, xi, p) -> d x'/d x (1/s), for the integration step.
    lyapunov(x, r, xi, p) -> (V, V', bound): V of eq. (34), its derivative along the flow and
    the right-hand side of (41), -e'^T K_d(.) e' - e'^T Xi.
    compensate: whether the law has its model terms; actuated: the coordinates whose force is
    applied (the others get none, as the real robot's pitch) -- both only to break the premise.
    """
    numeric: NumericModel
    closed_loop: ca.Function
    jacobian: ca.Function
    lyapunov: ca.Function
    law: str
    compensate: bool
    actuated: tuple


def fully_actuated(model: Model, controller, numeric: NumericModel | None = None,
                   compensate: bool = True, actuated=None) -> FullyActuated:
    """The fully actuated variant of ``model`` under ``controller``'s law and gains.

    actuated: indices of the coordinates that get their force (default: all). Leaving out the
    pitch (the real robot's tau3 = 0) or the compensation breaks (39); tests use that to show
    the check is not vacuous.
    """
    nm = numeric or NumericModel(model)
    spec, st, c = model.spec, model.spec.structure, controller
    n = nm.n
    actuated = tuple(range(n)) if actuated is None else tuple(sorted(set(actuated)))
    if not set(actuated) <= set(range(n)):
        raise TwsbError(f"actuated coordinates {list(actuated)} are not in 0..{n - 1}")
    x, xi, p, env = nm.x, nm.xi, nm.p, nm.env
    r = ca.SX.sym("r", 3)
    R = spec.wheel_radius_in(p)
    wheels = {st.left, st.right}
    q, qd = x[:n], x[n:]
    q_des = ca.vertcat(*[r[0] / R if i in wheels else 0 for i in range(n)])
    qd_des = ca.vertcat(*[r[1] / R if i in wheels else 0 for i in range(n)])
    qdd_des = ca.vertcat(*[r[2] / R if i in wheels else 0 for i in range(n)])
    e, e_dot = q_des - q, qd_des - qd
    M = casadi_matrix(model.mass_matrix, env)
    C = casadi_matrix(model.coriolis_matrix, env)
    G = casadi_matrix(model.gravity_vector, env)
    drift = casadi_matrix(model.generalized_forces.subs({u: 0 for u in spec.u}), env)
    Q_xi = casadi_matrix(model.disturbance_forces, env)
    gains = [(c.kp2, c.kd2) if i == st.pitch else (c.kp1, c.kd1) for i in range(n)]
    P = ca.vertcat(*[_law_term(e[i], kp, c.c1, c.delta1, c.law)
                     for i, (kp, _) in enumerate(gains)])
    D = ca.vertcat(*[_law_term(e_dot[i], kd, c.c2, c.delta2, c.law)
                     for i, (_, kd) in enumerate(gains)])
    tau = P + D
    if compensate:
        tau = tau + M @ qdd_des + C @ qd_des + G - drift
    tau = ca.vertcat(*[tau[i] if i in actuated else 0 for i in range(n)])
    xdot = ca.vertcat(qd, ca.solve(M, drift + tau + Q_xi - C @ qd - G))
    closed_loop = ca.Function("fully_actuated", [x, r, xi, p], [xdot, tau],
                              ["x", "r", "xi", "p"], ["xdot", "tau"])
    potential = sum(potential_closed_form(e[i], kp, c.c1, c.delta1, c.law)
                    for i, (kp, _) in enumerate(gains))
    V = 0.5 * ca.mtimes([e_dot.T, M, e_dot]) + potential
    # d/dt along the flow: the state moves by x', the reference by [v_ref, a_ref, jerk]; V does
    # not depend on a_ref, so the jerk never enters.
    Vdot = ca.jtimes(V, x, xdot) + ca.jtimes(V, r, ca.vertcat(r[1], r[2], 0))
    bound = -ca.dot(e_dot, D) - ca.dot(e_dot, Q_xi)
    lyapunov = ca.Function("lyapunov_41", [x, r, xi, p], [V, Vdot, bound],
                           ["x", "r", "xi", "p"], ["V", "Vdot", "bound"])
    jacobian = ca.Function("fully_actuated_jacobian", [x, r, xi, p], [ca.jacobian(xdot, x)])
    return FullyActuated(nm, closed_loop, jacobian, lyapunov, c.law, compensate, actuated)


def _reference(scenario, t):
    """[x_ref, v_ref, a_ref] (3 x len(t)) of ``scenario`` at any times ``t`` (s)."""
    from ..simulate import reference_of
    return reference_of(scenario, t)


def fully_actuated_run(variant: FullyActuated, loop, scenario, step=None):
    """Integrate ``variant`` over ``scenario`` with the law inside RK4 (continuous time).

    loop: the simulate.ClosedLoop of the same model and controller, for the case 2 pulse (its
    ``pulse`` and ``channel``) and the initial tilt's slot. step (s): the RK4 step; default the
    controller's integration_step, or finer where the loop is stiff (:data:`STIFFNESS`), halved
    (up to :data:`HALVINGS` times) while the run blows up; the duration is split evenly.
    The check is pointwise in the state (V' is exact at each sample), so the step decides only
    which states are visited. Returns {t (N+1), X (N+1 x 2n), V, Vdot, bound, tau (N+1 x n),
    step}, at every integration step.
    """
    scenario.validate()
    nm = variant.numeric
    x0 = np.zeros(2 * nm.n)
    x0[loop.slots[2]] = scenario.initial_tilt
    if step is None:
        fastest = float(np.max(np.abs(np.linalg.eigvals(np.array(
            variant.jacobian(x0, np.zeros(3), np.zeros(nm.k), nm.p0))))))
        step = min(loop.dt, STIFFNESS / fastest) if fastest > 0 else loop.dt
        halvings = HALVINGS
    else:
        halvings = 0
    if scenario.duration < step:
        raise TwsbError(f"the scenario is shorter than one integration step ({step:g} s)")
    if scenario.case == "2" and nm.k == 0:
        raise TwsbError("case 2 needs a disturbance input in the robot description")

    def xi_at(times):
        xi = np.zeros((nm.k, len(times)))
        if scenario.case == "2":
            xi[loop.channel(scenario)] = loop.pulse(scenario, times)
        return xi
    rk4 = _rk4_law_inside(variant)
    for _ in range(halvings + 1):
        steps = int(np.ceil(scenario.duration / float(step) - 1e-9))
        h = scenario.duration / steps
        t = np.arange(steps + 1) * h
        starts = t[:-1]
        stages = np.vstack([np.vstack([_reference(scenario, starts + s), xi_at(starts + s)])
                            for s in (0.0, h / 2, h)])
        compiled = jit if steps >= JIT_STEPS else (lambda f: f)
        X = _accumulate(compiled(rk4), x0, stages, nm.p0, h)
        if np.isfinite(X).all():
            break
        step = h / 2
    r, xi = _reference(scenario, t), xi_at(t)
    V, Vdot, bound = (v.ravel() for v in _mapped(compiled(variant.lyapunov), (X, r, xi), nm.p0))
    tau = _mapped(compiled(variant.closed_loop), (X, r, xi), nm.p0)[1].T
    return {"t": t, "X": X.T, "V": V, "Vdot": Vdot, "bound": bound, "tau": tau, "step": h}


def _chunks(total, build):
    """(start, count, build(count)) per chunk of :data:`CHUNK` columns of ``total``, each size
    built once (at most two)."""
    built = {}
    for start in range(0, total, CHUNK):
        count = min(CHUNK, total - start)
        if count not in built:
            built[count] = build(count)
        yield start, count, built[count]


def _accumulate(step, x0, stages, p, h):
    """[x0, x1, ..., xN] (2n x N+1) of ``step`` (x, stage, p, dt) -> x+ over the stages'
    columns."""
    columns, x = [x0[:, None]], x0
    for start, count, run in _chunks(stages.shape[1], lambda n: step.mapaccum("run", n)):
        X = np.asarray(run(x, stages[:, start:start + count], ca.repmat(p, 1, count),
                           ca.repmat(h, 1, count)))
        columns.append(X)
        x = X[:, -1]
    return np.column_stack(columns)


def _mapped(function, columns, p):
    """Every output of ``function`` (x, r, xi, p) at every column of ``columns`` (x, r, xi),
    one 2-D array per output."""
    parts = []
    for start, count, mapped in _chunks(columns[0].shape[1], function.map):
        out = mapped(*(c[:, start:start + count] for c in columns),
                     np.repeat(p[:, None], count, axis=1))
        parts.append([np.asarray(o) for o in out])
    return [np.concatenate(output, axis=1) for output in zip(*parts)]


def _rk4_law_inside(variant: FullyActuated) -> ca.Function:
    """(x, stage, p, dt) -> x+: one RK4 step with the law evaluated at every stage; stage holds
    [r, xi] at t, t + dt/2 and t + dt."""
    nm, f = variant.numeric, variant.closed_loop
    x, p, dt = ca.SX.sym("x", 2 * nm.n), ca.SX.sym("p", len(nm.p0)), ca.SX.sym("dt")
    stage = ca.SX.sym("stage", 3 * (3 + nm.k))

    def at(j):
        base = j * (3 + nm.k)
        return stage[base:base + 3], stage[base + 3:base + 3 + nm.k]
    k1 = f(x, *at(0), p)[0]
    k2 = f(x + dt / 2 * k1, *at(1), p)[0]
    k3 = f(x + dt / 2 * k2, *at(1), p)[0]
    k4 = f(x + dt * k3, *at(2), p)[0]
    return ca.Function("rk4_law_inside", [x, stage, p, dt],
                       [x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)])


def check_41(run, case, tolerance=TOLERANCE):
    """(41) at every sample of ``run``: V' <= 0 (case "1") or V' <= -e'^T K_d e' - e'^T Xi.

    The margin of a sample is V' - bound (<= 0 where (41) holds; the bound is -e'^T K_d e' in
    case 1, itself <= 0, so V' <= bound there implies V' <= 0); a sample violates it when its
    margin (and, in case 1, V' itself) exceeds ``tolerance`` times the largest |V'| or |bound|
    along the run ("scale"). A non-finite sample is a violation. Returns {holds, samples,
    worst_margin, worst_time, max_Vdot, max_Vdot_time, scale, tolerance, form, diverged_at};
    diverged_at is the first time (s) of a non-finite sample (the run blew up: no verdict), else
    None.
    """
    Vdot, bound, t = run["Vdot"], run["bound"], run["t"]
    finite = np.isfinite(Vdot) & np.isfinite(bound)
    scale = float(np.max(np.abs(np.concatenate([Vdot[finite], bound[finite]])), initial=0.0))
    allowed = tolerance * max(scale, 1e-300)
    margin = np.where(finite, Vdot - bound, np.inf)
    worst = int(np.argmax(margin))
    rising = int(np.argmax(np.where(finite, Vdot, np.inf)))
    diverged_at = None if finite.all() else float(t[np.argmin(finite)])
    holds = bool(margin[worst] <= allowed)
    if case == "1":
        holds = holds and bool(Vdot[rising] <= allowed)
    return {"holds": holds, "samples": int(len(t)), "worst_margin": float(margin[worst]),
            "worst_time": float(t[worst]),
            "max_Vdot": float(np.where(finite, Vdot, np.inf)[rising]),
            "max_Vdot_time": float(t[rising]), "scale": scale, "tolerance": tolerance,
            "form": FORMS["1" if case == "1" else "2"], "diverged_at": diverged_at}


def full_actuation_check(model: Model, controller, loop, cases=("1", "2"), duration=10.0,
                         initial_tilt=INITIAL_TILT, numeric: NumericModel | None = None,
                         **variant_options):
    """(41) on the fully actuated variant along each case, each run started at ``initial_tilt``
    (rad): {case: check_41 result + "peak_force" (max |tau| per coordinate, J per unit of the
    coordinate: N m for an angle) + "step" (s) + V at the
    start, its maximum and at the end}."""
    from ..simulate import Scenario
    variant = fully_actuated(model, controller, numeric, **variant_options)
    out = {}
    for case in cases:
        scenario = Scenario(case=case, duration=duration, initial_tilt=initial_tilt)
        run = fully_actuated_run(variant, loop, scenario)
        result = check_41(run, case)
        result["initial_tilt"], result["step"] = initial_tilt, run["step"]
        result["peak_force"] = [float(v) for v in np.max(np.abs(run["tau"]), axis=0)]
        result["V_start"], result["V_end"] = float(run["V"][0]), float(run["V"][-1])
        result["V_max"] = float(np.max(run["V"]))
        out[case] = result
    return out
