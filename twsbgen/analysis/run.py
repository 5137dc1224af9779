"""The whole analysis of `twsbgen analyze`: :func:`analyse` and its result :class:`Analysis`.

:func:`analyse` linearises at upright, forms the PD, ANPD-band and LQR closed loops (poles,
stability, margins), simulates cases 1 and 2 with the plant state recorded
(:func:`simulate_states`), sweeps ANPD beyond its band and checks the Lyapunov conditions (on
the cascade, and (41) on the fully actuated variant of :mod:`.full_actuation`); the
stages it calls live in the sibling modules. Also owned here: which loop a controller's
--require-stable checks (:func:`own_loop`) and the limits of an analysis without a controller
file (:func:`default_controller`). The use case of `twsbgen analyze` (the model, this analysis,
the ROA evidence, the folder) is :mod:`twsbgen.app.analyze`; what it prints,
:mod:`twsbgen.reports.analyze`; its files, :mod:`.report`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..laws import LAWS, run_label
from ..model import Model
from ..numeric import NumericModel
from ..simulate.ground import grounded_states
from .feedback import (LawJacobian, band_gains, closed_loop_matrices, linear_feedback,
                       sampled_closed_loops, sampled_gains)
from .linear import Linearisation, controllability, differential_matrices, linear_model
from .locus import anpd_locus, channel_errors
from .full_actuation import full_actuation_check
from .lqr import LQRDesign, LQRWeights, lqr_design, state_feedback_loop
from .lyapunov import class_k_conditions, lyapunov_function, lyapunov_summary, lyapunov_trace
from .margins import cascade_loops, loop_margins, lqr_loops
from .poles import is_stable
from .requirement import (DEFAULT_REQUIREMENT, MarginRequirement, figures_row, loop_figures,
                          plant_input_figures)

__all__ = ["LOOPS", "STATE_FEEDBACK", "law_key", "simulate_states", "default_controller", "own_loop", "loops_of", "loop_label",
           "Analysis", "analyse", "BandStability"]

#: length (s) of the runs whose largest errors the ANPD locus spans (the paper's horizon)
LOCUS_HORIZON = 10.0

#: the linear loops analyze reports for a controller of the paper's ANPD (loops_of("anpd")); a
#: law's own loop is named after it, with "_band" for a law linear in a threshold band
LOOPS = ("pd", "anpd_band", "lqr")

#: the key of analyze's LQR state-feedback design (u = -K z of analysis.lqr, unclamped) in LOOPS,
#: analysis.json and the runs; the lqr law (twsbgen.laws.lqr: the discrete design as the clamped
#: cascade) is keyed "lqr_cascade" beside it (:func:`law_key`)
STATE_FEEDBACK = "lqr"


def law_key(law):
    """The key of law ``law``'s own loop and runs in analyze's results: its name, "lqr_cascade"
    for the lqr law, since "lqr" is the state-feedback design's (STATE_FEEDBACK)."""
    return f"{law}_cascade" if law == STATE_FEEDBACK else law


def simulate_states(loop, scenario):
    """Run ``loop`` (a simulate.ClosedLoop) on ``scenario`` keeping the plant state.

    Returns (Result, X (N x 2n) state at the start of each period, ref (3 x N), xi at the
    sample times (N x k)). The same per-period function as ClosedLoop.simulate, chained with
    mapaccum so the carried state comes out; a body that falls stops on the ground in both
    (twsbgen.simulate.ground).
    """
    import casadi as ca
    t, ref, xi, noise = loop.inputs(scenario)
    cp = loop.control_parameters()
    p = loop.numeric.p0
    steps = len(t)
    f = loop.period_function
    accum = f.mapaccum("periods", steps)
    carry0 = loop.initial_carry(scenario)
    carries, y = accum(carry0, ref, xi, noise, ca.repmat(cp, 1, steps), ca.repmat(p, 1, steps))
    carries, y = np.asarray(carries), np.asarray(y)
    n2 = 2 * loop.numeric.n
    X = np.column_stack([carry0[:, None], carries[:, :-1]])[:n2].T
    result = loop.result(t, ref, xi, y)     # stopped on the ground, as the states are:
    X = grounded_states(X, loop.slots[2], loop.ground)
    xi_t = _disturbance_at_samples(loop, scenario, t)
    return result, X, ref, xi_t


def _disturbance_at_samples(loop, scenario, t):
    k = loop.numeric.k
    xi = np.zeros((len(t), k))
    if scenario.case == "2" and k:
        xi[:, loop.disturbance_slot] = loop.pulse(scenario, t)
    return xi


def default_controller(period=0.01):
    """Limits and period for an analysis without a controller file (no PD/ANPD gains)."""
    from ..spec import CONTROLLER_DEFAULTS, controller_defaults
    return controller_defaults(period=period,
                               integration_step=min(CONTROLLER_DEFAULTS["integration_step"], period))


def own_loop(law):
    """The closed loop that --require-stable checks for a controller of law ``law``, from its
    registry record's ``linear``: "self" -> the law's own loop (pd -> "pd"), "band" -> its
    threshold band ("anpd_band": its exact linearisation at upright), None -> None (no linear
    form: NPD, whose gain is unbounded at e = 0; PID, whose integral is state)."""
    linear = LAWS[law].linear
    if linear is None:
        return None
    return law_key(law) if linear == "self" else f"{law}_band"


def loop_law(loop):
    """The law whose Jacobian gives linear loop ``loop`` (anpd_band -> anpd, lqr_cascade -> lqr)."""
    return STATE_FEEDBACK if loop == law_key(STATE_FEEDBACK) else loop.removesuffix("_band")


def loops_of(law):
    """The linear loops analyze forms for a controller of law ``law``: the PD reading of its
    gains (the reference every law is compared with), its own loop, and the LQR design."""
    own = own_loop(law)
    return tuple(dict.fromkeys(["pd"] + ([own] if own else []) + ["lqr"]))


def loop_label(loop, gains=None):
    """A loop's (or its runs') name in the report: its law's label, "(band)" for a band form,
    LQR; ``gains``, the law of the controller file whose gains it runs with, is named when it
    is another law's ("PD on ANPD's gains": the PD reading of an ANPD file)."""
    if loop == STATE_FEEDBACK:
        return "LQR"
    law = LAWS[loop_law(loop)].label
    if loop == law_key(STATE_FEEDBACK):
        return f"{law} (cascade)"
    if loop.endswith("_band"):
        return f"{law} (band)"
    return run_label(loop_law(loop), gains)


@dataclass
class Analysis:
    """Everything `twsbgen analyze` reports (see :func:`analyse`)."""
    model: Model
    controller: object
    has_controller: bool
    lin: Linearisation
    controllability: dict
    feedback: dict                  # name -> LinearFeedback (pd, anpd_band) or None
    band_check: float | None        # max |K_anpd_band - K_pd(band gains)|
    lqr: LQRDesign
    weights: LQRWeights
    poles: dict                     # the poles.json content before rounding
    stable: dict                    # loop -> {"continuous": bool, "discrete": bool}
    margins: dict                   # loop -> list of loop_margins dicts (continuous, then discrete)
    simulations: dict               # case -> law -> Result
    metrics: dict                   # case -> law -> metrics dict
    max_errors: dict
    locus: dict | None
    class_k: list
    lyapunov: dict                  # case -> {"trace": ..., "summary": ...}
    duration: float
    evidence: dict | None = None    # analyze --roa: analysis.evidence.stability_evidence
    full_actuation: dict | None = None  # case -> (41) on the fully actuated variant (full_actuation)
    figures: dict | None = None     # loop -> break point -> analysis.requirement.figures_row
    compensation: np.ndarray | None = None  # ANPD's model terms at upright: u_c = k . z (K_anpd_band - K_pd(band gains))
    requirement: MarginRequirement = DEFAULT_REQUIREMENT

    def label(self, loop) -> str:
        """Loop (or run) ``loop``'s name in the report and lines: :func:`loop_label`, naming the
        controller file's law where the loop runs another law on its gains."""
        return loop_label(loop, self.controller.law if self.has_controller else None)

    @property
    def own(self):
        """The loop --require-stable checks: the controller's (own_loop), or the LQR without one."""
        return own_loop(self.controller.law) if self.has_controller else "lqr"

    @property
    def unstable(self):
        """Loops whose linearisation is not asymptotically stable, continuous or sampled."""
        return [name for name, s in self.stable.items()
                if s is not None and not (s["continuous"] and s["discrete"])]

    @property
    def own_stable(self):
        """The own loop (see ``own``) is stable, continuous and sampled (False for a law without
        a linear form: nothing was shown)."""
        if self.own is None:
            return False
        s = self.stable[self.own]
        return s["continuous"] and s["discrete"]

    def shortfalls(self, loop):
        """What ``loop``'s figures at the wheel command miss of the requirement ([]: stable with
        margins; None: the loop has no linear form)."""
        fig = (self.figures or {}).get(loop)
        return None if fig is None else self.requirement.shortfalls(fig["wheel command"])

    @property
    def own_certified(self):
        """With --roa: the own law's sampled certificate was found (True/False); None without
        --roa or when the own law was not mapped."""
        laws = (self.evidence or {}).get("laws", {})
        law = law_key(self.controller.law) if self.has_controller else STATE_FEEDBACK
        if law not in laws:
            return None
        cert = laws[law]["certificate"]
        return bool(cert is not None and cert.certified)

    @property
    def passes(self):
        """What --require-stable asks: the own loop stable with the requirement's margins (a law
        without a linear form, NPD or PID: its sampled certificate instead, so only with --roa),
        and with --roa the own law certified."""
        if self.own is None:
            return self.own_certified is True
        return self.own_stable and not self.shortfalls(self.own) and self.own_certified is not False


def _full_poles(lin, A_full, reduced_poles):
    """Poles on the full state: the reduced loop's and the differential (heading) mode's, exact
    when both subspaces are invariant (a symmetric robot), else eig of the full matrix."""
    diff, residual = differential_matrices(lin, A_full)
    T = lin.T
    red_residual = float(np.max(np.abs(T @ A_full - T @ A_full @ np.linalg.pinv(T) @ T)))
    if residual < 1e-9 and red_residual < 1e-9:
        return np.concatenate([np.asarray(reduced_poles), np.linalg.eigvals(diff)])
    return np.linalg.eigvals(A_full)


def analyse(model: Model, controller=None, weights: LQRWeights = LQRWeights(), duration=10.0,
            locus_points=81, requirement: MarginRequirement = DEFAULT_REQUIREMENT) -> Analysis:
    """Linearise ``model`` at its trim (upright, or leaning: model.Trim) and analyse PD, ANPD (in and beyond its band) and an LQR.

    controller: a ControllerSpec (its gains give the PD and ANPD loops; its period, limits and
    integration step are used throughout) or None (LQR only, default limits, 0.01 s period).
    duration: length (s) of the Case 1 and Case 2 simulations; requirement: the margins
    --require-stable asks of the own loop (:class:`MarginRequirement`). Raises SpecError when
    the robot has no rest state near upright (model.require_trim).
    """
    from ..simulate import ClosedLoop, Scenario
    has = controller is not None
    c = controller if has else default_controller()
    nm = NumericModel(model)
    lin = linear_model(model, c.period, nm)
    ctrb = controllability(lin)

    loop_names = loops_of(c.law) if has else LOOPS
    feedback = {name: None for name in loop_names if name != "lqr"}
    jac_anpd = None
    band_check = compensation = None
    if has:
        jacobians = {name: LawJacobian(model, c.replace(law=loop_law(name))) for name in feedback}
        for name, jac in jacobians.items():
            feedback[name] = linear_feedback(lin, jac, name=name)
        if "anpd_band" in jacobians:
            jac_anpd, jac_pd = jacobians["anpd_band"], jacobians["pd"]
            pd_band = linear_feedback(lin, jac_pd, jac_pd.cp(**band_gains(c)))
            band_check = float(np.max(np.abs(pd_band.K_full - feedback["anpd_band"].K_full)))
            compensation = (feedback["anpd_band"].K - pd_band.K).ravel()
    design = lqr_design(lin, weights.q, weights.r, weights.integral)

    poles = {"open_loop": np.linalg.eigvals(lin.A), "open_loop_reduced": np.linalg.eigvals(lin.Ar),
             "closed_loop": {}, "closed_loop_full": {},
             "discrete": {"open_loop": np.linalg.eigvals(lin.Ad),
                          "open_loop_reduced": np.linalg.eigvals(lin.Ard),
                          "closed_loop": {}, "closed_loop_full": {}}}
    stable = {}
    for name in loop_names:
        if name == "lqr":
            Ac, Acd = design.A - design.B @ design.K, design.Ad - design.Bd @ design.K
            K_full = -lin.S @ design.K[:, :4] @ lin.T
        elif feedback[name] is not None:
            Ac, Acd = closed_loop_matrices(lin, feedback[name])
            # the law's two wheel commands as the robot's inputs (identity for two inputs)
            K_full = feedback[name].K_full
            if lin.structure.inputs != 2:
                K_full = lin.structure.input_map @ K_full
        else:
            poles["closed_loop"][name] = poles["discrete"]["closed_loop"][name] = None
            poles["closed_loop_full"][name] = poles["discrete"]["closed_loop_full"][name] = None
            stable[name] = None
            continue
        pc, pdisc = np.linalg.eigvals(Ac), np.linalg.eigvals(Acd)
        poles["closed_loop"][name], poles["discrete"]["closed_loop"][name] = pc, pdisc
        if name == "lqr" and design.integral:
            poles["closed_loop_full"][name] = np.concatenate(
                [pc, np.linalg.eigvals(differential_matrices(lin, lin.A)[0])])
            poles["discrete"]["closed_loop_full"][name] = np.concatenate(
                [pdisc, np.linalg.eigvals(differential_matrices(lin, lin.Ad)[0])])
        else:
            poles["closed_loop_full"][name] = _full_poles(lin, lin.A + lin.B @ K_full, pc)
            poles["discrete"]["closed_loop_full"][name] = _full_poles(
                lin, lin.Ad + lin.Bd @ K_full, pdisc)
        stable[name] = {"continuous": is_stable(pc), "discrete": is_stable(pdisc, True)}

    margins = {}
    for name in feedback:
        if feedback[name] is not None:
            margins[name] = [loop_margins(L) for d in (False, True)
                             for L in cascade_loops(lin, feedback[name], d)]
    margins["lqr"] = [loop_margins(L) for d in (False, True) for L in lqr_loops(design, d, lin.period)]
    figures = {name: margin_figures(lin, fb) for name, fb in feedback.items() if fb is not None}
    figures["lqr"] = {"wheel command": _figures_of(lqr_loops(design, True, lin.period)[0])}

    simulations, metrics, states = {}, {}, {}
    loops = {}
    if has:   # the paper's three laws (Table 2), and the controller's own law
        for law in dict.fromkeys([name for name, record in LAWS.items() if record.paper] + [c.law]):
            loops[law_key(law)] = ClosedLoop(model, c.replace(law=law))
    loops["lqr"] = state_feedback_loop(model, c, design.K, design.integral)
    # Case 2 pushes through a disturbance input; a robot without one is analysed on case 1.
    cases = ("1", "2") if model.spec.xi else ("1",)
    for case in cases:
        scenario = Scenario(case=case, duration=duration)
        simulations[case], metrics[case], states[case] = {}, {}, {}
        for law, loop in loops.items():
            res, X, ref, xi_t = simulate_states(loop, scenario)
            res.metrics["reproducible_digits"] = loop.reproduced_digits(scenario, res.metrics)
            simulations[case][law], metrics[case][law] = res, res.metrics
            states[case][law] = (X, ref, xi_t)

    max_errors, locus, lyap, full = {}, None, {}, None
    if has:
        for case in cases:
            # the locus spans the errors of LOCUS_HORIZON s runs whatever --duration is, so its
            # verdict (and the summary line that quotes it) does not move with the horizon
            if duration == LOCUS_HORIZON:
                X, ref, _ = states[case]["anpd"]
                res = simulations[case]["anpd"]
            else:
                res, X, ref, _ = simulate_states(loops["anpd"], Scenario(case=case,
                                                                         duration=LOCUS_HORIZON))
            keep = ~res.fallen
            for key, e in channel_errors(c, lin, X, ref, res.pitch_ref).items():
                if keep.any():
                    max_errors[key] = max(max_errors.get(key, 0.0), float(np.max(np.abs(e[keep]))))
        locus = anpd_locus(lin, jac_anpd, c, max_errors, locus_points) if jac_anpd else None
        anpd = c.replace(law="anpd")
        f = lyapunov_function(model, anpd, nm)
        for case in cases:
            X, ref, xi_t = states[case]["anpd"]
            res = simulations[case]["anpd"]
            trace = lyapunov_trace(f, res, X, ref, xi_t, nm.p0, model.spec.structure)
            lyap[case] = {"trace": trace, "summary": lyapunov_summary(
                trace, res.t, c.period, res.fallen, ref[2], res.disturbance)}
        # (41) where its premise (39) holds: the same robot with an input on every coordinate.
        full = full_actuation_check(model, anpd, loops["anpd"], cases, duration, numeric=nm)
    class_k = class_k_conditions(c.c1, c.delta1, c.kp1) if has else []
    return Analysis(model, c, has, lin, ctrb, feedback, band_check, design, weights, poles, stable,
                    margins, simulations, metrics, max_errors, locus, class_k, lyap, duration,
                    full_actuation=full, figures=figures, requirement=requirement,
                    compensation=compensation)


def margin_figures(lin: Linearisation, fb) -> dict:
    """The sampled loop of linear feedback ``fb`` (a LinearFeedback) measured at its two break
    points (analysis.requirement.loop_figures, on margins.cascade_loops' loops): the wheel
    command (what the requirement judges) and the pitch measurement (the inner feedback, the
    position loop closed)."""
    plant, pitch, _ = cascade_loops(lin, fb, discrete=True)
    return {"wheel command": _figures_of(plant), "pitch measurement": _figures_of(pitch)}


def _figures_of(loop):
    """analysis.requirement's figures of one margins.Loop (sampled)."""
    return figures_row(loop_figures(loop.A, loop.B, loop.C[None], loop.period))


class BandStability:
    """The discrete spectral radius and margins of a controller's own loop at upright, for many
    gain sets.

    The loop is the one `analyze --require-stable` checks (:func:`own_loop`: ANPD's threshold
    band; PD; none for NPD and PID, which have no linear form), its linear form from the exact CasADi Jacobian of the law
    (:class:`LawJacobian`), sampled at the control period with the command held (zero-order
    hold): max |eig(Ard + Brd K)|, below 1 when upright is linearly stable. ``radius`` takes
    gain sets as dicts or as rows of a cp matrix in ``names`` order.
    """

    def __init__(self, model: Model, controller):
        self.controller = controller
        self.lin = linear_model(model, controller.period)
        self.loop = own_loop(controller.law)
        # a law without a linear form (NPD, PID) has no radius: NaN, ranked by its runs alone
        self.jac = (None if self.loop is None
                    else LawJacobian.of(model, controller.replace(law=loop_law(self.loop))))

    def radius(self, gain_sets, names=None):
        """Spectral radius (B,) of the sampled loop for each gain set (dict, or cp row with
        ``names``); only the entries the loop's law has are used."""
        if self.jac is None:
            return np.full(len(gain_sets), np.nan)
        cp_sets = self._cp_sets(gain_sets, names)
        if not len(cp_sets):
            return np.zeros(0)
        # all the sets in one mapped Jacobian call and stacked linear algebra: the same values
        # as linear_feedback + closed_loop_matrices set by set, without a call per set
        Acd = sampled_closed_loops(self.lin, self.jac, np.array(cp_sets))
        return np.max(np.abs(np.linalg.eigvals(Acd)), axis=1)

    def _cp_sets(self, gain_sets, names):
        jac = self.jac
        if names is None:
            cp_sets = [jac.cp(**{k: v for k, v in row.items() if k in jac.names}) for row in gain_sets]
        else:   # rows in ``names`` order: the law's own entries, column by column
            rows = np.asarray(gain_sets, float).reshape(-1, len(names))
            cp_sets = np.tile(jac.cp0, (len(rows), 1))
            for j, name in enumerate(names):
                if name in jac.names:
                    cp_sets[:, jac.names.index(name)] = rows[:, j]
        return cp_sets

    def figures(self, gain_sets, names=None):
        """analysis.requirement.loop_figures of each set's own loop broken at the wheel command
        (arrays (B,)); None for a law without a linear form. Arguments as :meth:`radius`."""
        if self.jac is None:
            return None
        return plant_input_figures(self.lin, sampled_gains(self.lin, self.jac,
                                                           self._cp_sets(gain_sets, names)))
