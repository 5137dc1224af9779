"""Genetic-algorithm tuning of the four cascade gains, as in the paper's Sec. 3.3 and Table 1.

The GA is DEAP's (mu + lambda) evolution with ``varOr`` variation: each child is made either by
crossover (probability ``crossover``, Table 1: 0.2) or by mutation (``mutation``, 0.8), never both,
which is what Table 1's two coefficients summing to 1 mean (MATLAB ga's CrossoverFraction, DEAP's
varOr). The generation loop is DEAP's ``eaMuPlusLambda`` written out (see :func:`tune`) so that a
generation's children are simulated in one batched call and so that an interrupt can keep the
best so far. docs/tuning.md explains the mapping and the operator choice.

Genes: kp1, kd1, kp2, kd2 (the controller's units), real-valued, each in its own closed bounds
(Table 1 by default). Operators: DEAP's bounded simulated binary crossover and bounded polynomial
mutation (Deb's NSGA-II operators), which never leave the bounds. Children's genes are rounded to
:data:`SIGNIFICANT` significant digits, so the gains written to gains.toml are exactly the gains
that were simulated.

Objective (minimised): J = sum over the samples of E1(i) + E2(i), E1 the position error (m) and E2
the pitch error (rad), squared or absolute (:func:`twsbgen.simulate.objective`), summed over the
cases; a fall never beats a run that stays up (:func:`penalised_objective`). Sets are ranked by
class, then J (:class:`Scorer`): linearly unstable at the control period, missing the margins
(or, for a law with no linear form, its goal runs: twsbgen.analysis.goals), or with a run that
falls or cycles, each ranks below every set that keeps them, and tune never returns one. The
initial population: the starting gains, the LQR design as the law's gains (:func:`lqr_seed`)
and uniform random gains.

The GA only: tune's files and lines are :mod:`twsbgen.reports.tune`, its use case
:mod:`twsbgen.app.tune`, its shell :mod:`twsbgen.commands.tune`, ``--robust``'s objective
:mod:`twsbgen.robustness.tuning`.
"""

from __future__ import annotations

import math
import random
import time
from dataclasses import dataclass, field

import numpy as np

from .errors import TwsbError
from .jsonable import clean
# the objective over the cases (its own module; named here too, where tune's callers look)
from .fitness import (CASE_CHOICES, FALL_PENALTY_PER_SAMPLE, CaseEvaluator, fall_penalty,
                      penalised_objective, reference_scales)
from .laws import LAWS, TABLE1_BOUNDS
from .spec import GAINS, for_robot

__all__ = ["GENES", "TABLE1_BOUNDS", "TABLE1", "CASE_CHOICES", "OBJECTIVES", "GAConfig",
           "parse_bound", "bounds_with", "fall_penalty", "penalised_objective", "CaseEvaluator",
           "lqr_seed", "select_survivors", "TuneResult", "tune", "INSTABILITY_PENALTY",
           "FALL_PENALTY_PER_SAMPLE", "reference_scales"]

GENES = GAINS
# Table 1 of the paper (its bounds: TABLE1_BOUNDS, each law's default, Law.bounds).
TABLE1 = {"generations": 200, "population": 20, "crossover": 0.2, "mutation": 0.8}
OBJECTIVES = ("squared", "absolute")
# Genes of the children are rounded to this many significant digits (exact TOML round trip).
SIGNIFICANT = 6
# Distribution indices of the bounded operators (Deb's usual values) and the per-gene mutation
# probability of a child chosen for mutation. docs/tuning.md gives the reasons.
CROSSOVER_ETA = 15.0
MUTATION_ETA = 20.0
GENE_MUTATION_PROBABILITY = 0.5
# A linearly unstable set adds INSTABILITY_PENALTY fall penalties per unit of spectral radius
# above 1 to its J, so that among the sets that rank below every good one the GA is drawn
# towards stability, not towards unstable sets that stay up.
INSTABILITY_PENALTY = 10.0
# The radius that prices it, to this many significant digits: LAPACK's eigenvalues differ in
# their last bits between BLAS kernels (OPENBLAS_CORETYPE), and J (history.csv's mean and
# median) would carry them.
PRICED_RADIUS_DIGITS = 8


@dataclass(frozen=True)
class GAConfig:
    """The GA's settings. Bounds are (lower, upper) per gene in the controller's gain units."""
    generations: int = TABLE1["generations"]
    population: int = TABLE1["population"]
    crossover: float = TABLE1["crossover"]
    mutation: float = TABLE1["mutation"]
    seed: int = 0
    bounds: dict = field(default_factory=lambda: dict(TABLE1_BOUNDS))
    cases: tuple = ("1", "2")
    objective: str = "squared"
    pulse: str = "printed"          # case 2's reading (simulate.PULSES)
    pulse_amplitude: float | None = None    # in place of the reading: its amplitude (the input unit)
    # scenario files instead of the cases: ((name, simulate.Scenario), ...); cases are their names
    scenarios: tuple = ()
    # the margins a set's own loop must keep (analysis.requirement.MarginRequirement, or its
    # --require-margins text, "default", "none": margin_requirement reads it): a set that misses
    # them ranks below every set that keeps them; None ranks by the runs alone (Table 1's GA)
    requirement: object = "default"
    # divide each case's J by the reference design's (reference_scales); False: Table 1's sum
    normalise: bool = False

    @property
    def margin_requirement(self):
        """``requirement`` as an analysis.requirement.MarginRequirement, or None (Table 1's
        ranking by the runs alone); a text is read here ("default", "none" or the
        --require-margins syntax), so building a GAConfig imports no analysis."""
        r = self.requirement
        if not isinstance(r, str):
            return r
        from .analysis.requirement import DEFAULT_REQUIREMENT, MarginRequirement
        text = r.strip()
        return (DEFAULT_REQUIREMENT if text == "default" else None if text == "none"
                else MarginRequirement.parse(text))

    def validate(self):
        """Raise TwsbError (one line) on a setting the GA cannot run with."""
        if not isinstance(self.generations, int) or self.generations < 1:
            raise TwsbError(f"generations must be at least 1, got {self.generations}")
        if not isinstance(self.population, int) or self.population < 2:
            raise TwsbError(f"population must be at least 2 (crossover needs two parents), "
                            f"got {self.population}")
        for name in ("crossover", "mutation"):
            value = getattr(self, name)
            if not (math.isfinite(value) and 0.0 <= value <= 1.0):
                raise TwsbError(f"{name} probability must be in [0, 1], got {value}")
        if self.crossover + self.mutation > 1.0 + 1e-12:
            raise TwsbError(f"crossover + mutation must not exceed 1 (each child comes from one of "
                            f"them), got {self.crossover} + {self.mutation}")
        from .simulate import PULSES
        if self.pulse not in PULSES:
            raise TwsbError(f"unknown pulse '{self.pulse}' (choose {', '.join(PULSES)})")
        if self.objective not in OBJECTIVES:
            raise TwsbError(f"unknown objective '{self.objective}' (choose {', '.join(OBJECTIVES)})")
        if self.scenarios:
            if tuple(self.cases) != tuple(name for name, _ in self.scenarios):
                raise TwsbError("GAConfig: with scenarios, cases must be their names")
            for _, scenario in self.scenarios:
                scenario.validate()
        elif not self.cases or any(c not in ("1", "2", "noise") for c in self.cases):
            raise TwsbError(f"unknown cases {self.cases} (1, 2)")
        self.margin_requirement      # a --require-margins text that does not parse: TwsbError
        if set(self.bounds) != set(GENES):
            raise TwsbError(f"bounds are needed for exactly {', '.join(GENES)}")
        for name in GENES:
            lower, upper = self.bounds[name]
            if not (math.isfinite(lower) and math.isfinite(upper)):
                raise TwsbError(f"bound of {name} is not finite: {lower}:{upper}")
            if lower < 0:
                raise TwsbError(f"bound of {name}: gains must not be negative, got lower {lower}")
            if lower > upper:
                raise TwsbError(f"bound of {name}: lower {lower} > upper {upper}")
        return self


def parse_bound(text):
    """'kp1=0:50' -> ('kp1', 0.0, 50.0). Raises TwsbError on anything else."""
    name, sep, rest = str(text).partition("=")
    name = name.strip()
    lower, sep2, upper = rest.partition(":")
    if not sep or not sep2:
        raise TwsbError(f"bound '{text}' is not NAME=LOWER:UPPER (e.g. kp1=0:50)")
    if name not in GENES:
        raise TwsbError(f"bound '{text}': unknown gene '{name}' (choose {', '.join(GENES)})")
    try:
        lo, hi = float(lower), float(upper)
    except ValueError:
        raise TwsbError(f"bound '{text}': lower and upper must be numbers") from None
    return name, lo, hi


def bounds_with(overrides=(), law=None):
    """The bounds of ``law`` (its record's Law.bounds; None: Table 1's) with the (name, lower,
    upper) overrides applied."""
    bounds = dict(TABLE1_BOUNDS if law is None else LAWS[law].bounds)
    for name, lo, hi in overrides:
        bounds[name] = (lo, hi)
    return bounds


def lqr_seed(model, controller, bounds):
    """The discrete LQR design at the control period (analysis.cascade_gains_from_lqr, default
    weights) as the gains of ``controller``'s law, or None when it has no cascade form, the
    controller's units are not SI, or a gain lies outside ``bounds``.

    Each law's record says how (Law.seed): PD and PID take the linear gains; ANPD and NPD
    k_lin delta^(1 - c), which makes ANPD's band plus its model compensation exactly the
    design (analysis.compensation_gains) and NPD's slope at |e| = delta the design's.
    """
    from .analysis import cascade_gains_from_lqr, compensation_gains
    c = controller
    if (c.position_unit, c.angle_unit, c.output_scale) != ("m", "rad", 1.0):
        return None
    try:
        linear = cascade_gains_from_lqr(model, c.period, compensation=compensation_gains(model, c))
    except (TwsbError, ValueError, np.linalg.LinAlgError):
        return None
    seed = LAWS[c.law].seed
    gains = linear if seed is None else seed(linear, c)
    gains = {g: _round(v) for g, v in gains.items()}
    if any(not bounds[g][0] <= gains[g] <= bounds[g][1] for g in GENES):
        return None
    return gains


def select_survivors(individuals, k):
    """(mu + lambda) survivor selection: DEAP's selBest (truncation to the k best)."""
    from deap import tools
    return tools.selBest(individuals, k)


def _round(value):
    return float(f"{value:.{SIGNIFICANT}g}")


@dataclass
class TuneResult:
    """The outcome of :func:`tune`.

    controller: the ControllerSpec with the best gains; gains, initial_gains: {gene: value};
    history: [(generation, best J, mean J, median J)] from generation 0 (the initial population);
    generations: generations completed; evaluations: closed-loop runs the GA evaluated (gain sets
    evaluated x runs per set), of which ``repeats`` x runs per set were sets already simulated,
    answered from the memo of a CaseEvaluator's fitnesses; *_seconds: wall time in total, in set-up (building and
    JIT-compiling the closed loop), in the evaluator (simulation: the batched runs and their
    metrics), in the GA's own bookkeeping (variation, selection, statistics, progress); the rest
    of wall_seconds is the final per-case check of the starting and best gains (``details``).
    """
    controller: object
    config: GAConfig
    gains: dict
    initial_gains: dict
    best_objective: float
    initial_objective: float
    history: list
    generations: int
    evaluations: int
    wall_seconds: float
    simulation_seconds: float
    ga_seconds: float
    setup_seconds: float
    interrupted: bool
    evaluator_name: str
    details: dict = field(default_factory=dict)
    robust: str | None = None     # set by app.tune: "CAMPAIGN.toml --robust-samples N"
    robust_runs: tuple | None = None  # set by app.tune: the campaign's runs, when --case was not given
    spectral_radius: float = float("nan")           # the best gains' own loop, sampled
    initial_spectral_radius: float = float("nan")   # the starting gains'
    stability_loop: str = ""                        # which loop (analysis.own_loop)
    seeded: dict | None = None                      # the LQR seed of the initial population
    # the own loop's margins at the wheel command (analysis.requirement): {"requirement": its
    # text or None, "best"/"initial": figures_row, "best_meets": bool}; None without a linear form
    margins: dict | None = None
    goals: dict | None = None   # a law without a linear form: its goal runs (RunGoals.summary)
    # with --normalise: {case: the reference design's J that case's J is divided by, or None}
    references: dict | None = None
    repeats: int = 0                                # gain sets evaluated again from the memo


class GeneSpace:
    """The genes tune searches (GENES within ``bounds``; equal bounds fix a gene) and DEAP's
    operators on them: SBX crossover and polynomial mutation within the bounds, each child's
    genes quantised (:func:`_round`) and clamped. ``names``/``base_cp``: the ClosedLoop's
    control-parameter names and vector, the fixed genes written into it."""

    def __init__(self, bounds, names, base_cp):
        from deap import base, tools
        self._tools = tools     # DEAP stays out of the CLI's start-up: imported when tune runs
        self.free = [g for g in GENES if bounds[g][0] < bounds[g][1]]
        self.fixed = {g: bounds[g][0] for g in GENES if g not in self.free}
        if not self.free:
            raise TwsbError("every gene is fixed by its bounds: nothing to tune")
        self.low = [bounds[g][0] for g in self.free]
        self.up = [bounds[g][1] for g in self.free]
        self.columns = [names.index(g) for g in self.free]
        self.names, self.base_cp = names, base_cp
        for g, value in self.fixed.items():
            base_cp[names.index(g)] = value

        class Fitness(base.Fitness):
            weights = (-1.0, -1.0)      # (class, J): lexicographic, the class first

        class Individual(list):
            def __init__(self, values):
                super().__init__(values)
                self.fitness = Fitness()
        self.Individual = Individual

    def quantise(self, ind):
        for i, (lo, hi) in enumerate(zip(self.low, self.up)):
            ind[i] = min(max(_round(ind[i]), lo), hi)
        return ind

    def mate(self, a, b):
        a, b = self._tools.cxSimulatedBinaryBounded(a, b, eta=CROSSOVER_ETA, low=self.low, up=self.up)
        return self.quantise(a), self.quantise(b)

    def mutate(self, ind):
        ind, = self._tools.mutPolynomialBounded(ind, eta=MUTATION_ETA, low=self.low, up=self.up,
                                          indpb=GENE_MUTATION_PROBABILITY)
        return (self.quantise(ind),)

    def clone(self, ind):
        """What DEAP's default clone (deepcopy) gives, a new list of the genes (floats) and a
        fitness with the same wvalues (Fitness.__deepcopy__), without deepcopy's walk."""
        child = self.Individual(ind)
        child.fitness.wvalues = ind.fitness.wvalues
        return child

    def cp_sets(self, genes):
        """The control-parameter vectors (B x ncp) of gene sets ``genes`` (B x free genes)."""
        cp = np.tile(self.base_cp, (len(genes), 1))
        cp[:, self.columns] = np.array(genes, dtype=float)
        return cp

    def toolbox(self):
        from deap import base
        toolbox = base.Toolbox()
        toolbox.register("clone", self.clone)
        toolbox.register("mate", self.mate)
        toolbox.register("mutate", self.mutate)
        toolbox.register("select", select_survivors)
        return toolbox


class Scorer:
    """The fitness (class, J) of individuals: one evaluator call per batch of sets without a
    valid fitness. Class, lower first: 0, the set's own loop keeps the margin ``requirement``
    (analysis.requirement), or a law without a linear form meets its ``goals`` (RunGoals; always
    with neither) and its runs are good; 1, it keeps them but the evaluator's ``assess`` marks a
    run bad (a fall, a limit cycle); in [2, 3), it misses the margins or goals, 2 + d / (1 + d)
    with d their deficit, so the GA climbs towards them; 3, its own loop is linearly
    unstable at the control period (``stability``: BandStability), its J grown with the
    spectral radius above 1 (INSTABILITY_PENALTY x ``fall_cost``).

    A CaseEvaluator is a function of the gain set (a run gives the same bits in any batch), so
    a set met again (a child none of whose genes changed: 14 % of Table 1's GA) takes the
    fitness it had instead of being simulated again. Other evaluators are called for every set.
    ``timing``: simulation seconds, runs evaluated, sets met again."""

    def __init__(self, evaluator, stability, space: GeneSpace, runs_per_set=1, fall_cost=None,
                 requirement=None, goals=None):
        self.evaluator, self.stability, self.space = evaluator, stability, space
        self.requirement, self.goals = requirement, goals   # goals: analysis.goals.RunGoals
        self.runs_per_set, self.fall_cost = runs_per_set, fall_cost
        self.memo = {} if isinstance(evaluator, CaseEvaluator) else None
        self.timing = {"simulation": 0.0, "evaluations": 0, "repeats": 0}

    def evaluate(self, individuals):
        """Set the fitness of the individuals without a valid one (the sets not in the memo
        evaluated once each, in one evaluator call)."""
        todo = [ind for ind in individuals if not ind.fitness.valid]
        if not todo:
            return
        if self.memo is None:
            for ind, fitness in zip(todo, self.fitnesses(todo)):
                ind.fitness.values = fitness
        else:
            new = list(dict.fromkeys(tuple(ind) for ind in todo if tuple(ind) not in self.memo))
            if new:
                self.memo.update(zip(new, self.fitnesses(new)))
            for ind in todo:
                ind.fitness.values = self.memo[tuple(ind)]
            self.timing["repeats"] += len(todo) - len(new)
        self.timing["evaluations"] += len(todo) * self.runs_per_set

    def fitnesses(self, todo):
        """[(class, J)] of the gain sets ``todo`` (sequences of the free genes)."""
        from .analysis import STABILITY_TOLERANCE
        cp_sets = self.space.cp_sets(todo)
        t0 = time.perf_counter()
        # an evaluator that can start its runs (CaseEvaluator.start) runs them on its helper
        # threads while this one computes the margins' figures
        runs = (self.evaluator.start(cp_sets) if hasattr(self.evaluator, "start") else None)
        started = time.perf_counter()
        # the margins' figures only when they rank (they cost some 10 spectral radii)
        figures = (self.stability.figures(cp_sets, self.space.names)
                   if self.requirement is not None else None)
        radius = (figures["radius"] if figures is not None
                  else self.stability.radius(cp_sets, self.space.names))
        unstable = radius >= 1.0 - STABILITY_TOLERANCE
        margins = self.requirement.deficit(figures) if figures is not None else None
        t1 = time.perf_counter()
        if runs is not None:
            # a set's runs' verdicts (bad) rank it only where its loop is stable with its
            # margins: the evaluator skips the limit-cycle test of the others
            values, bad = runs(None if margins is None else ~unstable & (margins <= 0))
        elif hasattr(self.evaluator, "assess"):
            values, bad = self.evaluator.assess(cp_sets)
        else:
            values, bad = self.evaluator(cp_sets), False
        values = np.asarray(values, dtype=float).reshape(-1)
        self.timing["simulation"] += started - t0 + time.perf_counter() - t1
        if values.shape != (len(todo),):
            raise TwsbError(f"the evaluator returned {values.shape[0]} objectives for {len(todo)} "
                            "gain sets")
        values = np.where(np.isfinite(values), values, np.inf)
        bad = np.broadcast_to(np.asarray(bad, bool), values.shape)
        t0 = time.perf_counter()    # the goal runs are simulation time too
        deficit = (margins if margins is not None
                   else self.goals.deficit(cp_sets) if self.goals else np.zeros(len(todo)))
        self.timing["simulation"] += (time.perf_counter() - t0) * (self.goals is not None)
        fragile = np.where(deficit > 0, 2.0 + deficit / (1.0 + deficit), 0.0)
        rank = np.where(unstable, 3.0, np.where(fragile > 0, fragile, bad.astype(float)))
        if self.fall_cost is not None:
            priced = np.array([clean(r, PRICED_RADIUS_DIGITS) for r in radius.tolist()])
            values = values + np.where(unstable, INSTABILITY_PENALTY * self.fall_cost
                                       * (priced - 1.0 + STABILITY_TOLERANCE), 0.0)
        return [(float(r), float(value)) for value, r in zip(values, rank)]


def _margins(stability, requirement, gains, initial_gains):
    """TuneResult.margins: the own loop's figures for the best and the starting gains."""
    from .analysis.requirement import figures_row
    figures = stability.figures([gains, initial_gains])
    if figures is None:
        return None
    best, initial = figures_row(figures, 0), figures_row(figures, 1)
    return {"requirement": None if requirement is None else requirement.text(), "best": best,
            "initial": initial,
            "best_meets": None if requirement is None else not requirement.shortfalls(best)}


def tune(model, controller, config: GAConfig = GAConfig(), evaluator=None, threads: int = 2,
         progress: bool = False, closed_loop=None) -> TuneResult:
    """Tune kp1, kd1, kp2, kd2 of ``controller`` on ``model`` with the GA of Table 1.

    model: twsbgen.model.Model; controller: ControllerSpec (the other fields are kept);
    config: GAConfig (validated here); evaluator: optional callable, cp_sets (B x ncp array in
    ClosedLoop.control_names order) -> objective array (B,), lower is better (default: a
    :class:`CaseEvaluator` over config.cases on a compiled ClosedLoop); it may have an int
    attribute ``runs_per_set`` (closed-loop simulations per gain set, default 1) for the count.
    progress: show a tqdm bar (generation, best J, time left) on stderr; threads: threads of
    the default evaluator's batches; closed_loop: a ClosedLoop of this model and controller to
    reuse (its compiled functions are cached), else one is built.

    The loop is DEAP's eaMuPlusLambda with mu = lambda = population: the initial population (the
    controller's gains, the LQR seed of :func:`lqr_seed` when it exists, then uniform random
    gains in the bounds) is evaluated, then each generation makes lambda children with varOr,
    evaluates them in one evaluator call, and keeps the mu best of parents + children (selBest),
    so the best never gets worse and can never be worse than the starting gains. The fitness is
    (class, J), compared in that order (:class:`Scorer`): 0 when the set's own loop keeps
    config.margin_requirement's margins and its runs are good; 1 when (with an evaluator that has
    ``assess``, as CaseEvaluator) a run falls or ends in a limit cycle; 2 to 3 when it misses
    the margins (graded by how far); 3 when it is linearly unstable at the control period, its J
    grown with the spectral radius above 1 (INSTABILITY_PENALTY, for an evaluator with a
    ``fall_cost``). TwsbError naming the stopping class when no set of class 0 was found. A
    KeyboardInterrupt after a set of class 0 returns the best so far, interrupted=True (else it
    propagates). DEAP's global ``random`` is seeded with config.seed and restored."""
    from deap import algorithms

    from .simulate import ClosedLoop

    start = time.perf_counter()
    config.validate()
    # the limits the loop runs under (the robot's input limit unless set): gains.toml's too
    controller = for_robot(controller, model.spec)
    bounds = config.bounds
    initial_gains = {g: float(getattr(controller, g)) for g in GENES}
    for g in GENES:
        lower, upper = bounds[g]
        if not lower <= initial_gains[g] <= upper:
            raise TwsbError(f"the starting gain {g} = {initial_gains[g]} of {controller.path} lies "
                            f"outside its bounds [{lower}, {upper}]: widen them (--bound "
                            f"{g}=LOWER:UPPER) or start from gains inside them")
    if closed_loop is None:
        closed_loop = ClosedLoop(model, controller, compile=evaluator is None)
    if evaluator is None:
        evaluator = CaseEvaluator(closed_loop, config.cases, config.objective, threads, config.pulse,
                                  config.scenarios, config.pulse_amplitude)
    space = GeneSpace(bounds, closed_loop.control_names, closed_loop.control_parameters())
    from .analysis import BandStability, RunGoals, ranked_by_goals
    stability = BandStability(model, controller)
    # a law without a linear form has no margins: its goal runs rank it (analysis.goals)
    goals = (RunGoals(closed_loop if closed_loop.compile else ClosedLoop(model, controller, True),
                      threads) if ranked_by_goals(controller.law, config.margin_requirement) else None)
    seed_gains = lqr_seed(model, controller, bounds)
    references = None
    if config.normalise:
        if not hasattr(evaluator, "scenarios"):
            raise TwsbError("--normalise needs tune's own objective (cases, scenario files or --robust)")
        evaluator.scales, references = reference_scales(model, controller, evaluator.scenarios,
                                                        config.objective)
        references = dict(zip(evaluator.cases, references))
    scorer = Scorer(evaluator, stability, space, int(getattr(evaluator, "runs_per_set", 1)),
                    getattr(evaluator, "fall_cost", None), config.margin_requirement, goals)
    toolbox = space.toolbox()
    Individual = space.Individual
    free, fixed, low, up, quantise = space.free, space.fixed, space.low, space.up, space.quantise
    evaluate, timing = scorer.evaluate, scorer.timing

    def generation_record(number, survivors):
        # "best" is the J of the best-ranked set (class first), which a set that misses the
        # margins with a lower J does not displace
        values = [ind.fitness.values[1] for ind in survivors]
        best = toolbox.select(survivors, 1)[0].fitness.values[1]
        return (number, float(best), float(np.mean(values)), survivors, float(np.median(values)))

    saved_state = random.getstate()
    random.seed(config.seed)
    bar, interrupted = None, False
    # history[g] = (g, best J, mean J, survivors of generation g (the last's alone kept), median
    # J): appending a record commits a generation, so an interrupt anywhere leaves a consistent state.
    history = []
    try:
        population = [Individual([initial_gains[g] for g in free])]
        if seed_gains is not None and any(seed_gains[g] != initial_gains[g] for g in free):
            population.append(Individual([seed_gains[g] for g in free]))
        while len(population) < config.population:
            population.append(quantise(Individual([random.uniform(lo, hi) for lo, hi in zip(low, up)])))
        setup = time.perf_counter() - start
        evaluate(population)
        initial_objective = population[0].fitness.values[1]
        history.append(generation_record(0, population))
        from .progress import bar as progress_bar
        bar = progress_bar("tune", config.generations, "gen", wanted=progress, leave=True)
        bar.set_postfix_str(f"best J {history[-1][1]:.6g}")
        try:
            for generation in range(1, config.generations + 1):
                parents = history[-1][3]
                offspring = algorithms.varOr(parents, toolbox, config.population,
                                             config.crossover, config.mutation)
                evaluate(offspring)
                history.append(generation_record(
                    generation, toolbox.select(parents + offspring, config.population)))
                history[-2] = (*history[-2][:3], None, history[-2][4])   # only the last's are read
                bar.set_postfix_str(f"best J {history[-1][1]:.6g}", refresh=False)
                bar.update(1)
        except KeyboardInterrupt:
            interrupted = True
    finally:
        if bar is not None:
            bar.close()
        random.setstate(saved_state)

    loop_end = time.perf_counter()
    best = toolbox.select(history[-1][3], 1)[0]
    gains = dict(fixed)
    gains.update(zip(free, (float(v) for v in best)))
    gains = {g: gains[g] for g in GENES}
    best_objective = best.fitness.values[1]
    rank, tried = best.fitness.values[0], f"({timing['evaluations']} runs evaluated)"
    if interrupted and rank > 0:
        raise KeyboardInterrupt     # no set worth keeping yet: an interrupt, not a failed tune
    if rank > 0:        # named by the class that stopped it (Scorer): the message names the cause
        raise TwsbError(
            f"no gain set the GA tried {tried} is linearly stable at upright at the "
            f"{controller.period:g} s period: start from gains that are (twsbgen analyze "
            "--require-stable), or change --bound" if rank >= 3 else
            f"no gain set the GA tried {tried} keeps the margins {config.margin_requirement.text()} "
            "at upright: start from gains that do (twsbgen analyze --require-stable), give more "
            "generations, change --bound or --require-margins" if rank >= 2 and goals is None else
            f"no gain set the GA tried {tried} {RunGoals.text}: give more generations, change "
            "--bound, or --require-margins none (Table 1's ranking by the runs alone)" if rank >= 2 else
            f"every linearly stable gain set the GA tried {tried} falls or holds a limit cycle in "
            f"its runs ({', '.join(getattr(evaluator, 'cases', config.cases))}): give more generations, "
            "change --bound, or a scenario it can go through (--pulse-amplitude, --case, --scenario)")
    tuned = controller.replace(**gains)     # (bound to the robot above: its limits included)
    details = {}
    if isinstance(evaluator, CaseEvaluator) and not interrupted:
        cp_best = closed_loop.control_parameters(**gains)
        cp_start = closed_loop.control_parameters(**initial_gains)
        details = {"initial": evaluator.details(cp_start), "best": evaluator.details(cp_best)}
    wall = time.perf_counter() - start
    return TuneResult(
        controller=tuned, config=config, gains=gains, initial_gains=initial_gains,
        best_objective=float(best_objective), initial_objective=float(initial_objective),
        history=[(*h[:3], h[4]) for h in history], generations=len(history) - 1, evaluations=timing["evaluations"],
        wall_seconds=wall, simulation_seconds=timing["simulation"],
        ga_seconds=max(loop_end - start - setup - timing["simulation"], 0.0),
        setup_seconds=setup, interrupted=interrupted,
        evaluator_name=getattr(evaluator, "__name__", type(evaluator).__name__), details=details,
        margins=_margins(stability, config.margin_requirement, gains, initial_gains),
        goals=goals and goals.summary(*(closed_loop.control_parameters(**g) for g in (gains, initial_gains))),
        references=references,
        spectral_radius=float(stability.radius([gains])[0]),
        initial_spectral_radius=float(stability.radius([initial_gains])[0]),
        stability_loop=stability.loop or "", seeded=seed_gains, repeats=timing["repeats"])
