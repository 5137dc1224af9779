"""Issue 27, item 6: a robot whose rest state is not upright has that state (its trim: the pitch
it leans at, the inputs that hold it) solved, and every command regulates, linearises and scores
about it. Three robots whose trim is worked by hand here:

- paper_sim with its centre of mass 5 deg forward of the body's axis (pitch -5 deg, no input);
- experiment_mass, the 0.4 kg item off the axle's vertical (tan(pitch) = -m b / (Mc h + m a));
- nxtway_common on a 2 deg slope (one common voltage): the wheels need a holding voltage and the
  body leans into the slope.
"""

import math

import numpy as np
import pytest

from conftest import EXAMPLES
from twsbgen import controllers
from twsbgen.controllers import build_law
from twsbgen.model import derive
from twsbgen.spec import load_controller, load_robot

DELTA = math.radians(5.0)
BETA = math.radians(2.0)


def _variant(name, edits):
    text = (EXAMPLES / name).read_text()
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new)
    return text


# paper_sim: the body's centre of mass at angle DELTA ahead of its axis (in T and V alike)
COM_FORWARD = _variant("paper_sim.toml", [
    ("2*v0*h*alpha_dot*cos(alpha)", "2*v0*h*alpha_dot*cos(alpha + delta)"),
    ("Mc*g*(h*cos(alpha) + R)", "Mc*g*(h*cos(alpha + delta) + R)"),
    ("[coordinates]", f'delta = {{ value = {DELTA!r}, unit = "rad", description = "COM ahead" }}'
                      "\n\n[coordinates]")])
# nxtway_common on a slope rising at BETA in the driving direction: the axle moves along
# (cos BETA, sin BETA), the pitch is from the true vertical
SLOPE = _variant("nxtway_common.toml", [
    ("T_body   = \"M*((R*theta_dot + L*cos(psi)*psi_dot)**2 + (L*sin(psi)*psi_dot)**2)/2 + Jpsi*psi_dot**2/2\"",
     "T_body   = \"M*((R*theta_dot)**2 + (L*psi_dot)**2 + 2*R*L*theta_dot*psi_dot*cos(psi + beta))/2"
     " + Jpsi*psi_dot**2/2\""),
    ('V        = "2*m*g*R + M*g*(R + L*cos(psi))"',
     'V        = "(2*m + M)*g*R*theta*sin(beta) + M*g*L*cos(psi)"'),
    ("[coordinates]", f'beta = {{ value = {BETA!r}, unit = "rad", description = "slope" }}'
                      "\n\n[coordinates]")])


@pytest.fixture(scope="module")
def robots(tmp_path_factory):
    folder = tmp_path_factory.mktemp("trim")
    out = {}
    for name, text in (("com_forward", COM_FORWARD), ("slope", SLOPE)):
        (folder / f"{name}.toml").write_text(text)
        out[name] = derive(load_robot(folder / f"{name}.toml"))
    out["experiment_mass"] = derive(load_robot(EXAMPLES / "experiment_mass.toml"))
    return out


def _slope_by_hand():
    """sin(psi) = (2m + M) R sin(beta) / (M L); v = (2m + M) g R sin(beta) / (2 n Kt / Rm)."""
    m, R, M, L, g, Kt, Rm, n = 0.03, 0.04, 0.6, 0.072, 9.81, 0.317, 6.69, 1.0
    pitch = math.asin((2 * m + M) * R * math.sin(BETA) / (M * L))
    return pitch, (2 * m + M) * g * R * math.sin(BETA) / (2 * n * Kt / Rm)


def test_the_trim_is_the_rest_state_worked_by_hand(robots):
    t = robots["com_forward"].trim
    assert t.pitch == pytest.approx(-DELTA, abs=1e-12) and t.inputs == (0.0, 0.0)
    t = robots["experiment_mass"].trim
    assert t.pitch == pytest.approx(math.atan(-0.4 * 0.04 / (2.94 * 0.08 + 0.4 * 0.22)), abs=1e-12)
    assert t.inputs == (0.0, 0.0)
    pitch, volts = _slope_by_hand()
    t = robots["slope"].trim
    assert t.pitch == pytest.approx(pitch, abs=1e-12)
    assert t.inputs == (pytest.approx(volts, rel=1e-12),)
    for model in robots.values():
        assert all(c.holds for c in model.checks), model.checks
    upright = derive(load_robot(EXAMPLES / "paper_sim.toml")).trim
    assert upright.upright and upright.pitch == 0.0


@pytest.mark.parametrize("law", ["pd", "npd", "anpd", "pid"])
def test_every_law_holds_the_trim_with_zero_error(robots, law):
    """At the trim with zero error the law commands the holding input (the slope's voltage on
    each wheel: the common input is their mean), its pitch reference is the trim, and the pitch
    reference's clamp is about it."""
    model = robots["slope"]
    gains = EXAMPLES / ("pid_gains.toml" if law == "pid" else "nxtway_gs_gains.toml")
    program = build_law(model, load_controller(gains, law=law))
    pitch, volts = _slope_by_hand()
    assert program.trim_pitch == pytest.approx(pitch, abs=1e-15)
    assert program.hold == pytest.approx((volts, volts), rel=1e-12)
    # (evaluate's 30-digit arithmetic leaves e2 ~ 1e-19, which NPD's sqrt(|e2|) makes 1e-8 V)
    rest = program.evaluate([0.0] * 4 + [controllers.exact(program.trim_pitch), 0.0], [0.0] * 3)
    assert rest["torque_left"] == pytest.approx(volts, abs=1e-7)
    assert rest["torque_right"] == pytest.approx(volts, abs=1e-7)
    assert rest["pitch_ref"] == pytest.approx(pitch, abs=1e-15)
    far = program.evaluate([-1e3, -1e3, 0, 0, pitch, 0], [0.0] * 3)     # far behind: clamped
    limit = load_controller(gains, law=law).pitch_ref_limit
    assert far["pitch_ref"] == pytest.approx(pitch + limit, abs=1e-12)


@pytest.mark.parametrize("robot, gains, law", [
    ("slope", "nxtway_gs_gains.toml", "anpd"), ("slope", "designed", "pd"),
    ("com_forward", "tuned_anpd.toml", "anpd"), ("com_forward", "tuned_pd.toml", "pd"),
    ("experiment_mass", "experiment_gains.toml", "anpd")])
def test_simulate_settles_at_the_trim_and_the_reference(robots, robot, gains, law):
    """Case 1 from rest (at the trim: a scenario's initial tilt is from it): the robot moves
    0.5 m and settles there, the angle error measured from the trim, holding the slope with
    the holding voltage."""
    import dataclasses

    from twsbgen.analysis.feedback import cascade_gains_from_lqr
    from twsbgen.simulate import ClosedLoop, Scenario
    model = robots[robot]
    if gains == "designed":     # nxtway_gs_gains' own LQR design (r = 0.01 per V^2), for PD
        controller = load_controller(EXAMPLES / "nxtway_gs_gains.toml", law=law)
        controller = dataclasses.replace(controller, **cascade_gains_from_lqr(
            model, controller.period, r=0.01))
    else:
        controller = load_controller(EXAMPLES / gains, law=law)
    loop = ClosedLoop(model, controller)
    assert loop.pitch_trim == model.trim.pitch
    res = loop.simulate(Scenario(case="1", duration=12.0))
    assert res.pitch[0] == model.trim.pitch
    m = res.metrics
    assert m["verdict"] in ("settled", "in_band"), m
    tail = res.t > res.t[-1] - 1.0
    assert np.abs(res.pitch[tail] - model.trim.pitch).max() < 2e-3
    assert np.abs(res.x_ref[tail] - res.x[tail]).max() < 2e-3
    # the angle error is measured from the trim (from pitch 0 it would count trim^2 a sample)
    assert m["angle"]["mse"] == pytest.approx(np.mean((res.pitch - model.trim.pitch) ** 2), rel=1e-12)
    assert m["max_abs_pitch"] == pytest.approx(np.abs(res.pitch).max(), rel=1e-12)
    held = model.spec.structure.robot_inputs(res.torque_left[tail], res.torque_right[tail])
    assert np.allclose(held, np.array(model.trim.inputs)[:, None], atol=2e-3 * max(1, *map(abs, model.trim.inputs)))


def test_the_linearisation_is_taken_at_the_trim(robots):
    """linear_model's A, B at the trim: python-control's finite differences there agree, the
    law's linear form exists (its torques at the trim are the holding ones), and the band loop of
    the slope robot's gains is stable."""
    from twsbgen.analysis.feedback import LawJacobian, closed_loop_matrices, linear_feedback
    from twsbgen.analysis.linear import linear_model
    model = robots["slope"]
    controller = load_controller(EXAMPLES / "nxtway_gs_gains.toml")
    lin = linear_model(model, controller.period)
    fd_A, fd_B = lin.finite_difference_error
    assert fd_A < 1e-3 and fd_B < 1e-3, (fd_A, fd_B)
    # upright would be the wrong point: the pitch row's gravity stiffness is M g L cos(pitch)
    upright = linear_model(derive(load_robot(EXAMPLES / "nxtway_common.toml")), controller.period)
    assert not np.allclose(lin.A, upright.A, rtol=0, atol=1e-9)
    fb = linear_feedback(lin, LawJacobian(model, controller))
    _, sampled = closed_loop_matrices(lin, fb)
    assert np.max(np.abs(np.linalg.eigvals(sampled))) < 1.0


def test_linear_json_names_the_trim_and_analyze_runs(robots, tmp_path, run_cli):
    import json
    robot = tmp_path / "slope.toml"
    robot.write_text(SLOPE)
    status, out, err = run_cli("analyze", robot, "--controller", EXAMPLES / "nxtway_gs_gains.toml",
                               "--duration", "2", "--out", tmp_path / "out")
    assert status == 0, err
    data = json.loads((tmp_path / "out" / "linear.json").read_text())
    pitch, volts = _slope_by_hand()
    # (linear.json keeps ten significant digits)
    assert data["equilibrium"]["x"] == pytest.approx([0.0, pitch, 0.0, 0.0], rel=1e-9)
    assert data["equilibrium"]["u"] == pytest.approx([volts], rel=1e-9)
    assert "Linearisation at the trim" in (tmp_path / "out" / "analysis.md").read_text()


def test_the_observer_rests_at_the_trim(robots):
    """The observer designed at experiment_mass's trim, fed what the sensors read at rest there
    (the accelerometer's -g sin, g cos; no rate; encoders at minus the pitch, wheels at 0) and
    the holding command, stays at the trim: designed at upright instead, the same readings
    move it off (its gravity row is linear about 0)."""
    import sympy as sp

    from twsbgen import estimator as est
    model = robots["experiment_mass"]
    pitch = model.trim.pitch
    design = est.observer_design(model, 0.001, (0.0, 0.0, 0.1), 2 * math.pi / 1320)
    assert any(design.offset)
    Phi, K, c = (np.array(a) for a in (design.Phi, design.K, design.offset))
    y = np.array([-design.radius * pitch, 0.0, -9.81 * math.sin(pitch)])
    s = np.array([0.0, 0.0, pitch, 0.0, 0.0])
    for _ in range(2000):       # the holding command is 0 here (flat ground)
        s = Phi @ s + K @ y + c
    assert s[2] == pytest.approx(pitch, abs=1e-9) and abs(s[1]) < 1e-9
    upright = np.zeros(5)
    for _ in range(2000):
        upright = Phi @ upright + K @ y
    assert abs(upright[2] - pitch) > 1e-3
    # the printed program adds the same offsets
    program = est.estimator_program("observer", 0.001, 0.5, 20.0, observer=design)
    floats = set().union(*(a.expr.atoms(sp.Float) for a in program.step))
    assert all(sp.Float(v) in floats for v in design.offset if v)


@pytest.mark.slow
@pytest.mark.parametrize("robot, gains", [("com_forward_0.2", "tuned_anpd.toml"),
                                          ("experiment_mass", "experiment_gains.toml")])
def test_the_firmware_arms_and_balances_at_the_trim_in_sil(robots, robot, gains, tmp_path):
    """SIL through the default board's observer: held at rest at its trim (0.2 rad from upright
    is beyond the 0.1 rad arming band: the bands are about the trim), the firmware arms and the
    robot balances there, its estimate on the true pitch, the move done to the reference."""
    from twsbgen import boards, sil
    if robot == "com_forward_0.2":
        path = tmp_path / "com_forward_02.toml"
        path.write_text(COM_FORWARD.replace(repr(DELTA), "0.2"))
        model = derive(load_robot(path))
        assert model.trim.pitch == pytest.approx(-0.2, abs=1e-12)
    else:
        model = robots[robot]
    board = boards.get("stm32f4").default_description()
    run = sil.run_sil(model, load_controller(EXAMPLES / gains), board, case="1", duration=10.0)
    assert run.release is not None and run.release < sil.hold_limit(board) - 0.4, run.release
    assert not run.metrics["fallen"] and run.metrics["safe"] == 0, sil.verdict(run)
    tail = run.t > run.t[-1] - 3.0
    assert abs(np.mean(run.pitch[tail]) - model.trim.pitch) < 5e-3
    assert np.abs(run.x_ref[tail] - run.x[tail]).max() < 0.02
    assert np.abs(run.pitch - run.pitch_est)[run.t >= run.release].max() < 0.03
