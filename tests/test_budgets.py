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


def _no_derive(monkeypatch):
    """Deriving fails the test: a refusal must come before the model is built."""
    import twsbgen.model

    def derive(*args, **kwargs):
        raise AssertionError("derived before the budget was checked")
    monkeypatch.setattr(twsbgen.model, "derive", derive)


TUNE_CASES = {   # (options, scenario file text or None, where the line points, problem)
    "scenario_duration": ((), "duration = 1e7\n", "{scenario}: duration: ",
                          "a run of 1000000000 control periods"),
    "population": (("--population", "100000000"), None, "--population: ",
                   "a batch of 100000000 runs"),
    "generations": (("--generations", "1000000000"), None, "--generations: ",
                    "the GA's record of 20000000020 gain sets"),
}


@pytest.mark.parametrize("name", sorted(TUNE_CASES))
def test_tune_refuses_a_budget_before_it_derives(tmp_path, run_cli, monkeypatch, name):
    """Issue 28 item 4: tune had no budget (a 1e7 s scenario reached 8-10 GB, --population 1e8
    grew 35 MB/s); the refusal is one line naming the option or the file and key."""
    options, text, where, problem = TUNE_CASES[name]
    scenario = tmp_path / "long.toml"
    if text:
        scenario.write_text(text)
        options = (*options, "--scenario", scenario)
    _no_derive(monkeypatch)
    out = tmp_path / "out"
    status, _, err = run_cli("tune", EXAMPLES / "paper_sim.toml", "--controller",
                             EXAMPLES / "anpd_gains.toml", *options, "--no-progress", "--out", out)
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    assert where.format(scenario=scenario) in err and problem in err and "GiB" in err, err
    assert not out.exists()


def test_npds_goal_runs_are_in_the_budget(tmp_path, run_cli, monkeypatch):
    """A law with no linear form is ranked by 30 s goal runs of the whole population
    (analysis.goals): 5000 sets fit case 1's batches (10 s) but not theirs, refused first."""
    _no_derive(monkeypatch)
    out = tmp_path / "out"
    status, _, err = run_cli("tune", EXAMPLES / "paper_sim.toml", "--controller",
                             EXAMPLES / "anpd_gains.toml", "--law", "npd", "--case", "1",
                             "--population", "5000", "--no-progress", "--out", out)
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    assert "--population (goal runs): a batch of 5000 runs of 3000 control periods" in err, err
    assert not out.exists()


@pytest.mark.parametrize("command", ["simulate", "analyze", "bound", "pil"])
def test_a_long_duration_is_refused_naming_the_option_before_deriving(tmp_path, run_cli,
                                                                       monkeypatch, command):
    """Issue 28: the memory refusals named no file or key, and analyze's came after deriving."""
    _no_derive(monkeypatch)
    out = tmp_path / "out"
    status, _, err = run_cli(command, EXAMPLES / "paper_sim.toml", "--controller",
                             EXAMPLES / "anpd_gains.toml", "--duration", "1e7", "--out", out)
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    assert "--duration: a run of 1000000000 control periods" in err, err
    assert not out.exists()


def test_a_long_scenario_file_is_refused_naming_the_file_and_key(tmp_path, run_cli, monkeypatch):
    scenario = tmp_path / "long.toml"
    scenario.write_text("duration = 1e7\n")
    _no_derive(monkeypatch)
    out = tmp_path / "out"
    status, _, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller",
                             EXAMPLES / "anpd_gains.toml", "--scenario", scenario, "--out", out)
    assert_user_error(status, err, scenario, "duration", "1000000000 control periods", out)


@pytest.mark.parametrize("text", ["a = " + "{b = " * 5000 + "1" + "}" * 5000,
                                  "a = " + "[" * 40 + "1" + "]" * 40],
                         ids=["inline_tables_5000", "arrays_40"])
def test_deep_toml_nesting_is_refused_in_one_line(tmp_path, run_cli, text):
    """Issue 28: an inline table nested 5,000 deep was a RecursionError traceback."""
    robot = tmp_path / "robot.toml"
    robot.write_text(text + "\n")
    out = tmp_path / "out"
    status, _, err = run_cli("derive", robot, "--out", out)
    assert_user_error(status, err, robot, None, "nested more than 32 deep", out)


def test_a_name_of_the_generated_code_is_refused_naming_its_key(tmp_path, run_cli):
    """Issue 28: "parameter name 'int' is a C or Python keyword" named no file or key."""
    robot = tmp_path / "robot.toml"
    robot.write_text(ROBOT.replace("Mc = {", 'int = { value = 1.0, unit = "kg" }\nMc = {', 1))
    out = tmp_path / "out"
    status, _, err = run_cli("derive", robot, "--out", out)
    assert_user_error(status, err, robot, "parameters.int", "C or Python keyword", out)


def test_analyze_on_a_negative_inertia_robot_is_one_line(tmp_path, run_cli):
    """Issue 28: analyze on a negative-inertia robot was a LinAlgError traceback."""
    robot = tmp_path / "robot.toml"
    robot.write_text(ROBOT.replace(JC, '"-4*Mc*h**2/3"'))
    out = tmp_path / "out"
    status, _, err = run_cli("analyze", robot, "--controller", EXAMPLES / "anpd_gains.toml",
                             "--out", out)
    assert_user_error(status, err, robot, "energy.kinetic", "not positive definite", out)
