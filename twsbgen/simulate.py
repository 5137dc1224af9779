"""Closed-loop simulation of a control law on the derived plant, the paper's scenarios and metrics.

One control period is one CasADi function: measure (with noise), run the law, apply the guards
(fall cut-off, torque clamp), then integrate the plant with fixed-step RK4 substeps while the
command is held. ``mapaccum`` chains the periods into a whole run; a batch of runs (a GA
generation, a robustness chunk) is one call of the vectorised batch kernel printed from the same
period function (twsbgen.batch_kernel, W runs per SIMD instruction, on threads), or of CasADi's
``map`` when there is no C compiler.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING

import casadi as ca
import numpy as np

from . import cache
from .errors import TwsbError
from .limits import require_memory
from .spec import ControllerSpec, RobotSpec, for_robot, with_expressions
from .result import Result
from .trajectory import jerk_limited_reference, step_reference

if TYPE_CHECKING:       # SymPy-built; imported where a loop is built, not where one is loaded
    from .controllers import ControlLaw
    from .model import Model
    from .numeric import NumericModel

__all__ = ["CASES", "PULSES", "SHAPES", "PRINTED_AMPLITUDE", "SETTLE_PITCH", "SETTLE_POSITION",
           "LIMIT_CYCLE_FLOOR", "LIMIT_CYCLE_TAIL", "VERDICTS", "Scenario", "Result", "metrics",
           "classify", "transient_end", "verdict_text", "limit_cycle_floor", "ClosedLoop", "objective",
           "flatten_metrics"]

CASES = ("1", "2", "noise")
SETTLE_PITCH = 0.02      # rad: settled when |pitch| stays below this ...
SETTLE_POSITION = 0.02   # m: ... and |x_ref - x| below this, to the end of the run
SETTLE_DWELL = 0.5       # s: ... and at least for this long before the end
# Case 2's amplitude as printed in Sec. 4.1 (ERRATA 6 form): 23 pi / 180 = 0.4014.
PRINTED_AMPLITUDE = 23 * math.pi / 180
# The named readings of case 2's pulse (Scenario.pulse). "printed" is the paper's number on the
# robot's pitch disturbance input (N m on paper_sim; N on a robot whose input is a force, such as
# examples/paper_sim_push.toml, whose generalized forces come from virtual work).
PULSES = {
    "printed": "23 pi/180 = 0.4014 on the pitch disturbance input, as printed (ERRATA 6 form)",
    "gravity_23deg": "reading: the gravity torque on the pitch at a 23 deg lean, |G_pitch(23 deg)|",
}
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
SHAPES = ("gaussian", "step")
VERDICTS = ("settled", "in_band", "limit_cycle", "not_settled", "fell")


@dataclass(frozen=True)
class Scenario:
    """A simulation scenario. Times in s, angles in rad, distances in m.

    case "1": no external force; "2": the pulse of ERRATA 6 on the robot's pitch disturbance input,
    xi3(t) = A exp(-(t - pulse_centre)^2 / pulse_width^3). ``pulse`` names the reading of A
    (:data:`PULSES`): "printed" (default) is 23 pi / 180 = 0.4014 as the paper prints it (N m on
    paper_sim); "gravity_23deg" is a reading, the gravity torque on the pitch at ``pulse_angle``.
    A number in ``pulse_amplitude`` replaces A (the input's unit);
    "noise": case 1 with seeded Gaussian noise on the measured pitch and wheel angles;
    with_noise: the same noise (noise_pitch, noise_wheel, seed) on top of case 1 or 2, so a
    scenario can push the robot and blur its sensors at once (:attr:`has_noise`).
    reference: "profile" (the jerk-limited move of Sec. 4.2 over ``distance``), "step" or "none".
    disturbance_shape (case 2): "gaussian" (the pulse above) or "step" (A from pulse_centre on);
    disturbance_channel: the name of the robot disturbance it acts on (None: the one on the
    pitch). A scenario file (twsbgen.scenarios, docs/scenarios.md) sets any of these.
    """
    case: str = "1"
    duration: float = 10.0
    initial_tilt: float = 0.0
    reference: str = "profile"
    distance: float = 0.5
    start: float = 0.0
    v_max: float = 0.5
    a_max: float = 0.1
    j_max: float = 0.4
    pulse: str = "printed"
    pulse_amplitude: float | None = None
    pulse_angle: float = 23 * math.pi / 180
    pulse_centre: float = 3.0
    pulse_width: float = 0.5
    noise_pitch: float = 0.002
    noise_wheel: float = 0.002
    seed: int = 0
    disturbance_shape: str = "gaussian"
    disturbance_channel: str | None = None
    with_noise: bool = False

    @property
    def has_noise(self) -> bool:
        """Whether the measured angles get the seeded Gaussian noise (case "noise" or with_noise)."""
        return self.case == "noise" or self.with_noise

    def validate(self):
        if self.case not in CASES:
            raise TwsbError(f"unknown case '{self.case}' (choose {', '.join(CASES)})")
        if self.reference not in ("profile", "step", "none"):
            raise TwsbError(f"unknown reference '{self.reference}' (profile, step, none)")
        if self.disturbance_shape not in SHAPES:
            raise TwsbError(f"unknown disturbance shape '{self.disturbance_shape}' "
                            f"(choose {', '.join(SHAPES)})")
        if self.pulse not in PULSES:
            raise TwsbError(f"unknown pulse '{self.pulse}' (choose {', '.join(PULSES)})")
        if not isinstance(self.with_noise, bool):
            raise TwsbError(f"scenario with_noise must be true or false, got {self.with_noise!r}")
        if self.pulse_amplitude is not None and not math.isfinite(self.pulse_amplitude):
            raise TwsbError("scenario pulse_amplitude is not finite")
        for name in ("duration", "initial_tilt", "distance", "pulse_angle", "noise_pitch",
                     "noise_wheel", "pulse_width"):
            if not math.isfinite(getattr(self, name)):
                raise TwsbError(f"scenario {name} is not finite")
        if self.duration <= 0:
            raise TwsbError("scenario duration must be positive")
        if min(self.noise_pitch, self.noise_wheel) < 0 or self.pulse_width <= 0:
            raise TwsbError("noise levels must be >= 0 and the pulse width > 0")
        return self


def metrics(t, x, x_ref, pitch, torque_left, torque_right, period, fall_limit, quiet_from=None,
            floor=LIMIT_CYCLE_FLOOR):
    """The Table 2 figures and the run's verdict, for one run.

    Position error x_ref - x (m); angle error 0 - pitch (rad): the balancing target is upright.
    mse, rmse, mae over the samples; control_effort: sum of (torque_left^2 + torque_right^2) *
    period; fallen, fall_time: whether and when |pitch| first exceeded fall_limit; verdict,
    settling_time, transient_end, limit_cycle: see :func:`classify` (quiet_from: the time the
    reference's motion and the disturbance have ended, 0 when not given). The same numbers as
    :func:`batch_metrics` (which computes them) for a batch of one.
    """
    m = batch_metrics(t, *(np.asarray(a, float)[None, :] for a in (x, x_ref, pitch, torque_left,
                                                                   torque_right)),
                      period, fall_limit, t[0] if quiet_from is None else quiet_from, floor)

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
        "limit_cycle": ({"amplitude_rad": float(m["limit_cycle.amplitude_rad"][0]),
                         "frequency_hz": float(m["limit_cycle.frequency_hz"][0])} if cycle else None),
        "control_effort": float(m["control_effort"][0]),
        "fallen": bool(m["fallen"][0]), "fall_time": number("fall_time"),
    }


def batch_metrics(t, x, x_ref, pitch, torque_left, torque_right, period, fall_limit, quiet_from,
                  floor=LIMIT_CYCLE_FLOOR) -> dict:
    """:func:`metrics` of B runs at once: x, pitch, torque_left, torque_right are B x N (x_ref
    B x N or N), quiet_from a time or B of them. Returns arrays (B,) under the keys of
    :func:`flatten_metrics` ('position.mse', ..., 'verdict' as strings, 'limit_cycle.*',
    'settling_time' and 'fall_time' NaN where metrics gives None; 'fallen' as 0.0 / 1.0)."""
    out, _ = _batch_metrics(t, x, x_ref, pitch, torque_left, torque_right, period, fall_limit,
                            quiet_from, floor)
    return out


def _batch_metrics(t, x, x_ref, pitch, torque_left, torque_right, period, fall_limit, quiet_from,
                   floor):
    """:func:`batch_metrics` and the row sums of the squared errors (position, angle), which
    the squared objective adds up: each pass over the B x N samples is made once (|pitch|,
    |x_ref - x| and the squares serve several figures; -pitch is not formed: its squares and
    magnitudes are pitch's), the same operations on the same values as before, so the same
    bits."""
    x, pitch, tl, tr = (np.atleast_2d(np.asarray(a, float)) for a in (x, pitch, torque_left, torque_right))
    x_ref = np.broadcast_to(np.asarray(x_ref, float), x.shape)
    e_pos = x_ref - x
    abs_pos, abs_pitch = np.abs(e_pos), np.abs(pitch)
    out, squares = {}, []
    for name, e, magnitude in (("position", e_pos, abs_pos), ("angle", pitch, abs_pitch)):
        square = np.sum(e ** 2, axis=1)     # np.mean's own sum, then its division
        squares.append(square)
        out[f"{name}.mse"] = mse = square / e.shape[1]
        out[f"{name}.rmse"] = np.sqrt(mse)
        out[f"{name}.mae"] = np.mean(magnitude, axis=1)
    over = abs_pitch > fall_limit
    fallen = over.any(axis=1)
    c = _classify(t, pitch, abs_pitch, abs_pos, fallen, fall_limit, quiet_from, floor)
    out["max_abs_pitch"] = np.max(abs_pitch, axis=1)
    out["verdict"] = c["verdict"]
    out["settling_time"] = c["settling_time"]
    out["transient_end"] = c["transient_end"]
    out["limit_cycle.amplitude_rad"] = c["amplitude_rad"]
    out["limit_cycle.frequency_hz"] = c["frequency_hz"]
    out["control_effort"] = np.sum(tl ** 2 + tr ** 2, axis=1) * period
    out["fallen"] = fallen.astype(float)
    out["fall_time"] = np.where(fallen, np.asarray(t, float)[np.argmax(over, axis=1)], np.nan)
    return out, squares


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
    return _classify(t, pitch, abs_pitch, np.abs(x_ref - x), np.any(abs_pitch > fall_limit, axis=1),
                     fall_limit, quiet_from, floor)


def _classify(t, pitch, abs_pitch, abs_pos, over, fall_limit, quiet_from, floor):
    """:func:`classify` given |pitch|, |x_ref - x| (B x N) and whether |pitch| exceeded
    fall_limit (B,), which batch_metrics has computed already."""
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


class ClosedLoop:
    """A control law closed around the plant, compiled once and run on many scenarios.

    Parameters
    ----------
    model : Model
    controller : ControllerSpec
        law, gains, limits, control period and integration step.
    compile : bool
        JIT-compile the per-period function with the system C compiler (worth it for batches).
    measurement_delay, actuation_delay : int
        Whole control periods between sampling and the law, and between the law and the motors.
    """

    def __init__(self, model: Model, controller: ControllerSpec, compile: bool = False,
                 measurement_delay: int = 0, actuation_delay: int = 0):
        from .controllers import build_law
        from .numeric import NumericModel
        self.model = model
        self.law = build_law(model, controller)
        self.numeric = NumericModel(model)
        self._setup(model.spec, controller, compile, measurement_delay, actuation_delay)
        self._bind([s.name for s in self.law.parameter_symbols], self.law.parameter_values)

    def with_delays(self, measurement_delay: int = 0, actuation_delay: int = 0) -> "ClosedLoop":
        """This closed loop with other delays (whole control periods): the same model,
        controller, law and numeric model, not built again (the law's SymPy work is done once
        for a campaign's delay variants); its own period function and compiled code."""
        other = type(self).__new__(type(self))
        other.model, other.law, other.numeric = self.model, self.law, self.numeric
        other._setup(self.spec, self.controller, self.compile, measurement_delay, actuation_delay)
        other._bind(self.control_names, self._parameter_values)
        return other

    def _setup(self, spec, controller, compile, measurement_delay, actuation_delay):
        if min(measurement_delay, actuation_delay) < 0:
            raise TwsbError("delays must be whole numbers of control periods >= 0")
        self.measurement_delay, self.actuation_delay = int(measurement_delay), int(actuation_delay)
        self.spec: RobotSpec = spec
        self.controller = controller
        self.compile = compile
        self.substeps = controller.substeps
        self.dt = controller.integration_step
        self.structure = spec.structure
        self.slots = list(self.structure.slots)
        # x = [q, q'] (2n), xi (k), p (the description's parameters, SI): as NumericModel's
        self.n, self.k = len(spec.coordinates), len(spec.disturbances)
        self.p0 = np.array([p.value for p in spec.parameters], dtype=float)

    def _bind(self, control_names, parameter_values):
        self.control_names = list(control_names)
        self._parameter_values = list(parameter_values)

    # -- a loop loaded from its image: the model, law and numeric model on first use -------

    @cached_property
    def model(self) -> Model:
        """The derived model. A loop :meth:`load` ed from its image derives it (from the model
        cache, with SymPy) only when something asks for it."""
        from .model import derive
        return derive(with_expressions(self.spec))

    @cached_property
    def law(self) -> ControlLaw:
        from .controllers import build_law
        return build_law(self.model, self.controller)

    @cached_property
    def numeric(self) -> NumericModel:
        from .numeric import NumericModel
        return NumericModel(self.model)

    @classmethod
    def load(cls, spec: RobotSpec, controller: ControllerSpec) -> "ClosedLoop":
        """The closed loop of ``controller`` on ``spec`` (a load_robot or robot_summary), from its
        image in the cache when one was stored for this robot content, law and exponents,
        control and integration steps and code: then without SymPy (no model, no law is built;
        :attr:`model` and :attr:`law` are built on first use), with the period function read
        back from its CasADi serialisation, so it runs the same operations and gives the same
        bits as the loop built anew (tests/test_loop_image.py). Otherwise
        ``ClosedLoop(derive(spec), controller)``, whose image is then stored."""
        bound = for_robot(controller, spec)      # its refusals, on either path
        name = cls._image_key(spec, controller)
        image = cache.read_value("loops", name)
        if image is not None:
            try:
                return cls._from_image(spec, controller, bound, image)
            except Exception:   # an image this version cannot use: build the loop again
                pass
        from .model import derive
        loop = cls(derive(with_expressions(spec)), controller)
        try:
            slot = loop.model.pitch_disturbance
        except TwsbError:
            slot = None
        cache.write_value("loops", name, {
            "period": loop.period_graph.serialize(), "control_names": loop.control_names,
            "pitch_disturbance": slot, "law_states": loop.law_states})
        return loop

    @classmethod
    def _from_image(cls, spec, controller, bound, image):
        loop = cls.__new__(cls)
        loop._setup(spec, controller, False, 0, 0)
        period = ca.Function.deserialize(image["period"])
        names = image["control_names"]
        if period.size1_in(4) != len(names):
            raise ValueError("the image's parameters do not match its period function")
        values, robot = bound.param_values(), spec.parameter_values
        loop._bind(names, [values[n] if n in values else robot[n] for n in names])
        loop.__dict__["period_graph"] = period
        loop.__dict__["law_states"] = int(image["law_states"])
        if image["pitch_disturbance"] is not None:
            loop.__dict__["disturbance_slot"] = image["pitch_disturbance"]
        return loop

    @classmethod
    def _image_key(cls, spec, controller):
        """What a loop's image depends on: the robot's bytes; the law and what the period
        function bakes in (exponents, substeps and their step); the versions; the source of the
        modules that build it (a changed twsbgen never reads an older image)."""
        from importlib.metadata import version

        from .version import __version__
        if cls is not ClosedLoop:
            raise TwsbError(f"{cls.__name__} has no image: build it")
        from .laws import LAWS
        sources = cache.sources(*(f"twsbgen.{m}" for m in
                                  ("simulate", "controllers", "numeric", "model", "spec.files",
                                   "spec.expressions", "spec.robot", "spec.controller")),
                                "twsbgen.laws.base", LAWS[controller.law].term.__module__)
        # the period too: a law's state update may bake it in (PID's integral, T e1)
        return cache.key("loop", spec.digest, __version__, version("sympy"), ca.__version__,
                         controller.law, repr(float(controller.c1)), repr(float(controller.c2)),
                         repr(float(controller.period)),
                         controller.substeps, repr(float(controller.integration_step)), *sources)

    def __repr__(self):
        c = self.controller
        delays = (f", delays {self.measurement_delay}/{self.actuation_delay} periods"
                  if self.measurement_delay or self.actuation_delay else "")
        return (f"ClosedLoop('{self.spec.name}', {c.law.upper()}, period {c.period:g} s, "
                f"{self.substeps} RK4 substep(s) of {self.dt:g} s"
                f"{', compiled' if self.compile else ''}{delays})")

    # -- the per-period function ---------------------------------------------------------

    @cached_property
    def period_function(self) -> ca.Function:
        """:attr:`period_graph`, JIT-compiled when compile=True."""
        from .numeric import jit
        f = self.period_graph
        return jit(f) if self.compile else f

    @cached_property
    def period_graph(self) -> ca.Function:
        """(carry, reference, xi, noise, control parameters, plant parameters) -> (carry+, y).

        carry = [x (2n), fallen, the last measurement_delay measurements (6 each, oldest first),
        the last actuation_delay commands (2 each, oldest first), the law's own state
        (law_states entries)];
        reference = [position, velocity, acceleration];
        xi = disturbance at each substep (k * substeps); noise added to the 6 measurements;
        y = [position, pitch, pitch_ref, torque_left, torque_right, fallen] at the period's start,
        with the torques as applied to the motors.
        """
        nm, law = self.numeric, self.law
        n = nm.n
        dm, da = self.measurement_delay, self.actuation_delay
        carry = ca.SX.sym("carry", 2 * n + 1 + 6 * dm + 2 * da + self.law_states)
        ref = ca.SX.sym("ref", 3)
        xi = ca.SX.sym("xi", nm.k * self.substeps)
        noise = ca.SX.sym("noise", 6)
        cp = ca.SX.sym("cp", len(law.parameters))
        p = ca.SX.sym("p", len(nm.p0))
        x, fallen = carry[:2 * n], carry[2 * n]
        measured = [x[i] for i in self.structure.measurement_indices]
        sampled = ca.vertcat(*[measured[i] + noise[i] for i in range(6)])
        mbuf = carry[2 * n + 1:2 * n + 1 + 6 * dm]
        cbuf = carry[2 * n + 1 + 6 * dm:2 * n + 1 + 6 * dm + 2 * da]
        state = carry[2 * n + 1 + 6 * dm + 2 * da:]
        if dm:  # the law sees the sample taken dm periods ago
            measured, mbuf = mbuf[:6], ca.vertcat(mbuf[6:], sampled)
        else:
            measured = sampled
        measured = [measured[i] for i in range(6)]
        torque_left, torque_right, pitch_ref, state = self.law_outputs(measured, ref, cp, state)
        # The law's Guards, as the C and the Python reference print them: a non-finite sample
        # or torque gives zero torque; a fall latches the cut; the torques are clamped.
        fall, limit = law.guards_casadi(measured, [cp[i] for i in range(cp.numel())])
        finite_in = _all_finite(measured + [ref[i] for i in range(3)])
        cut = ca.fmax(fallen, ca.logic_and(finite_in, fall))
        finite_out = _all_finite([torque_left, torque_right])

        off = ca.logic_or(cut, ca.logic_not(ca.logic_and(finite_in, finite_out)))

        def guard(torque):
            clamped = ca.fmin(ca.fmax(torque, -limit), limit)
            return ca.if_else(off, 0, clamped)
        u = ca.vertcat(guard(torque_left), guard(torque_right))
        if self.law_states and self.state_holds_when_off:   # as the C: stored when the law ran
            state = ca.if_else(off, carry[2 * n + 1 + 6 * dm + 2 * da:], state)
        if da:  # the motors get the command computed da periods ago
            u, cbuf = cbuf[:2], ca.vertcat(cbuf[2:], u)
        step = nm.rk4
        xk = x
        plant_u = self._plant_inputs(u)
        for s in range(self.substeps):
            xk = step(xk, plant_u, xi[s * nm.k:(s + 1) * nm.k], p, self.dt)
        y = ca.vertcat(self._position(x, p), x[self.structure.pitch], pitch_ref, u[0], u[1], cut)
        # cse merges the repeated nodes SymPy's expressions give (cos(alpha) 4 times per
        # dynamics call, parameter products per stage): the same values, 40% fewer operations.
        return ca.Function("period", [carry, ref, xi, noise, cp, p],
                           ca.cse([ca.vertcat(xk, cut, mbuf, cbuf, state), y]),
                           ["carry", "ref", "xi", "noise", "cp", "p"], ["carry_next", "y"])

    @cached_property
    def law_states(self) -> int:
        """Entries of the carry that belong to the law itself (its ControlLaw.state: PID's
        integral; none for PD, NPD, ANPD). A subclass with a law of its own sets it."""
        return len(self.law.state)

    #: the law's state keeps its value in a period whose torques the guards switch off, as the
    #: C and the Python reference store it only when the law ran (the LQR of analysis does not)
    state_holds_when_off = True

    def law_outputs(self, measured, ref, cp, state):
        """The law on one sample: (torque_left, torque_right, pitch_ref, next law state), SX.

        measured: the 6 measurements (C struct order); ref: [position, velocity, acceleration];
        cp: the control parameter vector; state: the law's carry entries (law_states of them).
        The guards (fall cut-off, clamp), delays and plant are the caller's.
        """
        law = self.law
        out = law.to_casadi(measured, [ref[i] for i in range(3)],
                            [cp[i] for i in range(cp.numel())],
                            state=[state[i] for i in range(self.law_states)])
        if self.law_states:
            state = ca.vertcat(*law.next_state(out))
        return out["torque_left"], out["torque_right"], out["pitch_ref"], state

    @property
    def command_unit(self) -> str:
        """The unit of the wheel commands: the robot's first input's, else N m."""
        return self.spec.command_unit

    def _plant_inputs(self, u):
        """The robot's inputs from the two guarded wheel commands (Structure.input_map)."""
        if self.structure.inputs == 2:
            return u
        return (u[0] + u[1]) / 2

    def _position(self, x, p):
        R = p[self.model.spec.wheel_radius_index]
        il, ir, _ = self.slots
        return R * (x[il] + x[ir]) / 2

    def run_function(self, steps: int) -> ca.Function:
        """The whole run of ``steps`` periods: (carry0, ref 3xN, xi, noise 6xN, cp, p) -> y 6xN.

        cp and p are single columns, the same for every period (repeated inside). With
        compile=True the whole run, the loop over the periods included, is JIT-compiled into one
        C function, so no period pays a call through CasADi's virtual machine. Cached per steps.
        """
        cache = self.__dict__.setdefault("_run_functions", {})
        if steps not in cache:
            f = self.period_graph
            accum = f.mapaccum("periods", steps)
            args = [ca.MX.sym(name, f.size1_in(i), 1 if name in ("carry", "cp", "p") else steps)
                    for i, name in enumerate(f.name_in())]
            carry, ref, xi, noise, cp, p = args
            _, y = accum(carry, ref, xi, noise, ca.repmat(cp, 1, steps), ca.repmat(p, 1, steps))
            run = ca.Function("run", args, [y], f.name_in(), ["y"])
            if self.compile:
                from .numeric import jit
                run = jit(run)
            cache[steps] = run
        return cache[steps]

    def batch_call(self, steps: int, count: int, threads: int, inputs, kernel: bool = True):
        """``count`` runs of ``steps`` periods on ``threads`` threads, called on ``inputs`` =
        (carry0, ref, xi, noise, cp, p) as numpy arrays: each either one run's columns (shared
        by all runs) or ``count`` runs side by side. Returns y (6 x steps*count).

        With compile=True (and ``kernel``) the runs go through twsbgen.batch_kernel: the period
        function printed as vectorised C, W runs per SIMD instruction, the periods looped in C,
        blocks of runs on ``threads`` threads. It equals the CasADi path to about 1e-15 relative
        (its vector sin and cos are within 4 ulp of libm's, and a shared divisor is inverted
        once; chaotic runs drift further) and gives
        the same bits for any thread count. Otherwise, or when the kernel cannot be built (no C
        compiler), run_function(steps) mapped over the runs by CasADi: the mapped function is
        cached per input shapes and called through a CasADi FunctionBuffer (numpy in and out,
        no conversion to DM), one buffer per thread.
        """
        inputs = [np.asarray(a, float).reshape(a.shape[0], -1) if np.ndim(a) == 2
                  else np.asarray(a, float).reshape(-1, 1) for a in inputs]
        if kernel and self.batch_kernel() is not None:
            return self._batch_kernel(steps, count, threads, inputs)
        key = (steps, count, threads, tuple(a.shape for a in inputs))
        cache = self.__dict__.setdefault("_batch_functions", {})
        if key not in cache:
            run = self.run_function(steps)
            mapped = run.map(count, "thread", threads) if threads > 1 else run.map(count)
            args = [ca.MX.sym(name, *a.shape) for name, a in zip(run.name_in(), inputs)]
            from .numeric import BufferedFunction
            cache[key] = BufferedFunction(ca.Function("batch", args, [mapped(*args)], run.name_in(), ["y"]))
        return cache[key](*inputs)[0]

    def batch_kernel(self):
        """The vectorised kernel :meth:`batch_call` runs (twsbgen.batch_kernel, built once), or
        None: not compiled, or no kernel on this machine (CasADi's map then runs the batches)."""
        if "_batch_kernel" not in self.__dict__:
            from . import batch_kernel
            self.__dict__["_batch_kernel"] = (batch_kernel.build(self.period_graph)
                                              if self.compile else None)
        return self._batch_kernel

    # -- scenario inputs -----------------------------------------------------------------

    #: scenarios whose inputs :meth:`inputs` keeps (the GA runs the same two every generation)
    INPUTS_KEPT = 8

    def inputs(self, scenario: Scenario):
        """Time grid and the per-period inputs of ``scenario``: t, ref (3xN), xi, noise (6xN).

        Computed once per scenario (the last INPUTS_KEPT of them are kept: the reference's
        bisection and the pulse cost more than the copies) and returned as fresh copies."""
        kept = self.__dict__.setdefault("_inputs", {})
        inputs = kept.get(scenario)
        if inputs is None:      # (pop with defaults: safe if threads share the loop)
            inputs = self._scenario_inputs(scenario)
            if len(kept) >= self.INPUTS_KEPT:
                kept.pop(next(iter(kept), None), None)
            kept[scenario] = inputs
        return tuple(a.copy() for a in inputs)

    def _scenario_inputs(self, scenario: Scenario):
        scenario.validate()
        c = self.controller
        steps = int(round(scenario.duration / c.period))
        self.require_size(steps)
        t = np.arange(steps) * c.period
        ref = reference_of(scenario, t)
        k = self.k
        sub_t = (t[:, None] + (np.arange(self.substeps) + 0.5) * self.dt).ravel()
        xi = np.zeros((k * self.substeps, steps))
        if scenario.case == "2":
            if k == 0:
                raise TwsbError("case 2 needs a disturbance input in the robot description")
            pulse = self.pulse(scenario, sub_t)
            xi[self.channel(scenario)::k, :] = pulse.reshape(steps, self.substeps).T
        noise = np.zeros((6, steps))
        if scenario.has_noise:
            rng = np.random.default_rng(scenario.seed)
            sigma = np.array([scenario.noise_wheel, scenario.noise_wheel, 0, 0, scenario.noise_pitch, 0])
            noise = rng.standard_normal((6, steps)) * sigma[:, None]
        return t, ref, xi, noise

    def require_size(self, steps: int, runs: int = 1):
        """Refuse a run (or a batch of ``runs``) of ``steps`` periods that has no period, or whose
        inputs and outputs (disturbance at each substep, reference, noise, outputs, as doubles)
        would not fit the memory limit (twsbgen.limits)."""
        if steps < 1:
            raise TwsbError(f"the scenario is shorter than one control period ({self.controller.period:g} s)")
        per_period = self.k * self.substeps + 3 + 6 + 6 + 1
        require_memory(2 * 8 * per_period * steps * runs,
                       f"{runs} run(s) of {steps} control periods" if runs > 1 else
                       f"a run of {steps} control periods")

    def pulse(self, scenario: Scenario, t):
        """Case 2's disturbance at times ``t`` (s): the pulse of ERRATA 6, A exp(-(t - centre)^2 /
        width^3), or a step of A from the centre time on (disturbance_shape "step")."""
        t = np.asarray(t)
        if scenario.disturbance_shape == "step":
            return self.pulse_amplitude(scenario) * (t >= scenario.pulse_centre)
        return self.pulse_amplitude(scenario) * np.exp(
            -(t - scenario.pulse_centre) ** 2 / scenario.pulse_width ** 3)

    def pulse_amplitude(self, scenario: Scenario) -> float:
        """Case 2's pulse amplitude in the disturbance input's unit: pulse_amplitude if given,
        else the reading ``scenario.pulse`` names (:data:`PULSES`)."""
        if scenario.pulse_amplitude is not None:
            return scenario.pulse_amplitude
        if scenario.pulse == "printed":
            return PRINTED_AMPLITUDE
        spec = self.model.spec
        at = {spec.q[self.slots[2]]: scenario.pulse_angle}
        at.update({spec.symbols[p.name]: p.value for p in spec.parameters})
        return abs(float(self.model.gravity_vector[self.slots[2]].subs(at)))

    def pulse_label(self, scenario: Scenario) -> str:
        """Case 2's pulse in words, its reading and amplitude with the input's unit."""
        d = self.spec.disturbances[self.channel(scenario)]
        what = "given" if scenario.pulse_amplitude is not None else scenario.pulse
        if scenario.disturbance_shape == "step":
            return (f"{what} step on {d.name}, {self.pulse_amplitude(scenario):.4g} {d.unit} "
                    f"from {scenario.pulse_centre:g} s")
        where = "" if scenario.disturbance_channel is None else f" on {d.name}"
        return (f"{what} pulse{where}, {self.pulse_amplitude(scenario):.4g} {d.unit} peak at "
                f"{scenario.pulse_centre:g} s")

    def channel(self, scenario: Scenario) -> int:
        """Index in xi of the disturbance ``scenario`` acts on (its disturbance_channel, or the
        one on the pitch)."""
        if scenario.disturbance_channel is None:
            return self.disturbance_slot
        names = [d.name for d in self.spec.disturbances]
        if scenario.disturbance_channel not in names:
            raise TwsbError(f"the scenario's disturbance channel '{scenario.disturbance_channel}' "
                            f"is not a disturbance of {self.spec.name} ({', '.join(names) or 'none'})")
        return names.index(scenario.disturbance_channel)

    @cached_property
    def disturbance_slot(self) -> int:
        """Index in xi of the disturbance that acts on the pitch (Case 2's pulse goes there)."""
        return self.model.pitch_disturbance

    def initial_carry(self, scenario: Scenario):
        """[x0, not fallen, delayed measurements of x0, zero delayed commands, zero law state]."""
        n = self.n
        x0 = np.zeros(2 * n)
        x0[self.slots[2]] = scenario.initial_tilt
        sample = x0[list(self.structure.measurement_indices)]
        return np.concatenate([x0, [0.0], np.tile(sample, self.measurement_delay),
                               np.zeros(2 * self.actuation_delay), np.zeros(self.law_states)])

    def control_parameters(self, **overrides):
        """The law's parameter vector, with named entries (e.g. kp1=...) replaced."""
        values = dict(zip(self.control_names, self._parameter_values))
        for key, value in overrides.items():
            if key not in values:
                raise TwsbError(f"unknown control parameter '{key}'")
            values[key] = value
        return np.array([values[k] for k in self.control_names], dtype=float)

    # -- running -------------------------------------------------------------------------

    def simulate(self, scenario: Scenario = Scenario(), cp=None, p=None) -> Result:
        """One run of ``scenario``; cp and p default to the controller's and robot's values."""
        t, ref, xi, noise = self.inputs(scenario)
        cp = self.control_parameters() if cp is None else np.asarray(cp, float)
        p = self.p0 if p is None else np.asarray(p, float)
        y = np.asarray(self.run_function(len(t))(self.initial_carry(scenario), ref, xi, noise, cp, p))
        return self.result(t, ref, xi, y, limit_cycle_floor(scenario), self._recorded(scenario))

    def _recorded(self, scenario):
        """The disturbance slot a Result records for ``scenario``."""
        return self.channel(scenario) if scenario.case == "2" else None

    def result(self, t, ref, xi, y, floor=LIMIT_CYCLE_FLOOR, slot=None) -> Result:
        """A Result with its metrics from a run's inputs (t, ref, xi as :meth:`inputs` gives
        them) and outputs y (6 x N, as :meth:`run_function` returns); floor: the smallest
        peak-to-peak pitch swing (rad) called a limit cycle (:func:`limit_cycle_floor`)."""
        c = self.controller
        disturbance = self._disturbance(xi, slot, len(t))
        res = Result(t=t, x=y[0], x_ref=ref[0], pitch=y[1], pitch_ref=y[2], torque_left=y[3],
                     torque_right=y[4], disturbance=disturbance, fallen=y[5] > 0.5,
                     period=c.period, fall_limit=c.fall_limit, law=c.law,
                     command_unit=self.command_unit, command_limit=c.torque_limit,
                     pitch_ref_limit=c.pitch_ref_limit)
        res.metrics = metrics(t, res.x, res.x_ref, res.pitch, res.torque_left, res.torque_right,
                              c.period, c.fall_limit, transient_end(t, ref, disturbance), floor)
        return res

    def _disturbance(self, xi, slot, N):
        """The disturbance a run records (N samples): the first substep of each period in the
        recorded slot (``slot``, or the pitch disturbance), zeros when nothing acts."""
        k = self.k
        if not (k and xi.any()):
            return np.zeros(N)
        return xi[self.disturbance_slot if slot is None else slot::k][0]

    def batch(self, scenario: Scenario, cp_sets=None, p_sets=None, threads: int = 2,
              trajectories: bool = False, noise_sets=None, xi_scales=None, kernel: bool = True):
        """Run ``scenario`` for many control-parameter sets (rows of cp_sets) and/or plant
        parameter sets (rows of p_sets) in one call of :meth:`batch_call` (the vectorised kernel
        when compiled, unless ``kernel`` is False), on ``threads`` threads.

        noise_sets (B x 6 x N) replaces the scenario's measurement noise run by run;
        xi_scales (B) scales its disturbance run by run. Returns a dict of metric arrays (keys as
        in :func:`metrics`, nested keys joined with '.', e.g. 'position.mse'), plus 'objective'
        (sum of squared errors); with trajectories=True also the list of Results.
        """
        t, ref, xi, noise = self.inputs(scenario)
        cp_sets = np.atleast_2d(self.control_parameters() if cp_sets is None else cp_sets)
        p_sets = np.atleast_2d(self.p0 if p_sets is None else p_sets)
        count = max(len(cp_sets), len(p_sets),
                    len(noise_sets) if noise_sets is not None else 1,
                    len(xi_scales) if xi_scales is not None else 1)
        for rows in (cp_sets, p_sets, noise_sets, xi_scales):
            if rows is not None and len(rows) not in (1, count):
                raise TwsbError("the per-run inputs of a batch must have the same number of rows, or one")
        steps = len(t)
        self.require_size(steps, count)
        # Per-run inputs are laid side by side (N columns each), as batch_call takes them.
        noise_in = noise if noise_sets is None else np.hstack(
            [np.asarray(n, float).reshape(6, steps) for n in np.broadcast_to(noise_sets, (count, 6, steps))])
        xis = [xi] * count if xi_scales is None else [xi * s for s in np.broadcast_to(xi_scales, (count,))]
        xi_in = xi if xi_scales is None else np.hstack(xis)
        Y = self.batch_call(steps, count, threads, (self.initial_carry(scenario), ref, xi_in,
                                                   noise_in, cp_sets.T, p_sets.T), kernel)
        floor = limit_cycle_floor(scenario)
        slot = self._recorded(scenario)
        out = self.runs_metrics(t, ref, xis, Y, floor, slot)
        if trajectories:
            out["results"] = [self.result(t, ref, xis[i], Y[:, i * steps:(i + 1) * steps], floor, slot)
                              for i in range(count)]
        return out

    def runs_metrics(self, t, ref, xis, Y, floor=LIMIT_CYCLE_FLOOR, slot=None, kind="squared"):
        """The metrics :meth:`result` gives, of the len(xis) runs side by side in Y (6 x N*B, as
        :meth:`batch_call` returns them; xis: each run's disturbance input), computed over the
        runs at once (:func:`batch_metrics`, no Result objects), plus 'objective' of ``kind``."""
        c = self.controller
        B, N = len(xis), len(t)
        Yr = np.asarray(Y).reshape(6, B, N)
        # runs that share one disturbance input (no xi_scales) share its transient end
        ends = {}
        for xi in xis:
            if id(xi) not in ends:
                ends[id(xi)] = transient_end(t, ref, self._disturbance(xi, slot, N))
        quiet = np.array([ends[id(xi)] for xi in xis])
        # RUNS_BLOCK runs at a time: every figure is a run's own (row by row, the same bits in
        # any block), and a block's temporaries (0.5 MB each for 10 s runs) stay in the cache
        # and the allocator's reach; a campaign batch's (250 runs: 2 MB each) made the metrics
        # 1.5x slower
        parts = []
        for r in range(0, max(B, 1), self.RUNS_BLOCK):
            rows = slice(r, r + self.RUNS_BLOCK)
            part, (position, angle) = _batch_metrics(t, Yr[0, rows], ref[0], Yr[1, rows],
                                                     Yr[3, rows], Yr[4, rows], c.period,
                                                     c.fall_limit, quiet[rows], floor)
            # the squared objective from the mse's sums (objectives' own, made once)
            part["objective"] = (position + angle if kind == "squared"
                                 else objectives(ref[0], Yr[0, rows], Yr[1, rows], kind))
            parts.append(part)
        return {key: np.concatenate([part[key] for part in parts]) for key in parts[0]}

    #: runs per block of :meth:`runs_metrics`
    RUNS_BLOCK = 64


def reference_of(scenario: Scenario, t) -> np.ndarray:
    """[x_ref, v_ref, a_ref] (3 x len(t): m, m/s, m/s^2) of ``scenario``'s reference at times t (s)."""
    if scenario.reference == "profile":
        ref = jerk_limited_reference(t, scenario.distance, scenario.v_max, scenario.a_max,
                                     scenario.j_max, scenario.start)
    elif scenario.reference == "step":
        ref = step_reference(t, scenario.distance, scenario.start)
    else:
        ref = (np.zeros(len(t)),) * 3
    return np.vstack(ref)


def limit_cycle_floor(scenario: Scenario) -> float:
    """The smallest tail swing (rad p-p) called a limit cycle: LIMIT_CYCLE_FLOOR, or in the noise
    case (or with noise) six standard deviations of the pitch noise (the swing the noise alone
    can drive)."""
    if scenario.has_noise:
        return max(LIMIT_CYCLE_FLOOR, 6 * scenario.noise_pitch)
    return LIMIT_CYCLE_FLOOR


def _all_finite(values):
    """1 where every value is finite (|v| < inf is false for NaN and for +-inf), else 0."""
    out = 1
    for v in values:
        out = ca.logic_and(out, ca.fabs(v) < ca.inf)
    return out


def objective(result: Result, kind: str = "squared"):
    """The GA objective of the paper: sum over samples of E1(i) + E2(i).

    E1, E2 are the position (m) and angle (rad) errors, squared ("squared") or absolute ("absolute").
    """
    return float(objectives(result.x_ref, result.x[None, :], result.pitch[None, :], kind)[0])


def objectives(x_ref, x, pitch, kind: str = "squared") -> np.ndarray:
    """:func:`objective` of B runs at once: x, pitch B x N, x_ref N or B x N; returns (B,)."""
    e1 = np.broadcast_to(x_ref, np.shape(x)) - x
    e2 = pitch
    if kind == "absolute":
        return np.sum(np.abs(e1), axis=1) + np.sum(np.abs(e2), axis=1)
    return np.sum(e1 ** 2, axis=1) + np.sum(e2 ** 2, axis=1)


def flatten_metrics(rows):
    """A list of metric dicts -> dict of arrays; None becomes NaN (a None sub-dict, e.g. no
    limit_cycle, gives NaN sub-keys); the verdicts stay strings."""
    out = {}
    for key, value in rows[0].items():
        if key == "limit_cycle":
            for sub in ("amplitude_rad", "frequency_hz"):
                out[f"{key}.{sub}"] = np.array([np.nan if r[key] is None else r[key][sub]
                                                for r in rows], dtype=float)
        elif isinstance(value, dict):
            for sub in value:
                out[f"{key}.{sub}"] = np.array([r[key][sub] for r in rows], dtype=float)
        elif isinstance(value, str):
            out[key] = np.array([r[key] for r in rows], dtype=object)
        else:
            out[key] = np.array([np.nan if r[key] is None else r[key] for r in rows], dtype=float)
    return out
