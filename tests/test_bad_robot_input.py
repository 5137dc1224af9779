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
    "unreadable_unit": ('h  = { value = 0.12, unit = "m"', 'h  = { value = 0.12, unit = "metres please"',
                        "parameters.h.unit", "is not one twsbgen can read"),
    "negative_grams": ('M  = { value = 0.3,  unit = "kg"', 'M  = { value = -300,  unit = "g"',
                       "parameters.M", "mass must be positive, got -300 g"),
    "coordinate_in_degrees": ('alpha = { unit = "rad"', 'alpha = { unit = "deg"', "coordinates.alpha.unit",
                              "declare it in rad"),
    "input_in_millinewton_metres": ('Ml = { unit = "N m"', 'Ml = { unit = "mN m"', "inputs.Ml.unit",
                                    "declare it in N m"),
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


def test_parameters_in_other_units_are_read_in_si(tmp_path):
    """mm, g and g cm^2 are converted on loading: the robot is the paper's, to the last bit of
    its mass matrix, and the report says what the file wrote."""
    import numpy as np
    from twsbgen.model import derive
    from twsbgen.numeric import NumericModel
    from twsbgen.reports.derive import model_markdown
    from twsbgen.spec import load_robot
    robot = tmp_path / "in_mm.toml"
    robot.write_text(PAPER.replace('R  = { value = 0.05, unit = "m"', 'R  = { value = 50, unit = "mm"')
                     .replace('M  = { value = 0.3,  unit = "kg"', 'M  = { value = 300,  unit = "g"')
                     .replace('h  = { value = 0.12, unit = "m"', 'h  = { value = 12, unit = "cm"'))
    mine, paper = load_robot(robot), load_robot(EXAMPLES / "paper_sim.toml")
    got = {p.name: (p.value, p.unit, p.given) for p in mine.parameters}
    assert got["R"] == (pytest.approx(0.05, rel=1e-15), "m", "50 mm")
    assert got["M"] == (pytest.approx(0.3, rel=1e-15), "kg", "300 g")
    assert got["h"][1:] == ("m", "12 cm")
    x = np.array([0.1, -0.2, 0.3, 0.5, -0.4, 0.7])
    a, b = NumericModel(derive(mine)), NumericModel(derive(paper))
    assert np.allclose(np.asarray(a.mass(x, a.p0)), np.asarray(b.mass(x, b.p0)), rtol=1e-12, atol=0)
    assert "kg (file: 300 g)" in model_markdown(derive(mine))


def test_engineering_units_are_kept_in_their_coherent_si_form(tmp_path):
    """Issue 27, item 9: N m/A, V s/rad, N m and kg m^2 written with prefixes keep the file's form
    without them (not pint's base units, "kg m^2 / A / s^2"), in derive's model.md too."""
    from twsbgen.model import derive
    from twsbgen.reports.derive import model_markdown
    from twsbgen.spec import load_robot
    nxt = (EXAMPLES / "nxtway_gs.toml").read_text()
    edits = {'value = 0.317,  unit = "N m/A"': 'value = 317, unit = "mN m/A"',
             'value = 0.468,  unit = "V s/rad"': 'value = 468, unit = "mV s/rad"',
             'value = 1e-5,   unit = "kg m^2"': 'value = 100, unit = "g cm^2"',
             'value = 0.0022, unit = "N m s/rad"': 'value = 2.2, unit = "mN m s/rad"'}
    for old, new in edits.items():
        assert old in nxt, old
        nxt = nxt.replace(old, new)
    robot = tmp_path / "nxt_prefixed.toml"
    robot.write_text(nxt.replace('[parameters]\n', '[parameters]\ntau = { value = 5, unit = "mN m" }\n'
                                 'w = { value = 60, unit = "rpm" }\n'))
    got = {p.name: (p.value, p.unit, p.given) for p in load_robot(robot).parameters}
    assert got["Kt"] == (pytest.approx(0.317, rel=1e-15), "N m/A", "317 mN m/A")
    assert got["Kb"] == (pytest.approx(0.468, rel=1e-15), "V s/rad", "468 mV s/rad")
    assert got["Jm"][:2] == (pytest.approx(1e-5, rel=1e-15), "kg m^2")
    assert got["fm"][:2] == (pytest.approx(0.0022, rel=1e-15), "N m s/rad")
    assert got["tau"][:2] == (pytest.approx(0.005, rel=1e-15), "N m")
    assert got["w"][:2] == (pytest.approx(6.283185307179586, rel=1e-15), "rad/s")
    assert "N m/A (file: 317 mN m/A)" in model_markdown(derive(load_robot(robot)))
