"""`twsbgen bound`: the click shell over :func:`twsbgen.app.bound.bound` (the optimal-control
lower bound on the tune objective, and each law's distance)."""

from __future__ import annotations

import math

import click

from . import ROBOT, controller_option, default_out, law_names, out_option

__all__ = ["PRINTED_PULSE", "bound"]

PRINTED_PULSE = 23 * math.pi / 180   # N m: case 2's amplitude as the paper prints it


@click.command()
@ROBOT
@controller_option()
@click.option("--case", "case", type=click.Choice(["1", "2"]), default="1", show_default=True,
              help="1: the jerk-limited move; 2: the same with the pitch pulse at 3 s, known in advance.")
@click.option("--duration", type=float, default=10.0, show_default=True, help="Horizon (s).")
@click.option("--pulse-amplitude", type=float, default=PRINTED_PULSE, show_default=True,
              help="Case 2 pulse amplitude (N m; default 23 pi/180 as printed).")
@click.option("--laws", default="pd,npd,anpd", show_default=True,
              help=f"Laws to compare with the bound ({law_names()}).")
@click.option("--max-iter", type=int, default=1000, show_default=True, help="ipopt iteration limit.")
@out_option("Output folder (default: out/<robot name>/bound/).")
def bound(robot, controller, case, duration, pulse_amplitude, laws, max_iter, out):
    """The best any controller could do on case 1 or 2 of ROBOT.toml under --controller's limits.

    Solves the scenario as an optimal-control problem (CasADi + ipopt, direct multiple shooting,
    torques held over each control period, the same RK4 plant, |torque| <= torque_limit,
    |pitch| <= fall_limit), minimising the tune objective, warm started from each law's own run
    that stayed up; ipopt's derivatives are compiled to C once per robot (cached). This bound
    has preview: it knows the disturbance in advance. In case 2 the causal pulse bound is printed
    beside it (no preview: the speed change the pulse forces and the shortest stop under the
    pitch-reference clamp and the torque limit, from the model). Writes OUT/bound.json and
    OUT/comparison.md with each law's objective and its distance from the bound. `simulate
    --compare pd,npd,anpd,optimal` adds the same row to its comparison. When ipopt does not
    converge (e.g. within --max-iter), the files say so and the command exits with status 1.
    See docs/analysis.md.
    """
    from ..app.bound import BoundOptions, bound as run
    from ..errors import TwsbError
    from ..reports.bound import not_converged_line, summary_lines
    from ..scenarios import preset
    from ..spec import load_controller, load_robot

    if not (math.isfinite(duration) and duration > 0):
        raise TwsbError(f"--duration must be a positive number of seconds, got {duration}")
    if not math.isfinite(pulse_amplitude):
        raise TwsbError(f"--pulse-amplitude must be a finite number, got {pulse_amplitude}")
    options = BoundOptions(tuple(v.strip() for v in laws.split(",") if v.strip()), max_iter)
    spec, c = load_robot(robot), load_controller(controller)
    scenario = preset(case, duration=duration,
                      pulse_amplitude=pulse_amplitude if case == "2" else None)
    out = default_out(out, spec, "bound")
    result = run(spec, c, scenario, options, out)
    for line in summary_lines(result):
        click.echo(line)
    click.echo(f"wrote {out / 'comparison.md'} and {out / 'bound.json'}")
    if not result.bound.success:
        import sys
        click.echo(not_converged_line(result.bound), err=True)
        sys.exit(1)   # the report says so too; not click's Exit (it would lose the status)
