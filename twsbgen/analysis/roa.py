"""The region of attraction measured: initial tilts and tilt rates, simulated and classified.

:func:`roa_outcomes` runs a closed loop (simulate.ClosedLoop, batched and compiled) from many
initial states (pitch, pitch rate; position and velocity zero by default) with no reference move,
no disturbance and no noise, and :func:`classify` sorts each run by its tail (see there for the
thresholds). :func:`roa_grid` does it on a pitch x pitch-rate grid; :func:`ellipse_inside`
says which grid points lie in a certificate's ellipse (the slice x = v = 0 of {z^T P z <= c}).
"""

from __future__ import annotations

import numpy as np

from ..errors import TwsbError

__all__ = ["OUTCOMES", "TAIL", "classify", "initial_carries", "roa_outcomes", "roa_grid",
           "ellipse_inside", "outcome_counts"]

#: the classes, in the order of their integer codes
OUTCOMES = ("recovered", "limit_cycle", "unsettled", "fell")
TAIL = 0.4           # share of the run (at least 1 s) the verdict looks at
SETTLED_PITCH = 0.02     # rad: recovered when |pitch| stays below this in the tail ...
SETTLED_DRIFT = 0.02     # m: ... and the position moves less than this in the tail (at rest)
SUSTAINED = 0.97         # limit cycle: the tail's pitch amplitude decays by less than 3 % per
                         # second (a slow but stable PD loop decays by ~9 %/s: unsettled)


def classify(pitch, position, fallen, period):
    """Integer codes (index into OUTCOMES) for B runs given as B x N arrays at the samples.

    fell: the fall guard cut the motors at some sample; recovered: in the tail (the last
    TAIL of the run, at least 1 s) |pitch| <= SETTLED_PITCH and the position varies by at most
    SETTLED_DRIFT (balanced and at rest); limit_cycle: not recovered, and the pitch amplitude
    (max |pitch - mean|) over the tail's second half, against its first half, decays by a
    factor per second of at least SUSTAINED and stays above SETTLED_PITCH / 2 (an oscillation
    below SETTLED_PITCH with the robot at rest counts as recovered); unsettled: neither (still converging or drifting
    when the run ends: a longer run would tell).
    """
    pitch, position = np.atleast_2d(pitch), np.atleast_2d(position)
    fallen = np.atleast_2d(fallen).astype(bool)
    N = pitch.shape[1]
    tail = min(N, max(int(round(TAIL * N)), int(round(1.0 / period))))
    p, x = pitch[:, -tail:], position[:, -tail:]
    recovered = (np.max(np.abs(p), axis=1) <= SETTLED_PITCH) & (np.ptp(x, axis=1) <= SETTLED_DRIFT)
    half = tail // 2
    first, second = p[:, :half], p[:, half:]

    def amplitude(a):
        return np.max(np.abs(a - a.mean(axis=1, keepdims=True)), axis=1)
    a1, a2 = amplitude(first), amplitude(second)
    seconds = max(1, half) * period
    with np.errstate(divide="ignore", invalid="ignore"):
        per_second = (a2 / a1) ** (1 / seconds)
    cycle = (per_second >= SUSTAINED) & (a2 > SETTLED_PITCH / 2)
    cycle &= (_crossings(first) >= 2) & (_crossings(second) >= 2)
    code = np.full(pitch.shape[0], OUTCOMES.index("unsettled"))
    code[cycle] = OUTCOMES.index("limit_cycle")
    code[recovered] = OUTCOMES.index("recovered")
    code[fallen.any(axis=1)] = OUTCOMES.index("fell")
    return code


def _crossings(a):
    side = np.sign(a - a.mean(axis=1, keepdims=True))
    return np.sum(side[:, 1:] * side[:, :-1] < 0, axis=1)


def initial_carries(loop, pitch, rate, position=None, velocity=None):
    """The loop's carries (rows x B) for B initial states, both wheels alike, at rest otherwise."""
    n = loop.numeric.n
    il, ir, ia = loop.slots
    R = loop.model.spec.wheel_radius
    B = len(pitch)
    X = np.zeros((2 * n, B))
    X[ia], X[n + ia] = pitch, rate
    if position is not None:
        X[il] = X[ir] = np.asarray(position) / R
    if velocity is not None:
        X[n + il] = X[n + ir] = np.asarray(velocity) / R
    sample = X[[il, ir, n + il, n + ir, ia, n + ia]]
    return np.vstack([X, np.zeros((1, B)), np.tile(sample, (loop.measurement_delay, 1)),
                      np.zeros((2 * loop.actuation_delay, B)), np.zeros((loop.law_states, B))])


def roa_outcomes(loop, pitch, rate, duration=20.0, position=None, velocity=None, threads=2,
                 chunk=500):
    """Outcome codes for runs of ``duration`` s from the initial states given as arrays."""
    from ..simulate import Scenario
    pitch, rate = np.asarray(pitch, float).ravel(), np.asarray(rate, float).ravel()
    if len(pitch) == 0 or len(pitch) != len(rate):
        raise TwsbError("the region-of-attraction grid is empty")
    t, ref, xi, noise = loop.inputs(Scenario(case="1", reference="none", duration=duration))
    steps = len(t)
    cp, p = loop.control_parameters(), loop.numeric.p0
    codes = []
    total = len(pitch)
    chunk = min(chunk, total)
    # the last chunk is padded to the same size: one compiled batch function for all chunks
    pad = (-total) % chunk
    extend = (lambda a: None if a is None else np.concatenate([np.asarray(a, float).ravel(),
                                                                np.zeros(pad)]))
    pitch, rate, position, velocity = map(extend, (pitch, rate, position, velocity))
    for start in range(0, total + pad, chunk):
        sl = slice(start, start + chunk)
        carries = initial_carries(loop, pitch[sl], rate[sl],
                                  None if position is None else position[sl],
                                  None if velocity is None else velocity[sl])
        count = carries.shape[1]
        loop.require_size(steps, count)
        Y = loop.batch_call(steps, count, threads, (carries, ref, xi, noise, cp[:, None], p[:, None]))
        Y = Y.reshape(6, count, steps)   # runs side by side, N columns each
        codes.append(classify(Y[1], Y[0], Y[5] > 0.5, loop.controller.period))
    return np.concatenate(codes)[:total]


def roa_grid(loop, pitch_range, rate_range, points=(100, 100), duration=20.0, threads=2):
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
    codes = roa_outcomes(loop, P.ravel(), Rt.ravel(), duration, threads=threads)
    return pa, ra, codes.reshape(n_rate, n_pitch)


def ellipse_inside(P2, c, pitch, rate):
    """True where (pitch, rate) lies in {[pitch, rate] P2 [pitch, rate]^T <= c}."""
    pitch, rate = np.asarray(pitch), np.asarray(rate)
    return P2[0, 0] * pitch ** 2 + 2 * P2[0, 1] * pitch * rate + P2[1, 1] * rate ** 2 <= c


def outcome_counts(codes):
    codes = np.asarray(codes).ravel()
    return {name: int(np.sum(codes == i)) for i, name in enumerate(OUTCOMES)}
