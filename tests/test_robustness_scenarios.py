"""Issue 15, item 3 in robustness campaigns: scenario files (--scenario or the campaign's
[scenarios] files) carried by the manifest, so --resume reproduces the original runs after a
file is edited or moved and a chunk of another scenario's campaign is recomputed; per-run draws
apply to them; bad input is one line and exit 2."""

import json

import numpy as np
import pytest

from conftest import EXAMPLES, assert_user_error, interrupt_at, write_campaign as write

from twsbgen import robustness as rb
from twsbgen.errors import TwsbError
from twsbgen.scenarios import load_scenario
from twsbgen.simulate import ClosedLoop
from twsbgen.spec import load_controller

ROBOT, GAINS = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"
PUSH = """duration = 1.5
[reference]
distance = 0.2
[disturbance]
amplitude = 0.2
centre = 0.6
width = 0.3
"""


@pytest.mark.slow
def test_per_run_draws_apply_to_a_scenario_file_and_it_runs_after_the_listed_cases(tmp_path, paper_model):
    push = write(tmp_path, PUSH, "push.toml")
    campaign = write(tmp_path, """samples = 3
[disturbance]
range = [0.0, 2.0]
[torque_limit]
range = [0.5, 1.0]
[parameters.Mc]
relative = 0.1
[noise]
pitch = 0.003
[scenarios]
cases = ["1"]
files = ["push.toml"]
duration = 1.0
""")
    plan = rb.make_plan(ROBOT, [GAINS], campaign)
    assert [s[0] for s in plan.scenarios] == ["push"] and plan.scenarios[0][3] == push.read_text()
    table = rb.run_campaign(plan, tmp_path / "out", progress=False)
    assert list(table["case"]) == ["1", "push"] * 3
    # draw i on the file's scenario is ClosedLoop.batch with that draw's values and noise
    camp = plan.load()[1]
    scenario = load_scenario(push, paper_model.spec)
    loop = ClosedLoop(paper_model, load_controller(GAINS), compile=True)
    draws = rb.DrawSet(camp, loop.numeric.p0, plan.seed, range(3))
    cp = np.tile(loop.control_parameters(), (3, 1))
    cp[:, loop.control_names.index("torque_limit")] *= draws.torque_scale
    noise = draws.noise(np.arange(3), "push", 150, scenario)
    expected = loop.batch(scenario, cp, draws.p_rows, noise_sets=noise, xi_scales=draws.xi_scale)
    rows = table["case"] == "push"
    for key in ("objective", "max_abs_pitch", "control_effort"):
        assert np.array_equal(table[key][rows], expected[key]), key
    assert len(set(table["disturbance_scale"][rows])) == 3
    # the draws change the file's run: the disturbance scale, the mass, the noise all differ
    assert len(set(table["max_abs_pitch"][rows])) == 3
    # the campaign's [scenarios] settings apply to its cases; the file keeps its own
    assert camp.scenario_of("1").duration == 1.0 and camp.scenario_of("push").duration == 1.5
    summary = (tmp_path / "out" / "summary.md").read_text()
    assert "2 scenario(s) (1, push)" in summary and "push.toml" in summary


@pytest.mark.slow
def test_resume_after_the_scenario_file_changed_and_moved_reproduces_the_original_run(
        tmp_path, run_cli, capsys):
    push = write(tmp_path, PUSH, "push.toml")
    campaign = write(tmp_path, 'samples = 4\nchunk_size = 2\n[parameters."*"]\nrelative = 0.1\n'
                               '[scenarios]\nfiles = ["push.toml"]\n')
    plan = rb.make_plan(ROBOT, [GAINS], campaign)
    rb.run_campaign(plan, tmp_path / "whole", progress=False)
    manifest = json.loads((tmp_path / "whole" / rb.MANIFEST).read_text())
    assert manifest["scenarios"][0]["name"] == "push" and manifest["scenarios"][0]["text"] == PUSH

    part = tmp_path / "part"
    with pytest.raises(rb.Interrupted, match="1 of 2 chunks are saved"):
        rb.run_campaign(plan, part, interrupt_at(2), progress=False)

    # the same campaign file with another push: another campaign, whose chunk 1 differs
    push.write_text(PUSH.replace("amplitude = 0.2", "amplitude = 0.3"))
    other = rb.make_plan(ROBOT, [GAINS], campaign)
    assert other.digest != plan.digest
    rb.run_campaign(other, tmp_path / "other", progress=False)
    stale = (tmp_path / "other" / "chunks" / "chunk-000001.npz").read_bytes()
    (part / "chunks" / "chunk-000001.npz").write_bytes(stale)
    assert ((tmp_path / "other" / "samples.csv").read_bytes()
            != (tmp_path / "whole" / "samples.csv").read_bytes())

    push.rename(tmp_path / "moved.toml")          # the file is edited and gone
    capsys.readouterr()
    status, out, err = run_cli("robustness", "--resume", part, "--no-progress")
    assert status == 0, err
    assert "chunk-000001.npz: it belongs to another campaign" in err
    for name in ("samples.csv", "summary.md"):
        assert (part / name).read_bytes() == (tmp_path / "whole" / name).read_bytes(), name

    status, _, err = run_cli("robustness", "--resume", part, "--scenario", tmp_path / "moved.toml")
    assert status == 2 and "drop --scenario" in err and len(err.strip().splitlines()) == 1


def test_a_damaged_scenario_text_in_the_manifest_is_refused(tmp_path):
    write(tmp_path, PUSH, "push.toml")
    campaign = write(tmp_path, 'samples = 1\n[scenarios]\nfiles = ["push.toml"]\n')
    plan = rb.make_plan(ROBOT, [GAINS], campaign)
    data = plan.manifest()
    data["scenarios"][0]["text"] += "# edited\n"
    with pytest.raises(TwsbError, match="damaged"):
        rb.Plan.from_manifest(data)


@pytest.mark.parametrize("setup, key, problem", [
    ("missing", None, "cannot read"),
    ("bad_key", "disturbance.shape", "unknown shape 'ramp'"),
    ("named_like_a_case", None, "may not be named like a case"),
    ("not_a_plain_name", None, "may hold only letters, digits"),
    ("both", None, "not both"),
    ("campaign_missing", None, "cannot read"),
    ("files_not_a_list", "scenarios.files", "expected a list"),
])
def test_bad_scenario_input_to_robustness_exits_2_with_one_line(tmp_path, run_cli, setup, key, problem):
    push = write(tmp_path, PUSH, "push.toml")
    campaign = write(tmp_path, "samples = 1\n")
    args = ["--scenario", push]
    path = push
    if setup == "missing":
        path = tmp_path / "nowhere.toml"
        args = ["--scenario", path]
    elif setup == "bad_key":
        write(tmp_path, PUSH + 'shape = "ramp"\n', "push.toml")
    elif setup == "named_like_a_case":
        path = write(tmp_path, PUSH, "2.toml")
        args = ["--scenario", path]
    elif setup == "not_a_plain_name":
        path = write(tmp_path, PUSH, "a,b.toml")
        args = ["--scenario", path]
    elif setup == "both":
        path = write(tmp_path, 'samples = 1\n[scenarios]\nfiles = ["push.toml"]\n')
        campaign = path
    elif setup == "campaign_missing":
        campaign = write(tmp_path, 'samples = 1\n[scenarios]\nfiles = ["gone.toml"]\n')
        path, args = tmp_path / "gone.toml", []
    elif setup == "files_not_a_list":
        campaign = path = write(tmp_path, 'samples = 1\n[scenarios]\nfiles = "push.toml"\n')
        args = []
    out = tmp_path / "out"
    status, _, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
                             *args, "--out", out, "--no-progress")
    assert_user_error(status, err, path, key, problem, out)


@pytest.mark.slow
def test_robust_objective_runs_the_campaign_scenario_files_like_the_nominal_tuner(tmp_path, paper_model):
    """Zero spread: robust_evaluator on a campaign naming push.toml is CaseEvaluator on push."""
    from twsbgen.tune import CaseEvaluator
    push = write(tmp_path, PUSH, "push.toml")
    campaign = write(tmp_path, 'samples = 2\n[scenarios]\nfiles = ["push.toml"]\n')
    controller = load_controller(GAINS)
    evaluate = rb.robust_evaluator(paper_model, controller, campaign, samples=2, seed=0)
    assert evaluate.cases == ("push",) and evaluate.runs_per_set == 2
    loop = ClosedLoop(paper_model, controller, compile=True)
    cp = np.array([loop.control_parameters(), loop.control_parameters(kp1=0.3, kd1=1.2)])
    nominal = CaseEvaluator(loop, objective="squared",
                            scenarios=(("push", load_scenario(push, paper_model.spec)),))(cp)
    np.testing.assert_allclose(evaluate(cp), nominal, rtol=1e-14, atol=0)
    assert nominal[0] != nominal[1]


@pytest.mark.slow
def test_a_scenario_file_that_says_case_2_gives_case_2s_rows(tmp_path):
    """The same push as a case and as a file: every metric of every draw is the same."""
    write(tmp_path, 'duration = 1.5\n[disturbance]\nshape = "gaussian"\ncentre = 0.8\n', "c2.toml")
    campaign = write(tmp_path, 'samples = 3\n[parameters."*"]\nrelative = 0.2\n[disturbance]\n'
                               'relative = 0.5\n[delay]\nmeasurement = [0, 1]\n[scenarios]\n'
                               'cases = ["2"]\nfiles = ["c2.toml"]\nduration = 1.5\n'
                               'pulse_centre = 0.8\n')
    table = rb.run_campaign(rb.make_plan(ROBOT, [GAINS], campaign), tmp_path / "out", progress=False)
    case, file = table["case"] == "2", table["case"] == "c2"
    assert case.sum() == file.sum() == 3
    for key in rb.METRIC_COLUMNS:
        assert np.array_equal(table[key][case], table[key][file], equal_nan=True), key
    assert len(set(table["max_abs_pitch"][case])) == 3
