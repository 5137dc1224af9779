"""The Lyapunov conditions of the paper's Theorem 1, checked rather than assumed.

:func:`class_k_conditions` proves the class-K conditions of eq. (37) and Lemmas 1-2 with SymPy
for the given numbers; :func:`potential_closed_form` is the integral term (35) of each law;
:func:`lyapunov_function` builds V of eq. (34) and its derivative along the real plant's flow as
a CasADi function, :func:`lyapunov_trace` evaluates it along a simulated run and
:func:`lyapunov_summary` / :func:`positive_intervals` say where V' > 0.
"""

from __future__ import annotations

import math

import numpy as np

from ..model import Model
from ..numeric import NumericModel

__all__ = ["class_k_conditions", "potential_closed_form", "lyapunov_function", "lyapunov_trace",
           "positive_intervals", "lyapunov_summary"]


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

    from ..controllers import exact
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
    R = spec.wheel_radius_in(p)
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


def lyapunov_trace(function, result, X, ref, xi_t, p, structure=None):
    """V, V', kinetic and potential terms (arrays of N) at the samples of a simulated run;
    structure: the robot's (spec.Structure), whose inputs the run's two wheel commands become
    (None: each wheel its own input)."""
    N = len(result.t)
    r = np.vstack([ref[0], ref[1], result.pitch_ref])
    u = (np.vstack([result.torque_left, result.torque_right]) if structure is None
         else structure.robot_inputs(result.torque_left, result.torque_right))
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
