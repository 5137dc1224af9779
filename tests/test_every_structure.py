"""Issue 27: every two-wheeled structure through every command, and what the commands say about
it: the bound on a robot's own position map, limits and units (item 2), tune's files as the loop
it measured (item 3), a pulse the robot cannot survive refused before any run (item 4).

The structures: 3 coordinates with two inputs (paper_sim), 2 coordinates with two inputs
(nxtway_gs) and 2 coordinates with one common input (nxtway_common, the same robot driven by one
voltage)."""

import json
import re

import numpy as np
import pytest

from conftest import EXAMPLE_ROBOTS, EXAMPLES, assert_user_error

STRUCTURES = {
    "3 coordinates": ("paper_sim.toml", "anpd_gains.toml"),
    "2 coordinates, 2 inputs": ("nxtway_gs.toml", "nxtway_gs_gains.toml"),
    "2 coordinates, 1 input": ("nxtway_common.toml", "nxtway_gs_gains.toml"),
    # issue 27 item 10: a hobby robot written in mm, g and V (geared motors from a datasheet)
    "3 coordinates, voltages, in mm g V": ("hobby_12v.toml", "hobby_12v_gains.toml"),
}


def gains_for(robot: str):
    """The example controller of an example robot (the voltage robots have their own:
    ROBOT_gains.toml where one is shipped)."""
    if (EXAMPLES / f"{robot}_gains.toml").exists():
        return EXAMPLES / f"{robot}_gains.toml"
    if robot.startswith("nxtway"):
        return EXAMPLES / "nxtway_gs_gains.toml"
    if robot.startswith("experiment"):
        return EXAMPLES / "experiment_gains.toml"
    return EXAMPLES / "anpd_gains.toml"


def campaign(tmp_path):
    path = tmp_path / "campaign.toml"
    path.write_text('samples = 2\nseed = 1\n[parameters."*"]\nrelative = 0.1\n'
                    '[scenarios]\ncases = ["1"]\nduration = 0.5\n')
    return path


# command -> (its options, a file it writes); tiny horizons and budgets: the command is tested
COMMANDS = {
    "analyze": (lambda tmp: ["--duration", "0.5"], "analysis.json"),
    "analyze --controller": (lambda tmp: ["--duration", "0.5"], "lyapunov.png"),
    "bound": (lambda tmp: ["--duration", "0.2"], "bound.json"),
    "simulate --compare": (lambda tmp: ["--duration", "0.2", "--compare", "anpd,optimal"], "bound.json"),
    "tune": (lambda tmp: ["--generations", "1", "--population", "2", "--case", "1",
                          "--require-margins", "none"], "gains.toml"),
    "robustness": (lambda tmp: ["--campaign", campaign(tmp)], "samples.csv"),
    "emit-c": (lambda tmp: [], "twsb_controller.c"),
    "emit-py": (lambda tmp: [], "twsb_controller_ref.py"),
}
SLOW = {"analyze --controller", "bound", "simulate --compare", "robustness"}
# the fast tier's structure: the one-input robot, the one the commands broke on (the paper robot
# runs every command in tests/test_fast_commands.py)
FAST_STRUCTURE = "2 coordinates, 1 input"


@pytest.mark.parametrize("command", [pytest.param(c, marks=pytest.mark.slow) if c in SLOW else c
                                     for c in COMMANDS])
@pytest.mark.parametrize("structure", [s if s == FAST_STRUCTURE else
                                       pytest.param(s, marks=pytest.mark.slow) for s in STRUCTURES])
def test_every_structure_through_every_command(tmp_path, run_cli, structure, command):
    """Before issue 27 the one-input robot ended analyze --controller, bound and simulate
    --compare ...,optimal in CasADi tracebacks (two wheel commands passed as its one input)."""
    robot, gains = STRUCTURES[structure]
    options, written = COMMANDS[command]
    name = command.split()[0]
    controller = [] if command == "analyze" else ["--controller", EXAMPLES / gains]
    out = tmp_path / "out"
    status, _, err = run_cli(name, EXAMPLES / robot, *controller, *options(tmp_path), "--out", out)
    assert status == 0, err
    assert written in {p.name for p in out.rglob("*")}


# -- item 2: the bound ------------------------------------------------------------------------

def _bound(robot, scenario, laws=("pd", "npd", "anpd")):
    from twsbgen.app.bound import BoundOptions, bound
    from twsbgen.model import derive
    from twsbgen.spec import load_controller, load_robot
    model = derive(load_robot(EXAMPLES / f"{robot}.toml"))
    return bound(model, load_controller(gains_for(robot)), scenario, BoundOptions(laws=laws))


@pytest.mark.slow
@pytest.mark.parametrize("robot", EXAMPLE_ROBOTS)
def test_the_bound_is_at_most_every_laws_objective_on_every_example_robot(robot):
    """A short step of the reference, so that the position term counts: the old bound of a
    2-coordinate robot tracked half the position (C[0, w] written twice with R/2) and came out
    above the laws' own objectives."""
    from twsbgen.simulate import Scenario
    result = _bound(robot, Scenario(case="1", duration=0.4, reference="step", distance=0.02))
    b = result.bound
    assert b.success, b.status
    upright = {law: r for law, r in result.rows.items() if not r["fallen"]}
    assert upright, result.rows
    for law, r in upright.items():
        assert b.objective <= r["objective"] * (1 + 1e-6), (robot, law, b.objective, r)
    # the objective it reports is the one its solution makes, on the robot's own position
    R = result.spec.wheel_radius
    position = R * result.spec.structure.position_map @ b.X[:len(result.spec.coordinates), :-1]
    assert position == pytest.approx(b.position, abs=1e-12)


@pytest.mark.slow
def test_the_bound_equals_a_brute_force_optimum_on_a_tiny_problem():
    """Three samples of the one-input robot from a 0.05 rad lean with a 2 cm step of the
    reference: the objective depends on the two inputs held over the first two periods, so a
    grid of them in +-8 V (the robot's own limit) is the brute-force optimum."""
    from twsbgen.bound import period_map
    from twsbgen.simulate import ClosedLoop, Scenario
    from twsbgen.spec import load_controller
    period = load_controller(gains_for("nxtway_common")).period
    scenario = Scenario(case="1", duration=3 * period, initial_tilt=0.05, reference="step",
                        distance=0.02)
    result = _bound("nxtway_common", scenario, laws=("pd",))
    b = result.bound
    assert b.torque_limit == 8.0 and b.input_unit == "V" and b.U.shape == (1, 3)
    from twsbgen.model import derive
    from twsbgen.spec import load_robot
    model = derive(load_robot(EXAMPLES / "nxtway_common.toml"))
    loop = ClosedLoop(model, load_controller(gains_for("nxtway_common")))
    t, ref, xi, _ = loop.inputs(scenario)
    step = period_map(loop.numeric, loop.substeps, loop.dt)
    grid = np.linspace(-8.0, 8.0, 161)
    u0, u1 = (a.ravel() for a in np.meshgrid(grid, grid))
    count = len(u0)
    x0 = np.tile(loop.initial_carry(scenario)[:4][:, None], (1, count))
    p = np.tile(loop.numeric.p0[:, None], (1, count))
    x1 = np.asarray(step.map(count)(x0, u0[None, :], np.tile(xi[:, :1], (1, count)), p))
    x2 = np.asarray(step.map(count)(x1, u1[None, :], np.tile(xi[:, 1:2], (1, count)), p))
    R = model.spec.wheel_radius
    J = sum((ref[0][k] - R * x[0]) ** 2 + x[1] ** 2 for k, x in enumerate((x0, x1, x2)))
    # the optimum pushes both inputs to the 8 V limit (a 1.0 clamp would give another one);
    # ipopt's interior point stops within its tolerance of that corner
    assert np.argmin(J) == count - 1 and np.abs(b.U[0, :2]) == pytest.approx(8.0, rel=1e-4)
    assert b.objective == pytest.approx(J.min(), rel=1e-5)


@pytest.mark.slow
def test_bound_keeps_the_robots_input_limit_and_prints_its_unit(tmp_path, run_cli):
    """nxtway_gs's inputs take 8 V: the bound clamps there (it clamped at 1.0 before) and says
    so with the unit."""
    out = tmp_path / "out"
    status, stdout, err = run_cli("bound", EXAMPLES / "nxtway_gs.toml", "--controller",
                                  EXAMPLES / "nxtway_gs_gains.toml", "--duration", "0.05",
                                  "--out", out)
    assert status == 0, err
    assert "inputs within ±8 V" in stdout
    data = json.loads((out / "bound.json").read_text())
    assert data["bound"]["torque_limit"] == 8.0 and data["bound"]["input_unit"] == "V"
    assert "each input within ±8 V" in (out / "comparison.md").read_text()


def test_bound_refuses_a_robot_whose_kinetic_energy_can_be_negative(tmp_path, run_cli):
    text = (EXAMPLES / "nxtway_gs.toml").read_text().replace(
        'kinetic = "T_wheels + T_body + T_motors"', 'kinetic = "T_wheels - T_body + T_motors"')
    robot = tmp_path / "negative.toml"
    robot.write_text(text)
    out = tmp_path / "out"
    status, _, err = run_cli("bound", robot, "--controller", EXAMPLES / "nxtway_gs_gains.toml",
                             "--duration", "0.05", "--out", out)
    assert_user_error(status, err, robot, "energy.kinetic", "not positive definite", out)


# -- item 3: tune writes what it measured -----------------------------------------------------

def twelve_volt_robot(tmp_path):
    """examples/experiment.toml with its inputs' 12 V declared as their limit."""
    text = (EXAMPLES / "experiment.toml").read_text()
    text, count = re.subn(r'(U[lr] = \{ unit = "V", )', r'\1limit = 12, ', text)
    assert count == 2
    path = tmp_path / "twelve_volt.toml"
    path.write_text(text)
    return path


def no_torque_limit(tmp_path):
    """examples/experiment_gains.toml without torque_limit (the docs' advice: the robot's own)."""
    text = (EXAMPLES / "experiment_gains.toml").read_text()
    text = re.sub(r"\ntorque_limit = [^\n]*", "", text)
    path = tmp_path / "gains.toml"
    path.write_text(text)
    return path


TUNED = {
    "12 V inputs, case 1": (twelve_volt_robot, no_torque_limit, ("1",), None),
    "one input, cases 1 and 2": (lambda tmp: EXAMPLES / "nxtway_common.toml",
                                 lambda tmp: EXAMPLES / "nxtway_gs_gains.toml", ("1", "2"), 0.05),
    "3 coordinates, case 2": (lambda tmp: EXAMPLES / "paper_sim.toml",
                              lambda tmp: EXAMPLES / "anpd_gains.toml", ("2",), 0.1),
}


@pytest.mark.slow
@pytest.mark.parametrize("setup", list(TUNED))
def test_simulating_the_gains_tune_writes_gives_its_verdicts_and_objective(tmp_path, setup):
    """Before issue 27 a robot whose inputs declare limit = 12 with a gains file that leaves
    torque_limit out was tuned at 12 V and written with torque_limit = 1.0, which falls."""
    from twsbgen.app.tune import TuneOptions, tune
    from twsbgen.simulate import ClosedLoop, Scenario, objective
    from twsbgen.spec import load_controller, load_robot
    from twsbgen.tune import GAConfig
    make_robot, make_gains, cases, amplitude = TUNED[setup]
    spec = load_robot(make_robot(tmp_path))
    config = GAConfig(generations=1, population=3, cases=cases, requirement="none",
                      pulse_amplitude=amplitude)
    out = tmp_path / "tuned"
    result = tune(spec, load_controller(make_gains(tmp_path)), config, TuneOptions(threads=1), out)
    written = load_controller(out / "gains.toml")
    limit = spec.input_limits[0]
    if limit is not None:
        assert written.torque_limit == limit
    assert {f: written.value(f) for f in written.given} == {
        f: result.controller.value(f) for f in written.given}
    summary = json.loads((out / "summary.json").read_text())
    from twsbgen.model import derive
    loop = ClosedLoop(derive(spec), written)
    total = 0.0
    for case in cases:
        run = loop.simulate(Scenario(case=case, pulse_amplitude=amplitude))
        best = summary["cases"]["best"][case]
        assert run.metrics["verdict"] == best["verdict"], case
        assert objective(run) == pytest.approx(best["objective"], rel=1e-9)
        total += objective(run)
    assert total == pytest.approx(summary["best_objective"], rel=1e-9)
    if amplitude is not None:
        assert f"--pulse-amplitude {amplitude!r}" in (out / "gains.toml").read_text()
        assert summary["settings"]["pulse_amplitude"] == amplitude


# -- item 4: a pulse the robot cannot survive --------------------------------------------------

def test_tune_refuses_a_pulse_the_robot_cannot_survive_before_any_run(tmp_path, run_cli, monkeypatch):
    """The printed 0.4014 N m pulse forces the NXTway-GS to 3.55 m/s, where its motors'
    back-EMF alone takes 45.7 V of its 8 V: refused in one line with the numbers, before a
    single run (and not blamed on the gains, as "no gain set is linearly stable" did)."""
    from twsbgen.simulate import ClosedLoop

    def no_runs(*args, **kwargs):
        raise AssertionError("a run was made")
    monkeypatch.setattr(ClosedLoop, "batch", no_runs)
    out = tmp_path / "out"
    status, _, err = run_cli("tune", EXAMPLES / "nxtway_gs.toml", "--controller",
                             EXAMPLES / "nxtway_gs_gains.toml", "--generations", "1",
                             "--population", "2", "--out", out)
    assert status == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert "case 2: printed pulse, 0.4014 N m" in err and "nxtway_gs.toml can survive" in err
    assert "3.553 m/s" in err and "45.69 V of the 8 V limit" in err
    assert "up to 0.0703 N m passes" in err and "--pulse-amplitude" in err
    assert "linearly stable" not in err
    assert not out.exists()


def test_the_pulse_check_passes_what_the_paper_robot_survives_and_names_the_largest(paper_model):
    """The printed pulse on the paper robot (3.4 times its largest gravity torque, held by its
    1 N m wheels) passes; 0.6 N m leaves more unheld than gravity can take, refused with the
    largest peak that passes."""
    from twsbgen.errors import TwsbError
    from twsbgen.simulate import ClosedLoop, Scenario, pulse_bound, require_survivable
    from twsbgen.spec import load_controller
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"))
    require_survivable(loop, Scenario(case="2"))
    require_survivable(loop, Scenario(case="1"))
    assert pulse_bound(loop, Scenario(case="2")).physics.largest_gravity == pytest.approx(0.11772)
    with pytest.raises(TwsbError, match=r"largest gravity torque, 0\.1177 N m; a pulse of up to "
                                        r"0\.487 N m passes"):
        require_survivable(loop, Scenario(case="2", pulse_amplitude=0.6), "tune: case 2")


@pytest.mark.slow
def test_tune_takes_pulse_amplitude_and_scenario_files_as_simulate_does(tmp_path, run_cli):
    push = tmp_path / "push.toml"
    push.write_text('duration = 4.0\n[disturbance]\namplitude = 0.05\ncentre = 1.0\n')
    for option in (["--pulse-amplitude", "0.05", "--case", "2"], ["--scenario", push]):
        out = tmp_path / f"out{len(option)}"
        status, stdout, err = run_cli("tune", EXAMPLES / "nxtway_gs.toml", "--controller",
                                      EXAMPLES / "nxtway_gs_gains.toml", "--generations", "1",
                                      "--population", "2", "--require-margins", "none", *option,
                                      "--out", out)
        assert status == 0, err
        command = next(line for line in (out / "gains.toml").read_text().splitlines()
                       if line.startswith("# command: "))
        for key, value in zip(option[::2], option[1::2]):     # the command gives them back
            assert f"{key} {getattr(value, 'name', value)}" in command, command


# -- item 5: gains on the robot's own inputs ---------------------------------------------------

def _linearisation(robot, period=0.001):
    from twsbgen.analysis.linear import linear_model
    from twsbgen.model import derive
    from twsbgen.spec import load_robot
    model = derive(load_robot(EXAMPLES / f"{robot}.toml"))
    return model, linear_model(model, period)


def test_the_lqr_of_a_one_input_robot_is_the_lqr_on_its_true_input():
    """Before issue 27 the LQR acted on a common command u_c with u = u_c / 2: its gain on the
    voltage was half the printed K, the LQR on the voltage with r multiplied by 4."""
    import control
    from twsbgen.analysis import cascade_gains_from_lqr, cascade_form, discrete_lqr, lqr_design
    from twsbgen.analysis.linear import discretise
    model, lin = _linearisation("nxtway_common")
    q, r = (100.0, 1.0, 10.0, 0.1), 1.0
    true_input = lin.T @ lin.B                       # z' = Ar z + (T B) v, v the one voltage
    K_true, _, _ = control.lqr(lin.Ar, true_input, np.diag(q), r)
    design = lqr_design(lin, q, r)
    assert lin.S @ design.K == pytest.approx(np.asarray(K_true), rel=1e-9)
    assert design.K_inputs == pytest.approx(np.asarray(K_true), rel=1e-9)
    care, gain = design.riccati_residual
    assert care < 1e-6 and gain < 1e-9
    # the discrete design behind the lqr law and tune's seed: the law's two wheel commands are
    # each the voltage, so the cascade's u_c (their sum) is twice the true input's gain
    Ad, Bd = discretise(lin.Ar, true_input, 0.001)
    k_true = -discrete_lqr(Ad, Bd, np.diag(q), np.atleast_2d(r)).ravel()
    gains = cascade_gains_from_lqr(model, 0.001, q, r)
    assert gains == pytest.approx(cascade_form(2 * k_true), rel=1e-9)


def test_two_input_gains_are_reported_per_wheel_and_the_design_is_unchanged():
    """On two inputs r weighs their sum, as it always did (the paper's results stay), and the
    gain on each wheel's input is half of K."""
    import control
    from twsbgen.analysis import lqr_design
    _, lin = _linearisation("nxtway_gs")
    design = lqr_design(lin, (100.0, 1.0, 10.0, 0.1), 1.0)
    K, _, _ = control.lqr(lin.Ar, lin.Br, np.diag((100.0, 1.0, 10.0, 0.1)), 1.0)
    assert np.array_equal(design.K, np.asarray(K))
    assert design.K_inputs.shape == (2, 4)
    assert design.K_inputs == pytest.approx(np.vstack([K, K]) / 2, rel=1e-15)


@pytest.mark.parametrize("robot, first, second", [
    ("nxtway_gs.toml", "vl", "vr"), ("paper_sim.toml", "Ml", "Mr")])
def test_mixed_input_units_are_refused_in_one_line(tmp_path, run_cli, robot, first, second):
    """One input in V and one in N m: the 0.1 N m clamp would have clamped the voltage and the C
    header called both V."""
    text = (EXAMPLES / robot).read_text()
    unit = '"V"' if robot.startswith("nxtway") else '"N m"'
    other = '"N m"' if unit == '"V"' else '"V"'
    text, count = re.subn(rf'({second} = \{{ unit = ){unit}', rf'\g<1>{other}', text)
    assert count == 1
    path = tmp_path / "mixed.toml"
    path.write_text(text)
    out = tmp_path / "out"
    gains = "nxtway_gs_gains.toml" if robot.startswith("nxtway") else "anpd_gains.toml"
    status, _, err = run_cli("emit-c", path, "--controller", EXAMPLES / gains, "--out", out)
    assert_user_error(status, err, path, f"inputs.{second}.unit",
                      f"differs from inputs.{first}'s", out)
