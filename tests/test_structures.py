"""Issue 15, items 1 and 2: every planar two-wheeled structure (3 coordinates with two inputs,
2 coordinates with one or two), and a robot's own input units and limits in every output.

The 2-coordinate robot is the NXTway-GS (examples/nxtway_gs.toml, Yamamoto 2008); its upright
linearisation is checked against the published linear equations written out here with numpy."""

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from conftest import EXAMPLES, assert_user_error
from twsbgen.errors import SpecError
from twsbgen.model import derive
from twsbgen.spec import load_controller, load_robot

NXT = EXAMPLES / "nxtway_gs.toml"
NXT_GAINS = EXAMPLES / "nxtway_gs_gains.toml"


def published_nxtway_linear_model():
    """A (4 x 4), B (4 x 2) on [theta, psi, theta', psi'], [vl, vr] from Yamamoto (2008), eqs.
    3.20-3.23: E q'' + F q' + G q = H v, with the parameter values of its Sec. 3.3."""
    m, R, M, H_body = 0.03, 0.04, 0.6, 0.144
    L = H_body / 2
    Jpsi, Jw, Jm = M * L ** 2 / 3, m * R ** 2 / 2, 1e-5
    Rm, Kb, Kt, n, fm, fw, g = 6.69, 0.468, 0.317, 1.0, 0.0022, 0.0, 9.81
    alpha = n * Kt / Rm
    beta = n * Kt * Kb / Rm + fm
    E = np.array([[(2 * m + M) * R ** 2 + 2 * Jw + 2 * n ** 2 * Jm, M * L * R - 2 * n ** 2 * Jm],
                  [M * L * R - 2 * n ** 2 * Jm, M * L ** 2 + Jpsi + 2 * n ** 2 * Jm]])
    F = 2 * np.array([[beta + fw, -beta], [-beta, beta]])
    G = np.array([[0.0, 0.0], [0.0, -M * g * L]])
    H = alpha * np.array([[1.0, 1.0], [-1.0, -1.0]])
    Einv = np.linalg.inv(E)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Einv @ G, -Einv @ F]])
    B = np.vstack([np.zeros((2, 2)), Einv @ H])
    return A, B


@pytest.fixture(scope="module")
def nxt_model():
    return derive(load_robot(NXT))


def test_nxtway_open_loop_poles_equal_the_published_model(nxt_model):
    from twsbgen.analysis.linear import linear_model
    lin = linear_model(nxt_model, 0.001)
    A, B = published_nxtway_linear_model()
    assert lin.A == pytest.approx(A, abs=1e-6, rel=1e-9)
    assert lin.B == pytest.approx(B, abs=1e-6, rel=1e-9)
    ours, theirs = (np.sort_complex(np.linalg.eigvals(X)) for X in (lin.A, A))
    assert np.max(np.abs(ours - theirs)) < 1e-6
    # one unstable pole (the inverted pendulum), a free wheel-angle pole at 0
    assert sum(p.real > 1e-9 for p in ours) == 1 and min(abs(ours)) < 1e-9
    # the reduction: x = R theta (not R theta / 2), and the two voltages' halves
    assert lin.T[0, 0] == pytest.approx(0.04) and lin.T[1, 2] == pytest.approx(0.04)
    assert lin.Br.ravel() == pytest.approx((lin.T @ B @ [[0.5], [0.5]]).ravel())
    assert lin.reduction_residual < 1e-12


def test_nxtway_structure(nxt_model):
    st = nxt_model.spec.structure
    assert (st.kind, st.left, st.right, st.pitch, st.inputs) == ("mean_wheel", 0, 0, 1, 2)
    assert st.measurement_indices == (0, 0, 2, 2, 1, 3) and not st.has_differential


@pytest.mark.slow
def test_nxtway_balances_in_voltage_within_its_input_limit(nxt_model):
    from twsbgen.simulate import ClosedLoop, Scenario
    loop = ClosedLoop(nxt_model, load_controller(NXT_GAINS))
    names = [s.name for s in loop.law.parameter_symbols]
    assert loop.law.parameter_values[names.index("torque_limit")] == 8.0   # from inputs.vl.limit
    res = loop.simulate(Scenario(case="1", duration=8.0))
    assert res.metrics["verdict"] in ("settled", "in_band"), res.metrics
    assert np.max(np.abs(res.x - res.x_ref)) < 0.05
    assert np.max(np.abs(res.torque_left)) <= 8.0


def common_command_text():
    """The NXTway-GS with one input: the same voltage on both motors."""
    text = NXT.read_text()
    text = re.sub(r'vl = \{[^\n]*\}\nvr = \{[^\n]*\}\n',
                  'v = { unit = "V", limit = 8, description = "voltage on both motors" }\n', text)
    text = text.replace("(vl + vr)", "(2*v)")
    assert "vl" not in text.split("[inputs]")[1].split("[disturbances]")[0]
    return text.replace('name = "nxtway_gs"', 'name = "nxtway_common"')


@pytest.mark.slow
def test_one_common_command_drives_like_two_equal_inputs(tmp_path, nxt_model):
    """A 2-coordinate robot with one input (the mean of the law's two wheel commands) runs the
    same closed loop as the two-input robot, whose law gives both wheels the same command."""
    from twsbgen.analysis.linear import linear_model
    from twsbgen.simulate import ClosedLoop, Scenario
    path = tmp_path / "nxtway_common.toml"
    path.write_text(common_command_text())
    common = derive(load_robot(path))
    assert common.spec.structure.inputs == 1
    gains = load_controller(NXT_GAINS)
    scenario = Scenario(case="2", duration=4.0, pulse_amplitude=0.05)
    a = ClosedLoop(nxt_model, gains).simulate(scenario)
    b = ClosedLoop(common, gains).simulate(scenario)
    assert np.max(np.abs(a.pitch)) > 0.01          # the pulse moves it
    assert np.max(np.abs(a.pitch - b.pitch)) < 1e-9 and np.max(np.abs(a.x - b.x)) < 1e-9
    la, lb = linear_model(nxt_model, 0.001), linear_model(common, 0.001)
    assert lb.S.shape == (1, 1) and la.Br == pytest.approx(lb.Br)


def test_left_wheel_equal_right_wheel_is_refused_through_the_api(nxt_model):
    """One coordinate in both wheel roles would read x = R (theta + theta) / 2 only by luck of the
    reduction; the old code made it R theta / 2. It is refused, pointing to the wheel role."""
    spec = dataclasses.replace(nxt_model.spec, roles={"left_wheel": "theta", "right_wheel": "theta",
                                                      "pitch": "psi", "wheel_radius": "R"})
    with pytest.raises(SpecError, match="role wheel"):
        spec.structure


@pytest.mark.slow
@pytest.mark.parametrize("roles, key, problem", [
    ('left_wheel = "theta"\nright_wheel = "theta"', "roles.right_wheel", "takes the role wheel"),
    ('left_wheel = "theta"\nright_wheel = "psi"\npitch = "psi"', "coordinates",
     "need 3 coordinates and 2 inputs, got 2 and 2"),
])
def test_a_refused_structure_names_file_key_and_what_is_accepted(tmp_path, run_cli, roles, key, problem):
    text = NXT.read_text().replace('wheel = "theta"\npitch = "psi"', roles)
    robot = tmp_path / "bad.toml"
    robot.write_text(text)
    out = tmp_path / "out"
    status, _, err = run_cli("simulate", robot, "--controller", NXT_GAINS, "--out", out)
    assert_user_error(status, err, robot, key, problem, out)


@pytest.mark.slow
def test_three_coordinates_with_the_wheel_role_are_refused_with_the_accepted_structures(tmp_path, run_cli):
    text = (EXAMPLES / "paper_sim.toml").read_text()
    text = re.sub(r'left_wheel = "phi1"\s*\n\s*right_wheel = "phi2"', 'wheel = "phi1"', text)
    assert 'wheel = "phi1"' in text
    robot = tmp_path / "three.toml"
    robot.write_text(text)
    out = tmp_path / "out"
    status, _, err = run_cli("simulate", robot, "--controller", EXAMPLES / "anpd_gains.toml", "--out", out)
    assert_user_error(status, err, robot, "coordinates", "the role wheel needs 2 coordinates", out)
    assert "3 coordinates with roles left_wheel, right_wheel, pitch and 2 inputs" in err


# -- the NXTway-GS through every command (small budgets) ------------------------------------

def small_campaign(tmp_path):
    path = tmp_path / "campaign.toml"
    path.write_text('samples = 3\nseed = 1\n[parameters."*"]\nrelative = 0.1\n'
                    '[scenarios]\ncases = ["1"]\nduration = 2.0\n')
    return path


COMMANDS = {
    "simulate": lambda tmp: ["--case", "2", "--pulse-amplitude", "0.05", "--duration", "8",
                             "--compare", "pd,anpd"],
    "analyze": lambda tmp: ["--duration", "3"],
    # nxtway_gs_gains.toml misses the default margins and a GA of 4 sets finds none that keeps
    # them: the command is what is tested here, so Table 1's ranking (tests/test_requirement.py
    # tests the margins)
    "tune": lambda tmp: ["--generations", "1", "--population", "4", "--case", "1",
                         "--require-margins", "none"],
    "emit-c": lambda tmp: [],
    "emit-py": lambda tmp: [],
    "robustness": lambda tmp: ["--campaign", small_campaign(tmp)],
}


@pytest.mark.slow
@pytest.mark.parametrize("command", list(COMMANDS))
def test_nxtway_runs_through_every_command(tmp_path, run_cli, command):
    out = tmp_path / "out"
    status, stdout, err = run_cli(command, NXT, "--controller", NXT_GAINS, *COMMANDS[command](tmp_path),
                                  "--out", out)
    assert status == 0, err
    written = {p.name for p in out.rglob("*") if p.is_file()}
    expected = {"simulate": {"comparison.md", "metrics.json", "control.png"},
                "analyze": {"analysis.md", "poles.json"}, "tune": {"gains.toml", "summary.json"},
                "emit-c": {"twsb_controller.c", "twsb_controller.h"},
                "emit-py": {"twsb_controller_ref.py"}, "robustness": {"samples.csv", "summary.md"}}
    assert expected[command] <= written, written
    if command == "simulate":
        m = json.loads((out / "anpd" / "metrics.json").read_text())
        assert not m["fallen"] and m["max_abs_pitch"] > 0.01       # the pulse pushed it; it stayed up
    if command == "analyze":
        text = (out / "analysis.md").read_text()
        assert "no heading mode" in text and "heading is not controlled" not in text
        assert "u_c (V in all" in text
        assert json.loads((out / "analysis.json").read_text())


@pytest.mark.slow
def test_nxtway_c_in_the_loop_follows_the_closed_loop(tmp_path, nxt_model):
    """The generated C of the 2-coordinate robot, compiled on the host, driving the CasADi plant
    (both measured wheels read theta, the two commands go to the two voltage inputs)."""
    import harness
    from conftest import require_tool
    from twsbgen.codegen.render import generate
    from twsbgen.simulate import ClosedLoop, Scenario
    require_tool("gcc")
    controller = load_controller(NXT_GAINS)
    loop = ClosedLoop(nxt_model, controller)
    result = generate(nxt_model.spec, controller, loop.law)
    host = harness.HostController(harness.write_files(result.controller, tmp_path / "c"),
                                  result.program.parameter_names)
    scenario = Scenario(case="2", duration=3.0, pulse_amplitude=0.05)
    ours = loop.simulate(scenario)
    sil = harness.closed_loop(host, loop, scenario)
    assert np.max(np.abs(sil["pitch"] - ours.pitch)) < 1e-4
    assert np.max(np.abs(sil["x"] - ours.x)) < 1e-4


# -- item 2: units and limits from the description ------------------------------------------

def test_input_limit_is_the_default_torque_limit_and_a_larger_one_is_refused(tmp_path, run_cli):
    from twsbgen.spec import for_robot
    spec = load_robot(NXT)
    assert spec.inputs[0].limit == 8.0
    c = load_controller(NXT_GAINS)
    assert "torque_limit" not in c.given and for_robot(c, spec).torque_limit == 8.0
    assert for_robot(c.replace(torque_limit=5.0), spec).torque_limit == 5.0  # a lower one is kept
    gains = tmp_path / "too_much.toml"
    gains.write_text(NXT_GAINS.read_text() + "torque_limit = 12.0\n")
    out = tmp_path / "out"
    status, _, err = run_cli("emit-py", NXT, "--controller", gains, "--out", out)
    assert_user_error(status, err, gains, "torque_limit", "above the robot's input limit 8 V", out)
    assert "inputs.vl.limit" in err


@pytest.mark.parametrize("value, problem", [("-1", "must be a positive number"),
                                            ('"x"', "expected a number")])
def test_a_bad_input_limit_names_its_key(tmp_path, run_cli, value, problem):
    robot = tmp_path / "bad.toml"
    robot.write_text(NXT.read_text().replace('vl = { unit = "V", limit = 8,', f'vl = {{ unit = "V", limit = {value},'))
    out = tmp_path / "out"
    status, _, err = run_cli("derive", robot, "--out", out)
    assert_user_error(status, err, robot, "inputs.vl.limit", problem, out)


@pytest.mark.slow
def test_voltage_robot_outputs_say_volts_never_newton_metres_for_the_commands(tmp_path, run_cli, monkeypatch):
    """examples/experiment.toml (voltage inputs): the plots' labels, the reports and the C header
    say V for the commands; "N m" appears only where a quantity is one (the disturbance torque
    xi3, the parameters kt and bv)."""
    import twsbgen.reports.plotting as plotting
    labels = []
    real_save = plotting.save

    def save(fig, path, **kw):
        for ax in fig.axes:
            labels.extend([ax.get_ylabel(), ax.get_xlabel(), ax.get_title()])
        return real_save(fig, path, **kw)
    monkeypatch.setattr(plotting, "save", save)
    import itertools
    import sys

    import twsbgen.reports.painter as painter
    monkeypatch.setattr(painter, "PARALLEL", False)     # the figures drawn here, to be read
    fresh = itertools.count()
    monkeypatch.setattr(painter, "files_key", lambda *a: f"test-{next(fresh)}-{tmp_path.name}")
    for module in list(sys.modules.values()):   # modules that imported save by name already
        if getattr(module, "__name__", "").startswith("twsbgen") and getattr(module, "save", None) is real_save:
            monkeypatch.setattr(module, "save", save)
    robot, gains = EXAMPLES / "experiment.toml", EXAMPLES / "experiment_gains.toml"
    runs = {"simulate": ["--case", "2", "--duration", "4", "--compare", "pd,anpd"],
            "analyze": ["--duration", "2"], "emit-c": ["--board", "host"]}
    for command, args in runs.items():
        status, stdout, err = run_cli(command, robot, "--controller", gains, *args, "--out", tmp_path / command)
        assert status == 0, err
    # axis labels "... command (unit)", not the titles ("...: wheel command (own panels: ...)")
    command_labels = [s for s in labels if "command (" in s and "own panels" not in s]
    assert command_labels and all("(V)" in s and "N m" not in s for s in command_labels), command_labels
    assert all("N m" in s for s in labels if "disturbance xi3" in s)
    # the disturbance xi3 is a torque: its pulse's amplitude is in N m
    allowed = re.compile(r"\b(kt|bv|xi3)\b|N m/A|N m s/rad|pulse, [0-9.]+ N m peak")
    texts = {p: p.read_text() for p in tmp_path.rglob("*") if p.suffix in (".md", ".h", ".c", ".html")}
    assert any(p.name == "twsb_controller.h" for p in texts)
    for path, text in texts.items():
        for line in text.splitlines():
            if "N m" in line or "N^2 m^2" in line:
                assert allowed.search(line), f"{path.name}: {line}"
    header = texts[tmp_path / "emit-c" / "twsb_controller.h"]
    assert re.search(r"torque_limit;.*V \*/", header)
    assert "V^2 s" in (tmp_path / "simulate" / "comparison.md").read_text()
    assert "effort (V² s)" in (tmp_path / "analyze" / "analysis.md").read_text()


def test_the_wheel_radius_is_read_one_way():
    """Issue 24, item 5: the robot spec's wheel_radius (the value) and wheel_radius_in(p) (its
    entry of a parameter vector: the SymPy symbol in spec.p) are the only readers of the role."""
    from twsbgen.numeric import NumericModel
    from twsbgen.spec import robot_summary
    for path in (EXAMPLES / "paper_sim.toml", NXT):
        spec = load_robot(path)
        R = next(p for p in spec.parameters if p.name == spec.roles["wheel_radius"])
        assert spec.wheel_radius == R.value and isinstance(spec.wheel_radius, float)
        assert spec.wheel_radius_in(spec.p) is spec.symbols[R.name]
        assert spec.wheel_radius_in(range(len(spec.parameters))) == spec.parameters.index(R)
        assert robot_summary(path).wheel_radius == R.value       # a summary has no symbols
    nm = NumericModel(derive(load_robot(EXAMPLES / "paper_sim.toml")))
    assert nm.model.spec.wheel_radius_in(nm.p0) == nm.model.spec.wheel_radius
    assert str(nm.model.spec.wheel_radius_in(nm.p)) == "p_1"           # R, the second parameter
    no_role = dataclasses.replace(spec, roles={k: v for k, v in spec.roles.items()
                                               if k != "wheel_radius"})
    for read in (lambda s: s.wheel_radius, lambda s: s.wheel_radius_in(s.p)):
        with pytest.raises(SpecError) as info:
            read(no_role)
        assert info.value.key == "roles" and "wheel_radius" in str(info.value)
    import twsbgen
    package = Path(twsbgen.__file__).parent
    for source in package.rglob("*.py"):
        text = source.read_text()
        if source.relative_to(package).as_posix() != "spec/robot.py":
            assert not re.search(r"roles(\[|\.get\()[\"']wheel_radius", text), source
            assert "wheel_radius_index" not in text, source
