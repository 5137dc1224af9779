"""Issue 27, item 8: the wheel-angle convention. A robot file may measure its wheel coordinates
against the body (roles.wheel_angles = "relative": what a body-mounted encoder counts); it is
converted on loading to the absolute angles the model and the law use. Each robot here is an
example rewritten by hand in relative angles (phi = phi_rel + pitch in the energies; the forces
by virtual work); converted, its model is the example's, term for term."""

import re

import pytest
import sympy as sp

from conftest import EXAMPLES, assert_user_error
from twsbgen.errors import SpecError
from twsbgen.model import derive
from twsbgen.spec import load_robot

FIELDS = ("mass_matrix", "coriolis_matrix", "gravity_vector", "generalized_forces",
          "input_matrix", "disturbance_matrix")


def _rewrite(name, edits, role_line):
    text = (EXAMPLES / name).read_text()
    for old, new in edits:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    return text.replace('wheel_radius = "R"', f'wheel_radius = "R"\n{role_line}')


RELATIVE = {
    # the paper's wheel torques act on the wheels: on [phi1_rel, phi2_rel, alpha] they are
    # [Ml, Mr, Ml + Mr] (the pitch turns the wheels with it)
    "paper_sim": _rewrite("paper_sim.toml", [
        ('v1 = "R*phi1_dot"', 'v1 = "R*(phi1_dot + alpha_dot)"'),
        ('v2 = "R*phi2_dot"', 'v2 = "R*(phi2_dot + alpha_dot)"'),
        ('inputs = ["Ml", "Mr", "0"]', 'inputs = ["Ml", "Mr", "Ml + Mr"]'),
        ('position = "R*(phi1 + phi2)/2"', 'position = "R*(phi1 + phi2 + 2*alpha)/2"')],
        'wheel_angles = "relative"'),
    # a motor between body and wheel: its torque is [tau, 0] on [phi_rel, alpha], on the
    # relative rate
    "experiment": _rewrite("experiment.toml", [
        ('v1 = "R*phi1_dot"', 'v1 = "R*(phi1_dot + alpha_dot)"'),
        ('v2 = "R*phi2_dot"', 'v2 = "R*(phi2_dot + alpha_dot)"'),
        ('T1 = "M*v1**2/2 + Jw*phi1_dot**2/2"', 'T1 = "M*v1**2/2 + Jw*(phi1_dot + alpha_dot)**2/2"'),
        ('T2 = "M*v2**2/2 + Jw*phi2_dot**2/2"', 'T2 = "M*v2**2/2 + Jw*(phi2_dot + alpha_dot)**2/2"'),
        ('wl = "phi1_dot - alpha_dot"', 'wl = "phi1_dot"'),
        ('wr = "phi2_dot - alpha_dot"', 'wr = "phi2_dot"'),
        ('inputs = ["tau_l", "tau_r", "-(tau_l + tau_r)"]', 'inputs = ["tau_l", "tau_r", "0"]'),
        ('position = "R*(phi1 + phi2)/2"', 'position = "R*(phi1 + phi2 + 2*alpha)/2"')],
        'wheel_angles = "relative"'),
    # the mean wheel angle of a 2-coordinate robot, one common voltage
    "nxtway_common": _rewrite("nxtway_common.toml", [
        ('T_wheels = "m*(R*theta_dot)**2 + Jw*theta_dot**2"',
         'T_wheels = "m*(R*(theta_dot + psi_dot))**2 + Jw*(theta_dot + psi_dot)**2"'),
        ('(R*theta_dot + L*cos(psi)*psi_dot)', '(R*(theta_dot + psi_dot) + L*cos(psi)*psi_dot)'),
        ('T_motors = "n**2*Jm*(theta_dot - psi_dot)**2"', 'T_motors = "n**2*Jm*theta_dot**2"'),
        ('inputs = ["alpha_m*(2*v) - 2*(beta_m + fw)*theta_dot + 2*beta_m*psi_dot",\n'
         '          "-alpha_m*(2*v) + 2*beta_m*theta_dot - 2*beta_m*psi_dot"]',
         'inputs = ["alpha_m*(2*v) - 2*beta_m*theta_dot - 2*fw*(theta_dot + psi_dot)",\n'
         '          "-2*fw*(theta_dot + psi_dot)"]'),
        ('position = "R*theta"', 'position = "R*(theta + psi)"')],
        'wheel_angles = "relative"'),
}


@pytest.mark.parametrize("robot", sorted(RELATIVE))
def test_relative_wheel_angles_are_converted_to_the_examples_model(robot, tmp_path):
    path = tmp_path / f"{robot}_relative.toml"
    path.write_text(RELATIVE[robot])
    spec, example = load_robot(path), load_robot(EXAMPLES / f"{robot}.toml")
    assert spec.roles["wheel_angles"] == "relative"
    a, b = derive(example), derive(spec)
    for field in FIELDS:
        difference = sp.simplify(getattr(a, field) - getattr(b, field))
        assert difference == sp.zeros(*difference.shape), (robot, field, difference)
    assert sp.simplify(spec.outputs["position"] - example.outputs["position"]) == 0
    # taken as absolute (the default), the same file is another robot
    absolute = tmp_path / f"{robot}_misread.toml"
    absolute.write_text(RELATIVE[robot].replace('wheel_angles = "relative"', ""))
    misread = derive(load_robot(absolute))
    assert sp.simplify(misread.mass_matrix - a.mass_matrix) != sp.zeros(*a.mass_matrix.shape)


def test_absolute_is_the_default_and_may_be_written():
    text = (EXAMPLES / "paper_sim.toml").read_text()
    spec = load_robot(EXAMPLES / "paper_sim.toml")
    assert "wheel_angles" not in spec.roles and 'wheel_angles' not in text


@pytest.mark.parametrize("line, key, problem", [
    ('wheel_angles = "sideways"', "roles.wheel_angles", "'sideways' is not a convention (absolute or relative)"),
    ('wheel_angles = 3', "roles.wheel_angles", "is not a convention"),
])
def test_a_bad_convention_is_refused_in_one_line(line, key, problem, tmp_path, run_cli):
    path = tmp_path / "bad.toml"
    path.write_text((EXAMPLES / "paper_sim.toml").read_text().replace(
        'wheel_radius = "R"', f'wheel_radius = "R"\n{line}'))
    with pytest.raises(SpecError, match=re.escape(problem)) as caught:
        load_robot(path)
    assert caught.value.key == key
    status, _, err = run_cli("derive", path, "--out", tmp_path / "out")
    assert_user_error(status, err, path, key, problem, tmp_path / "out")


def test_relative_angles_need_the_pitch_and_a_wheel(tmp_path):
    text = (EXAMPLES / "paper_sim.toml").read_text().replace(
        'wheel_radius = "R"', 'wheel_radius = "R"\nwheel_angles = "relative"').replace(
        'pitch = "alpha"\nwheel_radius', 'wheel_radius')
    path = tmp_path / "no_pitch.toml"
    path.write_text(text)
    with pytest.raises(SpecError, match="relative wheel angles need the roles pitch") as caught:
        load_robot(path)
    assert caught.value.key == "roles.wheel_angles"
