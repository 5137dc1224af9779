"""The use case of `twsbgen bound`: the optimal-control lower bound on a scenario, and each law's
distance from it.

This module owns :func:`bound`, :class:`BoundOptions` and :class:`BoundResult`. The problem
and the laws' warm starts are :mod:`twsbgen.bound`'s; what bound writes and prints is
:mod:`twsbgen.reports.bound`; the click shell is :mod:`twsbgen.commands.bound`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import TwsbError

if TYPE_CHECKING:
    from ..bound import Bound
    from ..model import Model
    from ..simulate import PulseBound, Scenario
    from ..spec import ControllerSpec, RobotSpec

__all__ = ["BoundOptions", "BoundResult", "bound"]


@dataclass(frozen=True)
class BoundOptions:
    """What `twsbgen bound` compares and how long ipopt may take.

    laws: the laws (registry names) whose runs of the scenario, on the controller's gains, are
        compared with the bound and warm start it; max_iter: ipopt's iteration limit (>= 1).
    TwsbError (one line) on an unknown law or a limit below 1.
    """
    laws: tuple = ("pd", "npd", "anpd")
    max_iter: int = 1000

    def __post_init__(self):
        if self.max_iter < 1:
            raise TwsbError(f"--max-iter must be >= 1, got {self.max_iter}")
        from ..laws import LAWS
        for law in self.laws or ("",):
            if law not in LAWS:
                raise TwsbError(f"--laws: unknown law '{law}' (choose {', '.join(LAWS)})")
        object.__setattr__(self, "laws", tuple(self.laws))


@dataclass(frozen=True)
class BoundResult:
    """The bound and the laws it was compared with.

    spec, controller (whose limits it keeps: torque_limit in the command unit, fall_limit in
    rad), scenario; bound: the twsbgen.bound.Bound (objective, ipopt's status, iterations,
    solve time in s, the optimal run), which knows the disturbance in advance; rows: {law:
    {"objective", "fallen"}} of each law's run; out: the folder written, or None;
    pulse_bound: in case 2, the causal bound of the pulse (twsbgen.simulate.PulseBound: the
    forced speed change and the shortest stop under the controller's pitch-reference clamp and
    torque limit, without preview), else None.
    """
    spec: RobotSpec
    controller: ControllerSpec
    scenario: Scenario
    bound: Bound
    rows: dict
    out: Path | None = None
    pulse_bound: PulseBound | None = None


def bound(robot: RobotSpec | Model, controller: ControllerSpec, scenario: Scenario,
          options: BoundOptions = BoundOptions(), out: str | Path | None = None) -> BoundResult:
    """The best any controller could do on ``scenario`` (case 1 or 2, noise-free) of ``robot``
    (a RobotSpec, derived here, or a Model) under ``controller``'s limits: an optimal-control
    problem (CasADi + ipopt, direct multiple shooting at the control period) minimising the
    tune objective, warm started from each law's run that stayed up; in case 2 also the causal
    bound of the pulse (no preview). With ``out``, bound.json and comparison.md are written
    there (all or nothing)."""
    from ..analysis import controller_as
    from ..bound import law_runs, optimal_bound
    from ..progress import note
    from ..simulate import ClosedLoop, pulse_bound
    from .inputs import model_of, spec_of

    from ..simulate import require_runs, scenario_steps
    scenario = scenario.validate()
    # the warm starts are runs of the scenario: sized before anything is derived
    require_runs(spec_of(robot), controller, scenario_steps(scenario, controller.period), 1,
                 "--duration")
    model = model_of(robot)
    rows, starts = law_runs(model, {law: controller_as(model, controller, law) for law in options.laws},
                            scenario)
    note(f"ran {', '.join(rows)}: {len(starts)} warm starts for ipopt")
    found = optimal_bound(model, controller, scenario, starts, max_iter=options.max_iter)
    result = BoundResult(spec_of(robot), controller, scenario, found, rows,
                         None if out is None else Path(out),
                         pulse_bound(ClosedLoop(model, controller), scenario))
    if out is not None:
        from ..reports.bound import write_bound
        write_bound(result, result.out)
    return result
