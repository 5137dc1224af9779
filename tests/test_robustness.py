"""Robustness campaigns (issue 7): reproducible draws whatever the chunking or backend, exact
nominal reproduction, exact delays, resuming, bad campaign files, the robust-tuning hook."""

import math
import signal
from contextlib import contextmanager

import numpy as np
import pytest

from conftest import EXAMPLES, interrupt_at, write_campaign as write

from twsbgen import robustness as rb
from twsbgen.errors import SpecError
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller, load_robot

ROBOT = EXAMPLES / "paper_sim.toml"
GAINS = EXAMPLES / "anpd_gains.toml"
UNTUNED = EXAMPLES / "paper_untuned_gains.toml"

# Short runs keep the suite quick; everything that varies varies here.
VARIED = """
samples = 16
seed = 7
chunk_size = 16
[parameters."*"]
relative = 0.2
[parameters.g]
absolute = 0.05
distribution = "normal"
[noise]
pitch = [0.0, 0.01]
wheel = 0.001
[torque_limit]
range = [0.6, 1.0]
[disturbance]
relative = 0.5
[delay]
measurement = [0, 1]
actuation = [0, 1]
[scenarios]
cases = ["1", "2"]
duration = 1.5
"""

ZERO = """
samples = 3
chunk_size = 2
[parameters."*"]
relative = 0.0
[torque_limit]
relative = 0.0
[disturbance]
absolute = 0.0
[delay]
measurement = 0
[scenarios]
cases = ["1", "2"]
duration = 2.0
"""


def test_draws_equal_each_variable_drawn_in_turn(tmp_path):
    """Campaign.draw takes a run of uniform variables in one rng.random call; every value is
    the one Variable.draw gives drawing the variables one after the other from the draw's
    stream (uniform, normal, integer, fixed), in the same order."""
    spec = load_robot(ROBOT)
    for text in (VARIED, ZERO, (EXAMPLES / "robustness.toml").read_text()):
        camp = rb.load_campaign(write(tmp_path, text), spec)
        for index in range(300):
            rng = np.random.default_rng(np.random.SeedSequence(5, spawn_key=(index, 0)))
            expected = [(v.name, v.draw(rng)) for v in camp.variables]
            assert list(camp.draw(5, index).items()) == expected


def same_table(a, b, skip=("chunk",)):
    assert list(a) == list(b)
    for key in a:
        if key in skip:
            continue
        x, y = a[key], b[key]
        if x.dtype.kind in "US":
            assert np.array_equal(x, y), key
        else:
            assert np.array_equal(x, y, equal_nan=True), key


@contextmanager
def time_limit(seconds):
    def fail(*_):
        raise TimeoutError(f"took more than {seconds} s")
    old = signal.signal(signal.SIGALRM, fail)
    signal.alarm(seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


# --- draws -----------------------------------------------------------------------------

def test_draws_stay_in_their_support_and_masses_and_lengths_positive(tmp_path):
    robot = load_robot(ROBOT)
    path = write(tmp_path, """
[parameters."*"]
relative = 0.3
distribution = "normal"
[parameters.R]
relative = 0.2
[delay]
measurement = [1, 3]
""")
    camp = rb.load_campaign(path, robot)
    draws = [camp.draw(5, i) for i in range(3000)]
    nominal = robot.parameter_values
    for p in robot.parameters:
        if p.unit not in ("kg", "m"):
            assert all(d.get(p.name, p.value) == p.value for d in draws)
            continue
        values = np.array([d[p.name] for d in draws])
        assert values.min() > 0
        if p.name == "R":  # uniform +-20 %
            assert nominal["R"] * 0.8 <= values.min() and values.max() <= nominal["R"] * 1.2
        else:              # normal, sigma 30 %, truncated at 3 sigma = 90 %
            assert values.min() >= nominal[p.name] * 0.1 and values.max() <= nominal[p.name] * 1.9
            assert abs(values.std() / nominal[p.name] - 0.3) < 0.03
    delays = {d["measurement_delay"] for d in draws}
    assert delays == {1.0, 2.0, 3.0}
    # a draw depends only on (seed, index)
    assert camp.draw(5, 17) == draws[17] and camp.draw(6, 17) != draws[17]


def test_wilson_interval_known_values():
    low, high = rb.wilson_interval(0, 10)
    assert low == 0 and high == pytest.approx(3.8414588 / 13.8414588, rel=1e-6)
    low, high = rb.wilson_interval(5, 10)
    assert (low, high) == (pytest.approx(0.2365931, abs=1e-6), pytest.approx(0.7634069, abs=1e-6))


# --- reproducibility across chunking and backends ------------------------------------------

@pytest.mark.dask
@pytest.mark.slow
def test_same_seed_same_samples_with_1_or_8_chunks_local_processes_or_dask(tmp_path):
    campaign = write(tmp_path, VARIED)
    one = rb.run_campaign(rb.make_plan(ROBOT, [GAINS], campaign), tmp_path / "one", progress=False)
    plan8 = rb.make_plan(ROBOT, [GAINS], campaign, chunk_size=2)
    assert plan8.n_chunks == 8
    eight = rb.run_campaign(plan8, tmp_path / "eight", progress=False)
    same_table(one, eight)
    assert sorted(set(eight["chunk"])) == list(range(8))
    assert len(one["sample"]) == 16 * 2
    # the draws really vary (every column that should)
    for name in ("M", "g", "noise_pitch", "torque_limit_scale", "measurement_delay", "actuation_delay"):
        assert np.ptp(one[name]) > 0, name
    # another seed gives other draws
    other = rb.run_campaign(rb.make_plan(ROBOT, [GAINS], campaign, seed=8), tmp_path / "other",
                            progress=False, write_outputs=False)
    assert not np.array_equal(other["M"], one["M"])

    from dask.distributed import Client, LocalCluster
    with time_limit(300):
        with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                          dashboard_address=None) as cluster, Client(cluster) as client:
            executor = client.get_executor()
            dask8 = rb.run_campaign(plan8, tmp_path / "dask", executor, window=4, progress=False)
            executor.shutdown()
    same_table(one, dask8)
    assert (tmp_path / "dask" / "samples.csv").read_text().split("\n", 1)[1] == \
        (tmp_path / "eight" / "samples.csv").read_text().split("\n", 1)[1]


@pytest.mark.slow
def test_process_pool_gives_the_same_samples(tmp_path):
    campaign = write(tmp_path, VARIED.replace("samples = 16", "samples = 6"))
    plan = rb.make_plan(ROBOT, [GAINS], campaign, chunk_size=3)
    inline = rb.run_campaign(plan, tmp_path / "inline", progress=False, write_outputs=False)
    with time_limit(300):
        with rb.process_executor(2) as pool:
            pooled = rb.run_campaign(plan, tmp_path / "pool", pool, window=2, progress=False,
                                     write_outputs=False)
    same_table(inline, pooled, skip=())


def test_stopping_a_pool_kills_its_workers_and_closes_its_wake_up_pipe():
    """Issue 28: after Ctrl-C the interpreter's exit hook for process pools wrote to the pool's
    wake-up pipe while its manager thread was closing it ("OSError: Bad file descriptor" after
    the interrupt's one line). _stop_workers returns once the pipe is closed and the workers
    are gone (shutdown(wait=False) had dropped the list of workers it then meant to kill)."""
    import concurrent.futures.process as cfp
    from twsbgen.robustness.runner import _stop_workers
    pool = rb.process_executor(2)
    assert pool.submit(math.sqrt, 4.0).result(timeout=120) == 2.0
    workers = list(pool._processes.values())
    wakeup = pool._executor_manager_thread_wakeup
    manager = pool._executor_manager_thread
    _stop_workers(pool)
    assert wakeup._closed and not manager.is_alive()
    assert manager not in cfp._threads_wakeups or cfp._threads_wakeups[manager]._closed
    assert not any(w.is_alive() for w in workers)


# --- nominal reproduction ---------------------------------------------------------------

def test_zero_spread_campaign_reproduces_the_nominal_simulation(tmp_path, paper_model):
    """To round-off: the campaign's batch runs through the vectorised kernel (twsbgen.batch_kernel,
    its own vector sin and cos within 1 ulp of libm's), simulate() through CasADi's scalar C."""
    campaign = write(tmp_path, ZERO)
    plan = rb.make_plan(ROBOT, [GAINS], campaign)
    table = rb.run_campaign(plan, tmp_path / "out", progress=False)
    loop = ClosedLoop(paper_model, load_controller(GAINS), compile=True)
    back = rb.read_samples_csv(tmp_path / "out" / "samples.csv")
    for case in ("1", "2"):
        nominal = loop.simulate(Scenario(case=case, duration=2.0))
        expected = {f"{k}.{s}" if isinstance(v, dict) else k: (sv if isinstance(v, dict) else v)
                    for k, v in nominal.metrics.items()
                    for s, sv in (v.items() if isinstance(v, dict) else [(None, v)])}
        from twsbgen.simulate import CYCLE_KEYS, objective
        expected["objective"] = objective(nominal)
        # the campaign's tables are numeric: the verdict word stays with simulate, and no
        # limit cycle is NaN in each of its columns (its channel is words: it stays with simulate)
        expected.pop("verdict")
        lc = expected.pop("limit_cycle") or {}
        for sub in CYCLE_KEYS:
            expected[f"limit_cycle.{sub}"] = lc.get(sub)
        rows = table["case"] == case
        assert rows.sum() == 3
        for key, value in expected.items():
            value = np.nan if value is None else float(value)
            for source in (table, back):
                got = source[key][source["case"] == case]
                assert np.allclose(got, np.full(3, value), rtol=1e-9, atol=1e-12, equal_nan=True), \
                    (case, key, got, value)
                assert np.array_equal(got, np.full(3, got[0]), equal_nan=True)   # the 3 draws alike
    for p in load_robot(ROBOT).parameters:
        if p.unit in ("kg", "m"):
            assert np.all(table[p.name] == p.value)
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "Nothing varies in this campaign." in summary


@pytest.mark.slow
def test_batcher_equals_closed_loop_batch(paper_model):
    """The campaign's cached batch runner gives what ClosedLoop.batch gives, bit for bit."""
    controller = load_controller(GAINS)
    loop = ClosedLoop(paper_model, controller, compile=True, measurement_delay=1, actuation_delay=2)
    scenario = Scenario(case="2", duration=1.0)
    rng = np.random.default_rng(0)
    count = 262                                         # pieces 256 + 4 + 2
    p = loop.numeric.p0 * (1 + 0.2 * rng.uniform(-1, 1, (count, len(loop.numeric.p0))))
    cp = np.tile(loop.control_parameters(), (count, 1))
    cp[:, loop.control_names.index("torque_limit")] *= rng.uniform(0.5, 1, count)
    noise = rng.standard_normal((count, 6, 100)) * 0.003
    scales = rng.uniform(0, 2, count)
    expected = loop.batch(scenario, cp, p, noise_sets=noise, xi_scales=scales)
    got = rb.Batcher(loop, scenario, threads=2)(cp, p, noise, scales)
    assert rb.Batcher.pieces(count) == [256, 4, 2]
    assert rb.Batcher.pieces(1000) == [256, 256, 256, 128, 64, 32, 8]
    assert set(expected) - set(got) == {"verdict", "limit_cycle.channel"}   # the tables are numeric
    for key in got:
        assert np.array_equal(got[key], expected[key], equal_nan=True), key


# --- delays -------------------------------------------------------------------------------

@pytest.mark.parametrize("kind", ["measurement", "actuation"])
def test_delay_of_k_periods_is_exact(paper_model, kind):
    """A step in the measured pitch at period j shows in the applied torque at period j + k."""
    controller = load_controller(GAINS)
    scenario = Scenario(case="1", reference="none", duration=0.2)
    steps, j = 20, 6
    noise = np.zeros((1, 6, steps))
    noise[0, 4, j:] = 0.05                                # measured pitch steps by 0.05 rad
    first = {}
    for k in range(4):
        loop = ClosedLoop(paper_model, controller, **{f"{kind}_delay": k})
        result = loop.batch(scenario, noise_sets=noise, trajectories=True)["results"][0]
        for torque in (result.torque_left, result.torque_right):
            assert np.all(torque[:j + k] == 0), (k, torque[:j + k + 1])
            assert torque[j + k] != 0, k
        first[k] = result.torque_left[j + k]
    # the first response is the same command, only later
    assert first[1] == first[0] and first[2] == first[0] and first[3] == first[0]


# --- interrupt and resume ------------------------------------------------------------------

@pytest.mark.slow
def test_interrupted_campaign_resumed_gives_the_same_result(tmp_path, run_cli, capsys):
    campaign = write(tmp_path, VARIED.replace("samples = 16", "samples = 10"))
    plan = rb.make_plan(ROBOT, [GAINS, UNTUNED], campaign, chunk_size=2)
    rb.run_campaign(plan, tmp_path / "whole", progress=False)

    part = tmp_path / "part"
    with pytest.raises(rb.Interrupted, match="2 of 5 chunks are saved.*--resume"):
        rb.run_campaign(plan, part, interrupt_at(3), progress=False)
    saved = sorted((part / "chunks").glob("chunk-*.npz"))
    assert [p.name for p in saved] == ["chunk-000000.npz", "chunk-000001.npz"]
    assert not (part / "samples.csv").exists()
    stamps = {p: p.stat().st_mtime_ns for p in saved}

    status, out, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--controller", UNTUNED,
                               "--campaign", campaign, "--chunk-size", 2, "--out", part)
    assert status == 2 and "--resume" in err and len(err.strip().splitlines()) == 1

    status, out, err = run_cli("robustness", "--resume", part, "--no-progress")
    assert status == 0, err
    assert {p: p.stat().st_mtime_ns for p in saved} == stamps   # finished chunks were kept
    for name in ("samples.csv", "summary.md"):
        assert (part / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name
    assert sorted(p.name for p in (part / "plots").iterdir()) == \
        sorted(p.name for p in (tmp_path / "whole" / "plots").iterdir())

    # a resumed campaign whose inputs changed is refused
    campaign.write_text(campaign.read_text() + "\n# edited\n")
    status, out, err = run_cli("robustness", "--resume", part)
    assert status == 2 and "changed since the campaign started" in err


# --- the CLI, comparison mode ------------------------------------------------------------

@pytest.mark.slow
def test_cli_comparison_runs_the_same_draws_for_every_controller(tmp_path, run_cli):
    campaign = write(tmp_path, VARIED.replace("samples = 16", "samples = 4"))
    status, out, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--compare",
                               f"{UNTUNED},{EXAMPLES / 'paper_ga_gains.toml'}", "--campaign", campaign,
                               "--out", tmp_path / "cmp", "--no-progress")
    assert status == 0, err
    assert "anpd_gains:" in out and "paper_untuned_gains:" in out and "paper_ga_gains:" in out
    both = rb.read_samples_csv(tmp_path / "cmp" / "samples.csv")
    status, out, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
                               "--out", tmp_path / "single", "--no-progress")
    assert status == 0, err
    single = rb.read_samples_csv(tmp_path / "single" / "samples.csv")
    names = ["anpd_gains", "paper_untuned_gains", "paper_ga_gains"]
    assert list(both["controller"][:3]) == names
    drawn = ["M", "R", "Mc", "h", "g", "noise_pitch", "torque_limit_scale", "disturbance_scale",
             "measurement_delay", "actuation_delay"]
    for name in names:
        rows = both["controller"] == name
        for col in drawn + ["sample"]:
            assert np.array_equal(both[col][rows], single[col]), (name, col)
    mine = both["controller"] == "anpd_gains"
    for col in rb.METRIC_COLUMNS:   # adding controllers does not change anyone's results
        assert np.array_equal(both[col][mine], single[col], equal_nan=True), col
    summary = (tmp_path / "cmp" / "summary.md").read_text()
    assert "## Comparison on identical draws" in summary and "| paper_untuned_gains |" in summary
    assert "95% interval (Wilson)" in summary and "## Sensitivity" in summary
    assert (tmp_path / "cmp" / "plots" / "fall_rate_measurement_delay.png").stat().st_size > 1000


BAD = [
    ('[parameters.Mx]\nrelative = 0.1\n', "parameters.Mx", "unknown parameter 'Mx'"),
    ('[parameters.Mc]\nrelative = -0.1\n', "parameters.Mc.relative", "must not be negative"),
    ('[parameters.Mc]\nabsolute = -0.01\ndistribution = "normal"\n', "parameters.Mc.absolute",
     "must not be negative"),
    ('[delay]\nmeasurement = 1.5\n', "delay.measurement", "whole number of control periods"),
    ('[delay]\nactuation = [0, 2.5]\n', "delay.actuation", "whole number of control periods"),
    ('[delay]\nmeasurement = -1\n', "delay.measurement", "must not be negative"),
    ('[parameters.Mc]\nrelative = 1.2\n', "parameters.Mc", "non-positive masses"),
    ('[parameters."*"]\nrelative = 0.4\ndistribution = "normal"\n', 'parameters."*"', "3 sigma"),
    ('[parameters.h]\nrelative = 0.1\ndistribution = "lognormal"\n', "parameters.h.distribution",
     "unknown distribution"),
    ('[parameters.h]\nrelative = 0.1\nabsolute = 0.01\n', "parameters.h", "exactly one of"),
    ('[scenarios]\ncases = ["3"]\n', "scenarios.cases", "unknown case '3'"),
    ('[noise]\nyaw = 0.1\n', "noise.yaw", "unknown channel"),
    ('[noise]\npitch = -0.1\n', "noise.pitch", "must not be negative"),
    ('speed = 3\n', "speed", "unknown key"),
    ('[torque_limit]\nrange = [0.0, 1.0]\n', "torque_limit", "non-positive"),
    ('[parameters."*"]\nabsolute = 0.01\n', 'parameters."*"', "given per parameter"),
]


@pytest.mark.parametrize("text, key, problem", BAD, ids=[b[1] + ":" + b[2] for b in BAD])
def test_bad_campaign_files_exit_2_with_one_clear_line(tmp_path, run_cli, text, key, problem):
    campaign = write(tmp_path, text)
    with pytest.raises(SpecError) as info:
        rb.load_campaign(campaign, load_robot(ROBOT))
    assert info.value.key == key and problem in info.value.problem
    status, out, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
                               "--out", tmp_path / "out")
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and str(campaign) in lines[0] and key in lines[0] and problem in lines[0]
    assert not (tmp_path / "out").exists()


def test_every_parameter_star_draws_inertias_and_motor_constants_never_g(tmp_path):
    """Issue 27, item 7: on a voltage-driven robot "*" draws every parameter with a relative
    spread (before, only those in kg or m), each kind at its default unless the table gives
    relative; g, the gear ratio and a zero friction are not drawn, each with its reason; the
    paper robot's "*" draws what it always drew."""
    robot = load_robot(EXAMPLES / "nxtway_common.toml")
    nominal = {p.name: p.value for p in robot.parameters}
    campaign = rb.load_campaign(write(tmp_path, '[parameters."*"]\ndistribution = "normal"\n'), robot)
    spreads = {v.name: v.width / v.nominal for v in campaign.parameters}
    assert spreads == pytest.approx({"m": 0.05, "R": 0.05, "M": 0.05, "H": 0.05, "Jm": 0.2,
                                     "Rm": 0.1, "Kb": 0.1, "Kt": 0.1, "fm": 0.3})
    assert [name for name, _ in campaign.excluded] == ["n", "fw", "g"]
    assert "gravity" in dict(campaign.excluded)["g"]
    draws = [campaign.draw(1, i) for i in range(20)]
    for name in ("Jm", "Kt", "Kb", "Rm"):
        assert len({d[name] for d in draws}) == 20 and all(d[name] != nominal[name] for d in draws)
    assert all("g" not in d and "n" not in d for d in draws)
    same = rb.load_campaign(write(tmp_path, '[parameters."*"]\nrelative = 0.2\n'), robot)
    assert [v.width / v.nominal for v in same.parameters] == pytest.approx([0.2] * 9)
    paper = rb.load_campaign(EXAMPLES / "robustness.toml", load_robot(ROBOT))
    assert [v.name for v in paper.parameters] == ["M", "R", "Mc", "Rc", "l", "h"]
    assert paper.excluded == (("g", dict(campaign.excluded)["g"]),)


def test_cli_usage_errors(tmp_path, run_cli):
    status, out, err = run_cli("robustness", ROBOT, "--controller", GAINS)
    assert status == 2 and "--campaign" in err
    status, out, err = run_cli("robustness", "--resume", tmp_path / "nothing")
    assert status == 2 and "no campaign to resume" in err
    status, out, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--campaign",
                               EXAMPLES / "robustness.toml", "--scheduler", "tcp://x:1")
    assert status == 2 and "--backend dask" in err


def test_example_campaign_is_what_the_issue_asks():
    camp = rb.load_campaign(EXAMPLES / "robustness.toml", load_robot(ROBOT))
    robot = load_robot(ROBOT)
    for p in robot.parameters:
        var = next((v for v in camp.parameters if v.name == p.name), None)
        if p.unit in ("kg", "m"):
            assert var is not None and var.distribution == "uniform"
            assert var.low == pytest.approx(0.8 * p.value) and var.high == pytest.approx(1.2 * p.value)
        else:
            assert var is None
    delay = {v.name: v for v in camp.delays}
    assert (delay["measurement_delay"].low, delay["measurement_delay"].high) == (0, 3)
    assert camp.cases == ("1", "2")


# --- robust tuning hook ------------------------------------------------------------------

ZERO_DEFAULT = ZERO.replace("duration = 2.0\n", "")   # the tuner's scenarios: 10 s


def test_robust_objective_of_a_zero_spread_campaign_is_the_nominal_one(tmp_path, paper_model):
    from twsbgen.tune import CaseEvaluator
    controller = load_controller(GAINS)
    campaign = write(tmp_path, ZERO_DEFAULT)
    evaluate = rb.robust_evaluator(paper_model, controller, campaign, samples=3, seed=1,
                                   cases=("1", "2"), objective="squared")
    assert evaluate.runs_per_set == 6
    loop = ClosedLoop(paper_model, controller, compile=True)
    cp = np.array([loop.control_parameters(), loop.control_parameters(kp2=0.0, kd2=0.0),
                   loop.control_parameters(kp1=0.3, kd1=1.2)])
    got = evaluate(cp)
    nominal = CaseEvaluator(loop, ("1", "2"), "squared")(cp)
    assert got.shape == (3,)
    assert got[1] > got[0] and got[1] > got[2]     # no pitch loop: it falls and is penalised
    np.testing.assert_allclose(got, nominal, rtol=1e-14, atol=0)
    absolute = rb.robust_evaluator(paper_model, controller, campaign, samples=2, seed=1,
                                   cases=("1",), objective="absolute")(cp)
    np.testing.assert_allclose(absolute, CaseEvaluator(loop, ("1",), "absolute")(cp), rtol=1e-14)


@pytest.mark.slow
def test_robust_objective_averages_the_drawn_robots(tmp_path, paper_model):
    """Against a plain loop over (candidate, robot, case) with ClosedLoop.batch, one run at a time."""
    from twsbgen.tune import penalised_objective
    controller = load_controller(GAINS)
    campaign = write(tmp_path, VARIED)
    samples, seed = 4, 11
    evaluate = rb.robust_evaluator(paper_model, controller, campaign, samples=samples, seed=seed)
    camp = rb.load_campaign(campaign, paper_model.spec)
    base = ClosedLoop(paper_model, controller)
    cp = np.array([base.control_parameters(), base.control_parameters(kp1=0.25, kd2=2.0),
                   base.control_parameters(kp2=0.2)])
    got = evaluate(cp)
    draws = rb.DrawSet(camp, base.numeric.p0, seed, range(samples))
    assert len(draws.groups()) > 1
    tl = base.control_names.index("torque_limit")
    expected = np.zeros(len(cp))
    for b in range(len(cp)):
        for j in range(samples):
            dm, da = draws.delays[j]
            loop = ClosedLoop(paper_model, controller, compile=True, measurement_delay=dm,
                              actuation_delay=da)
            row = cp[b].copy()
            row[tl] *= draws.torque_scale[j]
            J, fell, fraction = [], [], []
            for case in camp.cases:
                scenario = camp.make_scenario(case)
                noise = draws.noise([j], case, 150, scenario)
                res = loop.batch(scenario, row, draws.p_rows[j], threads=1, noise_sets=noise,
                                 xi_scales=draws.xi_scale[[j]])
                J.append(res["objective"])
                fell.append(res["fallen"] > 0.5)
                fraction.append(np.nan_to_num(res["fall_time"], nan=1.5) / 1.5)
            expected[b] += penalised_objective(np.array(J), np.array(fell), np.array(fraction), 300)[0]
    expected /= samples
    np.testing.assert_allclose(got, expected, rtol=1e-13)
    assert np.array_equal(evaluate(cp), got)        # the robots are fixed, not redrawn
    assert np.array_equal(evaluate(cp[::-1]), got[::-1])


def test_the_robust_objectives_lean_figures_and_started_batches_keep_the_bits(tmp_path, paper_model):
    """tune --robust reads each batch's objective, fall and fall time alone (Batcher.metrics'
    objective_only: no verdicts, no limit-cycle test) and starts every delay group and case
    before it reads any (evaluate.start, while the GA ranks the margins): the full metrics'
    bits, and the objective of the batches run one by one."""
    from twsbgen.robustness.draws import Batcher
    from twsbgen.simulate import Scenario
    controller = load_controller(GAINS)
    loop = ClosedLoop(paper_model, controller, compile=True)
    rng = np.random.default_rng(4)
    cps = np.tile(loop.control_parameters(), (11, 1))
    cps[:, :4] *= rng.uniform(0.05, 2.0, (11, 4))
    cps[:3] = [loop.control_parameters(kp2=0.0, kd2=0.0 + i) for i in range(3)]    # they fall
    batcher = Batcher(loop, Scenario(case="2", duration=2.0, pulse="gravity_23deg"), threads=2)
    parts = batcher.simulate(cps, np.tile(loop.numeric.p0, (11, 1)))
    full, lean = batcher.metrics(parts), batcher.metrics(parts, objective_only=True)
    assert sorted(lean) == ["fall_time", "fallen", "objective"]
    for key, values in lean.items():
        assert np.array_equal(values, full[key], equal_nan=True), key
    assert full["fallen"].any() and not full["fallen"].all()
    evaluate = rb.robust_evaluator(paper_model, controller, write(tmp_path, VARIED), samples=4,
                                   seed=11)
    cp = cps[:5]
    J, bad = evaluate.start(cp)()
    assert bad is False and J.tobytes() == evaluate(cp).tobytes()


def test_robust_evaluator_rejects_wrong_width(tmp_path, paper_model):
    evaluate = rb.robust_evaluator(paper_model, load_controller(GAINS), write(tmp_path, ZERO),
                                   samples=1, seed=0)
    with pytest.raises(Exception, match="columns"):
        evaluate(np.zeros((2, 3)))
    assert math.isfinite(evaluate(ClosedLoop(paper_model, load_controller(GAINS)).control_parameters())[0])


@pytest.mark.slow
def test_tune_robust_runs_end_to_end(tmp_path, run_cli):
    campaign = write(tmp_path, VARIED.replace("duration = 1.5", "duration = 1.0"))
    out = tmp_path / "tuned"
    status, stdout, err = run_cli("tune", ROBOT, "--controller", GAINS, "--generations", 1,
                                  "--population", 3, "--robust", campaign, "--robust-samples", 3,
                                  "--seed", 2, "--bound", "kp1=0:1", "--bound", "kd1=0:2",
                                  "--bound", "kp2=0:5", "--bound", "kd2=0:5", "--out", out)
    assert status == 0, err
    import json
    summary = json.loads((out / "summary.json").read_text())
    assert summary["evaluations"] == (3 + 3) * 3 * 2
    assert summary["best_objective"] <= summary["initial_objective"]


@pytest.mark.slow
def test_tune_robust_scores_the_campaigns_scenario_files(tmp_path, run_cli):
    """Without --case, --robust scores the campaign's runs (here one scenario file, no case);
    with --case, those cases."""
    import json
    (tmp_path / "push.toml").write_text("duration = 1.0\n[disturbance]\namplitude = 0.05\ncentre = 0.5\n")
    campaign = tmp_path / "files.toml"
    campaign.write_text('samples = 2\nseed = 1\n[parameters."*"]\nrelative = 0.1\n'
                        '[scenarios]\nfiles = ["push.toml"]\n')
    runs = {}
    for extra in ([], ["--case", "1"]):
        out = tmp_path / f"tuned{len(extra)}"
        status, _, err = run_cli("tune", ROBOT, "--controller", GAINS, "--generations", 1,
                                 "--population", 2, "--robust", campaign, "--robust-samples", 2,
                                 "--out", out, *extra)
        assert status == 0, err
        runs[len(extra)] = json.loads((out / "summary.json").read_text())
    assert runs[0]["evaluations"] == (2 + 2) * 2 * 1           # sets x robots x the one file
    assert runs[2]["evaluations"] == (2 + 2) * 2 * 1           # sets x robots x case 1
    assert runs[0]["best_objective"] != runs[2]["best_objective"] or \
        runs[0]["initial_objective"] != runs[2]["initial_objective"]
    status, _, err = run_cli("tune", ROBOT, "--controller", GAINS, "--robust", campaign,
                             "--scenario", tmp_path / "push.toml", "--out", tmp_path / "no")
    assert status == 2 and "[scenarios] files" in err
