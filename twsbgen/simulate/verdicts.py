"""The verdict on a run: settled, in band, limit cycle, not settled or fell.

The bands (SETTLE_*), the limit-cycle test (LIMIT_CYCLE_*, :func:`oscillations`: the position
error or the pitch, after the transient, turns at least three times about its mean and its swings
do not decay) and when a run's transient ends (:func:`transient_end`, QUIET_FRACTION);
:func:`classify` gives the verdicts of many runs at once, :func:`verdict_text` its words and
:func:`limit_cycle_floor` the smallest pitch swing called a cycle in a scenario. The analysis's
region-of-attraction map classifies its runs with the same function.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ..batch_kernel import log

if TYPE_CHECKING:
    from .scenario import Scenario

__all__ = ["SETTLE_PITCH", "SETTLE_POSITION", "SETTLE_DWELL", "LIMIT_CYCLE_FLOOR",
           "LIMIT_CYCLE_FLOOR_POSITION", "LIMIT_CYCLE_HYSTERESIS", "LIMIT_CYCLE_TURNS",
           "LIMIT_CYCLE_DECAY", "QUIET_FRACTION", "VERDICTS", "CYCLE_CHANNELS", "transient_end",
           "classify", "classify_magnitudes", "oscillations", "first_sample", "verdict_text", "limit_cycle_floor"]

SETTLE_PITCH = 0.02      # rad: settled when |pitch| stays below this ...
SETTLE_POSITION = 0.02   # m: ... and |x_ref - x| below this, to the end of the run
SETTLE_DWELL = 0.5       # s: ... and at least for this long before the end
# A limit cycle, looked for in the position error x_ref - x (m) and in the pitch (rad), each on
# its own over the tail (the run after its transient, :func:`oscillations`): the channel crosses
# its tail mean (by more than LIMIT_CYCLE_HYSTERESIS of the tail's peak-to-peak swing, so noise
# at the mean is no crossing) and turns between the crossings; it holds at least
# LIMIT_CYCLE_TURNS turning points (two swings, one whole period: a sine is found whatever its
# phase when the tail holds 1.7 of its periods, so periods up to a third of the horizon when the
# transient ends before 0.43 of it, and often when it holds fewer), the last less than a period
# before the end; the later half of its swings (turning point to turning point) is on average at least
# its floor (LIMIT_CYCLE_FLOOR rad of pitch, LIMIT_CYCLE_FLOOR_POSITION m of position) and,
# fitted by a line in log against time, shrinks by less than LIMIT_CYCLE_DECAY per second
# beyond two standard errors of the fit (a 9 %/s decay is a slow recovery, not a cycle; a
# cycle whose swing wanders by 10 % from swing to swing, or a chaotic one, is still one).
LIMIT_CYCLE_FLOOR = 1e-3
LIMIT_CYCLE_FLOOR_POSITION = 0.01
LIMIT_CYCLE_HYSTERESIS = 0.05
LIMIT_CYCLE_TURNS = 3
LIMIT_CYCLE_DECAY = 0.03
# A reference or disturbance has ended once it stays below this fraction of its peak.
QUIET_FRACTION = 0.01
VERDICTS = ("settled", "in_band", "limit_cycle", "not_settled", "fell")
# The channels the limit-cycle test looks at, as limit_cycle's keys name them.
CYCLE_CHANNELS = ("position", "pitch")


def transient_end(t, ref, disturbance):
    """The time (s) after which the reference is at rest and the disturbance has died away:
    reference velocity and acceleration zero and |disturbance| below QUIET_FRACTION of its peak
    from then on (t[0] when neither moves). ref: 3 x N (position, velocity, acceleration);
    disturbance: N samples (or None)."""
    t = np.asarray(t, float)
    active = np.any(np.abs(np.asarray(ref, float)[1:3]) > 0, axis=0)
    if disturbance is not None and np.any(disturbance):
        d = np.abs(np.asarray(disturbance, float))
        active |= d > QUIET_FRACTION * d.max()
    idx = np.nonzero(active)[0]
    return float(t[0]) if idx.size == 0 else float(t[min(idx[-1] + 1, len(t) - 1)])


def classify(t, x, x_ref, pitch, fall_limit, quiet_from=0.0, floor=LIMIT_CYCLE_FLOOR, trim=0.0):
    """The verdict on runs: settled, in band, limit cycle, not settled or fell. Vectorised:
    x, x_ref, pitch are N samples or B x N (B runs on the time grid t); quiet_from is a time (s)
    or B of them, the end of the reference's motion and of the disturbance (transient_end).

    Bands: |pitch - trim| <= SETTLE_PITCH and |x_ref - x| <= SETTLE_POSITION (trim: the pitch
    the robot rests at, rad: model.Trim; 0 upright). Tail: the run from quiet_from on. A run
      - "fell" when |pitch| exceeded fall_limit;
      - is a "limit_cycle" when its position error x_ref - x or its pitch holds a sustained
        oscillation in the tail (:func:`oscillations`; the pitch's floor is ``floor`` rad p-p,
        the position's LIMIT_CYCLE_FLOOR_POSITION m);
      - "settled" when its errors stay inside the bands from some time to the end, at least
        for the last SETTLE_DWELL s:
        settling_time is that time less quiet_from (0 when they are inside from quiet_from on),
        counted only for a run that left the bands at some time;
      - "in_band" when it never left the bands (no transient; settling_time None);
      - "not_settled" otherwise.
    Returns a dict of arrays (B,): verdict (str), settling_time (s, NaN when not settled),
    transient_end (s), cycle_channel ("position", "pitch", "position and pitch", or "" when no
    limit cycle) and per channel its cycle's mean peak-to-peak swing and period:
    position_m (m), position_period_s, pitch_rad (rad), pitch_period_s (s), NaN for a channel
    that does not cycle and for any run that is not a limit cycle.
    """
    x, x_ref, pitch = (np.atleast_2d(np.asarray(a, float)) for a in (x, x_ref, pitch))
    abs_pitch = np.abs(pitch)
    abs_error = np.abs(pitch - trim) if trim else abs_pitch
    return classify_magnitudes(t, pitch, abs_error, x_ref - x, np.any(abs_pitch > fall_limit, axis=1),
                               fall_limit, quiet_from, floor)


def classify_magnitudes(t, pitch, abs_pitch, e_pos, over, fall_limit, quiet_from, floor):
    """:func:`classify` given |pitch - trim| (``abs_pitch``), the position error x_ref - x (m;
    B x N) and whether |pitch| exceeded fall_limit (B,), which batch_metrics
    (twsbgen.simulate.metrics) has computed already."""
    t = np.asarray(t, float)
    B, N = pitch.shape
    quiet = np.broadcast_to(np.asarray(quiet_from, float), (B,)).copy()
    outside = (abs_pitch > SETTLE_PITCH) | (np.abs(e_pos) > SETTLE_POSITION)
    fell = over | ~np.all(np.isfinite(pitch), axis=1)
    # last sample outside the bands (-1 when never)
    last_out = np.where(outside.any(axis=1), N - 1 - np.argmax(outside[:, ::-1], axis=1), -1)
    settle_at = np.where(last_out < N - 1, t[np.clip(last_out + 1, 0, N - 1)], np.nan)
    # inside the bands for the last SETTLE_DWELL s at least: an oscillation that happens to
    # cross zero at the last sample has not settled
    settle_at = np.where(settle_at > t[-1] - SETTLE_DWELL, np.nan, settle_at)
    settle_at = np.where(last_out < 0, t[0], settle_at)
    settling = np.where(np.isnan(settle_at), np.nan, np.maximum(settle_at - quiet, 0.0))
    out = {}
    cycles = []
    for name, signal, least, unit in (("position", e_pos, LIMIT_CYCLE_FLOOR_POSITION, "m"),
                                      ("pitch", pitch, floor, "rad")):
        found, swing, period = oscillations(t, signal, quiet, least)
        found &= ~fell
        cycles.append(found)
        out[f"{name}_{unit}"] = np.where(found, swing, np.nan)
        out[f"{name}_period_s"] = np.where(found, period, np.nan)
    cycle = cycles[0] | cycles[1]
    channel = np.where(cycles[0] & cycles[1], "position and pitch",
                       np.where(cycles[0], "position", np.where(cycles[1], "pitch", "")))
    verdict = np.where(fell, "fell", np.where(cycle, "limit_cycle", np.where(
        last_out < 0, "in_band", np.where(np.isnan(settle_at), "not_settled", "settled"))))
    return {"verdict": verdict.astype(object),
            "settling_time": np.where(verdict == "settled", settling, np.nan),
            "transient_end": quiet, "cycle_channel": channel.astype(object), **out}


def first_sample(t, start):
    """The sample no run's tail starts before (start: B times, s): where :func:`oscillations`
    cuts the tails."""
    return min(int(np.searchsorted(t, np.min(start))), len(t) - 1)


def oscillations(t, signal, start, floor, first=None):
    """The sustained oscillations of B signals (B x N on the time grid t, s) after their times
    ``start`` (B,, s), whose mean swing is at least ``floor`` (one, or B of them): (found (B,)
    bool, mean swing (B,), in the signal's unit peak to peak, period (B,) s; NaN where none is
    found). ``first``: the sample the tails are cut from
    (default: the earliest start's); a run's figures depend on it and on nothing of the other
    runs, so a subset of runs cut at the whole set's sample gets the whole set's bits.

    Vectorised over the runs: the samples beyond the hysteresis (LIMIT_CYCLE_HYSTERESIS of the
    tail's swing) on either side of the tail's mean, in row-major order, form half-cycles (runs
    of one side); each half-cycle's extreme is a turning point (the first and the last of a run
    only when the signal moved by the hysteresis between it and the tail's edge). Swings join
    consecutive turning points, and the later half of them (all when there are fewer than four)
    is the oscillation the run ends in: found when there are at least LIMIT_CYCLE_TURNS turning
    points, the last less than a period before the end (still swinging), their mean swing is at
    least ``floor`` and log(swing) against time has a slope of at least -LIMIT_CYCLE_DECAY per s,
    allowing for the swings' scatter (two standard errors of the slope: a chaotic or
    noise-driven cycle's swings are uneven). The swing returned is that mean; the period twice
    the mean time between turning points.
    """
    B, N = signal.shape
    nothing = np.full(B, np.nan)
    first_col = first_sample(t, start) if first is None else first
    t, y = t[first_col:], signal[:, first_col:]
    tail = (t[None, :] >= start[:, None]) & np.isfinite(y)
    with np.errstate(invalid="ignore", divide="ignore"):
        swing = (np.max(np.where(tail, y, -np.inf), axis=1) - np.min(np.where(tail, y, np.inf), axis=1))
        mean = np.sum(np.where(tail, y, 0.0), axis=1) / tail.sum(axis=1)
        hysteresis = LIMIT_CYCLE_HYSTERESIS * swing
        deviation = y - mean[:, None]
        side = np.where(tail & (np.abs(deviation) > hysteresis[:, None]), np.sign(deviation), 0.0)
    beyond = np.flatnonzero(side)       # row-major: each run's samples in time order
    if beyond.size == 0:
        return np.zeros(B, bool), nothing, nothing.copy()
    rows, cols = np.divmod(beyond, side.shape[1])
    sides, values = side.ravel()[beyond], y.ravel()[beyond]
    opens = np.r_[True, (rows[1:] != rows[:-1]) | (sides[1:] != sides[:-1])]
    starts = np.flatnonzero(opens)
    half_row = rows[starts]
    extreme = np.where(sides[starts] > 0, np.maximum.reduceat(values, starts),
                       np.minimum.reduceat(values, starts))
    reached = values == np.repeat(extreme, np.diff(np.r_[starts, len(values)]))
    when = t[np.minimum.reduceat(np.where(reached, cols, len(t) - 1), starts)]    # of the extremes
    first = np.r_[True, half_row[1:] != half_row[:-1]]
    last = np.r_[half_row[1:] != half_row[:-1], True]
    edge_start = y[np.arange(B), np.argmax(tail, axis=1)][half_row]
    edge_end = y[:, -1][half_row]
    turn = ((~first | (np.abs(edge_start - extreme) >= hysteresis[half_row]))
            & (~last | (np.abs(edge_end - extreme) >= hysteresis[half_row])))
    row, value, when = half_row[turn], extreme[turn], when[turn]
    if row.size == 0:
        return np.zeros(B, bool), nothing, nothing.copy()
    turns = np.bincount(row, minlength=B)
    pair = row[1:] == row[:-1]
    swing_row = row[1:][pair]
    swings = np.abs(np.diff(value))[pair]
    middle = ((when[1:] + when[:-1]) / 2)[pair]      # the swing's time
    # the later half of each run's swings (all of them when it has fewer than four): the
    # oscillation the run ends in, not the recovery from the transient before it
    count = np.bincount(swing_row, minlength=B)[swing_row]
    order = np.arange(len(swing_row)) - np.searchsorted(swing_row, swing_row)
    later = order >= np.where(count >= 4, count // 2, 0)
    # per run: the count and sums that fit log(swing) by a line against time, and the swings' sum
    # (the kernel's log, not np.log: the same bits on every CPU, so the same verdicts)
    at, level, swing_row = middle[later], log(np.maximum(swings[later], 1e-300)), swing_row[later]
    n, sx, sy, sxx, syy, sxy, total = (np.bincount(swing_row, w, B) for w in (
        None, at, level, at * at, level * level, at * level, swings[later]))
    first_turn, last_turn = nothing.copy(), nothing.copy()
    opening, closing = np.r_[True, ~pair], np.r_[~pair, True]
    first_turn[row[opening]], last_turn[row[closing]] = when[opening], when[closing]
    with np.errstate(invalid="ignore", divide="ignore"):
        spread_t, spread_level = sxx - sx * sx / n, syy - sy * sy / n
        slope = (sxy - sx * sy / n) / spread_t
        # the slope's standard error: the swings' scatter about the line (0 for two swings)
        scatter = np.maximum(spread_level - slope * slope * spread_t, 0.0) / np.maximum(n - 2, 1)
        error = np.sqrt(scatter / spread_t)
        mean_swing = total / n
        period = 2 * (last_turn - first_turn) / (turns - 1)
        found = ((turns >= LIMIT_CYCLE_TURNS) & (mean_swing >= floor)
                 & (slope + 2 * error >= -LIMIT_CYCLE_DECAY) & (t[-1] - last_turn < period))
    return found, np.where(found, mean_swing, np.nan), np.where(found, period, np.nan)


def verdict_text(m, table=False, digits=2) -> str:
    """The words for a metrics dict's verdict, e.g. "limit cycle (pitch 0.024 rad p-p, period
    0.23 s)": the CLI's, or with ``table`` the shorter ones of comparison.md's verdict column;
    a limit cycle's figures to ``digits`` significant digits (0: words only, for a run whose
    figures do not reproduce)."""
    v = m["verdict"]
    if v == "fell":
        text = f"{'fell' if table else 'FELL'}"
        return f"{text} at {m['fall_time']:.2f} s" if digits else text
    if v == "limit_cycle":
        lc = m["limit_cycle"]
        if not digits:
            return f"limit cycle in {lc['channel']}"
        return "limit cycle (" + "; ".join(
            f"{name} {lc[f'{name}_{unit}']:.{digits}g} {unit} p-p, "
            f"period {lc[f'{name}_period_s']:.{digits}g} s"
            for name, unit in (("pitch", "rad"), ("position", "m"))
            if lc.get(f"{name}_{unit}") is not None) + ")"
    if v == "settled" and not digits:
        return "settled" if table else "balanced, settled"
    if v == "settled":
        if table:
            return f"settled {m['settling_time']:.2f} s after {m['transient_end']:.2f} s"
        return (f"balanced, settled {m['settling_time']:.2f} s after the transient "
                f"(ended at {m['transient_end']:.2f} s)")
    words = {"in_band": ("balanced, never left the bands", "never left the bands"),
             "not_settled": ("stayed up but did not settle", "up, not settled")}
    return words[v if v in words else "not_settled"][table]


def limit_cycle_floor(scenario: Scenario) -> float:
    """The smallest tail swing (rad p-p) called a limit cycle: LIMIT_CYCLE_FLOOR, or in the noise
    case (or with noise) six standard deviations of the pitch noise (the swing the noise alone
    can drive)."""
    if scenario.has_noise:
        return max(LIMIT_CYCLE_FLOOR, 6 * scenario.noise_pitch)
    return LIMIT_CYCLE_FLOOR

