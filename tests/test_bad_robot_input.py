"""Issue 2, item 7: each bad robot description exits 2 with one line naming file, key and problem."""

import pytest

from conftest import EXAMPLES, assert_user_error

PAPER = (EXAMPLES / "paper_sim.toml").read_text()


def _variant(old, new):
    assert old in PAPER, old
    return PAPER.replace(old, new, 1)


CASES = {
    "malformed": ("name = \"paper_sim\"", "name = = \"x\"", None, "malformed TOML"),
    "unknown_name": ('v1 = "R*phi1_dot"', 'v1 = "R*phi1_dot + foo"', "definitions.v1", "unknown name 'foo'"),
    "attribute": ('v1 = "R*phi1_dot"', 'v1 = "R.real*phi1_dot"', "definitions.v1", "attribute access"),
    "import": ('v1 = "R*phi1_dot"', 'v1 = "__import__(\'os\')"', "definitions.v1", "not allowed"),
    "import_stmt": ('v1 = "R*phi1_dot"', 'v1 = "import os"', "definitions.v1", "cannot parse"),
    "lambda": ('v1 = "R*phi1_dot"', 'v1 = "(lambda: 1)()"', "definitions.v1", "not allowed"),
    "lambda_bare": ('v1 = "R*phi1_dot"', 'v1 = "lambda x: x"', "definitions.v1", "lambda is not allowed"),
    "off_whitelist": ('v1 = "R*phi1_dot"', 'v1 = "R*cosh(phi1_dot)"', "definitions.v1", "function 'cosh' is not allowed"),
    "missing_mass": ('M  = { value = 0.3,  unit = "kg", description = "mass of each wheel" }\n', '',
                     "definitions.Jl", "unknown name 'M'"),
    "missing_value": ('M  = { value = 0.3,  unit = "kg",', 'M  = { unit = "kg",', "parameters.M", "missing value"),
    "negative_mass": ('value = 0.1,  unit = "kg"', 'value = -0.1,  unit = "kg"', "parameters.Mc", "mass must be positive"),
    "zero_length": ('h  = { value = 0.12', 'h  = { value = 0.0', "parameters.h", "length must be positive"),
    "unused_coordinate": ('alpha = { unit = "rad", description = "pitch of the body from upright, positive forward" }',
                          'alpha = { unit = "rad", description = "pitch" }\nyaw = { unit = "rad", description = "unused" }',
                          "coordinates.yaw", "no energy term depends on this coordinate"),
    "mismatched": ('inputs = ["Ml", "Mr", "0"]', 'inputs = ["Ml", "Mr"]', "generalized_forces.inputs",
                   "has 2 entries but there are 3 coordinates"),
    "singular": ('T  = "T1 + T2 + T3"', 'T  = "M*R**2*(phi1_dot + phi2_dot + alpha_dot)**2"', "energy.kinetic",
                 "singular"),
    "not_quadratic": ('T  = "T1 + T2 + T3"', 'T  = "T1 + T2 + T3 + phi1_dot"', "energy.kinetic",
                      "homogeneous quadratic"),
}


@pytest.mark.parametrize("case", sorted(CASES))
def test_bad_robot_exits_2_with_one_line(case, tmp_path, run_cli):
    old, new, key, problem = CASES[case]
    robot = tmp_path / f"{case}.toml"
    robot.write_text(_variant(old, new))
    out = tmp_path / "out"
    status, _, stderr = run_cli("derive", robot, "--out", out)
    assert_user_error(status, stderr, robot, key, problem, out)


def test_debug_shows_traceback(tmp_path, run_cli):
    robot = tmp_path / "bad.toml"
    robot.write_text(_variant('v1 = "R*phi1_dot"', 'v1 = "R*foo"'))
    with pytest.raises(Exception, match="unknown name 'foo'"):
        from twsbgen.cli import main
        main(["derive", str(robot), "--debug", "--out", str(tmp_path / "o")])


def test_unreadable_file(tmp_path, run_cli):
    status, _, err = run_cli("derive", tmp_path / "missing.toml")
    assert status == 2 and "cannot read" in err
