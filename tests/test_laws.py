"""The law registry (issue 24): every law is one record in twsbgen.laws that every command reads.

A law registered by a test alone (a saturated PD, written here and nowhere else) goes through
simulate --compare, tune, analyze, bound, emit-c and emit-py, and its C equals its Python
reference; every registered law is built, emitted and checked the same way; PID keeps a state
that the C, the Python reference and the simulation carry alike.
"""

import numpy as np
import pytest

import harness as verify
from conftest import EXAMPLES, require_tool
from twsbgen import laws
from twsbgen.codegen.render import generate
from twsbgen.controllers import build_law
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller

ROBOT, GAINS = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"
PID = EXAMPLES / "pid_gains.toml"


def saturated_term(cascade, e, gain, c, delta):
    """k clamp(e, +-delta): PD inside the band, a constant push outside."""
    import sympy as sp
    d = cascade.gain(delta)
    return cascade.gain(gain) * sp.Min(sp.Max(e, -d), d)


SPD = laws.Law(name="spd", label="SPD", title="Saturated PD cascade controller",
               colour="tab:cyan", doc="PD terms saturated at +-delta", term=saturated_term)


@pytest.fixture
def spd():
    """The saturated PD registered for one test: the recipe of docs/architecture.md's
    "How to add a control law", followed literally, editing no twsbgen file."""
    laws.register(SPD)
    yield SPD
    laws.unregister(SPD.name)


def _gains(tmp_path, law, text=None):
    path = tmp_path / f"{law}.toml"
    path.write_text((text or GAINS.read_text()).replace('law = "anpd"', f'law = "{law}"'))
    return path


def test_the_registry_is_every_law_and_each_record_is_whole():
    assert list(laws.LAWS)[:4] == ["pd", "npd", "anpd", "pid"]
    labels = [r.label for r in laws.LAWS.values()]
    assert len(set(labels)) == len(labels)
    for name, record in laws.LAWS.items():
        assert record.name == name and record.title and record.doc and record.colour
        assert record.linear in (None, "self", "band")
        assert bool(record.nonlinear) == (record.linear is None)    # a law without one says why
        assert set(record.bounds) == {"kp1", "kd1", "kp2", "kd2"}
    with pytest.raises(Exception, match="registered already"):
        laws.register(laws.Law(name="pd", label="x", title="x", colour="k", doc="x",
                               term=saturated_term))


@pytest.mark.parametrize("law", list(laws.LAWS))
def test_every_law_is_zero_at_rest_and_its_c_equals_its_reference(law, paper_model, tmp_path):
    require_tool("gcc")
    spec = paper_model.spec
    controller = load_controller(GAINS).replace(law=law)
    program = build_law(paper_model, controller)
    at_rest = program.evaluate([0.0] * 6, [0.0] * 3)
    assert at_rest["torque_left"] == at_rest["torque_right"] == 0.0
    result = generate(spec, controller, program)
    assert laws.LAWS[law].title in result.controller["twsb_controller.c"]
    (ta, sa), (tb, sb) = verify.host_against_reference(result, tmp_path / "c", 2000, 3)
    assert len(verify.agree(ta, sa, tb, sb)) == 0


@pytest.mark.slow
def test_a_law_registered_in_a_fixture_runs_through_every_command(spd, run_cli, tmp_path):
    gains = _gains(tmp_path, "spd")
    status, out, err = run_cli("simulate", ROBOT, "--controller", gains, "--compare", "pd,spd",
                               "--duration", "2", "--out", tmp_path / "sim")
    assert status == 0, err
    assert "SPD" in out and "SPD" in (tmp_path / "sim" / "comparison.md").read_text()
    status, out, err = run_cli("tune", ROBOT, "--controller", gains, "--generations", "1",
                               "--population", "4", "--case", "1", "--out", tmp_path / "tune")
    assert status == 0, err
    assert 'law = "spd"' in (tmp_path / "tune" / "gains.toml").read_text()
    status, out, err = run_cli("analyze", ROBOT, "--controller", gains, "--duration", "1",
                               "--out", tmp_path / "analyze")
    assert status == 0, err
    report = (tmp_path / "analyze" / "analysis.md").read_text()
    assert "**SPD** closed loop" in report and "own loop is **SPD**" in report
    status, out, err = run_cli("bound", ROBOT, "--controller", gains, "--laws", "spd",
                               "--duration", "0.3", "--max-iter", "5", "--out", tmp_path / "bound")
    assert status == 0, err
    assert "| SPD" in (tmp_path / "bound" / "comparison.md").read_text()
    status, _, err = run_cli("emit-c", ROBOT, "--controller", gains, "--board", "host",
                             "--out", tmp_path / "c")
    assert status == 0, err
    assert "Saturated PD cascade controller" in (tmp_path / "c" / "twsb_controller.c").read_text()
    status, _, err = run_cli("emit-py", ROBOT, "--controller", gains, "--out", tmp_path / "py")
    assert status == 0, err
    header = (tmp_path / "c" / "twsb_controller.h").read_text()
    assert "unused by the SPD law" in header          # its record prints no powers of |e|


def test_an_unknown_law_is_refused_in_one_line_naming_the_registry(run_cli, tmp_path):
    gains = _gains(tmp_path, "lead")
    status, _, err = run_cli("simulate", ROBOT, "--controller", gains, "--out", tmp_path / "o")
    assert status == 2 and len(err.strip().splitlines()) == 1
    assert "unknown law 'lead'" in err and "pid" in err


def test_a_law_field_of_another_law_is_refused_naming_the_key(tmp_path):
    from twsbgen.errors import SpecError
    path = _gains(tmp_path, "anpd", GAINS.read_text() + "ki1 = 0.1\n")
    with pytest.raises(SpecError, match="ki1.*a field of law pid, not of law anpd"):
        load_controller(path)


def test_pid_keeps_its_integral_in_the_c_the_reference_and_the_simulation(paper_model, tmp_path):
    """A constant push on the pitch (a step disturbance) leaves PD a steady position offset;
    PID's integral removes it, and the host C driving the plant gives the same run as
    ClosedLoop, the state carried alike."""
    require_tool("gcc")
    controller = load_controller(PID)
    loop = ClosedLoop(paper_model, controller)
    assert loop.law_states == 1
    scenario = Scenario(case="1", duration=6.0, initial_tilt=0.05)
    result = loop.simulate(scenario)
    generated = generate(paper_model.spec, controller, loop.law)
    header = generated.controller["twsb_controller.h"]
    assert "float integral1;" in header and "float ki1;" in header
    host = verify.HostController(verify.write_files(generated.controller, tmp_path / "c"),
                                 generated.program.parameter_names)
    run = verify.closed_loop(host, loop, scenario)
    assert np.max(np.abs(run["x"] - result.x)) < 1e-4
    assert np.max(np.abs(run["torque_left"] - result.torque_left)) < 1e-4
    # the reference's state over a sequence of steps: the integral grows with the error
    reference = verify.load_reference(generated.reference["twsb_controller_ref.py"])
    c = reference.Controller()
    first = c.step(dict.fromkeys(reference.MEASUREMENT, 0.0), {"position": 0.1, "velocity": 0.0,
                                                                "acceleration": 0.0})
    second = c.step(dict.fromkeys(reference.MEASUREMENT, 0.0), {"position": 0.1, "velocity": 0.0,
                                                                 "acceleration": 0.0})
    assert second["torque_left"] != first["torque_left"]
    c.init(reference.DEFAULT_PARAMS)
    assert c.step(dict.fromkeys(reference.MEASUREMENT, 0.0), {"position": 0.1, "velocity": 0.0,
                                                              "acceleration": 0.0}) == first


def test_pid_removes_the_offset_a_constant_push_leaves_pd(paper_model):
    """The integral's purpose: a constant torque on the pitch from 1 s on (a step disturbance,
    as a centre of mass off the axis gives) leaves PD a steady position offset; PID removes it."""
    controller = load_controller(PID)
    push = Scenario(case="2", duration=40.0, disturbance_shape="step", pulse_amplitude=0.01,
                    pulse_centre=1.0)
    offsets = {}
    for law in ("pd", "pid"):
        result = ClosedLoop(paper_model, controller.replace(law=law)).simulate(push)
        assert not result.metrics["fallen"]
        offsets[law] = abs(result.x[-1] - result.x_ref[-1])
    assert offsets["pd"] > 0.01 and offsets["pid"] < 0.1 * offsets["pd"], offsets


def test_tune_writes_a_laws_own_fields_and_reads_them_back(run_cli, tmp_path):
    status, out, err = run_cli("tune", ROBOT, "--controller", PID, "--generations", "1",
                               "--population", "4", "--case", "1", "--out", tmp_path / "tune")
    assert status == 0, err
    written = (tmp_path / "tune" / "gains.toml").read_text()
    assert "ki1 = 0.1" in written and "integral_limit = 5.0" in written
    assert "law pid has no linear form" in written
    tuned = load_controller(tmp_path / "tune" / "gains.toml")
    assert tuned.law == "pid" and tuned.extra == load_controller(PID).extra
