"""The `twsbgen` command: a thin shell over the Python API of each pipeline stage.

Heavy libraries (SymPy, CasADi, matplotlib) are imported inside the commands, so `--help`
is fast. A user error (TwsbError) prints one line on stderr and exits with status 2.
"""

from __future__ import annotations

import gc
import importlib
import importlib.util
import signal
import sys
import warnings

import click

from .errors import TwsbError, exit_interrupted, interrupt_text, interrupted_by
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
    "bound": "twsbgen.commands.bound:bound",
    "examples": "twsbgen.commands.shipped:examples",
    "docs": "twsbgen.commands.shipped:docs",
    "pil": "twsbgen.commands.pil:pil",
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
@click.option("--max-memory", metavar="SIZE", default=None,
              help="Memory a simulation, tuning or campaign may plan to use (default 2G, or "
                   "TWSBGEN_MAX_MEMORY); larger requests are refused before they start.")
@click.option("--no-cache", "no_cache", is_flag=True,
              help="Neither read nor write the on-disk caches of derived models, robot "
                   "summaries and closed-loop images, compiled functions and drawn plots (user "
                   "cache directory, or $TWSBGEN_CACHE_DIR).")
@click.version_option(package_name="twsbgen")
@click.pass_context
def cli(ctx, debug, max_memory, no_cache):
    """twsbgen: from the physics of a two-wheeled self-balancing robot to a verified
    controller on its microcontroller.

    \b
    Pipeline:  robot.toml -> derive -> simulate / tune / analyze
                                    -> emit-c (per board family) / emit-py
    Run `twsbgen COMMAND --help` for each step. Start from the shipped examples
    (`twsbgen examples`); read the docs with `twsbgen docs` (e.g. `twsbgen docs robot-spec`).
    """
    ctx.obj = {"debug": debug}
    if max_memory is not None:
        from .limits import set_max_memory
        set_max_memory(max_memory)
    if no_cache:
        from . import cache
        cache.set_enabled(False)


def main(argv=None):
    """Console entry point. Every way a run can end but success is one line on stderr:
    a user error (TwsbError, a click usage error, a write error such as a full disk) exits 2
    (a TwsbError with a ``status`` of its own, such as a lost Dask cluster, exits with it),
    an interrupt exits 130 (Ctrl-C, SIGINT) or 143 (SIGTERM), running out of memory
    exits 1. Warnings raised by the libraries during a run are collected and shown as one line
    each after it succeeds (with --debug, also after a failure, with the traceback)."""
    try:
        _main(argv)
    finally:
        if argv is None:
            # The process ends here: the interpreter's last garbage collections (SymPy's and
            # CasADi's objects, 0.2 s of a 1 s command) would free memory the exit frees anyway.
            # Frozen objects are skipped by them; atexit handlers and finalizers still run.
            gc.freeze()


def _main(argv):
    args = [str(a) for a in (sys.argv[1:] if argv is None else argv)]
    debug = "--debug" in args
    for flag in ("--debug", "--no-cache"):  # accepted anywhere on the line, not only first
        if flag in args:
            args = [flag] + [a for a in args if a != flag]

    def say(kind, message, status):
        click.echo(f"twsbgen: {kind}{one_line(message, limit=2000)}", err=True)
        if status == 130:
            exit_interrupted()      # 130, or 143 after a SIGTERM
        sys.exit(status)

    interrupted_by(signal.SIGINT)       # a new run: a Ctrl-C's status until a SIGTERM says otherwise
    previous = _interrupt_on_sigterm()
    with warnings.catch_warnings(record=True) as caught:
        try:
            with cli.make_context("twsbgen", args) as ctx:
                cli.invoke(ctx)
        except click.exceptions.Exit as exc:          # --help, --version
            sys.exit(exc.exit_code)
        except (KeyboardInterrupt, click.exceptions.Abort) as exc:
            # an interrupt may say what was kept (tune's "while drawing convergence.png; ...")
            say("", " ".join([interrupt_text(), *map(str, getattr(exc, "args", ())[:1])]), 130)
        except click.ClickException as exc:
            command = exc.ctx.command_path if getattr(exc, "ctx", None) else "twsbgen"
            say("error: ", f"{command}: {exc.format_message()} (see {command} --help)", exc.exit_code)
        except TwsbError as exc:
            if debug:
                raise
            say("error: ", exc, getattr(exc, "status", 2))   # 1: not the user's (a lost cluster)
        except OSError as exc:
            if debug:
                raise
            say("error: ", f"{exc.filename or ''}{': ' if exc.filename else ''}{exc.strerror or exc}", 2)
        except MemoryError:
            if debug:
                raise
            say("error: ", "out of memory (see twsbgen --max-memory)", 1)
        except RuntimeError as exc:
            # CasADi turns an interrupt during its compile step into a RuntimeError.
            if "interrupt" in str(exc).lower() or "KeyboardInterrupt" in str(exc):
                say("", interrupt_text(), 130)
            raise
        finally:
            signal.signal(signal.SIGTERM, previous)
    for message in dict.fromkeys(f"{w.category.__name__}: {w.message}" for w in caught):
        click.echo(f"twsbgen: warning: {one_line(message, limit=500)}", err=True)
    sys.exit(0)


def _interrupt_on_sigterm():
    """SIGTERM ends a run as Ctrl-C does (one line, outputs all or nothing, tune's best so far
    written), with exit status 143 (128 + SIGTERM)."""
    def interrupt(signum, frame):
        interrupted_by(signum)
        raise KeyboardInterrupt
    try:
        return signal.signal(signal.SIGTERM, interrupt)
    except ValueError:            # not the main thread (e.g. called from a test runner thread)
        return signal.getsignal(signal.SIGTERM)


if __name__ == "__main__":
    main()
