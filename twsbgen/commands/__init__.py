"""One module per CLI command: the click shell of its use case in twsbgen.app. A command parses
its options, builds the typed objects (robot and controller files, a Scenario, the use case's
options), calls its app function and prints; it computes and writes nothing itself
(tests/test_architecture.py checks it). Each module imports only click at module level (so
`twsbgen --help` is fast) and the rest inside the command function; this one holds what the
commands share (the ROBOT argument, --controller, --out and its default, law names)."""

from __future__ import annotations

from pathlib import Path

import click

__all__ = ["ROBOT", "LawName", "Parsed", "law_names", "controller_option", "out_option",
           "default_out"]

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


class Parsed(click.ParamType):
    """An option's text read by ``parse`` (a function that raises TwsbError on a bad value, e.g.
    a use case's own parser imported inside it): click's one-line error then names the option.
    ``metavar``: what --help shows."""

    def __init__(self, parse, metavar):
        self.parse, self.name = parse, metavar

    def convert(self, value, param, ctx):
        from ..errors import TwsbError
        if not isinstance(value, str):
            return value
        try:
            return self.parse(value)
        except TwsbError as exc:
            self.fail(str(exc), param, ctx)

    def get_metavar(self, param, *args, **kwargs):
        return self.name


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


