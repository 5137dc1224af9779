"""Issue 6: linearised stability, margins, LQR baseline, Lyapunov conditions and `twsbgen analyze`."""

import json
import math
from pathlib import Path

import numpy as np
import pytest
import sympy as sp

from conftest import EXAMPLES
from twsbgen import analysis as an
from twsbgen.analysis import report as ar
from twsbgen.controllers import build_law
from twsbgen.numeric import NumericModel
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller

GAINS = EXAMPLES / "anpd_gains.toml"


@pytest.fixture(scope="module")
def controller():
    return load_controller(GAINS)


@pytest.fixture(scope="module")
def lin(paper_model, controller):
    return an.linear_model(paper_model, controller.period)


@pytest.fixture(scope="module")
def result(paper_model, controller):
    return an.analyse(paper_model, controller, duration=4.0, locus_points=21)


def _independent_linearisation(model, h=1e-6):
    """A, B by central differences of the SymPy forward dynamics M^-1 (Q - C q' - G), lambdified
    with numpy: no CasADi involved."""
    spec = model.spec
    values = {spec.symbols[p.name]: p.value for p in spec.parameters}
    M = sp.lambdify(spec.q, model.mass_matrix.subs(values), "numpy")
    rhs = (model.generalized_forces - model.coriolis_matrix * sp.Matrix(spec.qd)
           - model.gravity_vector).subs(values)
    F = sp.lambdify([spec.q, spec.qd, spec.u], rhs, "numpy")
    n, m = len(spec.q), len(spec.u)

    def f(x, u):
        q, qd = x[:n], x[n:]
        qdd = np.linalg.solve(np.array(M(*q), float), np.array(F(q, qd, u), float).ravel())
        return np.concatenate([qd, qdd])

    A = np.zeros((2 * n, 2 * n))
    B = np.zeros((2 * n, m))
    x0, u0 = np.zeros(2 * n), np.zeros(m)
    for i in range(2 * n):
        dx = np.zeros(2 * n)
        dx[i] = h
        A[:, i] = (f(x0 + dx, u0) - f(x0 - dx, u0)) / (2 * h)
    for j in range(m):
        du = np.zeros(m)
        du[j] = h
        B[:, j] = (f(x0, u0 + du) - f(x0, u0 - du)) / (2 * h)
    return A, B


def _sorted(p):
    return np.array(sorted(np.asarray(p, complex), key=lambda z: (round(z.real, 6), round(z.imag, 6))))


# --- linearisation ---------------------------------------------------------------------------

def test_open_loop_poles_equal_an_independent_linearisation(paper_model, lin):
    A_ind, B_ind = _independent_linearisation(paper_model)
    np.testing.assert_allclose(lin.A, A_ind, atol=1e-6)
    np.testing.assert_allclose(lin.B, B_ind, atol=1e-6)
    np.testing.assert_allclose(_sorted(np.linalg.eigvals(lin.A)), _sorted(np.linalg.eigvals(A_ind)),
                               atol=1e-6)
    # The pendulum pair +-sqrt(a33) is there, the rest are the free integrators.
    poles = _sorted(np.linalg.eigvals(lin.A))
    assert poles[-1].real == pytest.approx(math.sqrt(A_ind[5, 2]), rel=1e-9)
    assert np.sum(np.abs(poles) < 1e-9) == 4


@pytest.mark.slow
def test_exact_jacobians_agree_with_python_control_linearize(lin):
    err_A, err_B = lin.finite_difference_error
    assert err_A < 1e-5 and err_B < 1e-5
    assert lin.reduction_residual < 1e-12


def test_discrete_matrices_equal_scipy_zero_order_hold(lin):
    import scipy.linalg   # here, not at collection time: scipy.signal costs a second
    import scipy.signal
    for A, B, Ad, Bd in ((lin.A, lin.B, lin.Ad, lin.Bd), (lin.Ar, lin.Br, lin.Ard, lin.Brd)):
        C, D = np.eye(len(A)), np.zeros((len(A), B.shape[1]))
        Ad_s, Bd_s, *_ = scipy.signal.cont2discrete((A, B, C, D), lin.period, method="zoh")
        np.testing.assert_allclose(Ad, Ad_s, rtol=1e-12, atol=1e-14)
        np.testing.assert_allclose(Bd, Bd_s, rtol=1e-12, atol=1e-14)
        # and the definition: expm of [[A, B], [0, 0]] T
        n, m = B.shape
        E = scipy.linalg.expm(np.block([[A, B], [np.zeros((m, n + m))]]) * lin.period)
        np.testing.assert_allclose(Ad, E[:n, :n], atol=1e-12)
        np.testing.assert_allclose(Bd, E[:n, n:], atol=1e-12)


def test_discretise_and_discrete_lqr_give_python_controls_bits(lin):
    """discretise and discrete_lqr stand in for python-control's c2d and dlqr (whose import
    costs `tune` 2 s): on the robot and on random systems, stable or not, the same bits."""
    import control
    rng = np.random.default_rng(4)
    systems = [(lin.A, lin.B), (lin.Ar, lin.Br)] + [
        (rng.normal(size=(n, n)) * rng.choice([0.1, 3.0]), rng.normal(size=(n, m)))
        for n, m in ((2, 1), (4, 1), (5, 2), (6, 2))]
    for A, B in systems:
        sysd = control.c2d(control.ss(A, B, np.eye(len(A)), np.zeros((len(A), B.shape[1]))),
                           lin.period, "zoh")
        Ad, Bd = an.discretise(A, B, lin.period)
        assert np.array_equal(Ad, sysd.A) and np.array_equal(Bd, sysd.B)
        Q = np.diag(rng.uniform(0.1, 100.0, len(A)))
        R = np.diag(rng.uniform(0.1, 10.0, B.shape[1]))
        try:
            K, _, _ = control.dlqr(Ad, Bd, Q, R)
        except Exception:       # not stabilisable: both refuse
            with pytest.raises(Exception):
                an.discrete_lqr(Ad, Bd, Q, R)
            continue
        assert np.array_equal(an.discrete_lqr(Ad, Bd, Q, R), K)


@pytest.mark.slow
def test_tune_never_imports_python_control(tmp_path):
    """tune's set-up (band stability, the LQR seed) runs without python-control (2 s to import)."""
    import subprocess
    import sys
    code = ("import sys\n"
            "from twsbgen.model import derive\nfrom twsbgen.spec import load_robot, load_controller\n"
            "from twsbgen.tune import GAConfig, tune\n"
            f"m = derive(load_robot({str(EXAMPLES / 'paper_sim.toml')!r}))\n"
            f"c = load_controller({str(EXAMPLES / 'anpd_gains.toml')!r})\n"
            "r = tune(m, c, GAConfig(generations=1, population=4, cases=('1',)))\n"
            "assert r.seeded is not None\n"
            "print('control' in sys.modules, 'scipy.signal' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "False"], out.stdout + out.stderr


def test_state_space_objects(lin):
    full = lin.state_space()
    assert full.state_labels == lin.state_names and full.input_labels == ["Ml", "Mr"]
    sampled = lin.state_space(reduced=True, discrete=True)
    assert sampled.dt == lin.period and sampled.state_labels == list(an.REDUCED_STATES)
    np.testing.assert_array_equal(sampled.A, lin.Ard)
    np.testing.assert_array_equal(sampled.B, lin.Brd)


def test_the_common_command_leaves_the_differential_mode_uncontrollable(lin):
    ctrb = an.controllability(lin)
    assert ctrb["full"]["rank"] == 6 and ctrb["full"]["uncontrollable"] == []
    assert ctrb["common"]["rank"] == 4
    assert ctrb["common"]["uncontrollable"] == ["phi1 - phi2", "phi1_dot - phi2_dot"]
    assert ctrb["reduced"]["rank"] == 4


@pytest.mark.slow
def test_controllability_survives_widely_spread_modes(model_of):
    """The voltage-driven robot has modes from 0 to -290 1/s: the explicit controllability matrix
    spans 15 decades there, the Krylov basis does not. Cross-checked by the PBH test."""
    lin = an.linear_model(model_of("experiment"), 0.001)
    ctrb = an.controllability(lin)
    assert (ctrb["full"]["rank"], ctrb["common"]["rank"], ctrb["reduced"]["rank"]) == (6, 4, 4)
    for lam in np.linalg.eigvals(lin.A):
        pbh = np.hstack([lam * np.eye(6) - lin.A, lin.B])
        assert np.linalg.matrix_rank(pbh, tol=1e-9 * np.linalg.norm(pbh, 2)) == 6
    assert ctrb["common"]["uncontrollable"] == ["phi1 - phi2", "phi1_dot - phi2_dot"]


def test_no_rest_state_near_upright_is_a_clear_error(tmp_path, run_cli):
    """A body resting 1.37 rad from upright (its centre of mass 0.6 m ahead of the axle) has no
    trim to linearise at (a 0.1 rad offset is linearised at its trim: tests/test_trim.py)."""
    text = (EXAMPLES / "paper_sim.toml").read_text()
    tilted = text.replace('V  = "2*M*g*R + Mc*g*(h*cos(alpha) + R)"',
                          'V  = "2*M*g*R + Mc*g*(h*cos(alpha) - 0.6*sin(alpha) + R)"')
    assert tilted != text
    robot = tmp_path / "tilted.toml"
    robot.write_text(tilted)
    out = tmp_path / "out"
    status, stdout, stderr = run_cli("analyze", robot, "--controller", GAINS, "--out", out)
    assert status == 2
    assert stderr.count("\n") == 1 and "no rest state near upright" in stderr
    assert "tilted.toml" in stderr and "energy.potential" in stderr
    assert not out.exists() or not any(out.iterdir())


# --- closed loops --------------------------------------------------------------------------

def _pd_gain(c):
    """The cascade's linear form written by hand: u = so (kp2 kp1 sx x + kp2 kd1 sx v + kp2 sa pitch
    + kd2 sa pitch_rate) (controllers.py's module docstring)."""
    so, sx, sa = c.output_scale, c.position_scale, c.angle_scale
    return so * np.array([[c.kp2 * c.kp1 * sx, c.kp2 * c.kd1 * sx, c.kp2 * sa, c.kd2 * sa]])


@pytest.mark.slow
def test_pd_closed_loop_poles_equal_eig_of_a_minus_bk(result, lin, controller, paper_model):
    K = _pd_gain(controller)        # u = K z, i.e. A - B (-K)
    np.testing.assert_allclose(result.feedback["pd"].K, K, rtol=1e-12)
    np.testing.assert_allclose(_sorted(result.poles["closed_loop"]["pd"]),
                               _sorted(np.linalg.eigvals(lin.Ar + lin.Br @ K)), atol=1e-9)
    np.testing.assert_allclose(_sorted(result.poles["discrete"]["closed_loop"]["pd"]),
                               _sorted(np.linalg.eigvals(lin.Ard + lin.Brd @ K)), atol=1e-12)
    # On the full state each wheel gets half, and the heading loop's turn, taken from the left
    # wheel and given to the right: turn = -(kh delta + kdh delta'), delta = (phi_r - phi_l)/2
    n = lin.n
    il, ir, _ = lin.slots
    h = build_law(paper_model, controller.replace(law="pd")).heading
    turn = np.zeros((1, 2 * n))
    turn[0, [il, ir, n + il, n + ir]] = [h.kp / 2, -h.kp / 2, h.kd / 2, -h.kd / 2]
    K_full = 0.5 * np.vstack([K, K]) @ lin.T + np.vstack([-turn, turn])
    full = _sorted(np.linalg.eigvals(lin.A + lin.B @ K_full))
    np.testing.assert_allclose(_sorted(result.poles["closed_loop_full"]["pd"]), full, atol=1e-6)
    assert np.sum(np.isclose(full, -h.bandwidth, atol=1e-5)) == 2     # its double pole


def test_linear_form_respects_units_and_output_scale(tmp_path, paper_model, lin):
    path = tmp_path / "units.toml"
    path.write_text(GAINS.read_text().replace('law = "anpd"', 'law = "pd"')
                    + '\n[units]\nposition = "cm"\nangle = "deg"\noutput = 0.25\n')
    c = load_controller(path)
    assert (c.position_scale, c.angle_scale, c.output_scale) == (100.0, 180 / math.pi, 0.25)
    fb = an.linear_feedback(lin, an.LawJacobian(paper_model, c))
    np.testing.assert_allclose(fb.K, _pd_gain(c), rtol=1e-12)
    np.testing.assert_allclose(fb.K, fb.inner + fb.inner_ref * fb.outer, rtol=1e-12)
    # the heading loop alone acts on the differential mode, in the robot's units (no scale):
    # tau_l - tau_r = -2 turn = kh (phi_r - phi_l) + kdh (phi_r' - phi_l')
    heading = build_law(paper_model, c).heading
    assert fb.differential == pytest.approx(max(heading.kp, heading.kd), rel=1e-9)
    assert fb.residual < 1e-12


def test_anpd_band_linearisation_is_pd_with_band_gains(result, paper_model, lin, controller):
    band = an.band_gains(controller)
    for key, (_, cexp, delta) in an.CHANNELS.items():
        expected = getattr(controller, key) * getattr(controller, delta) ** (getattr(controller, cexp) - 1)
        assert band[key] == pytest.approx(expected)
    pd_band = an.linear_feedback(lin, an.LawJacobian(paper_model, controller.replace(law="pd", **band)))
    anpd = result.feedback["anpd_band"]
    np.testing.assert_allclose(anpd.K_full, pd_band.K_full, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(anpd.K, _pd_gain(controller.replace(**band)), rtol=1e-12)
    assert result.band_check < 1e-12
    # ... and not with the raw gains k (the band changes them: a test that can fail).
    assert np.max(np.abs(result.feedback["pd"].K - anpd.K)) > 0.1


def test_lqr_gain_solves_the_riccati_equation_and_sets_the_poles(result, lin):
    import scipy.linalg
    d = result.lqr
    P = scipy.linalg.solve_continuous_are(lin.Ar, lin.Br, d.Q, d.R)
    np.testing.assert_allclose(d.P, P, rtol=1e-8)
    np.testing.assert_allclose(d.K, np.linalg.solve(d.R, lin.Br.T @ P), rtol=1e-8)
    care, gain = d.riccati_residual
    assert care < 1e-8 and gain < 1e-10
    np.testing.assert_allclose(_sorted(result.poles["closed_loop"]["lqr"]),
                               _sorted(np.linalg.eigvals(lin.Ar - lin.Br @ d.K)), atol=1e-9)
    np.testing.assert_allclose(_sorted(result.poles["discrete"]["closed_loop"]["lqr"]),
                               _sorted(np.linalg.eigvals(lin.Ard - lin.Brd @ d.K)), atol=1e-12)


def test_lqr_with_the_integral_of_position(lin):
    import scipy.linalg
    d = an.lqr_design(lin, (100, 1, 10, 0.1, 50), 10, integral=True)
    assert d.states[-1] == "int_x" and d.K.shape == (1, 5)
    P = scipy.linalg.solve_continuous_are(d.A, d.B, d.Q, d.R)
    np.testing.assert_allclose(d.K, np.linalg.solve(d.R, d.B.T @ P), rtol=1e-8)
    assert an.is_stable(np.linalg.eigvals(d.A - d.B @ d.K))
    assert an.is_stable(np.linalg.eigvals(d.Ad - d.Bd @ d.K), discrete=True)
    with pytest.raises(an.TwsbError, match="expected 5 values"):
        an.lqr_design(lin, (1, 2, 3), 1, integral=True)


def test_linear_forms_predict_the_simulated_loops_for_small_tilts(paper_model, lin, controller, result):
    """The derived K, its sign and the sampled closed loop are what ClosedLoop actually runs."""
    tilt = 1e-4
    scenario = Scenario(case="1", duration=1.0, reference="none", initial_tilt=tilt)
    loops = {"anpd_band": (ClosedLoop(paper_model, controller),
                           lin.Ard + lin.Brd @ result.feedback["anpd_band"].K),
             "lqr": (an.state_feedback_loop(paper_model, controller, result.lqr.K),
                     lin.Ard - lin.Brd @ result.lqr.K)}
    for name, (loop, Acl) in loops.items():
        res = loop.simulate(scenario)
        z = np.array([0.0, 0.0, tilt, 0.0])
        predicted = []
        for _ in range(len(res.t)):
            predicted.append(z[2])
            z = Acl @ z
        np.testing.assert_allclose(res.pitch, predicted, atol=2e-3 * tilt, err_msg=name)


def _radius_set_by_set(stability, gains):
    """BandStability.radius as it was: linear_feedback and eigvals one gain set at a time."""
    cp = stability.jac.cp(**{k: v for k, v in gains.items() if k in stability.jac.names})
    _, Acd = an.closed_loop_matrices(stability.lin, an.linear_feedback(stability.lin, stability.jac, cp))
    return float(np.max(np.abs(np.linalg.eigvals(Acd))))


def test_band_stability_of_a_law_without_a_linear_form_is_nan(paper_model):
    # NPD has no linearisation at e = 0: no radius (no PD reading of its gains stands in)
    stability = an.BandStability(paper_model, load_controller(EXAMPLES / "tuned_npd.toml"))
    assert stability.loop is None and np.isnan(stability.radius([{"kp1": 1.0}])).all()


@pytest.mark.parametrize("name", ["anpd_gains.toml", "tuned_pd.toml", "tuned_anpd.toml"])
def test_band_stability_radius_of_a_batch_equals_each_sets_radius(paper_model, name):
    c = load_controller(EXAMPLES / name)
    stability = an.BandStability(paper_model, c)
    genes = ("kp1", "kd1", "kp2", "kd2")
    rng = np.random.default_rng(14)
    start = np.array([getattr(c, g) for g in genes])
    rows = [start, *rng.uniform(0, [100, 200, 30, 30], (12, 4)), *start * rng.uniform(0.3, 3, (12, 4))]
    # the band edge: bisect between the starting (stable) gains and unstable ones to radius ~1
    each = lambda row: _radius_set_by_set(stability, dict(zip(genes, row)))
    lo, hi = start, next(r for r in rows if each(r) > 1)
    assert each(lo) < 1
    for _ in range(40):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if each(mid) < 1 else (lo, mid)
    rows += [lo, hi]
    expected = np.array([each(r) for r in rows])
    assert (expected < 1).any() and (expected > 1).any() and abs(expected[-1] - 1) < 1e-6
    radius = stability.radius(np.array(rows), genes)
    np.testing.assert_allclose(radius, expected, rtol=1e-12, atol=0)
    assert stability.radius([dict(zip(genes, rows[-2]))])[0] == pytest.approx(expected[-2], rel=1e-12)
    assert stability.radius([]).shape == (0,)

# --- margins -------------------------------------------------------------------------------

def test_gain_range_is_the_edge_of_stability(result, lin):
    for L in an.cascade_loops(lin, result.feedback["anpd_band"], discrete=True):
        k_min, k_max = an.gain_range(L)
        assert L.stable_with_gain(1.0)
        if k_min > 0:
            assert L.stable_with_gain(k_min * 1.001) and not L.stable_with_gain(k_min * 0.999)
        if math.isfinite(k_max):
            assert L.stable_with_gain(k_max * 0.999) and not L.stable_with_gain(k_max * 1.001)


def test_margins_cross_check_each_other(result):
    for name, loops in result.margins.items():
        for m in loops:
            assert m["nyquist"]["Z"] == 0, (name, m["loop"])
            fr, rng = m["frequency"], m["gain_range"]
            # the eigenvalue range and the grid's phase crossovers give the same gain margins
            assert an.float_from_json(fr["gm_low"]) == pytest.approx(an.float_from_json(rng["k_min"]), rel=1e-3, abs=1e-9)
            assert an.float_from_json(fr["gm_high"]) == pytest.approx(an.float_from_json(rng["k_max"]), rel=1e-3)
            # the disk margin is conservative: its gains and phase are inside the loop's margins
            # (to the resolution of its frequency grid, 4000 points)
            lo, hi = (an.float_from_json(v) for v in m["disk"]["gain_interval"])
            assert lo >= an.float_from_json(rng["k_min"]) * (1 - 1e-3) and hi <= an.float_from_json(rng["k_max"]) * (1 + 1e-3)
            assert an.float_from_json(m["disk"]["pm_deg"]) <= an.float_from_json(fr["pm_deg"]) * (1 + 1e-3)


@pytest.mark.parametrize("gain", [1.0, 0.3, 3.0])
def test_disk_margins_are_python_controls(result, lin, gain):
    """margins.disk_margins (the whole grid at once) against control.disk_margins (point by
    point) on every cascade loop, sampled and continuous, and with the loop gain scaled so that
    some closed loops are unstable: on analyze's whole grid at gain 1, on every 10th of its
    frequencies at the others (python-control's point-by-point response, 0.05 s a loop, is the
    test's cost; the formulas are per frequency)."""
    import control
    loops = [L for fb in result.feedback.values() if fb is not None
             for d in (False, True) for L in an.cascade_loops(lin, fb, d)]
    assert len(loops) >= 12
    for L in loops:
        L = an.Loop(L.name, L.where, L.A, L.B, gain * L.C, L.period)
        omega = an.disk_omega(L)[::1 if gain == 1 else 10]
        want = control.disk_margins(L.system(), omega, skew=0.0)
        np.testing.assert_allclose(an.disk_margins(L, omega), [float(v) for v in want],
                                   rtol=1e-9, err_msg=f"{L.name}, period {L.period}, gain {gain}")


def test_lqr_has_the_textbook_margins_at_the_plant_input(result):
    cont = next(m for m in result.margins["lqr"] if not m["discrete"])
    assert an.float_from_json(cont["frequency"]["pm_deg"]) >= 60
    assert an.float_from_json(cont["gain_range"]["k_min"]) <= 0.5 and cont["gain_range"]["k_max"] == "inf"


# --- the ANPD locus ------------------------------------------------------------------------

def test_locus_starts_at_the_band_loop(result):
    band = _sorted(result.poles["closed_loop"]["anpd_band"])
    for name, sweep in result.locus.items():
        np.testing.assert_allclose(_sorted(sweep["poles"][0]), band, atol=1e-9, err_msg=name)
        if name != "joint":
            _, cexp, delta = an.CHANNELS[name]
            k, c, d = (getattr(result.controller, x) for x in (name, cexp, delta))
            np.testing.assert_allclose(sweep["gains"], k * sweep["magnitudes"] ** (c - 1))
            assert sweep["magnitudes"][0] == d
            assert sweep["magnitudes"][-1] == pytest.approx(max(d, result.max_errors[sweep["error"]]))


# --- Lyapunov ------------------------------------------------------------------------------

def test_class_k_conditions_hold_for_the_given_numbers_and_can_fail():
    checks = an.class_k_conditions(0.5, 0.1, 0.1714)
    assert len(checks) == 8 and all(h for _, h, _ in checks)
    failing = dict((s, h) for s, h, _ in an.class_k_conditions(-0.5, 0.1, 0.1714))
    assert not failing["c strictly increasing on |e| > delta1"]
    assert not failing["c(|e|) -> oo as |e| -> oo (class K-infinity)"]


@pytest.mark.parametrize("law", ["pd", "npd", "anpd"])
def test_potential_is_the_integral_of_the_gain(law):
    import casadi as ca
    from scipy.integrate import quad
    k, c, delta = 1.7, 0.5, 0.1
    e = ca.SX.sym("e")
    P = ca.Function("P", [e], [an.potential_closed_form(e, k, c, delta, law)])

    def gain(mu):
        a = abs(mu)
        if law == "pd":
            return k
        if law == "npd" or a > delta:
            return k * a ** (c - 1)
        return k * delta ** (c - 1)
    for value in (-0.7, -0.1, -0.03, 0.05, 0.1, 0.25, 2.0):
        expected, _ = quad(lambda mu: gain(mu) * mu, 0, value, points=[delta, -delta] if law == "anpd" else None)
        assert float(P(value)) == pytest.approx(expected, rel=1e-9, abs=1e-14)


def test_v_dot_is_the_derivative_of_v_along_the_flow(paper_model, controller):
    nm = NumericModel(paper_model)
    f = an.lyapunov_function(paper_model, controller, nm)
    loop = ClosedLoop(paper_model, controller)
    res, X, ref, xi_t = an.simulate_states(loop, Scenario(case="2", duration=4.0))
    h = 1e-6
    for i in (50, 150, 290, 310, 350):
        x, u = X[i], np.array([res.torque_left[i], res.torque_right[i]])
        r = np.array([ref[0][i], ref[1][i], res.pitch_ref[i]])
        V, Vdot, _, _ = (float(v) for v in f(x, r, ref[2][i], u, xi_t[i], nm.p0))
        rdot = np.array([ref[1][i], ref[2][i], 0.0])
        forward = nm.rk4(x, u, xi_t[i], nm.p0, h)
        backward = nm.rk4(x, u, xi_t[i], nm.p0, -h)
        V_f = float(f(forward, r + h * rdot, ref[2][i], u, xi_t[i], nm.p0)[0])
        V_b = float(f(backward, r - h * rdot, ref[2][i], u, xi_t[i], nm.p0)[0])
        assert Vdot == pytest.approx((V_f - V_b) / (2 * h), rel=1e-5, abs=1e-10)
    # the simulated state is the state the Result reports
    np.testing.assert_allclose(X[:, 2], res.pitch, rtol=0, atol=0)


def test_lyapunov_summary_counts_and_times():
    t = np.arange(10) * 0.1
    trace = {"V": np.array([0, 1, 2, 2, 1, 0, 0, 1, 0, 0.0]),
             "Vdot": np.array([1, 1, 0, -1, -1, 0, 1, -1, 0, 0.0])}
    s = an.lyapunov_summary(trace, t, 0.1, np.zeros(10, bool))
    assert s["positive"] == 3 and s["share_positive"] == pytest.approx(0.3)
    assert s["intervals"] == [(0.0, pytest.approx(0.2)), (pytest.approx(0.6), pytest.approx(0.7))]
    fallen = np.zeros(10, bool)
    fallen[6:] = True
    assert an.lyapunov_summary(trace, t, 0.1, fallen)["positive"] == 2


def test_v_dot_is_positive_on_part_of_the_cascade_runs(result):
    """V' > 0 on part of both cascade runs: described, since (39) assumes full actuation (ERRATA 9)."""
    for case in ("1", "2"):
        s = result.lyapunov[case]["summary"]
        assert 0 < s["share_positive"] < 1
        assert s["V0"] == pytest.approx(0, abs=1e-15)


def test_a_stable_regulation_run_inside_the_band_also_has_v_dot_positive_at_some_samples(
        paper_model, lin, controller):
    """What the report's "shares" paragraph says: ANPD regulating from a 5 mrad tilt never leaves
    its band (so it is the stable band loop), V decays by 35 orders, yet V' > 0 at some samples.
    So the cascade's shares of V' > 0 are no evidence against stability."""
    loop = ClosedLoop(paper_model, controller)
    res, X, ref, xi_t = an.simulate_states(
        loop, Scenario(case="1", reference="none", initial_tilt=0.005, duration=10.0))
    errors = an.channel_errors(controller, lin, X, ref, res.pitch_ref)
    assert max(np.max(np.abs(errors[k])) for k in ("e1", "e2")) < controller.delta1
    assert max(np.max(np.abs(errors[k])) for k in ("e1_dot", "e2_dot")) < controller.delta2
    f = an.lyapunov_function(paper_model, controller, loop.numeric)
    s = an.lyapunov_summary(an.lyapunov_trace(f, res, X, ref, xi_t, loop.numeric.p0), res.t,
                            controller.period, res.fallen)
    assert 0 < s["share_positive"] < 0.05
    assert s["V_end"] < 1e-30 * s["V0"]


def test_report_checks_41_on_the_fully_actuated_variant_and_only_describes_the_cascade(result):
    """(41) holds on the variant (analysis.json, the report's table); on the cascade the report
    says the paper's V is not a Lyapunov function of it, and never calls the shares a violation."""
    full = ar.analysis_dict(result)["full_actuation"]
    assert set(full) == {"1", "2"}
    assert all(r["holds"] and r["samples"] > 1000 for r in full.values())
    md = ar.analysis_doc(result).markdown()
    section = md[md.index("### Eq. (41) where it applies"):md.index("### What holds")]
    assert section.count("| yes |") == 2
    assert "not a Lyapunov function of the under-actuated cascade" in md
    assert "neither a refutation nor a proof" in md
    for wording in ("violates 41", "does not hold for this robot", "not hold}}} on this robot"):
        assert wording not in md


def test_report_says_when_41_fails_on_the_variant(result):
    """A failed check is a finding (bold capitals in Markdown, issue 30), not a silent pass."""
    import dataclasses
    broken = {k: dict(v, holds=False) for k, v in result.full_actuation.items()}
    md = ar.analysis_doc(dataclasses.replace(result, full_actuation=broken)).markdown()
    assert "**FAILS**" in md and "color{red}" not in md
    section = md[md.index("### Eq. (41) where it applies"):md.index("### What holds")]
    assert "| yes |" not in section
    blown = {k: dict(v, holds=False, diverged_at=0.5) for k, v in result.full_actuation.items()}
    md = ar.analysis_doc(dataclasses.replace(result, full_actuation=blown)).markdown()
    assert "**NOT BE CHECKED**" in md
    assert "**DIVERGED, NO VERDICT** at 0.500 s" in md


# --- the command ---------------------------------------------------------------------------

@pytest.mark.slow
def test_cli_writes_linear_poles_and_report(tmp_path, run_cli):
    import scipy.signal
    out = tmp_path / "an"
    status, stdout, stderr = run_cli("analyze", EXAMPLES / "paper_sim.toml", "--controller", GAINS,
                                     "--duration", "3", "--out", out)
    assert status == 0, stderr
    for name in ("analysis.md", "analysis.html", "analysis.json", "linear.json", "poles.json",
                 "poles.png", "simulations.png", "lyapunov.png"):
        assert (out / name).is_file(), name
    linear = json.loads((out / "linear.json").read_text())
    assert linear["state_names"] == ["phi1", "phi2", "alpha", "phi1_dot", "phi2_dot", "alpha_dot"]
    assert linear["input_names"] == ["Ml", "Mr"]
    A, B = np.array(linear["A"]), np.array(linear["B"])
    Ad, Bd = np.array(linear["Ad"]), np.array(linear["Bd"])
    Ad_s, Bd_s, *_ = scipy.signal.cont2discrete((A, B, np.eye(6), np.zeros((6, 2))), 0.01, method="zoh")
    np.testing.assert_allclose(Ad, Ad_s, rtol=1e-8, atol=1e-10)
    np.testing.assert_allclose(Bd, Bd_s, rtol=1e-8, atol=1e-10)
    poles = json.loads((out / "poles.json").read_text())
    assert set(poles["closed_loop"]) == {"pd", "anpd_band", "lqr"}
    assert set(poles["discrete"]["closed_loop"]) == {"pd", "anpd_band", "lqr"}
    assert all(len(p) == 2 for p in poles["open_loop"])
    # The PD poles in the file are those of A - B K with K from the gains and linear.json.
    c = load_controller(GAINS)
    K = _pd_gain(c)
    red = linear["reduced"]
    expected = _sorted(np.linalg.eigvals(np.array(red["A"]) + np.array(red["B"]) @ K))
    got = _sorted([complex(*p) for p in poles["closed_loop"]["pd"]])
    np.testing.assert_allclose(got, expected, rtol=1e-8)
    report = (out / "analysis.md").read_text()
    assert "stability, not asymptotic stability" in report and "ERRATA 10" in report
    assert "full actuation" in report and "ERRATA 9" in report
    assert "not controllable by the common command" in report
    assert "<strong class=\"bad\">" in (out / "analysis.html").read_text()   # the V' > 0 finding


@pytest.mark.slow
def test_unstable_gains_are_a_finding_and_fail_require_stable(tmp_path, run_cli):
    gains = tmp_path / "weak.toml"
    gains.write_text('law = "pd"\nkp1 = 0.5\nkd1 = 0.3\nkp2 = 0.1\nkd2 = 0.05\nc1 = 1.0\nc2 = 1.0\n'
                     'period = 0.01\n')
    robot = EXAMPLES / "paper_sim.toml"
    out = tmp_path / "report"
    status, stdout, stderr = run_cli("analyze", robot, "--controller", gains, "--duration", "1",
                                     "--out", out)
    assert status == 0 and "UNSTABLE" in stdout
    report = (out / "analysis.md").read_text()
    assert "**UNSTABLE**" in report and "\\color" not in report
    assert json.loads((out / "poles.json").read_text())["stable"]["pd"]["continuous"] is False
    status, stdout, stderr = run_cli("analyze", robot, "--controller", gains, "--duration", "1",
                                     "--require-stable", "--out", tmp_path / "again")
    assert status == 1
    assert "not stable" in stderr
    assert (tmp_path / "again" / "analysis.md").is_file()     # the report is still written
    # The example ANPD gains are stable: --require-stable passes.
    status, _, stderr = run_cli("analyze", robot, "--controller", GAINS, "--duration", "1",
                                "--require-stable", "--out", tmp_path / "good")
    assert status == 0, stderr


@pytest.mark.slow
def test_lqr_only_and_weight_options(tmp_path, run_cli):
    weights = tmp_path / "w.toml"
    weights.write_text("q = [10, 1, 100, 1, 5]\nr = 1\nintegral = true\n")
    out = tmp_path / "lqr"
    # the integral state's mode is slow by these weights (tau 1.4 s): a looser time constant
    status, _, stderr = run_cli("analyze", EXAMPLES / "paper_sim.toml", "--lqr-weights", weights,
                                "--lqr-r", "2", "--duration", "1", "--require-stable",
                                "--require-margins", "tau=2", "--out", out)
    assert status == 0, stderr
    poles = json.loads((out / "poles.json").read_text())
    assert poles["closed_loop"]["pd"] is None and len(poles["closed_loop"]["lqr"]) == 5
    data = json.loads((out / "analysis.json").read_text())
    assert data["lqr"]["weights"] == {"q": [10.0, 1.0, 100.0, 1.0, 5.0], "r": 2.0, "integral": True}
    status, _, stderr = run_cli("analyze", EXAMPLES / "paper_sim.toml", "--lqr-q", "1,x,3,4",
                                "--out", tmp_path / "bad")
    assert status == 2 and "--lqr-q" in stderr
    status, _, stderr = run_cli("analyze", EXAMPLES / "paper_sim.toml", "--lqr-q", "1,2,3",
                                "--out", tmp_path / "bad")
    assert status == 2 and "expected 4 values" in stderr


# python-control's stability_margins on these loops (a double integrator: poles at s = 0, z = 1)
# finds crossings that are rounding noise, different on each machine (AVX2 / AVX-512): they are
# reported in analysis.json, flagged "spurious" by the other three methods, and not compared.
PLATFORM_FRAGILE = {"generator", "stability_margins", "spurious"}


def _numbers_close(a, b, path=""):
    if isinstance(a, dict):
        assert set(a) == set(b), path
        for k in a:
            if k not in PLATFORM_FRAGILE:
                _numbers_close(a[k], b[k], f"{path}.{k}")
    elif isinstance(a, list):
        assert len(a) == len(b), path
        for i, (x, y) in enumerate(zip(a, b)):
            _numbers_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert a == pytest.approx(b, rel=1e-6, abs=1e-9), path
    else:
        assert a == b, path


def test_committed_example_report_is_fresh(result):
    """docs/example-analysis/ holds the numbers of the current code. To update it, run
    twsbgen analyze examples/paper_sim.toml --controller examples/anpd_gains.toml --out docs/example-analysis"""
    folder = EXAMPLES.parent / "docs" / "example-analysis"
    for name, fresh in (("linear.json", ar.linear_dict(result)), ("poles.json", ar.poles_dict(result))):
        committed = json.loads((folder / name).read_text())
        _numbers_close(json.loads(ar.to_json(fresh)), committed, name)
    for name in ("analysis.md", "analysis.html", "analysis.json", "poles.png", "simulations.png",
                 "lyapunov.png"):
        assert (folder / name).is_file(), name


@pytest.mark.slow
def test_committed_example_report_is_what_analyze_writes_now(run_cli, tmp_path, monkeypatch):
    """The whole report, not only its linear model: a change of the simulations, the Lyapunov
    section or the wording must come with a regenerated docs/example-analysis/ (it once went
    stale for a whole issue while linear.json and poles.json stayed right). Numbers to 1e-6, the
    text exactly but for the command line it quotes."""
    folder = Path("docs") / "example-analysis"
    monkeypatch.chdir(EXAMPLES.parent)
    out = tmp_path / "fresh"
    status, _, err = run_cli("analyze", "examples/paper_sim.toml", "--controller",
                             "examples/anpd_gains.toml", "--out", out)
    assert status == 0, err
    _numbers_close(json.loads((out / "analysis.json").read_text()),
                   json.loads((folder / "analysis.json").read_text()), "analysis.json")
    for name in ("analysis.md", "analysis.html"):
        fresh = (out / name).read_text().replace(str(out), str(folder))
        assert fresh == (folder / name).read_text(), (
            f"{name} is stale; regenerate with: twsbgen analyze examples/paper_sim.toml "
            "--controller examples/anpd_gains.toml --out docs/example-analysis")


@pytest.mark.slow
def test_robot_without_disturbance_is_analysed_on_case_1(tmp_path, run_cli):
    """Case 2 needs a disturbance input; a robot without one still gets its report (case 1)."""
    text = (EXAMPLES / "paper_sim.toml").read_text()
    text = text.replace('disturbances = ["0", "0", "xi3"]    # (18) with Xi = [0, 0, Xi3]\n', "")
    text = text.replace('[disturbances]\nxi3 = { unit = "N m", description = '
                        '"external generalized force on the pitch coordinate (Case 2)" }\n', "")
    robot = tmp_path / "no_push.toml"
    robot.write_text(text)
    status, out, err = run_cli("analyze", robot, "--controller", EXAMPLES / "anpd_gains.toml",
                               "--out", tmp_path / "out")
    assert status == 0, err
    report = json.loads((tmp_path / "out" / "analysis.json").read_text())
    assert "xi3" not in text and "case 1" in out and "case 2" not in out
    assert report


# -- issue 11: the committed tuned gains and the demo ---------------------------------------

TUNED_FILES = ["tuned_gains.toml", "tuned_gains_c2_1p5.toml", "tuned_pd.toml", "tuned_npd.toml",
               "tuned_anpd.toml"]


@pytest.mark.slow
@pytest.mark.parametrize("name", TUNED_FILES)
def test_committed_tuned_gains_pass_require_stable(run_cli, tmp_path, name):
    """Stable with the default margins (issue 25); NPD has no linear form, so --require-stable
    cannot pass it and says why."""
    status, out, err = run_cli("analyze", EXAMPLES / "paper_sim.toml", "--controller",
                               EXAMPLES / name, "--duration", "0.5", "--require-stable",
                               "--out", tmp_path)
    if name == "tuned_npd.toml":
        assert status == 1 and "no linearisation at e = 0" in err
    else:
        assert status == 0, err + out
        assert "stable with margins" in out


@pytest.mark.slow
def test_demo_compares_one_gain_file_per_law_and_analyses_the_same(run_cli, tmp_path):
    import re
    makefile = (EXAMPLES.parent / "Makefile").read_text()
    tuned = re.search(r"^TUNED := (.*)$", makefile, re.M).group(1)
    files = dict(item.split("=") for item in tuned.split(","))
    assert files == {law: f"examples/tuned_{law}.toml" for law in ("pd", "npd", "anpd")}
    assert makefile.count("--compare $(TUNED)") == 1
    assert "--controller examples/tuned_$$law.toml" in makefile      # analyze: the same files
    compare = ",".join(f"{law}={EXAMPLES.parent / path}" for law, path in files.items())
    status, out, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller",
                               EXAMPLES / "tuned_anpd.toml", "--case", "1", "--duration", "1",
                               "--compare", compare, "--out", tmp_path)
    assert status == 0, err
    table = (tmp_path / "comparison.md").read_text()
    for law in ("pd", "npd", "anpd"):
        ran = json.loads((tmp_path / law / "metrics.json").read_text())
        assert ran["gains"] == f"tuned_{law}.toml" and ran["law"] == law
        assert f"tuned_{law}.toml" in table


# -- issue 30: what a user sees ------------------------------------------------------------

def test_analyze_runs_never_pass_the_ground(result, paper_model):
    """analyze's simulated runs (the LQR's fell to 340 rad before issue 30) stop at the ground
    pitch, and a fallen run's figures are its upright part's."""
    ground = paper_model.spec.ground_pitch
    for case, runs in result.simulations.items():
        for law, run in runs.items():
            assert np.max(np.abs(run.pitch)) <= ground, (case, law)
            if run.metrics["fallen"]:
                assert run.metrics["max_abs_pitch"] <= result.controller.fall_limit, (case, law)


def test_a_loop_is_named_with_the_gains_it_runs(result):
    """analyze of an ANPD file names its PD loop "PD on ANPD's gains" in the lines and the
    report (it printed "pd UNSTABLE"), and a finding in bold capitals, no LaTeX colour."""
    from twsbgen.reports.analyze import summary_lines
    assert an.loop_label("pd", "anpd") == "PD on ANPD's gains" and an.loop_label("pd", "pd") == "PD"
    assert an.loop_label("anpd_band", "anpd") == "ANPD (band)" and an.loop_label("lqr", "anpd") == "LQR"
    lines = list(summary_lines(result))
    assert any(line.strip().startswith("PD on ANPD's gains ") for line in lines), lines
    md = ar.analysis_doc(result).markdown()
    assert "**PD on ANPD's gains** closed loop" in md
    assert "\\color" not in md and "textbf" not in md


def test_simulations_get_own_panels_when_one_law_dwarfs_the_others(result, tmp_path):
    """simulations.png gives each law of a case its own row (simulate's rule,
    reports.plotting.own_panels) when one's pitch or position error dwarfs another's."""
    import dataclasses

    from PIL import Image
    from twsbgen.analysis.report import plots
    calm = result.simulations["1"]
    assert plots._simulation_rows(result)[0] == ("1", list(calm))     # alike: overlaid
    wild = dict(calm)
    law = next(iter(wild))
    wild[law] = dataclasses.replace(wild[law], pitch=wild[law].pitch * 50)
    shaken = dataclasses.replace(result, simulations={"1": wild})
    assert plots._simulation_rows(shaken) == [("1", [name]) for name in wild]
    plots.plot_simulations(dataclasses.replace(result, simulations={"1": calm}), tmp_path / "a.png")
    plots.plot_simulations(shaken, tmp_path / "b.png")
    assert Image.open(tmp_path / "b.png").size[1] > 1.5 * Image.open(tmp_path / "a.png").size[1]
