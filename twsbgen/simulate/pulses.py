"""Case 2's pulse seen whole: the causal bound of a pulse, computed from the model, and a sweep
of the pulse's amplitude.

The bound (:func:`pulse_physics`, :class:`PulseBound`) is what physics asks of any causal law
on a pulse it does not know in advance (no preview, unlike twsbgen.bound's optimal control):

1. **The forced speed change.** On the straight line (both wheels turning alike, x = R times
   their mean angle) the model reduces to two coordinates, x and the pitch a: T = [w / R, e_a]
   (n x 2, w the wheel slots, e_a the pitch slot) gives M_s = T' M T, the inputs' b_s = T' B U
   [1, 1]' (both wheel commands equal), the disturbance's d_s = T' B_xi e_channel and
   G_s = T' (G - Q(u = 0)). Held upright (a = a' = a'' = 0) through a short pulse from rest,
   the two rows M_s[:, 0] x'' = b_s tau + d_s xi fix the wheel command tau and the base's
   acceleration x'' = k xi; integrated over the pulse, the base's speed changes by
   dv = k P, with P the impulse (the integral of xi dt, the disturbance's unit times s). For the
   paper robot the pitch row alone gives it, Mc h x'' = xi: k = 1 / (Mc h); the motor's
   reaction torque (ERRATA 7) or a force on the body's centre (paper_sim_push) change k, and
   the same two rows give it.
2. **The shortest stop.** Leaning at a steady pitch a (a' = a'' = 0, rates zero), the same rows
   M_s(a)[:, 0] x'' = b_s(a) tau - G_s(a) give the steady deceleration x''(a) and the wheel
   command tau(a) it takes. The fastest stop leans to the pitch-reference clamp on the side
   that decelerates, or less far where |tau| would exceed the torque limit (the largest lean
   that keeps it, by bisection, the command growing with the lean): a_max = |x''|. From dv the
   base stops in dv / a_max s over dv^2 / (2 a_max) m; coming back over that distance at
   a_max (accelerate, then brake) takes 2 sqrt(d / a_max) s more.

It is an estimate, not a theorem: the pulse is short (the pitch stays near upright while it
acts; :attr:`PulseBound.hold_command` says what holding it takes), the stop is at steady lean
(the time to swing the body between leans is not counted, and the clamp limits the law's pitch
reference, which the pitch itself follows) and speed-dependent forces (back-EMF, friction) are
taken at rest. :class:`PulseBound`'s fields carry the units. The physics of one robot, channel,
clamp and limit is kept in the cache (twsbgen.cache), so a second simulate builds no SymPy.

:func:`sweep_pulse` runs laws on many amplitudes of a scenario's pulse, each law's as one batch
(:func:`sweep_runs`: ClosedLoop.batch with xi_scales), beside each amplitude's bound: a
:class:`PulseSweep`, for ``simulate --sweep-pulse``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .. import cache
from ..errors import TwsbError
from .scenario import Scenario, pulse_impulse

if TYPE_CHECKING:
    from ..model import Model
    from .loop import ClosedLoop

__all__ = ["Stop", "PulsePhysics", "PulseBound", "pulse_physics", "loop_pulse_physics",
           "pulse_bound", "PulseSweep", "sweep_runs", "require_survivable", "require_pulse",
           "sweep_pulse"]


@dataclass(frozen=True)
class Stop:
    """The steady deceleration at a lean: lean (rad, the pitch held), deceleration (m/s^2, the
    base's |x''|), command (the wheel command it takes, each wheel, the command unit) and
    torque_limited (the lean is short of the clamp because |command| would pass the limit)."""
    lean: float
    deceleration: float
    command: float
    torque_limited: bool


@dataclass(frozen=True)
class PulsePhysics:
    """What the model says about any pulse on one disturbance channel under one clamp and torque
    limit: speed_per_impulse k (m/s per unit impulse: dv = k P, P in the disturbance's unit
    times s; 1 / k is the coupling in kg m for a torque, kg for a force), command_per_impulse
    (the wheel command per unit of the disturbance that holds the pitch upright), and the
    fastest stop of a base moving forward (``brake_forward``) and backward (``brake_backward``).
    clamp (rad) and torque_limit (the command unit) are the limits it was computed under.
    What says whether a pulse can be survived at all (:meth:`PulseBound.refusal`):
    pitch_per_unit, the pulse's generalized force on the pitch per unit of the disturbance (1
    for a torque on the pitch, the height for a force at the centre of mass); largest_gravity,
    the largest gravity torque on the pitch (N m, over leans to +-90 deg); command_per_speed,
    the wheel command the speed-dependent input terms (back-EMF, friction) take per m/s of the
    base (linearised at rest; 0 for torque inputs)."""
    speed_per_impulse: float
    command_per_impulse: float
    brake_forward: Stop
    brake_backward: Stop
    clamp: float
    torque_limit: float
    pitch_per_unit: float = 1.0
    largest_gravity: float = math.inf
    command_per_speed: float = 0.0

    def bound(self, impulse: float, unit: str = "", pulse_time: float = 0.0,
              peak: float = 0.0, name: str = "") -> "PulseBound":
        """The :class:`PulseBound` of a pulse of ``impulse`` (the disturbance's unit times s;
        ``name`` and ``unit``: the disturbance's) centred at ``pulse_time`` (s) with the peak
        value ``peak``."""
        dv = self.speed_per_impulse * impulse
        stop = self.brake_forward if dv >= 0 else self.brake_backward
        a = stop.deceleration
        if dv == 0:
            time = distance = back = 0.0
        elif a > 0:
            time, distance = abs(dv) / a, dv * dv / (2 * a)
            back = 2 * math.sqrt(distance / a)
        else:
            time = distance = back = math.inf
        return PulseBound(impulse, name, unit, dv, self.command_per_impulse * peak, stop, time,
                          distance, back, pulse_time, self, peak)


@dataclass(frozen=True)
class PulseBound:
    """The causal bound of one pulse (module docstring): impulse P of the disturbance ``name``
    (``unit`` s: N m s for a torque on the pitch); speed_change dv (m/s) with the pitch held
    upright; hold_command: the wheel command (each wheel, the command unit) that holds it
    upright at the pulse's peak (above the torque limit, the pitch must give way during the
    pulse and dv is rougher); stop (the
    :class:`Stop` it brakes with); stop_time (s) and stop_distance (m) from dv to rest;
    return_time (s) back over that distance at the same deceleration; pulse_time (s, the
    pulse's centre); physics (the :class:`PulsePhysics` it came from)."""
    impulse: float
    name: str
    unit: str
    speed_change: float
    hold_command: float
    stop: Stop
    stop_time: float
    stop_distance: float
    return_time: float
    pulse_time: float
    physics: PulsePhysics
    peak: float = 0.0           # the pulse's peak value (the disturbance's unit)

    def refusal(self, command_unit: str = "") -> str | None:
        """Why no causal law under these limits keeps the robot up through this pulse, in words
        with the numbers and the largest peak that passes, or None when the bound finds no such
        reason (an estimate, as the bound): (1) at the peak, the part of the pulse's torque on
        the pitch that the wheel commands at their limit cannot hold is more than the robot's
        largest gravity torque, so not even a lean holds it; (2) the speed the pulse forces,
        held upright, asks more than the limit of the speed-dependent input terms alone (a
        motor's back-EMF at that speed), so the wheel torque can no longer change sign."""
        ph, unit = self.physics, f" {command_unit}".rstrip()
        torque, hold = abs(self.peak * ph.pitch_per_unit), abs(self.hold_command)
        unheld = torque * (1.0 - ph.torque_limit / hold) if hold > 0 else 0.0
        speed = abs(ph.command_per_speed * self.speed_change)
        # both grow in proportion to the peak: the largest peak that passes both
        largest = abs(self.peak) * min(
            (ph.torque_limit / hold + ph.largest_gravity / torque) if hold > 0 < torque else math.inf,
            ph.torque_limit / speed if speed > 0 else math.inf)
        passes = f"; a pulse of up to {largest:.3g} {self.unit} passes this check".rstrip()
        if unheld > ph.largest_gravity:
            return (f"at its peak the pulse puts {torque:.4g} N m on the pitch; holding it "
                    f"upright takes {hold:.4g}{unit} per wheel (limit {ph.torque_limit:g}"
                    f"{unit}), and the {unheld:.4g} N m the limit leaves over is more than the "
                    f"robot's largest gravity torque, {ph.largest_gravity:.4g} N m{passes}")
        if speed > ph.torque_limit:
            return (f"held upright, the pulse forces {abs(self.speed_change):.4g} m/s, where the "
                    f"speed-dependent input terms (back-EMF, friction) alone take {speed:.4g}"
                    f"{unit} of the {ph.torque_limit:g}{unit} limit, so the wheel torque can no "
                    f"longer change sign to balance{passes}")
        return None

    @property
    def back_at(self) -> float:
        """The earliest time (s) the base is back at rest where it was: pulse_time + stop_time
        + return_time."""
        return self.pulse_time + self.stop_time + self.return_time

    def as_dict(self) -> dict:
        s = self.stop
        return {"disturbance": self.name, "impulse": self.impulse,
                "impulse_unit": f"{self.unit} s".strip(),
                "speed_change_m_per_s": self.speed_change,
                "speed_per_impulse": self.physics.speed_per_impulse,
                "hold_command": self.hold_command,
                "lean_rad": s.lean, "deceleration_m_per_s2": s.deceleration,
                "wheel_command": s.command, "torque_limited": s.torque_limited,
                "stop_time_s": self.stop_time, "stop_distance_m": self.stop_distance,
                "return_time_s": self.return_time, "back_at_s": self.back_at,
                "pitch_ref_limit_rad": self.physics.clamp,
                "torque_limit": self.physics.torque_limit}


def _straight_line(model: Model, channel: int):
    """(pitch) -> (M_s (2 x 2), b_s (2), d_s (2), G_s (2)) at that pitch, the other coordinates
    0 and the rates 0, nominal parameters: the model on the straight line (module docstring),
    as a numpy function."""
    import sympy as sp
    spec = model.spec
    s = spec.structure
    n, R = s.n, spec.wheel_radius_in(spec.p)
    T = sp.zeros(n, 2)
    for wheel in {s.left, s.right}:
        T[wheel, 0] = 1 / R
    T[s.pitch, 1] = 1
    Q = model.generalized_forces
    B = Q.jacobian(spec.u) if spec.u else sp.zeros(n, 0)
    both = sp.Matrix(s.input_map @ np.ones(2))
    at = {**{q: 0 for q in spec.q if q != spec.q[s.pitch]}, **{v: 0 for v in spec.qd},
          **{u: 0 for u in spec.u}, **{p: value for p, value in
                                       zip(spec.p, (p.value for p in spec.parameters))}}
    parts = [T.T * model.mass_matrix * T, T.T * B * both,
             T.T * model.disturbance_matrix[:, channel], T.T * (model.gravity_vector - Q)]
    pitch = spec.q[s.pitch]
    f = sp.lambdify(pitch, [m.subs(at) for m in parts], "numpy")

    def at_pitch(a):
        Ms, bs, ds, Gs = (np.array(m, dtype=float) for m in f(float(a)))
        return Ms, bs.ravel(), ds.ravel(), Gs.ravel()
    return at_pitch


def _held(Ms, bs, rhs):
    """(x'', tau) with the pitch's acceleration zero: M_s[:, 0] x'' = b_s tau + rhs."""
    A = np.array([[Ms[0, 0], -bs[0]], [Ms[1, 0], -bs[1]]])
    if abs(np.linalg.det(A)) <= 1e-12 * max(1.0, np.abs(A).max()) ** 2:
        raise TwsbError("the causal pulse bound: the wheel commands cannot hold the pitch of "
                        "this robot (its straight-line model is singular)")
    accel, command = np.linalg.solve(A, rhs)
    return float(accel), float(command)


def _brake(at_pitch, moving: float, clamp: float, limit: float) -> Stop:
    """The fastest steady deceleration of a base moving with sign ``moving``, leaning at most
    ``clamp`` rad with |command| <= ``limit``."""
    def steady(lean):
        Ms, bs, _, Gs = at_pitch(lean)
        return _held(Ms, bs, -Gs)
    side = None
    for sign in (1.0, -1.0):
        accel, _ = steady(sign * clamp)
        if accel * moving < 0:
            side = sign
    if side is None or clamp <= 0:
        return Stop(0.0, 0.0, 0.0, False)
    accel, command = steady(side * clamp)
    if abs(command) <= limit:
        return Stop(side * clamp, abs(accel), command, False)
    low, high = 0.0, 1.0           # fractions of the clamp: feasible, infeasible
    for _ in range(60):
        middle = (low + high) / 2
        if abs(steady(side * clamp * middle)[1]) <= limit:
            low = middle
        else:
            high = middle
    accel, command = steady(side * clamp * low)
    return Stop(side * clamp * low, abs(accel), command, True)


def pulse_physics(model: Model, channel: int, clamp: float, torque_limit: float) -> PulsePhysics:
    """The :class:`PulsePhysics` of ``model`` for a pulse on disturbance ``channel`` (its index
    in xi), with the pitch reference clamped to ``clamp`` rad and each wheel command to
    ``torque_limit`` (the command unit): the module docstring's computation, from M, B, B_xi, G
    and Q at the nominal parameters (SymPy)."""
    at_pitch = _straight_line(model, channel)
    Ms, bs, ds, _ = at_pitch(0.0)
    speed, command = _held(Ms, bs, ds)
    gravity = max(abs(at_pitch(a)[3][1]) for a in np.linspace(-math.pi / 2, math.pi / 2, 181))
    return PulsePhysics(speed, command, _brake(at_pitch, 1.0, clamp, torque_limit),
                        _brake(at_pitch, -1.0, clamp, torque_limit), float(clamp),
                        float(torque_limit), float(ds[1]), float(gravity),
                        _command_per_speed(model, bs))


def _command_per_speed(model: Model, bs) -> float:
    """The wheel command (each wheel) that cancels, on the straight line's wheel row, the input
    terms that grow with the base's speed (d Q / d v at rest: back-EMF, friction), per m/s."""
    import sympy as sp
    spec = model.spec
    s = spec.structure
    R = spec.wheel_radius_in(spec.p)
    Q = model.generalized_forces
    rest = {**{q: 0 for q in spec.q}, **{v: 0 for v in spec.qd}, **{u: 0 for u in spec.u},
            **{p: value for p, value in zip(spec.p, (p.value for p in spec.parameters))}}
    # d/dv of the wheel row of T' Q with both wheel rates v / R: the wheel slots' rows and columns
    wheels = sorted({s.left, s.right})
    slope = sum(sp.diff(Q[i], spec.qd[j]) for i in wheels for j in wheels) / R ** 2
    slope = float(slope.subs(rest))
    return 0.0 if bs[0] == 0 else abs(slope / bs[0])


def loop_pulse_physics(loop: ClosedLoop, channel: int) -> PulsePhysics:
    """:func:`pulse_physics` of a closed loop's robot under its controller's pitch_ref_limit and
    torque_limit, kept in the cache: a loop loaded from its image derives its model only when
    the cache does not hold the answer."""
    from ..version import __version__
    from .loop import IMAGE_SOURCES
    c = loop.controller
    parts = (loop.spec.digest, __version__, channel, repr(float(c.pitch_ref_limit)),
             repr(float(c.torque_limit)), *cache.sources(*IMAGE_SOURCES, __name__))
    return cache.remember("pulse_physics", parts, lambda: pulse_physics(
        loop.model, channel, c.pitch_ref_limit, c.torque_limit))


def pulse_bound(loop: ClosedLoop, scenario: Scenario, amplitude: float | None = None):
    """The :class:`PulseBound` of ``scenario``'s pulse (amplitude ``amplitude``, default the
    scenario's) on ``loop``'s robot under its controller's limits; None when the scenario has
    no pulse (not case 2, or a step, whose impulse grows without end)."""
    if scenario.case != "2" or scenario.disturbance_shape != "gaussian":
        return None
    channel = loop.channel(scenario)
    if amplitude is None:
        amplitude = loop.pulse_amplitude(scenario)
    physics = loop_pulse_physics(loop, channel)
    d = loop.spec.disturbances[channel]
    return physics.bound(pulse_impulse(scenario, amplitude), d.unit, scenario.pulse_centre,
                         amplitude, d.name)


@dataclass(frozen=True)
class PulseSweep:
    """Laws run on many amplitudes of one scenario's pulse: amplitudes (of the disturbance
    ``name``, in its unit ``unit``); runs {law: arrays over the amplitudes, as :func:`sweep_runs` gives them};
    bounds: the :class:`PulseBound` of each amplitude (None where the pulse has none)."""
    amplitudes: np.ndarray
    name: str
    unit: str
    runs: dict
    bounds: list


def sweep_runs(loop: ClosedLoop, scenario: Scenario, amplitudes, threads: int = 2) -> dict:
    """``loop`` on ``scenario`` with each pulse amplitude of ``amplitudes`` (the disturbance's
    unit), one batch of runs (ClosedLoop.batch, the pulse scaled run by run). Returns arrays
    over the amplitudes: verdict (str), settling_time (s after the transient, NaN unless
    settled), transient_end (s), fall_time (s, NaN unless fell), limit_cycle.channel and the
    limit_cycle.* figures of metrics.CYCLE_KEYS, max_abs_pitch (rad), position.rmse (m)."""
    unit = dataclasses.replace(scenario, pulse_amplitude=1.0)
    out = loop.batch(unit, xi_scales=np.asarray(amplitudes, float), threads=threads)
    from .metrics import CYCLE_KEYS
    keys = ("verdict", "settling_time", "transient_end", "fall_time", "limit_cycle.channel",
            *(f"limit_cycle.{k}" for k in CYCLE_KEYS), "max_abs_pitch", "position.rmse")
    return {key: out[key] for key in keys}


def require_survivable(loop: ClosedLoop, scenario: Scenario, what: str = "") -> None:
    """TwsbError (one line, with the numbers) when ``scenario``'s pulse is one no causal law
    under ``loop``'s limits keeps its robot up through (:meth:`PulseBound.refusal`), so that a
    command refuses it before any run instead of blaming the gains; ``what`` names the scenario
    ("case 2", a file's stem)."""
    bound = pulse_bound(loop, scenario)
    reason = None if bound is None else bound.refusal(loop.spec.command_unit)
    if reason:
        name = Path(loop.spec.path).name if loop.spec.path else loop.spec.name
        raise TwsbError(f"{what or 'case ' + scenario.case}: {loop.pulse_label(scenario)} is more "
                        f"than {name} can survive: {reason} (--pulse-amplitude; docs/scenarios.md, "
                        "\"Case 2 on another robot\")")


def require_pulse(scenario: Scenario) -> Scenario:
    """``scenario``, refused (TwsbError naming --sweep-pulse) when it has no pulse to sweep."""
    if scenario.case != "2":
        raise TwsbError("--sweep-pulse needs a pulse: --case 2, or a scenario file with a "
                        "[disturbance]")
    return scenario


def sweep_pulse(loops: dict, scenario: Scenario, amplitudes, threads: int = 2) -> PulseSweep:
    """Each law's loop of ``loops`` ({law: ClosedLoop}) on ``scenario`` with each amplitude of
    ``amplitudes`` (:func:`sweep_runs`), and the causal bound of each amplitude under the first
    loop's limits. TwsbError when the scenario has no pulse (not case 2)."""
    require_pulse(scenario)
    amplitudes = np.asarray(amplitudes, float)
    first = next(iter(loops.values()))
    d = first.spec.disturbances[first.channel(scenario)]
    return PulseSweep(amplitudes, d.name, d.unit,
                      {law: sweep_runs(loop, scenario, amplitudes, threads)
                       for law, loop in loops.items()},
                      [pulse_bound(first, scenario, float(a)) for a in amplitudes])
