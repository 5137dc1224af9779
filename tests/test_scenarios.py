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
    (SCENARIO + "[noise]\npitch = 0.01\n", "noise", "not both"),
    (SCENARIO.replace("[initial]", "[initial]\nyaw = 1"), "initial.yaw", "unknown key"),
])
def test_a_bad_scenario_file_is_one_line_naming_file_and_key(tmp_path, run_cli, text, key, problem):
    path = _write(tmp_path / "bad.toml", text)
    out = tmp_path / "out"
    status, _, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller",
                             EXAMPLES / "anpd_gains.toml", "--scenario", path, "--out", out)
    assert_user_error(status, err, path, key, problem, out)
