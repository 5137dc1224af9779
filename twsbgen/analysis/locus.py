"""ANPD beyond its threshold band: the locus of its effective-gain linearisation.

Outside |e| > delta the ANPD gains are k |e|^(c-1); :func:`anpd_locus` freezes each channel's
gain at that value and follows the closed-loop poles as |e| sweeps from the band to the largest
error of the simulations (:func:`channel_errors` gives the law's errors along a run). A
describing-gain picture, not a stability proof.
"""

from __future__ import annotations

import numpy as np

from .feedback import LawJacobian, anpd_gains_from_linear, band_gains, closed_loop_matrices, linear_feedback
from .linear import Linearisation
from .poles import is_stable

__all__ = ["CHANNELS", "anpd_locus", "channel_errors"]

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


def channel_errors(controller, lin: Linearisation, X, ref, pitch_ref):
    """The law's four errors along a run (arrays of N), in the controller's units:
    e1 = sx (x_ref - x), e1' = sx (v_ref - v), e2 = sa (pitch_ref - pitch), e2' = -sa pitch_rate."""
    z = X @ lin.T.T
    sx, sa = controller.position_scale, controller.angle_scale
    return {"e1": sx * (ref[0] - z[:, 0]), "e1_dot": sx * (ref[1] - z[:, 1]),
            "e2": sa * (pitch_ref - z[:, 2]), "e2_dot": -sa * z[:, 3]}
