"""The best any controller could do on a scenario, knowing its disturbance in advance (preview):
an optimal-control problem (CasADi + ipopt).

Direct multiple shooting at the control period: the state at every sample is a decision
variable, the wheel torques are held over each period (zero-order hold, as the firmware holds
them), and one period of the plant is the same fixed-step RK4 with the same substeps and the same
disturbance samples as simulate.ClosedLoop. Constraints: |u| <= torque_limit on each of the robot's
inputs (the law's clamp: the robot's input limit unless the controller sets a lower one, in the
inputs' unit) and |pitch| <= fall_limit at every sample (a run that trips the fall guard is not a balancing
run). The disturbance is known in advance and the initial state is the scenario's. Objective:
the tune objective of simulate.objective, sum over the samples of (x_ref - x)^2 + pitch^2.

What it proves: any causal controller that obeys the same limits and keeps the robot up produces
a torque sequence that is feasible here, so the problem's global minimum is a lower bound on its
objective. ipopt finds a local minimum; :func:`optimal_bound` starts it from each given
trajectory (e.g. each law's own run) and keeps the least value, which is at most each law's
objective when that law's run is feasible. It is a bound to the extent that value is global.
It has preview (the solution may lean before a pulse arrives) and no pitch-reference clamp, so
on a pulse it is far below what a causal law can reach; the causal counterpart, what a pulse
forces on any law that does not know it, is :mod:`twsbgen.simulate.pulses`.
:func:`law_runs` gives those starts: each law's run of the scenario and its objective.

This module is the optimal-control problem only; the use case of `twsbgen bound` is
:mod:`twsbgen.app.bound` (and :mod:`twsbgen.app.simulate` for ``--compare ...,optimal``), what
it writes and prints :mod:`twsbgen.reports.bound`, its click shell :mod:`twsbgen.commands.bound`.

Speed: ipopt's time goes into the constraint Jacobian and the Hessian of the Lagrangian, and the
problem's structure makes both blocks of one period: d x_{k+1} / d (x_k, u_k) and the Hessian of
the period's Lagrangian lambda_k^T F(x_k, u_k) + sigma (objective terms of sample k). With
``derivatives="compiled"`` (the default) those two functions of ONE period (chained over
the RK4 substeps from one substep's derivatives, :func:`period_derivatives`, so the C stays
small) are compiled to C (numeric.jit, cached on disk), mapped over the N periods and
assembled into ipopt's sparse matrices; ``derivatives="casadi"`` lets CasADi differentiate the mapped period function in its
virtual machine instead. Both solve the same problem (same variables, bounds, constraints and
objective), only the derivatives are evaluated differently.
"""

from __future__ import annotations

import contextlib
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import DeferredInterrupt, TwsbError
from .numeric import NumericModel, jit
from .progress import bar, note
from .simulate import ClosedLoop, Scenario
from .spec import for_robot

__all__ = ["Bound", "DERIVATIVES", "period_map", "period_derivatives", "law_runs", "optimal_bound"]

#: how ipopt's derivatives are evaluated (see the module docstring)
DERIVATIVES = ("compiled", "casadi")


@dataclass
class Bound:
    """The optimal-control solution (arrays at the N samples; X has N + 1 columns).

    objective: the tune objective of the optimal run; status: ipopt's return status;
    success: it converged; iterations, solve_time (s): of the best start; starts: per warm
    start (name, objective, status, iterations, seconds); t, X (2n x N+1), U (m x N: the robot's
    inputs), position, pitch (N), the input limit (input_unit, on every input) and the fall
    limit (rad) it was solved under; derivatives: how ipopt's
    derivatives were evaluated; timings: per ipopt callback of the best start, (calls, s).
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
    derivatives: str = "compiled"
    timings: dict = field(default_factory=dict)
    input_unit: str = "N m"         # the unit of U and torque_limit (the robot's inputs)

    def as_dict(self):
        return {"objective": self.objective, "status": self.status, "success": self.success,
                "iterations": self.iterations, "solve_time_s": self.solve_time,
                "derivatives": self.derivatives,
                "torque_limit": self.torque_limit, "input_unit": self.input_unit,
                "fall_limit": self.fall_limit,
                "max_abs_torque": float(np.max(np.abs(self.U))),
                "max_abs_pitch": float(np.max(np.abs(self.pitch))),
                "starts": [{"from": s[0], "objective": s[1], "status": s[2], "iterations": s[3],
                            "seconds": s[4]} for s in self.starts]}


def period_map(numeric: NumericModel, substeps: int, dt: float):
    """(x, u, xi over the substeps, p) -> x after one period: RK4 substeps with u held (SX)."""
    import casadi as ca
    x = ca.SX.sym("x", 2 * numeric.n)
    u = ca.SX.sym("u", numeric.m)
    xi = ca.SX.sym("xi", numeric.k * substeps)
    p = ca.SX.sym("p", len(numeric.p0))
    xk = x
    for s in range(substeps):
        xk = numeric.rk4(xk, u, xi[s * numeric.k:(s + 1) * numeric.k], p, dt)
    # cse: the same operations on the same operands (identical values), 40 % fewer of them
    return ca.Function("period", [x, u, xi, p], [ca.cse(xk)], ["x", "u", "xi", "p"], ["x_next"])


def period_derivatives(numeric: NumericModel, substeps: int, dt: float, weights):
    """What ipopt needs of one period, as MX functions of one RK4 substep's derivatives (SX).

    - ``period_jacobian(x, u, xi, p) -> (x_next, J)``: J = d x_next / d [x; u] (2n x 2n+m);
    - ``period_hessian(x, u, xi, p, lam, sigma) -> H``: the upper triangle of the Hessian over
      [x; u] of lam^T x_next + sigma * sum_i w_i (target_i - y_i)^2, the period's share of the
      Lagrangian, with y = C x = [position, pitch] and weights = (C, w) (the target drops out).

    The period is the chain y_{s+1} = phi(y_s, u, xi_s) of the RK4 substeps, so (second-order
    adjoints): S_0 = [I 0], S_{s+1} = A_s S_s + [0 B_s] gives J = S_substeps; mu_substeps = lam,
    mu_s = A_s^T mu_{s+1}; and H = sum_s T_s^T Hess_(y,u)(mu_{s+1}^T phi)(y_s) T_s with
    T_s = [S_s; 0 I]. Only phi's Jacobian and its mu-weighted Hessian are expressions (a substep's
    size: their C compiles in seconds, where the whole period's Hessian as one expression takes
    minutes); the rest is small matrix products.
    """
    import casadi as ca
    n2, m, k = 2 * numeric.n, numeric.m, numeric.k
    xs, us, xis, ps = numeric.x, numeric.u, numeric.xi, numeric.p
    mus = ca.SX.sym("mu", n2)
    phi = numeric.rk4(xs, us, xis, ps, dt)
    step_jacobian = ca.Function("substep_jacobian", [xs, us, xis, ps],
                                ca.cse([phi, ca.jacobian(phi, xs), ca.jacobian(phi, us)]))
    step_hessian = ca.Function("substep_hessian", [xs, us, xis, ps, mus],
                               [ca.cse(ca.hessian(ca.dot(mus, phi), ca.vertcat(xs, us))[0])])
    x, u = ca.MX.sym("x", n2), ca.MX.sym("u", m)
    xi, p = ca.MX.sym("xi", k * substeps), ca.MX.sym("p", len(numeric.p0))
    lam, sigma = ca.MX.sym("lam", n2), ca.MX.sym("sigma")
    held = ca.horzcat(ca.MX(m, n2), ca.MX.eye(m))          # d u / d [x; u]
    S, y, trail = ca.horzcat(ca.MX.eye(n2), ca.MX(n2, m)), x, []
    for s in range(substeps):
        xi_s = xi[s * k:(s + 1) * k]
        y_next, A, B = step_jacobian(y, u, xi_s, p)
        trail.append((y, xi_s, A, ca.vertcat(S, held)))
        S, y = ca.mtimes(A, S) + ca.horzcat(ca.MX(n2, n2), B), y_next
    jac = ca.Function("period_jacobian", [x, u, xi, p], [y, S], ["x", "u", "xi", "p"],
                      ["x_next", "jac"])
    C, w = (np.asarray(a, float) for a in weights)
    Q = np.zeros((n2 + m, n2 + m))
    Q[:n2, :n2] = 2 * C.T @ np.diag(w) @ C                  # the objective term's Hessian
    H, mu = sigma * ca.DM(Q), lam
    for y_s, xi_s, A, T in reversed(trail):
        H = H + ca.mtimes([T.T, step_hessian(y_s, u, xi_s, p, mu), T])
        mu = ca.mtimes(A.T, mu)
    hess = ca.Function("period_hessian", [x, u, xi, p, lam, sigma], [ca.triu(H)],
                       ["x", "u", "xi", "p", "lam", "sigma"], ["hess"])
    return jac, hess


def _as_nonzeros(function):
    """``function`` with its matrix outputs given as their structural non-zeros, in a dense
    column (CasADi's column-major order): a map of it then returns one column per period."""
    import casadi as ca
    args = function.mx_in()
    outs = [o.nz[:] for o in function.call(args)]
    return ca.Function(function.name(), args, outs, function.name_in(), function.name_out())


def _sparse(triplets, nrow, ncol):
    """A CasADi DM from (rows, cols, values) numpy triplets."""
    import casadi as ca
    rows, cols, values = triplets
    return ca.DM.triplet(rows.tolist(), cols.tolist(), ca.DM(values.tolist()), nrow, ncol)


def _assemble(nrow, ncol, rows, cols, values):
    """An MX sparse matrix from triplets (numpy index arrays, no duplicates) and their values
    (MX column in the same order)."""
    import casadi as ca
    order = np.lexsort((rows, cols))          # CasADi stores non-zeros column by column
    sp = ca.Sparsity.triplet(nrow, ncol, rows[order].tolist(), cols[order].tolist())
    return ca.sparsity_cast(values[order.tolist()], sp)


def law_runs(model, controllers: dict, scenario: Scenario):
    """Each law's run of ``scenario``: ({law: {"objective", "fallen"}}, warm starts).

    controllers: {law: ControllerSpec}. The starts, (law, X (N x 2n), U (N x m)), are the runs
    that stayed up: a fallen run breaks the bound's pitch limit and is a poor start. The
    objective covers the bound's whole horizon, a fallen run lying on the ground after its fall
    (simulate.ground), not only its upright part as a run's metrics do: so it is comparable.
    """
    from .analysis.run import simulate_states
    from .simulate import objectives
    rows, starts = {}, []
    structure = model.spec.structure
    for law, c in controllers.items():
        loop = ClosedLoop(model, c)
        res, X, _, _ = simulate_states(loop, scenario)
        rows[law] = {"objective": float(objectives(res.x_ref, res.x[None, :], res.pitch[None, :],
                                                   trim=loop.pitch_trim)[0]),
                     "fallen": bool(res.metrics["fallen"])}
        if not res.metrics["fallen"]:   # the robot's inputs, not the law's two wheel commands
            starts.append((law, X, structure.robot_inputs(res.torque_left, res.torque_right).T))
    return rows, starts


def optimal_bound(model, controller, scenario: Scenario, starts=(), max_iter=1000,
                  tol=1e-8, hessian="exact", derivatives="compiled", ipopt=None) -> Bound:
    """Solve ``scenario`` as an optimal-control problem under ``controller``'s limits.

    starts: (name, X0 (N x 2n states at the samples), U0 (N x m torques)) warm starts, e.g.
    each law's simulated run; without any, it starts from rest. Returns the best :class:`Bound`
    over the starts. hessian: "exact" or "limited-memory" (ipopt's L-BFGS); derivatives:
    "compiled" or "casadi" (:data:`DERIVATIVES`, the module docstring); ipopt: more ipopt
    options (name: value), e.g. {"mu_strategy": "adaptive"}. Raises TwsbError for a
    scenario with measurement noise (the bound is for the noise-free plant).
    """
    import casadi as ca
    if scenario.has_noise:
        raise TwsbError("the bound is computed for noise-free scenarios (cases 1 and 2, or a "
                        "scenario file without [noise])")
    if derivatives not in DERIVATIVES:
        raise TwsbError(f"unknown derivatives '{derivatives}' (choose {', '.join(DERIVATIVES)})")
    # the limits the law runs under: torque_limit defaults to the robot's input limit
    controller = for_robot(controller, model.spec)
    loop = ClosedLoop(model, controller)
    nm = loop.numeric
    t, ref, xi, _ = loop.inputs(scenario)
    N = len(t)
    n2, m = 2 * nm.n, nm.m
    ia = loop.structure.pitch
    R = model.spec.wheel_radius
    x0 = loop.initial_carry(scenario)[:n2]
    limit, fall = controller.torque_limit, controller.fall_limit
    # y = [position, pitch] = C x; objective: sum over samples 0..N-1 of (x_ref - y0)^2
    # + (y1 - trim)^2, the angle error from the pitch the robot rests at (0 upright)
    C = np.zeros((2, n2))
    C[0, :nm.n] = R * loop.structure.position_map
    C[1, ia] = 1.0
    weights = (C, np.ones(2))
    trim = loop.pitch_trim

    # w = [vec(X) (2n x N+1, x_0 fixed by its bounds); vec(U) (m x N)]
    w = ca.MX.sym("w", n2 * (N + 1) + m * N)
    X = ca.reshape(w[:n2 * (N + 1)], n2, N + 1)
    U = ca.reshape(w[n2 * (N + 1):], m, N)
    Y = ca.mtimes(ca.DM(C), X[:, :N])
    f = ca.sumsqr(ca.DM(ref[0][None, :]) - Y[0, :]) + ca.sumsqr(Y[1, :] - trim if trim else Y[1, :])
    g = ca.vec(period_map(nm, loop.substeps, loop.dt).map(N)(X[:, :N], U, xi, nm.p0) - X[:, 1:])
    # the robot's wheel-speed and input-rate limits: linear rows A w within [-b, b]
    A, b = robot_limit_rows(model.spec, loop.structure, N, controller.period)
    lbg = np.concatenate([np.zeros(g.numel()), -b])
    ubg = np.concatenate([np.zeros(g.numel()), b])
    A = _sparse(A, len(b), w.numel()) if len(b) else None
    if A is not None:
        g = ca.vertcat(g, ca.mtimes(A, w))
    lbw = np.full((n2, N + 1), -np.inf)
    ubw = np.full((n2, N + 1), np.inf)
    lbw[ia], ubw[ia] = -fall, fall
    lbw[:, 0] = ubw[:, 0] = x0
    lbw = np.concatenate([lbw.ravel(order="F"), np.full(m * N, -limit)])
    ubw = np.concatenate([ubw.ravel(order="F"), np.full(m * N, limit)])
    options = {"print_time": False,
               "ipopt": {"print_level": 0, "sb": "yes", "max_iter": int(max_iter), "tol": tol,
                         "hessian_approximation": hessian, **(ipopt or {})}}
    if derivatives == "compiled":
        options.update(_compiled_derivatives(nm, loop, N, w, X, U, xi, weights,
                                             hessian == "exact", A))
    iterations = _iteration_callback(w.numel(), g.numel())
    options["iteration_callback"] = iterations
    solver = ca.nlpsol("bound", "ipopt", {"x": w, "f": f, "g": g}, options)

    runs = []
    for name, X0, U0 in list(starts) or [("rest", None, None)]:
        if X0 is not None:
            X0 = np.asarray(X0, float).T
            Xs = np.column_stack([X0, X0[:, -1:]])
            Us = np.clip(np.asarray(U0, float).T, -limit, limit)
        else:
            Xs, Us = np.tile(x0[:, None], (1, N + 1)), np.zeros((m, N))
        Xs[:, 0] = x0
        start = time.perf_counter()
        with iterations.shown(f"bound from {name}"):
            sol = solver(x0=np.concatenate([Xs.ravel(order="F"), Us.ravel(order="F")]),
                         lbx=lbw, ubx=ubw, lbg=lbg, ubg=ubg)
        seconds = time.perf_counter() - start
        stats = solver.stats()
        note(f"bound from {name}: {stats['return_status']}, {stats['iter_count']} iterations, "
             f"{seconds:.1f} s")
        wv = np.asarray(sol["x"]).ravel()
        Xv = wv[:n2 * (N + 1)].reshape(n2, N + 1, order="F")
        Uv = wv[n2 * (N + 1):].reshape(m, N, order="F")
        pos = C[0] @ Xv[:, :N]
        value = float(np.sum((ref[0] - pos) ** 2) + np.sum((Xv[ia, :N] - trim) ** 2))
        timings = {key[len("t_wall_"):]: (int(stats.get("n_call_" + key[len("t_wall_"):], 0)),
                                          float(stats[key]))
                   for key in stats if key.startswith("t_wall_nlp_")}
        runs.append((name, value, stats["return_status"], int(stats["iter_count"]), seconds,
                     bool(stats["success"]), Xv, Uv, pos, timings))
    ok = [r for r in runs if r[5]] or runs
    best = min(ok, key=lambda r: r[1])
    name, value, status, iters, seconds, success, Xv, Uv, pos, timings = best
    return Bound(value, status, success, iters, seconds, t, Xv, Uv, pos, Xv[ia, :N],
                 limit, fall, [r[:5] for r in runs], derivatives, timings, model.spec.command_unit)


def _iteration_callback(n, m):
    """ipopt's iteration callback for a problem of n variables and m constraints (a class
    made here: CasADi is imported inside the functions)."""
    import casadi as ca

    class Iterations(ca.Callback):
        """ipopt's iteration callback: one step of a progress bar per iteration, with the
        objective, and the way a Ctrl-C during the solve stops it (ipopt through CasADi would
        swallow it: the start fails with a warning and the next one runs)."""

        def __init__(self, n, m):
            ca.Callback.__init__(self)
            self.sizes = {"x": n, "f": 1, "g": m, "lam_x": n, "lam_g": m, "lam_p": 0}
            self.progress = self.interrupt = None
            self.construct("bound_iterations", {})

        def get_n_in(self):
            return ca.nlpsol_n_out()

        def get_n_out(self):
            return 1

        def get_name_in(self, i):
            return ca.nlpsol_out(i)

        def get_name_out(self, i):
            return "stop"

        def get_sparsity_in(self, i):
            return ca.Sparsity.dense(self.sizes[ca.nlpsol_out(i)], 1)

        def eval(self, arg):
            if self.progress is not None:
                self.progress.set_postfix_str(f"objective {float(arg[1]):.6g}", refresh=False)
                self.progress.update(1)
            return [1 if self.interrupt is not None and self.interrupt.requested else 0]

        @contextlib.contextmanager
        def shown(self, desc):
            """The block of one solve: its bar and its deferred Ctrl-C (raised after it)."""
            self.progress = bar(desc, unit=" iterations")
            try:
                with DeferredInterrupt() as self.interrupt:
                    yield self.interrupt
            finally:
                self.progress.close()
                self.progress = self.interrupt = None
    return Iterations(n, m)


def robot_limit_rows(spec, structure, N, period):
    """The robot's limits as sparse rows on w = [vec(X) (2n x N+1); vec(U) (m x N)], |A w| <= b:
    each wheel's speed against the body, |q'_wheel - q'_pitch| <= wheel_speed_limit at every
    sample, and each input's change per period, |u_k - u_(k-1)| <= rate_limit * period, from
    u_(-1) = 0 (the law's first command moves from 0, as the firmware's). Returns (rows,
    cols, values) of A's non-zeros and b (numpy arrays; empty without limits)."""
    n = len(spec.coordinates)
    n2, m = 2 * n, len(spec.inputs)
    rows, cols, values, bounds = [], [], [], []

    def row(entries, bound):
        for col, value in entries:
            rows.append(len(bounds))
            cols.append(col)
            values.append(value)
        bounds.append(bound)
    if spec.wheel_speed_limit is not None:
        for wheel in sorted({structure.left, structure.right}):
            for k in range(N + 1):
                row([(k * n2 + n + wheel, 1.0), (k * n2 + n + structure.pitch, -1.0)],
                    spec.wheel_speed_limit)
    for j, rate in enumerate(spec.input_rate_limits):
        for k in range(N) if rate is not None else ():
            u = n2 * (N + 1) + k * m + j
            row([(u, 1.0)] + ([(u - m, -1.0)] if k else []), rate * period)
    return (np.array(rows, int), np.array(cols, int), np.array(values, float)), np.array(bounds, float)


def _compiled_derivatives(nm, loop, N, w, X, U, xi, weights, exact, A=None):
    """ipopt's jac_g (and hess_lag when ``exact``) from the compiled one-period functions,
    mapped over the N periods: g_k = F(x_k, u_k) - x_{k+1} gives the block d F / d (x_k, u_k)
    and -I on x_{k+1}; the Lagrangian's Hessian is block diagonal over (x_k, u_k). ``A``: the
    limits' linear rows after the dynamics (robot_limit_rows): constant rows of jac_g, nothing in
    the Hessian."""
    import casadi as ca
    n2, m = 2 * nm.n, nm.m
    nx = n2 * (N + 1)
    jac, hess = period_derivatives(nm, loop.substeps, loop.dt, weights)
    jsp, hsp = jac.sparsity_out(1), hess.sparsity_out(0)
    jac, hess = jit(_as_nonzeros(jac)), jit(_as_nonzeros(hess))
    p = ca.MX.sym("p", 0)

    def block_index(local):
        """Global indices in w of the entries of (x_k, u_k), one row per period k."""
        local = np.asarray(local)
        k = np.arange(N)[:, None]
        return np.where(local < n2, k * n2 + local, nx + k * m + (local - n2))

    x_next, jnz = jac.map(N)(X[:, :N], U, xi, nm.p0)
    g = ca.vec(x_next - X[:, 1:])
    r, c = (np.asarray(v) for v in jsp.get_triplet())
    k = np.arange(N)[:, None]
    rows = np.concatenate([(k * n2 + r).ravel(), np.arange(n2 * N)])
    cols = np.concatenate([block_index(c).ravel(), n2 + np.arange(n2 * N)])
    values = ca.vertcat(ca.vec(jnz), -ca.DM.ones(n2 * N))
    extra = 0 if A is None else A.size1()
    if extra:
        lr, lc = (np.asarray(v) for v in A.sparsity().get_triplet())
        g = ca.vertcat(g, ca.mtimes(A, w))
        rows, cols = np.concatenate([rows, n2 * N + lr]), np.concatenate([cols, lc])
        values = ca.vertcat(values, ca.DM(A.nonzeros()))
    out = {"jac_g": ca.Function("nlp_jac_g", [w, p], [g, _assemble(n2 * N + extra, w.numel(), rows,
                                                                   cols, values)],
                                ["x", "p"], ["g", "jac_g_x"])}
    if exact:
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", n2 * N + extra)
        hnz = hess.map(N)(X[:, :N], U, xi, nm.p0, ca.reshape(lam_g[:n2 * N], n2, N), lam_f)
        r, c = (np.asarray(v) for v in hsp.get_triplet())
        H = _assemble(w.numel(), w.numel(), block_index(r).ravel(), block_index(c).ravel(),
                      ca.vec(hnz))
        out["hess_lag"] = ca.Function("nlp_hess_l", [w, p, lam_f, lam_g], [H],
                                      ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
    return out
