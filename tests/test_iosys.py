"""Issue 30, item 5: the plant and the law as python-control systems (twsbgen.plant,
twsbgen.controller) reproduce simulate's closed loop through ct.interconnect and
ct.input_output_response."""

import numpy as np
import pytest

import twsbgen
from conftest import EXAMPLES
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.simulate.iosys import REFERENCE
from twsbgen.spec import load_controller

ct = pytest.importorskip("control")


def _interconnected(model, c, disturbance=None):
    plant = twsbgen.plant(model, c, disturbance=disturbance)
    law = twsbgen.controller(model, c)
    inputs = [*REFERENCE, *(d.name for d in model.spec.disturbances)]
    outputs = ["position", "pitch", "pitch_ref", *(i.name for i in model.spec.inputs), "fallen"]
    return ct.interconnect([plant, law], inputs=inputs, outputs=outputs), plant, law


def _simulated(loop, scenario):
    """simulate's outputs y (6 x N) before the ground stops a fall, and its inputs."""
    t, ref, xi, noise = loop.inputs(scenario)
    y = loop.run_function(len(t))(loop.initial_carry(scenario), ref, xi, noise,
                                  loop.control_parameters(), loop.p0)
    return t, ref, xi, np.asarray(y)


@pytest.mark.parametrize("gains, scenario", [
    ("anpd_gains.toml", Scenario(case="1", duration=3.0, initial_tilt=0.05)),
    ("pid_gains.toml", Scenario(case="1", duration=3.0)),           # a law with its own state
    pytest.param("anpd_gains.toml", Scenario(case="2", pulse="gravity_23deg", duration=4.0),
                 marks=pytest.mark.slow),     # 10-25 s: the push read at every substep
])
def test_interconnected_plant_and_law_reproduce_simulate(paper_model, gains, scenario):
    """The python-control closed loop gives simulate's position, pitch, pitch reference, both
    commands and fall flag to 1e-6, case 2's push read at every substep as simulate reads it."""
    c = load_controller(EXAMPLES / gains)
    loop = ClosedLoop(paper_model, c)
    t, ref, xi, y = _simulated(loop, scenario)
    push = (lambda times: loop.pulse(scenario, np.atleast_1d(times))) if scenario.case == "2" else None
    system, plant, law = _interconnected(paper_model, c, push)
    x0 = np.zeros(system.nstates)
    x0[plant.find_state("alpha")] = scenario.initial_tilt
    response = ct.input_output_response(system, t, np.vstack([ref, xi[:1]]), x0)
    assert np.max(np.abs(response.outputs - y)) < 1e-6
    assert np.max(np.abs(y[1])) > 0.01                               # it moved


def test_systems_name_their_signals_with_units(paper_model):
    c = load_controller(EXAMPLES / "anpd_gains.toml")
    plant, law = twsbgen.plant(paper_model), twsbgen.controller(paper_model, c)
    assert plant.isctime() and law.dt == c.period and twsbgen.plant(paper_model, c).dt == c.period
    assert plant.state_labels == ["phi1", "phi2", "alpha", "phi1_dot", "phi2_dot", "alpha_dot"]
    assert plant.input_labels == ["Ml", "Mr", "xi3"]
    assert plant.output_labels[-2:] == ["pitch_rate", "position"]
    assert law.input_labels[-3:] == list(REFERENCE) and law.output_labels == ["Ml", "Mr", "pitch_ref", "fallen"]
    assert plant.units["alpha_dot"] == "rad/s" and plant.units["Ml"] == "N m"
    assert plant.units["position"] == "m" and law.units["velocity_ref"] == "m/s"
    # the continuous plant is the model's dynamics; a parameter can be changed by name
    x = np.array([0, 0, 0.1, 0, 0, 0])
    heavier = plant.dynamics(0, x, [0, 0, 0], params={"Mc": 0.2})
    assert heavier[5] != plant.dynamics(0, x, [0, 0, 0])[5] and plant.dynamics(0, x, [0, 0, 0])[5] > 0


def test_the_law_keeps_its_guards(paper_model):
    """The clamp, the fall cut-off (latched in its state) and zero torque on a NaN sample."""
    c = load_controller(EXAMPLES / "anpd_gains.toml")
    law = twsbgen.controller(paper_model, c)
    lean = [0, 0, 0, 0, 0.7, 5.0, 0, 0, 0]              # 0.7 rad, 5 rad/s: the clamp
    assert np.abs(law.output(0, [0], lean)[:2]).max() == pytest.approx(c.torque_limit)
    fallen = [0, 0, 0, 0, 1.0, 0, 0, 0, 0]                          # beyond fall_limit 0.8
    assert list(law.output(0, [0], fallen)[:2]) == [0, 0] and law.output(0, [0], fallen)[3] == 1
    assert law.dynamics(0, [0], fallen)[0] == 1                     # the cut latches
    assert list(law.output(0, [1], lean)[:2]) == [0, 0]
    assert list(law.output(0, [0], [0, 0, 0, 0, np.nan, 0, 0, 0, 0])[:2]) == [0, 0]
