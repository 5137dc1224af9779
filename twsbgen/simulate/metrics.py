"""The figures of a run: Table 2's errors, the control effort, the fall, and the GA objective.

:func:`metrics` gives one run's figures and verdict (twsbgen.simulate.verdicts),
:func:`batch_metrics` the same of many runs at once, :func:`metrics_and_squares` those with the
squared errors' row sums the objective adds up; :func:`objective` and :func:`objectives` are the
paper's GA objective, :func:`flatten_metrics` a list of metric dicts as arrays.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from .verdicts import (LIMIT_CYCLE_FLOOR, LIMIT_CYCLE_FLOOR_POSITION, classify_magnitudes,
                       first_sample, oscillations)

# The keys of a limit cycle (metrics' "limit_cycle"): each channel's mean peak-to-peak swing
# (m, rad) and period (s), None for a channel that does not cycle.
CYCLE_KEYS = ("position_m", "position_period_s", "pitch_rad", "pitch_period_s")
# A run's figures are printed to the significant digits they keep when its initial pitch is
# moved by PERTURBATION rad (a chaotic run keeps few), at most SHOWN_DIGITS; REPRODUCED are
# the figures compared (Table 2's errors, max |pitch|, control effort).
PERTURBATION = 1e-9
SHOWN_DIGITS = 4
REPRODUCED = tuple((q, f) for f in ("mse", "rmse", "mae") for q in ("position", "angle")) + (
    ("max_abs_pitch", None), ("control_effort", None))
# How a figure none of whose digits survives is printed.
NOT_REPRODUCED = "n.r."

if TYPE_CHECKING:
    from ..result import Result

__all__ = ["CYCLE_KEYS", "PERTURBATION", "SHOWN_DIGITS", "REPRODUCED", "NOT_REPRODUCED",
           "agreeing_digits", "reproducible_digits", "figure_digits", "printed_figures",
           "metrics", "batch_metrics", "metrics_and_squares", "ranking_metrics", "objective", "objectives", "upright_samples",
           "flatten_metrics"]


def metrics(t, x, x_ref, pitch, torque_left, torque_right, period, fall_limit, quiet_from=None,
            floor=LIMIT_CYCLE_FLOOR, ground=math.inf, trim=0.0):
    """The Table 2 figures and the run's verdict, for one run.

    Position error x_ref - x (m); angle error trim - pitch (rad): the balancing target is the
    robot's trim (``trim``, its pitch at rest: model.Trim; 0, upright, for most robots).
    max_abs_pitch and the fall are of the pitch itself.
    mse, rmse, mae over the samples; control_effort: sum of (torque_left^2 + torque_right^2) *
    period; fallen, fall_time: whether and when |pitch| first exceeded fall_limit (or reached
    ``ground``, the pitch where the body touches the floor: RobotSpec.ground_pitch). The errors,
    max_abs_pitch and control_effort of a run that fell cover its upright part, the samples
    before fall_time (what the body does after the fall is no balancing); verdict,
    settling_time, transient_end: see :func:`classify` (quiet_from: the time the
    reference's motion and the disturbance have ended, 0 when not given); limit_cycle: None, or
    {"channel": "position", "pitch" or "position and pitch", and CYCLE_KEYS: position_m (m p-p),
    position_period_s, pitch_rad (rad p-p), pitch_period_s (s), None for a channel that does
    not cycle}. The same numbers as
    :func:`batch_metrics` (which computes them) for a batch of one.
    """
    m = batch_metrics(t, *(np.asarray(a, float)[None, :] for a in (x, x_ref, pitch, torque_left,
                                                                   torque_right)),
                      period, fall_limit, t[0] if quiet_from is None else quiet_from, floor, ground,
                      trim)

    def number(key):
        v = float(m[key][0])
        return None if math.isnan(v) else v
    cycle = m["verdict"][0] == "limit_cycle"
    return {
        "position": {k: float(m[f"position.{k}"][0]) for k in ("mse", "rmse", "mae")},
        "angle": {k: float(m[f"angle.{k}"][0]) for k in ("mse", "rmse", "mae")},
        "max_abs_pitch": float(m["max_abs_pitch"][0]),
        "verdict": str(m["verdict"][0]),
        "settling_time": number("settling_time"),
        "transient_end": float(m["transient_end"][0]),
        "limit_cycle": ({"channel": str(m["limit_cycle.channel"][0]),
                         **{k: number(f"limit_cycle.{k}") for k in CYCLE_KEYS}} if cycle else None),
        "control_effort": float(m["control_effort"][0]),
        "fallen": bool(m["fallen"][0]), "fall_time": number("fall_time"),
    }


def batch_metrics(t, x, x_ref, pitch, torque_left, torque_right, period, fall_limit, quiet_from,
                  floor=LIMIT_CYCLE_FLOOR, ground=math.inf, trim=0.0) -> dict:
    """:func:`metrics` of B runs at once: x, pitch, torque_left, torque_right are B x N (x_ref
    B x N or N), quiet_from a time or B of them. Returns arrays (B,) under the keys of
    :func:`flatten_metrics` ('position.mse', ..., 'verdict' as strings, 'limit_cycle.*',
    'limit_cycle.channel' a string, "" without one; 'settling_time', 'fall_time' and the
    cycle's figures NaN where metrics gives None; 'fallen' as 0.0 / 1.0)."""
    out, _ = metrics_and_squares(t, x, x_ref, pitch, torque_left, torque_right, period,
                                 fall_limit, quiet_from, floor, ground, trim)
    return out


def metrics_and_squares(t, x, x_ref, pitch, torque_left, torque_right, period, fall_limit,
                        quiet_from, floor, ground=math.inf, trim=0.0):
    """:func:`batch_metrics` and the row sums of the squared errors (position, angle), which
    the squared objective adds up: each pass over the B x N samples is made once (|pitch|,
    |x_ref - x| and the squares serve several figures; -pitch is not formed: its squares and
    magnitudes are pitch's; a robot with a trim forms pitch - trim), the same operations on
    the same values as before, so the same bits. A run that fell counts its upright part only (:func:`metrics`); the objective's sums
    of such a run are not used (fitness.penalised_objective prices a fall by its time)."""
    x, pitch, tl, tr = (np.atleast_2d(np.asarray(a, float)) for a in (x, pitch, torque_left, torque_right))
    x_ref = np.broadcast_to(np.asarray(x_ref, float), x.shape)
    e_pos = x_ref - x
    abs_pos, abs_pitch = np.abs(e_pos), np.abs(pitch)
    over = (abs_pitch > fall_limit) | (abs_pitch >= ground)
    fallen = over.any(axis=1)
    e_angle = pitch - trim if trim else pitch
    abs_angle = np.abs(e_angle) if trim else abs_pitch
    c = classify_magnitudes(t, pitch, abs_angle, e_pos, fallen, fall_limit, quiet_from, floor)
    count = pitch.shape[1]
    effort = tl ** 2 + tr ** 2
    if fallen.any():    # the samples from the fall on count as zeros, out of the upright count
        upright = ~np.logical_or.accumulate(over, axis=1)
        count = np.maximum(upright.sum(axis=1), 1)
        e_pos, e_angle, abs_pos, abs_pitch, effort = (np.where(upright, a, 0.0) for a in (
            e_pos, e_angle, abs_pos, abs_pitch, effort))
        abs_angle = np.where(upright, abs_angle, 0.0) if trim else abs_pitch
    out, squares = {}, []
    for name, e, magnitude in (("position", e_pos, abs_pos), ("angle", e_angle, abs_angle)):
        square = np.sum(e ** 2, axis=1)     # np.mean's own sum, then its division
        squares.append(square)
        out[f"{name}.mse"] = mse = square / count
        out[f"{name}.rmse"] = np.sqrt(mse)
        out[f"{name}.mae"] = np.sum(magnitude, axis=1) / count
    out["max_abs_pitch"] = np.max(abs_pitch, axis=1)
    out["verdict"] = c["verdict"]
    out["settling_time"] = c["settling_time"]
    out["transient_end"] = c["transient_end"]
    out["limit_cycle.channel"] = c["cycle_channel"]
    for key in CYCLE_KEYS:
        out[f"limit_cycle.{key}"] = c[key]
    out["control_effort"] = np.sum(effort, axis=1) * period
    out["fallen"] = fallen.astype(float)
    out["fall_time"] = np.where(fallen, np.asarray(t, float)[np.argmax(over, axis=1)], np.nan)
    return out, squares



def ranking_metrics(t, x, x_ref, pitch, fall_limit, quiet_from, floor, ground=math.inf, trim=0.0,
                    cycles=True):
    """What tune ranks B runs by, with :func:`metrics_and_squares`' bits and none of its other
    figures: 'objective' (the squared objective: the row sums of the squared position and angle
    errors, of the upright part of a run that fell), 'fallen' (0.0 / 1.0), 'fall_time' (s, NaN
    without a fall), 'fell' (the verdict "fell": a fall or a pitch that is not finite) and
    'limit_cycle' (the verdict "limit_cycle"). The limit-cycle test runs on the runs that did not
    fall: the verdict is the same.
    ``cycles``: the runs whose limit-cycle verdict is read, (B,) bool, True for all; the others'
    'limit_cycle' is False (False: none, for an objective that reads none, tune --robust's; tune
    reads a set's verdicts only where its margins pass). A run's verdict is its own: the same
    bits whichever others are tested."""
    x, pitch = (np.atleast_2d(np.asarray(a, float)) for a in (x, pitch))
    x_ref = np.broadcast_to(np.asarray(x_ref, float), x.shape)
    B = len(x)
    quiet = np.broadcast_to(np.asarray(quiet_from, float), (B,)).copy()
    e_pos = x_ref - x
    abs_pitch = np.abs(pitch)
    over = (abs_pitch > fall_limit) | (abs_pitch >= ground)
    fallen = over.any(axis=1)
    fell = fallen | ~np.all(np.isfinite(pitch), axis=1)
    cycle = np.zeros(B, bool)
    rows = np.flatnonzero(~fell & np.broadcast_to(np.asarray(cycles, bool), (B,)))
    if rows.size:       # both channels in one call: each row's test is its own
        R = rows.size
        found = oscillations(t, np.vstack([e_pos[rows], pitch[rows]]), np.tile(quiet[rows], 2),
                             np.repeat([LIMIT_CYCLE_FLOOR_POSITION, floor], R),
                             first_sample(t, quiet))[0]
        cycle[rows] = found[:R] | found[R:]
    e_angle = pitch - trim if trim else pitch
    if fallen.any():
        upright = ~np.logical_or.accumulate(over, axis=1)
        e_pos, e_angle = (np.where(upright, a, 0.0) for a in (e_pos, e_angle))
    return {"objective": np.sum(e_pos ** 2, axis=1) + np.sum(e_angle ** 2, axis=1),
            "fallen": fallen.astype(float),
            "fall_time": np.where(fallen, np.asarray(t, float)[np.argmax(over, axis=1)], np.nan),
            "fell": fell, "limit_cycle": cycle}


def agreeing_digits(a, b, most=SHOWN_DIGITS) -> int:
    """The largest d (0 to ``most``) with which numbers a and b print alike (``%.{d}g``): the
    significant digits on which they agree (0: not even the first)."""
    return next((d for d in range(most, 0, -1) if f"{a:.{d}g}" == f"{b:.{d}g}"), 0)


def reproducible_digits(m, again, most=SHOWN_DIGITS) -> dict:
    """{figure: significant digits}: for each REPRODUCED figure of metrics ``m`` ("position.mse",
    ..., "max_abs_pitch", "control_effort"), the digits on which it agrees with that of
    ``again``, the same scenario with the initial pitch moved by PERTURBATION rad
    (:func:`agreeing_digits`)."""
    return {key if sub is None else f"{key}.{sub}":
            agreeing_digits(*(x[key] if sub is None else x[key][sub] for x in (m, again)), most)
            for key, sub in REPRODUCED}


def figure_digits(m) -> dict:
    """{figure: significant digits it is printed to} ("position.mse", ..., "max_abs_pitch",
    "control_effort"): metrics' reproducible_digits (ClosedLoop.simulate_reproducible),
    SHOWN_DIGITS for each when not measured."""
    measured = m.get("reproducible_digits") or {}
    keys = [key if sub is None else f"{key}.{sub}" for key, sub in REPRODUCED]
    return {key: measured.get(key, SHOWN_DIGITS) for key in keys}


def printed_figures(m) -> dict:
    """A run's figures as every table prints them, each to its :func:`figure_digits`
    (NOT_REPRODUCED when none survives), under the same keys, and "digits": the run's
    reproducible digits, the fewest of its figures' ("-" when not measured)."""
    digits = figure_digits(m)
    out = {}
    for key, d in digits.items():
        name, _, sub = key.partition(".")
        value = m[name][sub] if sub else m[name]
        out[key] = f"{value:.{d}g}" if d else NOT_REPRODUCED
    out["digits"] = str(min(digits.values())) if m.get("reproducible_digits") else "-"
    return out


def objective(result: Result, kind: str = "squared", trim: float = 0.0):
    """The GA objective of the paper: sum over samples of E1(i) + E2(i).

    E1, E2 are the position (m) and angle (rad, from the robot's trim ``trim``) errors,
    squared ("squared") or absolute ("absolute"); over the samples before the fall in a run
    that fell, as its metrics.
    """
    m = result.metrics
    upright = upright_samples(result.t, [m["fall_time"]]) if m.get("fallen") else None
    return float(objectives(result.x_ref, result.x[None, :], result.pitch[None, :], kind,
                            upright, trim)[0])


def upright_samples(t, fall_time):
    """B x N: True where sample t comes before run b's fall_time (B of them, NaN: no fall)."""
    fall_time = np.asarray(fall_time, float)[:, None]
    return np.isnan(fall_time) | (np.asarray(t, float)[None, :] < fall_time)


def objectives(x_ref, x, pitch, kind: str = "squared", upright=None, trim=0.0) -> np.ndarray:
    """:func:`objective` of B runs at once: x, pitch B x N, x_ref N or B x N; upright (B x N,
    :func:`upright_samples`): the samples that count, the errors of the others as zeros (as
    :func:`metrics_and_squares` counts them, so the same bits); returns (B,)."""
    e1 = np.broadcast_to(x_ref, np.shape(x)) - x
    e2 = pitch - trim if trim else pitch
    if upright is not None:
        e1, e2 = np.where(upright, e1, 0.0), np.where(upright, e2, 0.0)
    if kind == "absolute":
        return np.sum(np.abs(e1), axis=1) + np.sum(np.abs(e2), axis=1)
    return np.sum(e1 ** 2, axis=1) + np.sum(e2 ** 2, axis=1)


def flatten_metrics(rows):
    """A list of metric dicts -> dict of arrays; None becomes NaN (a None sub-dict, e.g. no
    limit_cycle, gives NaN sub-keys); the verdicts stay strings."""
    out = {}
    for key, value in rows[0].items():
        if key == "limit_cycle":
            out[f"{key}.channel"] = np.array([r[key]["channel"] if r[key] else "" for r in rows],
                                             dtype=object)
            for sub in CYCLE_KEYS:
                out[f"{key}.{sub}"] = np.array([np.nan if r[key] is None or r[key][sub] is None
                                                else r[key][sub] for r in rows], dtype=float)
        elif isinstance(value, dict):
            for sub in value:
                out[f"{key}.{sub}"] = np.array([r[key][sub] for r in rows], dtype=float)
        elif isinstance(value, str):
            out[key] = np.array([r[key] for r in rows], dtype=object)
        else:
            out[key] = np.array([np.nan if r[key] is None else r[key] for r in rows], dtype=float)
    return out
