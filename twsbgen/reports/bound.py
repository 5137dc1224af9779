"""What `twsbgen bound` writes and prints: the optimal-control bound's table (objective and each
law's distance from it) and its JSON, shared by `twsbgen bound` and `twsbgen simulate --compare
...,optimal`, and the causal bound of a pulse (:func:`add_pulse_bound`, :func:`pulse_bound_line`),
shared by `twsbgen bound --case 2` and `twsbgen simulate` on a pulse; :func:`write_bound` writes
bound's folder (bound.json, comparison.md) and :func:`summary_lines` are what it prints.

The optimal bound knows the disturbance in advance (preview); the causal bound does not. The
bounds themselves are :mod:`twsbgen.bound` (the optimal-control problem and the laws' warm
starts) and :mod:`twsbgen.simulate.pulses` (the causal bound of a pulse), the use case
:mod:`twsbgen.app.bound`, the click shell :mod:`twsbgen.commands.bound`.
"""

from __future__ import annotations

from ..laws import LAWS
from .document import Doc

__all__ = ["OPTIMAL", "OPTIMAL_TITLE", "PULSE_TITLE", "bound_data", "add_bound", "bound_lines",
           "add_pulse_bound", "pulse_bound_line", "not_converged_line", "write_bound", "summary_lines"]

#: the name that asks `simulate --compare` for the bound's row
OPTIMAL = "optimal"
#: the sections' titles: the optimal bound knows the disturbance in advance, the causal one not
OPTIMAL_TITLE = "Optimal-control bound (with preview: the disturbance known in advance)"
PULSE_TITLE = "Causal pulse bound (no preview)"


def bound_data(bound, rows: dict) -> dict:
    """bound.json's "bound" and "laws" entries; adds each law's "distance" (its objective less
    the bound's) to ``rows``."""
    for r in rows.values():
        r["distance"] = r["objective"] - bound.objective
    return {"bound": bound.as_dict(), "laws": rows}


def add_bound(doc: Doc, bound, rows: dict, controller, name=None):
    """The bound's paragraph and table ("optimal (bound)", then each law: objective, distance
    from the bound, ratio) in ``doc``; rows as :func:`twsbgen.bound.law_runs` gives them;
    name(law): a law's display name (default: its registry label)."""
    name = name or (lambda law: LAWS[law].label if law in LAWS else law.upper())
    verdict = ("ipopt converged" if bound.success else
               Doc.bad(f"ipopt did not converge ({bound.status.replace('_', ' ')})")
               + ": the value below is not a bound")
    doc.p(f"Objective: sum over the samples of (x_ref − x)² + pitch² (the tune objective). "
          f"{verdict}; {bound.iterations} iterations, {bound.solve_time:.1f} s. The optimum is a "
          "lower bound for every causal controller that keeps each input within ±"
          f"{bound.torque_limit:g} {bound.input_unit} and |pitch| ≤ {bound.fall_limit:g} rad, to the "
          "extent ipopt's local optimum is global (it was started from each law's own run that "
          "stayed up; the least value is kept). It has preview: it knows the disturbance in "
          "advance and may lean before it comes, which no causal law can; it keeps no "
          "pitch-reference clamp. On a pulse, the causal pulse bound is the yardstick of a law "
          "that does not know it.")
    table = [["optimal (bound)", f"{bound.objective:.6g}", "0", "1"]]
    for law, r in rows.items():
        ratio = f"{r['objective'] / bound.objective:.3g}" if bound.objective > 0 else "-"
        table.append([name(law) + (" (fell)" if r["fallen"] else ""),
                      f"{r['objective']:.6g}", f"{r['objective'] - bound.objective:.6g}", ratio])
    doc.table(["controller", "objective", "distance from the bound", "ratio"], table)


def bound_lines(bound, rows: dict, label="bound"):
    """The CLI's summary lines: the bound, then each law's objective and distance."""
    yield (f"  {label}: {bound.objective:.6g} (with preview of the disturbance; inputs within "
           f"±{bound.torque_limit:g} {bound.input_unit}; {bound.status}, "
           f"{bound.iterations} iterations, {bound.solve_time:.1f} s)")
    for law, r in rows.items():
        yield f"  {law:5s} {r['objective']:.6g} (distance {r['objective'] - bound.objective:.6g})"


def not_converged_line(bound) -> str:
    """The one line on stderr when ipopt did not converge (any status ipopt or CasADi gives)."""
    return (f"twsbgen: bound: ipopt did not converge ({bound.status}, {bound.iterations} "
            "iterations): the value is not a bound (raise --max-iter)")


def add_pulse_bound(doc: Doc, pulse):
    """The causal pulse bound's paragraph and table in ``doc`` (``pulse``: a
    twsbgen.simulate.PulseBound, the title is the caller's)."""
    s, physics = pulse.stop, pulse.physics
    unit = pulse.unit or "unit"
    of = f" of {pulse.name}" if pulse.name else ""
    lean = (f"{s.lean:.3g} rad, short of the pitch-reference clamp ({physics.clamp:g} rad) "
            f"where the wheel command reaches its limit" if s.torque_limited else
            f"{s.lean:.3g} rad (the pitch-reference clamp)")
    beyond = ("; beyond it the pitch gives way during the pulse and Δv is rougher"
              if abs(pulse.hold_command) > physics.torque_limit else "")
    doc.p("What physics asks of any law that does not know the pulse in advance, from the "
          "model (twsbgen.simulate.pulses, docs/analysis.md): held upright through the pulse, "
          "its impulse P (the integral of the disturbance) changes the base's speed by "
          "Δv = k P (k from the mass matrix and the input maps at upright); the fastest steady "
          "stop from Δv leans as far as the pitch-reference clamp and the torque limit allow. "
          "An estimate: the pitch stays near upright during the pulse, the time to swing the "
          "body from one lean to the other is not counted.")
    doc.table(["quantity", "value"], [
        [f"impulse P{of}", f"{pulse.impulse:.4g} {unit} s"],
        ["forced speed change Δv", f"{pulse.speed_change:.4g} m/s "
                                   f"(k = {physics.speed_per_impulse:.4g} m/s per {unit} s{of})"],
        ["wheel command holding it upright", f"{pulse.hold_command:.3g} each at the pulse's peak "
                                             f"(limit {physics.torque_limit:g}{beyond})"],
        ["lean of the fastest stop", lean],
        ["steady deceleration", f"{s.deceleration:.4g} m/s² (wheel command {s.command:.3g} each, "
                                f"limit {physics.torque_limit:g})"],
        ["shortest stop", f"{pulse.stop_time:.3g} s over {pulse.stop_distance:.3g} m"],
        ["back where it was", f"{pulse.return_time:.3g} s later: at rest there from "
                              f"t = {pulse.back_at:.3g} s at the soonest"],
    ])


def pulse_bound_line(pulse) -> str:
    """The causal pulse bound in one line (what simulate and bound print)."""
    s = pulse.stop
    where = "where the torque limit allows" if s.torque_limited else "at the clamp"
    of = f" of {pulse.name}" if pulse.name else ""
    return (f"  causal pulse bound (no preview): {pulse.impulse:.4g} {pulse.unit} s{of} forces "
            f"{pulse.speed_change:.4g} m/s; the shortest stop, leaning {s.lean:.3g} rad {where} "
            f"({s.deceleration:.3g} m/s^2), takes {pulse.stop_time:.3g} s over "
            f"{pulse.stop_distance:.3g} m; back where it was from t = {pulse.back_at:.3g} s")


def write_bound(result, out):
    """bound's folder for an app.bound.BoundResult, all or nothing: bound.json (the case, the
    horizon in s, the pulse amplitude, the bound and each law's objective and distance, the
    causal pulse bound in case 2) and comparison.md (the bound's table, the causal bound)."""
    from ..jsonable import to_json
    from .folders import output_dir
    spec, c, b, case = result.spec, result.controller, result.bound, result.scenario.case
    data = {"case": case, "duration_s": result.scenario.duration,
            "pulse_amplitude_N_m": result.scenario.pulse_amplitude, **bound_data(b, result.rows)}
    if result.pulse_bound is not None:
        data["causal_pulse_bound"] = result.pulse_bound.as_dict()
    doc = Doc()
    doc.h(1, f"Bounds, case {case}, {Doc.code(spec.name)} with {Doc.code(c.path.name)}")
    doc.h(2, OPTIMAL_TITLE)
    add_bound(doc, b, result.rows, c)
    if result.pulse_bound is not None:
        doc.h(2, PULSE_TITLE)
        add_pulse_bound(doc, result.pulse_bound)
    with output_dir(out) as tmp:
        (tmp / "bound.json").write_text(to_json(data))
        (tmp / "comparison.md").write_text(doc.markdown())


def summary_lines(result):
    """What `twsbgen bound` prints: the bound, then each law's objective and distance, then the
    causal pulse bound in case 2."""
    yield from bound_lines(result.bound, result.rows, f"bound (case {result.scenario.case})")
    if result.pulse_bound is not None:
        yield pulse_bound_line(result.pulse_bound)
