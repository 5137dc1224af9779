"""The use case of `twsbgen analyze`: the linearised and Lyapunov analysis of a robot and a
controller, with the region-of-attraction evidence on request, and its folder.

This module owns :func:`analyze` and :class:`AnalyzeOptions`. The analysis is
:mod:`twsbgen.analysis` (:func:`~twsbgen.analysis.run.analyse`, the evidence of
:mod:`~twsbgen.analysis.evidence`), and so are the files it writes (:mod:`twsbgen.analysis.report`);
what analyze prints is :mod:`twsbgen.reports.analyze`; the click shell is
:mod:`twsbgen.commands.analyze`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import TwsbError

if TYPE_CHECKING:
    from ..analysis.evidence import RoaOptions
    from ..analysis.lqr import LQRWeights
    from ..analysis.requirement import MarginRequirement
    from ..analysis.run import Analysis
    from ..model import Model
    from ..spec import ControllerSpec, RobotSpec

__all__ = ["AnalyzeOptions", "analyze"]


@dataclass(frozen=True)
class AnalyzeOptions:
    """What `twsbgen analyze` computes besides the linearisation at upright.

    duration: length (s) of the case 1 and case 2 simulations (> 0).
    weights: the LQR baseline's weights (analysis.lqr.LQRWeights: q on [x (m), v (m/s), pitch
        (rad), pitch_rate (rad/s)] and, with ``integral``, on the integral of x (m s); r on the
        common wheel command); None: LQRWeights() (100, 1, 10, 0.1; r 10).
    roa: certify each law and map its region of attraction (analysis.evidence.RoaOptions: grid
        points along pitch and pitch rate, their half-ranges in rad and rad/s, each run's
        length in s, the certificate's seed); None: no map.
    roa_laws: the laws certified and mapped (registry laws by analysis.law_key, the lqr law as
        "lqr_cascade", and "lqr", the state-feedback design); None: pd, npd, anpd, the
        controller's law and lqr.
    command: the command line that reproduces the run, printed in the report ("" for none).
    requirement: the margins --require-stable asks of the own loop
        (analysis.requirement.MarginRequirement, or its --require-margins text; None: the
        default one).
    TwsbError (one line) on a duration that is not positive or an unknown law.
    """
    duration: float = 10.0
    weights: LQRWeights | None = None
    roa: RoaOptions | None = None
    roa_laws: tuple | None = None
    command: str = ""
    requirement: MarginRequirement | str | None = None

    def __post_init__(self):
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise TwsbError(f"--duration must be a positive number of seconds, got {self.duration}")
        if self.roa is not None and self.roa_laws is not None:
            from ..analysis.evidence import roa_laws as known
            for law in self.roa_laws or ("",):
                if law not in known():
                    raise TwsbError(f"--roa-laws: unknown law '{law}' "
                                    f"(choose {', '.join(known())})")
            object.__setattr__(self, "roa_laws", tuple(self.roa_laws))
        if isinstance(self.requirement, str):
            from ..analysis.requirement import MarginRequirement
            object.__setattr__(self, "requirement", MarginRequirement.parse(self.requirement))


def analyze(robot: RobotSpec | Model, controller: ControllerSpec | None = None,
            options: AnalyzeOptions = AnalyzeOptions(),
            out: str | Path | None = None) -> Analysis:
    """Analyse ``robot`` (a RobotSpec, derived here, or a Model) with ``controller`` (None: the
    LQR baseline alone, with default limits): linearisation, poles, stability and margins of
    each loop, cases 1 and 2 simulated, the Lyapunov conditions, and with ``options.roa`` the
    certificates and region-of-attraction maps. Returns the twsbgen.analysis.run.Analysis
    (``evidence`` set with roa); with ``out``, analysis.md/.html/.json, linear.json,
    poles.json and the PNGs (roa.png, roa.json) are written there, all or nothing. Unstable
    gains are a finding, not an error. The libraries' warnings are silenced while it runs.
    """
    import warnings

    from ..analysis.run import analyse
    from .inputs import model_of

    if options.roa is not None and controller is None:
        raise TwsbError("--roa needs --controller (the laws' gains and limits)")
    from ..analysis.lqr import LQRWeights
    from ..analysis.requirement import DEFAULT_REQUIREMENT
    weights = options.weights if options.weights is not None else LQRWeights()
    _require_runs(robot, controller, options)
    model = model_of(robot)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = analyse(model, controller, weights, options.duration,
                         requirement=options.requirement or DEFAULT_REQUIREMENT)
        if options.roa is not None:
            from ..analysis.evidence import stability_evidence
            result.evidence = stability_evidence(model, controller, result.lin, result.lqr,
                                                 options.roa, options.roa_laws)
    if out is not None:
        from ..analysis.report import write_report
        from ..reports.folders import output_dir
        with output_dir(out) as tmp:
            write_report(result, tmp, options.command)
    return result


def _require_runs(robot, controller, options):
    """The runs analyze makes, sized before anything is derived (simulate.require_runs): cases 1
    and 2 of ``options.duration``, and with --roa the map's batches (analysis.roa's chunks)."""
    from ..analysis.roa import ROA_CHUNK
    from ..analysis.run import default_controller
    from ..simulate import Scenario, require_runs, scenario_steps
    from .inputs import spec_of
    spec, c = spec_of(robot), controller or default_controller()
    require_runs(spec, c, scenario_steps(Scenario(duration=options.duration), c.period), 1,
                 "--duration")
    if options.roa is not None:
        points = options.roa.points[0] * options.roa.points[1]
        require_runs(spec, c, scenario_steps(Scenario(duration=options.roa.duration), c.period),
                     min(points, ROA_CHUNK), "--roa-duration")
