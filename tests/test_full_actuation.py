"""Issue 12 item 1: eq. (41) checked where it applies, on the fully actuated variant of paper_sim."""

import numpy as np
import pytest
import sympy as sp

from conftest import EXAMPLES
from twsbgen import analysis as an
from twsbgen.errors import TwsbError
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller


@pytest.fixture(scope="module")
def controller():
    return load_controller(EXAMPLES / "anpd_gains.toml")


@pytest.fixture(scope="module")
def loop(paper_model, controller):
    return ClosedLoop(paper_model, controller)


@pytest.fixture(scope="module")
def checks(paper_model, controller, loop):
    return an.full_actuation_check(paper_model, controller, loop, duration=5.0)


def test_the_fully_actuated_variant_satisfies_41_along_case_1(checks):
    r = checks["1"]
    assert r["holds"]
    assert r["samples"] == 5001
    assert r["max_Vdot"] <= r["tolerance"] * r["scale"]
    assert r["worst_margin"] <= r["tolerance"] * r["scale"]
    # not vacuous: the run starts away from the reference and V really decreases
    assert r["V_start"] > 0.05
    assert r["V_end"] < 1e-6 * r["V_start"]
    assert r["scale"] > 0.1


def test_along_case_2_v_rises_during_the_pulse_yet_the_xi_form_of_41_holds(checks):
    r = checks["2"]
    assert r["holds"]
    assert r["max_Vdot"] > 1e3 * r["tolerance"] * r["scale"]      # V' > 0 is allowed with Xi
    assert 2.5 < r["max_Vdot_time"] < 3.5                          # ... and happens in the pulse
    assert r["peak_force"][2] > 0.4                                # the pitch input works


@pytest.mark.parametrize("broken", [{"compensate": False}, {"actuated": (0, 1)}],
                         ids=["without the model compensation", "pitch unactuated (tau3 = 0)"])
@pytest.mark.parametrize("case", ["1", "2"])
def test_the_checker_reports_a_violation_when_39_is_broken(paper_model, controller, loop, broken, case):
    variant = an.fully_actuated(paper_model, controller, **broken)
    run = an.fully_actuated_run(variant, loop, Scenario(case=case, duration=5.0, initial_tilt=0.2))
    r = an.check_41(run, case)
    assert not r["holds"]
    assert r["worst_margin"] > 1e4 * r["tolerance"] * r["scale"]
    assert run["Vdot"][run["t"] == r["worst_time"]][0] - run["bound"][run["t"] == r["worst_time"]][0] \
        == pytest.approx(r["worst_margin"])


def test_v_dot_integrates_to_the_change_of_v_along_the_run(paper_model, controller, loop):
    """V' is the derivative of V along the integrated flow (trapezoid rule at 1 ms)."""
    variant = an.fully_actuated(paper_model, controller)
    run = an.fully_actuated_run(variant, loop, Scenario(case="2", duration=5.0, initial_tilt=0.2))
    t, V, Vdot = run["t"], run["V"], run["Vdot"]
    integral = np.concatenate([[0], np.cumsum((Vdot[1:] + Vdot[:-1]) / 2 * np.diff(t))])
    assert np.max(np.abs(V[0] + integral - V)) < 1e-3 * V[0]


def test_the_closed_loop_is_eq_39(paper_model, controller):
    """M e'' + C e' + K_p e + K_d e' = -Xi at random states, references and disturbances, with M,
    C, Xi from SymPy (lambdified with numpy, no CasADi) and the fal terms written out here."""
    model, c = paper_model, controller
    spec = model.spec
    values = {spec.symbols[p.name]: p.value for p in spec.parameters}
    args = list(spec.q) + list(spec.qd) + list(spec.xi)
    M = sp.lambdify(args, model.mass_matrix.subs(values), "numpy")
    C = sp.lambdify(args, model.coriolis_matrix.subs(values), "numpy")
    Xi = sp.lambdify(args, model.disturbance_forces.subs(values), "numpy")
    R = spec.wheel_radius
    variant = an.fully_actuated(model, c)
    p0 = variant.numeric.p0

    def fal(e, k, a, d):
        return np.where(np.abs(e) > d, k * e * np.abs(e) ** (a - 1), k * d ** (a - 1) * e)
    rng = np.random.default_rng(4)
    for _ in range(20):
        x = rng.uniform(-1, 1, 6)
        r = rng.uniform(-1, 1, 3)
        xi = rng.uniform(-1, 1, 1)
        xdot = np.asarray(variant.closed_loop(x, r, xi, p0)[0]).ravel()
        q_des = np.array([r[0] / R, r[0] / R, 0])
        qd_des = np.array([r[1] / R, r[1] / R, 0])
        qdd_des = np.array([r[2] / R, r[2] / R, 0])
        e, e_dot, e_ddot = q_des - x[:3], qd_des - x[3:], qdd_des - xdot[3:]
        kp = np.array([c.kp1, c.kp1, c.kp2])
        kd = np.array([c.kd1, c.kd1, c.kd2])
        at = (*x, *xi)
        residual = (np.asarray(M(*at), float) @ e_ddot + np.asarray(C(*at), float) @ e_dot
                    + fal(e, kp, c.c1, c.delta1) + fal(e_dot, kd, c.c2, c.delta2)
                    + np.asarray(Xi(*at), float).ravel())
        assert np.max(np.abs(residual)) < 1e-12


def test_check_41_finds_the_worst_sample_and_refuses_non_finite_values():
    t = np.arange(5) * 0.1
    run = {"t": t, "Vdot": np.array([0.0, -1.0, -0.5, -2.0, 0.0]),
           "bound": np.array([0.0, -1.0, -0.7, -2.0, 0.0])}
    r = an.check_41(run, "2")
    assert not r["holds"]
    assert r["worst_margin"] == pytest.approx(0.2)
    assert r["worst_time"] == pytest.approx(0.2)
    run["Vdot"][2] = -0.7
    assert an.check_41(run, "2")["holds"]
    run["Vdot"][4] = 0.5                 # V' > 0: allowed by an equal bound in case 2 ...
    run["bound"][4] = 0.5
    assert an.check_41(run, "2")["holds"]
    assert not an.check_41(run, "1")["holds"]    # ... but not in case 1
    run["Vdot"][4] = np.nan
    assert not an.check_41(run, "2")["holds"]


def test_unknown_actuated_coordinate_is_an_error(paper_model, controller):
    with pytest.raises(TwsbError, match="actuated coordinates"):
        an.fully_actuated(paper_model, controller, actuated=(0, 5))


@pytest.mark.slow
def test_a_stiff_variant_gets_a_finer_step_and_still_satisfies_41(model_of):
    """nxtway_gs's gains on its light wheels make the variant stiff (about -5e3 1/s): at the
    controller's step RK4 blows up, which the checker reports as no verdict; the default step
    follows the stiffness and the check holds."""
    model = model_of("nxtway_gs")
    c = load_controller(EXAMPLES / "nxtway_gs_gains.toml")
    loop = ClosedLoop(model, c)
    variant = an.fully_actuated(model, c)
    scenario = Scenario(case="2", duration=1.0, initial_tilt=0.2)
    blown = an.check_41(an.fully_actuated_run(variant, loop, scenario, step=c.integration_step), "2")
    assert not blown["holds"] and blown["diverged_at"] is not None
    run = an.fully_actuated_run(variant, loop, scenario)
    assert run["step"] < c.integration_step
    r = an.check_41(run, "2")
    assert r["holds"] and r["diverged_at"] is None and r["scale"] > 1
