"""The use cases (twsbgen.app, issue 24 item 4): each command's workflow called as a function of
typed objects, without the CLI, on the paper robot; what it returns is what the command writes
and prints, and a bad option is refused with twsbgen's errors before any work. The comparisons
with a CLI run of the same command are slow (each runs the command twice); the fast tier keeps
one small run of each command (test_fast_commands.py), which goes through app too."""

import json
from pathlib import Path

import pytest

from conftest import EXAMPLES
from twsbgen import boards
from twsbgen.errors import SpecError, TwsbError
from twsbgen.spec import load_controller, load_robot

ROBOT = EXAMPLES / "paper_sim.toml"
GAINS = EXAMPLES / "anpd_gains.toml"


@pytest.fixture(scope="module")
def spec():
    return load_robot(ROBOT)


@pytest.fixture(scope="module")
def gains():
    return load_controller(GAINS)


def files_of(folder):
    """{relative path: bytes} of every file under ``folder``."""
    folder = Path(folder)
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*"))
            if p.is_file()}


# -- derive -----------------------------------------------------------------------------------

def test_derive_returns_the_model_and_writes_what_the_cli_writes(spec, tmp_path, run_cli):
    import twsbgen
    from twsbgen.app.derive import derive
    from twsbgen.reports.derive import summary_lines

    model = derive(spec, tmp_path / "app")
    assert model.mass_matrix.shape == (3, 3) and all(c.holds for c in model.checks)
    assert twsbgen.derive is derive            # the notebook API is the use case
    assert derive(spec).mass_matrix == model.mass_matrix     # no folder: nothing written
    status, out, err = run_cli("derive", ROBOT, "--out", tmp_path / "cli")
    assert status == 0, err
    assert files_of(tmp_path / "app") == files_of(tmp_path / "cli")
    assert out.splitlines()[:-1] == list(summary_lines(model))


def test_derive_refuses_a_robot_the_derivation_cannot_take(tmp_path):
    from twsbgen.app.derive import derive
    bad = tmp_path / "bad.toml"
    bad.write_text(ROBOT.read_text().replace('kinetic = "T"', 'kinetic = "T + alpha_dot"', 1))
    with pytest.raises(SpecError, match="quadratic"):
        derive(load_robot(bad), tmp_path / "out")
    assert not (tmp_path / "out").exists()


# -- emit-c, emit-py --------------------------------------------------------------------------

@pytest.mark.parametrize("board", ["host", "stm32f4"])
def test_emit_c_returns_the_files_it_writes(spec, gains, tmp_path, board, run_cli):
    from twsbgen.app.emit import emit_c
    family = boards.get(board)
    printed = emit_c(spec, gains, family)
    assert printed.out is None and "twsb_controller.c" in printed.names
    written = emit_c(spec, gains, family, out=tmp_path / "app")
    assert written.out == tmp_path / "app"
    on_disk = files_of(tmp_path / "app")
    assert {n: t.encode() for n, t in written.files.items()} == \
        {n: b for n, b in on_disk.items() if not n.startswith(".twsbgen")}
    status, _, err = run_cli("emit-c", ROBOT, "--controller", GAINS, "--board", board,
                             "--out", tmp_path / "cli")
    assert status == 0, err
    assert on_disk == files_of(tmp_path / "cli")


def test_emit_c_never_overwrites_the_users_file(spec, gains, tmp_path):
    from twsbgen.app.emit import emit_c
    family = boards.get("stm32f4")
    user = [name for _, name in family.user_files]
    assert user
    (tmp_path / user[0]).parent.mkdir(parents=True, exist_ok=True)
    emit_c(spec, gains, family, out=tmp_path)
    (tmp_path / user[0]).write_text("mine")
    again = emit_c(spec, gains, family, out=tmp_path)
    assert user[0] not in again.files
    assert (tmp_path / user[0]).read_text() == "mine"


def test_emit_py_reference_matches_the_generated_copy(spec, gains, tmp_path):
    from twsbgen.app.emit import emit_py
    from conftest import ROOT
    result = emit_py(spec, gains, out=tmp_path)
    assert result.names == ["twsb_controller_ref.py"]
    assert (tmp_path / "twsb_controller_ref.py").read_text() == \
        (ROOT / "generated" / "python" / "twsb_controller_ref.py").read_text()


# -- examples copy ----------------------------------------------------------------------------

def test_copy_examples_copies_and_refuses_to_overwrite(tmp_path):
    from twsbgen.app.shipped import copy_examples
    assert copy_examples(["paper_sim", "anpd_gains.toml"], tmp_path) == ["paper_sim.toml",
                                                                        "anpd_gains.toml"]
    assert (tmp_path / "paper_sim.toml").read_text() == ROBOT.read_text()
    with pytest.raises(TwsbError, match="exists .give --force"):
        copy_examples(["paper_sim"], tmp_path)
    with pytest.raises(TwsbError, match="no example named 'nope'"):
        copy_examples(["nope"], tmp_path)
    assert copy_examples(["paper_sim"], tmp_path, force=True) == ["paper_sim.toml"]


# -- simulate ---------------------------------------------------------------------------------

@pytest.mark.slow          # a comparison of two laws, run by app and by the CLI
def test_simulate_writes_what_the_cli_writes_and_returns_the_runs(spec, gains, tmp_path, run_cli):
    import numpy as np
    from twsbgen.app.simulate import SimulateOptions, law_controllers, simulate
    from twsbgen.reports.simulate import summary_lines
    from twsbgen.scenarios import preset
    from twsbgen.simulate import ClosedLoop

    controllers = law_controllers(gains, {"pd": None, "anpd": None})
    scenario = preset("2", duration=1.5, pulse="gravity_23deg")
    result = simulate(spec, controllers, scenario, SimulateOptions(), tmp_path / "app")
    assert result.laws == ["pd", "anpd"] and result.out == tmp_path / "app"
    assert result.controllers["pd"].law == "pd" and result.controllers["pd"].kp1 == gains.kp1
    status, out, err = run_cli("simulate", ROBOT, "--controller", GAINS, "--case", "2",
                               "--duration", "1.5", "--pulse", "gravity_23deg",
                               "--compare", "pd,anpd", "--out", tmp_path / "cli")
    assert status == 0, err
    assert files_of(tmp_path / "app") == files_of(tmp_path / "cli")
    assert out.splitlines()[:-1] == list(summary_lines(result))
    # the runs are the closed loops' own, and what metrics.json says
    direct = ClosedLoop(result.loops["anpd"].model, controllers["anpd"]).simulate(scenario)
    np.testing.assert_array_equal(direct.pitch, result.runs["anpd"].pitch)
    written = json.loads((tmp_path / "app" / "anpd" / "metrics.json").read_text())
    assert written["angle"] == result.runs["anpd"].metrics["angle"]


def test_simulate_of_a_model_and_of_a_description_agree(paper_model, spec, gains):
    import numpy as np
    from twsbgen.app.simulate import simulate
    from twsbgen.scenarios import preset

    scenario = preset("1", duration=1.0)
    a = simulate(paper_model, gains, scenario)
    b = simulate(spec, gains, scenario)
    assert a.out is None and a.laws == ["anpd"]
    np.testing.assert_array_equal(a.runs["anpd"].x, b.runs["anpd"].x)


def test_simulate_reads_a_scenario_file_and_names_it(spec, gains, tmp_path):
    from twsbgen.app.simulate import simulate
    push = tmp_path / "push.toml"
    push.write_text("duration = 1.0\n[disturbance]\namplitude = 0.05\ncentre = 0.5\n")
    result = simulate(spec, gains, push, out=tmp_path / "out")
    assert result.scenario_file == push and result.scenario.duration == 1.0
    data = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert data["scenario"] == "push.toml" and "push.toml" in data["generator"][-1]


@pytest.mark.parametrize("bad, message", [
    (dict(scenario=("noise", 1.0), optimal=True), "noise-free scenarios"),
    (dict(scenario=("1", -1.0)), "scenario duration must be positive"),
    (dict(scenario=("1", 1.0), controllers={}), "no controller"),
])
def test_simulate_refuses_bad_inputs_before_writing(spec, gains, tmp_path, bad, message):
    from twsbgen.app.simulate import SimulateOptions, simulate
    from twsbgen.scenarios import preset
    case, duration = bad["scenario"]
    with pytest.raises(TwsbError, match=message):
        simulate(spec, bad.get("controllers", gains), preset(case, duration=duration),
                 SimulateOptions(optimal=bad.get("optimal", False)), tmp_path / "out")
    assert not (tmp_path / "out").exists()


# -- bound ------------------------------------------------------------------------------------

@pytest.mark.slow          # ipopt twice
def test_bound_returns_what_bound_json_holds(paper_model, gains, tmp_path, run_cli):
    from twsbgen.app.bound import BoundOptions, bound
    from twsbgen.reports.bound import summary_lines
    from twsbgen.scenarios import preset

    result = bound(paper_model, gains, preset("1", duration=0.5), BoundOptions(("anpd",), 20),
                   tmp_path / "app")
    data = json.loads((tmp_path / "app" / "bound.json").read_text())
    # (the JSON keeps 13 significant digits: jsonable.clean)
    assert data["bound"]["objective"] == pytest.approx(result.bound.objective, rel=1e-12)
    assert data["laws"]["anpd"]["objective"] == pytest.approx(result.rows["anpd"]["objective"],
                                                              rel=1e-12)
    assert result.bound.objective <= result.rows["anpd"]["objective"]   # it started from it
    status, out, err = run_cli("bound", ROBOT, "--controller", GAINS, "--duration", "0.5",
                               "--max-iter", "20", "--laws", "anpd", "--out", tmp_path / "cli")
    assert status == 0, err
    cli = json.loads((tmp_path / "cli" / "bound.json").read_text())
    assert cli["bound"]["objective"] == data["bound"]["objective"] and cli["laws"] == data["laws"]
    assert out.splitlines()[1:-1] == list(summary_lines(result))[1:]   # the first has a time


@pytest.mark.parametrize("options, message", [
    (dict(max_iter=0), "--max-iter must be >= 1, got 0"),
    (dict(laws=("pd", "xx")), "--laws: unknown law 'xx'"),
    (dict(laws=()), "--laws: unknown law ''"),
])
def test_bound_options_refuse_bad_values(options, message):
    from twsbgen.app.bound import BoundOptions
    with pytest.raises(TwsbError, match=message):
        BoundOptions(**options)


# -- tune -------------------------------------------------------------------------------------

def _untimed(summary):
    return {k: v for k, v in summary.items() if not k.endswith("_seconds")}


@pytest.mark.slow          # the GA twice
def test_tune_writes_what_the_cli_writes(spec, gains, tmp_path, run_cli):
    from twsbgen.app.tune import TuneOptions, objective_scenarios, tune
    from twsbgen.reports.tune import summary_lines
    from twsbgen.tune import GAConfig

    short = tmp_path / "short.toml"
    short.write_text("duration = 1.0\n")
    scenarios = objective_scenarios([short], spec)
    config = GAConfig(generations=2, population=4, seed=3, cases=("short",), scenarios=scenarios,
                      bounds=gains_bounds(gains))
    result = tune(spec, gains, config, TuneOptions(threads=1), tmp_path / "app")
    assert result.generations == 2 and not result.interrupted
    assert result.best_objective <= result.initial_objective
    status, out, err = run_cli("tune", ROBOT, "--controller", GAINS, "--generations", "2",
                               "--population", "4", "--seed", "3", "--scenario", short,
                               "--threads", "1", "--no-progress", "--out", tmp_path / "cli")
    assert status == 0, err
    app, cli = files_of(tmp_path / "app"), files_of(tmp_path / "cli")
    assert sorted(app) == sorted(cli)
    for name in ("gains.toml", "history.csv"):
        assert app[name] == cli[name], name
    assert _untimed(json.loads(app["summary.json"])) == _untimed(json.loads(cli["summary.json"]))
    tuned = load_controller(tmp_path / "app" / "gains.toml")
    assert tuned.gains == result.gains
    assert out.splitlines()[:2] == list(summary_lines(result))[:2]


def gains_bounds(controller):
    from twsbgen.tune import bounds_with
    return bounds_with((), controller.law)


@pytest.mark.parametrize("options, message", [
    (dict(threads=0), "threads must be at least 1, got 0"),
    (dict(robust=Path("c.toml"), robust_samples=0), "--robust-samples must be at least 1, got 0"),
])
def test_tune_options_refuse_bad_values(options, message):
    from twsbgen.app.tune import TuneOptions
    with pytest.raises(TwsbError, match=message):
        TuneOptions(**options)


def test_tune_refuses_scenarios_with_a_robust_campaign_before_any_work(spec, gains, tmp_path):
    from twsbgen.app.tune import TuneOptions, objective_scenarios, tune
    from twsbgen.tune import GAConfig
    short = tmp_path / "short.toml"
    short.write_text("duration = 1.0\n")
    with pytest.raises(TwsbError, match="do not combine"):
        objective_scenarios([short], spec, robust=tmp_path / "campaign.toml")
    with pytest.raises(TwsbError, match="same name"):
        objective_scenarios([short, short], spec)
    scenarios = objective_scenarios([short], spec)
    config = GAConfig(generations=1, population=3, cases=("short",), scenarios=scenarios)
    with pytest.raises(TwsbError, match="do not combine"):
        tune(spec, gains, config, TuneOptions(robust=tmp_path / "campaign.toml"), tmp_path / "o")
    with pytest.raises(TwsbError, match="population must be at least 2"):
        tune(spec, gains, GAConfig(population=1), out=tmp_path / "o")
    assert not (tmp_path / "o").exists()


# -- analyze ----------------------------------------------------------------------------------

@pytest.mark.slow          # two analyses with a controller: about 10 s each
def test_analyze_writes_what_the_cli_writes(paper_model, gains, tmp_path, run_cli):
    from twsbgen.app.analyze import AnalyzeOptions, analyze
    from twsbgen.commands.analyze import command_line
    from twsbgen.reports.analyze import summary_lines

    cli = tmp_path / "cli"                  # the report prints the command line, --out included
    command = command_line(ROBOT, cli, GAINS, duration=1.0)
    result = analyze(paper_model, gains, AnalyzeOptions(duration=1.0, command=command),
                     tmp_path / "app")
    assert result.own == "anpd_band" and result.own_stable
    data = json.loads((tmp_path / "app" / "analysis.json").read_text())
    assert data["own_loop"] == "anpd_band" and data["own_loop_stable"] is True
    assert data["stable"] == result.stable and data["scenario_duration"] == 1.0
    status, stdout, err = run_cli("analyze", ROBOT, "--controller", GAINS, "--duration", "1",
                                  "--out", cli)
    assert status == 0, err
    assert stdout.splitlines()[:-1] == list(summary_lines(result))
    assert files_of(tmp_path / "app") == files_of(cli)


def test_analyze_without_a_controller_is_the_lqr_alone(paper_model, tmp_path):
    from twsbgen.app.analyze import AnalyzeOptions, analyze
    from twsbgen.analysis.lqr import LQRWeights
    result = analyze(paper_model, None, AnalyzeOptions(duration=0.5, weights=LQRWeights(r=5.0)))
    assert result.own == "lqr" and not result.has_controller and result.weights.r == 5.0


@pytest.mark.parametrize("options, message", [
    (dict(duration=0.0), "--duration must be a positive number of seconds, got 0.0"),
    (dict(duration=float("nan")), "--duration must be a positive number"),
    (dict(roa="grid", roa_laws=("pd", "foo")), "--roa-laws: unknown law 'foo' .choose pd, npd"),
])
def test_analyze_options_refuse_bad_values(options, message):
    from twsbgen.app.analyze import AnalyzeOptions
    from twsbgen.analysis.evidence import RoaOptions
    if options.get("roa") == "grid":
        options["roa"] = RoaOptions((3, 3))
    with pytest.raises(TwsbError, match=message):
        AnalyzeOptions(**options)


def test_analyze_roa_needs_a_controller(paper_model, tmp_path):
    from twsbgen.app.analyze import AnalyzeOptions, analyze
    from twsbgen.analysis.evidence import RoaOptions
    with pytest.raises(TwsbError, match="--roa needs --controller"):
        analyze(paper_model, None, AnalyzeOptions(roa=RoaOptions((3, 3))), tmp_path / "out")
    assert not (tmp_path / "out").exists()


# -- robustness -------------------------------------------------------------------------------

CAMPAIGN = ('samples = 4\nseed = 1\nchunk_size = 2\n[parameters."*"]\nrelative = 0.1\n'
            '[scenarios]\ncases = ["1"]\nduration = 1.0\n')


@pytest.mark.slow
def test_robustness_runs_a_plan_and_resume_completes_it(tmp_path):
    from twsbgen.app.robustness import RobustnessOptions, resume, robustness
    from twsbgen.robustness import make_plan, read_samples_csv
    from twsbgen.reports.robustness import summary_lines

    campaign = tmp_path / "campaign.toml"
    campaign.write_text(CAMPAIGN)
    plan = make_plan(ROBOT, [GAINS], campaign)
    result = robustness(plan, tmp_path / "out", RobustnessOptions(threads=1, progress=False))
    assert result.out == tmp_path / "out" and len(result.table["fallen"]) == 4
    assert result.falls() == {"anpd_gains": (0, 4)}
    assert list(summary_lines(result)) == ["  anpd_gains: 0 of 4 closed loops fell (0.00%, 95% "
                                           "interval 0.00% to 48.99%)"]
    on_disk = read_samples_csv(tmp_path / "out" / "samples.csv")
    assert list(on_disk["fallen"]) == list(result.table["fallen"])
    with pytest.raises(TwsbError, match="already holds a campaign"):
        robustness(plan, tmp_path / "out", RobustnessOptions(threads=1, progress=False))
    again = resume(tmp_path / "out", RobustnessOptions(threads=1, progress=False))
    assert again.plan == plan and again.falls() == result.falls()


@pytest.mark.parametrize("options, message", [
    (dict(scheduler="tcp://x:1"), "--scheduler needs --backend dask"),
    (dict(backend="cloud"), "unknown backend 'cloud'"),
    (dict(threads=0), "threads must be at least 1"),
])
def test_robustness_options_refuse_bad_values(options, message):
    from twsbgen.app.robustness import RobustnessOptions
    with pytest.raises(TwsbError, match=message):
        RobustnessOptions(**options)


def test_resume_of_a_folder_without_a_campaign_is_one_line(tmp_path):
    from twsbgen.app.robustness import resume
    with pytest.raises(TwsbError, match="no campaign to resume"):
        resume(tmp_path / "none")


# -- pil --------------------------------------------------------------------------------------

def test_pil_refuses_a_family_without_a_recipe_and_a_bad_case():
    from twsbgen.app.pil import PilOptions, pil_family
    with pytest.raises(TwsbError, match="--board host has no processor-in-the-loop run"):
        pil_family("host")
    with pytest.raises(TwsbError, match="unknown board 'nope'"):
        pil_family("nope")
    assert pil_family("stm32f4").pil is not None
    with pytest.raises(TwsbError, match="unknown case '3'"):
        PilOptions(case="3")


@pytest.mark.slow
@pytest.mark.qemu
def test_pil_result_is_what_pil_json_says(spec, gains, tmp_path):
    from conftest import require_tool
    from twsbgen.app.pil import PilOptions, pil, pil_family
    from twsbgen.reports.pil import summary_lines
    for tool in ("arm-none-eabi-gcc", "qemu-system-arm", "make"):
        require_tool(tool)
    family = pil_family("stm32f4")
    board = family.description(EXAMPLES / "board_paper_sim.toml")
    result = pil(spec, gains, family, board, PilOptions(duration=0.3), tmp_path)
    data = json.loads((tmp_path / "pil.json").read_text())
    assert data["agree"] is result.agree is True
    assert data["max_command_difference"] == result.run.max_command_difference
    assert data["instructions"]["max"] == int(result.run.pil.cycles.max())
    assert len((tmp_path / "pil.csv").read_text().splitlines()) == len(result.run.pil.t) + 1
    assert next(summary_lines(result)) == "paper_sim, case 1, 0.3 s, paper_sim board"
    # 0.01 s: the polled read ("auto"), no period of latency, and the summary says nothing of it
    assert data["sample_latency_periods"] == 0
    assert not any("background" in line for line in summary_lines(result))
