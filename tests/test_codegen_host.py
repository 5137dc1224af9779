"""Issue 5 on the host: the generated C compiled with gcc (-std=c99 -Wall -Wextra -Wconversion
-Wdouble-promotion -Werror -ffp-contract=off) and called through ctypes agrees with the
generated Python reference, the reference agrees with the symbolic law and the CasADi law, the
C controller drives the CasADi plant as ClosedLoop.simulate does, and cppcheck, gcc -fanalyzer
and the symbol table find nothing to report."""

import subprocess
from functools import lru_cache

import casadi as ca
import numpy as np
import pytest

from conftest import EXAMPLES, require_tool
import harness as verify
from twsbgen import boards
from twsbgen.codegen.render import generate, generate_c
from twsbgen.controllers import build_law
from twsbgen.model import derive
from twsbgen.numeric import to_casadi
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller, load_robot

TOLERANCE = 1e-5   # |difference| <= TOLERANCE (1 + |torque|)


@lru_cache(maxsize=None)
def case(robot="paper_sim", gains="anpd_gains", **overrides):
    """(spec, controller, law, generated) for a robot and controller file."""
    spec = load_robot(EXAMPLES / f"{robot}.toml")
    controller = load_controller(EXAMPLES / f"{gains}.toml", **overrides)
    law = build_law(derive(spec), controller)
    return spec, controller, law, generate(spec, controller, law)


def host_and_reference(tmp_path, **key):
    require_tool("gcc")
    spec, controller, law, result = case(**key)
    folder = verify.write_files(result.controller, tmp_path / "c")
    host = verify.HostController(folder, result.program.parameter_names)
    reference = verify.load_reference(result.reference["twsb_controller_ref.py"])
    return host, reference


def vectors_for(reference, count=10_000, seed=1):
    params = dict(reference.DEFAULT_PARAMS)
    return np.vstack([verify.edge_vectors(params), verify.random_vectors(count, seed, params)])


def assert_agree(a, b, vectors, tolerance=TOLERANCE):
    (ta, sa), (tb, sb) = a, b
    bad = verify.agree(ta, sa, tb, sb, tolerance)
    assert len(bad) == 0, (f"{len(bad)} of {len(vectors)} disagree; first: vector "
                           f"{vectors[bad[0]]}: {ta[bad[0]]} {sa[bad[0]]} vs {tb[bad[0]]} {sb[bad[0]]}")


def test_host_c_agrees_with_the_reference_bit_for_bit(tmp_path):
    host, reference = host_and_reference(tmp_path)
    vectors = vectors_for(reference)
    assert len(vectors) >= 10_000 + 100
    c_out, py_out = host.run(vectors), verify.run_reference(reference, vectors)
    assert_agree(c_out, py_out, vectors)
    # paper_sim's ANPD needs only + - * / sqrt: float32 in the same order is bit-identical.
    assert np.array_equal(c_out[0], py_out[0]) and np.array_equal(c_out[1], py_out[1])
    # Every guard outcome occurs.
    assert set(np.unique(c_out[1])) >= {0, 1, 2, 4, 6}


def test_the_avrs_multiply_add_is_the_references_split_one(tmp_path):
    """Built with TWSB_SPLIT_MADD (the AVR's arithmetic: twsb_madd the rounded product, then
    the sum), the C equals the reference with SPLIT_MADD bit for bit, and not the fused one:
    the two arithmetics are both exercised and told apart."""
    require_tool("gcc")
    spec, controller, law, result = case()
    folder = verify.write_files(result.controller, tmp_path / "c")
    split = verify.HostController(folder, result.program.parameter_names,
                                  extra_flags=verify.SPLIT_MADD_FLAGS, name="libsplit.so")
    source = result.reference["twsb_controller_ref.py"]
    reference = verify.load_reference(source, split_madd=True)
    vectors = vectors_for(reference, count=4000)
    c_out, py_out = split.run(vectors), verify.run_reference(reference, vectors)
    assert np.array_equal(c_out[0], py_out[0]) and np.array_equal(c_out[1], py_out[1])
    fused = verify.run_reference(verify.load_reference(source), vectors)
    assert not np.array_equal(c_out[0], fused[0])


def test_edge_cases_behave_as_specified(tmp_path):
    host, reference = host_and_reference(tmp_path)
    params = dict(reference.DEFAULT_PARAMS)
    edges = verify.edge_vectors(params)
    torques, status = host.run(edges)
    assert status[0] == 0 and np.all(torques[0] == 0)                       # rest
    fields = verify.MEASUREMENT + verify.REFERENCE
    nonfinite = ~np.isfinite(edges[:, 1:]).all(axis=1)
    assert np.all(status[nonfinite] & verify.STATUS_INVALID_INPUT)
    assert np.all(torques[nonfinite] == 0)
    pitch = edges[:, 1 + fields.index("pitch")]
    at_limit = (np.abs(pitch) == np.float32(params["fall_limit"])) & (edges[:, 0] == 1)
    assert at_limit.sum() == 2 and not np.any(status[at_limit] & verify.STATUS_FALLEN)
    assert np.all(np.abs(torques) <= np.float32(params["torque_limit"]))
    # The latch: past the limit, then rest, NaN, small pitch without reset, then a reset.
    just_past = np.nextafter(np.float32(params["fall_limit"]), np.float32(np.inf))
    first = np.nonzero(pitch == just_past)[0][0]
    assert list(status[first:first + 5]) == [2, 2, 6, 2, 0]


def test_retuned_parameters_reach_c_and_python_alike(tmp_path):
    host, reference = host_and_reference(tmp_path)
    tuned = {"kp2": 3.0, "kd2": 1.5, "delta1": 0.05, "delta2": 0.2, "torque_limit": 0.5,
             "fall_limit": 0.6, "position_scale": 100.0, "angle_scale": 57.29578}
    vectors = verify.random_vectors(3000, 7, dict(reference.DEFAULT_PARAMS, **tuned))
    c_out = host.run(vectors, params=tuned)
    py_out = verify.run_reference(reference, vectors, params=tuned)
    assert_agree(c_out, py_out, vectors)
    assert np.array_equal(c_out[0], py_out[0])
    default = host.run(vectors)
    assert not np.array_equal(default[0], c_out[0])          # the parameters did change the law


@pytest.mark.slow
@pytest.mark.parametrize("key", [
    {"robot": "reaction_torque"},                      # compensation with sinf/cosf
    {"law": "pd"},
    {"law": "npd"},
    {"c2": 1.1},                                       # the paper's exponent: twsb_powf
    {"robot": "experiment", "gains": "experiment_gains"},   # voltage-driven, c1 0.1, c2 0.3
    {"robot": "nxtway_gs", "gains": "nxtway_gs_gains"},     # 3 coordinates, voltages, 8 V limit
])
def test_other_laws_and_robots_agree_with_their_reference(tmp_path, key):
    host, reference = host_and_reference(tmp_path, **key)
    vectors = vectors_for(reference, count=4000, seed=3)
    assert_agree(host.run(vectors), verify.run_reference(reference, vectors), vectors)
    text = case(**key)[3].controller["twsb_controller.c"]
    if key.get("robot") in ("reaction_torque", "experiment"):
        assert "sinf(m->pitch)" in text and "cosf(m->pitch)" in text
    assert ("twsb_powf(" in text) == ("c2" in key or key.get("robot") == "experiment")
    assert "powf(" not in text.replace("twsb_powf(", "")     # never libm's powf


def _law_rows(reference, count, seed):
    """Random vectors on which the law runs (no fall, finite), each from a fresh init."""
    rows = verify.random_vectors(count, seed, dict(reference.DEFAULT_PARAMS),
                                 reset_probability=1.0, fall_probability=0.0)
    torques, status = verify.run_reference(reference, rows)
    keep = (status & (verify.STATUS_FALLEN | verify.STATUS_INVALID_INPUT)) == 0
    return rows[keep], torques[keep]


@pytest.mark.slow
@pytest.mark.parametrize("robot", ["paper_sim", "reaction_torque"])
def test_reference_matches_the_symbolic_law(robot):
    spec, controller, law, result = case(robot=robot)
    reference = verify.load_reference(result.reference["twsb_controller_ref.py"])
    rows, torques = _law_rows(reference, 60, 11)     # law.evaluate is slow: 30-digit SymPy
    limit = reference.DEFAULT_PARAMS["torque_limit"]   # the robot's input limit if the file gives none
    for row, got in zip(rows, torques):
        exact = law.evaluate(list(row[1:7]), list(row[7:10]))
        want = np.clip([exact["torque_left"], exact["torque_right"]], -limit, limit)
        assert np.all(np.abs(got - want) <= TOLERANCE * (1 + np.abs(want))), (row, got, want)


# Not NPD with c1 < 1: k |e|^c1 has unbounded slope at e = 0, so the float32 rounding of a
# small error (x_ref - x cancels) is amplified without bound; ANPD's linear band removes that.
@pytest.mark.slow
@pytest.mark.parametrize("key", [{"robot": "paper_sim"}, {"robot": "reaction_torque"},
                                 {"law": "pd"}, {"c2": 1.1},
                                 # terms of the parameters hoisted into init, sin/cos, 4 powers
                                 {"robot": "experiment", "gains": "experiment_gains"},
                                 {"robot": "nxtway_gs", "gains": "nxtway_gs_gains"}])
def test_reference_matches_the_casadi_law(key):
    spec, controller, law, result = case(**key)
    reference = verify.load_reference(result.reference["twsb_controller_ref.py"])
    rows, torques = _law_rows(reference, 5000, 12)
    m, r = ca.SX.sym("m", 6), ca.SX.sym("r", 3)
    env = dict(zip(law.measurement, [m[i] for i in range(6)]))
    env.update(zip(law.reference, [r[i] for i in range(3)]))
    env.update(zip(law.parameter_symbols, law.parameter_values))
    for s, e in law.derived + law.steps:
        env[s] = to_casadi(e, env)
    limit = reference.DEFAULT_PARAMS["torque_limit"]   # the robot's input limit if the file gives none
    f = ca.Function("law", [m, r], [ca.fmin(ca.fmax(ca.vertcat(
        env[law.output("torque_left")], env[law.output("torque_right")]), -limit), limit)])
    want = np.asarray(f.map(len(rows))(rows[:, 1:7].T, rows[:, 7:10].T)).T
    assert np.all(np.abs(torques - want) <= TOLERANCE * (1 + np.abs(want)))


@pytest.mark.slow
@pytest.mark.parametrize("scenario_case", ["1", "2"])
def test_sil_follows_the_closed_loop(tmp_path, scenario_case):
    require_tool("gcc")
    spec, controller, law, result = case()
    loop = ClosedLoop(derive(spec), controller)
    host = verify.HostController(verify.write_files(result.controller, tmp_path),
                                 result.program.parameter_names)
    # case 2 under the gravity_23deg reading: anpd_gains.toml falls under the printed 0.40 N m
    # pulse, and this test is about the C following the closed loop through a recovery
    scenario = Scenario(case=scenario_case, pulse="gravity_23deg")
    simulated = loop.simulate(scenario)
    sil = verify.closed_loop(host, loop, scenario)
    assert not simulated.metrics["fallen"] and np.all(sil["status"] & 6 == 0)
    assert np.max(np.abs(sil["pitch"] - simulated.pitch)) <= 1e-3
    assert np.max(np.abs(sil["x"] - simulated.x)) <= 1e-3
    assert abs(sil["x"][-1] - 0.5) < 0.02                   # it did move: the 0.5 m profile
    if scenario_case == "2":
        assert np.max(np.abs(sil["pitch"])) > 0.1           # the pulse did push


@pytest.mark.slow
def test_cppcheck_and_gcc_analyzer_report_nothing(tmp_path):
    cppcheck, gcc = require_tool("cppcheck"), require_tool("gcc")
    spec, controller, law, _ = case()
    # the experiment robot's 1 ms period: the IMU read in the background (imu.read "auto")
    for key in ({}, {"robot": "reaction_torque"}, {"law": "pd"},
                {"robot": "experiment", "gains": "experiment_gains"}):
        s, c, lw, _ = case(**key)
        folder = verify.write_files(generate_c(s, c, boards.get("stm32f4"), lw), tmp_path / str(len(key)) /
                                    (key.get("robot", "") + key.get("law", "")))
        proc = subprocess.run([cppcheck, "--enable=all", "--inconclusive", "--inline-suppr",
                               "--std=c99", "--error-exitcode=1", "--suppress=missingIncludeSystem",
                               "--quiet", str(folder)], capture_output=True, text=True)
        assert proc.returncode == 0 and proc.stdout.strip() == "" and proc.stderr.strip() == "", \
            proc.stdout + proc.stderr
        proc = subprocess.run([gcc, "-std=c99", "-O2", "-fanalyzer", "-Wall", "-Wextra", "-Werror",
                               "-c", str(folder / "twsb_controller.c"), "-o",
                               str(folder / "analyzed.o")], capture_output=True, text=True)
        assert proc.returncode == 0 and proc.stderr.strip() == "", proc.stderr


def test_exported_symbols_carry_the_prefix(tmp_path):
    gcc, nm = require_tool("gcc"), require_tool("nm")
    _, _, _, result = case(robot="reaction_torque")
    folder = verify.write_files(result.controller, tmp_path)
    subprocess.run([gcc, *verify.HOST_CFLAGS, "-c", str(folder / "twsb_controller.c"), "-o",
                    str(folder / "c.o")], check=True)
    symbols = subprocess.run([nm, "-g", "--defined-only", str(folder / "c.o")], check=True,
                             capture_output=True, text=True).stdout.split()[2::3]
    assert sorted(symbols) == ["twsb_controller_init", "twsb_controller_step",
                               "twsb_default_params"]


def test_host_board_makefile_builds_a_loadable_library(tmp_path):
    require_tool("gcc")
    require_tool("make")
    spec, controller, law, result = case()
    folder = verify.write_files(generate_c(spec, controller, boards.get("host"), law), tmp_path)
    subprocess.run(["make", "-s", "-C", str(folder)], check=True, capture_output=True)
    import ctypes
    lib = ctypes.CDLL(str(folder / "libtwsb_controller.so"))
    assert lib.twsb_controller_step and lib.twsb_controller_init


@pytest.mark.parametrize("name,value", [("torque_limit", float("nan")), ("fall_limit", float("nan")),
                                        ("torque_limit", 0.0), ("fall_limit", -1.0),
                                        ("kp2", float("inf")), ("kd1", -0.5), ("R", float("nan"))])
def test_init_refuses_invalid_params_and_the_motors_stay_off(tmp_path, name, value):
    """twsb_controller_init checks its params: a NaN limit no longer gives 2.29 N m or never
    cuts the motors; C and the reference report INVALID_PARAMS and give zero torques."""
    host, reference = host_and_reference(tmp_path)
    assert host.init() == 0
    params = host.params({name: value})
    assert host.init(params) == verify.STATUS_INVALID_PARAMS
    tilt = (0.0, 0.0, 0.0, 0.0, 0.3 if name != "fall_limit" else 1.5, 0.0)
    left, right, status = host.step(tilt, (0.0, 0.0, 0.0))
    assert (left, right, status) == (0.0, 0.0, verify.STATUS_INVALID_PARAMS)
    controller = reference.Controller()
    assert controller.init(dict(reference.DEFAULT_PARAMS, **{name: value})) == reference.STATUS_INVALID_PARAMS
    out = controller.step(dict(zip(reference.MEASUREMENT, tilt)), dict.fromkeys(reference.REFERENCE, 0.0))
    assert out == {"torque_left": 0.0, "torque_right": 0.0, "status": reference.STATUS_INVALID_PARAMS}
    assert host.init() == 0 and host.step(tilt, (0.0, 0.0, 0.0))[2] & verify.STATUS_INVALID_PARAMS == 0
