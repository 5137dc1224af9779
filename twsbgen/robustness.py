"""Robustness campaigns: many closed loops on drawn robots, sensors and delays (docs/robustness.md).

A *campaign* (TOML) says what varies: robot parameters (relative or absolute, uniform or normal
spreads), sensor noise levels, measurement and actuation delays in whole control periods, a
torque-limit scale, a disturbance-amplitude scale, and which scenarios (cases) run. A campaign of
``samples`` draws is cut into *chunks* of ``chunk_size`` draws; a chunk is the unit of work sent
to an executor and the unit saved to disk (OUT/chunks/), so an interrupted campaign resumes.

Randomness: draw ``i`` (a robot, its delays, scales and noise levels) comes from
``SeedSequence(seed, spawn_key=(i, 0))`` and its sensor noise in case ``c`` from
``SeedSequence(seed, spawn_key=(i, 1, CASES.index(c)))``: these are children of
``SeedSequence(seed).spawn(...)``, keyed by the global sample index, so a chunk's draws do not
depend on the chunk size, the number of workers or the order in which chunks run, and every
controller of a comparison sees the same robots and the same noise.

Execution: :func:`run_campaign` takes any ``concurrent.futures.Executor``. The default
:class:`InlineExecutor` runs chunks in-process, on both cores through CasADi's threaded map; a
``ProcessPoolExecutor`` (:func:`process_executor`) or a Dask ``Client.get_executor()`` run them
in worker processes, which rebuild the model from the file paths of the :class:`Plan` and cache
it per process.

Robust tuning: :func:`robust_evaluator` returns ``evaluate(cp_sets) -> objective`` averaged over a
fixed set of drawn robots, for ``twsbgen tune --robust``.
"""

from __future__ import annotations

import concurrent.futures as cf
import hashlib
import json
import math
import os
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import SpecError, TwsbError
from .spec import POSITIVE_UNITS, read_toml

# Measurement vector order of the control law (controllers.MEASUREMENT).
NOISE_CHANNELS = {"wheel": (0, 1), "wheel_rate": (2, 3), "pitch": (4,), "pitch_rate": (5,)}
NOISE_UNITS = {"wheel": "rad", "wheel_rate": "rad/s", "pitch": "rad", "pitch_rate": "rad/s"}
DISTRIBUTIONS = ("uniform", "normal")
TRUNCATE_SIGMAS = 3.0        # normal draws are redrawn until within +-3 sigma of the nominal
WILDCARD_UNITS = ("kg", "m")  # what [parameters."*"] applies to: every mass and every length
DEFAULT_CHUNK = 1000
SCENARIO_KEYS = ("duration", "initial_tilt", "reference", "distance", "start", "v_max", "a_max",
                 "j_max", "pulse_amplitude", "pulse_angle", "pulse_centre", "pulse_width")
METRIC_COLUMNS = ("fallen", "fall_time", "position.mse", "position.rmse", "position.mae",
                  "angle.mse", "angle.rmse", "angle.mae", "max_abs_pitch", "settling_time",
                  "control_effort", "objective")


# --- campaign descriptions ---------------------------------------------------------------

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
    the name of the Variable that draws it; cases: the scenarios that run; scenario: the
    Scenario fields other than the case.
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
        return {v.name: v.draw(rng) for v in self.variables}

    def noise_sigma(self, values: dict, case: str, scenario_defaults) -> np.ndarray | None:
        """Standard deviation (6,) of the measurement noise of a draw in ``case``, None if none."""
        sigma = np.zeros(6)
        if self.noise_configured:
            for channel, level in self.noise.items():
                sigma[list(NOISE_CHANNELS[channel])] = values[level] if isinstance(level, str) else level
        elif case == "noise":  # the case's own noise levels, drawn afresh for every sample
            sigma[[0, 1]] = scenario_defaults.noise_wheel
            sigma[4] = scenario_defaults.noise_pitch
        return sigma if sigma.any() else None

    def make_scenario(self, case: str):
        from .simulate import Scenario
        return Scenario(case=case, **self.scenario)


def _num(value, path, key, integer=False):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(path, key, f"expected a number, got {value!r}")
    if not math.isfinite(value):
        raise SpecError(path, key, f"value {value} is not finite")
    if integer and value != int(value):
        raise SpecError(path, key, f"expected a whole number, got {value}")
    return float(value)


def _table(data, key, path):
    value = data.get(key, {})
    if not isinstance(value, dict):
        raise SpecError(path, key, "expected a table")
    return value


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
        low, high = (_num(b, path, f"{key}.range") for b in bounds)
        if low > high:
            raise SpecError(path, f"{key}.range", f"low {low} is above high {high}")
        if distribution != "uniform":
            raise SpecError(path, f"{key}.distribution", "a range is drawn uniformly")
        width, centre, source = (high - low) / 2, nominal, f"range [{low:g}, {high:g}]"
    else:
        amount = _num(info[how], path, f"{key}.{how}")
        if amount < 0:
            raise SpecError(path, f"{key}.{how}", f"spread must not be negative, got {amount}")
        width = amount * abs(nominal) if how == "relative" else amount
        centre = nominal
        reach = width if distribution == "uniform" else TRUNCATE_SIGMAS * width
        low, high = nominal - reach, nominal + reach
        source = (f"{how} {amount:g}" + (f" {unit}" if how == "absolute" and unit else "")
                  + (f", sigma truncated at {TRUNCATE_SIGMAS:g}" if distribution == "normal" else ""))
    if positive and (low < 0 or (low == 0 and not allow_zero)):
        detail = ("draws are truncated at 3 sigma, so nominal - 3 sigma must be > 0"
                  if distribution == "normal" and how != "range" else "its lower end must be > 0")
        raise SpecError(path, key, f"this spread draws non-positive {kind} "
                        f"(down to {low:.6g} {unit}); {detail}".replace(" ;", ";"))
    return Variable(name, unit, centre, distribution, width, low, high, source)


def _delay(value, name, path, key):
    if isinstance(value, list):
        if len(value) != 2:
            raise SpecError(path, key, "expected a number of periods or [low, high]")
        bounds = value
    else:
        bounds = [value, value]
    out = []
    for b in bounds:
        number = _num(b, path, key)
        if number != int(number):
            raise SpecError(path, key, f"delay must be a whole number of control periods, got {number}")
        if number < 0:
            raise SpecError(path, key, f"delay must not be negative, got {int(number)}")
        out.append(int(number))
    if out[0] > out[1]:
        raise SpecError(path, key, f"low {out[0]} is above high {out[1]}")
    return Variable(name, "periods", float(out[0]), "integer", 0.0, float(out[0]), float(out[1]),
                    f"whole periods {out[0]}..{out[1]}")


def load_campaign(path, robot) -> Campaign:
    """Read and validate a campaign file for ``robot`` (a RobotSpec). Raises SpecError."""
    from .simulate import CASES, Scenario

    path = Path(path)
    data, digest = read_toml(path)
    known = {"description", "samples", "seed", "chunk_size", "parameters", "noise", "delay",
             "torque_limit", "disturbance", "scenarios"}
    for key in data:
        if key not in known:
            raise SpecError(path, key, f"unknown key ({', '.join(sorted(known))})")
    samples = int(_num(data.get("samples", 1000), path, "samples", integer=True))
    seed = int(_num(data.get("seed", 0), path, "seed", integer=True))
    chunk = int(_num(data.get("chunk_size", DEFAULT_CHUNK), path, "chunk_size", integer=True))
    if samples < 1 or seed < 0 or chunk < 1:
        bad = "samples" if samples < 1 else "seed" if seed < 0 else "chunk_size"
        raise SpecError(path, bad, "must be a whole number >= 1 (seed >= 0)")

    by_name = {p.name: p for p in robot.parameters}
    table = _table(data, "parameters", path)
    chosen = {}
    if "*" in table:
        matched = [p.name for p in robot.parameters if p.unit in WILDCARD_UNITS]
        if not matched:
            raise SpecError(path, 'parameters."*"', f"{robot.path.name} has no parameter with unit kg or m")
        for name in matched:
            chosen[name] = ('parameters."*"', table["*"])
    for name, info in table.items():
        if name == "*":
            continue
        if name not in by_name:
            raise SpecError(path, f"parameters.{name}", f"unknown parameter '{name}' "
                            f"(the robot has {', '.join(by_name)})")
        chosen[name] = (f"parameters.{name}", info)
    parameters = []
    for p in robot.parameters:  # robot order
        if p.name in chosen:
            key, info = chosen[p.name]
            parameters.append(_spread(info, p.name, p.unit, p.value, path, key,
                                      positive=p.unit in POSITIVE_UNITS))

    extras = []
    for section, name in (("torque_limit", "torque_limit_scale"), ("disturbance", "disturbance_scale")):
        if section in data:
            extras.append(_spread(data[section], name, "", 1.0, path, section, positive=True,
                                  allow_zero=section == "disturbance"))

    noise, noise_table = {}, _table(data, "noise", path)
    for channel, level in noise_table.items():
        key = f"noise.{channel}"
        if channel not in NOISE_CHANNELS:
            raise SpecError(path, key, f"unknown channel ({', '.join(NOISE_CHANNELS)})")
        if isinstance(level, list):
            if len(level) != 2:
                raise SpecError(path, key, "expected a standard deviation or [low, high]")
            low, high = (_num(b, path, key) for b in level)
            if low < 0 or low > high:
                raise SpecError(path, key, "expected 0 <= low <= high")
            var = Variable(f"noise_{channel}", NOISE_UNITS[channel], low, "uniform", (high - low) / 2,
                           low, high, f"range [{low:g}, {high:g}]")
            extras.append(var)
            noise[channel] = var.name
        else:
            sigma = _num(level, path, key)
            if sigma < 0:
                raise SpecError(path, key, f"noise level must not be negative, got {sigma}")
            noise[channel] = sigma

    delay_table = _table(data, "delay", path)
    for key in delay_table:
        if key not in ("measurement", "actuation"):
            raise SpecError(path, f"delay.{key}", "unknown key (measurement, actuation)")
    delays = [_delay(delay_table.get(kind, 0), f"{kind}_delay", path, f"delay.{kind}")
              for kind in ("measurement", "actuation")]

    scen = _table(data, "scenarios", path)
    cases = scen.get("cases", ["1", "2"])
    if not isinstance(cases, list) or not cases:
        raise SpecError(path, "scenarios.cases", "expected a non-empty list of cases")
    cases = tuple(str(c) for c in cases)
    for c in cases:
        if c not in CASES:
            raise SpecError(path, "scenarios.cases", f"unknown case '{c}' (choose {', '.join(CASES)})")
    if len(set(cases)) != len(cases):
        raise SpecError(path, "scenarios.cases", "a case is listed twice")
    scenario = {}
    for key, value in scen.items():
        if key == "cases":
            continue
        if key not in SCENARIO_KEYS:
            raise SpecError(path, f"scenarios.{key}", f"unknown key (cases, {', '.join(SCENARIO_KEYS)})")
        scenario[key] = value if key == "reference" else _num(value, path, f"scenarios.{key}")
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
                    parameter_index={p.name: i for i, p in enumerate(robot.parameters)})


# --- running many closed loops -------------------------------------------------------------

class Batcher:
    """Many runs of one ClosedLoop on one scenario, through the engine's cached batch calls.

    Equivalent to ``ClosedLoop.batch`` (the same ``batch_call``, the same metrics, bit for bit),
    with two differences that matter to a campaign: the scenario's inputs are computed once, and
    a batch of B runs is cut into pieces of 256, 128, ..., 1 runs (B's binary digits), so the
    engine's per-count caches of mapped functions and output buffers hold at most nine sizes
    however many delay groups of however many draws a campaign makes.
    """
    PIECE = 256

    def __init__(self, loop, scenario, threads: int = 1):
        self.loop, self.scenario, self.threads = loop, scenario, threads
        self.t, self.ref, self.xi, self.noise = loop.inputs(scenario)
        self.steps = len(self.t)
        self.carry0 = loop.initial_carry(scenario)
        self.has_disturbance = bool(self.xi.any())
        loop.run_function(self.steps)   # build (and JIT-compile) now

    @classmethod
    def pieces(cls, count):
        """Sizes summing to ``count``: as many PIECE as fit, then powers of two, descending."""
        sizes = [cls.PIECE] * (count // cls.PIECE)
        rest = count % cls.PIECE
        bit = cls.PIECE // 2
        while bit:
            if rest & bit:
                sizes.append(bit)
            bit //= 2
        return sizes

    def __call__(self, cp_rows, p_rows, noise_rows=None, xi_scales=None, kind="squared"):
        """Run len(cp_rows) closed loops. cp_rows (B x ncp), p_rows (B x np), noise_rows
        (B x 6 x N) or None (the scenario's noise), xi_scales (B,) or None.

        Returns a dict of metric arrays (B,) as ``ClosedLoop.batch`` does, 'objective' of ``kind``.
        """
        from .simulate import flatten_metrics, objective

        cp_rows, p_rows = np.atleast_2d(cp_rows), np.atleast_2d(p_rows)
        count = len(cp_rows)
        if len(p_rows) != count:
            raise TwsbError("cp_rows and p_rows must have the same number of rows")
        if xi_scales is not None and (not self.has_disturbance or np.all(np.asarray(xi_scales) == 1.0)):
            xi_scales = None  # nothing to scale, or scaled by one: the shared input is the same
        results, start = [], 0
        for size in self.pieces(count):
            rows = slice(start, start + size)
            xi_in = self.xi if xi_scales is None else np.hstack([self.xi * s for s in xi_scales[rows]])
            noise_in = self.noise if noise_rows is None else np.hstack(list(noise_rows[rows]))
            Y = self.loop.batch_call(self.steps, size, self.threads,
                                     (self.carry0, self.ref, xi_in, noise_in, cp_rows[rows].T,
                                      p_rows[rows].T))
            for j in range(size):
                xi_j = self.xi if xi_scales is None else self.xi * xi_scales[start + j]
                results.append(self.loop.result(self.t, self.ref, xi_j,
                                                 Y[:, j * self.steps:(j + 1) * self.steps]))
            start += size
        out = flatten_metrics([r.metrics for r in results])
        out["objective"] = np.array([objective(r, kind) for r in results])
        return out


class DrawSet:
    """The draws of samples ``indices`` of a campaign: values, plant rows, groups by delay."""

    def __init__(self, campaign: Campaign, nominal_p: np.ndarray, seed: int, indices):
        self.campaign, self.seed = campaign, seed
        self.indices = np.asarray(list(indices), dtype=int)
        draws = [campaign.draw(seed, int(i)) for i in self.indices]
        self.values = {v.name: np.array([d[v.name] for d in draws]) for v in campaign.variables}
        self.p_rows = np.tile(nominal_p, (len(draws), 1))
        for var in campaign.parameters:
            self.p_rows[:, campaign.parameter_index[var.name]] = self.values[var.name]
        self.torque_scale = self.values.get("torque_limit_scale", np.ones(len(draws)))
        self.xi_scale = self.values.get("disturbance_scale")
        self.delays = np.column_stack([self.values["measurement_delay"],
                                       self.values["actuation_delay"]]).astype(int)

    def __len__(self):
        return len(self.indices)

    def groups(self):
        """{(measurement_delay, actuation_delay): positions in this set}, sorted by delay."""
        out = {}
        for pos, (dm, da) in enumerate(self.delays):
            out.setdefault((int(dm), int(da)), []).append(pos)
        return {k: np.array(v) for k, v in sorted(out.items())}

    def noise(self, positions, case, steps, scenario):
        """(len(positions) x 6 x steps) measurement noise of these draws in ``case``, or None."""
        from .simulate import CASES
        values = [{k: v[p] for k, v in self.values.items()} for p in positions]
        sigmas = [self.campaign.noise_sigma(v, case, scenario) for v in values]
        if all(s is None for s in sigmas):
            # no noise; explicit zeros in case "noise", which would otherwise add its own noise
            return np.zeros((len(positions), 6, steps)) if case == "noise" else None
        out = np.zeros((len(positions), 6, steps))
        for row, (p, sigma) in enumerate(zip(positions, sigmas)):
            if sigma is not None:
                ss = np.random.SeedSequence(self.seed, spawn_key=(int(self.indices[p]), 1, CASES.index(case)))
                out[row] = np.random.default_rng(ss).standard_normal((6, steps)) * sigma[:, None]
        return out


class LoopCache:
    """ClosedLoops (JIT-compiled) per delay pair and Batchers per delay pair and case."""

    def __init__(self, model, controller, threads=1, compile=True):
        self.model, self.controller, self.threads, self.compile = model, controller, threads, compile
        self._loops, self._batchers = {}, {}

    def loop(self, dm=0, da=0):
        from .simulate import ClosedLoop
        if (dm, da) not in self._loops:
            self._loops[(dm, da)] = ClosedLoop(self.model, self.controller, compile=self.compile,
                                               measurement_delay=dm, actuation_delay=da)
        return self._loops[(dm, da)]

    def batcher(self, dm, da, scenario):
        key = (dm, da, scenario)
        if key not in self._batchers:
            self._batchers[key] = Batcher(self.loop(dm, da), scenario, self.threads)
        return self._batchers[key]


def simulate_draws(cache: LoopCache, draws: DrawSet, cases, cp=None, scenarios=None, kind="squared"):
    """Run every draw of ``draws`` in every case for one controller.

    cp: the controller's parameter vector (ClosedLoop.control_names order; default nominal);
    its torque_limit is multiplied by each draw's torque_limit_scale. Returns
    {case: {metric: array (len(draws),)}} in the order of ``draws``.
    """
    base = cache.loop().control_parameters() if cp is None else np.asarray(cp, float)
    names = cache.loop().control_names
    cp_rows = np.tile(base, (len(draws), 1))
    cp_rows[:, names.index("torque_limit")] *= draws.torque_scale
    out = {}
    for case in cases:
        scenario = scenarios[case] if scenarios else draws.campaign.make_scenario(case)
        metrics = {}
        for (dm, da), pos in draws.groups().items():
            b = cache.batcher(dm, da, scenario)
            noise = draws.noise(pos, case, b.steps, scenario)
            xi = None if draws.xi_scale is None else draws.xi_scale[pos]
            res = b(cp_rows[pos], draws.p_rows[pos], noise, xi, kind)
            for key, values in res.items():
                metrics.setdefault(key, np.full(len(draws), np.nan))[pos] = values
        out[case] = metrics
    return out


# --- plans, chunks and executors ----------------------------------------------------------

def _digest(path):
    try:
        return hashlib.sha256(Path(path).read_bytes()).hexdigest()
    except OSError as exc:
        raise TwsbError(f"{path}: cannot read: {exc.strerror}") from None


@dataclass(frozen=True)
class Plan:
    """Everything a worker needs to run a chunk: file paths with their sha256, and the sizes.

    controllers: ((name, path, sha256), ...). Small and picklable; a worker rebuilds the model,
    the campaign and the closed loops from the paths (files must be readable where it runs).
    """
    robot: str
    robot_digest: str
    controllers: tuple
    campaign: str
    campaign_digest: str
    samples: int
    seed: int
    chunk_size: int

    @property
    def n_chunks(self):
        return -(-self.samples // self.chunk_size)

    def chunk_range(self, index):
        start = index * self.chunk_size
        return start, min(start + self.chunk_size, self.samples)

    def manifest(self):
        return {"format": 1, "robot": {"path": self.robot, "sha256": self.robot_digest},
                "controllers": [{"name": n, "path": p, "sha256": d} for n, p, d in self.controllers],
                "campaign": {"path": self.campaign, "sha256": self.campaign_digest},
                "samples": self.samples, "seed": self.seed, "chunk_size": self.chunk_size}

    @classmethod
    def from_manifest(cls, data):
        try:
            return cls(robot=data["robot"]["path"], robot_digest=data["robot"]["sha256"],
                       controllers=tuple((c["name"], c["path"], c["sha256"]) for c in data["controllers"]),
                       campaign=data["campaign"]["path"], campaign_digest=data["campaign"]["sha256"],
                       samples=int(data["samples"]), seed=int(data["seed"]),
                       chunk_size=int(data["chunk_size"]))
        except (KeyError, TypeError, ValueError) as exc:
            raise TwsbError(f"campaign.json is not a campaign manifest ({exc})") from None

    def check_files(self):
        """Raise TwsbError if an input file changed since the plan was made."""
        for what, path, digest in ([("robot", self.robot, self.robot_digest),
                                    ("campaign", self.campaign, self.campaign_digest)]
                                   + [("controller", p, d) for _, p, d in self.controllers]):
            if _digest(path) != digest:
                raise TwsbError(f"{path}: the {what} file changed since the campaign started "
                                "(sha256 differs); start a new campaign in another folder")


def make_plan(robot, controllers, campaign, samples=None, seed=None, chunk_size=None) -> Plan:
    """Validate the inputs (SpecError on a bad file) and make the plan of a campaign."""
    from .model import derive
    from .simulate import ClosedLoop
    from .spec import load_controller, load_robot

    spec = load_robot(robot)
    camp = load_campaign(campaign, spec)
    if not controllers:
        raise TwsbError("give at least one --controller")
    model = derive(spec)
    entries, names = [], set()
    for path in controllers:
        c = load_controller(path)
        loop = ClosedLoop(model, c)  # the law must fit the robot
        if "2" in camp.cases:
            loop.disturbance_slot  # case 2 needs a disturbance acting on the pitch
        name, k = Path(path).stem, 2
        while name in names:
            name, k = f"{Path(path).stem}-{k}", k + 1
        names.add(name)
        entries.append((name, str(Path(path).resolve()), c.digest))
    samples = camp.samples if samples is None else int(samples)
    seed = camp.seed if seed is None else int(seed)
    chunk = camp.chunk_size if chunk_size is None else int(chunk_size)
    if samples < 1 or chunk < 1 or seed < 0:
        raise TwsbError("samples and chunk size must be >= 1 and the seed >= 0")
    return Plan(robot=str(Path(robot).resolve()), robot_digest=spec.digest, controllers=tuple(entries),
                campaign=str(Path(campaign).resolve()), campaign_digest=camp.digest,
                samples=samples, seed=seed, chunk_size=chunk)


class _Engine:
    """A process's built objects for one plan: model, campaign, closed loops (cached)."""

    def __init__(self, plan: Plan, threads: int):
        from .model import derive
        from .spec import load_controller, load_robot
        plan.check_files()
        spec = load_robot(plan.robot)
        self.model = derive(spec)
        self.campaign = load_campaign(plan.campaign, spec)
        self.controllers = [load_controller(p) for _, p, _ in plan.controllers]
        self.caches = [LoopCache(self.model, c, threads) for c in self.controllers]
        self.scenarios = {case: self.campaign.make_scenario(case) for case in self.campaign.cases}


_ENGINES = {}


def _engine(plan, threads):
    key = (plan, threads)
    if key not in _ENGINES:
        _ENGINES.clear()  # one campaign at a time per process
        _ENGINES[key] = _Engine(plan, threads)
    return _ENGINES[key]


def run_chunk(plan: Plan, index: int, threads: int = 1) -> dict:
    """Simulate chunk ``index`` of ``plan`` for every controller and case.

    Returns columns (dict of arrays, one row per closed loop, ordered by sample, case,
    controller): chunk, sample, case, controller, the drawn values, the metrics.
    Module-level and picklable, so any executor (process pool, Dask) can run it.
    """
    eng = _engine(plan, threads)
    camp = eng.campaign
    start, stop = plan.chunk_range(index)
    draws = DrawSet(camp, eng.caches[0].loop().numeric.p0, plan.seed, range(start, stop))
    per_controller = [simulate_draws(cache, draws, camp.cases, scenarios=eng.scenarios)
                      for cache in eng.caches]
    n, nc, nk = len(draws), len(camp.cases), len(plan.controllers)
    # row r = ((sample * ncases) + case) * ncontrollers + controller
    sample_pos = np.repeat(np.arange(n), nc * nk)
    case_pos = np.tile(np.repeat(np.arange(nc), nk), n)
    ctrl_pos = np.tile(np.arange(nk), n * nc)
    cols = {"chunk": np.full(n * nc * nk, index), "sample": draws.indices[sample_pos],
            "case": np.array(camp.cases)[case_pos],
            "controller": np.array([c[0] for c in plan.controllers])[ctrl_pos]}
    for v in camp.variables:
        cols[v.name] = draws.values[v.name][sample_pos]
    for metric in METRIC_COLUMNS:
        stacked = np.array([[per_controller[k][case][metric] for k in range(nk)] for case in camp.cases])
        cols[metric] = stacked[case_pos, ctrl_pos, sample_pos]   # (nc, nk, n) -> rows
    return cols


class InlineExecutor(cf.Executor):
    """A concurrent.futures executor that runs each task in the calling thread at submit()."""
    in_process = True   # run_campaign gives in-process executors its CasADi thread count

    def submit(self, fn, /, *args, **kwargs):
        future = cf.Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # KeyboardInterrupt goes through, so Ctrl-C stops the campaign
            future.set_exception(exc)
        return future


def _ignore_sigint():
    import signal
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def process_executor(workers: int):
    """A pool of ``workers`` processes (spawned; Ctrl-C is handled by the parent). Each
    worker runs its chunks on one thread."""
    import multiprocessing
    return cf.ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                  initializer=_ignore_sigint)


# --- chunk files ------------------------------------------------------------------------------

def _chunk_path(out, index):
    return Path(out) / "chunks" / f"chunk-{index:06d}.npz"


def _atomic_write(path, write):
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=".tmp-", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def save_chunk(out, index, cols):
    def write(tmp):
        with open(tmp, "wb") as fh:
            np.savez(fh, __order__=np.array(list(cols)), **cols)
    _atomic_write(_chunk_path(out, index), write)


def load_chunk(out, index, plan):
    """The saved columns of chunk ``index``, or None if missing or not of this plan."""
    path = _chunk_path(out, index)
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            cols = {k: data[k] for k in data["__order__"]}
    except (OSError, ValueError, KeyError):
        return None
    start, stop = plan.chunk_range(index)
    try:
        ok = (set(cols["controller"]) == {c[0] for c in plan.controllers}
              and np.all(cols["chunk"] == index)
              and np.array_equal(np.unique(cols["sample"]), np.arange(start, stop)))
    except KeyError:
        ok = False
    return cols if ok else None


# --- the campaign ----------------------------------------------------------------------------

MANIFEST = "campaign.json"


def _manifest_text(plan):
    return json.dumps(plan.manifest(), indent=2, sort_keys=True) + "\n"


def read_plan(out) -> Plan:
    """The plan of the campaign in folder ``out`` (for --resume)."""
    path = Path(out) / MANIFEST
    try:
        data = json.loads(path.read_text())
    except OSError:
        raise TwsbError(f"{out}: no campaign to resume ({MANIFEST} not found)") from None
    except json.JSONDecodeError as exc:
        raise TwsbError(f"{path}: not valid JSON ({exc})") from None
    return Plan.from_manifest(data)


def run_campaign(plan: Plan, out, executor=None, *, threads=2, resume=False, window=None,
                 progress=None, write_outputs=True):
    """Run (or complete) the campaign ``plan`` in folder ``out``; returns the table of columns.

    executor: any concurrent.futures.Executor (default InlineExecutor, in-process, with
    ``threads`` CasADi threads per map; an executor whose ``in_process`` attribute is true gets
    them too; worker processes always use 1). At most ``window``
    chunks are in flight (default 1 in-process, else twice the executor's workers). Finished
    chunks are saved to out/chunks/ as they arrive; on Ctrl-C the saved ones stay and
    ``resume=True`` completes the campaign. Writes samples.csv, summary.md and plots/.
    """
    out = Path(out)
    manifest = out / MANIFEST
    if manifest.exists():
        if not resume:
            raise TwsbError(f"{out} already holds a campaign: resume it with --resume {out}, "
                            "or choose another --out")
        if read_plan(out) != plan:
            raise TwsbError(f"{out} holds a different campaign ({MANIFEST} differs)")
    elif resume:
        raise TwsbError(f"{out}: no campaign to resume ({MANIFEST} not found)")
    plan.check_files()
    try:
        out.mkdir(parents=True, exist_ok=True)
        if not manifest.exists():
            _atomic_write(manifest, lambda tmp: Path(tmp).write_text(_manifest_text(plan)))
    except OSError as exc:
        raise TwsbError(f"{out}: cannot write output folder: {exc.strerror or exc}") from None

    done = {i: c for i in range(plan.n_chunks) if (c := load_chunk(out, i, plan)) is not None}
    pending = [i for i in range(plan.n_chunks) if i not in done]
    inline = executor is None or getattr(executor, "in_process", False)
    executor = executor or InlineExecutor()
    if window is None:
        window = 1 if inline else 2 * max(1, getattr(executor, "_max_workers", 1) or 1)
    worker_threads = threads if inline else 1
    from tqdm import tqdm
    bar = tqdm(total=plan.samples, initial=sum(np.ptp(plan.chunk_range(i)) for i in done),
               unit="draw", desc="robustness", file=sys.stderr,
               disable=None if progress is None else not progress)
    in_flight = {}
    try:
        while pending or in_flight:
            while pending and len(in_flight) < window:
                index = pending.pop(0)
                in_flight[executor.submit(run_chunk, plan, index, worker_threads)] = index
            finished, _ = cf.wait(list(in_flight), return_when=cf.FIRST_COMPLETED)
            for future in sorted(finished, key=in_flight.get):
                index = in_flight.pop(future)
                cols = future.result()
                save_chunk(out, index, cols)
                done[index] = cols
                bar.update(int(np.ptp(plan.chunk_range(index))))
    except KeyboardInterrupt:
        bar.close()
        print(f"robustness: interrupted; {len(done)} of {plan.n_chunks} chunks are saved in "
              f"{out / 'chunks'}; `twsbgen robustness --resume {out}` completes the campaign",
              file=sys.stderr)
        raise
    finally:
        for future in in_flight:
            future.cancel()
        bar.close()
    table = {k: np.concatenate([done[i][k] for i in range(plan.n_chunks)]) for k in done[0]}
    if write_outputs:
        write_report(out, plan, table)
    return table


# --- results: samples.csv, summary.md, plots --------------------------------------------------

def wilson_interval(falls, n, z=1.959963984540054):
    """Wilson score interval (95% by default) of a proportion falls/n: (low, high)."""
    if n == 0:
        return (float("nan"), float("nan"))
    p = falls / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z / denom * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


def _cell(value):
    if isinstance(value, (str, np.str_)):
        return str(value)
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    value = float(value)
    if math.isnan(value):
        return ""
    return repr(value)


INT_COLUMNS = {"chunk", "sample", "measurement_delay", "actuation_delay", "fallen"}


def samples_csv_lines(table, block=4096):
    """samples.csv as text blocks: one row per closed loop; floats written with repr (exact round
    trip), NaN (no fall time, never settled) as an empty cell."""
    keys = list(table)
    yield ",".join(keys) + "\n"
    count = len(table[keys[0]])
    for start in range(0, count, block):
        columns = []
        for k in keys:
            col = table[k][start:start + block]
            columns.append([str(int(v)) for v in col] if k in INT_COLUMNS else [_cell(v) for v in col])
        yield "".join(",".join(row) + "\n" for row in zip(*columns))


def samples_csv(table) -> str:
    """samples.csv as one string (see :func:`samples_csv_lines`)."""
    return "".join(samples_csv_lines(table))


def read_samples_csv(path) -> dict:
    """samples.csv back into columns (strings for case and controller, floats otherwise)."""
    import csv
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    keys, body = rows[0], rows[1:]
    out = {}
    for i, k in enumerate(keys):
        values = [r[i] for r in body]
        out[k] = np.array(values) if k in ("case", "controller") else \
            np.array([float(v) if v != "" else np.nan for v in values])
    return out


def _fmt(x, digits=4):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    return f"{x:.{digits}g}"


def _pct(x):
    return "n/a" if math.isnan(x) else f"{100 * x:.2f}%"


def sensitivity(values, fallen, objective):
    """Spearman rank correlations of one drawn value with falling (all loops) and with the
    objective (loops that did not fall), and the fall rate in its lowest and highest quarter."""
    from scipy.stats import spearmanr
    values, fallen = np.asarray(values, float), np.asarray(fallen, float)
    rho_fall = rho_obj = float("nan")
    if np.ptp(values) > 0 and np.ptp(fallen) > 0:
        rho_fall = float(spearmanr(values, fallen).statistic)
    ok = fallen == 0
    if ok.sum() > 2 and np.ptp(values[ok]) > 0 and np.ptp(objective[ok]) > 0:
        rho_obj = float(spearmanr(values[ok], objective[ok]).statistic)
    low_q, high_q = np.quantile(values, [0.25, 0.75])
    low, high = fallen[values <= low_q], fallen[values >= high_q]
    return {"rho_fall": rho_fall, "rho_objective": rho_obj,
            "fall_low": float(low.mean()) if low.size else float("nan"),
            "fall_high": float(high.mean()) if high.size else float("nan")}


def _ranking_key(row):
    a, b = row["rho_fall"], row["rho_objective"]
    return (-(abs(a) if not math.isnan(a) else -1), -(abs(b) if not math.isnan(b) else -1))


def _bins(var, values):
    """Bin edges for the fall-rate plot of ``var``: whole numbers for delays, else 10 bins."""
    if var.distribution == "integer":
        levels = np.arange(int(var.low), int(var.high) + 1)
        return levels, [values == k for k in levels]
    edges = np.linspace(var.low, var.high, 11)
    centres = (edges[:-1] + edges[1:]) / 2
    idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, 9)
    return centres, [idx == k for k in range(10)]


def plot_fall_rate(path, var, table, controllers):
    """PNG: fall rate (with 95% Wilson intervals) against drawn value ``var``, per controller."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 3.6), dpi=100)
    for k, name in enumerate(controllers):
        rows = table["controller"] == name
        x, masks = _bins(var, table[var.name][rows])
        fallen = table["fallen"][rows]
        rate, lo, hi, xs = [], [], [], []
        for xc, m in zip(x, masks):
            n = int(m.sum())
            if n == 0:
                continue
            f = int(fallen[m].sum())
            a, b = wilson_interval(f, n)
            xs.append(xc)
            rate.append(f / n)
            lo.append(max(0.0, f / n - a))
            hi.append(max(0.0, b - f / n))
        shift = 0.08 * (k - (len(controllers) - 1) / 2) if var.distribution == "integer" else 0
        ax.errorbar(np.array(xs) + shift, np.array(rate) * 100, yerr=np.array([lo, hi]) * 100,
                    marker="o", capsize=3, label=name)
    unit = f" ({var.unit})" if var.unit else ""
    ax.set_xlabel(var.name.replace("_", " ") + unit)
    ax.set_ylabel("fall rate (%)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    if var.distribution == "integer":
        ax.set_xticks(x)
    ax.legend(fontsize=8)
    ax.set_title(f"Fall rate against {var.name} (95% Wilson intervals)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, metadata={"Software": None})
    plt.close(fig)


def summary_markdown(plan: Plan, campaign: Campaign, table) -> str:
    """The campaign report: fall rates with Wilson intervals, quantiles, sensitivity, comparison."""
    from .reports.folders import header_lines
    controllers = [c[0] for c in plan.controllers]
    inputs = [(Path(plan.robot).name, plan.robot_digest), (Path(plan.campaign).name, plan.campaign_digest)]
    inputs += [(Path(p).name, d) for _, p, d in plan.controllers]
    lines = ["<!-- " + line + " -->" for line in header_lines("robustness summary", inputs)]
    lines += ["", f"# Robustness campaign: {Path(plan.robot).stem}", ""]
    if campaign.description:
        lines += [campaign.description, ""]
    lines += [f"{plan.samples} draws (seed {plan.seed}, chunks of {plan.chunk_size}) x "
              f"{len(campaign.cases)} case(s) ({', '.join(campaign.cases)}) x {len(controllers)} "
              f"controller(s) = {len(table['sample'])} closed loops; "
              "every controller runs the same draws.", ""]
    lines += ["What varies:", ""]
    varied = campaign.varied
    for v in campaign.variables:
        lines.append(f"- {v.describe()}")
    noise = ", ".join(f"{ch} {lvl if isinstance(lvl, str) else f'{lvl:g}'} {NOISE_UNITS[ch]}"
                      for ch, lvl in campaign.noise.items()) or "none"
    lines += [f"- sensor noise (standard deviation per sample): {noise}", ""]
    lines += ["## Fall rate", "",
              "| controller | case | closed loops | falls | fall rate | 95% interval (Wilson) |",
              "|---|---|---|---|---|---|"]
    for name in controllers:
        for case in list(campaign.cases) + ["all"]:
            m = table["controller"] == name
            if case != "all":
                m = m & (table["case"] == case)
            n, f = int(m.sum()), int(table["fallen"][m].sum())
            a, b = wilson_interval(f, n)
            lines.append(f"| {name} | {case} | {n} | {f} | {_pct(f / n)} | {_pct(a)} to {_pct(b)} |")
    lines += ["", "## Metrics of the closed loops that did not fall", "",
              "Quantiles over the closed loops that stayed up (settling time: those that settled).", "",
              "| controller | case | metric | 5% | 25% | 50% | 75% | 95% |",
              "|---|---|---|---|---|---|---|---|"]
    for name in controllers:
        for case in campaign.cases:
            m = (table["controller"] == name) & (table["case"] == case) & (table["fallen"] == 0)
            for metric in ("objective", "position.rmse", "angle.rmse", "max_abs_pitch",
                           "settling_time", "control_effort"):
                v = table[metric][m]
                v = v[~np.isnan(v)]
                qs = np.quantile(v, [0.05, 0.25, 0.5, 0.75, 0.95]) if v.size else [float("nan")] * 5
                lines.append(f"| {name} | {case} | {metric} | " + " | ".join(_fmt(q) for q in qs) + " |")
    lines += ["", "## Sensitivity: what changes the outcome most", ""]
    if not varied:
        lines += ["Nothing varies in this campaign.", ""]
    for name in controllers:
        m = table["controller"] == name
        rows = []
        for v in varied:
            s = sensitivity(table[v.name][m], table["fallen"][m], table["objective"][m])
            rows.append(dict(s, name=v.name))
        if not rows:
            continue
        rows.sort(key=_ranking_key)
        lines += [f"Controller {name}: drawn values ranked by |Spearman rho| with falling, then with "
                  "the objective (closed loops that did not fall).", "",
                  "| rank | drawn value | rho with falling | fall rate, lowest quarter | "
                  "fall rate, highest quarter | rho with objective |", "|---|---|---|---|---|---|"]
        for k, r in enumerate(rows, 1):
            lines.append(f"| {k} | {r['name']} | {_fmt(r['rho_fall'], 3)} | {_pct(r['fall_low'])} | "
                         f"{_pct(r['fall_high'])} | {_fmt(r['rho_objective'], 3)} |")
        lines.append("")
    if len(controllers) > 1:
        lines += ["## Comparison on identical draws", "",
                  "Closed loops (same draw, same case) where the row's controller fell and the "
                  "column's did not.", "",
                  "| fell \\ stayed up | " + " | ".join(controllers) + " |",
                  "|---|" + "---|" * len(controllers)]
        fallen = {n: table["fallen"][table["controller"] == n] for n in controllers}
        for a in controllers:
            cells = ["-" if a == b else str(int(((fallen[a] == 1) & (fallen[b] == 0)).sum()))
                     for b in controllers]
            lines.append(f"| {a} | " + " | ".join(cells) + " |")
        lines += ["", "| controller | fall rate | 95% interval | median objective (no fall) | "
                  "median position rmse (m) | median angle rmse (rad) |", "|---|---|---|---|---|---|"]
        for n in controllers:
            m = table["controller"] == n
            ok = m & (table["fallen"] == 0)
            f, total = int(table["fallen"][m].sum()), int(m.sum())
            a, b = wilson_interval(f, total)
            med = [np.median(table[k][ok]) if ok.any() else float("nan")
                   for k in ("objective", "position.rmse", "angle.rmse")]
            lines.append(f"| {n} | {_pct(f / total)} | {_pct(a)} to {_pct(b)} | "
                         + " | ".join(_fmt(x) for x in med) + " |")
        lines.append("")
    if varied:
        lines += ["## Plots", ""]
        for v in varied:
            lines.append(f"![fall rate against {v.name}](plots/fall_rate_{v.name}.png)")
        lines.append("")
    lines += ["Rows of every closed loop: samples.csv. Falls: |pitch| beyond the controller's "
              "fall_limit. Objective: sum of squared position (m) and pitch (rad) errors over the "
              "samples.", ""]
    return "\n".join(lines)


def write_report(out, plan: Plan, table):
    """Write samples.csv, summary.md and plots/ into ``out`` (all or nothing)."""
    from .reports.folders import output_dir
    from .spec import load_robot
    campaign = load_campaign(plan.campaign, load_robot(plan.robot))
    controllers = [c[0] for c in plan.controllers]
    with output_dir(out) as tmp:
        with open(tmp / "samples.csv", "w") as fh:
            fh.writelines(samples_csv_lines(table))
        (tmp / "summary.md").write_text(summary_markdown(plan, campaign, table))
        if campaign.varied:
            (tmp / "plots").mkdir()
            for v in campaign.varied:
                plot_fall_rate(tmp / "plots" / f"fall_rate_{v.name}.png", v, table, controllers)


# --- robust tuning ------------------------------------------------------------------------

def robust_evaluator(model, controller, campaign_path, *, samples, seed, cases=None,
                     objective="squared", threads=2):
    """The robust objective for the GA: ``evaluate(cp_sets (B x ncp)) -> J (B,)``.

    Each row of cp_sets is a controller parameter vector in ClosedLoop.control_names order (its
    torque_limit is scaled by each robot's torque_limit_scale). The robots are draws
    0..samples-1 of the campaign with ``seed`` (parameters, delays, scales, noise), drawn ONCE:
    every call scores on the same robots. For each robot, the cases (default: the campaign's;
    scenario settings from the campaign) are combined exactly as the nominal tuner combines them
    (:func:`twsbgen.tune.penalised_objective`: objectives summed over the cases, a fall costs more
    than any run that stays up, falling later costs less); J is the mean over the robots, so a
    campaign without spread gives the nominal tuner's J. One batched call per delay group and
    case, of B x (robots in the group) closed loops. ``evaluate.runs_per_set`` is the number of
    closed loops per gain set (samples x cases).
    """
    from .tune import penalised_objective

    campaign = load_campaign(campaign_path, model.spec)
    cases = tuple(str(c) for c in (cases or campaign.cases))
    scenarios = {c: campaign.make_scenario(c) for c in cases}
    for s in scenarios.values():
        s.validate()
    cache = LoopCache(model, controller, threads)
    nominal = cache.loop()
    if "2" in cases:
        nominal.disturbance_slot
    draws = DrawSet(campaign, nominal.numeric.p0, seed, range(samples))
    groups = draws.groups()
    names = nominal.control_names
    tl = names.index("torque_limit")
    noise = {(g, c): draws.noise(pos, c, cache.batcher(*g, scenarios[c]).steps, scenarios[c])
             for g, pos in groups.items() for c in cases}
    total_steps = sum(cache.batcher(0, 0, scenarios[c]).steps for c in cases)

    def robust_objective(cp_sets):
        cp_sets = np.atleast_2d(np.asarray(cp_sets, float))
        if cp_sets.ndim != 2 or cp_sets.shape[1] != len(names):
            raise TwsbError(f"cp_sets must have {len(names)} columns ({', '.join(names)})")
        B, nc = len(cp_sets), len(cases)
        J = np.zeros((nc, B, samples))
        fallen = np.zeros((nc, B, samples), bool)
        fraction = np.zeros((nc, B, samples))
        for g, pos in groups.items():
            m = len(pos)
            cp_rows = np.repeat(cp_sets, m, axis=0)              # row b*m + j: candidate b, robot j
            cp_rows[:, tl] *= np.tile(draws.torque_scale[pos], B)
            p_rows = np.tile(draws.p_rows[pos], (B, 1))
            xi = None if draws.xi_scale is None else np.tile(draws.xi_scale[pos], B)
            for k, c in enumerate(cases):
                n = noise[(g, c)]
                noise_rows = None if n is None else np.tile(n, (B, 1, 1))
                res = cache.batcher(*g, scenarios[c])(cp_rows, p_rows, noise_rows, xi, objective)
                duration = scenarios[c].duration
                J[k][:, pos] = res["objective"].reshape(B, m)
                fallen[k][:, pos] = (res["fallen"] > 0.5).reshape(B, m)
                fraction[k][:, pos] = (np.nan_to_num(res["fall_time"], nan=duration)
                                       / duration).reshape(B, m)
        per_robot = penalised_objective(J.reshape(nc, -1), fallen.reshape(nc, -1),
                                        fraction.reshape(nc, -1), total_steps)
        return per_robot.reshape(B, samples).mean(axis=1)

    robust_objective.control_names = names
    robust_objective.samples, robust_objective.cases = samples, cases
    robust_objective.runs_per_set = samples * len(cases)
    return robust_objective
