"""The analysis as data: linear.json, poles.json and analysis.json as dicts, and their header.

:func:`linear_dict` (the upright linearisation), :func:`poles_dict` (open- and closed-loop
poles, continuous and sampled) and :func:`analysis_dict` (gains, margins, metrics, locus,
Lyapunov results): what `twsbgen analyze` writes as JSON (docs/analysis.md), every number
through jsonable. :func:`header` is every report file's generator header.
"""

from __future__ import annotations

import numpy as np

from ...jsonable import jsonable as _jsonable
from ...reports.folders import header_lines
from ..linear import COMMON_INPUT, REDUCED_STATES, REDUCED_UNITS
from ..poles import clean, pole_list
from ..run import Analysis

__all__ = ["header", "linear_dict", "poles_dict", "analysis_dict", "locus_extremes"]


def _matrix(M):
    return [[clean(v) for v in row] for row in np.atleast_2d(M)]


def header(a: Analysis, kind):
    inputs = [(a.model.spec.path.name, a.model.spec.digest)]
    if a.has_controller:
        inputs.append((a.controller.path.name, a.controller.digest))
    return header_lines(kind, inputs)


def _equilibrium(a: Analysis) -> dict:
    """The operating point the linearisation is taken at: the robot's trim (model.Trim)."""
    q, u = a.model.rest_point()
    return {"x": [float(v) for v in q] + [0.0] * len(q), "u": [float(v) for v in u]}


def linear_dict(a: Analysis) -> dict:
    """linear.json: the linearisation at the trim (upright for most robots), full and reduced,
    continuous and at the period."""
    lin = a.lin
    fd_A, fd_B = lin.finite_difference_error
    return {
        "generator": header(a, "upright linearisation"),
        "robot": a.model.spec.name, "period": lin.period,
        "equilibrium": _equilibrium(a),
        "state_names": lin.state_names, "input_names": lin.input_names,
        "A": _matrix(lin.A), "B": _matrix(lin.B), "Ad": _matrix(lin.Ad), "Bd": _matrix(lin.Bd),
        "reduced": {"state_names": list(REDUCED_STATES), "state_units": list(REDUCED_UNITS),
                    "input_names": [COMMON_INPUT],
                    "note": ("z = T x; the one input is half of u_common (u = S u_common)"
                             if lin.structure.inputs == 1 else
                             "z = T x; each wheel gets half of u_common (u = S u_common)"),
                    "T": _matrix(lin.T), "S": _matrix(lin.S),
                    "A": _matrix(lin.Ar), "B": _matrix(lin.Br),
                    "Ad": _matrix(lin.Ard), "Bd": _matrix(lin.Brd)},
        "finite_difference_check": {"method": "python-control linearize, forward differences, eps 1e-6",
                                    "max_abs_error_A": clean(fd_A), "max_abs_error_B": clean(fd_B)},
    }


def poles_dict(a: Analysis) -> dict:
    """poles.json: open- and closed-loop poles as [re, im], continuous and under "discrete"."""
    P = a.poles

    def group(d):
        return {k: (None if v is None else pole_list(v)) for k, v in d.items()}
    return {
        "generator": header(a, "poles"),
        "robot": a.model.spec.name, "period": a.lin.period,
        "closed_loop_state": "z = [x, v, pitch, pitch_rate] (+ int_x for an integral LQR), "
                             "common wheel command; closed_loop_full adds the differential "
                             "(heading) mode on the full state",
        "open_loop": pole_list(P["open_loop"]), "open_loop_reduced": pole_list(P["open_loop_reduced"]),
        "closed_loop": group(P["closed_loop"]), "closed_loop_full": group(P["closed_loop_full"]),
        "discrete": {"period": a.lin.period,
                     "open_loop": pole_list(P["discrete"]["open_loop"]),
                     "open_loop_reduced": pole_list(P["discrete"]["open_loop_reduced"]),
                     "closed_loop": group(P["discrete"]["closed_loop"]),
                     "closed_loop_full": group(P["discrete"]["closed_loop_full"])},
        "stable": a.stable,
    }


def analysis_dict(a: Analysis) -> dict:
    """analysis.json: gains, margins, metrics, locus and Lyapunov results (everything but trajectories)."""
    fb = {}
    for name, f in a.feedback.items():
        if f is not None:
            fb[name] = {"gains": f.gains, "K": f.K, "K_inputs": a.lin.S @ f.K,
                        "K_full": f.K_full, "outer": f.outer,
                        "inner": f.inner, "inner_ref": f.inner_ref, "cascade_si": f.cascade,
                        "acts_on_differential_mode": f.differential, "residual": f.residual}
    care, gain = a.lqr.riccati_residual
    locus = None
    if a.locus is not None:
        locus = {}
        for name, s in a.locus.items():
            worst, radius = locus_extremes(s)
            first = s["first_unstable"]
            locus[name] = {
                "error": s["error"],
                "from": s["magnitudes"][0], "to": s["magnitudes"][-1],
                "max_real_part": worst, "max_spectral_radius": radius,
                "first_unstable_at": None if first is None else s["magnitudes"][first],
                "gains": s["gains"] if name != "joint" else None}
    return _jsonable({
        "generator": header(a, "analysis"),
        "robot": a.model.spec.name,
        "controller": a.controller.path.name if a.has_controller else None,
        "law": a.controller.law if a.has_controller else None,
        "period": a.lin.period,
        "linearisation": {"finite_difference_error": a.lin.finite_difference_error,
                          "reduction_residual": a.lin.reduction_residual},
        "controllability": a.controllability,
        "feedback": fb,
        "anpd_band_equals_pd_with_band_gains": a.band_check,
        "lqr": {"weights": {"q": list(a.weights.q), "r": a.weights.r, "integral": a.weights.integral},
                "states": a.lqr.states, "K": a.lqr.K, "convention": "u_common = -K z",
                "K_inputs": a.lqr.K_inputs, "inputs": [i.name for i in a.model.spec.inputs],
                "inputs_convention": "u = -K_inputs z, on the robot's declared inputs",
                "riccati_residual": care, "gain_residual": gain, "cascade_si": a.lqr.cascade},
        "stable": a.stable, "own_loop": a.own, "own_loop_stable": a.own_stable,
        "requirement": a.requirement.as_dict(), "passes_require_stable": a.passes,
        "own_shortfalls": None if a.own is None else a.shortfalls(a.own),
        "margin_figures": a.figures,
        "unstable": a.unstable,
        "margins": a.margins,
        "metrics": a.metrics,
        "scenario_duration": a.duration,
        "max_errors": a.max_errors,
        "anpd_locus": locus,
        "structural_checks": [{"name": c.name, "holds": c.holds, "method": c.method,
                               "detail": c.detail} for c in a.model.checks],
        "class_k": [{"statement": s, "holds": h, "how": how} for s, h, how in a.class_k],
        "lyapunov": {case: v["summary"] for case, v in a.lyapunov.items()},
        "full_actuation": a.full_actuation,
    })


def locus_extremes(sweep):
    """The largest Re s and the largest |z| over a locus sweep (analysis.json and the report)."""
    return (max(float(np.max(p.real)) for p in sweep["poles"]),
            max(float(np.max(np.abs(q))) for q in sweep["discrete_poles"]))
