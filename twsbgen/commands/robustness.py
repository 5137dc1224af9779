"""`twsbgen robustness`: the click shell over :func:`twsbgen.app.robustness.robustness` and
:func:`~twsbgen.app.robustness.resume` (the campaign's plan is twsbgen.robustness.make_plan's).

Ctrl-C at any moment (loading, deriving, compiling, simulating, writing) ends the command with
one line on stderr and exit status 130 (143 after a SIGTERM); finished chunks stay for --resume."""

from __future__ import annotations

from pathlib import Path

import click

from . import default_out, out_option

__all__ = ["robustness"]

PATH = click.Path(dir_okay=False, path_type=Path)


@click.command()
@click.argument("robot", required=False, type=PATH)
@click.option("--controller", "controllers", multiple=True, type=PATH,
              help="Controller description (TOML). Give it several times to compare gain files "
                   "on the same draws.")
@click.option("--compare", default=None, metavar="A.toml,B.toml",
              help="Comma-separated controller files to compare (added to --controller).")
@click.option("--campaign", type=PATH, help="Campaign description (TOML): what varies. "
              "See `twsbgen docs robustness` and `twsbgen examples copy robustness DIR`.")
@click.option("--scenario", "scenario_files", multiple=True, type=PATH, metavar="FILE",
              help="A scenario file (TOML, docs/scenarios.md) every draw runs, named by its stem "
                   "(repeatable); instead of the campaign's cases unless it lists `cases`. Not "
                   "with a campaign that names its own (`[scenarios] files`).")
@click.option("--samples", type=click.IntRange(min=1), default=None,
              help="Number of drawn robots (default: the campaign's `samples`).")
@click.option("--seed", type=click.IntRange(min=0), default=None,
              help="Seed of the draws (default: the campaign's `seed`).")
@click.option("--chunk-size", type=click.IntRange(min=1), default=None,
              help="Draws per chunk, the unit of work and of resuming (default: the campaign's, 1000).")
@click.option("--backend", type=click.Choice(["local", "dask"]), default="local", show_default=True,
              help="local: this machine; dask: a dask.distributed cluster.")
@click.option("--workers", type=click.IntRange(min=1), default=None,
              help="local: run the chunks in N worker processes instead of in-process; "
                   "dask without --scheduler: LocalCluster workers (default 2).")
@click.option("--threads", type=click.IntRange(min=1), default=2, show_default=True,
              help="Simulation threads of the in-process local backend (the batch kernel's, or CasADi's map without a C compiler).")
@click.option("--scheduler", default=None, metavar="ADDRESS",
              help="Address of a running Dask scheduler (tcp://host:8786); default: a LocalCluster.")
@out_option("Output folder (default: out/<robot name>/robustness/).")
@click.option("--resume", type=click.Path(file_okay=False, path_type=Path), default=None,
              metavar="DIR", help="Complete the interrupted campaign in DIR (its inputs are read "
                                  "from DIR/campaign.json; give only execution options).")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar (default: when stderr is a terminal).")
def robustness(robot, controllers, compare, campaign, scenario_files, samples, seed, chunk_size,
               backend, workers, threads, scheduler, out, resume, progress):
    """Robustness campaign: simulate ROBOT.toml with the --controller gains on many drawn robots
    (parameter spreads, sensor noise, measurement and actuation delays, torque-limit and
    disturbance scales, as the --campaign file says; in the paper's cases and any --scenario
    files) and report how often and why it falls.

    \b
    Writes OUT/samples.csv (one row per closed loop: the drawn values and the metrics),
    OUT/summary.md (fall rate with a 95% Wilson interval, metric quantiles, a sensitivity
    ranking, a side-by-side comparison of several controllers) and OUT/plots/*.png.
    Finished chunks are kept in OUT/chunks/; after Ctrl-C, `--resume OUT` completes the run.
    """
    try:
        _run(robot, controllers, compare, campaign, scenario_files, samples, seed, chunk_size,
             backend, workers, threads, scheduler, out, resume, progress)
    except KeyboardInterrupt as exc:
        # The campaign's own message says what is saved and how to go on.
        from ..errors import interrupted
        interrupted(str(exc) or None)


def _run(robot, controllers, compare, campaign, scenario_files, samples, seed, chunk_size,
         backend, workers, threads, scheduler, out, resume, progress):
    from ..app.robustness import RobustnessOptions, resume as resume_campaign, robustness as run
    from ..errors import TwsbError
    from ..reports.folders import written_line
    from ..reports.robustness import summary_lines
    from ..robustness.runner import MANIFEST, make_plan

    options = RobustnessOptions(backend, workers, threads, scheduler, progress)
    if resume is not None:
        given = [name for name, value in (("ROBOT", robot), ("--controller", controllers),
                                          ("--compare", compare), ("--campaign", campaign),
                                          ("--scenario", scenario_files),
                                          ("--samples", samples), ("--seed", seed),
                                          ("--chunk-size", chunk_size), ("--out", out)) if value]
        if given:
            raise TwsbError(f"--resume DIR reads its inputs from DIR/{MANIFEST}; "
                            f"drop {', '.join(given)}")
        result = resume_campaign(resume, options)
    else:
        controllers = list(controllers) + [Path(p.strip()) for p in (compare or "").split(",") if p.strip()]
        missing = [name for name, value in (("ROBOT", robot), ("--controller", controllers),
                                            ("--campaign", campaign)) if not value]
        if missing:
            raise TwsbError(f"missing {', '.join(missing)} (or give --resume DIR)")
        plan = make_plan(robot, controllers, campaign, samples=samples, seed=seed,
                         chunk_size=chunk_size, scenarios=scenario_files)
        if out is None:
            from ..spec import load_robot
            out = default_out(None, load_robot(robot), "robustness")
        result = run(plan, out, options)
    for line in summary_lines(result):
        click.echo(line)
    click.echo(written_line(result.out, on_disk=True))
