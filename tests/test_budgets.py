"""Nothing a file says can hang or exhaust the machine (issue 16, items 2-3): each refusal is
exit 2, one stderr line naming the file and the key, no traceback, and nothing is written; and
it is refused before the work it would cost: with less work (Python function calls,
conftest.python_calls) than deriving the honest robot it was made from. How long each refusal
takes on this machine is benchmarks/budget_bench.py's."""

import os

import pytest

from conftest import EXAMPLES, assert_user_error, python_calls

ROBOT = (EXAMPLES / "paper_sim.toml").read_text()
GAINS = (EXAMPLES / "anpd_gains.toml").read_text()
JC = '"4*Mc*h**2/3"'
DOUBLING = "\n".join(['d0 = "h + alpha"'] + [f'd{i} = "d{i - 1}*sin(d{i - 1}) + d{i - 1}"'
                                              for i in range(1, 31)])

ROBOT_CASES = {
    "power_tower_symbolic": (ROBOT.replace(JC, '"alpha_dot**2*alpha**10**10"'),
                             "definitions.Jc", "exponent in"),
    "power_tower_numeric": (ROBOT.replace(JC, '"10**10**10"'), "definitions.Jc", "exponent in"),
    "huge_constant": (ROBOT.replace(JC, '"1e300*h"'), "definitions.Jc", "larger than"),
    "long_expression": (ROBOT.replace(JC, '"' + "+".join(["h"] * 6000) + '"'),
                        "definitions.Jc", "characters long"),
    "many_terms": (ROBOT.replace(JC, '"' + "+".join(["h*h"] * 1500) + '"'),
                   "definitions.Jc", "more than 2000 terms"),
    "deep_nesting": (ROBOT.replace(JC, '"' + "-" * 250 + "h" + '"'), "definitions.Jc",
                     "nested"),
    "doubling_definitions": (ROBOT.replace("[definitions]\n", "[definitions]\n" + DOUBLING + "\n"),
                             "definitions.d10", "terms after substituting"),
    "division_by_zero": (ROBOT.replace(JC, '"4*Mc*h**2/3 + 1/0"'), "definitions.Jc",
                         "division by zero in '1 / 0'"),
    "log_zero": (ROBOT.replace('V  = "', 'V  = "log(0) + '), "definitions.V", "not finite"),
    "complex_mass": (ROBOT.replace(JC, '"4*Mc*h**2/3 + sqrt(-1)"'), "energy.kinetic", "is complex"),
    "log_of_pitch": (ROBOT.replace('V  = "', 'V  = "log(alpha) + '), "energy.potential",
                     "infinite or undefined"),
    "unicode_alias": (ROBOT.replace("h  = { value = 0.12", '"\u210e" = { value = 0.12'),
                      "parameters.\\u210e", "not a valid name"),
    "too_big": (ROBOT + "#" * (1 << 20), None, "larger than 1048576 bytes"),
}


@pytest.fixture(scope="module")
def honest_derive_calls(tmp_path_factory):
    """Python calls of deriving examples/paper_sim.toml from scratch (no disk cache)."""
    from twsbgen.cli import main
    out = tmp_path_factory.mktemp("honest") / "out"
    def derive():
        try:
            main(["--no-cache", "derive", str(EXAMPLES / "paper_sim.toml"), "--out", str(out)])
        except SystemExit as exc:
            assert not exc.code, exc.code
    _, calls = python_calls(derive)
    assert (out / "model.json").exists()
    return calls


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(ROBOT_CASES))
def test_a_robot_file_over_budget_is_refused_quickly(tmp_path, run_cli, honest_derive_calls, name):
    text, key, problem = ROBOT_CASES[name]
    robot = tmp_path / "robot.toml"
    robot.write_text(text)
    out = tmp_path / "out"
    (status, _, err), calls = python_calls(run_cli, "--no-cache", "derive", robot, "--out", out)
    assert_user_error(status, err, robot, key, problem, out)
    assert calls < honest_derive_calls, (calls, honest_derive_calls)


@pytest.mark.parametrize("kind", ["fifo", "device", "folder"])
def test_only_regular_files_are_read(tmp_path, run_cli, kind):
    if kind == "fifo":
        path = tmp_path / "robot.toml"
        os.mkfifo(path)
    elif kind == "device":
        path = "/dev/zero"
    else:
        path = tmp_path
    status, _, err = run_cli("derive", path, "--out", tmp_path / "out")
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert "not a regular file" in err or "is a directory" in err


GAIN_CASES = {
    "substeps": (GAINS.replace("period = 0.01", "period = 1.0\nintegration_step = 1e-9"),
                 "integration_step", "plant steps per control period"),
    "long_period": (GAINS.replace("period = 0.01", "period = 1000000.0"), "period", "longer than"),
    "tiny_output_scale": (GAINS + "\n[units]\noutput = 1e-46\n", "units.output",
                          "outside float32's normal range"),
    "tiny_pitch_ref_limit": (GAINS.replace("pitch_ref_limit = 0.3", "pitch_ref_limit = 1e-300"),
                             "pitch_ref_limit", "outside float32's normal range"),
    "tiny_c1": (GAINS.replace("c1 = 0.5", "c1 = 1e-300"), "c1", "outside float32's normal range"),
    "zero_output": (GAINS + "\n[units]\noutput = 0\n", "units.output", "must be a positive number"),
    "microseconds": (GAINS.replace("period = 0.01", "period = 0.0100005\nintegration_step = 0.0100005"),
                     "period", "whole number of microseconds"),
}


@pytest.mark.parametrize("name", sorted(GAIN_CASES))
def test_a_controller_file_out_of_range_is_refused(tmp_path, run_cli, name):
    text, key, problem = GAIN_CASES[name]
    gains = tmp_path / "gains.toml"
    gains.write_text(text)
    out = tmp_path / "out"
    status, _, err = run_cli("emit-c", EXAMPLES / "paper_sim.toml", "--controller", gains,
                             "--out", out)
    assert_user_error(status, err, gains, key, problem, out)


@pytest.mark.slow
def test_a_scenario_that_would_exhaust_memory_is_refused_with_the_number(tmp_path, run_cli,
                                                                        honest_derive_calls):
    out = tmp_path / "out"
    (status, _, err), calls = python_calls(
        run_cli, "--no-cache", "simulate", EXAMPLES / "paper_sim.toml", "--controller",
        EXAMPLES / "anpd_gains.toml", "--duration", "1e7", "--out", out)
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert "1000000000 control periods" in err and "GiB" in err and "--max-memory" in err
    assert not out.exists()
    assert calls < 2 * honest_derive_calls, (calls, honest_derive_calls)   # derive, then refuse
    status, _, err = run_cli("--max-memory", "lots", "simulate", EXAMPLES / "paper_sim.toml",
                             "--controller", EXAMPLES / "anpd_gains.toml", "--out", out)
    assert status == 2 and "not a size" in err
