"""One module per CLI command. Each imports only click at module level (so `twsbgen --help`
is fast) and the pipeline stages inside the command function."""

from __future__ import annotations

from pathlib import Path

import click

ROBOT = click.argument("robot", type=click.Path(dir_okay=False, path_type=Path))


class LawName(click.ParamType):
    """A law of the registry (twsbgen.laws), checked when the command line is parsed, so a law
    registered after this module was imported is accepted too."""
    name = "law"

    def convert(self, value, param, ctx):
        from ..laws import LAWS
        if value in LAWS:
            return value
        self.fail(f"unknown law '{value}' (choose {', '.join(LAWS)})", param, ctx)

    def get_metavar(self, param, *args, **kwargs):
        return "LAW"


def law_names():
    """The registered laws, for --help (the registry is data: no SymPy)."""
    from ..laws import LAWS
    return ", ".join(LAWS)


def controller_option(required=True):
    return click.option("--controller", "controller", required=required,
                        type=click.Path(dir_okay=False, path_type=Path),
                        help="Controller description (TOML): law, gains, limits. See `twsbgen docs controller`.")


def out_option(help_text):
    return click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path),
                        default=None, help=help_text)


def default_out(out, spec, command):
    """``out``, or the default output folder of every command: out/<robot name>/<command>/."""
    return out if out is not None else Path("out") / spec.name / command


