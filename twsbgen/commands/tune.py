"""`twsbgen tune`: the click shell over :func:`twsbgen.app.tune.tune`."""

from __future__ import annotations

from pathlib import Path

import click

from . import ROBOT, LawName, controller_option, default_out, law_names, out_option

__all__ = ["tune"]


@click.command()
@ROBOT
@controller_option()
@click.option("--law", type=LawName(), default=None,
              help=f"Tune this law ({law_names()}; default: the controller file's), with the same "
                   "budget and objective as any other, and its own bounds (Table 1's by default).")
@click.option("--generations", type=int, default=200, show_default=True,
              help="Generations (Table 1: 200).")
@click.option("--population", type=int, default=20, show_default=True,
              help="Individuals per generation, mu = lambda (Table 1: 20).")
@click.option("--crossover", type=float, default=0.2, show_default=True,
              help="Probability that a child comes from crossover (Table 1: 0.2).")
@click.option("--mutation", type=float, default=0.8, show_default=True,
              help="Probability that a child comes from mutation (Table 1: 0.8); "
                   "crossover + mutation <= 1, the rest are copies.")
@click.option("--seed", type=int, default=0, show_default=True,
              help="Seed of the GA: the same seed gives the same gains.toml and history.csv.")
@click.option("--case", "case", type=click.Choice(["1", "2", "both"]), default="both",
              show_default=True, help="Scenario(s) of the objective: 1 (no force), 2 (pitch pulse).")
@click.option("--scenario", "scenario_files", multiple=True, type=click.Path(dir_okay=False, path_type=Path),
              metavar="FILE", help="Scenario file(s) of the objective instead of --case "
              "(repeatable; docs/scenarios.md).")
@click.option("--pulse", type=click.Choice(["printed", "gravity_23deg"]), default="printed",
              show_default=True, help="Case 2's pulse: as printed (0.4014 in the pitch disturbance input's unit), or a named reading.")
@click.option("--pulse-amplitude", type=float, default=None,
              help="Case 2's pulse amplitude in the disturbance input's unit (replaces --pulse's), "
                   "as simulate takes it: a robot other than the paper's needs its own (docs/scenarios.md).")
@click.option("--objective", type=click.Choice(["squared", "absolute"]), default="squared",
              show_default=True, help="E1, E2 squared or absolute in J = sum E1(i) + E2(i).")
@click.option("--bound", "bounds", multiple=True, metavar="GENE=LO:HI",
              help="Override a Table 1 bound, e.g. --bound kp1=0:50 (repeatable; LO = HI fixes a gain).")
@click.option("--require-margins", "margins", default="default", metavar="gain=LO:HI,phase=DEG,...|none",
              help="Margins of the own loop a set must keep to rank above every set that misses "
                   "them (analyze --require-margins; default gain=0.5:2,phase=30,delay=1,tau=0.5; "
                   "none: Table 1's ranking by the runs alone). A law with no linear form (npd, "
                   "pid) has no margins: it ranks by goal runs instead (case 1, --case noise and a "
                   "0.1 rad tilt must settle; docs/tuning.md), which none also turns off.")
@click.option("--normalise/--no-normalise", default=False, show_default=True,
              help="Divide each case's J by the clamped LQR cascade's on it (docs/tuning.md), so "
                   "no scenario outweighs the others; default: Table 1's plain sum.")
@click.option("--robust", "robust", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="Robust tuning: minimise the objective over a parameter campaign (CAMPAIGN.toml, "
                   "see `twsbgen robustness`): its runs (cases and [scenarios] files) unless "
                   "--case is given.")
@click.option("--robust-samples", type=int, default=16, show_default=True,
              help="Plant parameter samples per gain set with --robust.")
@click.option("--threads", type=int, default=2, show_default=True,
              help="Threads of the batched simulation.")
@click.option("--progress/--no-progress", default=None,
              help="Progress bar on stderr (default: when stderr is a terminal, see twsbgen --quiet).")
@out_option("Output folder (default: out/<robot name>/tune/).")
def tune(robot, controller, law, generations, population, crossover, mutation, seed, case,
         scenario_files, pulse, pulse_amplitude, objective, bounds, margins, normalise, robust, robust_samples, threads, progress, out):
    """Tune kp1, kd1, kp2, kd2 of GAINS.toml on ROBOT.toml with the GA of the paper's Table 1.

    DEAP's (mu + lambda) GA with varOr (each child by crossover or by mutation), bounded SBX
    crossover and polynomial mutation, Table 1's bounds; J = sum over samples of E1 + E2
    (position and pitch errors) over the chosen cases, a fall penalised so it never wins.
    Writes OUT/gains.toml (loadable by simulate and emit-c), OUT/history.csv, OUT/summary.json
    and OUT/convergence.png. Ctrl-C writes the best so far and exits with status 130 (SIGTERM:
    the same, status 143).
    See `twsbgen docs tuning`.
    """
    from ..app.tune import TuneOptions, objective_scenarios, tune as run
    from ..reports.folders import written_line
    from ..reports.tune import summary_lines
    from ..progress import shown
    from ..spec import load_controller, load_robot
    from ..tune import CASE_CHOICES, GAConfig, bounds_with, parse_bound

    spec = load_robot(robot)
    gains = load_controller(controller, **({"law": law} if law else {}))
    scenarios = objective_scenarios(scenario_files, spec, robust, gains)
    config = GAConfig(generations=generations, population=population, crossover=crossover,
                      mutation=mutation, seed=seed,
                      bounds=bounds_with((parse_bound(b) for b in bounds), gains.law),
                      cases=tuple(n for n, _ in scenarios) or CASE_CHOICES[case],
                      objective=objective, pulse=pulse, pulse_amplitude=pulse_amplitude,
                      scenarios=scenarios,
                      requirement=margins, normalise=normalise).validate()
    # --robust scores the campaign's runs (its cases and scenario files) unless --case is given
    given = click.get_current_context().get_parameter_source("case")
    explicit = given is not None and given.name != "DEFAULT"
    options = TuneOptions(threads, shown(progress), robust,
                          robust_samples, config.cases if explicit else None)
    out = default_out(out, spec, "tune")
    result = run(spec, gains, config, options, out)
    click.echo("\n".join([*summary_lines(result), written_line(out)]))
    if result.interrupted:
        from ..errors import interrupt_text, interrupted
        interrupted(f"{interrupt_text()} after generation {result.generations} of {generations}; "
                    f"best so far written to {out}")
