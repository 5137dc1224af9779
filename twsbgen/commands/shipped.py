"""`twsbgen examples` and `twsbgen docs`: the example files and the documentation shipped in
the package (twsbgen.resources), so an installed twsbgen has something to start from."""

from __future__ import annotations

from pathlib import Path

import click

EXAMPLE_SUFFIXES = (".toml", ".py")


def _lookup(kind, name, suffixes):
    from ..errors import TwsbError
    from ..resources import names

    available = names(kind, suffixes)
    for candidate in (name, *(name + s for s in suffixes)):
        if candidate in available:
            return candidate
    shown = ", ".join(Path(n).stem if kind == "docs" else n for n in available)
    raise TwsbError(f"no {kind[:-1] if kind == 'examples' else 'doc'} named '{name}' "
                    f"(available: {shown})")


@click.group(invoke_without_command=True)
@click.pass_context
def examples(ctx):
    """List the example robots, gains and scripts shipped with twsbgen.

    `twsbgen examples copy NAME... DIR` copies some into DIR to start from, e.g.
    `twsbgen examples copy paper_sim anpd_gains .` then `twsbgen derive paper_sim.toml`.
    """
    if ctx.invoked_subcommand is not None:
        return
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
    from ..errors import TwsbError
    from ..resources import names as shipped, read_text

    chosen = (shipped("examples", EXAMPLE_SUFFIXES) if "all" in names
              else [_lookup("examples", n, EXAMPLE_SUFFIXES) for n in names])
    chosen = list(dict.fromkeys(chosen))
    existing = [n for n in chosen if (folder / n).exists()]
    if existing and not force:
        raise TwsbError(f"{folder / existing[0]}: exists (give --force to overwrite)")
    try:
        folder.mkdir(parents=True, exist_ok=True)
        for name in chosen:
            (folder / name).write_text(read_text("examples", name))
    except OSError as exc:
        raise TwsbError(f"{folder}: cannot write the examples: {exc.strerror or exc}") from None
    click.echo(f"copied {', '.join(chosen)} to {folder}")


@click.command()
@click.argument("name", required=False)
def docs(name):
    """Print the documentation page NAME (Markdown), or list the pages.

    e.g. `twsbgen docs robot-spec` (the robot description format), `twsbgen docs controller`.
    """
    from ..resources import describe, names, read_text

    if name is None:
        pages = names("docs", (".md",))
        width = max(len(Path(p).stem) for p in pages)
        for page in pages:
            click.echo(f"  {Path(page).stem:{width}s}  {describe('docs', page)}")
        click.echo("read one with: twsbgen docs NAME")
        return
    click.echo(read_text("docs", _lookup("docs", name, (".md",))), nl=False)
