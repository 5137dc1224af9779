"""`twsbgen derive`."""

from __future__ import annotations

import click

from . import ROBOT, default_out, out_option


@click.command()
@ROBOT
@out_option("Output folder (default: out/<robot name>/derive/).")
def derive(robot, out):
    """Derive the Euler-Lagrange model of ROBOT.toml with SymPy.

    Writes OUT/model.json (M, C, G, B, B_xi as expression strings) and OUT/model.md
    (the equations in LaTeX, structural checks, differences from the [reference] equations).
    """
    from ..model import derive as derive_model
    from ..reports.derive import model_json, model_markdown
    from ..reports.folders import output_dir, written_line
    from ..spec import load_robot

    spec = load_robot(robot)
    model = derive_model(spec)
    markdown = model_markdown(model)
    out = default_out(out, spec, "derive")
    with output_dir(out) as tmp:
        (tmp / "model.json").write_text(model_json(model))
        (tmp / "model.md").write_text(markdown)
    for c in model.checks:
        mark = "ok  " if c.holds else "FAIL"
        click.echo(f"  [{mark}] {c.name}: {c.method}" + (f" ({c.detail})" if c.detail else ""))
    click.echo(written_line(out))
