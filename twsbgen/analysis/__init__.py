"""Linearised analysis at the upright equilibrium, gain design on the linearisation, and the
Lyapunov conditions of the paper's Theorem 1 (`twsbgen analyze`; docs/analysis.md).

States of the full linearisation: x = [q, q'] of the robot description; inputs u.
The cascade of controllers.py sees the reduced state z = [x, v, pitch, pitch_rate] (m, m/s,
rad, rad/s) and one common wheel command (each wheel gets half), so a linear state feedback
u = k . z maps one-to-one onto PD gains: kp2 = k_pitch, kd2 = k_rate, kp1 = k_x / kp2,
kd1 = k_v / kp2 (all SI; see docs/controller.md).

Sign conventions: a law's linear form is written u = K x (torques, robot input units); the LQR
of python-control is written u = -K z. Continuous poles are in rad/s; discrete poles are the
eigenvalues of the sampled loop at the control period (zero-order hold, the command computed at
the sample and held, as simulate.ClosedLoop runs it).

Modules, one stage each: :mod:`.linear` (linearisation, reduction, controllability),
:mod:`.poles`, :mod:`.feedback` (the linear form of a law, cascade gains), :mod:`.lqr`,
:mod:`.margins`, :mod:`.goals` (the runs that judge a law with no linear form),
:mod:`.locus` (ANPD beyond its band), :mod:`.lyapunov` (Theorem 1),
:mod:`.full_actuation` ((41) on the fully actuated variant, where (39) holds),
:mod:`.run` (:func:`analyse`, the whole analysis) and :mod:`.report` (the files `twsbgen
analyze` writes: its ``data``, ``sections`` and ``plots``). Every public name is re-exported here::

    from twsbgen.analysis import analyse, write_report
"""

from __future__ import annotations

from ..errors import TwsbError  # noqa: F401  (A.TwsbError: the error the stages raise)
from .feedback import (LawJacobian, LinearFeedback, anpd_gains_from_linear, band_gains,
                       cascade_form, cascade_gains_from_lqr, closed_loop_matrices,
                       compensation_gains, discrete_lqr, linear_feedback, measurement_map)
from .linear import (COMMON_INPUT, REDUCED_STATES, REDUCED_UNITS, Linearisation, controllability,
                     controllable_subspace, differential_matrices, discretise,
                     finite_difference_linearisation, linear_model, reduced_linearisation,
                     reduction, upright_linearisation)
from .goals import GOAL_DURATION, RunGoals, goal_scenarios, ranked_by_goals
from .locus import CHANNELS, anpd_locus, channel_errors
from .full_actuation import (INITIAL_TILT, TOLERANCE, FullyActuated, check_41,
                             full_actuation_check, fully_actuated, fully_actuated_run)
from .lqr import (LQRDesign, LQRWeights, controller_as, load_lqr_weights, lqr_controller,
                  lqr_design, parse_weights, state_feedback_loop)
from .lyapunov import (class_k_conditions, lyapunov_function, lyapunov_summary, lyapunov_trace,
                       positive_intervals, potential_closed_form)
from .margins import (GAIN_LIMIT, Loop, cascade_loops, disk_margins, disk_omega, float_from_json,
                      frequency_margins, frequency_response, gain_range, json_float, loop_margins,
                      lqr_loops, spurious_margins)
from .poles import (STABILITY_TOLERANCE, clean, is_stable, pole_list, pole_table, pole_text,
                    sorted_poles, stability_figure)
from .report import analysis_dict, analysis_doc, linear_dict, poles_dict, to_json, write_report
from .run import (LOOPS, Analysis, BandStability, analyse, default_controller, loop_label,
                  loops_of, own_loop, simulate_states)

__all__ = [
    # linear
    "REDUCED_STATES", "REDUCED_UNITS", "COMMON_INPUT", "upright_linearisation", "reduction",
    "reduced_linearisation", "discretise", "Linearisation", "finite_difference_linearisation",
    "linear_model", "controllable_subspace", "controllability", "differential_matrices",
    # poles
    "STABILITY_TOLERANCE", "clean", "sorted_poles", "pole_list", "pole_table", "pole_text", "is_stable",
    "stability_figure",
    # feedback
    "discrete_lqr", "cascade_gains_from_lqr", "compensation_gains", "anpd_gains_from_linear", "cascade_form", "LawJacobian",
    "LinearFeedback", "measurement_map", "linear_feedback", "band_gains", "closed_loop_matrices",
    # lqr
    "LQRDesign", "lqr_design", "LQRWeights", "load_lqr_weights", "parse_weights",
    "state_feedback_loop", "lqr_controller", "controller_as",
    # margins
    "GAIN_LIMIT", "Loop", "cascade_loops", "lqr_loops", "gain_range", "frequency_response",
    "frequency_margins", "disk_omega", "disk_margins", "loop_margins", "json_float",
    "float_from_json", "spurious_margins",
    # goals
    "GOAL_DURATION", "RunGoals", "goal_scenarios", "ranked_by_goals",
    # locus
    "CHANNELS", "anpd_locus", "channel_errors",
    # lyapunov
    "class_k_conditions", "potential_closed_form", "lyapunov_function", "lyapunov_trace",
    "positive_intervals", "lyapunov_summary",
    # full_actuation
    "TOLERANCE", "INITIAL_TILT", "FullyActuated", "fully_actuated", "fully_actuated_run",
    "check_41", "full_actuation_check",
    # run
    "LOOPS", "loops_of", "loop_label", "simulate_states", "default_controller", "own_loop", "Analysis", "analyse", "BandStability",
    # report
    "linear_dict", "poles_dict", "analysis_dict", "to_json", "analysis_doc", "write_report",
]
