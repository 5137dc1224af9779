"""The `twsbgen` command: a thin shell over the Python API of each pipeline stage.

Heavy libraries (SymPy, CasADi, matplotlib) are imported inside the commands, so `--help`
is fast. A user error (TwsbError) prints one line on stderr and exits with status 2.
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from .errors import TwsbError

ROBOT = click.argument("robot", type=click.Path(dir_okay=False, path_type=Path))


def _controller_option(required=True):
    return click.option("--controller", "controller", required=required,
                        type=click.Path(dir_okay=False, path_type=Path),
                        help="Controller description (TOML): law, gains, limits. See docs/controller.md.")


def _out_option(help_text="Output folder (default: out/<robot name>/)."):
    return click.option("--out", "out", type=click.Path(file_okay=False, path_type=Path),
                        default=None, help=help_text)


def _default_out(out, spec, suffix=""):
    return out if out is not None else Path("out") / (spec.name + suffix)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.option("--debug", is_flag=True, help="Show a traceback on errors.")
@click.version_option(package_name="twsbgen")
@click.pass_context
def cli(ctx, debug):
    """twsbgen: from the physics of a two-wheeled self-balancing robot to a verified
    controller on its microcontroller.

    \b
    Pipeline:  robot.toml -> derive -> simulate / tune / analyze
                                    -> emit-c (STM32F4, QEMU, host) / emit-py
    Run `twsbgen COMMAND --help` for each step. Docs: docs/robot-spec.md, docs/controller.md.
    """
    ctx.obj = {"debug": debug}


@cli.command()
@ROBOT
@_out_option()
def derive(robot, out):
    """Derive the Euler-Lagrange model of ROBOT.toml with SymPy.

    Writes OUT/model.json (M, C, G, B, B_xi as expression strings) and OUT/model.md
    (the equations in LaTeX, structural checks, differences from the [reference] equations).
    """
    from .model import derive as derive_model
    from .outputs import output_dir
    from .report import model_json, model_markdown
    from .spec import load_robot

    spec = load_robot(robot)
    model = derive_model(spec)
    markdown = model_markdown(model)
    out = _default_out(out, spec)
    with output_dir(out) as tmp:
        (tmp / "model.json").write_text(model_json(model))
        (tmp / "model.md").write_text(markdown)
    for c in model.checks:
        mark = "ok  " if c.holds else "FAIL"
        click.echo(f"  [{mark}] {c.name}: {c.method}" + (f" ({c.detail})" if c.detail else ""))
    click.echo(f"wrote {out / 'model.json'} and {out / 'model.md'}")


def main(argv=None):
    """Console entry point: runs the CLI, turning user errors into one line and exit status 2."""
    args = sys.argv[1:] if argv is None else argv
    debug = "--debug" in args
    if debug:  # accepted anywhere on the line, not only before the command
        args = ["--debug"] + [a for a in args if a != "--debug"]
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
        click.echo(f"twsbgen: error: {exc}", err=True)
        sys.exit(2)
    except click.exceptions.Exit as exc:
        sys.exit(exc.exit_code)
    sys.exit(0)


if __name__ == "__main__":
    main()
