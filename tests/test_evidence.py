"""Issue 12: stability as evidence: a sampled quadratic certificate, the measured region of
attraction, and the optimal-control bound (`twsbgen analyze --roa`, `twsbgen bound`)."""

import math

import numpy as np
import pytest

from conftest import EXAMPLES
from twsbgen import analysis as an
from twsbgen.analysis import certificate as ce
from twsbgen.analysis import roa
from twsbgen.simulate import ClosedLoop, Scenario, objectives
from twsbgen.spec import load_controller

GAINS = EXAMPLES / "anpd_gains.toml"


@pytest.fixture(scope="module")
def setup(paper_model):
    c = load_controller(GAINS)
    lin = an.linear_model(paper_model, c.period)
    design = an.lqr_design(lin)
    loop = an.state_feedback_loop(paper_model, c, design.K)
    loop.compile = True
    return c, lin, design, loop


@pytest.fixture(scope="module")
def lqr_certificate(paper_model, setup):
    c, lin, design, loop = setup
    Acd = ce.linear_loop_matrix("lqr", lin, paper_model, c, design)
    return ce.certify(loop, lin, Acd, "lqr", seed=3, samples=20000, search_samples=4000,
                      iterations=8)


@pytest.mark.slow
def test_certificate_holds_on_a_fresh_sample(setup, lqr_certificate):
    c, lin, design, loop = setup
    cert = lqr_certificate
    assert cert.certified and cert.worst < 0
    # P solves the discrete Lyapunov equation of the sampled linear loop
    Acd = design.Ad - design.Bd @ design.K
    assert np.allclose(Acd.T @ cert.P @ Acd - cert.P, -np.eye(4), atol=1e-8)
    assert cert.tilt_from_rest > 0.005
    # another seed, more samples: V still decreases everywhere sampled
    assert ce.decrease_check(loop, lin.T, cert.P, cert.c, 30000, seed=12345) < 0
    # and the search did find a level where the decrease fails: c is not just "small"
    assert any(worst >= 0 for _, worst in cert.levels_tried)


def test_certificate_refuses_npd_and_unstable_loops(paper_model, setup):
    c, lin, design, _ = setup
    with pytest.raises(an.TwsbError, match="no linearisation"):
        ce.linear_loop_matrix("npd", lin, paper_model, c, design)
    with pytest.raises(an.TwsbError, match="unstable"):
        ce.lyapunov_matrix(np.diag([1.01, 0.5, 0.5, 0.5]))


def test_lqr_region_of_attraction_contains_its_certified_ellipse(setup, lqr_certificate):
    c, lin, design, loop = setup
    cert = lqr_certificate
    P2 = cert.slice_matrix()
    # the ellipse's boundary (x = v = 0 slice) and a grid over its bounding box
    angle = np.linspace(0, 2 * np.pi, 24, endpoint=False)
    L = np.linalg.cholesky(P2)
    edge = np.linalg.solve(L.T, np.vstack([np.cos(angle), np.sin(angle)])) * math.sqrt(cert.c)
    box = np.sqrt(cert.c * np.diag(np.linalg.inv(P2)))
    G = np.meshgrid(np.linspace(-box[0], box[0], 9), np.linspace(-box[1], box[1], 9))
    inside = roa.ellipse_inside(P2, cert.c, G[0].ravel(), G[1].ravel())
    pitch = np.concatenate([edge[0], G[0].ravel()[inside]])
    rate = np.concatenate([edge[1], G[1].ravel()[inside]])
    codes = roa.roa_outcomes(loop, pitch, rate, duration=10.0)
    assert np.all(codes == roa.OUTCOMES.index("recovered")), codes
    # a coarse map over a wider range finds falls too, so "recovered" is not the only answer
    pa, ra, grid = roa.roa_grid(loop, 0.8, 5.0, (7, 7), duration=10.0)
    counts = roa.outcome_counts(grid)
    assert counts["fell"] > 0 and counts["recovered"] > 0


def test_classify_tells_the_four_outcomes_apart():
    from twsbgen.simulate import classify as verdicts
    T, period = 20.0, 0.01
    t = np.arange(int(T / period)) * period
    decaying = 0.3 * np.exp(-t) * np.cos(5 * t)
    sustained = 0.05 * np.sin(2 * np.pi * 2.3 * t)
    leaning = 0.05 * np.exp(-t / 30)                     # creeping back, still out of the band
    falling = np.minimum(0.1 * np.exp(t), 1.5)
    pitch = np.vstack([decaying, sustained, leaning, falling, decaying])
    position = np.zeros_like(pitch)
    position[4] = 0.05                                   # upright, but 5 cm from where it started
    codes = roa.classify(t, position, pitch, 0.8)
    names = [roa.OUTCOMES[k] for k in codes]
    assert names == ["recovered", "limit_cycle", "not_settled", "fell", "not_settled"]
    # the map's classes are simulate's verdicts, grouped
    v = verdicts(t, position, np.zeros_like(position), pitch, 0.8)["verdict"]
    assert [roa.OUTCOME_OF[k] for k in v] == names


@pytest.mark.slow
def test_map_and_simulate_agree_on_the_same_runs(paper_model):
    """A run's class in the region-of-attraction map is the verdict simulate gives that run."""
    tilts = np.array([0.005, 0.05, 0.2, 0.4, 0.6, 0.75, -0.3])
    seen = []
    for gains in ("paper_ga_gains.toml", "anpd_gains.toml"):   # limit cycles; recoveries, falls
        loop = ClosedLoop(paper_model, load_controller(EXAMPLES / gains), compile=True)
        codes = roa.roa_outcomes(loop, tilts, np.zeros_like(tilts), duration=8.0)
        for tilt, code in zip(tilts, codes):
            scenario = Scenario(case="1", reference="none", duration=8.0, initial_tilt=tilt)
            verdict = loop.simulate(scenario).metrics["verdict"]
            seen.append(roa.OUTCOME_OF[verdict])
            assert roa.OUTCOMES[code] == seen[-1], (gains, tilt, verdict)
    assert len(set(seen)) >= 3, seen


@pytest.fixture(scope="module")
def bounds(paper_model):
    from twsbgen.bound import optimal_bound
    c = load_controller(GAINS)
    out = {}
    # short horizons keep the test quick; case 2's pulse is moved inside the horizon
    for case, scenario in (("1", Scenario(case="1", duration=1.5)),
                           ("2", Scenario(case="2", duration=1.5, pulse_centre=0.75,
                                          pulse_amplitude=23 * math.pi / 180))):
        laws = {}
        starts = []
        for law in ("pd", "npd", "anpd"):
            res, X, _, _ = an.simulate_states(ClosedLoop(paper_model, c.replace(law=law)), scenario)
            # over the whole horizon (bound.law_runs); a run that fell left the bound's
            # |pitch| <= fall_limit, and lying still on the ground it may cost less: not compared
            if not res.metrics["fallen"]:
                laws[law] = float(objectives(res.x_ref, res.x[None, :], res.pitch[None, :])[0])
            if law == "anpd":
                starts.append((law, X, np.vstack([res.torque_left, res.torque_right]).T))
        out[case] = (scenario, laws, optimal_bound(paper_model, c, scenario, starts))
    return c, out


@pytest.mark.slow
@pytest.mark.parametrize("case", ["1", "2"])
def test_bound_is_below_every_law_and_respects_the_limits(paper_model, bounds, case):
    from twsbgen.bound import period_map
    c, out = bounds
    scenario, laws, b = out[case]
    assert b.success, b.status
    assert case == "2" or set(laws) == {"pd", "npd", "anpd"}     # (all three fall in this case 2)
    for law, value in laws.items():
        assert b.objective <= value, (law, b.objective, value)
    assert np.max(np.abs(b.U)) <= c.torque_limit + 1e-6
    assert np.max(np.abs(b.X[paper_model.spec.slots[2]])) <= c.fall_limit + 1e-6
    # the trajectory is the plant's: replaying the torques open loop gives the same states
    loop = ClosedLoop(paper_model, c)
    _, _, xi, _ = loop.inputs(scenario)
    F = period_map(loop.numeric, loop.substeps, loop.dt)
    x = b.X[:, 0]
    for k in range(b.U.shape[1]):
        x = np.asarray(F(x, b.U[:, k], xi[:, k], loop.numeric.p0)).ravel()
    assert np.allclose(x, b.X[:, -1], atol=1e-5)


def test_compiled_period_derivatives_equal_casadis_ad(paper_model):
    """The hand-chained substep derivatives are the period function's own, at a random point."""
    import casadi as ca
    from twsbgen.bound import period_derivatives, period_map
    c = load_controller(GAINS)
    loop = ClosedLoop(paper_model, c)
    nm = loop.numeric
    C = np.zeros((2, 6))
    C[0, :2], C[1, 2] = 0.025, 1.0
    jac, hess = period_derivatives(nm, loop.substeps, loop.dt, (C, np.ones(2)))
    F = period_map(nm, loop.substeps, loop.dt)
    x, u, xi, p, lam = (ca.SX.sym(s, n) for s, n in (("x", 6), ("u", 2), ("xi", 10), ("p", 7), ("l", 6)))
    z = ca.vertcat(x, u)
    out = F(x, u, xi, p)
    stage = (ca.mtimes(ca.DM(C[0:1]), x) - 0.3) ** 2 + ca.mtimes(ca.DM(C[1:2]), x) ** 2
    sigma = 0.7
    exact = ca.Function("exact", [x, u, xi, p, lam], [out, ca.jacobian(out, z),
                        ca.hessian(ca.dot(lam, out) + sigma * stage, z)[0]])
    rng = np.random.default_rng(5)
    point = [rng.normal(0, 0.3, 6), rng.normal(0, 0.5, 2), rng.normal(0, 0.1, 10), nm.p0,
             rng.normal(0, 1, 6)]
    x_next, J, H = (np.asarray(ca.densify(v)) for v in exact(*point))
    x_c, J_c = (np.asarray(ca.densify(v)) for v in jac(*point[:4]))
    H_c = np.asarray(ca.densify(hess(*point, sigma)))
    assert np.allclose(x_c, x_next, rtol=1e-12, atol=1e-14)
    assert np.allclose(J_c, J, rtol=1e-10, atol=1e-12)
    assert np.allclose(H_c, np.triu(H), rtol=1e-10, atol=1e-12) and np.abs(H).max() > 0.1


@pytest.mark.slow
def test_compiled_bound_solves_the_same_problem(paper_model):
    """Compiled derivatives and CasADi's own AD (the virtual machine) reach the same optimum."""
    from twsbgen.bound import optimal_bound
    c = load_controller(GAINS)
    scenario = Scenario(case="2", duration=0.8, pulse_centre=0.4, pulse_amplitude=0.2)
    fast = optimal_bound(paper_model, c, scenario, derivatives="compiled")
    slow = optimal_bound(paper_model, c, scenario, derivatives="casadi")
    assert fast.success and slow.success, (fast.status, slow.status)
    assert fast.objective == pytest.approx(slow.objective, rel=1e-8)
    assert np.allclose(fast.U, slow.U, atol=1e-5)
    assert fast.derivatives == "compiled" and slow.derivatives == "casadi"
    with pytest.raises(an.TwsbError, match="unknown derivatives"):
        optimal_bound(paper_model, c, scenario, derivatives="numeric")


@pytest.mark.slow
def test_simulate_compare_optimal_adds_the_bound_row(run_cli, tmp_path):
    import json
    out = tmp_path / "out"
    status, text, err = run_cli("simulate", str(EXAMPLES / "paper_sim.toml"), "--controller",
                                str(GAINS), "--compare", "pd,anpd,optimal", "--duration", "1.0",
                                "--out", str(out))
    assert status == 0, err
    data = json.loads((out / "bound.json").read_text())
    b = data["bound"]
    assert b["success"] and b["derivatives"] == "compiled"
    md = (out / "comparison.md").read_text()
    assert "## Optimal-control bound" in md and f"| optimal (bound) | {b['objective']:.6g} |" in md
    for law in ("pd", "anpd"):
        row = data["laws"][law]
        metrics = json.loads((out / law / "metrics.json").read_text())
        assert row["objective"] >= b["objective"] and not row["fallen"] and not metrics["fallen"]
        assert row["distance"] == pytest.approx(row["objective"] - b["objective"])
        assert f"{row['distance']:.6g}" in md
    assert "optimal (bound):" in text


@pytest.mark.slow
def test_bound_writes_to_out_robot_bound_by_default(run_cli, tmp_path, monkeypatch):
    import json
    from pathlib import Path
    monkeypatch.chdir(tmp_path)
    status, text, err = run_cli("bound", str(EXAMPLES / "paper_sim.toml"), "--controller",
                                str(GAINS), "--duration", "0.3", "--laws", "anpd")
    assert status == 0, err
    folder = Path("out") / "paper_sim" / "bound"
    assert {"bound.json", "comparison.md"} <= {p.name for p in folder.iterdir()}
    data = json.loads((folder / "bound.json").read_text())
    assert data["bound"]["objective"] <= data["laws"]["anpd"]["objective"]
    assert str(folder / "comparison.md") in text


@pytest.mark.parametrize("args, problem", [
    (["analyze", "ROBOT", "--controller", "GAINS", "--roa", "--roa-points", "0,10"], "grid is empty"),
    (["analyze", "ROBOT", "--controller", "GAINS", "--roa", "--roa-points", "ten"], "--roa-points"),
    (["analyze", "ROBOT", "--controller", "GAINS", "--roa", "--roa-rate", "-1"], "--roa-rate"),
    (["analyze", "ROBOT", "--controller", "GAINS", "--roa", "--roa-pitch", "-0.5"], "--roa-pitch"),
    (["analyze", "ROBOT", "--controller", "GAINS", "--roa", "--roa-laws", "lead"], "unknown law 'lead'"),
    (["analyze", "ROBOT", "--roa"], "--roa needs --controller"),
    (["bound", "ROBOT", "--controller", "GAINS", "--laws", "lead"], "unknown law 'lead'"),
    (["bound", "ROBOT", "--controller", "GAINS", "--duration", "-1"], "--duration"),
    (["bound", "ROBOT", "--controller", "GAINS", "--case", "3"], "--case"),
    (["simulate", "ROBOT", "--controller", "GAINS", "--compare", "pd,optimal", "--case", "noise"],
     "noise-free"),
    (["simulate", "ROBOT", "--controller", "GAINS", "--compare", "optimal"], "at least one law"),
])
def test_bad_options_exit_2_with_one_line(run_cli, tmp_path, args, problem):
    args = [str(EXAMPLES / "paper_sim.toml") if a == "ROBOT" else str(GAINS) if a == "GAINS" else a
            for a in args] + ["--out", str(tmp_path / "out")]
    status, _, err = run_cli(*args)
    assert status == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and problem in lines[0], err
    assert "Traceback" not in err
    assert not (tmp_path / "out").exists()
