"""Reference trajectories: a set-point step and the jerk-limited (double-S) profile of Sec. 4.2."""

from __future__ import annotations

import functools
import math

import numpy as np

from .errors import TwsbError


def step_reference(t, distance, start=0.0):
    """Set-point step to ``distance`` (m) at time ``start`` (s): arrays position, velocity, acceleration."""
    t = np.asarray(t, dtype=float)
    position = np.where(t >= start, distance, 0.0)
    return position, np.zeros_like(t), np.zeros_like(t)


def _accel_phase(v, a_max, j_max):
    """Jerk time Tj and whole acceleration time Ta to go from rest to speed v (s)."""
    if v * j_max < a_max ** 2:      # a_max is never reached: triangular acceleration
        tj = math.sqrt(v / j_max)
        return tj, 2 * tj
    tj = a_max / j_max
    return tj, tj + v / a_max


def jerk_limited_segments(distance, v_max=0.5, a_max=0.1, j_max=0.4):
    """The double-S profile from rest to rest over ``distance`` as (duration, jerk) segments.

    Peak speed is v_max if the distance allows it, else the largest speed that covers it
    (found by bisection: accelerating to v and back covers v * Ta(v)).
    """
    if min(v_max, a_max, j_max) <= 0:
        raise TwsbError("trajectory limits v_max, a_max and j_max must be positive")
    d = abs(distance)
    if d == 0:
        return []
    v = v_max
    if v * _accel_phase(v, a_max, j_max)[1] > d:
        lo, hi = 0.0, v_max
        for _ in range(200):
            v = (lo + hi) / 2
            lo, hi = (v, hi) if v * _accel_phase(v, a_max, j_max)[1] < d else (lo, v)
        v = (lo + hi) / 2
    tj, ta = _accel_phase(v, a_max, j_max)
    peak_accel = v / (ta - tj)
    jerk = math.copysign(peak_accel / tj, distance)
    cruise = max(0.0, d / v - ta)
    return [(tj, jerk), (ta - 2 * tj, 0.0), (tj, -jerk), (cruise, 0.0),
            (tj, -jerk), (ta - 2 * tj, 0.0), (tj, jerk)]


def jerk_limited_knots(distance, v_max=0.5, a_max=0.1, j_max=0.4, start=0.0):
    """The double-S move as knots (t0, p0, v0, a0, jerk): from time t0 (s) the reference is
    p0 + v0 s + a0 s^2/2 + jerk s^3/6 (s = t - t0) until the next knot; the last knot is the end
    (the reference is then ``distance`` at rest). Before the first knot it is at rest at 0.
    jerk_limited_reference and the firmware's twsb_trajectory_sample both evaluate these."""
    knots = []
    t0, p0, v0, a0 = start, 0.0, 0.0, 0.0
    for duration, jerk in jerk_limited_segments(distance, v_max, a_max, j_max):
        if duration > 0:
            knots.append((t0, p0, v0, a0, jerk))
        p0 += v0 * duration + a0 * duration ** 2 / 2 + jerk * duration ** 3 / 6
        v0 += a0 * duration + jerk * duration ** 2 / 2
        a0 += jerk * duration
        t0 += duration
    knots.append((t0, float(distance), 0.0, 0.0, 0.0))
    return knots


def jerk_limited_reference(t, distance, v_max=0.5, a_max=0.1, j_max=0.4, start=0.0):
    """Position (m), velocity (m/s) and acceleration (m/s^2) of the double-S move at times ``t``."""
    t = np.asarray(t, dtype=float)
    pos, vel, acc = np.zeros_like(t), np.zeros_like(t), np.zeros_like(t)
    knots = jerk_limited_knots(distance, v_max, a_max, j_max, start)
    for (t0, p0, v0, a0, jerk), following in zip(knots, knots[1:]):
        inside = (t >= t0) & (t < following[0])
        s = t[inside] - t0
        acc[inside] = a0 + jerk * s
        vel[inside] = v0 + a0 * s + jerk * s ** 2 / 2
        # s * s * s, not s ** 3: numpy's power takes AVX-512 code on some CPUs, whose last bit
        # differs from glibc's (the README's tune then gave other bytes there); * is IEEE's
        pos[inside] = p0 + v0 * s + a0 * s ** 2 / 2 + jerk * (s * s * s) / 6
    after = t >= knots[-1][0]
    pos[after], vel[after], acc[after] = distance, 0.0, 0.0
    return pos, vel, acc


@functools.lru_cache(maxsize=None)
def segment_polynomials() -> dict:
    """One segment of the double-S move in SymPy: constant jerk j from (p0, v0, a0) for s
    seconds, {"position", "velocity", "acceleration": expression}. The firmware's C and SIL's
    float32 reference are both printed from these (SymPy imported here only: simulate needs none)."""
    import sympy as sp
    s, p0, v0, a0, j = sp.symbols("s p0 v0 a0 j", real=True)
    return {"position": p0 + v0 * s + a0 * s ** 2 / 2 + j * s ** 3 / 6,
            "velocity": v0 + a0 * s + j * s ** 2 / 2,
            "acceleration": a0 + j * s}
