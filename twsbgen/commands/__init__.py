"""One module per CLI command. Each imports only click at module level (so `twsbgen --help`
is fast) and the pipeline stages inside the command function."""

from __future__ import annotations

from pathlib import Path

import click

ROBOT = click.argument("robot", type=click.Path(dir_okay=False, path_type=Path))


def controller_option(required=True):
    return click.option("--controller", "controller", required=required,
                        type=click.Path(dir_okay=False, path_type=Path),
                        help="Controller description (TOML): law, gains, limits. See docs/controller.md.")


def out_option(help_text="Output folder (default: out/<robot name>/)."):
    return click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path),
                        default=None, help=help_text)


def default_out(out, spec, suffix=""):
    return out if out is not None else Path("out") / (spec.name + suffix)


