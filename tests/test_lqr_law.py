"""The lqr law (issue 25, item 4): the discrete LQR at the control period run as the clamped PD
cascade with the controller's limits, a causal baseline beside PD, NPD and ANPD.

Its gains are the design's (twsbgen.analysis.lqr_controller); simulate --compare runs it on the
design whatever file the other laws read; tune refuses it in one line; analyze keys its own loop
"lqr_cascade" beside its LQR state feedback "lqr"; emit-c prints the PD cascade with the design.
"""

import numpy as np
import pytest

from conftest import EXAMPLES
from twsbgen.analysis import (LawJacobian, cascade_gains_from_lqr, controller_as, discrete_lqr,
                              linear_feedback, linear_model, lqr_controller)
from twsbgen.spec import load_controller

ROBOT, ANPD = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"
PRINTED = EXAMPLES / "paper_ga_gains.toml"      # the limits of the printed case 2
LQR = EXAMPLES / "lqr_gains.toml"


def test_its_gains_are_the_discrete_design_and_its_linear_form_is_u_minus_K_z(paper_model):
    anpd = load_controller(ANPD)
    lqr = lqr_controller(paper_model, anpd)
    assert lqr.law == "lqr"
    assert {g: getattr(lqr, g) for g in ("kp1", "kd1", "kp2", "kd2")} == pytest.approx(
        cascade_gains_from_lqr(paper_model, anpd.period), rel=1e-15)
    for limit in ("torque_limit", "pitch_ref_limit", "fall_limit", "period", "integration_step"):
        assert getattr(lqr, limit) == getattr(anpd, limit)
    # the cascade is an exact rewriting of the discrete design's u_c = -K z (inside the clamp)
    lin = linear_model(paper_model, lqr.period)
    K = discrete_lqr(lin.Ard, lin.Brd, np.diag([100.0, 1.0, 10.0, 0.1]), np.atleast_2d(10.0))
    fb = linear_feedback(lin, LawJacobian(paper_model, lqr), name="lqr_cascade")
    assert np.max(np.abs(fb.K + K.ravel())) < 1e-9
    # another law's controller run as lqr takes the design; an lqr file runs as it is
    assert controller_as(paper_model, anpd, "lqr") == lqr
    assert controller_as(paper_model, anpd, "pd").kp1 == anpd.kp1
    shipped = load_controller(LQR)
    assert controller_as(paper_model, shipped, "lqr") is shipped
    assert shipped.kp1 == lqr.kp1 and shipped.kd2 == lqr.kd2      # examples/design_gains.py


def test_compare_runs_it_on_the_design_and_it_falls_under_the_printed_pulse(paper_model):
    """simulate's {law: controller} gives lqr the design on the printed limits: under case 2 as
    printed (0.2516 N m s) it falls at 3.24 s, the same run as the PD law with the same gains."""
    from twsbgen.app.simulate import law_controllers, simulate
    from twsbgen.scenarios import preset
    from twsbgen.simulate import ClosedLoop
    printed = load_controller(PRINTED)
    controllers = law_controllers(printed, {"anpd": None, "lqr": None})
    result = simulate(paper_model, controllers, preset("2", duration=4.0))
    assert result.controllers["anpd"].kp1 == printed.kp1
    lqr = result.controllers["lqr"]
    assert lqr.law == "lqr" and lqr.kp2 == pytest.approx(5.162259, rel=1e-6)
    assert lqr.torque_limit == 1.0 and lqr.pitch_ref_limit == 0.3
    run = result.runs["lqr"]
    assert run.metrics["fallen"] and run.metrics["fall_time"] == pytest.approx(3.24)
    pd = ClosedLoop(paper_model, lqr.replace(law="pd")).simulate(preset("2", duration=4.0))
    assert np.array_equal(pd.x, run.x)


def test_tune_refuses_it_in_one_line_naming_what_to_tune(run_cli, tmp_path):
    for args in (("--controller", LQR), ("--controller", ANPD, "--law", "lqr")):
        status, _, err = run_cli("tune", ROBOT, *args, "--generations", "1", "--population", "4",
                                 "--out", tmp_path / "tune")
        assert status == 2 and len(err.strip().splitlines()) == 1, err
        assert "law lqr's gains are the discrete LQR" in err and "tune --law pd" in err
    assert not (tmp_path / "tune").exists()


def test_analyze_keys_its_loop_apart_from_the_state_feedback(paper_model):
    from twsbgen.analysis import analyse
    a = analyse(paper_model, load_controller(LQR), duration=0.5, locus_points=3)
    assert a.own == "lqr_cascade" and set(a.stable) == {"pd", "lqr_cascade", "lqr"}
    assert a.own_stable and not a.shortfalls("lqr_cascade")
    # its own loop is the discrete design's: the same sampled poles as Ad - Bd K
    K = discrete_lqr(a.lin.Ard, a.lin.Brd, np.diag([100.0, 1.0, 10.0, 0.1]), np.atleast_2d(10.0))
    expected = np.sort_complex(np.linalg.eigvals(a.lin.Ard - a.lin.Brd @ K))
    got = np.sort_complex(a.poles["discrete"]["closed_loop"]["lqr_cascade"])
    assert np.max(np.abs(got - expected)) < 1e-9
    # the runs: the law's cascade and the unclamped state feedback, under their own keys
    assert {"lqr_cascade", "lqr"} <= set(a.simulations["1"])


def test_emit_c_prints_the_pd_cascade_with_the_design(paper_model):
    import harness as verify
    from twsbgen.codegen.render import generate
    controller = load_controller(LQR)
    result = generate(paper_model.spec, controller)
    assert "LQR design run as a clamped PD cascade controller" in result.controller["twsb_controller.c"]
    reference = verify.load_reference(result.reference["twsb_controller_ref.py"])
    for gain in ("kp1", "kd1", "kp2", "kd2"):
        assert reference.DEFAULT_PARAMS[gain] == pytest.approx(getattr(controller, gain), rel=1e-7)
