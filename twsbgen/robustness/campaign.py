"""Campaign files: what a robustness campaign varies and how it is drawn (docs/robustness.md).

This module owns the campaign description: :class:`Variable` (one drawn quantity, its support
and how it is drawn), :class:`Campaign` (a parsed file bound to one robot, with the seeded draw
of sample ``i`` and its noise levels) and :func:`load_campaign`, which reads and validates a
campaign TOML file (spreads, noise, delays, torque-limit and disturbance scales, scenarios: the
paper's cases and scenario files) and refuses a bad one with a SpecError naming the file, the
key and the problem before anything runs. The LIMITS table bounds what a file may ask for
(draws, spreads, delays, steps per closed loop, memory per chunk), so an absurd number is
refused in a moment with the number and the limit instead of hanging, crashing or filling the
memory later.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from ..errors import SpecError, TwsbError
from ..spec import number, positive_kind, read_toml, table

__all__ = ["Variable", "Campaign", "load_campaign", "NOISE_CHANNELS", "NOISE_UNITS",
           "DISTRIBUTIONS", "TRUNCATE_SIGMAS", "WILDCARD_KINDS", "wildcard_kind", "DEFAULT_CHUNK", "SCENARIO_KEYS",
           "LIMITS", "BYTES_PER_RUN_STEP"]

# Measurement vector order of the control law (controllers.MEASUREMENT).
NOISE_CHANNELS = {"wheel": (0, 1), "wheel_rate": (2, 3), "pitch": (4,), "pitch_rate": (5,)}
NOISE_UNITS = {"wheel": "rad", "wheel_rate": "rad/s", "pitch": "rad", "pitch_rate": "rad/s"}
DISTRIBUTIONS = ("uniform", "normal")
TRUNCATE_SIGMAS = 3.0        # normal draws are redrawn until within +-3 sigma of the nominal
# What [parameters."*"] draws: every parameter of a kind below, by its unit's dimensions (pint's:
# N m/A and V s/rad are one), uniform within +-relative of its value (the table's relative, or
# the kind's default here, docs/robustness.md); every other dimension is "other". Each default
# is below 1/3, so it may also be drawn normal (3 sigma stays above zero).
WILDCARD_KINDS = (  # (kind, dimensions, default relative spread)
    ("mass", {"[mass]": 1}, 0.05),
    ("length", {"[length]": 1}, 0.05),
    ("inertia", {"[mass]": 1, "[length]": 2}, 0.2),
    ("motor constant", {"[mass]": 1, "[length]": 2, "[time]": -2, "[current]": -1}, 0.1),
    ("resistance", {"[mass]": 1, "[length]": 2, "[time]": -3, "[current]": -2}, 0.1),
    ("friction", {"[mass]": 1, "[length]": 2, "[time]": -1}, 0.3),   # N m s/rad
    ("friction", {"[mass]": 1, "[time]": -1}, 0.3),                  # N s/m
    ("other", None, 0.1),
)
# What "*" never draws (name the parameter to draw it).
WILDCARD_EXCLUDED = (
    ({"[length]": 1, "[time]": -2}, "an acceleration (gravity): a constant of the place, not of the build"),
    ({}, "dimensionless (a gear ratio, a count, pi): structural"),
)
DEFAULT_CHUNK = 1000
# What a campaign may ask for. Each is far above any campaign of the paper robot (10,000 draws
# of 10 s at 10 ms, delays of a few periods) and far below what hangs or exhausts a machine.
LIMITS = {
    "samples": 1_000_000,          # draws of one campaign
    "rows": 2_500_000,             # closed loops (draws x cases x controllers): samples.csv rows
    "chunk_size": 100_000,         # draws per chunk
    "relative": 10.0,              # a relative spread, as a fraction of the nominal value
    "magnitude": 1e12,             # any bound, noise level or scenario number, in SI units
    "delay": 100,                  # a delay, in control periods (each period adds 6 states)
    "delay_pairs": 64,             # (measurement, actuation) pairs: one compiled loop each
    "steps": 1_000_000,            # control periods per closed loop (duration / period)
    "chunk_memory": 2 * 2**30,     # bytes a worker holds for one chunk (estimate)
}
# Bytes held per closed loop and control period while a chunk runs: the batch inputs and
# outputs (reference, disturbance, noise, outputs: 25 doubles), the drawn noise (6) and the
# sampled result arrays (about 10): measured on the paper robot.
BYTES_PER_RUN_STEP = 8 * 41

SCENARIO_KEYS = ("duration", "initial_tilt", "reference", "distance", "start", "v_max", "a_max",
                 "j_max", "pulse_amplitude", "pulse_angle", "pulse_centre", "pulse_width")


@dataclass(frozen=True)
class Variable:
    """One drawn quantity of a campaign.

    name: column name in samples.csv; unit: its unit; nominal: its value without spread;
    distribution: "uniform", "normal" (truncated at +-3 sigma) or "integer" (uniform on the
    whole numbers low..high); width: the uniform half-width or the normal standard deviation;
    low, high: the support, every draw lies in [low, high]; source: how the file wrote it.
    """
    name: str
    unit: str
    nominal: float
    distribution: str
    width: float
    low: float
    high: float
    source: str

    @property
    def varied(self):
        return self.high > self.low

    def draw(self, rng: np.random.Generator) -> float:
        if not self.varied:
            return self.low
        if self.distribution == "integer":
            return float(rng.integers(int(self.low), int(self.high) + 1))
        if self.distribution == "uniform":
            return float(rng.uniform(self.low, self.high))
        while True:  # truncated normal: redraw outside the support (expected 1.003 draws)
            value = self.nominal + self.width * float(rng.standard_normal())
            if self.low <= value <= self.high:
                return value

    def describe(self):
        if not self.varied:
            return f"{self.name} = {self.low:g} {self.unit}".rstrip()
        if self.distribution == "integer":
            return f"{self.name}: whole numbers {int(self.low)} to {int(self.high)}, uniform"
        if self.distribution == "uniform":
            return (f"{self.name}: uniform on [{self.low:.6g}, {self.high:.6g}] {self.unit} "
                    f"({self.source})").replace("  ", " ")
        return (f"{self.name}: normal, sigma {self.width:.6g} {self.unit}, truncated to "
                f"[{self.low:.6g}, {self.high:.6g}] ({self.source})").replace("  ", " ")


@dataclass
class Campaign:
    """A parsed campaign file, bound to one robot.

    parameters: Variables of robot parameters (robot order); extras: torque_limit_scale,
    disturbance_scale and ranged noise levels; delays: measurement_delay, actuation_delay
    (whole control periods); noise: fixed standard deviation per channel (NOISE_CHANNELS) or
    the name of the Variable that draws it; cases: the paper's cases that run; scenario: the
    Scenario fields of those cases other than the case; scenario_files: the scenario files the
    file names (``[scenarios] files``, resolved against the campaign file's folder; read by
    the caller, not here); named: ((name, Scenario, source path), ...), the scenario files
    that run, attached with :meth:`with_scenarios`; cases_given: whether the file lists
    ``cases`` (without it, named scenarios run alone).
    """
    path: Path
    digest: str
    description: str
    parameters: list
    extras: list
    delays: list
    noise: dict
    noise_configured: bool
    cases: tuple
    scenario: dict
    samples: int
    seed: int
    chunk_size: int
    parameter_index: dict = field(default_factory=dict)   # parameter name -> index in p
    scenario_files: tuple = ()
    named: tuple = ()
    cases_given: bool = True
    excluded: tuple = ()    # ((name, why), ...): the parameters [parameters."*"] does not draw

    def with_scenarios(self, named):
        """This campaign running the scenario files ``named`` ((name, Scenario, source), the
        name a file's stem): after the cases the file lists, or alone when it lists none.
        SpecError naming the source for a name that is a case's (or the summary's "all"),
        taken twice, or not a plain word (it is a cell of samples.csv and summary.md)."""
        from ..simulate import CASES
        seen = set()
        for name, _, source in named:
            if name in CASES + ("all",):
                raise SpecError(source, None, f"a scenario file may not be named like a case "
                                f"({', '.join(CASES)}) or 'all': rename it")
            if not re.fullmatch(r"[\w.+-]+", name):
                raise SpecError(source, None, f"the scenario name '{name}' (the file's stem) may "
                                "hold only letters, digits and _ . + -: rename the file")
            if name in seen:
                raise SpecError(source, None, f"two scenario files are named '{name}'")
            seen.add(name)
        cases = self.cases if self.cases_given or not named else ()
        return dataclasses.replace(self, named=tuple(named), cases=cases)

    @property
    def runs(self):
        """What each draw runs, in order: the cases, then the scenario files' names."""
        return tuple(self.cases) + tuple(name for name, _, _ in self.named)

    def scenario_of(self, run: str):
        """The Scenario of ``run`` (a case or a scenario file's name)."""
        for name, scenario, _ in self.named:
            if name == run:
                return scenario
        return self.make_scenario(run)

    def noise_key(self, run: str) -> int:
        """The last number of the spawn key of a draw's sensor noise in ``run``: a case's
        position in CASES, a scenario file's position among the files after them."""
        from ..simulate import CASES
        if run in CASES:
            return CASES.index(run)
        return len(CASES) + [name for name, _, _ in self.named].index(run)

    @property
    def variables(self):
        """Every drawn quantity, in draw order (what samples.csv lists)."""
        return self.parameters + self.extras + self.delays

    @property
    def varied(self):
        return [v for v in self.variables if v.varied]

    def draw(self, seed: int, index: int) -> dict:
        """The values of draw ``index`` (a global sample number): {variable name: value}."""
        rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(index, 0)))
        out = {}
        for group in self._draw_groups:
            if isinstance(group, Variable):
                out[group.name] = group.draw(rng)
            else:   # (names, lows, widths) of consecutive uniform variables
                names, lows, widths = group
                out.update(zip(names, (lows + widths * rng.random(len(names))).tolist()))
        return out

    @cached_property
    def _draw_groups(self):
        """The variables in draw order, each run of consecutive uniform ones as one
        (names, lows, high - low): rng.uniform(low, high) is low + (high - low) * the next
        double of the stream (numpy's random_uniform), so one rng.random(n) and two array
        operations give the values Variable.draw gives one at a time, in a fifth of the time
        (tests/test_robustness.py compares them)."""
        groups = []
        for v in self.variables:
            if v.varied and v.distribution == "uniform":
                if not groups or isinstance(groups[-1], Variable):
                    groups.append(([], [], []))
                for column, value in zip(groups[-1], (v.name, v.low, v.high)):
                    column.append(value)
            else:
                groups.append(v)
        return [g if isinstance(g, Variable)
                else (g[0], np.array(g[1]), np.array(g[2]) - np.array(g[1])) for g in groups]

    def noise_sigma(self, values: dict, scenario) -> np.ndarray | None:
        """Standard deviation (6,) of the measurement noise of a draw in ``scenario``, None if
        none: the campaign's [noise] levels, or without them the scenario's own (case "noise",
        a scenario file with [noise])."""
        sigma = np.zeros(6)
        if self.noise_configured:
            for channel, level in self.noise.items():
                sigma[list(NOISE_CHANNELS[channel])] = values[level] if isinstance(level, str) else level
        elif scenario.has_noise:  # the scenario's own levels, drawn afresh for every sample
            sigma[[0, 1]] = scenario.noise_wheel
            sigma[4] = scenario.noise_pitch
        return sigma if sigma.any() else None

    def make_scenario(self, case: str):
        from ..simulate import Scenario
        return Scenario(case=case, **self.scenario)

    def check_budget(self, period, controllers=1, samples=None, chunk_size=None,
                     samples_option="--samples"):
        """Refuse (SpecError naming the file and key, or the option that set it) a campaign
        that would exceed LIMITS once run at control ``period`` (s) with ``controllers`` gain
        files; ``samples`` and ``chunk_size`` are command-line overrides (None: the file's)."""
        def fail(key, option, given, problem):
            if given is not None:
                raise TwsbError(f"{option}: {problem}")
            raise SpecError(self.path, key, problem)

        n = self.samples if samples is None else samples
        if n > LIMITS["samples"]:
            fail("samples", samples_option, samples,
                 f"{n} draws is above the limit of {LIMITS['samples']}")
        rows = n * len(self.runs) * controllers
        if rows > LIMITS["rows"]:
            fail("samples", samples_option, samples,
                 f"{n} draws x {len(self.runs)} scenarios x {controllers} controllers is {rows} "
                 f"closed loops, above the limit of {LIMITS['rows']}")
        chunk = self.chunk_size if chunk_size is None else chunk_size
        if chunk > LIMITS["chunk_size"]:
            fail("chunk_size", "--chunk-size", chunk_size,
                 f"{chunk} draws per chunk is above the limit of {LIMITS['chunk_size']}")
        sources = [(self.make_scenario(c), self.path, "scenarios.duration") for c in self.cases]
        sources += [(scenario, source, "duration") for _, scenario, source in self.named]
        steps = 0.0
        for scenario, source, key in sources:   # the longest run sizes a chunk
            duration = float(scenario.duration)
            if duration / period > LIMITS["steps"]:
                raise SpecError(source, key, f"{duration:g} s at the {period:g} s control period "
                                f"is {duration / period:.4g} steps per closed loop, above the "
                                f"limit of {LIMITS['steps']}")
            steps = max(steps, duration / period)
        memory = min(chunk, n) * math.ceil(steps) * BYTES_PER_RUN_STEP
        if memory > LIMITS["chunk_memory"]:
            key = "chunk_size" if chunk_size is None else None
            problem = (f"a chunk of {min(chunk, n)} draws of {math.ceil(steps)} steps needs about "
                       f"{memory / 2**30:.3g} GiB, above the limit of "
                       f"{LIMITS['chunk_memory'] / 2**30:g} GiB; use a smaller chunk size")
            if key is None:
                raise TwsbError(f"--chunk-size: {problem}")
            raise SpecError(self.path, key, problem)


def _whole(value, path, key):
    """value as a whole number (spec.number, then a whole-number check)."""
    value = number(value, path, key)
    if value != int(value):
        raise SpecError(path, key, f"expected a whole number, got {value}")
    return int(value)


def _spread(info, name, unit, nominal, path, key, positive, allow_zero=False):
    """A Variable from a spread table {relative|absolute|range, distribution}."""
    if not isinstance(info, dict):
        raise SpecError(path, key, "expected a table with relative, absolute or range")
    unknown = set(info) - {"relative", "absolute", "range", "distribution"}
    if unknown:
        raise SpecError(path, f"{key}.{sorted(unknown)[0]}",
                        "unknown key (relative, absolute, range, distribution)")
    given = [k for k in ("relative", "absolute", "range") if k in info]
    if len(given) != 1:
        raise SpecError(path, key, "give exactly one of relative, absolute or range")
    how = given[0]
    distribution = info.get("distribution", "uniform")
    if distribution not in DISTRIBUTIONS:
        raise SpecError(path, f"{key}.distribution",
                        f"unknown distribution '{distribution}' (uniform, normal)")
    kind = {"kg": "masses", "m": "lengths"}.get(unit, "values")
    if how == "range":
        bounds = info["range"]
        if not isinstance(bounds, list) or len(bounds) != 2:
            raise SpecError(path, f"{key}.range", "expected [low, high]")
        low, high = (number(b, path, f"{key}.range") for b in bounds)
        if low > high:
            raise SpecError(path, f"{key}.range", f"low {low} is above high {high}")
        if distribution != "uniform":
            raise SpecError(path, f"{key}.distribution", "a range is drawn uniformly")
        width, centre, source = (high - low) / 2, nominal, f"range [{low:g}, {high:g}]"
    else:
        amount = number(info[how], path, f"{key}.{how}")
        if amount < 0:
            raise SpecError(path, f"{key}.{how}", f"spread must not be negative, got {amount}")
        width = amount * abs(nominal) if how == "relative" else amount
        centre = nominal
        reach = width if distribution == "uniform" else TRUNCATE_SIGMAS * width
        low, high = nominal - reach, nominal + reach
        source = (f"{how} {amount:g}" + (f" {unit}" if how == "absolute" and unit else "")
                  + (f", sigma truncated at {TRUNCATE_SIGMAS:g}" if distribution == "normal" else ""))
    if how == "relative" and amount > LIMITS["relative"]:
        raise SpecError(path, f"{key}.relative", f"relative spread {amount:g} is above the limit "
                        f"of {LIMITS['relative']:g} ({LIMITS['relative'] * 100:g} % of the nominal value)")
    _within(max(abs(low), abs(high)), path, f"{key}.{how}", "this spread reaches")
    if positive and (low < 0 or (low == 0 and not allow_zero)):
        detail = ("draws are truncated at 3 sigma, so nominal - 3 sigma must be > 0"
                  if distribution == "normal" and how != "range" else "its lower end must be > 0")
        raise SpecError(path, key, f"this spread draws non-positive {kind} "
                        f"(down to {low:.6g} {unit}); {detail}".replace(" ;", ";"))
    return Variable(name, unit, centre, distribution, width, low, high, source)


def _within(magnitude, path, key, what):
    """Refuse a number beyond LIMITS["magnitude"] (inf included: 3 sigma of 1e308 overflows)."""
    if not magnitude <= LIMITS["magnitude"]:
        raise SpecError(path, key, f"{what} {magnitude:g}, above the limit of {LIMITS['magnitude']:g}")


def _delay(value, name, path, key):
    if isinstance(value, list):
        if len(value) != 2:
            raise SpecError(path, key, "expected a number of periods or [low, high]")
        bounds = value
    else:
        bounds = [value, value]
    out = []
    for b in bounds:
        periods = number(b, path, key)
        if periods != int(periods):
            raise SpecError(path, key, f"delay must be a whole number of control periods, got {periods}")
        if periods < 0:
            raise SpecError(path, key, f"delay must not be negative, got {int(periods)}")
        if periods > LIMITS["delay"]:
            raise SpecError(path, key, f"a delay of {periods:g} control periods is above the limit "
                            f"of {LIMITS['delay']}")
        out.append(int(periods))
    if out[0] > out[1]:
        raise SpecError(path, key, f"low {out[0]} is above high {out[1]}")
    return Variable(name, "periods", float(out[0]), "integer", 0.0, float(out[0]), float(out[1]),
                    f"whole periods {out[0]}..{out[1]}")


def wildcard_kind(parameter):
    """(kind, default relative spread, None) of a robot parameter that [parameters."*"] draws
    (WILDCARD_KINDS), or (None, None, why not)."""
    from ..units import dimensions

    if parameter.value == 0:
        return None, None, "nominal 0: a relative spread draws nothing"
    dims = dimensions(parameter.unit)
    for excluded, why in WILDCARD_EXCLUDED:
        if dims == excluded:
            return None, None, why
    for kind, kind_dims, default in WILDCARD_KINDS:
        if kind_dims is None or dims == kind_dims:
            return kind, default, None


def load_campaign(path, robot) -> Campaign:
    """Read and validate a campaign file for ``robot`` (a RobotSpec). Raises SpecError."""
    from ..simulate import CASES, Scenario

    path = Path(path)
    data, digest = read_toml(path)
    known = {"description", "samples", "seed", "chunk_size", "parameters", "noise", "delay",
             "torque_limit", "disturbance", "scenarios"}
    for key in data:
        if key not in known:
            raise SpecError(path, key, f"unknown key ({', '.join(sorted(known))})")
    samples = _whole(data.get("samples", 1000), path, "samples")
    seed = _whole(data.get("seed", 0), path, "seed")
    chunk = _whole(data.get("chunk_size", DEFAULT_CHUNK), path, "chunk_size")
    if samples < 1 or seed < 0 or chunk < 1:
        bad = "samples" if samples < 1 else "seed" if seed < 0 else "chunk_size"
        raise SpecError(path, bad, "must be a whole number >= 1 (seed >= 0)")

    by_name = {p.name: p for p in robot.parameters}
    spreads = table(data, "parameters", path, required=False)
    chosen = {}
    excluded = []
    if "*" in spreads:
        every = spreads["*"]
        if not isinstance(every, dict) or set(every) - {"relative", "distribution"}:
            raise SpecError(path, 'parameters."*"', "expected a table of relative (optional: each "
                            "kind's default) and distribution; an absolute spread or a range is "
                            "given per parameter")
        for p in robot.parameters:
            kind, default, reason = wildcard_kind(p)
            if kind is None:
                excluded.append((p.name, reason))
            else:
                chosen[p.name] = ('parameters."*"', {"relative": default, **every}, kind != "other")
        if len(excluded) == len(robot.parameters):
            raise SpecError(path, 'parameters."*"', f"{robot.path.name} has no parameter that "
                            '"*" draws (' + "; ".join(f"{n}: {r}" for n, r in excluded) + ")")
    for name, info in spreads.items():
        if name == "*":
            continue
        if name not in by_name:
            raise SpecError(path, f"parameters.{name}", f"unknown parameter '{name}' "
                            f"(the robot has {', '.join(by_name)})")
        chosen[name] = (f"parameters.{name}", info, False)
        excluded = [(n, r) for n, r in excluded if n != name]
    parameters = []
    for p in robot.parameters:  # robot order
        if p.name in chosen:
            key, info, physical = chosen[p.name]
            positive = bool(positive_kind(p.unit)) or (physical and p.value > 0)
            parameters.append(_spread(info, p.name, p.unit, p.value, path, key, positive=positive))

    extras = []
    for section, name in (("torque_limit", "torque_limit_scale"), ("disturbance", "disturbance_scale")):
        if section in data:
            extras.append(_spread(data[section], name, "", 1.0, path, section, positive=True,
                                  allow_zero=section == "disturbance"))

    noise, noise_table = {}, table(data, "noise", path, required=False)
    for channel, level in noise_table.items():
        key = f"noise.{channel}"
        if channel not in NOISE_CHANNELS:
            raise SpecError(path, key, f"unknown channel ({', '.join(NOISE_CHANNELS)})")
        if isinstance(level, list):
            if len(level) != 2:
                raise SpecError(path, key, "expected a standard deviation or [low, high]")
            low, high = (number(b, path, key) for b in level)
            if low < 0 or low > high:
                raise SpecError(path, key, "expected 0 <= low <= high")
            _within(high, path, key, "noise level")
            var = Variable(f"noise_{channel}", NOISE_UNITS[channel], low, "uniform", (high - low) / 2,
                           low, high, f"range [{low:g}, {high:g}]")
            extras.append(var)
            noise[channel] = var.name
        else:
            sigma = number(level, path, key)
            if sigma < 0:
                raise SpecError(path, key, f"noise level must not be negative, got {sigma}")
            _within(sigma, path, key, "noise level")
            noise[channel] = sigma

    delay_table = table(data, "delay", path, required=False)
    for key in delay_table:
        if key not in ("measurement", "actuation"):
            raise SpecError(path, f"delay.{key}", "unknown key (measurement, actuation)")
    delays = [_delay(delay_table.get(kind, 0), f"{kind}_delay", path, f"delay.{kind}")
              for kind in ("measurement", "actuation")]
    pairs = math.prod(int(d.high - d.low) + 1 for d in delays)
    if pairs > LIMITS["delay_pairs"]:
        raise SpecError(path, "delay", f"{pairs} (measurement, actuation) delay pairs, each a "
                        f"compiled closed loop, is above the limit of {LIMITS['delay_pairs']}")

    scen = table(data, "scenarios", path, required=False)
    files = scen.get("files", [])
    if not isinstance(files, list) or not all(isinstance(f, str) and f for f in files):
        raise SpecError(path, "scenarios.files", "expected a list of scenario file paths "
                        "(relative to the campaign file)")
    cases = scen.get("cases", ["1", "2"])
    if not isinstance(cases, list) or (not cases and not files):
        raise SpecError(path, "scenarios.cases", "expected a non-empty list of cases")
    cases = tuple(str(c) for c in cases)
    for c in cases:
        if c not in CASES:
            raise SpecError(path, "scenarios.cases", f"unknown case '{c}' (choose {', '.join(CASES)})")
    if len(set(cases)) != len(cases):
        raise SpecError(path, "scenarios.cases", "a case is listed twice")
    scenario = {}
    for key, value in scen.items():
        if key in ("cases", "files"):
            continue
        if key not in SCENARIO_KEYS:
            raise SpecError(path, f"scenarios.{key}",
                            f"unknown key (cases, files, {', '.join(SCENARIO_KEYS)})")
        scenario[key] = value if key == "reference" else number(value, path, f"scenarios.{key}")
        if key != "reference":
            _within(abs(scenario[key]), path, f"scenarios.{key}", "value")
    try:
        Scenario(**scenario).validate()
    except TwsbError as exc:
        raise SpecError(path, "scenarios", str(exc)) from None
    except TypeError as exc:
        raise SpecError(path, "scenarios", str(exc)) from None

    names = [v.name for v in parameters + extras + delays]
    clash = {n for n in names if names.count(n) > 1}
    if clash:
        raise SpecError(path, "parameters",
                        f"parameter name '{sorted(clash)[0]}' clashes with a campaign column")
    return Campaign(path=path, digest=digest, description=str(data.get("description", "")),
                    parameters=parameters, extras=extras, delays=delays, noise=noise,
                    noise_configured=bool(noise_table), cases=cases, scenario=scenario,
                    samples=samples, seed=seed, chunk_size=chunk,
                    parameter_index={p.name: i for i, p in enumerate(robot.parameters)},
                    scenario_files=tuple(path.parent / f for f in files),
                    cases_given="cases" in scen, excluded=tuple(excluded))
