"""The use case of `twsbgen simulate`: one scenario run by one law or several, and its folder.

This module owns :func:`simulate` (the laws' closed loops run on the scenario, the causal
bound of a pulse, the optional optimal-control bound and pulse sweep, the folder written),
:class:`SimulateOptions`, :class:`AmplitudeRange` (``--sweep-pulse A0:A1:N``),
:class:`SimulateResult` and :func:`law_controllers` (each law of ``--compare`` on its gain
file). The closed loops, the pulse's bound and sweep are :mod:`twsbgen.simulate`'s
(ClosedLoop, Scenario, metrics, pulses), the optimal bound :mod:`twsbgen.bound`'s;
what simulate writes and prints is :mod:`twsbgen.reports.simulate`; the click shell is
:mod:`twsbgen.commands.simulate`.
"""

from __future__ import annotations

import contextlib
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Mapping

from ..errors import TwsbError

if TYPE_CHECKING:
    from ..model import Model
    from ..reports.painter import Painter
    from ..simulate import PulseBound, PulseSweep, Scenario
    from ..spec import ControllerSpec, RobotSpec

__all__ = ["AmplitudeRange", "SimulateOptions", "SimulateResult", "law_controllers", "simulate"]


@dataclass(frozen=True)
class AmplitudeRange:
    """The pulse amplitudes of ``--sweep-pulse A0:A1:N``: ``count`` evenly spaced from ``first``
    to ``last`` (the disturbance input's unit, N m on paper_sim), both included. TwsbError (one
    line) unless both are finite numbers, last > first and count is a whole number >= 2."""
    first: float
    last: float
    count: int

    def __post_init__(self):
        if not (math.isfinite(self.first) and math.isfinite(self.last)):
            raise TwsbError(f"A0 and A1 must be finite numbers, got {self.first} and {self.last}")
        if not self.last > self.first:
            raise TwsbError(f"A1 ({self.last:g}) must be greater than A0 ({self.first:g})")
        if isinstance(self.count, bool) or not isinstance(self.count, int) or self.count < 2:
            raise TwsbError(f"N must be a whole number >= 2, got {self.count!r}")

    @classmethod
    def parse(cls, text: str) -> "AmplitudeRange":
        """The range of the text A0:A1:N (e.g. 0:0.4:9); TwsbError naming what is wrong."""
        parts = str(text).split(":")
        if len(parts) != 3:
            raise TwsbError(f"expected A0:A1:N (e.g. 0:0.4:9), got '{text}'")
        try:
            first, last = float(parts[0]), float(parts[1])
        except ValueError:
            raise TwsbError(f"A0 and A1 must be numbers, got '{parts[0]}' and "
                            f"'{parts[1]}'") from None
        try:
            count = int(parts[2])
        except ValueError:
            raise TwsbError(f"N must be a whole number >= 2, got '{parts[2]}'") from None
        return cls(first, last, count)

    @property
    def amplitudes(self) -> list:
        """The amplitudes, first to last."""
        step = (self.last - self.first) / (self.count - 1)
        return [self.first + i * step for i in range(self.count - 1)] + [self.last]


@dataclass(frozen=True)
class SimulateOptions:
    """What `twsbgen simulate` does besides running each law on the scenario.

    optimal: also solve the scenario as an optimal-control problem (CasADi + ipopt,
        twsbgen.bound: the least objective any causal controller could reach under the same
        limits, the disturbance known in advance) and report it with each law's distance from
        it; noise-free scenarios only.
    limits: the controller whose limits the bound keeps (torque_limit in the robot's command
        unit, fall_limit in rad; its control period and integration step in s); None: the first
        law's.
    animation: also draw animation.gif (one row per law) when a folder is written.
    sweep_pulse: an :class:`AmplitudeRange`: also run each law on each of its pulse amplitudes
        (case 2 scenarios only) and report settling time and verdict against amplitude beside
        the causal bound of each (pulse_sweep.md, pulse_sweep.png); None: no sweep.
    """
    optimal: bool = False
    limits: ControllerSpec | None = None
    animation: bool = False
    sweep_pulse: AmplitudeRange | None = None


@dataclass(frozen=True)
class SimulateResult:
    """What :func:`simulate` ran and found.

    spec: the robot (RobotSpec); controllers: {law: ControllerSpec}, in run order; scenario:
    the Scenario, read from ``scenario_file`` when that is not None; loops: {law: ClosedLoop};
    runs: {law: Result} (t in s, x in m, pitch in rad, commands in the robot's command unit,
    metrics as in Table 2); bound: (Bound, {law: {"objective", "fallen"}}, the ControllerSpec
    of its limits) with ``optimal``, else None; pulse_bound: the causal bound of the scenario's
    pulse under the first law's limits (twsbgen.simulate.PulseBound: the forced speed change,
    the shortest stop), None without a pulse; sweep: the twsbgen.simulate.PulseSweep of
    ``sweep_pulse``, else None; out: the folder written, or None.
    """
    spec: RobotSpec
    controllers: dict
    scenario: Scenario
    scenario_file: Path | None
    loops: dict
    runs: dict
    bound: tuple | None = None
    out: Path | None = None
    pulse_bound: PulseBound | None = None
    sweep: PulseSweep | None = None

    @property
    def laws(self) -> list:
        """The laws run, in order."""
        return list(self.runs)


def law_controllers(controller: ControllerSpec, files: Mapping, integration_step=None) -> dict:
    """{law: ControllerSpec} of ``--compare``: each law of ``files`` ({law: gain file path or
    None}) on its own gain file (loaded with ``integration_step``, s; None: the file's) or,
    for None, on ``controller``'s gains, as loaded: :func:`simulate` runs each as its law (a
    law whose gains are a design's, Law.design: lqr, gets the design's gains on the robot,
    analysis.controller_as) and names a run on another law's file "PD on ANPD's gains"."""
    from ..spec import load_controller
    return {law: controller if path is None else load_controller(path, integration_step=integration_step)
            for law, path in files.items()}


def simulate(robot: RobotSpec | Model, controllers: ControllerSpec | Mapping,
             scenario: Scenario | str | os.PathLike, options: SimulateOptions = SimulateOptions(),
             out: str | Path | None = None, *, painter: Painter | None = None) -> SimulateResult:
    """Run each law on one scenario; with ``out``, write simulate's folder (all or nothing).

    robot: a RobotSpec (load_robot, or robot_summary: each loop then comes from its cached
    image without SymPy when one was stored) or a derived Model. controllers: a ControllerSpec
    (its law alone) or {law: ControllerSpec} (each run as that law, in that order, on the same
    scenario). scenario: a Scenario, or the path of a scenario file (twsbgen.scenarios; named
    in the folder's titles and headers). Everything is validated and simulated before anything
    is written; a sweep (``options.sweep_pulse``) needs a scenario with a pulse (case 2). The
    folder's plots are drawn by ``painter`` (a reports.painter.Painter the
    caller started early, so that matplotlib loads in its process meanwhile; closed here),
    or by one started here. TwsbError (one line) on a bad input.
    """
    from ..reports.painter import Painter
    if painter is None and out is not None:
        painter = Painter()
    with painter if painter is not None else contextlib.nullcontext():
        from ..simulate import (ClosedLoop, pulse_bound, require_pulse, require_runs,
                                scenario_steps, sweep_pulse)
        from ..spec import ControllerSpec, RobotSpec

        spec = robot if isinstance(robot, RobotSpec) else robot.spec
        if isinstance(controllers, ControllerSpec):
            controllers = {controllers.law: controllers}
        from ..laws import get
        # whose gains each runs with: a design's law (lqr) runs the design's, not the file's
        gains_laws = {law: "" if get(law).design else c.law for law, c in controllers.items()}
        controllers = {law: c if c.law == law else _run_as(robot, c, law)
                       for law, c in controllers.items()}
        if not controllers:
            raise TwsbError("simulate: no controller to run")
        scenario_file = None
        if isinstance(scenario, (str, os.PathLike)):       # the scenario file's
            from ..scenarios import load_scenario
            scenario_file = Path(scenario)
            scenario = load_scenario(scenario_file, spec)
        else:
            scenario = scenario.validate()
        if options.optimal and scenario.has_noise:
            raise TwsbError("--compare optimal: the bound is computed for noise-free scenarios "
                            "(cases 1 and 2, or a scenario file without [noise])")
        if options.sweep_pulse is not None:
            require_pulse(scenario)
        for c in controllers.values():      # sized before anything is derived or built
            require_runs(spec, c, scenario_steps(scenario, c.period), 1,
                         f"{scenario_file}: duration" if scenario_file else "--duration")
        if isinstance(robot, RobotSpec):
            loops = {law: ClosedLoop.load(spec, c) for law, c in controllers.items()}
        else:
            loops = {law: ClosedLoop(robot, c) for law, c in controllers.items()}
        runs = {law: loop.simulate_reproducible(scenario) for law, loop in loops.items()}
        for law, run in runs.items():   # named "PD on ANPD's gains" in the reports
            run.gains_law = "" if gains_laws.get(law) == law else gains_laws.get(law, "")
        first = next(iter(loops.values()))
        sweep = None if options.sweep_pulse is None else sweep_pulse(
            loops, scenario, options.sweep_pulse.amplitudes)
        bound = None
        if options.optimal:
            limits = options.limits or next(iter(controllers.values()))
            bound = _optimal(first.model, limits, controllers, scenario)
        result = SimulateResult(spec, controllers, scenario, scenario_file, loops, runs, bound,
                                None if out is None else Path(out),
                                pulse_bound(first, scenario), sweep)
        if out is not None:
            from ..reports.simulate import write_simulation
            write_simulation(result, result.out, painter, animation=options.animation)
        return result


def _run_as(robot, controller, law):
    """``controller`` as ``law`` (analysis.controller_as): the design's gains for a law whose
    gains are a design's (the model derived for it from a RobotSpec), else its own."""
    from ..laws import get
    if not get(law).design:
        return controller.replace(law=law)
    from ..analysis import controller_as
    from .inputs import model_of
    return controller_as(model_of(robot), controller, law)


def _optimal(model, limits, controllers, scenario):
    """(Bound, rows, limits): the bound under ``limits``' limits, warm started from each law's
    run (on its own gains) that stayed up."""
    from ..bound import law_runs, optimal_bound
    rows, starts = law_runs(model, controllers, scenario)
    return optimal_bound(model, limits, scenario, starts), rows, limits
