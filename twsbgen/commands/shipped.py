"""`twsbgen examples` and `twsbgen docs`: the example files and the documentation shipped in
the package (twsbgen.resources), so an installed twsbgen has something to start from; the click
shells over :mod:`twsbgen.app.shipped` (the copy, the name lookup)."""

from __future__ import annotations

from pathlib import Path

import click

__all__ = ["examples", "copy", "docs"]


@click.group(invoke_without_command=True)
@click.pass_context
def examples(ctx):
    """List the example robots, gains and scripts shipped with twsbgen.

    `twsbgen examples copy NAME... DIR` copies some into DIR to start from, e.g.
    `twsbgen examples copy paper_sim anpd_gains .` then `twsbgen derive paper_sim.toml`.
    """
    if ctx.invoked_subcommand is not None:
        return
    from ..app.shipped import EXAMPLE_SUFFIXES
    from ..resources import describe, names

    entries = names("examples", EXAMPLE_SUFFIXES)
    width = max(len(n) for n in entries)
    for name in entries:
        click.echo(f"  {name:{width}s}  {describe('examples', name)}")
    click.echo("copy with: twsbgen examples copy NAME... DIR  (NAME 'all' copies every one)")


@examples.command("copy")
@click.argument("names", nargs=-1, required=True, metavar="NAME...")
@click.argument("folder", type=click.Path(file_okay=False, path_type=Path), metavar="DIR")
@click.option("--force", is_flag=True, help="Overwrite files that already exist in DIR.")
def copy(names, folder, force):
    """Copy the examples NAME... (with or without .toml / .py; 'all' for every one) into DIR."""
    from ..app.shipped import copy_examples

    chosen = copy_examples(names, folder, force)
    click.echo(f"copied {', '.join(chosen)} to {folder}")


@click.command()
@click.argument("name", required=False)
def docs(name):
    """Print the documentation page NAME (Markdown), or list the pages.

    e.g. `twsbgen docs robot-spec` (the robot description format), `twsbgen docs controller`.
    """
    from ..app.shipped import shipped_name
    from ..resources import describe, names, read_text

    if name is None:
        pages = names("docs", (".md",))
        width = max(len(Path(p).stem) for p in pages)
        for page in pages:
            click.echo(f"  {Path(page).stem:{width}s}  {describe('docs', page)}")
        click.echo("read one with: twsbgen docs NAME")
        return
    click.echo(read_text("docs", shipped_name("docs", name, (".md",))), nl=False)
