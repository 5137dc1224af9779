"""`twsbgen derive`: the click shell over :func:`twsbgen.app.derive.derive`."""

from __future__ import annotations

import click

from . import ROBOT, default_out, out_option

__all__ = ["derive"]


@click.command()
@ROBOT
@out_option("Output folder (default: out/<robot name>/derive/).")
@click.option("--allow-fail", "allow_fail", is_flag=True,
              help="Exit 0 even when a structural check fails (without it: exit 2, after "
                   "writing both files).")
def derive(robot, out, allow_fail):
    """Derive the Euler-Lagrange model of ROBOT.toml with SymPy.

    Writes OUT/model.json (M, C, G, B, B_xi as expression strings) and OUT/model.md
    (the equations in LaTeX, structural checks, differences from the [reference] equations).
    When a structural check prints [FAIL] (e.g. no rest state near upright: the
    robot's trim), both files are still written and the command exits with status 2, its
    last line naming the checks;
    --allow-fail exits 0. A model that is not physical (M not positive definite: a negative
    kinetic energy) is refused, with nothing written, as every command refuses it.
    """
    from ..app.derive import derive as run
    from ..errors import TwsbError
    from ..reports.derive import failed_line, summary_lines
    from ..reports.folders import written_line
    from ..spec import load_robot

    spec = load_robot(robot)
    out = default_out(out, spec, "derive")
    model = run(spec, out)
    for line in summary_lines(model):
        click.echo(line)
    click.echo(written_line(out))
    failed = failed_line(model, out)
    if failed and not allow_fail:
        raise TwsbError(failed)
