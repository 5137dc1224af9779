"""The heading loop on the differential wheel mode (twsbgen.controllers.heading_design, docs/controller.md
"Heading"): placed from the model, the poles where it says, a time response that holds, and none
for a robot without the mode."""

from dataclasses import replace

import numpy as np
import pytest

from conftest import EXAMPLES
from twsbgen import analysis as an
from twsbgen.controllers import HEADING_BANDWIDTH, HEADING_SHARE, build_law, heading_design
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller, load_robot

GAINS = {"paper_sim": "anpd_gains", "experiment": "experiment_gains", "hobby_12v": "hobby_12v_gains",
         "reaction_torque": "anpd_gains", "experiment_mass": "experiment_gains",
         "paper_sim_push": "anpd_gains"}


def _differential_robots():
    """Every example robot with both wheel angles in q (parametrised from the examples)."""
    names = []
    for path in sorted(EXAMPLES.glob("*.toml")):
        try:
            spec = load_robot(path)
        except Exception:       # a controller, board or scenario file
            continue
        if spec.structure.has_differential:
            names.append(path.stem)
    return names


def test_every_differential_example_has_gains_here():
    assert set(_differential_robots()) <= set(GAINS), "give the new robot a gain file in GAINS"


def test_paper_sim_heading_gains_are_the_hand_worked_ones(paper_model):
    """m = e^T M e = 4 M R^2 (the wheels' inertia; the body's terms cancel in the difference),
    b = 2 (turn on both wheels), no stiffness or damping: kh = m w^2 / b, kdh = 2 m w / b."""
    M, R, w = 0.3, 0.05, HEADING_BANDWIDTH
    h = heading_design(paper_model, 0.001)
    m = 4 * M * R ** 2
    assert h.inertia == pytest.approx(m, rel=1e-12) and h.gain == pytest.approx(2.0, rel=1e-12)
    assert h.stiffness == 0 and h.damping == 0 and h.bandwidth == w
    assert h.kp == pytest.approx(m * w * w / 2, rel=1e-12)
    assert h.kd == pytest.approx(2 * m * w / 2, rel=1e-12)
    # a slow period lowers the bandwidth to 0.1 / period
    assert heading_design(paper_model, 0.05).bandwidth == pytest.approx(2.0)


@pytest.mark.parametrize("robot", _differential_robots())
@pytest.mark.parametrize("law", ["pd", "anpd"])
def test_the_closed_loop_heading_poles_are_the_designed_ones(model_of, robot, law):
    """Independently of the design's projection: the law's own Jacobian on the full
    linearisation, restricted to the differential subspace (analysis.differential_matrices).
    The slower pole sits at -bandwidth; critically damped unless the motors damp it more."""
    model = model_of(robot)
    c = load_controller(EXAMPLES / f"{GAINS[robot]}.toml").replace(law=law)
    lin = an.linear_model(model, c.period)
    fb = an.linear_feedback(lin, an.LawJacobian(model, c))
    K_full = lin.structure.input_map @ fb.K_full if lin.structure.inputs != 2 else fb.K_full
    diff, residual = an.differential_matrices(lin, lin.A + lin.B @ K_full)
    assert residual < 1e-9
    poles = np.sort(np.linalg.eigvals(diff).real)[::-1]
    h = build_law(model, c).heading
    assert np.all(np.abs(np.linalg.eigvals(diff).imag) < 1e-6 * h.bandwidth)
    assert poles[0] == pytest.approx(-h.bandwidth, rel=1e-6)
    if -h.damping <= 2 * h.inertia * h.bandwidth:
        assert poles[1] == pytest.approx(-h.bandwidth, rel=1e-3)
    else:
        assert h.kd == 0 and poles[1] < -h.bandwidth
    # and the sampled loop keeps them inside the unit circle
    diff_d, _ = an.differential_matrices(lin, lin.Ad + lin.Bd @ K_full)
    assert np.max(np.abs(np.linalg.eigvals(diff_d))) < 1


def test_a_planar_robot_has_no_heading_loop(model_of):
    model = model_of("nxtway_gs")
    law = build_law(model, load_controller(EXAMPLES / "nxtway_gs_gains.toml"))
    assert law.heading is None
    assert not any(s.name in ("turn", "delta") for s, _ in law.steps)


def test_the_turn_is_clamped_to_its_share_of_the_torque_limit(paper_model):
    c = load_controller(EXAMPLES / "anpd_gains.toml")
    law = build_law(paper_model, c)
    for sign in (1, -1):
        out = law.evaluate([-sign * 50.0, sign * 50.0, 0, 0, 0, 0], [0, 0, 0])
        assert out["turn"] == pytest.approx(-sign * HEADING_SHARE * c.torque_limit)
        assert out["torque_right"] - out["torque_left"] == pytest.approx(2 * out["turn"])


def test_a_heading_offset_dies_out_in_simulation(paper_model):
    """From delta = 0.1 rad at rest the turn term opposes it and decays as the double pole at
    -3 rad/s says: (1 + w t) exp(-w t) is 1.7 % at t = 2 s; the balancing loop never sees it."""
    c = load_controller(EXAMPLES / "anpd_gains.toml")
    loop = ClosedLoop(paper_model, c)
    sc = Scenario(duration=3.0, reference="none")
    t, ref, xi, noise = loop.inputs(sc)
    carry = loop.initial_carry(sc)
    left, right, _ = loop.slots
    carry[left], carry[right] = -0.1, 0.1
    y = np.asarray(loop.run_function(len(t))(carry, ref, xi, noise, loop.control_parameters(), loop.p0))
    difference = y[4] - y[3]            # torque_right - torque_left = 2 turn
    h = build_law(paper_model, c).heading
    assert difference[0] == pytest.approx(-2 * h.kp * 0.1, rel=1e-6)
    at = lambda s: np.abs(difference[np.searchsorted(t, s)])
    assert at(2.0) < 0.03 * abs(difference[0]) and at(2.9) < at(2.0)
    plain = loop.simulate(replace(sc))
    np.testing.assert_allclose(y[1], plain.pitch, atol=1e-12)    # the pitch: untouched


@pytest.mark.parametrize("text, problem", [("-2*l", "positive length"), ("0*l", "positive length"),
                                           ("2*phi1", "roles.track_width"), ("l +", "roles.track_width"),
                                           ("2*l", None)])
def test_track_width_is_an_expression_of_the_parameters(tmp_path, text, problem):
    source = (EXAMPLES / "paper_sim.toml").read_text().replace('track_width = "2*l"',
                                                                f'track_width = "{text}"')
    path = tmp_path / "robot.toml"
    path.write_text(source)
    if problem is None:
        assert load_robot(path).track_width == pytest.approx(0.18)
        return
    from twsbgen.errors import SpecError
    with pytest.raises(SpecError, match="roles.track_width") as err:
        load_robot(path)
    assert problem in str(err.value) and "\n" not in str(err.value)
