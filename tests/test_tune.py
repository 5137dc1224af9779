"""GA tuning (issue 4): the GA never loses the starting gains, the tuned gains balance the robot,
the same seed gives the same files, the CLI runs end to end and rejects bad input."""

import json
import os
import signal
import sys
import types

import numpy as np
import pytest

from conftest import EXAMPLES

from twsbgen.errors import TwsbError
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller
from twsbgen import tune as T
from twsbgen.reports import tune as R

ROBOT = EXAMPLES / "paper_sim.toml"
GAINS = EXAMPLES / "anpd_gains.toml"
SMALL = ("--generations", "3", "--population", "6", "--pulse", "gravity_23deg")


@pytest.fixture(scope="module")
def anpd():
    return load_controller(GAINS)


@pytest.fixture(scope="module")
def small_run(paper_model, anpd):
    return T.tune(paper_model, anpd, T.GAConfig(generations=3, population=6, seed=3,
                                                pulse="gravity_23deg"))


def objective_of(model, controller, cases=("1", "2")):
    """J of one controller by single runs (not the GA's batch), and whether any case fell."""
    loop = ClosedLoop(model, controller)
    results = [loop.simulate(Scenario(case=c, pulse="gravity_23deg")) for c in cases]
    from twsbgen.simulate import objective
    return sum(objective(r) for r in results), [r.metrics["fallen"] for r in results]


# -- the GA ----------------------------------------------------------------------------------

def test_small_run_improves_and_never_gets_worse(small_run):
    r = small_run
    assert r.generations == 3 and len(r.history) == 4
    assert r.best_objective <= r.initial_objective
    best = [h[1] for h in r.history]
    assert all(b2 <= b1 for b1, b2 in zip(best, best[1:])), "elitism: the best never gets worse"
    assert best[0] <= r.initial_objective and best[-1] == r.best_objective
    assert all(m >= b and md >= b for _, b, m, md in r.history)
    # (6 initial + 3 generations x 6 children) gain sets x 2 cases
    assert r.evaluations == (6 + 3 * 6) * 2
    for g, (lo, hi) in T.TABLE1_BOUNDS.items():
        assert lo <= r.gains[g] <= hi


def test_sets_met_again_take_their_fitness_from_the_memo(paper_model, anpd):
    """A CaseEvaluator's repeated gain sets are not simulated again, and the GA is the same as
    with an evaluator that simulates every set: the same history, gains and objectives."""
    config = T.GAConfig(generations=8, population=8, seed=5, pulse="gravity_23deg")
    loop = ClosedLoop(paper_model, anpd, compile=True)
    evaluator = T.CaseEvaluator(loop, config.cases, pulse=config.pulse)

    class EverySet:     # not a CaseEvaluator: no memo
        runs_per_set, fall_cost = evaluator.runs_per_set, evaluator.fall_cost
        sets = 0

        def assess(self, cp_sets):
            self.sets += len(cp_sets)
            return evaluator.assess(cp_sets)

    every = EverySet()
    plain = T.tune(paper_model, anpd, config, evaluator=every, closed_loop=loop)
    memo = T.tune(paper_model, anpd, config, evaluator=evaluator, closed_loop=loop)
    assert plain.repeats == 0 and every.sets == 8 + 8 * 8
    assert memo.repeats > 0
    assert memo.history == plain.history and memo.gains == plain.gains
    assert memo.best_objective == plain.best_objective and memo.evaluations == plain.evaluations


def test_a_sets_verdict_is_tested_only_where_the_ranking_reads_it(paper_model, anpd):
    """CaseEvaluator.start's function given ``needed`` (the Scorer's sets that keep their
    margins): the same J, and the same bad for the needed sets; False for the others, whose
    limit-cycle test is skipped."""
    loop = ClosedLoop(paper_model, anpd, compile=True)
    evaluator = T.CaseEvaluator(loop, ("1", "2"), pulse="gravity_23deg")
    base = loop.control_parameters()
    cp_sets = np.tile(base, (12, 1))
    names = loop.control_names
    rng = np.random.default_rng(4)
    for g, (lo, hi) in T.TABLE1_BOUNDS.items():
        cp_sets[1:, names.index(g)] = rng.uniform(lo, hi, 11)
    J, bad = evaluator.assess(cp_sets)
    assert 0 < bad.sum() < len(bad)
    needed = np.arange(12) % 3 != 1
    J_some, bad_some = evaluator.start(cp_sets)(needed)
    assert J_some.tobytes() == J.tobytes()
    assert np.array_equal(bad_some, bad & needed) and (bad & ~needed).any()


def test_reported_objectives_match_single_runs(paper_model, anpd, small_run):
    """The GA's J (batched, compiled) is the J of ordinary single runs of the same gains."""
    J0, fell0 = objective_of(paper_model, anpd)
    assert small_run.initial_objective == pytest.approx(J0, rel=1e-12)
    J1, fell1 = objective_of(paper_model, small_run.controller)
    assert not any(fell1)
    assert small_run.best_objective == pytest.approx(J1, rel=1e-12)


def test_starting_gains_survive_when_they_are_the_optimum(paper_model, anpd):
    """An evaluator whose minimum is the starting gains: elitism must return exactly them."""
    loop = ClosedLoop(paper_model, anpd)
    start = np.array([anpd.kp1, anpd.kd1, anpd.kp2, anpd.kd2])
    cols = [loop.control_names.index(g) for g in T.GENES]
    seen = []

    def distance(cp_sets):
        seen.append(cp_sets.shape)
        return np.sum((cp_sets[:, cols] - start) ** 2, axis=1)
    r = T.tune(paper_model, anpd, T.GAConfig(generations=5, population=4, seed=1),
               evaluator=distance, closed_loop=loop)
    assert r.best_objective == 0.0 and r.initial_objective == 0.0
    assert r.gains == dict(zip(T.GENES, start.tolist()))
    assert seen[0] == (4, len(loop.control_names))       # the whole population in one call
    assert all(shape == (4, len(loop.control_names)) for shape in seen[1:])
    assert r.evaluations == 4 + 5 * 4                     # runs_per_set defaults to 1


def test_crossover_and_mutation_semantics(paper_model, anpd):
    """mutation 0: children only by crossover of two parents; crossover 0 and mutation 0:
    children are copies (never re-evaluated), as DEAP's varOr does."""
    loop = ClosedLoop(paper_model, anpd)
    calls = []

    def count(cp_sets):
        calls.append(len(cp_sets))
        return np.sum(cp_sets[:, :4], axis=1)
    T.tune(paper_model, anpd, T.GAConfig(generations=3, population=5, crossover=0.0,
                                         mutation=0.0), evaluator=count, closed_loop=loop)
    assert calls == [5]                                   # copies keep their fitness
    calls.clear()
    T.tune(paper_model, anpd, T.GAConfig(generations=3, population=5, crossover=1.0,
                                         mutation=0.0), evaluator=count, closed_loop=loop)
    assert calls == [5, 5, 5, 5]


def test_fixed_gene_and_bound_override(paper_model, anpd):
    loop = ClosedLoop(paper_model, anpd)
    bounds = T.bounds_with([T.parse_bound("kd2=2.7205:2.7205"), T.parse_bound("kp1=0:0.5")])
    r = T.tune(paper_model, anpd, T.GAConfig(generations=4, population=6, bounds=bounds),
               evaluator=lambda cp: np.sum(cp[:, :4] ** 2, axis=1), closed_loop=loop)
    assert r.gains["kd2"] == 2.7205
    assert 0 <= r.gains["kp1"] <= 0.5


def test_same_seed_same_result_other_seed_differs(paper_model, anpd):
    loop = ClosedLoop(paper_model, anpd)
    f = lambda cp: np.sum((cp[:, :4] - [1, 2, 3, 4]) ** 2, axis=1)   # noqa: E731
    runs = [T.tune(paper_model, anpd, T.GAConfig(generations=6, population=6, seed=s),
                   evaluator=f, closed_loop=loop) for s in (7, 7, 8)]
    assert R.history_csv(runs[0]) == R.history_csv(runs[1])
    assert R.gains_toml(runs[0]) == R.gains_toml(runs[1])
    assert R.history_csv(runs[0]) != R.history_csv(runs[2])


def test_global_random_state_is_restored(paper_model, anpd):
    import random
    random.seed(123)
    expected = random.random()
    random.seed(123)
    T.tune(paper_model, anpd, T.GAConfig(generations=2, population=3),
           evaluator=lambda cp: cp[:, 0], closed_loop=ClosedLoop(paper_model, anpd))
    assert random.random() == expected


def test_progress_bar_shows_best(paper_model, anpd, capsys):
    T.tune(paper_model, anpd, T.GAConfig(generations=2, population=3), progress=True,
           evaluator=lambda cp: 1 + cp[:, 0], closed_loop=ClosedLoop(paper_model, anpd))
    err = capsys.readouterr().err
    assert "best J" in err and "2/2" in err


def test_interrupt_keeps_the_best_so_far(paper_model, anpd):
    calls = []

    def evaluator(cp_sets):
        calls.append(1)
        if len(calls) == 4:          # during generation 3
            raise KeyboardInterrupt
        return np.sum((cp_sets[:, :4] - [1, 2, 3, 4]) ** 2, axis=1)
    r = T.tune(paper_model, anpd, T.GAConfig(generations=50, population=5), evaluator=evaluator,
               closed_loop=ClosedLoop(paper_model, anpd))
    assert r.interrupted and r.generations == 2 and len(r.history) == 3
    assert r.best_objective == r.history[-1][1] <= r.initial_objective


def test_interrupt_during_generation_zero_propagates(paper_model, anpd):
    def evaluator(cp_sets):
        raise KeyboardInterrupt
    with pytest.raises(KeyboardInterrupt):
        T.tune(paper_model, anpd, T.GAConfig(generations=5, population=3), evaluator=evaluator,
               closed_loop=ClosedLoop(paper_model, anpd))


# -- the objective ---------------------------------------------------------------------------

def test_fall_penalty_orders_runs():
    samples = 2000
    P = T.fall_penalty(samples)
    J = np.array([[0.1, 0.1, 0.1, 0.1, 5e9, np.nan],
                  [0.2, 0.2, 0.2, 0.2, 0.0, 0.0]])
    fallen = np.array([[False, True, True, True, False, False],
                       [False, False, False, True, False, False]])
    fraction = np.array([[1.0, 0.2, 0.9, 0.9, 1.0, 1.0],
                         [1.0, 1.0, 1.0, 0.9, 1.0, 1.0]])
    out = T.penalised_objective(J, fallen, fraction, samples)
    assert out[0] == pytest.approx(0.3)
    assert out[0] < P <= out[4] < out[2] < out[1]       # any fall is worse than no fall
    assert out[2] < out[3]                               # falling in fewer cases is better
    assert out[1] > out[2]                               # falling later is better
    assert out[4] == P                                   # a huge non-falling J is capped at P
    assert out[5] == P * 2                               # NaN: a fall at t = 0


def test_case_evaluator_penalises_falls(paper_model, anpd):
    loop = ClosedLoop(paper_model, anpd, compile=True)
    ev = T.CaseEvaluator(loop, ("1", "2"), pulse="gravity_23deg")
    good = loop.control_parameters()
    bad = loop.control_parameters(kp2=0.0, kd2=0.0)     # no pitch loop: falls
    J = ev(np.vstack([good, bad]))
    assert J[0] < T.fall_penalty(sum(ev.steps)) < J[1]
    details = ev.details(bad)
    assert details["1"]["fallen"] and details["1"]["fall_time"] > 0
    absolute = T.CaseEvaluator(loop, ("1",), "absolute")(good[None, :])
    from twsbgen.simulate import objective
    assert absolute[0] == pytest.approx(objective(loop.simulate(Scenario(case="1")), "absolute"))


# -- the committed result ----------------------------------------------------------------------

def _design_objective(model, tuned, text):
    """The J a committed design-set result states, computed again: the robust objective of its
    command's campaign and sample count (GA seed 0), each case over the reference design's J."""
    import re
    from twsbgen.robustness import robust_evaluator
    samples = int(re.search(r"--robust-samples (\d+)", text).group(1))
    campaign = EXAMPLES / re.search(r"--robust (\S+)", text).group(1)
    evaluate = robust_evaluator(model, tuned, campaign, samples=samples, seed=0)
    if "--normalise" in text:
        evaluate.scales, _ = T.reference_scales(model, tuned, evaluate.scenarios)
    loop = ClosedLoop(model, tuned)
    return float(evaluate(loop.control_parameters()[None])[0])


def _back_in_band(run):
    """The time (s) from which |x_ref - x| and |pitch| stay within 0.02 to the end."""
    outside = np.nonzero((np.abs(run.x_ref - run.x) > 0.02) | (np.abs(run.pitch) > 0.02))[0]
    return float(run.t[outside[-1] + 1]) if len(outside) else float(run.t[0])


@pytest.mark.slow
@pytest.mark.parametrize("name, law, c2", [("tuned_pd.toml", "pd", 1.1), ("tuned_npd.toml", "npd", 1.1),
                                          ("tuned_anpd.toml", "anpd", 1.1),
                                          ("tuned_gains.toml", "anpd", 1.1),
                                          ("tuned_gains_c2_1p5.toml", "anpd", 1.5)])
def test_committed_tuned_gains(paper_model, name, law, c2):
    """The committed per-law results of the design set (issue 25, docs/tuning.md): the paper's
    exponents (c2 1.5 only in the named speed variant), the J their header states is the design
    objective computed again; PD and ANPD keep the default margins, hold no limit cycle under
    sensor noise, recover from a 0.1 rad tilt and stay up through the printed case 2 over 60 s,
    ANPD back inside 0.02 m and 0.02 rad by 36 s. NPD, which has no linear form and so no
    margins, meets the same run goals (tune ranks it by them: twsbgen.analysis.goals); the
    printed pulse is not among them, and the NPD the GA finds now falls under it (at 3.37 s:
    docs/tuning.md), which this test states rather than hides."""
    import re
    from twsbgen.analysis import BandStability
    from twsbgen.analysis.requirement import DEFAULT_REQUIREMENT, figures_row
    tuned = load_controller(EXAMPLES / name)
    assert (tuned.law, tuned.c1, tuned.c2) == (law, 0.5, c2)
    text = (EXAMPLES / name).read_text()
    stated = float(re.search(r"J = ([0-9.e+]+), from", text).group(1))
    assert stated == pytest.approx(_design_objective(paper_model, tuned, text), rel=1e-9)
    loop = ClosedLoop(paper_model, tuned)
    noise = loop.simulate(Scenario(case="noise", duration=20.0))
    tilt = loop.simulate(Scenario(case="1", initial_tilt=0.1, reference="none", duration=10.0))
    push = loop.simulate(Scenario(case="2", duration=60.0))
    for run in (noise, tilt):
        assert not run.metrics["fallen"]
    assert push.metrics["fallen"] == (law == "npd")
    stability = BandStability(paper_model, tuned)
    if law == "npd":        # no linear form, no margins: ranked by its goal runs instead
        assert stability.loop is None
    else:
        assert DEFAULT_REQUIREMENT.shortfalls(figures_row(stability.figures([tuned.gains]))) == []
    assert noise.metrics["verdict"] != "limit_cycle"
    # (NPD's small outer gains, which keep its chatter at 2.4 mrad p-p, recover in 5.4 s)
    assert tilt.metrics["verdict"] == "settled" and tilt.metrics["settling_time"] < (
        7.0 if law == "npd" else 3.0)
    if name in ("tuned_anpd.toml", "tuned_gains.toml"):   # not the c2 = 1.5 speed variant
        assert _back_in_band(push) <= 36.0


@pytest.mark.slow
def test_the_committed_experiment_gains_keep_their_margins_and_settle_a_bigger_push():
    """examples/tuned_experiment.toml (docs/tuning.md, "Result for the experiment robot"): the
    default margins at upright, and case 2's gravity_23deg pulse (0.9015) settled at 1.0, 1.25
    and 1.4 of it over 30 s, where the printed experiment_gains.toml falls under 1.22 of it
    (kept here as the reason for the file)."""
    from twsbgen.analysis import BandStability
    from twsbgen.analysis.requirement import DEFAULT_REQUIREMENT, figures_row
    from twsbgen.model import derive
    from twsbgen.spec import load_robot
    model = derive(load_robot(EXAMPLES / "experiment.toml"))
    tuned = load_controller(EXAMPLES / "tuned_experiment.toml")
    printed = load_controller(EXAMPLES / "experiment_gains.toml")
    stability = BandStability(model, tuned)
    assert DEFAULT_REQUIREMENT.shortfalls(figures_row(stability.figures([tuned.gains]))) == []
    for scale in (1.0, 1.25, 1.4):
        push = Scenario(case="2", pulse_amplitude=0.9015 * scale, duration=30.0)
        run = ClosedLoop(model, tuned).simulate(push)
        assert run.metrics["verdict"] == "settled", (scale, run.metrics["verdict"])
    falls = ClosedLoop(model, printed).simulate(Scenario(case="2", pulse_amplitude=0.9015 * 1.22,
                                                         duration=30.0))
    assert falls.metrics["fallen"]


# -- the CLI ---------------------------------------------------------------------------------

@pytest.mark.slow
def test_cli_small_run_end_to_end(run_cli, tmp_path):
    out = tmp_path / "tune"
    status, stdout, stderr = run_cli("tune", ROBOT, "--controller", GAINS, *SMALL, "--out", out)
    assert status == 0, stderr
    assert "tuned gains" in stdout
    for name in ("gains.toml", "history.csv", "summary.json", "convergence.png"):
        assert (out / name).is_file()
    tuned = load_controller(out / "gains.toml")
    summary = json.loads((out / "summary.json").read_text())
    for key in ("initial_objective", "best_objective", "generations", "evaluations",
                "wall_seconds", "simulation_seconds", "ga_seconds"):
        assert key in summary
    assert summary["generations"] == 3 and summary["evaluations"] == 48
    assert summary["best_objective"] <= summary["initial_objective"]
    assert {k: getattr(tuned, k) for k in T.GENES} == summary["best_gains"]
    rows = (out / "history.csv").read_text().splitlines()
    assert rows[0] == "generation,best_objective,mean_objective,median_objective" and len(rows) == 5
    assert float(rows[-1].split(",")[1]) == summary["best_objective"]
    assert (out / "convergence.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    staging = [p for p in list(out.iterdir()) + list(out.parent.iterdir())
               if p.name.startswith(".twsbgen-") and p.name != ".twsbgen-output"]
    assert not staging


@pytest.mark.slow
def test_cli_same_seed_gives_identical_files(run_cli, tmp_path):
    outs = []
    for i, seed in enumerate(("5", "5", "6")):
        out = tmp_path / f"run{i}"
        status, _, err = run_cli("tune", ROBOT, "--controller", GAINS, *SMALL, "--case", "1",
                                 "--seed", seed, "--out", out)
        assert status == 0, err
        outs.append(out)
    for name in ("gains.toml", "history.csv"):
        assert (outs[0] / name).read_bytes() == (outs[1] / name).read_bytes()
    assert (outs[0] / "history.csv").read_bytes() != (outs[2] / "history.csv").read_bytes()
    s0, s1 = (json.loads((o / "summary.json").read_text()) for o in outs[:2])
    timings = {"wall_seconds", "setup_seconds", "simulation_seconds", "ga_seconds"}
    assert {k: v for k, v in s0.items() if k not in timings} == \
        {k: v for k, v in s1.items() if k not in timings}


def test_cli_absolute_objective_and_single_case(run_cli, tmp_path):
    out = tmp_path / "abs"
    status, _, err = run_cli("tune", ROBOT, "--controller", GAINS, "--generations", "1",
                             "--population", "3", "--case", "2", "--objective", "absolute",
                             "--pulse", "gravity_23deg", "--out", out)
    assert status == 0, err
    s = json.loads((out / "summary.json").read_text())
    assert s["settings"]["cases"] == ["2"] and s["settings"]["objective"] == "absolute"
    assert s["evaluations"] == 6
    assert list(s["cases"]["initial"]) == ["2"]


def test_cli_interrupt_writes_best_so_far(run_cli, tmp_path, monkeypatch):
    original = T.CaseEvaluator.start
    calls = []

    def interrupted(self, cp_sets):
        calls.append(1)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return original(self, cp_sets)
    monkeypatch.setattr(T.CaseEvaluator, "start", interrupted)
    out = tmp_path / "int"
    status, _, err = run_cli("tune", ROBOT, "--controller", GAINS, "--generations", "20",
                             "--population", "4", "--case", "1", "--out", out)
    assert status == 130
    assert "interrupted after generation 1 of 20" in err
    s = json.loads((out / "summary.json").read_text())
    assert s["interrupted"] and s["generations"] == 1
    assert load_controller(out / "gains.toml").kp1 == s["best_gains"]["kp1"]
    assert len((out / "history.csv").read_text().splitlines()) == 3


def test_cli_sigterm_writes_best_so_far_and_exits_143(run_cli, tmp_path, monkeypatch):
    """Issue 28 item 4: a SIGTERM ends tune as Ctrl-C does, with 128 + SIGTERM; the best so far
    is written without convergence.png (its drawing took seconds)."""
    original = T.CaseEvaluator.start
    calls = []

    def terminated(self, cp_sets):
        calls.append(1)
        if len(calls) == 3:
            os.kill(os.getpid(), signal.SIGTERM)     # cli.main's handler: the GA stops here
        return original(self, cp_sets)
    monkeypatch.setattr(T.CaseEvaluator, "start", terminated)
    out = tmp_path / "term"
    status, _, err = run_cli("tune", ROBOT, "--controller", GAINS, "--generations", "20",
                             "--population", "4", "--case", "1", "--out", out)
    assert status == 143, err
    assert err.strip().splitlines() == [
        f"twsbgen: terminated (SIGTERM) after generation 1 of 20; best so far written to {out}"]
    assert json.loads((out / "summary.json").read_text())["interrupted"]
    assert sorted(p.name for p in out.iterdir()) == [".twsbgen-output", "gains.toml",
                                                     "history.csv", "summary.json"]


def test_an_interrupt_before_any_acceptable_set_is_an_interrupt_not_a_failed_tune(
        run_cli, tmp_path, monkeypatch):
    """An interrupt in generation 1 of a GA no set of which kept the margins yet said "no gain
    set the GA tried keeps the margins" and exited 2; it is an interrupt: 130, nothing written."""
    original = T.CaseEvaluator.start
    calls = []

    def interrupted(self, cp_sets):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return original(self, cp_sets)
    monkeypatch.setattr(T.CaseEvaluator, "start", interrupted)
    out = tmp_path / "int"
    status, _, err = run_cli("tune", ROBOT, "--controller", GAINS, "--generations", "20",
                             "--population", "4", "--case", "1", "--require-margins",
                             "gain=0.001:1000", "--out", out)
    assert status == 130, err
    assert err.strip().splitlines() == ["twsbgen: interrupted"]
    assert not out.exists()


@pytest.mark.slow
def test_cli_robust_hook_is_wired(run_cli, tmp_path, monkeypatch):
    """--robust calls twsbgen.robustness.robust_evaluator with the documented arguments."""
    received = {}

    def robust_evaluator(model, controller, campaign_path, samples, seed, cases, objective):
        received.update(samples=samples, seed=seed, cases=cases, objective=objective,
                        campaign=campaign_path, law=controller.law, model=model)

        def evaluate(cp_sets):
            return np.sum(cp_sets[:, :4], axis=1)
        evaluate.runs_per_set = samples * len(cases or ("1", "2"))   # None: the campaign's runs
        return evaluate
    module = types.ModuleType("twsbgen.robustness")
    module.robust_evaluator = robust_evaluator
    monkeypatch.setitem(sys.modules, "twsbgen.robustness", module)
    campaign = tmp_path / "campaign.toml"
    campaign.write_text("# test\n")
    out = tmp_path / "robust"
    status, _, err = run_cli("tune", ROBOT, "--controller", GAINS, "--generations", "2",
                             "--population", "3", "--robust", campaign, "--robust-samples", "4",
                             "--seed", "9", "--out", out)
    assert status == 0, err
    assert received["samples"] == 4 and received["seed"] == 9
    assert received["cases"] is None and received["objective"] == "squared"   # the campaign's runs
    assert received["campaign"] == campaign and received["law"] == "anpd"
    s = json.loads((out / "summary.json").read_text())
    assert s["evaluations"] == (3 + 2 * 3) * 4 * 2
    status, _, err = run_cli("tune", ROBOT, "--controller", GAINS, "--generations", "1",
                             "--population", "3", "--robust", campaign, "--case", "2",
                             "--out", tmp_path / "case2")
    assert status == 0, err
    assert received["cases"] == ("2",)                                        # --case given


@pytest.mark.parametrize("args, message", [
    (("--bound", "kp1=50:10"), "lower 50.0 > upper 10.0"),
    (("--bound", "kp1=-1:10"), "must not be negative"),
    (("--bound", "kq1=0:10"), "unknown gene 'kq1'"),
    (("--bound", "kp1=0-10"), "NAME=LOWER:UPPER"),
    (("--bound", "kp1=a:10"), "must be numbers"),
    (("--bound", "kp1=1:10"), "outside its bounds"),
    (("--population", "1"), "population must be at least 2"),
    (("--crossover", "1.5"), "crossover probability must be in [0, 1]"),
    (("--mutation", "-0.1"), "mutation probability must be in [0, 1]"),
    (("--crossover", "0.5", "--mutation", "0.8"), "must not exceed 1"),
    (("--generations", "0"), "generations must be at least 1"),
    (("--mutation", "nan"), "mutation probability must be in [0, 1]"),
])
def test_cli_bad_input_exits_2_with_one_line(run_cli, tmp_path, args, message):
    out = tmp_path / "bad"
    status, stdout, stderr = run_cli("tune", ROBOT, "--controller", GAINS, *args, "--out", out)
    assert status == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0], stderr
    assert not out.exists()


def test_config_validation_api():
    with pytest.raises(TwsbError, match="objective"):
        T.GAConfig(objective="cubic").validate()
    with pytest.raises(TwsbError, match="bounds are needed"):
        T.GAConfig(bounds={"kp1": (0, 1)}).validate()
    assert T.GAConfig().validate().bounds == T.TABLE1_BOUNDS


# -- issue 11: never return linearly unstable gains -------------------------------------------

@pytest.mark.slow
def test_tune_from_unstable_gains_returns_stable_gains(paper_model):
    """Seeded with the paper's GA gains read in SI (linearly unstable at 0.01 s) on a small
    budget, tune returns gains whose own loop is linearly stable, runs that end without a limit
    cycle, and reports the spectral radius."""
    from twsbgen.analysis import BandStability
    start = load_controller(EXAMPLES / "paper_ga_gains.toml")
    stability = BandStability(paper_model, start)
    assert stability.radius([{g: getattr(start, g) for g in T.GENES}])[0] > 1
    r = T.tune(paper_model, start, T.GAConfig(generations=2, population=4, seed=0, cases=("1",)))
    assert r.initial_spectral_radius > 1 > r.spectral_radius
    assert stability.radius([r.gains])[0] == pytest.approx(r.spectral_radius)
    assert r.details["best"]["1"]["verdict"] not in ("limit_cycle", "fell")
    summary = R.summary(r)
    assert summary["stability"]["spectral_radius"] == r.spectral_radius < 1


def test_unstable_and_oscillating_sets_rank_below_stable_ones(paper_model, anpd):
    """An evaluator that prefers the unstable gains: tune still returns a stable set."""
    from twsbgen.analysis import BandStability
    loop = ClosedLoop(paper_model, anpd)
    col = loop.control_names.index("kd2")

    def prefers_weak_damping(cp_sets):
        return cp_sets[:, col]            # J falls with kd2: the unstable sets look best
    r = T.tune(paper_model, anpd, T.GAConfig(generations=3, population=6, seed=2,
                                             bounds=T.bounds_with([("kd2", 0.0, 5.0)])),
               evaluator=prefers_weak_damping, closed_loop=loop)
    assert BandStability(paper_model, anpd).radius([r.gains])[0] < 1


def test_the_command_line_in_gains_toml_is_shell_quoted(run_cli, tmp_path):
    """Issue 28 item 7: a robot file named r$(touch X).toml gives a `# command:` line that a
    shell takes back as the same words, running nothing."""
    import shlex
    import subprocess
    robot = tmp_path / "r$(touch X).toml"
    robot.write_text((EXAMPLES / "paper_sim.toml").read_text())
    out = tmp_path / "out"
    status, _, err = run_cli("tune", robot, "--controller", GAINS, "--generations", "1",
                             "--population", "4", "--case", "1", "--no-progress", "--out", out)
    assert status == 0, err
    line = next(x for x in (out / "gains.toml").read_text().splitlines() if x.startswith("# command: "))
    command = line.removeprefix("# command: ")
    words = shlex.split(command)
    assert words[:3] == ["twsbgen", "tune", robot.name]
    subprocess.run(["bash", "-c", "true " + command.removeprefix("twsbgen ")], cwd=tmp_path, check=True)
    assert not (tmp_path / "X").exists()


# -- the same bytes on every machine (issue 28) ----------------------------------------------

GOLDEN = __import__("pathlib").Path(__file__).parent / "golden" / "tune_design_small.toml"
DESIGN_SMALL = ("--law", "anpd", "--generations", "2", "--population", "6",
                "--robust", EXAMPLES / "design.toml", "--robust-samples", "2", "--normalise")


def _machine_variants():
    """Environments that change every processor-dependent choice this machine can change: the
    kernel's ISA and lane width (TWSBGEN_KERNEL), OpenBLAS's kernels (OPENBLAS_CORETYPE),
    numpy's SIMD dispatch (NPY_DISABLE_CPU_FEATURES) and the thread count."""
    from numpy._core._multiarray_umath import __cpu_dispatch__
    from twsbgen.batch_kernel import runnable_isas
    best = runnable_isas()[-1]
    plain = {"TWSBGEN_KERNEL": "sse2:2", "OPENBLAS_CORETYPE": "Prescott",
             "OPENBLAS_NUM_THREADS": "1"}
    if "X86_V3" in __cpu_dispatch__:
        plain["NPY_DISABLE_CPU_FEATURES"] = " ".join(f for f in ("X86_V3", "X86_V4")
                                                     if f in __cpu_dispatch__)
    # twsbgen's own default is one OpenBLAS thread (twsbgen/__init__.py); a user may set more
    blas = {"OPENBLAS_NUM_THREADS": "2"}
    return [(plain, "1"), (blas, "2"), ({**blas, "TWSBGEN_KERNEL": f"{best}:8"}, "2")]


def _tunes_on_every_variant(tmp_path, controller, *args):
    """The gains.toml and history.csv bytes of `twsbgen tune paper_sim.toml --controller
    controller args...` under each machine variant, a fresh process each, as a user runs it."""
    import subprocess
    outs = []
    for i, (env, threads) in enumerate(_machine_variants()):
        out = tmp_path / f"run{i}"
        command = [sys.executable, "-m", "twsbgen", "tune", EXAMPLES / "paper_sim.toml",
                   "--controller", controller, *args, "--threads", threads, "--out", out]
        done = subprocess.run([str(c) for c in command], env={**os.environ, **env},
                              capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        outs.append(out)
    for name in ("gains.toml", "history.csv"):
        assert len({(o / name).read_bytes() for o in outs}) == 1, name
    return outs


@pytest.mark.slow
def test_design_tune_gives_the_same_bytes_on_every_kernel_blas_and_thread_count(tmp_path):
    """The README's design-set tune at a reduced budget, as a user runs it (a fresh process per
    run), under every machine variant: the same gains.toml and history.csv bytes, and the
    committed tests/golden/tune_design_small.toml (written on another machine) as well."""
    outs = _tunes_on_every_variant(tmp_path, EXAMPLES / "paper_ga_gains.toml", *DESIGN_SMALL)
    assert (outs[0] / "gains.toml").read_text() == GOLDEN.read_text(), (
        "the reduced design tune no longer gives tests/golden/tune_design_small.toml: if the "
        "tuning changed on purpose, copy the new gains.toml there (and re-tune examples/tuned_*)")


@pytest.mark.slow
def test_table_1s_tune_gives_the_same_bytes_on_every_kernel_blas_and_thread_count(tmp_path):
    """Table 1's GA (the paper's cases, no design set) at a reduced budget under every machine
    variant: the same bytes. Its J prices a linearly unstable set by its spectral radius, whose
    last bits LAPACK takes from the BLAS kernels: unrounded, history.csv's mean and median
    differed under OPENBLAS_CORETYPE=Prescott from the first generation on."""
    _tunes_on_every_variant(tmp_path, GAINS, "--generations", "3", "--population", "20",
                            "--pulse", "gravity_23deg")


def test_an_interrupt_while_the_plot_is_drawn_keeps_the_tuned_gains(run_cli, tmp_path,
                                                                    monkeypatch):
    """The GA done, a SIGTERM while matplotlib loads (seconds) discarded the whole result."""
    import twsbgen.reports.tune as reports

    def drawing(result, path):
        os.kill(os.getpid(), signal.SIGTERM)
    monkeypatch.setattr(reports, "convergence_plot", drawing)
    out = tmp_path / "tuned"
    status, _, err = run_cli("tune", ROBOT, "--controller", GAINS, "--generations", "1",
                             "--population", "4", "--case", "1", "--out", out)
    assert status == 143, err
    assert err.strip().splitlines() == [f"twsbgen: terminated (SIGTERM) while drawing "
                                        f"convergence.png; the tuned gains are written to {out}"]
    assert not json.loads((out / "summary.json").read_text())["interrupted"]
    assert sorted(p.name for p in out.iterdir()) == [".twsbgen-output", "gains.toml",
                                                     "history.csv", "summary.json"]
