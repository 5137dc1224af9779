"""The region of attraction measured: initial tilts and tilt rates, simulated and classified.

:func:`roa_outcomes` runs a closed loop (simulate.ClosedLoop, batched and compiled) from many
initial states (pitch, pitch rate; position and velocity zero by default) with no reference move,
no disturbance and no noise, and :func:`classify` sorts each run with simulate's own classifier
(simulate.classify: the same bands, tail and names as a simulated run's verdict).
:func:`roa_grid` does it on a pitch x pitch-rate grid; :func:`ellipse_inside` says which grid
points lie in a certificate's ellipse (the slice x = v = 0 of {z^T P z <= c}).
"""

from __future__ import annotations

import numpy as np

from ..errors import TwsbError

__all__ = ["OUTCOMES", "OUTCOME_OF", "ROA_CHUNK", "classify", "initial_carries", "roa_outcomes", "roa_grid",
           "ellipse_inside", "outcome_counts"]

#: the classes, in the order of their integer codes
OUTCOMES = ("recovered", "limit_cycle", "not_settled", "fell")
#: simulate's verdict (simulate.VERDICTS) -> the map's class: one classifier for both, so a run
#: simulate calls a limit cycle is one in the map; "recovered" joins settled and never left
#: the bands (an initial state already inside them that stays there)
OUTCOME_OF = {"settled": "recovered", "in_band": "recovered", "limit_cycle": "limit_cycle",
              "not_settled": "not_settled", "fell": "fell"}


def classify(t, position, pitch, fall_limit, trim=0.0):
    """Integer codes (index into OUTCOMES) for B runs given as B x N arrays on the time grid t
    (s): simulate.classify's verdicts of runs with no reference move and no disturbance
    (x_ref = 0, quiet from t[0], the noise-free limit-cycle floor), so its bands and tail apply:
    recovered when |pitch| <= SETTLE_PITCH and |x| <= SETTLE_POSITION from some time to the end
    of the run (back at rest where it started), limit_cycle when the position or the pitch
    oscillates without decaying (simulate.oscillations), fell past fall_limit, not_settled
    otherwise (a longer run would tell). trim: the robot's rest pitch, the band's centre (rad)."""
    from ..simulate import classify as verdicts
    position, pitch = np.atleast_2d(position), np.atleast_2d(pitch)
    t = np.asarray(t, float)
    verdict = verdicts(t, position, np.zeros_like(position), pitch, fall_limit, t[0],
                       trim=trim)["verdict"]
    code = {v: OUTCOMES.index(o) for v, o in OUTCOME_OF.items()}
    return np.array([code[v] for v in verdict], dtype=int)


def initial_carries(loop, pitch, rate, position=None, velocity=None):
    """The loop's carries (rows x B) for B initial states, both wheels alike, at rest otherwise
    (pitch: from the robot's trim, as a scenario's initial_tilt)."""
    n = loop.numeric.n
    il, ir, ia = loop.slots
    R = loop.model.spec.wheel_radius
    B = len(pitch)
    X = np.zeros((2 * n, B))
    X[ia], X[n + ia] = (np.asarray(pitch) + loop.pitch_trim if loop.pitch_trim else pitch), rate
    if position is not None:
        X[il] = X[ir] = np.asarray(position) / R
    if velocity is not None:
        X[n + il] = X[n + ir] = np.asarray(velocity) / R
    sample = X[[il, ir, n + il, n + ir, ia, n + ia]]
    return np.vstack([X, np.zeros((1, B)), np.tile(sample, (loop.measurement_delay, 1)),
                      np.zeros((2 * loop.actuation_delay, B)), np.zeros((loop.law_states, B))])


#: runs of the map simulated in one batch (the last padded to the same size)
ROA_CHUNK = 500


def roa_outcomes(loop, pitch, rate, duration=20.0, position=None, velocity=None, threads=2,
                 chunk=None, desc="roa"):
    """Outcome codes for runs of ``duration`` s from the initial states given as arrays (a
    progress bar ``desc`` over the runs, twsbgen.progress)."""
    from ..progress import bar
    from ..simulate import Scenario
    pitch, rate = np.asarray(pitch, float).ravel(), np.asarray(rate, float).ravel()
    if len(pitch) == 0 or len(pitch) != len(rate):
        raise TwsbError("the region-of-attraction grid is empty")
    t, ref, xi, noise = loop.inputs(Scenario(case="1", reference="none", duration=duration))
    steps = len(t)
    cp, p = loop.control_parameters(), loop.numeric.p0
    codes = []
    total = len(pitch)
    chunk = min(chunk or ROA_CHUNK, total)
    # the last chunk is padded to the same size: one compiled batch function for all chunks
    pad = (-total) % chunk
    extend = (lambda a: None if a is None else np.concatenate([np.asarray(a, float).ravel(),
                                                                np.zeros(pad)]))
    pitch, rate, position, velocity = map(extend, (pitch, rate, position, velocity))
    progress = bar(desc, total, "run")
    for start in range(0, total + pad, chunk):
        sl = slice(start, start + chunk)
        carries = initial_carries(loop, pitch[sl], rate[sl],
                                  None if position is None else position[sl],
                                  None if velocity is None else velocity[sl])
        count = carries.shape[1]
        loop.require_size(steps, count)
        Y = loop.batch_call(steps, count, threads, (carries, ref, xi, noise, cp[:, None], p[:, None]))
        Y = Y.reshape(6, count, steps)   # runs side by side, N columns each
        codes.append(classify(t, Y[0], Y[1], loop.controller.fall_limit, trim=loop.pitch_trim))
        progress.update(min(chunk, total - start))
    progress.close()
    return np.concatenate(codes)[:total]


def roa_grid(loop, pitch_range, rate_range, points=(100, 100), duration=20.0, threads=2,
             desc="roa"):
    """Outcome codes (rate points x pitch points) on the grid [-pitch_range, pitch_range] x
    [-rate_range, rate_range] (rad, rad/s). Returns (pitch axis, rate axis, codes)."""
    n_pitch, n_rate = (int(v) for v in points)
    if min(n_pitch, n_rate) < 1:
        raise TwsbError("the region-of-attraction grid is empty (points must be >= 1 per axis)")
    if not (pitch_range > 0 and rate_range > 0):
        raise TwsbError("the region-of-attraction ranges must be positive")
    pa = np.linspace(-pitch_range, pitch_range, n_pitch)
    ra = np.linspace(-rate_range, rate_range, n_rate)
    P, Rt = np.meshgrid(pa, ra)
    codes = roa_outcomes(loop, P.ravel(), Rt.ravel(), duration, threads=threads, desc=desc)
    return pa, ra, codes.reshape(n_rate, n_pitch)


def ellipse_inside(P2, c, pitch, rate):
    """True where (pitch, rate) lies in {[pitch, rate] P2 [pitch, rate]^T <= c}."""
    pitch, rate = np.asarray(pitch), np.asarray(rate)
    return P2[0, 0] * pitch ** 2 + 2 * P2[0, 1] * pitch * rate + P2[1, 1] * rate ** 2 <= c


def outcome_counts(codes):
    codes = np.asarray(codes).ravel()
    return {name: int(np.sum(codes == i)) for i, name in enumerate(OUTCOMES)}
