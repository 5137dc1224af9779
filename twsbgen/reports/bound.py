"""The optimal-control bound in a report: each law's run as a warm start, the bound's table
(objective and each law's distance from it) and its JSON, shared by `twsbgen bound` and
`twsbgen simulate --compare ...,optimal`."""

from __future__ import annotations

import numpy as np

from ..laws import LAWS
from .document import Doc

__all__ = ["OPTIMAL", "law_runs", "bound_data", "add_bound", "bound_lines"]

#: the name that asks `simulate --compare` for the bound's row
OPTIMAL = "optimal"


def law_runs(model, controllers: dict, scenario):
    """Each law's run of ``scenario``: ({law: {"objective", "fallen"}}, warm starts).

    controllers: {law: ControllerSpec}. The starts, (law, X (N x 2n), U (N x m)), are the runs
    that stayed up: a fallen run breaks the bound's pitch limit and is a poor start.
    """
    from ..analysis.run import simulate_states
    from ..simulate import ClosedLoop, objective
    rows, starts = {}, []
    for law, c in controllers.items():
        res, X, _, _ = simulate_states(ClosedLoop(model, c), scenario)
        rows[law] = {"objective": objective(res), "fallen": bool(res.metrics["fallen"])}
        if not res.metrics["fallen"]:
            starts.append((law, X, np.vstack([res.torque_left, res.torque_right]).T))
    return rows, starts


def bound_data(bound, rows: dict) -> dict:
    """bound.json's "bound" and "laws" entries; adds each law's "distance" (its objective less
    the bound's) to ``rows``."""
    for r in rows.values():
        r["distance"] = r["objective"] - bound.objective
    return {"bound": bound.as_dict(), "laws": rows}


def add_bound(doc: Doc, bound, rows: dict, controller, name=None):
    """The bound's paragraph and table ("optimal (bound)", then each law: objective, distance
    from the bound, ratio) in ``doc``; rows as :func:`law_runs` gives them; name(law): a law's
    display name (default: its registry label)."""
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
