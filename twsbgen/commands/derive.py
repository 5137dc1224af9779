"""`twsbgen derive`: the click shell over :func:`twsbgen.app.derive.derive`."""

from __future__ import annotations

import click

from . import ROBOT, default_out, out_option

__all__ = ["derive"]


@click.command()
@ROBOT
@out_option("Output folder (default: out/<robot name>/derive/).")
def derive(robot, out):
    """Derive the Euler-Lagrange model of ROBOT.toml with SymPy.

    Writes OUT/model.json (M, C, G, B, B_xi as expression strings) and OUT/model.md
    (the equations in LaTeX, structural checks, differences from the [reference] equations).
    """
    from ..app.derive import derive as run
    from ..reports.derive import summary_lines
    from ..reports.folders import written_line
    from ..spec import load_robot

    spec = load_robot(robot)
    out = default_out(out, spec, "derive")
    model = run(spec, out)
    for line in summary_lines(model):
        click.echo(line)
    click.echo(written_line(out))
