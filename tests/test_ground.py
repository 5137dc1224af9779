"""Issue 30, item 1: a fallen body stops on the ground, and a fallen run's metrics cover its
upright part (twsbgen.simulate.ground, simulate.metrics, RobotSpec.ground_pitch)."""

import math

import numpy as np
import pytest

from conftest import EXAMPLES
from twsbgen.analysis.run import simulate_states
from twsbgen.errors import SpecError
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller, load_robot

# anpd_gains.toml falls in the printed case 2 (issue 30: "fell at 3.23 s; angle RMSE 69.64 rad")
FALLING = Scenario(case="2", duration=6.0)


@pytest.fixture(scope="module")
def falling_loop(paper_model):
    return ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"))


def test_a_fallen_body_lies_on_the_ground(falling_loop):
    """The pitch stops at the ground (pi/2 for the paper robot, which gives no body length) and
    stays there, the wheels stop and the motors are off, instead of turning to ~150 rad."""
    r = falling_loop.simulate(FALLING)
    m = r.metrics
    assert m["fallen"] and m["fall_time"] == pytest.approx(3.23)
    assert np.max(np.abs(r.pitch)) == pytest.approx(math.pi / 2)
    down = int(np.argmax(np.abs(r.pitch) >= math.pi / 2))
    assert r.t[down] > m["fall_time"] and down < len(r.t) - 10      # it lands, then lies still
    assert np.all(np.abs(r.pitch[down:]) == math.pi / 2)
    assert np.all(r.x[down:] == r.x[down])
    assert np.all(r.torque_left[down:] == 0) and np.all(r.torque_right[down:] == 0)
    assert np.all(r.fallen[down:])


def test_a_fallen_runs_metrics_cover_its_upright_part(falling_loop):
    """Table 2's errors, max |pitch| and the effort of a fallen run are those of the samples
    before its fall time; the batch path (tune, robustness) gives the same figures."""
    r = falling_loop.simulate(FALLING)
    m = r.metrics
    up = r.t < m["fall_time"]
    assert m["angle"]["rmse"] == pytest.approx(np.sqrt(np.mean(r.pitch[up] ** 2)), rel=1e-12)
    assert m["angle"]["rmse"] < 0.5                                # not 69.6 rad
    assert m["position"]["mae"] == pytest.approx(np.mean(np.abs(r.x_ref[up] - r.x[up])), rel=1e-12)
    assert m["max_abs_pitch"] == pytest.approx(np.max(np.abs(r.pitch[up])))
    assert m["max_abs_pitch"] <= falling_loop.controller.fall_limit
    effort = np.sum(r.torque_left[up] ** 2 + r.torque_right[up] ** 2) * r.period
    assert m["control_effort"] == pytest.approx(effort, rel=1e-12)
    batch = falling_loop.batch(FALLING, kernel=False)
    for key in ("angle.rmse", "position.mse", "max_abs_pitch", "control_effort", "fall_time"):
        name, _, sub = key.partition(".")
        assert batch[key][0] == pytest.approx(m[name][sub] if sub else m[name], rel=1e-9), key


def test_analyze_runs_stop_at_the_ground(falling_loop):
    """analyze's runs (simulate_states: the Result and the plant states) never pass the ground."""
    result, X, _, _ = simulate_states(falling_loop, FALLING)
    ground = falling_loop.ground
    assert np.max(np.abs(result.pitch)) <= ground
    pitch = X[:, falling_loop.slots[2]]
    assert np.max(np.abs(pitch)) <= ground and np.abs(pitch[-1]) == ground
    assert np.all(X[-1, X.shape[1] // 2:] == 0)                    # lying still


def test_reaching_the_ground_is_a_fall_whatever_the_fall_limit(paper_model):
    """A fall limit beyond the ground (motors never cut) still ends the run as a fall there."""
    c = load_controller(EXAMPLES / "anpd_gains.toml")
    loop = ClosedLoop(paper_model, c.replace(fall_limit=3.0))
    r = loop.simulate(FALLING)
    assert r.metrics["fallen"] and r.metrics["verdict"] == "fell"
    assert np.max(np.abs(r.pitch)) == pytest.approx(math.pi / 2)
    assert r.metrics["fall_time"] == pytest.approx(r.t[np.argmax(np.abs(r.pitch) >= math.pi / 2)])


def _with_body(tmp_path, length):
    text = (EXAMPLES / "paper_sim.toml").read_text()
    text = text.replace('[coordinates]', f'[coordinates]\n', 1).replace(
        'g  = { value = 9.81', f'Lb = {{ value = {length}, unit = "m" }}\ng  = {{ value = 9.81', 1)
    text = text.replace('wheel_radius = "R"', 'wheel_radius = "R"\nbody_length = "Lb"')
    path = tmp_path / "body.toml"
    path.write_text(text)
    return path


def test_the_ground_pitch_comes_from_the_body_length(tmp_path):
    """With the role body_length L the body's end touches the floor at pi/2 + asin(R / L);
    without it at pi/2; a body no longer than the wheel radius is refused, naming the key."""
    assert load_robot(EXAMPLES / "paper_sim.toml").ground_pitch == math.pi / 2
    spec = load_robot(_with_body(tmp_path, 0.24))
    assert spec.body_length == 0.24
    assert spec.ground_pitch == pytest.approx(math.pi / 2 + math.asin(0.05 / 0.24))
    with pytest.raises(SpecError, match=r"roles.body_length: the body \(0.04 m\) must be longer"):
        load_robot(_with_body(tmp_path, 0.04))
