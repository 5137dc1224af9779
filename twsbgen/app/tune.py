"""The use case of `twsbgen tune`: the GA of Table 1 run on a robot and a controller, and its
folder.

This module owns :func:`tune` (the model derived, the robust objective built when asked for,
the GA run, the folder written), :class:`TuneOptions` (how it runs: threads, progress, robust
tuning) and :func:`objective_scenarios` (scenario files as the objective's runs). What the GA
optimises and how is :class:`twsbgen.tune.GAConfig` and :func:`twsbgen.tune.tune` (the GA
itself); the robust objective is :mod:`twsbgen.robustness.tuning`'s; what tune writes and prints
is :mod:`twsbgen.reports.tune`; the click shell is :mod:`twsbgen.commands.tune`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import TwsbError

if TYPE_CHECKING:
    from ..model import Model
    from ..spec import ControllerSpec, RobotSpec
    from ..tune import GAConfig, TuneResult

__all__ = ["TuneOptions", "objective_scenarios", "tune"]

# Bytes the GA keeps per gain set it evaluates (the memo's entry: genes, fitness, dict slot;
# measured 300 with tracemalloc): a tune of P sets over G generations keeps about P (G + 1) of them.
BYTES_PER_SET = 400

_NOT_WITH_ROBUST = ("--scenario and --robust do not combine: name the scenario files in the "
                    "campaign ([scenarios] files), whose runs --robust scores")


@dataclass(frozen=True)
class TuneOptions:
    """How `twsbgen tune` runs the GA (what it optimises is the GAConfig).

    threads: threads of the batched simulation (>= 1).
    progress: a progress bar on stderr (generation, best J, time left).
    robust: a robustness campaign file (TOML, docs/robustness.md): each gain set is then scored
        over ``robust_samples`` drawn robots (twsbgen.robustness.robust_evaluator); None: the
        nominal robot.
    robust_samples: drawn robots per gain set with ``robust`` (>= 1).
    robust_cases: with ``robust``, the runs of its objective: None, the campaign's own (its
        cases and scenario files); else these cases ("1", "2").
    TwsbError (one line) on a count below 1.
    """
    threads: int = 2
    progress: bool = False
    robust: Path | None = None
    robust_samples: int = 16
    robust_cases: tuple | None = None

    def __post_init__(self):
        if self.threads < 1:
            raise TwsbError(f"threads must be at least 1, got {self.threads}")
        if self.robust is not None and self.robust_samples < 1:
            raise TwsbError(f"--robust-samples must be at least 1, got {self.robust_samples}")


def objective_scenarios(paths, spec: RobotSpec, robust=None, controller=None) -> tuple:
    """GAConfig.scenarios of scenario files: ((name, Scenario), ...), each named by its file's
    stem and checked against ``spec``'s disturbances (and with ``controller``, its run against
    the memory limit: simulate.require_runs). TwsbError with ``robust`` (a campaign's runs are
    its own scenario files), on two files of one name, or a bad file (SpecError)."""
    if not paths:
        return ()
    if robust is not None:
        raise TwsbError(_NOT_WITH_ROBUST)
    from ..scenarios import load_scenario
    scenarios = tuple((Path(p).stem, load_scenario(p, spec)) for p in paths)
    if controller is not None:      # a file too long for one run is the file's duration
        from ..simulate import require_runs, scenario_steps
        for p, (_, s) in zip(paths, scenarios):
            require_runs(spec, controller, scenario_steps(s, controller.period), 1, f"{p}: duration")
    if len({name for name, _ in scenarios}) != len(scenarios):
        raise TwsbError("two --scenario files have the same name")
    return scenarios


def tune(robot: RobotSpec | Model, controller: ControllerSpec, config: GAConfig,
         options: TuneOptions = TuneOptions(), out: str | Path | None = None) -> TuneResult:
    """Tune ``controller``'s kp1, kd1, kp2, kd2 on ``robot`` (a RobotSpec, derived here, or a
    Model) with the GA of ``config`` (generations, population, probabilities, seed, bounds in
    the gains' units, cases or scenarios, objective); with ``out``, write gains.toml,
    history.csv, summary.json and convergence.png there (all or nothing).

    Returns the twsbgen.tune.TuneResult (the best gains, J, history, timings in s); an
    interrupt after the first generation returns the best so far with ``interrupted`` set,
    written like any other. TwsbError (one line) on a setting the GA cannot run with, and on
    a law whose gains are a design's (Law.design: lqr), which has nothing to tune.
    """
    from ..tune import tune as run_ga
    from .inputs import model_of, spec_of

    from ..laws import get
    design = get(controller.law).design
    if design:      # its gains are the design's by definition: tuning them makes another law
        raise TwsbError(f"tune: law {controller.law}'s gains are {design}, not tuned; "
                        "tune --law pd starts from that design (its LQR seed) and tunes the PD cascade")
    config = config.validate()
    if options.robust is not None and config.scenarios:
        raise TwsbError(_NOT_WITH_ROBUST)
    _require_budget(config, spec_of(robot), controller,
                   options.robust_samples if options.robust is not None else 1)
    model = model_of(robot)
    evaluator = None
    if options.robust is not None:
        try:
            from ..robustness import robust_evaluator
        except ImportError:
            raise TwsbError("--robust needs twsbgen.robustness (robustness campaigns, issue 7), "
                            "which is not installed") from None
        evaluator = robust_evaluator(model, controller, options.robust,
                                     samples=options.robust_samples, seed=config.seed,
                                     cases=options.robust_cases, objective=config.objective)
    result = run_ga(model, controller, config, evaluator=evaluator, threads=options.threads,
                    progress=options.progress)
    if options.robust is not None:
        result.robust = f"{Path(options.robust).name} --robust-samples {options.robust_samples}"
        if options.robust_cases is None and hasattr(evaluator, "cases"):
            result.robust_runs = tuple(evaluator.cases)   # the campaign's, its files' too
    if out is not None:
        from ..reports.tune import write_outputs
        write_outputs(result, out, spec_of(robot))
    return result


def _require_budget(config: GAConfig, spec, controller, runs_per_set=1):
    """Refuse, before anything is derived or allocated, a tuning of ``controller`` on ``spec`` (a
    description) whose batches would not fit the memory limit (twsbgen.limits): each case of the
    objective runs ``config.population`` x ``runs_per_set`` (drawn robots with --robust) closed
    loops at once (simulate.require_runs); or whose memo of evaluated sets (BYTES_PER_SET each,
    population x (generations + 1)) would not. The one line names the option that sized it. A
    scenario file too long for a single run is its file's: :func:`objective_scenarios`."""
    from ..limits import require_memory
    from ..simulate import Scenario, require_runs, scenario_steps
    scenarios = ([s for _, s in config.scenarios] if config.scenarios
                 else [Scenario(case=c, pulse=config.pulse) for c in config.cases])
    steps = max(scenario_steps(s, controller.period) for s in scenarios)
    require_runs(spec, controller, steps, config.population * runs_per_set,
                 "--population" + (" x --robust-samples" if runs_per_set > 1 else ""))
    from ..analysis.goals import goal_scenarios, ranked_by_goals
    if ranked_by_goals(controller.law, config.margin_requirement):
        goal_steps = max(scenario_steps(s, controller.period) for s in goal_scenarios().values())
        require_runs(spec, controller, goal_steps, config.population, "--population (goal runs)")
    sets = config.population * (config.generations + 1)
    require_memory(BYTES_PER_SET * sets, f"the GA's record of {sets} gain sets "
                   f"({config.population} per generation, {config.generations} generations)",
                   "--generations")
