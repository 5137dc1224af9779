"""A simulation scenario and what it puts into a run: the reference, case 2's push, the noise.

:class:`Scenario` is a run's description (case, horizon, reference move, push, noise);
:func:`reference_of` is its reference; :func:`pulse_amplitude`, :func:`pulse_at`,
:func:`pulse_impulse`, :func:`pulse_label` and :func:`disturbance_channel` are case 2's push (its
reading, its shape in time, its impulse, its words, the disturbance input it acts on); :func:`disturbance_input` and
:func:`measurement_noise` lay a scenario out as a closed loop's per-period inputs. The paper's
cases are presets of it, scenario files its data (twsbgen.scenarios).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from ..batch_kernel import exp
from ..errors import TwsbError
from ..limits import require_memory
from ..trajectory import jerk_limited_reference, step_reference

if TYPE_CHECKING:
    from ..spec import ControllerSpec, RobotSpec

__all__ = ["CASES", "PRINTED_AMPLITUDE", "PULSES", "SHAPES", "Scenario", "ScenarioValueError", "reference_of",
           "pulse_amplitude", "pulse_at", "pulse_impulse", "pulse_label", "disturbance_channel",
           "disturbance_input", "measurement_noise", "require_runs", "scenario_steps"]

CASES = ("1", "2", "noise")
# Case 2's amplitude as printed in Sec. 4.1 (ERRATA 6 form): 23 pi / 180 = 0.4014.
PRINTED_AMPLITUDE = 23 * math.pi / 180
# The named readings of case 2's pulse (Scenario.pulse). "printed" is the paper's number on the
# robot's pitch disturbance input (N m on paper_sim; N on a robot whose input is a force, such as
# examples/paper_sim_push.toml, whose generalized forces come from virtual work).
PULSES = {
    "printed": "23 pi/180 = 0.4014 on the pitch disturbance input, as printed (ERRATA 6 form)",
    "gravity_23deg": "reading: the gravity torque on the pitch at a 23 deg lean, |G_pitch(23 deg)|",
}
SHAPES = ("gaussian", "step")


class ScenarioValueError(TwsbError):
    """A scenario number outside its physical range (Scenario.RANGES): ``field`` names it."""

    def __init__(self, field, message):
        self.field = field
        super().__init__(message)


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
    pitch). initial_tilt: the pitch at t = 0 from the robot's rest pitch, its trim (model.Trim:
    upright, 0, for most robots), the rest at rest. A scenario file (twsbgen.scenarios,
    docs/scenarios.md) sets any of these.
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

    # The physical range of each number (unit): a value outside is a mistake, not a scenario
    # (a 1e308 s horizon overflowed the step count, a 5e-324 s width divided by zero, a 1e308 m
    # move left the reference at rest). ``ScenarioValueError.field`` names the field. The
    # horizon's bound is loose: the step and memory budgets (twsbgen.limits) refuse long runs
    # first, with the number of control periods.
    RANGES = {"duration": (0.0, 1e9, "s"), "initial_tilt": (-math.pi / 2, math.pi / 2, "rad"),
              "distance": (-1e6, 1e6, "m"), "start": (-1e6, 1e6, "s"),
              "v_max": (0.0, 1e3, "m/s"), "a_max": (0.0, 1e4, "m/s^2"), "j_max": (0.0, 1e6, "m/s^3"),
              "pulse_amplitude": (-1e6, 1e6, "in the disturbance's unit"),
              "pulse_angle": (-math.pi, math.pi, "rad"), "pulse_centre": (-1e6, 1e6, "s"),
              "pulse_width": (1e-6, 1e6, "s"), "noise_pitch": (0.0, 10.0, "rad"),
              "noise_wheel": (0.0, 10.0, "rad")}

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
        for name in self.RANGES:             # every number finite (pulse_amplitude None: the reading)
            value = getattr(self, name)
            if value is not None and not math.isfinite(value):
                raise ScenarioValueError(name, f"scenario {name} is not finite")
        if self.duration <= 0:
            raise ScenarioValueError("duration", "scenario duration must be positive")
        if min(self.noise_pitch, self.noise_wheel) < 0 or self.pulse_width <= 0:
            raise TwsbError("noise levels must be >= 0 and the pulse width > 0")
        for name, (low, high, unit) in self.RANGES.items():
            value = getattr(self, name)
            if value is not None and not low <= value <= high:
                raise ScenarioValueError(name, f"scenario {name} = {value:g} is outside "
                                               f"[{low:g}, {high:g}] {unit}")
        return self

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



def pulse_amplitude(scenario: Scenario, pitch_gravity) -> float:
    """Case 2's pulse amplitude in the disturbance input's unit: pulse_amplitude if given,
    else the reading ``scenario.pulse`` names (:data:`PULSES`); ``pitch_gravity(angle)`` is
    |G_pitch| at a lean of ``angle`` rad, asked only for the "gravity_23deg" reading."""
    if scenario.pulse_amplitude is not None:
        return scenario.pulse_amplitude
    if scenario.pulse == "printed":
        return PRINTED_AMPLITUDE
    return pitch_gravity(scenario.pulse_angle)


def pulse_at(scenario: Scenario, t, amplitude: float):
    """Case 2's disturbance at times ``t`` (s) for the pulse amplitude ``amplitude``: the pulse
    of ERRATA 6, A exp(-(t - centre)^2 / width^3), or a step of A from the centre time on
    (disturbance_shape "step")."""
    t = np.asarray(t)
    if scenario.disturbance_shape == "step":
        return amplitude * (t >= scenario.pulse_centre)
    # the batch kernel's exp, not np.exp: the same bits on every CPU (batch_kernel.exp)
    return amplitude * exp(-(t - scenario.pulse_centre) ** 2 / scenario.pulse_width ** 3)


def pulse_impulse(scenario: Scenario, amplitude: float) -> float:
    """The impulse of case 2's pulse over the run, the integral of xi dt from 0 to the
    scenario's duration (the disturbance input's unit times s: N m s on paper_sim): for the
    pulse A exp(-(t - c)^2 / w^3), A sqrt(pi w^3) / 2 (erf((T - c) / w^1.5) + erf(c / w^1.5)),
    A sqrt(pi w^3) = 0.2516 N m s for the printed one; inf for a step (sign of A), 0 for A = 0."""
    if amplitude == 0:
        return 0.0
    centre, spread = scenario.pulse_centre, scenario.pulse_width ** 1.5
    if scenario.disturbance_shape == "step":
        return math.copysign(math.inf, amplitude)
    return (amplitude * math.sqrt(math.pi) * spread / 2
            * (math.erf((scenario.duration - centre) / spread) + math.erf(centre / spread)))


def pulse_label(scenario: Scenario, disturbance, amplitude: float) -> str:
    """Case 2's pulse in words, its reading and amplitude with the unit of ``disturbance`` (the
    robot's Declared disturbance it acts on)."""
    d = disturbance
    what = "given" if scenario.pulse_amplitude is not None else scenario.pulse
    if scenario.disturbance_shape == "step":
        return (f"{what} step on {d.name}, {amplitude:.4g} {d.unit} "
                f"from {scenario.pulse_centre:g} s")
    where = "" if scenario.disturbance_channel is None else f" on {d.name}"
    return (f"{what} pulse{where}, {amplitude:.4g} {d.unit} peak at "
            f"{scenario.pulse_centre:g} s")


def disturbance_channel(scenario: Scenario, spec, pitch_slot) -> int:
    """Index in xi of the disturbance of the robot ``spec`` that ``scenario`` acts on: its
    disturbance_channel, or ``pitch_slot()`` (the one on the pitch), asked only when it names
    none."""
    if scenario.disturbance_channel is None:
        return pitch_slot()
    names = [d.name for d in spec.disturbances]
    if scenario.disturbance_channel not in names:
        raise TwsbError(f"the scenario's disturbance channel '{scenario.disturbance_channel}' "
                        f"is not a disturbance of {spec.name} ({', '.join(names) or 'none'})")
    return names.index(scenario.disturbance_channel)


def disturbance_input(scenario: Scenario, t, substeps: int, step: float, k: int, pulse, channel):
    """xi ((k * substeps) x len(t)): the k disturbance inputs at the middle of each of the
    ``substeps`` RK4 steps of ``step`` s in each control period starting at times ``t``; zero
    but in case 2, where ``pulse(times)`` (the disturbance at those times) goes on input
    ``channel()``."""
    steps = len(t)
    sub_t = (t[:, None] + (np.arange(substeps) + 0.5) * step).ravel()
    xi = np.zeros((k * substeps, steps))
    if scenario.case == "2":
        if k == 0:
            raise TwsbError("case 2 needs a disturbance input in the robot description")
        samples = pulse(sub_t)
        xi[channel()::k, :] = samples.reshape(steps, substeps).T
    return xi


def measurement_noise(scenario: Scenario, steps: int) -> np.ndarray:
    """The noise (6 x steps) added to the six measurements: seeded Gaussian on the wheel angles
    (noise_wheel) and the pitch (noise_pitch) when the scenario has noise, else zeros."""
    noise = np.zeros((6, steps))
    if scenario.has_noise:
        rng = np.random.default_rng(scenario.seed)
        sigma = np.array([scenario.noise_wheel, scenario.noise_wheel, 0, 0, scenario.noise_pitch, 0])
        noise = rng.standard_normal((6, steps)) * sigma[:, None]
    return noise


def require_runs(spec: RobotSpec, controller: ControllerSpec, steps, runs=1, where=None):
    """Refuse a run (or a batch of ``runs``) of ``steps`` control periods of ``controller`` on
    ``spec`` (a description: nothing derived) that has no period, or whose inputs and outputs
    (disturbance at each substep, reference, noise, outputs, as doubles, twice for the copies)
    would not fit the memory limit (twsbgen.limits). ``where`` names who set the size (a file
    and key, an option). The one estimate of a run's memory: simulate, tune and analyze ask it
    before they derive or allocate, ClosedLoop.batch again before each batch."""
    if steps < 1:
        raise TwsbError(f"{where + ': ' if where else ''}the scenario is shorter than one control "
                        f"period ({controller.period:g} s)")
    per_period = len(spec.disturbances) * controller.substeps + 3 + 6 + 6 + 1
    require_memory(2 * 8 * per_period * steps * runs,
                   f"a batch of {runs} runs of {steps} control periods" if runs > 1 else
                   f"a run of {steps} control periods", where)


def scenario_steps(scenario: Scenario, period) -> int:
    """Control periods of ``scenario``'s horizon at ``period`` (s)."""
    return int(round(scenario.duration / period))
