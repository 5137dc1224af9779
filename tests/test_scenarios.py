"""Issue 15, item 3: scenarios as data. The paper's cases are presets; a scenario file (reference
profile, disturbance channel/shape/amplitude/time/width, initial pitch, noise, horizon) drives
simulate and tune; a bad one is one line naming the file and the key."""

import json

import numpy as np
import pytest

from conftest import EXAMPLES, assert_user_error
from twsbgen.scenarios import PRESETS, load_scenario

SCENARIO = """description = "a short move and a wide push"
duration = 6.0
[reference]
kind = "profile"
distance = 0.2
v_max = 0.3
a_max = 0.2
j_max = 0.8
[disturbance]
channel = "xi3"
shape = "gaussian"
amplitude = 0.03
centre = 2.0
width = 0.4
[initial]
pitch = 0.02
"""


@pytest.fixture
def scenario_file(tmp_path):
    path = tmp_path / "push.toml"
    path.write_text(SCENARIO)
    return path


def test_presets_are_the_paper_cases():
    assert set(PRESETS) == {"1", "2", "noise"}
    assert PRESETS["2"].pulse == "printed" and PRESETS["2"].pulse_centre == 3.0
    assert PRESETS["1"].duration == 10.0 and PRESETS["1"].distance == 0.5


def test_a_scenario_file_sets_profile_pulse_and_initial_state(scenario_file, paper_model):
    from twsbgen.simulate import ClosedLoop
    from twsbgen.spec import load_controller
    s = load_scenario(scenario_file, paper_model.spec)
    assert (s.case, s.duration, s.distance, s.v_max, s.pulse_amplitude, s.pulse_centre,
            s.pulse_width, s.initial_tilt, s.disturbance_channel) == \
        ("2", 6.0, 0.2, 0.3, 0.03, 2.0, 0.4, 0.02, "xi3")
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"))
    res = loop.simulate(s)
    peak = np.argmax(res.disturbance)
    assert res.disturbance.max() == pytest.approx(0.03, rel=1e-3) and res.t[peak] == pytest.approx(2.0, abs=0.02)
    assert res.x_ref[-1] == pytest.approx(0.2) and res.pitch[0] == pytest.approx(0.02)
    step = load_scenario(_write(scenario_file, SCENARIO.replace('"gaussian"', '"step"')), paper_model.spec)
    res = loop.simulate(step)
    assert res.disturbance[res.t < 2.0].max() == 0 and np.all(res.disturbance[res.t >= 2.0] == 0.03)


def _write(path, text):
    path.write_text(text)
    return path


@pytest.mark.slow
def test_scenario_file_drives_simulate_and_tune(tmp_path, scenario_file, run_cli):
    robot, gains = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"
    status, out, err = run_cli("simulate", robot, "--controller", gains, "--scenario", scenario_file,
                               "--out", tmp_path / "sim")
    assert status == 0, err
    m = json.loads((tmp_path / "sim" / "metrics.json").read_text())
    assert m["scenario"] == "push.toml" and "0.03 N m peak at 2 s" in m["pulse"]
    rows = (tmp_path / "sim" / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 1 + 600                                  # 6 s at 0.01 s
    status, out, err = run_cli("tune", robot, "--controller", gains, "--scenario", scenario_file,
                               "--generations", "1", "--population", "4", "--out", tmp_path / "tune")
    assert status == 0, err
    summary = json.loads((tmp_path / "tune" / "summary.json").read_text())
    assert summary["settings"]["cases"] == ["push"] and set(summary["cases"]["best"]) == {"push"}


@pytest.mark.parametrize("text, key, problem", [
    (SCENARIO.replace('channel = "xi3"', 'channel = "xi9"'), "disturbance.channel", "not a disturbance"),
    (SCENARIO.replace('shape = "gaussian"', 'shape = "ramp"'), "disturbance.shape", "unknown shape"),
    (SCENARIO.replace("width = 0.4", "width = -1"), "disturbance.width", "must be positive"),
    (SCENARIO.replace("duration = 6.0", "duration = 0"), "duration", "must be a positive"),
    (SCENARIO.replace("v_max = 0.3", "v_max = \"fast\""), "reference.v_max", "expected a number"),
    (SCENARIO + "[noise]\npitch = -0.01\n", "noise.pitch", "must be >= 0"),
    (SCENARIO.replace("[initial]", "[initial]\nyaw = 1"), "initial.yaw", "unknown key"),
    # issue 28: values outside their physical range (they overflowed, divided by zero, or left
    # the reference at rest), each named by its key
    (SCENARIO.replace("duration = 6.0", "duration = 1e308"), "duration", "outside [0, 1e+09] s"),
    (SCENARIO.replace("width = 0.4", "width = 5e-324"), "disturbance.width", "outside [1e-06"),
    (SCENARIO.replace("distance = 0.2", "distance = 1e308"), "reference.distance", "outside"),
    (SCENARIO.replace("[initial]", "[initial]\npitch = 1e308").replace("pitch = 0.02\n", ""),
     "initial.pitch", "outside [-1.5708, 1.5708] rad"),
])
def test_a_bad_scenario_file_is_one_line_naming_file_and_key(tmp_path, run_cli, text, key, problem):
    path = _write(tmp_path / "bad.toml", text)
    out = tmp_path / "out"
    status, _, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller",
                             EXAMPLES / "anpd_gains.toml", "--scenario", path, "--out", out)
    assert_user_error(status, err, path, key, problem, out)


# --- one scenario file through simulate, tune and robustness (issue 15: "Shown by tests") ---

# A custom pulse (channel, amplitude, centre) and a custom profile, unlike case 2's in every way
# the file says: a 0.1 N m push at 1 s (case 2: 0.4014 N m at 3 s), a 0.2 m move (case 2: 0.5 m).
PUSH = """description = "a short move and an early, small push"
duration = 4.0
[reference]
kind = "profile"
distance = 0.2
v_max = 0.3
a_max = 0.2
j_max = 0.8
[disturbance]
channel = "xi3"
amplitude = 0.1
centre = 1.0
width = 0.4
"""
ROBOT, GAINS = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"


def _trajectory(folder):
    rows = (folder / "trajectory.csv").read_text().splitlines()
    names = rows[0].split(",")
    data = np.array([[float(v) for v in r.split(",")] for r in rows[1:]])
    return {n: data[:, i] for i, n in enumerate(names)}


@pytest.mark.slow
def test_a_scenario_file_with_a_custom_pulse_and_profile_drives_simulate_tune_and_robustness(
        tmp_path, run_cli):
    push = _write(tmp_path / "push.toml", PUSH)
    status, _, err = run_cli("simulate", ROBOT, "--controller", GAINS, "--scenario", push,
                             "--out", tmp_path / "sim")
    assert status == 0, err
    status, _, err = run_cli("simulate", ROBOT, "--controller", GAINS, "--case", "2",
                             "--duration", "4", "--out", tmp_path / "case2")
    assert status == 0, err
    mine, case2 = _trajectory(tmp_path / "sim"), _trajectory(tmp_path / "case2")
    for run, peak, at in ((mine, 0.1, 1.0), (case2, 0.4014, 3.0)):
        assert run["disturbance"].max() == pytest.approx(peak, rel=1e-3)
        assert run["t"][np.argmax(run["disturbance"])] == pytest.approx(at, abs=0.011)
    assert mine["x_ref"][-1] == pytest.approx(0.2)           # the file's move, done in 4 s
    assert case2["x_ref"][-1] > 0.4                          # case 2's 0.5 m move, still going
    sim = json.loads((tmp_path / "sim" / "metrics.json").read_text())

    status, out, err = run_cli("tune", ROBOT, "--controller", GAINS, "--scenario", push,
                               "--generations", "1", "--population", "4", "--out", tmp_path / "tune")
    assert status == 0, err
    summary = json.loads((tmp_path / "tune" / "summary.json").read_text())
    assert summary["settings"]["cases"] == ["push"] and list(summary["cases"]["best"]) == ["push"]
    # the starting gains' J on the file's scenario is the objective of simulate's run
    traj = mine
    assert summary["initial_objective"] == pytest.approx(
        np.sum((traj["x_ref"] - traj["x"]) ** 2) + np.sum(traj["pitch"] ** 2), rel=1e-6)

    campaign = _write(tmp_path / "campaign.toml", "samples = 1\n")
    status, out, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
                               "--scenario", push, "--out", tmp_path / "rob", "--no-progress")
    assert status == 0, err
    from twsbgen.robustness import read_samples_csv
    table = read_samples_csv(tmp_path / "rob" / "samples.csv")
    assert list(table["case"]) == ["push"]        # the file's stem, and no case 1 or 2 runs
    for key, value in (("max_abs_pitch", sim["max_abs_pitch"]), ("position.rmse", sim["position"]["rmse"]),
                       ("angle.rmse", sim["angle"]["rmse"]), ("control_effort", sim["control_effort"])):
        assert table[key][0] == pytest.approx(value, rel=1e-9), key
    report = (tmp_path / "rob" / "summary.md").read_text()
    assert "1 scenario(s) (push)" in report and "| anpd_gains | push | 1 |" in report


NOISY_PUSH = PUSH.replace("duration = 4.0", "duration = 2.0") + """[noise]
pitch = 0.004
wheel = 0.002
seed = 5
"""


@pytest.mark.slow
def test_a_scenario_with_noise_and_a_disturbance_is_seeded_in_simulate_tune_and_robustness(
        tmp_path, run_cli, paper_model):
    noisy = _write(tmp_path / "noisy.toml", NOISY_PUSH)
    s = load_scenario(noisy, paper_model.spec)
    assert (s.case, s.with_noise, s.noise_pitch, s.seed, s.pulse_amplitude) == ("2", True, 0.004, 5, 0.1)
    quiet = _write(tmp_path / "quiet.toml", PUSH.replace("duration = 4.0", "duration = 2.0"))
    reseeded = _write(tmp_path / "reseeded.toml", NOISY_PUSH.replace("seed = 5", "seed = 6"))
    runs = {}
    for name, path in (("a", noisy), ("b", noisy), ("quiet", quiet), ("reseeded", reseeded)):
        status, _, err = run_cli("simulate", ROBOT, "--controller", GAINS, "--scenario", path,
                                 "--out", tmp_path / name)
        assert status == 0, err
        runs[name] = (tmp_path / name / "trajectory.csv").read_bytes()
    assert runs["a"] == runs["b"]                                   # same seed, same bytes
    assert len({runs["a"], runs["quiet"], runs["reseeded"]}) == 3   # the noise acts, and is seeded
    a, q = _trajectory(tmp_path / "a"), _trajectory(tmp_path / "quiet")
    assert np.array_equal(a["disturbance"], q["disturbance"])      # the same push, noise on top
    assert a["disturbance"].max() == pytest.approx(0.1, rel=1e-3)
    said = json.loads((tmp_path / "a" / "metrics.json").read_text())   # the report says both
    assert said["noise"] == {"pitch_sigma_rad": 0.004, "wheel_sigma_rad": 0.002, "seed": 5}
    assert "measurement noise" in said["pulse"]
    assert "noise" not in json.loads((tmp_path / "quiet" / "metrics.json").read_text())

    for name in ("t1", "t2"):
        status, _, err = run_cli("tune", ROBOT, "--controller", GAINS, "--scenario", noisy,
                                 "--generations", "1", "--population", "4", "--out", tmp_path / name)
        assert status == 0, err
    assert (tmp_path / "t1" / "history.csv").read_bytes() == (tmp_path / "t2" / "history.csv").read_bytes()
    summary = json.loads((tmp_path / "t1" / "summary.json").read_text())
    assert summary["initial_objective"] == pytest.approx(
        np.sum((a["x_ref"] - a["x"]) ** 2) + np.sum(a["pitch"] ** 2), rel=1e-6)

    # a campaign without [noise] draws the scenario's own levels afresh for every draw
    campaign = _write(tmp_path / "campaign.toml", "samples = 2\n")
    for name in ("r1", "r2"):
        status, _, err = run_cli("robustness", ROBOT, "--controller", GAINS, "--campaign", campaign,
                                 "--scenario", noisy, "--out", tmp_path / name, "--no-progress")
        assert status == 0, err
    assert (tmp_path / "r1" / "samples.csv").read_bytes() == (tmp_path / "r2" / "samples.csv").read_bytes()
    from twsbgen.robustness import read_samples_csv
    table = read_samples_csv(tmp_path / "r1" / "samples.csv")
    assert list(table["case"]) == ["noisy", "noisy"]
    assert table["objective"][0] != table["objective"][1]          # each draw its own noise
