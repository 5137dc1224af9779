"""Robust tuning: the GA objective averaged over a fixed set of drawn robots.

This module owns :func:`robust_evaluator`, the hook of ``twsbgen tune --robust``
(docs/robustness.md, "Robust tuning"): it draws the campaign's robots once and returns
``evaluate(cp_sets) -> J``, each gain set scored on the same robots, delays, scales and noise
(common random numbers) with the nominal tuner's fall penalty, one batched call per delay group
and case. The GA is :mod:`twsbgen.tune`, the use case that builds this objective for ``--robust``
:mod:`twsbgen.app.tune`.
"""

from __future__ import annotations

import numpy as np

from ..errors import TwsbError
from .campaign import load_campaign
from .draws import DrawSet, LoopCache

__all__ = ["robust_evaluator"]


def robust_evaluator(model, controller, campaign_path, *, samples, seed, cases=None,
                     objective="squared", threads=2):
    """The robust objective for the GA: ``evaluate(cp_sets (B x ncp)) -> J (B,)``.

    Each row of cp_sets is a controller parameter vector in ClosedLoop.control_names order (its
    torque_limit is scaled by each robot's torque_limit_scale). The robots are draws
    0..samples-1 of the campaign with ``seed`` (parameters, delays, scales, noise), drawn ONCE:
    every call scores on the same robots. For each robot, the cases (default: the campaign's
    runs, its ``[scenarios] files`` included; scenario settings from the campaign) are combined
    exactly as the nominal tuner combines them (:func:`twsbgen.fitness.penalised_objective`:
    objectives summed over the cases, a fall costs more than any run that stays up, falling
    later costs less); J is the mean over the robots, so a campaign without spread gives the
    nominal tuner's J. One batched call per delay group and case, of B x (robots in the group)
    closed loops; ``evaluate.start(cp_sets)`` begins them and returns the function that gives
    (J, False) (the GA ranks the margins while they run). ``evaluate.runs_per_set`` is the
    number of closed loops per gain set (samples x cases). It has no ``assess``: a fall on some
    drawn robot is priced by J (a draw's case 2 with a period of delay can be past what the
    torque limit holds), not a veto.
    """
    from ..scenarios import load_scenario
    from ..fitness import fall_fractions, penalised_objective

    campaign = load_campaign(campaign_path, model.spec)
    if campaign.scenario_files:
        campaign = campaign.with_scenarios([(f.stem, load_scenario(f, model.spec), f)
                                            for f in campaign.scenario_files])
    cases = tuple(str(c) for c in (cases or campaign.runs))
    campaign.check_budget(controller.period, samples=samples,
                          samples_option="--robust-samples")
    scenarios = {c: campaign.scenario_of(c) for c in cases}
    for s in scenarios.values():
        s.validate()
    cache = LoopCache(model, controller, threads)
    nominal = cache.loop()
    for s in scenarios.values():
        if s.case == "2":
            nominal.channel(s)
    draws = DrawSet(campaign, nominal.numeric.p0, seed, range(samples))
    groups = draws.groups()
    names = nominal.control_names
    tl = names.index("torque_limit")
    noise = {(g, c): draws.noise(pos, c, cache.batcher(*g, scenarios[c]).steps, scenarios[c])
             for g, pos in groups.items() for c in cases}
    total_steps = sum(cache.batcher(0, 0, scenarios[c]).steps for c in cases)

    def start(cp_sets):
        """The objective's runs begun (every delay group and case on the kernel's helper
        threads, Batcher.start): a function that takes their figures as they end and returns
        (J (B,), False), as the GA's Scorer reads an evaluator's start (``needed``, the sets
        whose verdicts the Scorer reads, is moot: there are none)."""
        cp_sets = np.atleast_2d(np.asarray(cp_sets, float))
        if cp_sets.ndim != 2 or cp_sets.shape[1] != len(names):
            raise TwsbError(f"cp_sets must have {len(names)} columns ({', '.join(names)})")
        B, nc = len(cp_sets), len(cases)
        pending = []
        for g, pos in groups.items():
            m = len(pos)
            cp_rows = np.repeat(cp_sets, m, axis=0)              # row b*m + j: candidate b, robot j
            cp_rows[:, tl] *= np.tile(draws.torque_scale[pos], B)
            p_rows = np.tile(draws.p_rows[pos], (B, 1))
            xi = None if draws.xi_scale is None else np.tile(draws.xi_scale[pos], B)
            for k, c in enumerate(cases):
                n = noise[(g, c)]
                noise_rows = None if n is None else np.tile(n, (B, 1, 1))
                batcher = cache.batcher(*g, scenarios[c])
                pending.append((pos, k, c, batcher, batcher.start(cp_rows, p_rows, noise_rows, xi)))

        def finish(needed=None):
            J = np.zeros((nc, B, samples))
            fallen = np.zeros((nc, B, samples), bool)
            fraction = np.zeros((nc, B, samples))
            for pos, k, c, batcher, runs in pending:
                m = len(pos)
                res = batcher.metrics(runs(), objective, objective_only=True)
                J[k][:, pos] = res["objective"].reshape(B, m)
                fallen[k][:, pos] = (res["fallen"] > 0.5).reshape(B, m)
                fraction[k][:, pos] = fall_fractions(res["fall_time"],
                                                     scenarios[c].duration).reshape(B, m)
            J /= np.asarray(robust_objective.scales, float).reshape(nc, 1, 1)
            per_robot = penalised_objective(J.reshape(nc, -1), fallen.reshape(nc, -1),
                                            fraction.reshape(nc, -1), total_steps)
            return per_robot.reshape(B, samples).mean(axis=1), False
        return finish

    def robust_objective(cp_sets):
        return start(cp_sets)()[0]

    robust_objective.start = start
    robust_objective.control_names = names
    robust_objective.samples, robust_objective.cases = samples, cases
    # each case's J is divided by its scale (tune --normalise sets them: fitness.reference_scales)
    robust_objective.scenarios = [scenarios[c] for c in cases]
    robust_objective.scales = np.ones(len(cases))
    robust_objective.runs_per_set = samples * len(cases)
    return robust_objective
