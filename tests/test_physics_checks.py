"""Issue 27, item 6 (trim and physics checks): a robot that is not physical, or has no rest
state near upright to balance about, is refused by every command that takes one, in one line
naming the file and the key; derive exits 2 when a structural check it prints fails, after
writing its files, and 0 with --allow-fail. (tests/test_trim.py: robots that rest leaning.)"""

import re

import pytest

from conftest import EXAMPLES, assert_user_error

PAPER = (EXAMPLES / "paper_sim.toml").read_text()
GAINS = EXAMPLES / "anpd_gains.toml"


def _variant(*edits):
    text = PAPER
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


# name -> (the robot file's text, the key named, the problem)
BAD_ROBOTS = {
    # refused where the model is derived (twsbgen.model.require_physical)
    "negative_kinetic_energy": (_variant(('kinetic = "T"', 'kinetic = "-T"')), "energy.kinetic",
                                "the mass matrix is not positive definite"),
    # refused on loading (twsbgen.spec.robot)
    "negative_gravity": (_variant(("g  = { value = 9.81,", "g  = { value = -9.81,")), "parameters.g",
                         "gravitational acceleration (a parameter in m/s^2 of the potential "
                         "energy) must be positive, got -9.81"),
    "zero_gravity": (_variant(("g  = { value = 9.81,", "g  = { value = 0.0,")), "parameters.g",
                     "must be positive, got 0.0"),
    "negative_inertia_in_g_cm2": (_variant(
        ('Rc = {', 'Jw = { value = -1500, unit = "g cm^2", description = "wheel inertia" }\nRc = {'),
        ('Jl = "M*R**2"', 'Jl = "Jw"')), "parameters.Jw", "inertia must be positive, got -1500 g cm^2"),
    "negative_mass_in_g": (_variant(('M  = { value = 0.3,  unit = "kg"', 'M  = { value = -300,  unit = "g"')),
                           "parameters.M", "mass must be positive, got -300 g"),
}
# The centre of mass 0.6 m ahead of the axle, 0.12 m above it: the body rests at -1.37 rad,
# lying down; nothing near upright to balance about (twsbgen.model.require_trim).
NO_REST = _variant(('V  = "2*M*g*R + Mc*g*(h*cos(alpha) + R)"',
                    'V  = "2*M*g*R + Mc*g*(h*cos(alpha) - 0.6*sin(alpha) + R)"'))
BAD_ROBOTS["no_rest_state"] = (NO_REST, "energy.potential", "the robot has no rest state near "
                               "upright: G(q) = Q(q, 0, u) has no solution with |pitch| < 1.0 rad")

SHORT = ("--duration", "0.1")
CAMPAIGN = 'samples = 2\nseed = 1\nchunk_size = 2\n[scenarios]\ncases = ["1"]\nduration = 0.1\n'
# command -> its arguments after ROBOT (``tmp`` a folder of the test's own)
COMMANDS = {
    "derive": lambda tmp: [],
    "simulate": lambda tmp: ["--controller", GAINS, *SHORT],
    "analyze": lambda tmp: ["--controller", GAINS, *SHORT],
    "tune": lambda tmp: ["--controller", GAINS, "--generations", "1", "--population", "2",
                         "--case", "1", "--no-progress"],
    "bound": lambda tmp: ["--controller", GAINS, *SHORT, "--laws", "anpd", "--max-iter", "2"],
    "robustness": lambda tmp: ["--controller", GAINS, "--campaign", _campaign(tmp), "--no-progress"],
    "emit-c": lambda tmp: ["--controller", GAINS],
    "emit-py": lambda tmp: ["--controller", GAINS],
    "pil": lambda tmp: ["--controller", GAINS, "--board-file", EXAMPLES / "board_paper_sim.toml",
                        *SHORT],
}


def _campaign(folder):
    path = folder / "campaign.toml"
    path.write_text(CAMPAIGN)
    return path


# derive describes a robot with no rest state (exit 2, its files written):
# test_derive_exits_2_when_a_check_fails_and_0_with_allow_fail
@pytest.mark.parametrize("robot, command", [(r, c) for r in sorted(BAD_ROBOTS) for c in sorted(COMMANDS)
                                            if (r, c) != ("no_rest_state", "derive")])
def test_every_command_refuses_a_robot_that_is_not_physical(robot, command, tmp_path, run_cli):
    text, key, problem = BAD_ROBOTS[robot]
    path = tmp_path / f"{robot}.toml"      # the same bytes each time: one derivation, cached
    path.write_text(text)
    out = tmp_path / "out"
    status, _, err = run_cli(command, path, *COMMANDS[command](tmp_path), "--out", out)
    assert_user_error(status, err, path, key, problem, out)


def test_the_rules_read_a_unit_in_any_form(tmp_path):
    """Converted to SI first, then read by its dimensions: an inertia written "m^2 kg" or
    "N m s^2/rad", a mass in N s^2/m, gravity in N/kg or cm/s^2."""
    from twsbgen.errors import SpecError
    from twsbgen.spec import load_robot
    cases = {'Mc = { value = -0.1, unit = "N s^2/m"': "mass must be positive",
             'Mc = { value = -0.1, unit = "m^2 kg"': "inertia must be positive",
             'Mc = { value = -0.1, unit = "N m s^2/rad"': "inertia must be positive",
             'h  = { value = -12, unit = "cm"': "length must be positive",
             'g  = { value = -9.81, unit = "N/kg"': "gravitational acceleration",
             'g  = { value = -981, unit = "cm/s^2"': "gravitational acceleration"}
    for i, (new, problem) in enumerate(cases.items()):
        name = new.split(" ")[0]
        line = next(line for line in PAPER.splitlines() if line.startswith(name + " "))
        old = re.match(r'.*?unit = "[^"]*"', line).group(0)
        robot = tmp_path / f"unit{i}.toml"
        robot.write_text(PAPER.replace(old, new, 1))
        with pytest.raises(SpecError, match=problem) as caught:
            load_robot(robot)
        assert caught.value.key == f"parameters.{name}", new


def test_gravity_is_a_parameter_in_m_s2_of_the_potential_energy(tmp_path):
    """An acceleration the potential energy does not use is not gravity: it may be negative."""
    from twsbgen.spec import load_robot
    robot = tmp_path / "offset.toml"
    robot.write_text(PAPER.replace("[coordinates]", 'a0 = { value = -0.5, unit = "m/s^2", '
                                   'description = "an accelerometer offset" }\n\n[coordinates]', 1))
    assert load_robot(robot).parameter_values["a0"] == -0.5


def test_derive_exits_2_when_a_check_fails_and_0_with_allow_fail(tmp_path, run_cli):
    """A robot with no rest state near upright: derive writes its files all the same, then
    says which check failed."""
    robot = tmp_path / "no_rest_state.toml"
    robot.write_text(NO_REST)
    status, out, err = run_cli("derive", robot, "--out", tmp_path / "strict")
    assert status == 2, err
    assert "[FAIL] equilibrium at rest near upright (the trim)" in out
    assert err.strip().splitlines() == [
        f"twsbgen: error: {robot}: structural check failed: equilibrium at rest near upright "
        f"(the trim) (model.json and model.md are in {tmp_path / 'strict'}; --allow-fail exits 0)"]
    assert {p.name for p in (tmp_path / "strict").iterdir()} >= {"model.json", "model.md"}
    status, out, err = run_cli("derive", robot, "--allow-fail", "--out", tmp_path / "allowed")
    assert status == 0 and err == "", err
    assert "[FAIL] equilibrium at rest near upright" in out
    assert (tmp_path / "allowed" / "model.md").read_text() == (tmp_path / "strict" / "model.md").read_text()


def test_derive_help_names_allow_fail(run_cli):
    status, out, _ = run_cli("derive", "--help")
    assert status == 0 and "--allow-fail" in out and "exits with status 2" in out


# simulate compiles the robot's closed loop (half a minute from a cold cache): the slow tier
@pytest.mark.parametrize("command", [pytest.param("simulate", marks=pytest.mark.slow), "emit-c",
                                     "derive"])
def test_a_robot_that_rests_leaning_is_taken(command, tmp_path, run_cli):
    """Leaning to balance is physical: experiment_mass's item is off the axle's vertical, so it
    rests at its trim (tests/test_trim.py), which derive reports as a check that holds."""
    args = () if command == "derive" else ("--controller", EXAMPLES / "experiment_gains.toml")
    status, out, err = run_cli(command, EXAMPLES / "experiment_mass.toml", *args,
                               *(SHORT if command == "simulate" else ()), "--out", tmp_path / "out")
    assert status == 0, err
    assert any((tmp_path / "out").iterdir())
    if command == "derive":
        assert "[ok  ] equilibrium at rest near upright (the trim)" in out, out
        assert "pitch -0.0494646 rad" in out, out
