"""The `twsbgen` command: a thin shell over the Python API of each pipeline stage.

Heavy libraries (SymPy, CasADi, matplotlib) are imported inside the commands, so `--help`
is fast. A user error (TwsbError) prints one line on stderr and exits with status 2.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

import click

from .errors import TwsbError
from .text import one_line

# Command name -> "module:function". Loaded on use, so each command's imports stay its own.
COMMANDS = {
    "derive": "twsbgen.commands.derive:derive",
    "simulate": "twsbgen.commands.simulate:simulate",
    "tune": "twsbgen.commands.tune:tune",
    "emit-c": "twsbgen.commands.emit:emit_c",
    "emit-py": "twsbgen.commands.emit:emit_py",
    "analyze": "twsbgen.commands.analyze:analyze",
    "robustness": "twsbgen.commands.robustness:robustness",
}


class LazyGroup(click.Group):
    """A click group whose subcommands live in their own modules (click's lazy-loading recipe)."""

    def list_commands(self, ctx):
        # Only the commands whose module is installed (a partial checkout still has a help).
        return [name for name, target in COMMANDS.items()
                if importlib.util.find_spec(target.split(":")[0]) is not None]

    def get_command(self, ctx, name):
        if name not in self.list_commands(ctx):
            return None
        module, attr = COMMANDS[name].split(":")
        return getattr(importlib.import_module(module), attr)


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show a traceback on errors.")
@click.option("--no-cache", "no_cache", is_flag=True,
              help="Neither read nor write the on-disk caches of derived models and compiled "
                   "functions (user cache directory, or $TWSBGEN_CACHE_DIR).")
@click.version_option(package_name="twsbgen")
@click.pass_context
def cli(ctx, debug, no_cache):
    """twsbgen: from the physics of a two-wheeled self-balancing robot to a verified
    controller on its microcontroller.

    \b
    Pipeline:  robot.toml -> derive -> simulate / tune / analyze
                                    -> emit-c (STM32F4, QEMU, host) / emit-py
    Run `twsbgen COMMAND --help` for each step. Docs: docs/robot-spec.md, docs/controller.md.
    """
    ctx.obj = {"debug": debug}
    if no_cache:
        from . import cache
        cache.set_enabled(False)


def main(argv=None):
    """Console entry point: runs the CLI, turning user errors into one line and exit status 2."""
    args = sys.argv[1:] if argv is None else argv
    debug = "--debug" in args
    for flag in ("--debug", "--no-cache"):  # accepted anywhere on the line, not only first
        if flag in args:
            args = [flag] + [a for a in args if a != flag]
    try:
        cli.main(args=args, prog_name="twsbgen", standalone_mode=False)
    except click.exceptions.Abort:
        click.echo("twsbgen: interrupted", err=True)
        sys.exit(130)
    except click.ClickException as exc:
        exc.show()
        sys.exit(exc.exit_code)
    except TwsbError as exc:
        if debug:
            raise
        click.echo(f"twsbgen: error: {one_line(exc, limit=2000)}", err=True)
        sys.exit(2)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    sys.exit(0)


if __name__ == "__main__":
    main()
