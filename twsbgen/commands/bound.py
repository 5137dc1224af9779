"""`twsbgen bound`: the optimal-control lower bound on the tune objective, and each law's distance."""

from __future__ import annotations

import math

import click

from . import ROBOT, controller_option, default_out, out_option

PRINTED_PULSE = 23 * math.pi / 180   # N m: case 2's amplitude as the paper prints it


@click.command()
@ROBOT
@controller_option()
@click.option("--case", "case", type=click.Choice(["1", "2"]), default="1", show_default=True,
              help="1: the jerk-limited move; 2: the same with the pitch pulse at 3 s, known in advance.")
@click.option("--duration", type=float, default=10.0, show_default=True, help="Horizon (s).")
@click.option("--pulse-amplitude", type=float, default=PRINTED_PULSE, show_default=True,
              help="Case 2 pulse amplitude (N m; default 23 pi/180 as printed).")
@click.option("--laws", default="pd,npd,anpd", show_default=True, help="Laws to compare with the bound.")
@click.option("--max-iter", type=int, default=1000, show_default=True, help="ipopt iteration limit.")
@out_option("Output folder (default: out/<robot name>/bound/).")
def bound(robot, controller, case, duration, pulse_amplitude, laws, max_iter, out):
    """The best any controller could do on case 1 or 2 of ROBOT.toml under --controller's limits.

    Solves the scenario as an optimal-control problem (CasADi Opti + ipopt, direct multiple
    shooting, torques held over each control period, the same RK4 plant, |torque| <= torque_limit,
    |pitch| <= fall_limit, the disturbance known in advance), minimising the tune objective, warm
    started from each law's own run. Writes OUT/bound.json and OUT/comparison.md with each law's
    objective and its distance from the bound. See docs/analysis.md.
    """
    import numpy as np

    from ..analysis.run import simulate_states
    from ..analysis.report import to_json
    from ..bound import optimal_bound
    from ..errors import TwsbError
    from ..model import derive
    from ..reports.document import Doc
    from ..reports.folders import output_dir
    from ..simulate import ClosedLoop, Scenario, objective
    from ..spec import load_controller, load_robot

    if not (math.isfinite(duration) and duration > 0):
        raise TwsbError(f"--duration must be a positive number of seconds, got {duration}")
    if not math.isfinite(pulse_amplitude):
        raise TwsbError(f"--pulse-amplitude must be a finite number, got {pulse_amplitude}")
    if max_iter < 1:
        raise TwsbError(f"--max-iter must be >= 1, got {max_iter}")
    names = [v.strip() for v in laws.split(",") if v.strip()]
    for law in names or [""]:
        if law not in ("pd", "npd", "anpd"):
            raise TwsbError(f"--laws: unknown law '{law}' (choose pd, npd, anpd)")
    spec = load_robot(robot)
    c = load_controller(controller)
    model = derive(spec)
    scenario = Scenario(case=case, duration=duration,
                        pulse_amplitude=pulse_amplitude if case == "2" else None)
    rows, starts = {}, []
    for law in names:
        res, X, _, _ = simulate_states(ClosedLoop(model, c.replace(law=law)), scenario)
        rows[law] = {"objective": objective(res), "fallen": res.metrics["fallen"]}
        if not res.metrics["fallen"]:
            starts.append((law, X, np.vstack([res.torque_left, res.torque_right]).T))
    b = optimal_bound(model, c, scenario, starts, max_iter=max_iter)
    out = default_out(out, spec, "bound")
    data = {"case": case, "duration_s": duration, "pulse_amplitude_N_m": scenario.pulse_amplitude,
            "bound": b.as_dict(), "laws": rows}
    doc = Doc()
    doc.h(1, f"Optimal-control bound, case {case}, {Doc.code(spec.name)} with {Doc.code(c.path.name)}")
    verdict = ("ipopt converged" if b.success else Doc.bad(f"ipopt did not converge ({b.status})")
               + ": the value below is not a bound")
    doc.p(f"Objective: sum over the samples of (x_ref − x)² + pitch² (the tune objective). "
          f"{verdict}; {b.iterations} iterations, {b.solve_time:.1f} s. The optimum is a lower "
          "bound for every causal controller that keeps |torque| ≤ "
          f"{c.torque_limit:g} and |pitch| ≤ {c.fall_limit:g} rad, to the extent ipopt's local "
          "optimum is global (it was started from each law's own run; the least value is kept).")
    table = [["optimal (bound)", f"{b.objective:.6g}", "0", "1"]]
    for law, r in rows.items():
        gap = r["objective"] - b.objective
        table.append([law.upper() + (" (fell)" if r["fallen"] else ""), f"{r['objective']:.6g}",
                      f"{gap:.6g}", f"{r['objective'] / b.objective:.3g}" if b.objective > 0 else "-"])
        r["distance"] = gap
    doc.table(["controller", "objective", "distance from the bound", "ratio"], table)
    with output_dir(out) as tmp:
        (tmp / "bound.json").write_text(to_json(data))
        (tmp / "comparison.md").write_text(doc.markdown())
    click.echo(f"  bound (case {case}): {b.objective:.6g} ({b.status}, {b.iterations} iterations, "
               f"{b.solve_time:.1f} s)")
    for law, r in rows.items():
        click.echo(f"  {law:5s} {r['objective']:.6g} (distance {r['distance']:.6g})")
    click.echo(f"wrote {out / 'comparison.md'} and {out / 'bound.json'}")
