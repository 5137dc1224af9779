"""The outputs of `twsbgen tune`: gains.toml, history.csv, summary.json and convergence.png.

This module owns what tune writes about a :class:`~twsbgen.tune.TuneResult`: the tuned
controller as a description load_controller reads (every field of
:data:`twsbgen.spec.CONTROLLER_FIELDS`, with the command that reproduces it), the per-generation
history, the summary figures and timings, and the convergence plot (drawn with
:mod:`twsbgen.reports.plotting`, never through pyplot, so the user's matplotlib backend is left
alone); :func:`write_outputs` writes the folder all or nothing and :func:`summary_lines` are
the lines the command prints. The GA itself is :mod:`twsbgen.tune`, the use case (derive, build
the objective, run the GA, write) :mod:`twsbgen.app.tune`, the click shell
:mod:`twsbgen.commands.tune`, the robust objective :mod:`twsbgen.robustness.tuning`.
"""

from __future__ import annotations

import json
import shlex
from pathlib import Path

from ..jsonable import jsonable
from ..spec import law_fields
from ..laws import LAWS
from ..fitness import CASE_CHOICES, FALL_PENALTY_PER_SAMPLE
from ..tune import TuneResult
from ..text import python_comment
from .folders import header_lines, output_dir

__all__ = ["gains_toml", "history_csv", "summary", "convergence_plot", "write_outputs",
           "summary_lines"]


def _number(value):
    """A float as TOML/CSV text: the shortest repr that reads back to the same double
    (inf and nan print as TOML spells them)."""
    return repr(float(value))


def gains_toml(result: TuneResult, robot=None) -> str:
    """The tuned controller as a description that load_controller reads: every field of the
    starting GAINS.toml, with the tuned gains. Deterministic (no timestamps)."""
    c = result.controller
    cfg = result.config
    inputs = ([("robot " + str(robot.path.name), robot.digest)] if robot is not None else [])
    inputs.append(("controller " + Path(c.path).name, c.digest))
    # File names are free text: escaped, so that no name can end a TOML comment line.
    lines = ["# " + python_comment(line)
             for line in header_lines("GA-tuned gains (twsbgen tune)", inputs)]
    bounds = ", ".join(f"{g} [{_number(lo)}, {_number(hi)}]" for g, (lo, hi) in cfg.bounds.items())
    case = next((k for k, v in CASE_CHOICES.items() if v == tuple(cfg.cases)), ",".join(cfg.cases))
    # the command as a shell would take it back (shlex.join: file names are free text)
    argv = ["twsbgen", "tune", robot.path.name if robot is not None else "ROBOT.toml",
            "--controller", Path(c.path).name, "--law", c.law,
            "--generations", str(cfg.generations), "--population", str(cfg.population),
            "--crossover", str(cfg.crossover), "--mutation", str(cfg.mutation),
            "--seed", str(cfg.seed)]
    if cfg.scenarios:                   # scenario files, each named by its stem
        for name, _ in cfg.scenarios:
            argv += ["--scenario", f"{name}.toml"]
    elif result.robust_runs is None:    # --robust without --case scores the campaign's own runs
        argv += ["--case", case]
    argv += ["--objective", cfg.objective] + (["--pulse", cfg.pulse] if cfg.pulse != "printed" else [])
    if cfg.pulse_amplitude is not None:
        argv += ["--pulse-amplitude", _number(cfg.pulse_amplitude)]
    if cfg.normalise:
        argv.append("--normalise")
    requirement = cfg.margin_requirement
    if requirement is None:
        argv += ["--require-margins", "none"]
    elif requirement != type(requirement)():      # not the default MarginRequirement
        argv += ["--require-margins", requirement.text()]
    for g, (lo, hi) in cfg.bounds.items():
        if (lo, hi) != LAWS[c.law].bounds[g]:
            argv += ["--bound", f"{g}={_number(lo)}:{_number(hi)}"]
    if result.robust is not None:
        campaign, _, samples = result.robust.rpartition(" --robust-samples ")
        argv += ["--robust", campaign, "--robust-samples", samples]
    command = shlex.join(argv)
    if result.robust is None and result.evaluator_name != "CaseEvaluator":
        command += "   # (custom evaluator)"
    lines += [f"# command: {python_comment(command)}"]
    lines += [
        f"# GA: {result.generations} generations x {cfg.population}, crossover {cfg.crossover}, "
        f"mutation {cfg.mutation}, seed {cfg.seed}" + (" (interrupted)" if result.interrupted else ""),
        f"# bounds: {bounds}",
        *([f"# normalised: each case's J over the clamped LQR cascade's on it ("
           + ", ".join(f"{k} {_number(v) if v is not None else 'fell: 1'}"
                       for k, v in result.references.items()) + ")"] if result.references else []),
        f"# objective ({cfg.objective}, cases {', '.join(result.robust_runs or cfg.cases)}): J = "
        f"{_number(result.best_objective)}, from {_number(result.initial_objective)} for the "
        "starting gains",
        (f"# own loop ({result.stability_loop}) at the {_number(c.period)} s period: spectral radius "
         f"{result.spectral_radius:.6g} (starting gains {result.initial_spectral_radius:.6g})"
         if result.stability_loop else
         f"# law {c.law} has no linear form: no spectral radius, ranked by its runs alone"
         if not result.goals else
         f"# law {c.law} has no linear form: no spectral radius or margins; ranked first by its goal "
         f"runs, it {result.goals['requirement']}: {goals_text(result.goals['best'])}"),
        *([f"# margins at the wheel command: {margins_text(result.margins['best'])}"
           + (f" (requirement {result.margins['requirement']}: "
              + ("met" if result.margins["best_meets"] else "NOT met") + ")"
              if result.margins["requirement"] is not None
              else " (no requirement: --require-margins none)")]
          if result.margins else []),
        f'law = "{c.law}"',
    ]
    units = []
    for f in law_fields(c.law):          # the common fields, then the law's own
        value = c.value(f.name)
        section, _, key = f.toml_key.rpartition(".")
        text = f'{key} = "{value}"' if f.check == "choice" else f"{key} = {_number(value)}"
        (units if section == "units" else lines).append(text)
    lines += ["", "[units]"] + units
    return "\n".join(lines) + "\n"


def margins_text(f) -> str:
    """One line of a loop's figures (analysis.requirement.figures_row)."""
    return (f"loop gain x{f['k_min']:.3g} to x{f['k_max']:.3g}, phase {f['phase_deg']:.3g} deg, "
            f"delay {f['delay_periods']:.3g} periods, slowest tau {f['time_constant']:.3g} s "
            f"(damping {f['damping']:.2g})")


def goals_text(verdicts) -> str:
    """One line of a law's goal runs (analysis.goals.RunGoals.verdicts)."""
    return ", ".join(f"{run} {r['verdict'].replace('_', ' ')}" + (
        f" ({r['pitch_pp'] or 0:.3g} rad, {r['position_pp'] or 0:.3g} m p-p)"
        if r["verdict"] == "limit_cycle" else "") for run, r in verdicts.items())


def history_csv(result: TuneResult) -> str:
    """generation,best_objective,mean_objective,median_objective; generation 0 is the initial
    population."""
    rows = ["generation,best_objective,mean_objective,median_objective"]
    rows += [f"{g},{_number(b)},{_number(m)},{_number(md)}" for g, b, m, md in result.history]
    return "\n".join(rows) + "\n"


def summary(result: TuneResult) -> dict:
    """The figures of summary.json (timings in s)."""
    cfg = result.config
    return {
        "initial_objective": result.initial_objective,
        "best_objective": result.best_objective,
        "generations": result.generations,
        "evaluations": result.evaluations,
        "wall_seconds": round(result.wall_seconds, 4),
        "setup_seconds": round(result.setup_seconds, 4),
        "simulation_seconds": round(result.simulation_seconds, 4),
        "ga_seconds": round(result.ga_seconds, 4),
        "interrupted": result.interrupted,
        "initial_gains": result.initial_gains,
        "best_gains": result.gains,
        "stability": {"loop": result.stability_loop,
                      "period": result.controller.period,
                      "spectral_radius": result.spectral_radius,
                      "initial_spectral_radius": result.initial_spectral_radius,
                      "lqr_seed": result.seeded,
                      "margins": jsonable(result.margins), "goals": jsonable(result.goals)},
        "settings": {"population": cfg.population, "generations": cfg.generations,
                     "crossover": cfg.crossover, "mutation": cfg.mutation, "seed": cfg.seed,
                     "cases": list(result.robust_runs or cfg.cases), "objective": cfg.objective, "pulse": cfg.pulse,
                     "pulse_amplitude": cfg.pulse_amplitude,
                     "bounds": {g: list(b) for g, b in cfg.bounds.items()},
                     "evaluator": result.evaluator_name,
                     "normalise": cfg.normalise, "references": result.references,
                     "requirement": (None if cfg.margin_requirement is None
                                     else cfg.margin_requirement.as_dict()),
                     "fall_penalty_per_sample": FALL_PENALTY_PER_SAMPLE},
        "cases": result.details,
    }


#: convergence.png spans at most this many decades above the lowest J it shows
CLIP_DECADES = 4


def convergence_plot(result: TuneResult, path):
    """Best and median J of each generation's survivors (log scale) as a PNG, over at most
    CLIP_DECADES decades from the lowest: a J above that (the penalty of a set that falls,
    tune.fall_penalty, which fills the first generations) is drawn at the top edge and
    marked, so it does not flatten the improvement. The mean is history.csv's, not drawn (one
    penalised survivor makes it a penalty)."""
    import numpy as np

    from .plotting import figure, save
    g = np.array([h[0] for h in result.history])
    series = {"best J": (np.array([h[1] for h in result.history], float), "C0", 2),
              "median J of the survivors": (np.array([h[3] for h in result.history], float), "0.55", 1.2)}
    shown = np.concatenate([v for v, _, _ in series.values()] + [[result.initial_objective]])
    shown = shown[np.isfinite(shown) & (shown > 0)]
    low = float(shown.min()) if shown.size else 1.0
    top = max(min(float(shown.max()) if shown.size else 1.0, low * 10 ** CLIP_DECADES), 10 * low)
    fig = figure(7, 4, dpi=100)
    ax = fig.add_subplot()
    for label, (values, colour, width) in series.items():
        ax.semilogy(g, np.minimum(values, top), color=colour, lw=width, label=label)
        off = ~(values <= top)
        if off.any():
            ax.plot(g[off], np.full(off.sum(), top), "^", color=colour, ms=5,
                    label=f"{label.split(' ')[0]} J off the chart (> {top:.3g}, a penalty)")
    if result.initial_objective <= top:
        ax.axhline(result.initial_objective, color="C3", ls="--", lw=1, label="starting gains")
    ax.set_ylim(low / 2, top * 1.5)
    from matplotlib.ticker import MaxNLocator
    ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    ax.set_xlabel("generation")
    ax.set_ylabel(f"J ({result.config.objective}, cases "
                  f"{', '.join(result.robust_runs or result.config.cases)})")
    ax.set_title("GA convergence")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    save(fig, path, tight=True)


def write_outputs(result: TuneResult, out, robot=None):
    """DIR/gains.toml, history.csv, summary.json, convergence.png, all or nothing; an
    interrupted tune writes no convergence.png (matplotlib's import and drawing take seconds: the
    best so far is written within one; history.csv holds the same numbers). An interrupt while
    the plot is drawn writes the rest and raises KeyboardInterrupt saying so."""
    names, drawn = ["gains.toml", "history.csv", "summary.json"], True
    with output_dir(out) as tmp:
        (tmp / "gains.toml").write_text(gains_toml(result, robot))
        (tmp / "history.csv").write_text(history_csv(result))
        (tmp / "summary.json").write_text(json.dumps(summary(result), indent=2) + "\n")
        if not result.interrupted:
            try:
                convergence_plot(result, tmp / "convergence.png")
                names.append("convergence.png")
            except KeyboardInterrupt:   # the GA's result is whole: kept, without its plot
                (tmp / "convergence.png").unlink(missing_ok=True)
                drawn = False
    if not drawn:
        raise KeyboardInterrupt(f"while drawing convergence.png; the tuned gains are written to {out}")
    return [Path(out) / name for name in names]


def summary_lines(result: TuneResult):
    """What `twsbgen tune` prints: the tuned gains, the own loop's spectral radius, each case's
    verdict, J and the timings (s)."""
    g = result.gains
    yield (f"tuned gains: kp1 {g['kp1']:.6g}, kd1 {g['kd1']:.6g}, kp2 {g['kp2']:.6g}, "
           f"kd2 {g['kd2']:.6g}")
    if result.stability_loop:
        yield (f"own loop ({result.stability_loop}) spectral radius {result.spectral_radius:.4g} "
               f"at T = {result.controller.period:g} s (starting gains "
               f"{result.initial_spectral_radius:.4g})")
    if result.margins:
        yield (f"margins at the wheel command: {margins_text(result.margins['best'])}"
               + ("" if result.margins["best_meets"] is None else
                  " (requirement met)" if result.margins["best_meets"] else " (requirement NOT met)"))
    if result.goals:
        yield f"goal runs ({result.goals['requirement']}): {goals_text(result.goals['best'])}"
    for case, d in result.details.get("best", {}).items():
        yield f"  case {case}: {d['verdict'].replace('_', ' ')}"
    yield (f"J {result.best_objective:.6g} (starting gains {result.initial_objective:.6g}) "
           f"after {result.generations} generations, {result.evaluations} runs evaluated, "
           f"{result.wall_seconds:.1f} s (simulation {result.simulation_seconds:.1f} s, "
           f"GA {result.ga_seconds:.1f} s)")
