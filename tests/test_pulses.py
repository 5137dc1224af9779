"""Case 2's pulse seen whole (issue 25, item 4): the causal pulse bound equals a simulation of
the unclamped extreme on the plant, and `simulate --sweep-pulse` runs laws on many amplitudes.

The extreme: the plant (the full nonlinear model, CasADi's evaluators, RK4) with its pitch
held exactly by a computed wheel command (the one that zeroes the pitch's acceleration at each
RK4 stage), no law and no clamp: held upright through the pulse, its base ends at the speed
change the bound names; held at the bound's lean from that speed, it stops in the bound's time
over the bound's distance.
"""

import dataclasses
import json
import math

import casadi as ca
import numpy as np
import pytest

from conftest import EXAMPLES
from twsbgen.errors import TwsbError
from twsbgen.numeric import NumericModel
from twsbgen.simulate import (PRINTED_AMPLITUDE, ClosedLoop, Scenario, pulse_at, pulse_bound,
                              pulse_impulse, pulse_physics)
from twsbgen.spec import load_controller

GAINS = EXAMPLES / "anpd_gains.toml"
ROBOT = EXAMPLES / "paper_sim.toml"
STEP = 1e-3          # s: the held simulations' RK4 step


def held_run(model, x0, xi, steps):
    """States (2n x steps+1) and wheel commands (steps) of the plant with its pitch held: at each
    RK4 stage both wheels get the command that zeroes the pitch's acceleration (the dynamics
    are affine in the command); xi (k x steps) is held over each step of STEP s."""
    nm = NumericModel(model)
    s = model.spec.structure
    n, both = nm.n, s.input_map @ np.ones(2)
    x, d = nm.x, nm.xi

    def field(x):
        free = nm.dynamics(x, ca.DM.zeros(nm.m), d, nm.p0)
        per_unit = nm.dynamics(x, ca.DM(both), d, nm.p0) - free
        command = -free[n + s.pitch] / per_unit[n + s.pitch]
        return free + command * per_unit, command
    k1, command = field(x)
    k2, _ = field(x + STEP / 2 * k1)
    k3, _ = field(x + STEP / 2 * k2)
    k4, _ = field(x + STEP * k3)
    step = ca.Function("held", [x, d], [x + STEP / 6 * (k1 + 2 * k2 + 2 * k3 + k4), command])
    run = step.mapaccum("held_run", steps)
    states, commands = run(x0, xi)
    X = np.column_stack([np.asarray(x0, float), np.asarray(states)])
    return X, np.asarray(commands).ravel()


def base_speed(model, X):
    s = model.spec.structure
    return model.spec.wheel_radius * (X[s.n + s.left] + X[s.n + s.right]) / 2


@pytest.fixture(scope="module")
def gains():
    return load_controller(GAINS)


@pytest.mark.parametrize("robot", ["paper_sim", "reaction_torque",
                                   pytest.param("paper_sim_push", marks=pytest.mark.slow)])
def test_the_causal_pulse_bound_equals_a_simulation_of_the_unclamped_extreme(robot, model_of,
                                                                            gains):
    model = model_of(robot)
    scenario, amplitude = Scenario(case="2"), PRINTED_AMPLITUDE
    channel, k = model.pitch_disturbance, len(model.spec.disturbances)
    bound = pulse_physics(model, channel, gains.pitch_ref_limit, gains.torque_limit).bound(
        pulse_impulse(scenario, amplitude), "", scenario.pulse_centre, amplitude, "xi")
    s = model.spec.structure
    n = s.n
    # The speed change: held upright through the pulse, from rest (to 6 s: the pulse at 3 s
    # with width 0.5 is below 1e-30 of its peak by then).
    steps = int(round(6.0 / STEP))
    xi = np.zeros((k, steps))
    xi[channel] = pulse_at(scenario, (np.arange(steps) + 0.5) * STEP, amplitude)
    X, holding = held_run(model, np.zeros(2 * n), xi, steps)
    assert np.max(np.abs(X[s.pitch])) < 1e-9          # held upright
    assert base_speed(model, X)[-1] == pytest.approx(bound.speed_change, rel=1e-6)
    assert np.max(np.abs(holding)) == pytest.approx(abs(bound.hold_command), rel=1e-5)
    # The stop: leaning at the bound's lean, from the speed change to rest.
    stop = bound.stop
    assert abs(stop.lean) == pytest.approx(gains.pitch_ref_limit) and not stop.torque_limited
    x0 = np.zeros(2 * n)
    x0[s.pitch] = stop.lean
    for wheel in {s.left, s.right}:
        x0[n + wheel] = bound.speed_change / model.spec.wheel_radius
    steps = int(math.ceil(1.2 * bound.stop_time / STEP))
    X, commands = held_run(model, x0, np.zeros((k, steps)), steps)
    v = base_speed(model, X)
    i = int(np.argmax(v <= 0))                          # the first sample at rest or beyond
    stopped = (i - 1 + v[i - 1] / (v[i - 1] - v[i])) * STEP     # linear: x'' is constant
    position = model.spec.wheel_radius * (X[s.left] + X[s.right]) / 2
    assert np.max(np.abs(X[s.pitch] - stop.lean)) < 1e-9
    assert stopped == pytest.approx(bound.stop_time, rel=1e-6)
    assert position[i] == pytest.approx(bound.stop_distance, rel=1e-4)   # within one step
    assert np.allclose(commands, stop.command, rtol=1e-6)
    assert abs(stop.command) <= gains.torque_limit


def test_a_torque_limit_shortens_the_lean_and_the_plant_agrees(paper_model, gains):
    """Under a 0.05 N m limit the paper robot cannot hold the 0.3 rad lean (it takes 0.099 N m):
    the bound leans less, to where the command meets the limit, and the plant decelerates as
    the bound says there."""
    physics = pulse_physics(paper_model, 0, gains.pitch_ref_limit, 0.05)
    stop = physics.brake_forward
    assert stop.torque_limited and stop.command == pytest.approx(-0.05, rel=1e-9)
    assert -gains.pitch_ref_limit < stop.lean < 0
    n, s = 3, paper_model.spec.structure
    x0 = np.zeros(2 * n)
    x0[s.pitch] = stop.lean
    x0[n + s.left] = x0[n + s.right] = 1.0 / paper_model.spec.wheel_radius
    X, commands = held_run(paper_model, x0, np.zeros((1, 100)), 100)
    v = base_speed(paper_model, X)
    assert (v[0] - v[-1]) / (100 * STEP) == pytest.approx(stop.deceleration, rel=1e-9)
    assert np.allclose(commands, -0.05, rtol=1e-6)


def test_the_paper_robots_numbers_are_the_pitch_rows(paper_model, gains):
    """Paper robot: M_pitch,x = Mc h, so dv = P / (Mc h); leaning at a with a'' = 0 the pitch row
    Mc h cos(a) v' = Mc g h sin(a) gives v' = g tan(a) (issue 25's 7.2 s and 76 m took
    g sin(a))."""
    p = paper_model.spec.parameter_values
    physics = pulse_physics(paper_model, 0, 0.3, 1.0)
    assert physics.speed_per_impulse == pytest.approx(1 / (p["Mc"] * p["h"]), rel=1e-12)
    assert physics.brake_forward.deceleration == pytest.approx(p["g"] * math.tan(0.3), rel=1e-12)
    bound = physics.bound(pulse_impulse(Scenario(case="2"), 23 * math.pi / 180), "N m", 3.0)
    assert bound.impulse == pytest.approx(0.2516, abs=1e-4)
    assert bound.speed_change == pytest.approx(20.96, abs=0.01)
    assert bound.stop_time == pytest.approx(6.91, abs=0.01)
    assert bound.stop_distance == pytest.approx(72.4, abs=0.1)
    # a pulse the other way brakes leaning the other way
    assert physics.brake_backward.lean == pytest.approx(0.3)


def test_the_impulse_is_the_pulses_integral_over_the_run():
    scenario = Scenario(case="2", duration=3.5, pulse_centre=3.0, pulse_width=0.5)
    t = np.linspace(0, 3.5, 350001)
    samples = pulse_at(scenario, t, 0.4)
    numeric = float(np.sum((samples[1:] + samples[:-1]) / 2) * (t[1] - t[0]))
    assert pulse_impulse(scenario, 0.4) == pytest.approx(numeric, rel=1e-9)
    assert pulse_impulse(Scenario(case="2", disturbance_shape="step"), -0.1) == -math.inf
    assert pulse_bound(None, Scenario(case="1")) is None       # no pulse: no bound


# -- simulate --sweep-pulse ---------------------------------------------------------------

@pytest.mark.parametrize("text, problem", [
    ("0.2:0.1:3", "A1 (0.1) must be greater than A0 (0.2)"),
    ("0:0.1:1", "N must be a whole number >= 2, got 1"),
    ("0:0.1:2.5", "N must be a whole number >= 2, got '2.5'"),
    ("a:0.1:3", "A0 and A1 must be numbers"),
    ("0:0.1", "expected A0:A1:N"),
    ("0:inf:3", "A0 and A1 must be finite numbers"),
])
def test_a_bad_sweep_is_one_line_naming_the_option(run_cli, tmp_path, text, problem):
    status, out, err = run_cli("simulate", ROBOT, "--controller", GAINS, "--case", "2",
                               "--sweep-pulse", text, "--out", tmp_path / "out")
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    assert "--sweep-pulse" in err and problem in err, err
    assert not (tmp_path / "out").exists()


def test_a_sweep_needs_a_pulse(run_cli, tmp_path):
    status, _, err = run_cli("simulate", ROBOT, "--controller", GAINS, "--sweep-pulse", "0:0.1:3",
                             "--duration", "0.5", "--out", tmp_path / "out")
    assert status == 2 and len(err.strip().splitlines()) == 1, err
    assert "--sweep-pulse needs a pulse" in err
    assert not (tmp_path / "out").exists()


def test_the_amplitude_range_parses_and_spaces_evenly():
    from twsbgen.app.simulate import AmplitudeRange
    r = AmplitudeRange.parse("0:0.4:5")
    assert (r.first, r.last, r.count) == (0.0, 0.4, 5)
    assert r.amplitudes == pytest.approx([0, 0.1, 0.2, 0.3, 0.4]) and r.amplitudes[-1] == 0.4
    with pytest.raises(TwsbError, match="whole number"):
        AmplitudeRange(0.0, 1.0, True)


def test_a_small_sweep_writes_its_table_and_plot_and_matches_single_runs(run_cli, tmp_path,
                                                                         gains):
    """N = 3 amplitudes of a pulse at 0.5 s on a 2 s run, two laws: each batch run is the run
    simulate gives for that amplitude alone (verdict and settling time)."""
    scenario = tmp_path / "pulse.toml"
    scenario.write_text("duration = 2.0\n[reference]\nkind = \"none\"\n"
                        "[disturbance]\ncentre = 0.5\namplitude = 0.01\n")
    out = tmp_path / "out"
    status, text, err = run_cli("simulate", ROBOT, "--controller", GAINS, "--scenario", scenario,
                                "--compare", "pd,anpd", "--sweep-pulse", "0:0.02:3",
                                "--out", out)
    assert status == 0, err
    lines = [line for line in text.splitlines() if line.startswith("  pulse ")]
    assert [line.split(":")[0] for line in lines] == ["  pulse 0 N m", "  pulse 0.01 N m",
                                                       "  pulse 0.02 N m"]
    assert "causal pulse bound (no preview)" in text
    md = (out / "pulse_sweep.md").read_text()
    rows = [line for line in md.splitlines() if line.startswith("| 0")]
    assert len(rows) == 3 and "![settling time against pulse amplitude](pulse_sweep.png)" in md
    # PD runs on the ANPD file's gains, and the sweep's table and lines say so
    assert "| PD on ANPD's gains | ANPD |" in md and all("; PD on ANPD's gains " in l for l in lines)
    assert (out / "pulse_sweep.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "## Causal pulse bound (no preview)" in (out / "comparison.md").read_text()
    from twsbgen.scenarios import load_scenario
    from twsbgen.simulate import sweep_pulse
    from twsbgen.spec import load_robot
    base = load_scenario(scenario)
    loops = {law: ClosedLoop.load(load_robot(ROBOT), gains.replace(law=law))    # the CLI's images
             for law in ("pd", "anpd")}
    sweep = sweep_pulse(loops, base, [0.0, 0.01, 0.02])
    for law, loop in loops.items():
        for i, a in enumerate([0.0, 0.01, 0.02]):
            alone = loop.simulate(dataclasses.replace(base, pulse_amplitude=a)).metrics
            assert sweep.runs[law]["verdict"][i] == alone["verdict"], (law, a)
            settle = sweep.runs[law]["settling_time"][i]
            assert (np.isnan(settle) and alone["settling_time"] is None
                    or settle == pytest.approx(alone["settling_time"], abs=1e-9)), (law, a)
    assert [b.impulse for b in sweep.bounds] == pytest.approx(
        [pulse_impulse(base, a) for a in (0.0, 0.01, 0.02)])


# -- case 2 on the reaction-torque robot, and bound's causal line ---------------------------

def test_case_2_on_the_reaction_torque_robot_prints_its_causal_bound(run_cli, tmp_path):
    status, text, err = run_cli("simulate", EXAMPLES / "reaction_torque.toml", "--controller",
                                GAINS, "--case", "2", "--duration", "5", "--out", tmp_path)
    assert status == 0, err
    line = next(line for line in text.splitlines() if "causal pulse bound" in line)
    assert "0.2516 N m s of xi3 forces 3.267 m/s" in line, line


@pytest.mark.slow          # ipopt
def test_bound_prints_the_causal_bound_beside_the_one_with_preview(run_cli, tmp_path):
    status, text, err = run_cli("bound", ROBOT, "--controller", GAINS, "--case", "2",
                                "--duration", "0.5", "--max-iter", "5", "--laws", "anpd",
                                "--out", tmp_path)
    # 5 iterations do not converge: exit 1 with one line, and the files still say so (issue 30)
    assert status == 1 and "ipopt did not converge" in err, err
    assert "with preview of the disturbance" in text and "causal pulse bound (no preview)" in text
    data = json.loads((tmp_path / "bound.json").read_text())
    assert data["causal_pulse_bound"]["speed_per_impulse"] == pytest.approx(1 / 0.012)
    md = (tmp_path / "comparison.md").read_text()
    assert "## Optimal-control bound (with preview" in md and "## Causal pulse bound" in md
