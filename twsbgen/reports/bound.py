"""What `twsbgen bound` writes and prints: the optimal-control bound's table (objective and each
law's distance from it) and its JSON, shared by `twsbgen bound` and `twsbgen simulate --compare
...,optimal`; :func:`write_bound` writes bound's folder (bound.json, comparison.md) and
:func:`summary_lines` are what it prints.

The bound itself (the optimal-control problem and the laws' warm starts) is :mod:`twsbgen.bound`,
the use case :mod:`twsbgen.app.bound`, the click shell :mod:`twsbgen.commands.bound`.
"""

from __future__ import annotations

from ..laws import LAWS
from .document import Doc

__all__ = ["OPTIMAL", "bound_data", "add_bound", "bound_lines", "write_bound", "summary_lines"]

#: the name that asks `simulate --compare` for the bound's row
OPTIMAL = "optimal"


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
               Doc.bad(f"ipopt did not converge ({bound.status})")
               + ": the value below is not a bound")
    doc.p(f"Objective: sum over the samples of (x_ref − x)² + pitch² (the tune objective). "
          f"{verdict}; {bound.iterations} iterations, {bound.solve_time:.1f} s. The optimum is a "
          "lower bound for every causal controller that keeps |torque| ≤ "
          f"{controller.torque_limit:g} and |pitch| ≤ {controller.fall_limit:g} rad with the "
          "disturbance known in advance, to the extent ipopt's local optimum is global (it was "
          "started from each law's own run that stayed up; the least value is kept).")
    table = [["optimal (bound)", f"{bound.objective:.6g}", "0", "1"]]
    for law, r in rows.items():
        ratio = f"{r['objective'] / bound.objective:.3g}" if bound.objective > 0 else "-"
        table.append([name(law) + (" (fell)" if r["fallen"] else ""),
                      f"{r['objective']:.6g}", f"{r['objective'] - bound.objective:.6g}", ratio])
    doc.table(["controller", "objective", "distance from the bound", "ratio"], table)


def bound_lines(bound, rows: dict, label="bound"):
    """The CLI's summary lines: the bound, then each law's objective and distance."""
    yield (f"  {label}: {bound.objective:.6g} ({bound.status}, {bound.iterations} iterations, "
           f"{bound.solve_time:.1f} s)")
    for law, r in rows.items():
        yield f"  {law:5s} {r['objective']:.6g} (distance {r['objective'] - bound.objective:.6g})"


def write_bound(result, out):
    """bound's folder for an app.bound.BoundResult, all or nothing: bound.json (the case, the
    horizon in s, the pulse amplitude, the bound and each law's objective and distance) and
    comparison.md (the bound's table)."""
    from ..jsonable import to_json
    from .folders import output_dir
    spec, c, b, case = result.spec, result.controller, result.bound, result.scenario.case
    data = {"case": case, "duration_s": result.scenario.duration,
            "pulse_amplitude_N_m": result.scenario.pulse_amplitude, **bound_data(b, result.rows)}
    doc = Doc()
    doc.h(1, f"Optimal-control bound, case {case}, {Doc.code(spec.name)} with "
             f"{Doc.code(c.path.name)}")
    add_bound(doc, b, result.rows, c)
    with output_dir(out) as tmp:
        (tmp / "bound.json").write_text(to_json(data))
        (tmp / "comparison.md").write_text(doc.markdown())


def summary_lines(result):
    """What `twsbgen bound` prints: the bound, then each law's objective and distance."""
    yield from bound_lines(result.bound, result.rows, f"bound (case {result.scenario.case})")
