"""A sampled quadratic Lyapunov certificate of a closed loop at upright.

The linearised sampled loop z+ = Acd z (z = [x, v, pitch, pitch_rate], zero reference, the
command computed at the sample and held) gives V(z) = z^T P z with Acd^T P Acd - P = -Q
(scipy's discrete Lyapunov solver). :func:`certify` then searches the largest level c such
that the *nonlinear* closed loop (the law with fal, its guards, torque clamp and pitch-reference
clamp, the RK4 plant: one call of simulate.ClosedLoop's compiled period function on a batch of
states) decreases V over one period at every sampled state of {V <= c}: the volume and its shell
{V = c}, seeded. A sampled check, not a proof: it says no sampled state of the set breaks the
decrease, with the sample count and seed to reproduce it. It is made on the symmetric subspace
(both wheels alike), which the loop leaves invariant for a symmetric robot; the heading mode (its
own loop, docs/controller.md "Heading") is outside the certificate.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import TwsbError
from ..numeric import BufferedFunction, jit
from .feedback import LawJacobian, closed_loop_matrices, linear_feedback
from .linear import Linearisation

__all__ = ["Certificate", "linear_loop_matrix", "lyapunov_matrix", "sample_level_set",
           "one_period", "decrease_check", "certify"]

SEARCH_SAMPLES = 20000   # states per trial level while searching c
FINAL_SAMPLES = 100000   # states of the final check at the certified level
MARGIN = 0.9             # the certified level is this fraction of the last level that passed,
                         # so that a sample with another seed does not land on the sampled edge


@dataclass
class Certificate:
    """V = z^T P z decreases over one period on every sampled state of {V <= c}.

    P (4 x 4) on z = [x (m), v (m/s), pitch (rad), pitch_rate (rad/s)]; Q the weight of the
    discrete Lyapunov equation; c the certified level (0 when even the smallest level tried
    fails); samples, seed: the final check; worst: max over those samples of
    (V(z+) - V(z)) / V(z) (< 0 when certified); tilt_from_rest: the largest pitch with the other
    states zero inside {V <= c} (sqrt(c / P_pp)); rate_at_upright: the same for the pitch rate;
    tilt_max: the largest pitch anywhere in the set (sqrt(c (P^-1)_pp)); levels_tried: the search.
    """
    law: str
    P: np.ndarray
    Q: np.ndarray
    c: float
    samples: int
    seed: int
    worst: float
    levels_tried: list

    @property
    def certified(self):
        return self.c > 0 and self.worst < 0

    def _reach(self, i, free):
        if free:
            return float(np.sqrt(self.c * np.linalg.inv(self.P)[i, i]))
        return float(np.sqrt(self.c / self.P[i, i]))

    @property
    def tilt_from_rest(self):
        return self._reach(2, False)

    @property
    def rate_at_upright(self):
        return self._reach(3, False)

    @property
    def tilt_max(self):
        return self._reach(2, True)

    def slice_matrix(self):
        """P restricted to (pitch, pitch_rate) with x = v = 0: the ellipse drawn on the ROA map."""
        return self.P[2:, 2:]

    def as_dict(self):
        return {"law": self.law, "c": self.c, "certified": self.certified, "samples": self.samples,
                "seed": self.seed, "worst_relative_change": self.worst,
                "tilt_from_rest_rad": self.tilt_from_rest, "rate_at_upright_rad_s": self.rate_at_upright,
                "tilt_max_rad": self.tilt_max, "P": self.P.tolist(), "Q": self.Q.tolist()}


def linear_loop_matrix(law, lin: Linearisation, model, controller, lqr=None):
    """Acd (4 x 4), the sampled linear closed loop of ``law`` (an analyze key: pd, anpd,
    lqr_cascade, or lqr, the state-feedback design) at upright.

    A registry law: its exact linear form with ``controller``'s gains (anpd: inside its
    threshold band; lqr_cascade: the lqr law); lqr: Ad - Bd K of ``lqr`` (an LQRDesign without
    integral action). npd has no linearisation at upright.
    """
    from .run import STATE_FEEDBACK, law_key, loop_law
    if law == STATE_FEEDBACK:
        if lqr is None or lqr.integral:
            raise TwsbError("the certificate needs an LQR design without integral action")
        return lqr.Ad - lqr.Bd @ lqr.K
    from ..laws import LAWS
    law = loop_law(law)
    if LAWS[law].linear not in ("self", "band"):
        certified = [law_key(name) for name, r in LAWS.items() if r.linear in ("self", "band")]
        raise TwsbError(f"law '{law}' has no linearisation at upright of its own, so no quadratic "
                        f"certificate (certified laws: {', '.join(certified + [STATE_FEEDBACK])})")
    fb = linear_feedback(lin, LawJacobian(model, controller.replace(law=law)), name=law)
    return closed_loop_matrices(lin, fb)[1]


def lyapunov_matrix(Acd, Q=None):
    """P with Acd^T P Acd - P = -Q (Q = I by default); TwsbError when Acd is not Schur stable."""
    import scipy.linalg
    radius = float(np.max(np.abs(np.linalg.eigvals(Acd))))
    if radius >= 1:
        raise TwsbError(f"the linearised sampled loop is unstable (spectral radius {radius:.4g}): "
                        "no quadratic Lyapunov function exists")
    Q = np.eye(len(Acd)) if Q is None else np.asarray(Q, float)
    P = scipy.linalg.solve_discrete_lyapunov(Acd.T, Q)
    return (P + P.T) / 2, Q


def sample_level_set(P, c, count, rng):
    """``count`` states z (4 x count) of {z^T P z <= c}: half uniform in the volume, half on the
    shell {z^T P z = c} (where a decrease fails first)."""
    L = np.linalg.cholesky(P)
    u = rng.standard_normal((len(P), count))
    u /= np.linalg.norm(u, axis=0)
    radius = rng.uniform(0, 1, count) ** (1 / len(P))
    radius[: count // 2] = 1.0
    return np.linalg.solve(L.T, u * radius) * np.sqrt(c)


def one_period(loop, count, threads=2):
    """The loop's compiled period function mapped over ``count`` states (cached on the loop):
    z (4 x count) -> z after one period, zero reference, no disturbance, no noise."""
    cache = loop.__dict__.setdefault("_one_period", {})
    if count not in cache:
        if loop.measurement_delay or loop.actuation_delay or loop.law_states:
            raise TwsbError("the certificate covers loops without delays or law states")
        import casadi as ca
        f = loop.period_graph
        mapped = f.map(count, "thread", threads) if threads > 1 else f.map(count)
        # carry per state, the other inputs one column shared by all (broadcast by map)
        args = [ca.MX.sym(name, f.size1_in(i), count if i == 0 else 1)
                for i, name in enumerate(f.name_in())]
        batch = ca.Function("one_period", args, [mapped(*args)[0]], f.name_in(), ["carry_next"])
        cache[count] = BufferedFunction(jit(batch) if loop.compile else batch)
    return cache[count]


def _step(loop, T, z, threads):
    count = z.shape[1]
    X = np.linalg.pinv(T) @ z
    carry = np.vstack([X, np.zeros((1, count))])
    f = one_period(loop, count, threads)
    g = loop.period_graph
    out = f(carry, np.zeros((3, 1)), np.zeros((g.size1_in(2), 1)), np.zeros((6, 1)),
            loop.control_parameters()[:, None], loop.numeric.p0[:, None])[0]
    # a state the guards cut (a fall) is a failed decrease whatever V does next
    fell = out[X.shape[0]] > 0.5
    return T @ out[:X.shape[0]], fell


def decrease_check(loop, T, P, c, count, seed, threads=2):
    """max over ``count`` seeded samples of {V <= c} of (V(z+) - V(z)) / V(z) (+inf on a fall)."""
    rng = np.random.default_rng(seed)
    z = sample_level_set(P, c, count, rng)
    z_next, fell = _step(loop, T, z, threads)
    V0 = np.einsum("in,ij,jn->n", z, P, z)
    V1 = np.einsum("in,ij,jn->n", z_next, P, z_next)
    change = (V1 - V0) / V0
    change[fell] = np.inf
    return float(np.max(change))


def certify(loop, lin: Linearisation, Acd, law="", Q=None, seed=0, samples=FINAL_SAMPLES,
            search_samples=SEARCH_SAMPLES, threads=2, iterations=14) -> Certificate:
    """The largest sampled level c of V = z^T P z (P from Acd) on which ``loop`` decreases V.

    Search: levels grow by 10x from a level inside the linear region until one fails, then
    bisection on log c (``iterations`` trials of ``search_samples`` states); the certified level
    is MARGIN times the last passing one, checked again with ``samples`` states of seed ``seed``.
    """
    P, Q = lyapunov_matrix(Acd, Q)
    T = lin.T
    tried = []

    def passes(c, n, s):
        worst = decrease_check(loop, T, P, c, n, s, threads)
        tried.append((float(c), worst))
        return worst < 0

    # start where the pitch reaches 1e-3 rad from rest: deep in the linear region
    lo = P[2, 2] * 1e-6
    if not passes(lo, search_samples, seed + 1):
        return Certificate(law, P, Q, 0.0, search_samples, seed + 1, tried[-1][1], tried)
    hi = lo * 10
    while passes(hi, search_samples, seed + 1):
        lo, hi = hi, hi * 10
        if hi > P[2, 2] * 1e4:       # the pitch would reach 100 rad: stop growing
            break
    for _ in range(iterations):
        mid = np.sqrt(lo * hi)
        if passes(mid, search_samples, seed + 1):
            lo = mid
        else:
            hi = mid
    c = MARGIN * lo
    worst = decrease_check(loop, T, P, c, samples, seed, threads)
    if worst >= 0:                   # the dense sample found what the search missed: shrink
        while worst >= 0 and c > P[2, 2] * 1e-8:
            c *= 0.5
            worst = decrease_check(loop, T, P, c, samples, seed, threads)
    return Certificate(law, P, Q, float(c), samples, seed, worst, tried)
