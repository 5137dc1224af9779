"""Closed-loop simulation of a control law on the derived plant, the paper's scenarios and metrics.

One module per job: ``scenario`` (a run's description and what it puts into the run: the
reference, case 2's push, the noise), ``loop`` (:class:`ClosedLoop`: law, guards and RK4 plant as
one CasADi function per period, whole runs, batches, its cached image), ``metrics`` (a run's
figures and the GA objective), ``ground`` (a fallen body stopped where it touches the floor) and ``verdicts`` (settled, in band, limit cycle, not settled,
fell), ``pulses`` (case 2's pulse seen whole: its causal bound from the model, a sweep of its
amplitude). This package re-exports their names, so ``from twsbgen.simulate import ClosedLoop``
reads from where it lives.
"""

from __future__ import annotations

from ..result import Result
from .ground import contact_index, grounded, grounded_states
from .loop import IMAGE_SOURCES, ClosedLoop
from .metrics import (CYCLE_KEYS, batch_metrics, flatten_metrics, metrics, metrics_and_squares, objective,
                      objectives, ranking_metrics)
from .pulses import (PulseBound, PulsePhysics, PulseSweep, Stop, loop_pulse_physics,
                     pulse_bound, pulse_physics, require_pulse, require_survivable, sweep_pulse,
                     sweep_runs)
from .scenario import (CASES, PRINTED_AMPLITUDE, PULSES, SHAPES, Scenario, disturbance_channel,
                       disturbance_input, measurement_noise, pulse_amplitude, pulse_at,
                       pulse_impulse, pulse_label, reference_of, require_runs, scenario_steps)
from .verdicts import (LIMIT_CYCLE_DECAY, LIMIT_CYCLE_FLOOR, LIMIT_CYCLE_FLOOR_POSITION,
                       LIMIT_CYCLE_HYSTERESIS, LIMIT_CYCLE_TURNS, QUIET_FRACTION, SETTLE_DWELL,
                       SETTLE_PITCH, SETTLE_POSITION, VERDICTS, classify, classify_magnitudes,
                       first_sample, limit_cycle_floor, oscillations, transient_end, verdict_text)

__all__ = ["CASES", "PULSES", "SHAPES", "PRINTED_AMPLITUDE", "SETTLE_PITCH", "SETTLE_POSITION",
           "LIMIT_CYCLE_FLOOR", "LIMIT_CYCLE_FLOOR_POSITION", "VERDICTS", "Scenario", "Result", "metrics",
           "classify", "transient_end", "verdict_text", "limit_cycle_floor", "ClosedLoop", "objective",
           "flatten_metrics",
           # the rest of the modules' names
           "SETTLE_DWELL", "LIMIT_CYCLE_HYSTERESIS", "LIMIT_CYCLE_TURNS", "LIMIT_CYCLE_DECAY",
           "QUIET_FRACTION", "CYCLE_KEYS", "oscillations", "classify_magnitudes", "batch_metrics", "metrics_and_squares",
           "ranking_metrics", "first_sample",
           "objectives", "reference_of", "pulse_amplitude", "pulse_at", "pulse_label",
           "disturbance_channel", "disturbance_input", "measurement_noise", "IMAGE_SOURCES",
           "pulse_impulse", "require_runs", "scenario_steps", "contact_index", "grounded",
           "grounded_states", "PulseBound", "PulsePhysics", "Stop", "pulse_physics",
           "loop_pulse_physics", "pulse_bound", "PulseSweep", "sweep_runs", "require_pulse",
           "require_survivable", "sweep_pulse"]
