"""The best any controller could do on a scenario: an optimal-control problem (CasADi Opti + ipopt).

Direct multiple shooting at the control period: the state at every sample is a decision
variable, the wheel torques are held over each period (zero-order hold, as the firmware holds
them), and one period of the plant is the same fixed-step RK4 with the same substeps and the same
disturbance samples as simulate.ClosedLoop. Constraints: |torque| <= torque_limit on each wheel
and |pitch| <= fall_limit at every sample (a run that trips the fall guard is not a balancing
run). The disturbance is known in advance and the initial state is the scenario's. Objective:
the tune objective of simulate.objective, sum over the samples of (x_ref - x)^2 + pitch^2.

What it proves: any causal controller that obeys the same limits and keeps the robot up produces
a torque sequence that is feasible here, so the problem's global minimum is a lower bound on its
objective. ipopt finds a local minimum; :func:`optimal_bound` starts it from each given
trajectory (e.g. each law's own run) and keeps the least value, which is at most each law's
objective when that law's run is feasible. It is a bound to the extent that value is global.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .errors import TwsbError
from .numeric import NumericModel
from .simulate import ClosedLoop, Scenario

__all__ = ["Bound", "period_map", "optimal_bound"]


@dataclass
class Bound:
    """The optimal-control solution (arrays at the N samples; X has N + 1 columns).

    objective: the tune objective of the optimal run; status: ipopt's return status;
    success: it converged; iterations, solve_time (s): of the best start; starts: per warm
    start (name, objective, status, iterations, seconds); t, X (2n x N+1), U (m x N), position,
    pitch (N), torque limit and fall limit it was solved under.
    """
    objective: float
    status: str
    success: bool
    iterations: int
    solve_time: float
    t: np.ndarray
    X: np.ndarray
    U: np.ndarray
    position: np.ndarray
    pitch: np.ndarray
    torque_limit: float
    fall_limit: float
    starts: list = field(default_factory=list)

    def as_dict(self):
        return {"objective": self.objective, "status": self.status, "success": self.success,
                "iterations": self.iterations, "solve_time_s": self.solve_time,
                "torque_limit": self.torque_limit, "fall_limit": self.fall_limit,
                "max_abs_torque": float(np.max(np.abs(self.U))),
                "max_abs_pitch": float(np.max(np.abs(self.pitch))),
                "starts": [{"from": s[0], "objective": s[1], "status": s[2], "iterations": s[3],
                            "seconds": s[4]} for s in self.starts]}


def period_map(numeric: NumericModel, substeps: int, dt: float):
    """(x, u, xi over the substeps, p) -> x after one period: RK4 substeps with u held."""
    import casadi as ca
    x = ca.SX.sym("x", 2 * numeric.n)
    u = ca.SX.sym("u", numeric.m)
    xi = ca.SX.sym("xi", numeric.k * substeps)
    p = ca.SX.sym("p", len(numeric.p0))
    xk = x
    for s in range(substeps):
        xk = numeric.rk4(xk, u, xi[s * numeric.k:(s + 1) * numeric.k], p, dt)
    return ca.Function("period", [x, u, xi, p], [xk], ["x", "u", "xi", "p"], ["x_next"])


def optimal_bound(model, controller, scenario: Scenario, starts=(), max_iter=1000,
                  tol=1e-8, hessian="exact") -> Bound:
    """Solve ``scenario`` as an optimal-control problem under ``controller``'s limits.

    starts: (name, X0 (N x 2n states at the samples), U0 (N x m torques)) warm starts, e.g.
    each law's simulated run; without any, it starts from rest. Returns the best :class:`Bound`
    over the starts. hessian: "exact" or "limited-memory" (ipopt's L-BFGS). Raises TwsbError for a scenario with measurement noise (the bound is for
    the noise-free plant).
    """
    import casadi as ca
    if scenario.case == "noise":
        raise TwsbError("the bound is computed for cases 1 and 2 (noise-free)")
    loop = ClosedLoop(model, controller)
    nm = loop.numeric
    t, ref, xi, _ = loop.inputs(scenario)
    N = len(t)
    n2, m = 2 * nm.n, nm.m
    il, ir, ia = loop.slots
    R = model.spec.wheel_radius
    x0 = loop.initial_carry(scenario)[:n2]
    F = period_map(nm, loop.substeps, loop.dt).map(N)
    limit, fall = controller.torque_limit, controller.fall_limit

    opti = ca.Opti()
    X = opti.variable(n2, N + 1)
    U = opti.variable(m, N)
    opti.subject_to(X[:, 0] == x0)
    opti.subject_to(X[:, 1:] == F(X[:, :N], U, xi, ca.repmat(nm.p0, 1, N)))
    opti.subject_to(opti.bounded(-limit, ca.vec(U), limit))
    opti.subject_to(opti.bounded(-fall, X[ia, :].T, fall))
    position = R * (X[il, :N] + X[ir, :N]) / 2
    objective = ca.sumsqr(ref[0][None, :] - position) + ca.sumsqr(X[ia, :N])
    opti.minimize(objective)
    options = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes"}
    opti.solver("ipopt", options,
                {"max_iter": int(max_iter), "tol": tol, "hessian_approximation": hessian})

    runs = []
    for name, X0, U0 in list(starts) or [("rest", None, None)]:
        if X0 is not None:
            X0 = np.asarray(X0, float).T
            opti.set_initial(X, np.column_stack([X0, X0[:, -1:]]))
            opti.set_initial(U, np.clip(np.asarray(U0, float).T, -limit, limit))
        else:
            opti.set_initial(X, np.tile(x0[:, None], (1, N + 1)))
            opti.set_initial(U, 0)
        start = time.perf_counter()
        try:
            sol = opti.solve()
            stats, Xv, Uv = sol.stats(), sol.value(X), sol.value(U)
        except RuntimeError:          # not converged: the last iterate, marked as such
            stats, Xv, Uv = opti.stats(), opti.debug.value(X), opti.debug.value(U)
        seconds = time.perf_counter() - start
        Xv, Uv = np.atleast_2d(Xv), np.atleast_2d(Uv).reshape(m, N)
        pos = R * (Xv[il, :N] + Xv[ir, :N]) / 2
        value = float(np.sum((ref[0] - pos) ** 2) + np.sum(Xv[ia, :N] ** 2))
        runs.append((name, value, stats["return_status"], int(stats["iter_count"]), seconds,
                     bool(stats["success"]), Xv, Uv, pos))
    ok = [r for r in runs if r[5]] or runs
    best = min(ok, key=lambda r: r[1])
    name, value, status, iters, seconds, success, Xv, Uv, pos = best
    return Bound(value, status, success, iters, seconds, t, Xv, Uv, pos, Xv[ia, :N],
                 limit, fall, [r[:5] for r in runs])
