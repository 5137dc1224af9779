"""The verdict on a run: settled, in band, limit cycle, not settled or fell.

The bands (SETTLE_*), the limit-cycle test (LIMIT_CYCLE_*: a tail that swings, crosses its mean
and does not decay) and when a run's transient ends (:func:`transient_end`, QUIET_FRACTION);
:func:`classify` gives the verdicts of many runs at once, :func:`verdict_text` its words and
:func:`limit_cycle_floor` the smallest swing called a cycle in a scenario. The analysis's
region-of-attraction map classifies its runs with the same function.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from .scenario import Scenario

__all__ = ["SETTLE_PITCH", "SETTLE_POSITION", "SETTLE_DWELL", "LIMIT_CYCLE_TAIL",
           "LIMIT_CYCLE_FLOOR", "LIMIT_CYCLE_HOLD", "LIMIT_CYCLE_WINDOW", "LIMIT_CYCLE_DECAY",
           "QUIET_FRACTION", "VERDICTS", "transient_end", "classify", "classify_magnitudes",
           "verdict_text", "limit_cycle_floor"]

SETTLE_PITCH = 0.02      # rad: settled when |pitch| stays below this ...
SETTLE_POSITION = 0.02   # m: ... and |x_ref - x| below this, to the end of the run
SETTLE_DWELL = 0.5       # s: ... and at least for this long before the end
# A limit cycle: the last LIMIT_CYCLE_TAIL s of pitch swing by at least LIMIT_CYCLE_FLOOR rad
# peak to peak, cross their mean at least 4 times and do not decay: the peak-to-peak swings of
# the LIMIT_CYCLE_WINDOW-s windows after the transient, fitted by a line in log, shrink by less
# than LIMIT_CYCLE_DECAY per second (a 9 %/s decay is a slow recovery, not a cycle; a cycle
# whose swing wanders by 10 % from window to window is still one). With fewer than three such
# windows: the second half of the tail swings at least LIMIT_CYCLE_HOLD times the first.
LIMIT_CYCLE_TAIL = 2.0
LIMIT_CYCLE_FLOOR = 1e-3
LIMIT_CYCLE_HOLD = 0.8
LIMIT_CYCLE_WINDOW = 1.0
LIMIT_CYCLE_DECAY = 0.03
# A reference or disturbance has ended once it stays below this fraction of its peak.
QUIET_FRACTION = 0.01
VERDICTS = ("settled", "in_band", "limit_cycle", "not_settled", "fell")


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


def classify(t, x, x_ref, pitch, fall_limit, quiet_from=0.0, floor=LIMIT_CYCLE_FLOOR):
    """The verdict on runs: settled, in band, limit cycle, not settled or fell. Vectorised:
    x, x_ref, pitch are N samples or B x N (B runs on the time grid t); quiet_from is a time (s)
    or B of them, the end of the reference's motion and of the disturbance (transient_end).

    Bands: |pitch| <= SETTLE_PITCH and |x_ref - x| <= SETTLE_POSITION. Tail: the last
    LIMIT_CYCLE_TAIL s, but not before quiet_from. A run
      - "fell" when |pitch| exceeded fall_limit;
      - is a "limit_cycle" when its tail's pitch swings by >= floor rad peak to peak, crosses its
        mean at least 4 times and does not decay (its swing shrinks by less than
        LIMIT_CYCLE_DECAY per second after the transient, :func:`_sustained`): amplitude_rad is
        the tail's peak-to-peak pitch,
        frequency_hz the mean crossings / 2 per second;
      - "settled" when its errors stay inside the bands from some time to the end, at least
        for the last SETTLE_DWELL s:
        settling_time is that time less quiet_from (0 when they are inside from quiet_from on),
        counted only for a run that left the bands at some time;
      - "in_band" when it never left the bands (no transient; settling_time None);
      - "not_settled" otherwise.
    Returns a dict of arrays (B,): verdict (str), settling_time (s, NaN when not settled),
    transient_end (s), amplitude_rad, frequency_hz (NaN unless a limit cycle).
    """
    x, x_ref, pitch = (np.atleast_2d(np.asarray(a, float)) for a in (x, x_ref, pitch))
    abs_pitch = np.abs(pitch)
    return classify_magnitudes(t, pitch, abs_pitch, np.abs(x_ref - x), np.any(abs_pitch > fall_limit, axis=1),
                     fall_limit, quiet_from, floor)


def classify_magnitudes(t, pitch, abs_pitch, abs_pos, over, fall_limit, quiet_from, floor):
    """:func:`classify` given |pitch|, |x_ref - x| (B x N) and whether |pitch| exceeded
    fall_limit (B,), which batch_metrics (twsbgen.simulate.metrics) has computed already."""
    t = np.asarray(t, float)
    B, N = pitch.shape
    quiet = np.broadcast_to(np.asarray(quiet_from, float), (B,)).copy()
    outside = (abs_pitch > SETTLE_PITCH) | (abs_pos > SETTLE_POSITION)
    finite = np.all(np.isfinite(pitch), axis=1)
    fell = over | ~finite
    # last sample outside the bands (-1 when never)
    last_out = np.where(outside.any(axis=1), N - 1 - np.argmax(outside[:, ::-1], axis=1), -1)
    settle_at = np.where(last_out < N - 1, t[np.clip(last_out + 1, 0, N - 1)], np.nan)
    settle_at = np.where(last_out < 0, t[0], settle_at)
    # inside the bands for the last SETTLE_DWELL s at least: an oscillation that happens to
    # cross zero at the last sample has not settled
    settle_at = np.where(settle_at > t[-1] - SETTLE_DWELL, np.nan, settle_at)
    settle_at = np.where(last_out < 0, t[0], settle_at)
    settling = np.where(np.isnan(settle_at), np.nan, np.maximum(settle_at - quiet, 0.0))
    # the tail: the last LIMIT_CYCLE_TAIL seconds, after the transient
    start = np.maximum(quiet, t[-1] - LIMIT_CYCLE_TAIL)
    in_tail = t[None, :] >= start[:, None]
    half = t[None, :] >= ((start + t[-1]) / 2)[:, None]
    big = np.where(in_tail, pitch, np.nan)
    # the tail's mean as np.nanmean computes it: the sum over the full rows with zeros outside
    # the tail (and for NaN samples), divided by the count, the same sums and so the same bits
    counted = in_tail if finite.all() else in_tail & ~np.isnan(pitch)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = (np.sum(np.where(counted, pitch, 0.0), axis=1, keepdims=True)
                / np.sum(counted, axis=1, keepdims=True)) if N else 0.0
    # the rest looks at the columns from the earliest tail on only (before it every entry is
    # NaN or zero and counts for nothing)
    tail0 = min(int(np.searchsorted(t, start.min())), N - 1)
    big, pitch_tail, in_tail, half = big[:, tail0:], pitch[:, tail0:], in_tail[:, tail0:], half[:, tail0:]
    swing = np.nanmax(big, axis=1) - np.nanmin(big, axis=1)
    first = np.where(in_tail & ~half, pitch_tail, np.nan)
    second = np.where(half, pitch_tail, np.nan)
    with np.errstate(invalid="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)     # an empty half of a short tail
        swing1 = np.nanmax(first, axis=1) - np.nanmin(first, axis=1)
        swing2 = np.nanmax(second, axis=1) - np.nanmin(second, axis=1)
        # mean crossings with hysteresis: the sign of the deviation beyond 10 % of the swing
        dev = big - mean
        level = np.where(np.abs(dev) > 0.1 * swing[:, None] / 2, np.sign(dev), 0.0)
    # the crossings of a run: sign changes between its consecutive non-zero levels (all runs'
    # non-zero levels in one row-major sequence; a change counts where both are the same run's)
    rows, cols = np.nonzero(np.isfinite(level) & (level != 0))
    s = level[rows, cols]
    change = (rows[1:] == rows[:-1]) & (s[1:] != s[:-1])
    crossings = np.bincount(rows[1:][change], minlength=B).astype(float)
    span = t[-1] - start
    cycle = (~fell & (swing >= floor) & (crossings >= 4) & _sustained(t, pitch, quiet, swing1, swing2)
             & (span > 0))
    verdict = np.where(fell, "fell", np.where(cycle, "limit_cycle", np.where(
        last_out < 0, "in_band", np.where(np.isnan(settle_at), "not_settled", "settled"))))
    settled = verdict == "settled"
    return {"verdict": verdict.astype(object),
            "settling_time": np.where(settled, settling, np.nan),
            "transient_end": quiet,
            "amplitude_rad": np.where(cycle, swing, np.nan),
            "frequency_hz": np.where(cycle, crossings / 2 / np.where(span > 0, span, 1.0), np.nan)}


def _sustained(t, pitch, quiet, swing1, swing2):
    """Per run (B,): its oscillation after the transient does not decay (see LIMIT_CYCLE_DECAY):
    the slope of log(peak-to-peak swing) over the whole LIMIT_CYCLE_WINDOW-s windows between
    quiet and the end (aligned to the end), where there are three or more; else the tail's
    halves (swing2 >= LIMIT_CYCLE_HOLD swing1)."""
    B, N = pitch.shape
    dt = (t[-1] - t[0]) / (N - 1) if N > 1 else 1.0
    per = max(1, int(round(LIMIT_CYCLE_WINDOW / dt)))
    count = N // per
    halves = swing2 >= LIMIT_CYCLE_HOLD * swing1
    if count < 3:
        return halves
    windows = pitch[:, N - count * per:].reshape(B, count, per)
    starts = t[N - count * per:].reshape(count, per)[:, 0]
    centres = starts + (per - 1) * dt / 2
    with np.errstate(invalid="ignore", divide="ignore"):
        level = np.log(np.maximum(np.ptp(windows, axis=2), 1e-300))
    valid = (starts[None, :] >= quiet[:, None] - 1e-9) & np.isfinite(level)
    n = valid.sum(axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        mx = np.where(valid, centres, 0.0).sum(axis=1) / np.maximum(n, 1)
        my = np.where(valid, level, 0.0).sum(axis=1) / np.maximum(n, 1)
        dx = np.where(valid, centres[None, :] - mx[:, None], 0.0)
        dy = np.where(valid, level - my[:, None], 0.0)
        slope = (dx * dy).sum(axis=1) / np.maximum((dx * dx).sum(axis=1), 1e-300)
    return np.where(n >= 3, slope >= -LIMIT_CYCLE_DECAY, halves)


def verdict_text(m, table=False) -> str:
    """The words for a metrics dict's verdict, e.g. "limit cycle 0.024 rad p-p at 4.3 Hz": the
    CLI's, or with ``table`` the shorter ones of comparison.md's verdict column."""
    v = m["verdict"]
    if v == "fell":
        return f"{'fell' if table else 'FELL'} at {m['fall_time']:.2f} s"
    if v == "limit_cycle":
        lc = m["limit_cycle"]
        return f"limit cycle {lc['amplitude_rad']:.2g} rad p-p at {lc['frequency_hz']:.2g} Hz"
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

