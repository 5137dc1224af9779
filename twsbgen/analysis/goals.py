"""Run goals: how a law with no linearisation is judged where a linear law has its margins.

NPD's terms k |e|^c sign(e) have a gain that is unbounded (c < 1) or zero (c > 1) at e = 0, so
the law has no linear form at upright and no margins (twsbgen.analysis.requirement). What issue
25 asks of a gain set an engineer would sign, beyond margins, is then checked by runs of the
nominal robot at the control period, each :data:`GOAL_DURATION` s long, so that the limit-cycle
test sees periods up to 10 s:

- ``move``: case 1, the 0.5 m move, with ideal sensors: no limit cycle above 1 mrad p-p (the
  sampled loop of an unbounded gain at e = 0 chatters around upright);
- ``noise``: the same move with 0.002 rad of Gaussian noise on the measured pitch and wheel
  angles (simulate's ``--case noise``): no limit cycle above the noise's own swing;
- ``tilt``: a 0.1 rad initial pitch at rest, no move: it must recover.

A run meets its goal when its verdict is settled or in_band (twsbgen.simulate.classify).
:class:`RunGoals` turns the runs into a deficit that tune ranks by as it ranks a missed margin
(2 + d / (1 + d)): 0 when every run meets its goal; per run that does not, 1 plus how far its
last third is from settling (:func:`tail_swing`: pitch p-p / 0.01 rad + the largest position
error / 0.02 m, at most :data:`SWING_CAP`) for a run that cycles or still moves,
:data:`FALL_DEFICIT` for a fall; so the GA climbs from falls through large swings and small
ones to sets that settle.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["GOAL_DURATION", "FALL_DEFICIT", "RunGoals", "goal_scenarios", "ranked_by_goals"]

GOAL_DURATION = 30.0        # s: a third of it is the longest cycle period found
SWING_CAP = 100.0           # a run that stays up counts at most 1 + this (a run-away: 2 m off)
FALL_DEFICIT = 1000.0       # a fall: more than every run running away
PITCH_SWING, POSITION_SWING = 0.01, 0.02    # rad and m p-p: one unit of deficit each
MET = ("settled", "in_band")


def ranked_by_goals(law: str, requirement) -> bool:
    """Whether tune ranks a ``law`` set by its goal runs: a law without a linear form (its
    registry record's ``linear`` None: NPD, PID), unless the margin ``requirement`` is None
    (Table 1's ranking by the runs alone)."""
    from ..laws import get
    return requirement is not None and get(law).linear is None


def goal_scenarios():
    """{name: simulate.Scenario} of the goal runs (module docstring)."""
    from ..simulate import Scenario
    return {"move": Scenario(case="1", duration=GOAL_DURATION),
            "noise": Scenario(case="noise", duration=GOAL_DURATION),
            "tilt": Scenario(case="1", duration=GOAL_DURATION, reference="none",
                             initial_tilt=0.1)}


def tail_swing(signals):
    """(B,): each run's last third in bands, its pitch p-p / PITCH_SWING plus its largest
    position error / POSITION_SWING: the distance from settling of a run that cycles or still
    moves, which the GA climbs down. ``signals``: ClosedLoop.batch's (signals=True)."""
    tail = slice(2 * len(signals["t"]) // 3, None)
    pitch = np.asarray(signals["pitch"], float)[:, tail]
    error = np.asarray(signals["x_ref"], float)[tail] - np.asarray(signals["x"], float)[:, tail]
    return np.ptp(pitch, axis=1) / PITCH_SWING + np.max(np.abs(error), axis=1) / POSITION_SWING


class RunGoals:
    """The goal runs of gain sets on one closed loop (simulate.ClosedLoop, compiled for speed).

    ``deficit(cp_sets)``: (B,) as the module docstring says, cp_sets in the loop's
    control_names order; ``verdicts(cp)``: {run: verdict} of one set, for the reports."""

    text = (f"settles in case 1, under --case noise and from a 0.1 rad tilt at rest "
            f"({GOAL_DURATION:g} s runs, nominal robot)")

    def __init__(self, closed_loop, threads: int = 2):
        self.closed_loop, self.threads = closed_loop, threads
        self.scenarios = goal_scenarios()

    def _runs(self, cp_sets, signals=False):
        cp_sets = np.atleast_2d(np.asarray(cp_sets, float))
        return {name: self.closed_loop.batch(s, cp_sets, threads=self.threads, signals=signals)
                for name, s in self.scenarios.items()}

    def deficit(self, cp_sets):
        total = 0.0
        for out in self._runs(cp_sets, signals=True).values():
            verdict = np.asarray(out["verdict"]).astype(str)
            with np.errstate(invalid="ignore"):     # a fall's NaN swing is not the one taken
                swing = np.minimum(tail_swing(out["signals"]), SWING_CAP)
            total = total + np.select([np.isin(verdict, MET), verdict == "fell"],
                                      [0.0, FALL_DEFICIT], 1.0 + swing)
        return np.asarray(total, float)

    def verdicts(self, cp):
        """{run: {"verdict", "pitch_pp", "position_pp"}} of one set (the cycle's swings, rad and
        m p-p, None without a cycle)."""
        def value(x):
            x = float(np.asarray(x, float)[0])
            return None if math.isnan(x) else x
        return {name: {"verdict": str(out["verdict"][0]),
                       "pitch_pp": value(out["limit_cycle.pitch_rad"]),
                       "position_pp": value(out["limit_cycle.position_m"])}
                for name, out in self._runs(cp).items()}

    def summary(self, cp_best, cp_initial):
        """tune's record: {"requirement": the goals' text, "best"/"initial": :meth:`verdicts`,
        "best_meets": bool}."""
        best = self.verdicts(cp_best)
        return {"requirement": self.text, "best": best, "initial": self.verdicts(cp_initial),
                "best_meets": all(r["verdict"] in MET for r in best.values())}
