"""Stability with margins (issue 25 item 1): analysis.requirement's figures against an
independent computation on two robots, the requirement's verdicts and its syntax."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from twsbgen.analysis.requirement import (DEFAULT_REQUIREMENT, MarginRequirement, figures_row,
                                          loop_figures, plant_input_figures)
from twsbgen.errors import TwsbError

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"

# tuned_anpd.toml as committed before issue 25: stable, with a 0.05 deg phase margin at the wheel
# command (0.013 deg at the pitch measurement) and a 65 s mode: the gains the verdict must refuse
FRAGILE = """law = "anpd"
kp1 = 0.799589
kd1 = 0.0574769
kp2 = 15.53
kd2 = 0.910329
c1 = 0.5
c2 = 1.1
delta1 = 0.1
delta2 = 0.1
pitch_ref_limit = 0.3
torque_limit = 1.0
fall_limit = 0.8
period = 0.01
integration_step = 0.001
"""


def _linear(robot, controller):
    from twsbgen.analysis.feedback import LawJacobian, linear_feedback
    from twsbgen.analysis.linear import linear_model
    from twsbgen.analysis.run import loop_law, own_loop
    from twsbgen.model import derive
    from twsbgen.spec import load_robot
    model = derive(load_robot(robot))
    lin = linear_model(model, controller.period)
    own = own_loop(controller.law)
    return lin, linear_feedback(lin, LawJacobian(model, controller.replace(law=loop_law(own))))


def _independent(Ad, Bd, K, T):
    """The same figures another way: a fine scan of the loop gain, the transfer function's
    polynomials (scipy.signal.ss2tf) solved for |L| = 1 by brentq, integer delays by a shift
    register of commands, and the slowest pole from the roots of 1 + L = 0."""
    from scipy.optimize import brentq
    from scipy.signal import ss2tf
    n = len(Ad)
    closed = lambda k: Ad + k * Bd @ K          # noqa: E731 - u = k K x

    def stable(k):
        return np.max(np.abs(np.linalg.eigvals(closed(k)))) < 1
    ks = np.geomspace(1e-3, 1e3, 6001)
    ok = np.array([stable(k) for k in ks])
    one = np.searchsorted(ks, 1.0)
    lo = one
    while lo > 0 and ok[lo - 1]:
        lo -= 1
    hi = one
    while hi < len(ks) - 1 and ok[hi + 1]:
        hi += 1
    num, den = ss2tf(Ad, Bd, -K, np.zeros((1, 1)))
    L = lambda w: np.polyval(num[0], np.exp(1j * w * T)) / np.polyval(den, np.exp(1j * w * T))  # noqa
    grid = np.linspace(1e-3, math.pi / T * (1 - 1e-9), 200001)
    mag = np.abs(L(grid)) - 1
    pm, delay = math.inf, math.inf
    for i in np.nonzero(np.sign(mag[:-1]) != np.sign(mag[1:]))[0]:
        w = brentq(lambda v: abs(L(v)) - 1, grid[i], grid[i + 1], xtol=1e-12)
        lag = (math.degrees(np.angle(L(w))) + 180) % 360     # the lag that puts L on -1
        pm, delay = min(pm, lag, 360 - lag), min(delay, math.radians(lag) / (w * T))

    def stable_late(m):
        """u_k = K x_{k-m}: the state with the m commands in flight."""
        M = np.zeros((n + m, n + m))
        M[:n, :n] = Ad
        if m == 0:
            return stable(1.0)
        M[:n, n + m - 1:] = Bd
        M[n:n + 1, :n] = K
        for j in range(1, m):
            M[n + j, n + j - 1] = 1
        return np.max(np.abs(np.linalg.eigvals(M))) < 1
    # closed-loop poles: the roots of den + num (1 + L = 0), not the eigenvalues of A + B K
    radius = np.max(np.abs(np.roots(np.polyadd(den, num[0]))))
    return {"k_min": ks[lo], "k_max": ks[hi], "pm": pm, "delay": delay,
            "stable_late": stable_late, "tau": -T / math.log(radius)}


@pytest.mark.parametrize("robot,gains", [("paper_sim", "anpd_gains"), ("paper_sim", None),
                                         ("nxtway_gs", "nxtway_gs_gains")])
def test_figures_equal_an_independent_computation(robot, gains, tmp_path):
    from twsbgen.spec import load_controller
    path = EXAMPLES / f"{gains}.toml" if gains else tmp_path / "fragile.toml"
    if gains is None:
        path.write_text(FRAGILE)
    c = load_controller(path)
    lin, fb = _linear(EXAMPLES / f"{robot}.toml", c)
    f = figures_row(plant_input_figures(lin, fb.K))
    ref = _independent(lin.Ard, lin.Brd, fb.K, lin.period)
    assert f["stable"]
    for key in ("k_min", "k_max"):      # the scan's resolution 2.3e-3, the figures' 1e-3
        if 1e-3 < f[key] < 1e3:
            assert f[key] == pytest.approx(ref[key], rel=4e-3), key
    assert f["phase_deg"] == pytest.approx(ref["pm"], abs=0.02)
    assert f["delay_periods"] == pytest.approx(ref["delay"], rel=1e-3, abs=1e-4)
    d = f["delay_periods"]
    if d < 20:      # integer delays on either side of the margin
        assert ref["stable_late"](math.floor(d)) and not ref["stable_late"](math.ceil(d))
    assert (f["radius_delayed"] < 1) == ref["stable_late"](1)
    assert f["time_constant"] == pytest.approx(ref["tau"], rel=1e-3)


def test_the_requirement_refuses_fragile_gains_and_passes_the_lqr_derived_ones(tmp_path):
    from twsbgen.spec import load_controller
    (tmp_path / "fragile.toml").write_text(FRAGILE)
    robot = EXAMPLES / "paper_sim.toml"
    lin, fb = _linear(robot, load_controller(tmp_path / "fragile.toml"))
    fragile = figures_row(plant_input_figures(lin, fb.K))
    short = DEFAULT_REQUIREMENT.shortfalls(fragile)
    assert fragile["stable"] and fragile["phase_deg"] < 0.1 and fragile["radius_delayed"] > 1
    assert [s.split()[0] for s in short] == ["stable", "phase", "delay", "slowest"]
    lin, fb = _linear(robot, load_controller(EXAMPLES / "anpd_gains.toml"))
    good = figures_row(plant_input_figures(lin, fb.K))
    assert DEFAULT_REQUIREMENT.shortfalls(good) == []
    assert good["radius_delayed"] < 1 and good["k_min"] < 0.5 and good["k_max"] > 2
    # meets and deficit agree with the words, and rank the fragile set below
    figs = plant_input_figures(lin, np.stack([fb.K, fb.K * 0]))
    assert DEFAULT_REQUIREMENT.meets(figs).tolist() == [True, False]
    deficit = DEFAULT_REQUIREMENT.deficit(figs)
    assert deficit[0] == 0 and deficit[1] > 5          # K = 0: the open loop is unstable
    loose = MarginRequirement(gain_low=0.99, gain_high=1.01, phase_deg=0.01, delay_periods=0.001,
                              time_constant=100)
    assert loose.shortfalls(fragile) == []


# examples/design_gains.py's designs of the voltage robots: robot, period, q, r
VOLTAGE_DESIGNS = [("hobby_12v", 0.01, (100, 1, 10, 0.1), 0.01),
                   ("nxtway_gs", 0.004, (100, 1, 10, 0.1), 0.01),
                   ("experiment", 0.001, (100, 1, 10, 0.1), 0.1)]


@pytest.mark.slow
@pytest.mark.parametrize("robot, period, q, r", VOLTAGE_DESIGNS)
def test_anpd_designed_with_its_compensation_is_the_lqr_and_keeps_its_margins(robot, period, q, r):
    """On a voltage robot ANPD's model compensation is part of its linear form (it cancels the
    back-EMF's damping): gains designed with it give exactly the discrete LQR's feedback, those
    designed without it do not (the fragile loops of before), and the committed file keeps the
    default margins."""
    from twsbgen.analysis.feedback import (LawJacobian, cascade_gains_from_lqr, compensation_gains,
                                           discrete_lqr, linear_feedback)
    from twsbgen.analysis.linear import command_weight_scale, linear_model, reduction
    from twsbgen.laws.seeds import band_gains
    from twsbgen.model import derive
    from twsbgen.spec import load_controller, load_robot
    model = derive(load_robot(EXAMPLES / f"{robot}.toml"))
    committed = load_controller(EXAMPLES / f"{robot}_gains.toml")
    lin = linear_model(model, period)
    s = command_weight_scale(reduction(model)[1])
    lqr = -discrete_lqr(lin.Ard, lin.Brd, np.diag(q), np.atleast_2d(r * s * s))
    compensation = compensation_gains(model, committed)
    assert np.max(np.abs(compensation)) > 1     # V per unit of z: not a rounding-level term

    def law_K(linear):
        c = committed.replace(**band_gains(linear, committed.c1, committed.c2, committed.delta1,
                                           committed.delta2))
        return linear_feedback(lin, LawJacobian(model, c)).K
    with_it = law_K(cascade_gains_from_lqr(model, period, q, r, compensation))
    assert np.allclose(with_it, lqr, rtol=1e-9, atol=1e-9)
    without = law_K(cascade_gains_from_lqr(model, period, q, r))
    assert np.allclose(without - lqr, compensation, rtol=1e-9, atol=1e-9)

    _, fb = _linear(EXAMPLES / f"{robot}.toml", committed)
    assert np.allclose(fb.K, lqr, rtol=2e-3)           # the file's gains: 4 decimals
    assert DEFAULT_REQUIREMENT.shortfalls(figures_row(plant_input_figures(lin, fb.K))) == []


def test_a_torque_robot_has_no_compensation_at_upright(paper_model):
    from twsbgen.analysis.feedback import compensation_gains
    from twsbgen.spec import load_controller
    assert np.array_equal(compensation_gains(paper_model, load_controller(EXAMPLES / "anpd_gains.toml")),
                          np.zeros(4))
    assert np.array_equal(compensation_gains(paper_model, load_controller(EXAMPLES / "tuned_pd.toml")),
                          np.zeros(4))


def test_loops_on_one_plant_get_the_bits_of_loops_on_several(paper_model):
    """loop_figures takes a faster path when every loop has the one plant (tune's
    generations: the response kept, its gain edges of both directions in one array): the same
    bits as the general path, that of loops on different plants."""
    from twsbgen.analysis.requirement import loop_figures
    from twsbgen.spec import load_controller
    lin, fb = _linear(EXAMPLES / "paper_sim.toml", load_controller(EXAMPLES / "anpd_gains.toml"))
    rng = np.random.default_rng(7)
    K = fb.K.reshape(1, 1, 4) * rng.uniform(0.3, 3.0, (9, 1, 4))      # stable and unstable
    other = lin.Ard * (1 + 1e-3 * rng.normal(size=lin.Ard.shape))
    plants = np.stack([lin.Ard if i % 3 else other for i in range(9)])
    mixed = loop_figures(plants, lin.Brd, -K, lin.period)
    one = [i for i in range(9) if i % 3]
    alone = loop_figures(lin.Ard, lin.Brd, -K[one], lin.period)
    assert 0 < alone["stable"].sum() < len(one)
    for key, values in alone.items():
        assert values.tobytes() == mixed[key][one].tobytes(), key


def test_a_law_jacobian_is_made_once_per_model_and_controller():
    """tune's margins and its LQR seed share one LawJacobian (LawJacobian.of), kept while its
    model lives and no longer."""
    import gc

    from twsbgen.analysis.feedback import _JACOBIANS, LawJacobian
    from twsbgen.model import derive
    from twsbgen.spec import load_controller, load_robot
    model = derive(load_robot(EXAMPLES / "paper_sim.toml"))
    c = load_controller(EXAMPLES / "anpd_gains.toml")
    jac = LawJacobian.of(model, c)
    assert LawJacobian.of(model, c.replace(law="anpd")) is jac
    assert LawJacobian.of(model, c.replace(law="pd")) is not jac
    key = id(model)
    del model, jac
    gc.collect()
    assert key not in _JACOBIANS


def test_loop_figures_of_an_unstable_loop_say_so():
    A = np.array([[1.1]])
    f = figures_row(loop_figures(A, np.array([[1.0]]), np.zeros((1, 1, 1)), 0.01))
    assert not f["stable"] and f["radius"] == pytest.approx(1.1)
    assert DEFAULT_REQUIREMENT.shortfalls(f) == ["unstable (spectral radius 1.1)"]


def test_requirement_syntax():
    r = MarginRequirement.parse("gain=0.4:3, phase=45")
    assert (r.gain_low, r.gain_high, r.phase_deg, r.delay_periods) == (0.4, 3.0, 45.0, 1.0)
    assert MarginRequirement.parse(r.text()) == r
    assert MarginRequirement.parse("") == DEFAULT_REQUIREMENT
    for bad in ("gain=2:3", "phase=x", "delay", "speed=1", "gain=0.5", "tau=0", "phase=-1"):
        with pytest.raises(TwsbError, match="--require-margins|margin requirement"):
            MarginRequirement.parse(bad)


def test_bad_require_margins_is_a_one_line_error(run_cli, tmp_path):
    status, _, err = run_cli("analyze", EXAMPLES / "paper_sim.toml", "--require-margins", "phase=abc",
                             "--out", tmp_path)
    assert status == 2 and "--require-margins" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_require_stable_means_with_margins(run_cli, tmp_path):
    robot = EXAMPLES / "paper_sim.toml"
    fragile = tmp_path / "fragile.toml"
    fragile.write_text(FRAGILE)
    status, out, err = run_cli("analyze", robot, "--controller", fragile, "--duration", "0.2",
                               "--require-stable", "--out", tmp_path / "a")
    assert status == 1 and "stable but fragile" in err and "phase margin 0.0" in err
    assert "--require-stable checks anpd_band: stable but fragile" in out
    # a requirement loose enough passes the same gains (and says so)
    status, out, err = run_cli("analyze", robot, "--controller", fragile, "--duration", "0.2",
                               "--require-stable", "--require-margins",
                               "gain=0.99:1.01,phase=0.01,delay=0.001,tau=100",
                               "--out", tmp_path / "b")
    assert status == 0, err
    assert "--require-margins" in (tmp_path / "b" / "analysis.md").read_text()
    # NPD is never passed on a PD reading of its gains
    status, out, err = run_cli("analyze", robot, "--controller", EXAMPLES / "tuned_npd.toml",
                               "--duration", "0.2", "--require-stable", "--out", tmp_path / "c")
    assert status == 1 and "no linearisation at e = 0" in err and "--roa" in err


# -- tune keeps the margins (issue 25 item 2) ----------------------------------------------------

def test_a_small_tune_from_the_papers_gains_keeps_the_margins(paper_model, tmp_path):
    """The paper's GA gains are unstable at upright (radius 812): a 6 x 8 tune ranks every set
    that misses the margins below every one that keeps them and returns one that keeps them,
    checked here on the returned gains by the requirement's own figures."""
    from twsbgen import tune as T
    from twsbgen.analysis import BandStability
    from twsbgen.spec import load_controller
    start = load_controller(EXAMPLES / "paper_ga_gains.toml")
    result = T.tune(paper_model, start, T.GAConfig(generations=6, population=8, seed=2, cases=("1",)))
    assert result.margins["best_meets"] and result.margins["requirement"] == DEFAULT_REQUIREMENT.text()
    figures = BandStability(paper_model, result.controller).figures([result.gains])
    assert DEFAULT_REQUIREMENT.shortfalls(figures_row(figures)) == []
    assert not result.margins["initial"]["stable"]
    # Table 1's ranking by the runs alone is still there, by name
    assert T.GAConfig(requirement="none").validate().margin_requirement is None
    with pytest.raises(TwsbError, match="--require-margins"):
        T.GAConfig(requirement="phase=x").validate()
    # gains.toml and summary.json state the margins
    import json
    from twsbgen.reports.tune import write_outputs
    write_outputs(result, tmp_path)
    assert "# margins at the wheel command: loop gain x" in (tmp_path / "gains.toml").read_text()
    assert ": met)" in (tmp_path / "gains.toml").read_text()
    stability = json.loads((tmp_path / "summary.json").read_text())["stability"]
    assert stability["margins"]["best_meets"] is True
    assert stability["margins"]["best"]["phase_deg"] >= 30


def test_sets_that_miss_the_margins_rank_below_every_set_that_keeps_them(paper_model):
    from twsbgen import tune as T
    from twsbgen.analysis import BandStability
    from twsbgen.simulate import ClosedLoop
    from twsbgen.spec import load_controller
    good = load_controller(EXAMPLES / "anpd_gains.toml")
    fragile = good.replace(kp2=0.7 * good.kp2)      # stable, but a mode with tau 0.96 s
    loop = ClosedLoop(paper_model, good)
    space = T.GeneSpace(dict(T.TABLE1_BOUNDS), loop.control_names, loop.control_parameters())
    gains = [[getattr(c, g) for g in space.free] for c in (good, fragile)]
    cheap = lambda cp_sets: np.array([1e9, 1.0])         # noqa: E731 - the fragile set's J is lower
    scorer = T.Scorer(cheap, BandStability(paper_model, good), space,
                      requirement=DEFAULT_REQUIREMENT)
    (good_rank, good_J), (fragile_rank, fragile_J) = scorer.fitnesses(gains)
    assert good_rank == 0 and 2 <= fragile_rank < 3 and fragile_J < good_J
    assert sorted([(good_rank, good_J), (fragile_rank, fragile_J)])[0][1] == good_J
    loose = T.Scorer(cheap, BandStability(paper_model, good), space, requirement=None)
    assert [r for r, _ in loose.fitnesses(gains)] == [0.0, 0.0]


# NPD sets on the paper robot (kp1, kd1, kp2, kd2): one that settles in the goal runs (the first
# design-set tune ranked by them, examples/tuned_npd.toml), and the tune before them, whose outer
# loop's unbounded gain at e = 0 cycles 0.26 rad p-p.
NPD_SETTLES = dict(kp1=0.0237697, kd1=0.137532, kp2=3.15863, kd2=3.34019)
NPD_CYCLES = dict(kp1=0.00321033, kd1=146.549, kp2=3.90701, kd2=4.17963)


@pytest.mark.slow
def test_a_law_without_a_linear_form_is_ranked_by_its_goal_runs(paper_model):
    """NPD has no margins: tune ranks it by the goal runs (analysis.goals), a set that settles
    under noise and from the tilt in class 0, a cycling one in [2, 3), a falling one near 3,
    whatever their J; each deficit is its runs' sum, checked here against single runs."""
    from twsbgen import tune as T
    from twsbgen.analysis import BandStability, RunGoals, goal_scenarios
    from twsbgen.analysis.goals import FALL_DEFICIT, SWING_CAP
    from twsbgen.simulate import ClosedLoop
    from twsbgen.spec import load_controller
    npd = load_controller(EXAMPLES / "paper_ga_gains.toml", law="npd")
    loop = ClosedLoop(paper_model, npd, compile=True)
    goals = RunGoals(loop)
    # settles, cycles, drifts (no outer loop), falls
    sets = [NPD_SETTLES, NPD_CYCLES, dict(NPD_SETTLES, kp1=0.0, kd1=0.0),
            dict(NPD_SETTLES, kp2=0.01, kd2=0.01)]
    cp = np.array([loop.control_parameters(**g) for g in sets])
    deficit = goals.deficit(cp)
    single = [[ClosedLoop(paper_model, npd.replace(**g)).simulate(s)
               for s in goal_scenarios().values()] for g in sets]
    assert [[r.metrics["verdict"] for r in runs] for runs in single] == [
        ["settled"] * 3, ["limit_cycle"] * 3, ["not_settled"] * 3, ["fell"] * 3]

    def expected(run):      # 1 + the last third's pitch p-p / 0.01 + largest position error / 0.02
        tail = run.t >= run.t[2 * len(run.t) // 3]
        swing = np.ptp(run.pitch[tail]) / 0.01 + np.max(np.abs(run.x_ref - run.x)[tail]) / 0.02
        return {"settled": 0.0, "fell": FALL_DEFICIT}.get(run.metrics["verdict"], 1 + min(swing, SWING_CAP))
    # (the cycle is chaotic: its swing in a single run differs by some % from the batch's, 14 %
    # since the heading loop acts on the noise's differential part)
    assert deficit == pytest.approx([sum(map(expected, runs)) for runs in single], rel=0.25)
    assert deficit[0] == 0 and deficit[1] > 20 and 3 < deficit[2] <= 3 * (1 + SWING_CAP)
    assert deficit[3] == 3 * FALL_DEFICIT
    space = T.GeneSpace(dict(T.TABLE1_BOUNDS), loop.control_names, loop.control_parameters())
    cheap = lambda cp_sets: np.array([1e9, 1.0, 0.5, 0.1])    # noqa: E731 - the bad sets' J is lower
    scorer = T.Scorer(cheap, BandStability(paper_model, npd), space,
                      requirement=DEFAULT_REQUIREMENT, goals=goals)
    ranks = [r for r, _ in scorer.fitnesses([[g[k] for k in space.free] for g in sets])]
    assert ranks[0] == 0 and 2 < min(ranks[1:3]) and max(ranks[1:3]) < ranks[3] < 3
    summary = goals.summary(cp[0], cp[1])
    assert summary["best_meets"] and summary["initial"]["noise"]["verdict"] == "limit_cycle"


def test_normalise_divides_each_case_by_the_clamped_lqr_cascade(paper_model):
    """tune --normalise: each case's J over the reference design's J on it (the LQR written as
    the clamped PD cascade, run once on the nominal robot), the same for every law."""
    from twsbgen import tune as T
    from twsbgen.analysis import cascade_gains_from_lqr
    from twsbgen.simulate import ClosedLoop, Scenario, objective
    from twsbgen.spec import load_controller
    anpd = load_controller(EXAMPLES / "anpd_gains.toml")
    scenarios = [Scenario(case="1", duration=2.0), Scenario(case="1", initial_tilt=0.1,
                                                           reference="none", duration=2.0)]
    scales, refs = T.reference_scales(paper_model, anpd, scenarios)
    pd = anpd.replace(law="pd", **{g: float(f"{v:.10g}")       # lqr_controller's rounding
                                   for g, v in cascade_gains_from_lqr(paper_model, anpd.period).items()})
    runs = [ClosedLoop(paper_model, pd).simulate(s) for s in scenarios]
    assert refs == pytest.approx([objective(r) for r in runs], rel=1e-12)
    assert scales.tolist() == refs
    npd_scales, _ = T.reference_scales(paper_model, anpd.replace(law="npd"), scenarios)
    assert npd_scales.tolist() == scales.tolist()
    loop = ClosedLoop(paper_model, anpd, compile=True)
    ev = T.CaseEvaluator(loop, scenarios=tuple(zip(("a", "b"), scenarios)))
    cp = loop.control_parameters()[None]
    raw = ev(cp)[0]
    ev.scales = scales
    assert ev(cp)[0] == pytest.approx(sum(objective(r) / s for r, s in zip(
        [ClosedLoop(paper_model, anpd).simulate(s) for s in scenarios], scales)), rel=1e-9)
    assert raw == pytest.approx(sum(objective(ClosedLoop(paper_model, anpd).simulate(s))
                                    for s in scenarios), rel=1e-9)


@pytest.mark.slow
def test_no_summary_line_depends_on_the_duration(paper_model, tmp_path):
    """analyze's verdicts (the loops, --require-stable's, the ANPD locus of the report's
    summary) are the same for 2 s and 10 s runs; the lines that describe the runs themselves
    (Lyapunov shares, (41) sample counts) name their horizon."""
    from twsbgen.app.analyze import AnalyzeOptions, analyze
    from twsbgen.reports.analyze import summary_lines
    from twsbgen.spec import load_controller
    c = load_controller(EXAMPLES / "tuned_anpd.toml")
    a, b = (analyze(paper_model, c, AnalyzeOptions(duration=d)) for d in (2.0, 10.0))
    short, long = (list(summary_lines(r)) for r in (a, b))
    keep = lambda lines: [x for x in lines if "Lyapunov" not in x and "eq. (41)" not in x]  # noqa
    assert keep(short) == keep(long)
    assert all(" over 2 s" in x for x in short if x not in keep(short))
    assert a.max_errors == b.max_errors
    assert ({k: s["first_unstable"] for k, s in a.locus.items()}
            == {k: s["first_unstable"] for k, s in b.locus.items()})


def test_why_the_published_gains_fail_in_si():
    """docs/controller.md: the outer gains make the PD cascade unstable in continuous time (poles
    at +5.97 and +3.17e4 1/s); the pitch loop alone is stable in continuous time but not sampled
    at 0.01 s (largest |z| 2.56)."""
    from twsbgen.spec import load_controller
    c = load_controller(EXAMPLES / "paper_ga_gains.toml").replace(law="pd")
    lin, fb = _linear(EXAMPLES / "paper_sim.toml", c)
    poles = np.sort(np.linalg.eigvals(lin.Ar + lin.Br @ fb.K).real)
    assert poles[-2:] == pytest.approx([5.97, 3.17e4], rel=2e-3)
    inner = np.linalg.eigvals(lin.Ar + lin.Br @ fb.inner)
    assert np.max(inner.real) <= 1e-9 and np.min(inner.real) == pytest.approx(-347.5, rel=1e-3)
    sampled = np.abs(np.linalg.eigvals(lin.Ard + lin.Brd @ fb.inner))
    assert np.max(sampled) == pytest.approx(2.56, rel=1e-3)
