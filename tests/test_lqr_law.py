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
    # rounded to 10 significant digits (the same gains on every machine's BLAS)
    assert {g: getattr(lqr, g) for g in ("kp1", "kd1", "kp2", "kd2")} == {
        g: float(f"{v:.10g}") for g, v in cascade_gains_from_lqr(paper_model, anpd.period).items()}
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


@pytest.mark.slow     # a whole analyse / animation: test_fast_commands runs the command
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


def _independent_fall_time(gains, clamp=0.3, torque_limit=1.0, fall_limit=0.8, duration=4.0):
    """The printed case 2 under the clamped cascade on paper_sim, rebuilt without twsbgen's
    model, law or loop: the planar equations (both wheels alike, th their angle) written by hand,
    M [th'', a''] = [2 tau + Mc R h sin(a) a'^2, xi + Mc g h sin(a)], RK4 at 1 ms, the law at
    10 ms held (zero-order hold). Returns the time (s) the pitch first exceeds fall_limit."""
    from twsbgen.trajectory import jerk_limited_reference
    M, R, Mc, h, g = 0.3, 0.05, 0.1, 0.12, 9.81
    Mtt, Maa = 4 * M * R ** 2 + Mc * R ** 2, 7 / 3 * Mc * h ** 2

    def f(s, tau, t):
        th, a, thd, ad = s
        xi = 0.4014257 * np.exp(-(t - 3.0) ** 2 / (2 * 0.25 ** 2))     # 0.2516 N m s
        mass = [[Mtt, Mc * R * h * np.cos(a)], [Mc * R * h * np.cos(a), Maa]]
        acc = np.linalg.solve(mass, [2 * tau + Mc * R * h * np.sin(a) * ad ** 2,
                                     xi + Mc * g * h * np.sin(a)])
        return np.array([thd, ad, acc[0], acc[1]])

    period, sub = 0.01, 10
    t = np.arange(int(round(duration / period))) * period
    x_ref, v_ref, _ = jerk_limited_reference(t, 0.5)
    s, dt = np.zeros(4), period / sub
    for n, tn in enumerate(t):
        if abs(s[1]) > fall_limit:
            return tn
        pitch_ref = np.clip(gains["kp1"] * (x_ref[n] - R * s[0]) + gains["kd1"] * (v_ref[n] - R * s[2]),
                            -clamp, clamp)
        u = -(gains["kp2"] * (pitch_ref - s[1]) - gains["kd2"] * s[3])
        tau = float(np.clip(u / 2, -torque_limit, torque_limit))
        for i in range(sub):
            ti = tn + i * dt
            k1 = f(s, tau, ti)
            k2 = f(s + dt / 2 * k1, tau, ti + dt / 2)
            k3 = f(s + dt / 2 * k2, tau, ti + dt / 2)
            k4 = f(s + dt * k3, tau, ti + dt)
            s = s + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return None


def test_an_independent_rebuild_falls_at_the_same_time(paper_model):
    """Issue 25 quoted the clamped LQR cascade as surviving the printed pulse (back in band at
    29.9 s); on this robot with the printed limits it falls at 3.24 s, here and in a rebuild
    that shares none of twsbgen's model, law or loop (docs/controller.md, "The lqr law")."""
    lqr = lqr_controller(paper_model, load_controller(PRINTED))
    gains = {g: getattr(lqr, g) for g in ("kp1", "kd1", "kp2", "kd2")}
    assert _independent_fall_time(gains) == pytest.approx(3.24)


def test_simulate_law_lqr_on_another_laws_file_runs_the_design(run_cli, tmp_path):
    status, out, err = run_cli("simulate", ROBOT, "--controller", ANPD, "--law", "lqr",
                               "--duration", "0.5", "--out", tmp_path / "sim")
    assert status == 0, err
    assert "LQR (clamped cascade)" in out
    status, out, err = run_cli("simulate", ROBOT, "--controller", ANPD, "--compare", "anpd,lqr",
                               "--duration", "0.5", "--out", tmp_path / "compare")
    assert status == 0, err
    table = (tmp_path / "compare" / "comparison.md").read_text()
    assert "| LQR (clamped cascade) | anpd_gains.toml | 0.541977 | 0.315886 | 5.16226 | 0.860283 | 1 | 1 |" in table
