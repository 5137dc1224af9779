"""The `twsbgen` command: a thin shell over the Python API of each pipeline stage.

Heavy libraries (SymPy, CasADi, matplotlib) are imported inside the commands, so `--help`
is fast. A user error (TwsbError) prints one line on stderr and exits with status 2.
"""

from __future__ import annotations

import difflib
import gc
import importlib
import importlib.util
import signal
import sys
import warnings

import click

from .errors import TwsbError, interrupt_text, interrupted, interrupted_by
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

    def resolve_command(self, ctx, args):
        try:
            return super().resolve_command(ctx, args)
        except click.UsageError as exc:
            close = difflib.get_close_matches(args[0], self.list_commands(ctx), n=1) if args else []
            if close:
                exc.message += f" Did you mean '{close[0]}'?"
            raise


def versions_text() -> str:
    """What `twsbgen --version` prints: twsbgen's version, then the libraries and C compilers
    its results depend on (the compilers' first `--version` line, or "unavailable")."""
    import os
    import platform

    from .cache import compiler_version, installed_version
    from .version import __version__

    libraries = ", ".join(f"{name} {installed_version(package)}" for name, package in (
        ("SymPy", "sympy"), ("CasADi", "casadi"), ("NumPy", "numpy"),
        ("python-control", "control")))
    compilers = [compiler_version(c) for c in dict.fromkeys((os.environ.get("CC", "gcc"),
                                                             "arm-none-eabi-gcc"))]
    return "\n".join([f"twsbgen {__version__} (Python {platform.python_version()})",
                      libraries, *compilers])


def _print_versions(ctx, param, value):
    if value and not ctx.resilient_parsing:
        click.echo(versions_text())
        ctx.exit()


@click.group(cls=LazyGroup, context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show a traceback on errors.")
@click.option("--max-memory", metavar="SIZE", default=None,
              help="Memory a simulation, tuning or campaign may plan to use (default 2G, or "
                   "TWSBGEN_MAX_MEMORY); larger requests are refused before they start.")
@click.option("--no-cache", "no_cache", is_flag=True,
              help="Neither read nor write the on-disk caches of derived models, robot "
                   "summaries and closed-loop images, compiled functions and drawn plots (user "
                   "cache directory, or $TWSBGEN_CACHE_DIR).")
@click.option("-q", "--quiet", is_flag=True,
              help="No progress bars or phase notes on stderr (results and errors still print).")
@click.option("-v", "--verbose", is_flag=True,
              help="Progress bars even when stderr is not a terminal, and a line on stderr as "
                   "each phase ends (with the time since the start).")
@click.option("--version", is_flag=True, expose_value=False, is_eager=True,
              callback=_print_versions,
              help="Show the versions of twsbgen, SymPy, CasADi, NumPy, python-control and the "
                   "C compilers found (gcc or $CC, arm-none-eabi-gcc), and exit.")
@click.pass_context
def cli(ctx, debug, max_memory, no_cache, quiet, verbose):
    """twsbgen: from the physics of a two-wheeled self-balancing robot to a verified
    controller on its microcontroller.

    \b
    Pipeline:  robot.toml -> derive -> simulate / tune / analyze
                                    -> emit-c (per board family) / emit-py
    Run `twsbgen COMMAND --help` for each step. Start from the shipped examples
    (`twsbgen examples`); read the docs with `twsbgen docs` (e.g. `twsbgen docs robot-spec`).
    """
    ctx.obj = {"debug": debug}
    if quiet and verbose:
        raise click.UsageError("--quiet and --verbose exclude each other")
    from . import progress
    progress.set_verbosity(progress.QUIET if quiet else progress.VERBOSE if verbose else
                           progress.NORMAL)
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
    # accepted anywhere on the line, not only first
    for flag in ("--debug", "--no-cache", "--quiet", "--verbose"):
        if flag in args:
            args = [flag] + [a for a in args if a != flag]

    def say(kind, message, status):
        click.echo(f"twsbgen: {kind}{one_line(message, limit=2000)}", err=True)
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
            interrupted(" ".join([interrupt_text(), *map(str, getattr(exc, "args", ())[:1])]))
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
                interrupted()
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
