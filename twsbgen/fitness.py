"""The GA's objective over the scenario cases (the paper's Sec. 3.3): the penalised objective
of a gain set's runs (:func:`fall_penalty`, :func:`penalised_objective`), :class:`CaseEvaluator`,
which runs a generation's gain sets through the cases in one batch per case, and
:func:`reference_scales`, what ``tune --normalise`` divides each case's J by. The GA that ranks
by it is :mod:`twsbgen.tune`.
"""

from __future__ import annotations

import numpy as np

from .errors import TwsbError

__all__ = ["CASE_CHOICES", "FALL_PENALTY_PER_SAMPLE", "fall_penalty", "fall_fractions",
           "penalised_objective", "CaseEvaluator", "reference_scales"]

# tune's --case choices and the scenario cases each runs
CASE_CHOICES = {"1": ("1",), "2": ("2",), "both": ("1", "2")}
# A fall costs FALL_PENALTY_PER_SAMPLE per simulated sample (summed over the cases): see
# penalised_objective.
FALL_PENALTY_PER_SAMPLE = 1e3


def fall_penalty(samples):
    """The cost of a fall, for runs totalling ``samples`` samples over the cases.

    FALL_PENALTY_PER_SAMPLE per sample: an average E1 + E2 of 1000 per sample, an RMS error of
    31.6 m (squared) or a mean error of 1000 m (absolute).
    """
    return FALL_PENALTY_PER_SAMPLE * samples


def fall_fractions(fall_time, duration):
    """:func:`penalised_objective`'s fall fractions: each run's fall time (s) over the run's
    ``duration`` (s); 1 for a run that did not fall (NaN), where the fraction is not read."""
    return np.nan_to_num(fall_time, nan=duration) / duration


def penalised_objective(objectives, fallen, fall_fraction, samples):
    """Combine per-case results into the GA's objective, one value per gain set.

    objectives, fallen, fall_fraction: arrays (cases x B): J of each run, whether it fell, and the
    fall time as a fraction of the run's duration (ignored where it did not fall); samples: total
    samples over the cases. With P = fall_penalty(samples):
      - no case falls: sum over the cases of J, capped at P (a cap that only a run with an RMS error
        over 31 m ever meets);
      - some case falls: P (1 + sum over the fallen cases of (1 - fall_fraction)), in (P, (1 + cases) P]:
        falling later, or in fewer cases, is better, and every fall is worse than any non-fall.
    A non-finite J counts as a fall at t = 0.
    """
    objectives = np.atleast_2d(np.asarray(objectives, float))
    fallen = np.atleast_2d(np.asarray(fallen, bool))
    fraction = np.atleast_2d(np.asarray(fall_fraction, float))
    broken = ~np.isfinite(objectives)
    fallen = fallen | broken
    fraction = np.where(broken | ~np.isfinite(fraction), 0.0, np.clip(fraction, 0.0, 1.0))
    P = fall_penalty(samples)
    upright = np.minimum(np.where(fallen, 0.0, objectives).sum(axis=0), P)
    falls = P * (1.0 + np.where(fallen, 1.0 - fraction, 0.0).sum(axis=0))
    return np.where(fallen.any(axis=0), falls, upright)


class CaseEvaluator:
    """The paper's objective over the scenario cases: cp_sets (B x ncp, in
    ClosedLoop.control_names order) -> J (B,), one ClosedLoop.batch call per case.

    closed_loop: a ClosedLoop (compile=True for speed); cases: scenario cases ("1", "2");
    objective: "squared" or "absolute"; threads: threads of the CasADi map; pulse: case 2's
    reading (simulate.PULSES), pulse_amplitude its amplitude instead; a pulse the robot cannot
    survive is refused before any run (simulate.require_survivable).
    """

    def __init__(self, closed_loop, cases=("1", "2"), objective="squared", threads=2,
                 pulse="printed", scenarios=(), pulse_amplitude=None):
        from .simulate import Scenario, require_survivable
        self.closed_loop = closed_loop
        self.kind = objective
        self.threads = threads
        if scenarios:    # scenario files: ((name, Scenario), ...)
            self.cases = tuple(name for name, _ in scenarios)
            self.scenarios = [s for _, s in scenarios]
        else:
            self.cases = tuple(cases)
            self.scenarios = [Scenario(case=c, pulse=pulse, pulse_amplitude=pulse_amplitude) for c in self.cases]
        for name, s in zip(self.cases, self.scenarios):
            s.validate()
            require_survivable(closed_loop, s, f"tune: {'case ' if name in CASE_CHOICES else ''}{name}")
        period = closed_loop.controller.period
        self.steps = [int(round(s.duration / period)) for s in self.scenarios]
        self.runs_per_set = len(self.cases)
        self.fall_cost = fall_penalty(sum(self.steps))
        self.scales = np.ones(len(self.cases))    # J of each case divided by (tune --normalise)
        for steps in set(self.steps):   # build (and JIT-compile) now, not in the first call
            closed_loop.run_function(steps)

    def per_case(self, cp_sets):
        """Per-case arrays (cases x B): objective, fallen, fall fraction, verdict, and the
        batch's metric arrays per case."""
        from .simulate import objective
        J, fallen, fraction, verdict, outs = [], [], [], [], []
        for scenario in self.scenarios:
            squared = self.kind == "squared"    # batch's 'objective' is the squared one
            out = self.closed_loop.batch(scenario, cp_sets, threads=self.threads,
                                         trajectories=not squared)
            J.append(out["objective"] if squared else
                     [objective(r, self.kind, self.closed_loop.pitch_trim) for r in out["results"]])
            fallen.append(out["fallen"] > 0.5)
            fraction.append(fall_fractions(out["fall_time"], scenario.duration))
            verdict.append(out["verdict"])
            outs.append(out)
        return np.array(J), np.array(fallen), np.array(fraction), np.array(verdict), outs

    def assess(self, cp_sets):
        """(J (B,), bad (B,)): the penalised objective, and whether a run of the set falls or
        ends in a limit cycle."""
        return self.start(cp_sets)()

    def start(self, cp_sets):
        """:meth:`assess` begun: every case's runs start on the kernel's helper threads now
        (ClosedLoop.start_rankings: the cases' runs share the kernel's blocks), and the function
        returned takes each case's figures as its runs end (the next case's go on meanwhile)
        and returns (J, bad). Only the figures the ranking reads are computed
        (ClosedLoop.start_batch's ``ranking``; :meth:`per_case`'s verdicts, the same bits). The function takes ``needed`` (B,) bool, the sets whose bad
        the caller reads (None: all): a set's limit-cycle test runs only where it is needed and
        no earlier case has found it bad; bad is False for the others (the Scorer ranks a set
        that misses its margins by them, whatever its runs' verdicts)."""
        if self.kind != "squared":      # the absolute objective is of the trajectories
            def whole(needed=None):
                J, fallen, fraction, verdict, _ = self.per_case(np.atleast_2d(cp_sets))
                return self._assess(J, fallen, fraction,
                                    (verdict == "limit_cycle") | (verdict == "fell"))
            return whole
        pending = self.closed_loop.start_rankings(self.scenarios, cp_sets, threads=self.threads)

        def finish(needed=None):
            outs = []
            tested = True if needed is None else np.array(needed, bool)
            for runs in pending:
                outs.append(runs(cycles=tested))
                tested = tested & ~(outs[-1]["fell"] | outs[-1]["limit_cycle"])
            return self._assess(
                np.array([o["objective"] for o in outs]), np.array([o["fallen"] > 0.5 for o in outs]),
                np.array([fall_fractions(o["fall_time"], s.duration)
                          for o, s in zip(outs, self.scenarios)]),
                np.array([o["fell"] | o["limit_cycle"] for o in outs]))
        return finish

    def _assess(self, J, fallen, fraction, bad_runs):
        """(J, bad) of the per-case arrays (cases x B); bad_runs: a run fell or cycles."""
        bad = np.any(fallen | bad_runs, axis=0)
        J = J / self.scales[:, None]
        return penalised_objective(J, fallen, fraction, sum(self.steps)), bad

    def __call__(self, cp_sets):
        return self.assess(cp_sets)[0]

    def details(self, cp):
        """{case: {"objective", "fallen", "fall_time", "verdict", "settling_time",
        "limit_cycle"}} for one cp vector."""
        from .simulate import CYCLE_KEYS
        J, fallen, fraction, verdict, outs = self.per_case(np.atleast_2d(cp))
        out = {}
        for i, (c, s) in enumerate(zip(self.cases, self.scenarios)):
            o = outs[i]
            settle = float(o["settling_time"][0])
            lc = None
            if verdict[i, 0] == "limit_cycle":
                lc = {"channel": str(o["limit_cycle.channel"][0]),
                      **{k: None if np.isnan(v := float(o[f"limit_cycle.{k}"][0])) else v
                         for k in CYCLE_KEYS}}
            out[c] = {"objective": float(J[i, 0]), "fallen": bool(fallen[i, 0]),
                      "fall_time": float(fraction[i, 0] * s.duration) if fallen[i, 0] else None,
                      "verdict": str(verdict[i, 0]),
                      "settling_time": None if np.isnan(settle) else settle, "limit_cycle": lc}
        return out


def reference_scales(model, controller, scenarios, kind="squared"):
    """tune --normalise: each scenario's J under the reference design, the lqr law (the
    discrete LQR at the control period as the clamped PD cascade, analysis.lqr_controller: the
    controller's limits, clamp and period), run once on the nominal robot.

    Dividing each case's J by it makes every scenario count about 1 for a set as good as that
    reference, so a scenario whose cost no causal law can make small (the printed case 2's
    forced run-away of about 70 m, docs/tuning.md) does not outweigh the others by orders of
    magnitude. Returns (scales (cases,), {case: J or None}): None (scale 1) where the reference
    falls or has no cascade form. The same for every law, so normalised J compare across laws.
    """
    from .analysis import lqr_controller
    from .simulate import ClosedLoop, objective
    try:
        reference = lqr_controller(model, controller)
    except (TwsbError, ValueError, np.linalg.LinAlgError):
        return np.ones(len(scenarios)), {}
    # through the batch kernel, as the GA's own runs: the same bits on every machine
    loop = ClosedLoop(model, reference, compile=True)
    cp = np.atleast_2d(loop.control_parameters())
    refs = []
    for scenario in scenarios:
        out = loop.batch(scenario, cp, threads=1, trajectories=kind != "squared")
        J = (out["objective"][0] if kind == "squared"
             else objective(out["results"][0], kind, loop.pitch_trim))
        fell = bool(out["fallen"][0] > 0.5)
        refs.append(None if fell or not (np.isfinite(J) and J > 0) else float(J))
    scales = np.array([1.0 if r is None else r for r in refs])
    return scales, refs
