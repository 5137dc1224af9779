"""Issue 3: the control laws in closed loop, scenarios, metrics, batch API and `twsbgen simulate`."""

import csv
import json

import numpy as np
import pytest

from conftest import EXAMPLES, assert_user_error
from twsbgen.analysis import upright_linearisation
from twsbgen.controllers import build_law
from twsbgen.simulate import ClosedLoop, Scenario, metrics
from twsbgen.spec import load_controller
from twsbgen.trajectory import jerk_limited_reference

ANPD = EXAMPLES / "anpd_gains.toml"


@pytest.fixture(scope="module")
def anpd_loop(paper_model):
    return ClosedLoop(paper_model, load_controller(ANPD))


@pytest.mark.parametrize("case", ["1", "2"])
def test_anpd_gains_balance_paper_robot(anpd_loop, case):
    """anpd_gains.toml balances case 1 and the gravity_23deg reading of case 2."""
    r = anpd_loop.simulate(Scenario(case=case, pulse="gravity_23deg"))
    assert not r.metrics["fallen"]
    last_second = r.t > r.t[-1] - 1.0
    assert np.max(np.abs(r.pitch[last_second])) < 0.02
    assert abs(r.x[-1] - 0.5) < 0.02
    if case == "2":
        assert r.disturbance.max() > 0.04 and r.metrics["max_abs_pitch"] > 0.1  # the push was felt


@pytest.mark.parametrize("gains", ["paper_ga_gains.toml", "paper_untuned_gains.toml"])
def test_published_gains_read_in_si_do_not_balance(paper_model, gains):
    """docs/controller.md: in SI the published gains neither fall nor settle (a limit cycle held
    up only by the torque clamp)."""
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / gains))
    for case in ("1", "2"):
        m = loop.simulate(Scenario(case=case, pulse="gravity_23deg")).metrics
        assert not m["fallen"] and m["settling_time"] is None
        assert m["verdict"] == "limit_cycle" and m["limit_cycle"]["pitch_rad"] > 0.3
        assert m["angle"]["rmse"] > 0.1
    # under the printed pulse they never settle either (the untuned ones fall)
    m = loop.simulate(Scenario(case="2")).metrics
    assert m["verdict"] in ("fell", "limit_cycle", "not_settled")


def _law_torque(law, meas, ref=(0.0, 0.0, 0.0)):
    return law.evaluate(meas, ref)["torque_left"]


@pytest.mark.slow
def test_anpd_inside_band_is_pd_with_band_gains(paper_model):
    anpd = load_controller(ANPD)
    band = {k: getattr(anpd, k) * d ** (c - 1) for k, d, c in (
        ("kp1", anpd.delta1, anpd.c1), ("kd1", anpd.delta2, anpd.c2),
        ("kp2", anpd.delta1, anpd.c1), ("kd2", anpd.delta2, anpd.c2))}
    anpd_law = build_law(paper_model, anpd)
    pd_law = build_law(paper_model, anpd.replace(law="pd", **band))
    rng = np.random.default_rng(3)
    for _ in range(50):
        # small errors: |e1|, |e1'| < delta through the wheels, |e2|, |e2'| < delta through the pitch
        meas = rng.uniform(-1, 1, 6) * np.array([0.5, 0.5, 0.5, 0.5, 0.02, 0.05])
        a, b = _law_torque(anpd_law, meas), _law_torque(pd_law, meas)
        assert a == pytest.approx(b, rel=1e-12, abs=1e-15)


def test_fal_is_continuous_at_delta(paper_model):
    c = load_controller(ANPD)
    law = build_law(paper_model, c)
    R = paper_model.spec.parameter_values["R"]
    for eps in (1e-9, -1e-9):
        # position error e1 = -R*phi at the wheels: put it at delta1 (+-eps)
        phi = -(c.delta1 + eps) / R
        outer = law.evaluate([phi, phi, 0, 0, 0, 0], [0, 0, 0])["outer"]
        assert outer == pytest.approx(c.kp1 * c.delta1 ** c.c1, rel=1e-6)


def test_upright_at_rest_gives_zero_torque(paper_model):
    for law in ("pd", "npd", "anpd"):
        loop = ClosedLoop(paper_model, load_controller(ANPD, law=law))
        r = loop.simulate(Scenario(reference="none", duration=1.0))
        assert np.all(r.torque_left == 0) and np.all(r.pitch == 0) and np.all(r.x == 0)


def test_mirrored_tilt_mirrors_trajectory(anpd_loop):
    plus = anpd_loop.simulate(Scenario(reference="none", initial_tilt=0.1))
    minus = anpd_loop.simulate(Scenario(reference="none", initial_tilt=-0.1))
    np.testing.assert_allclose(minus.pitch, -plus.pitch, atol=1e-12)
    np.testing.assert_allclose(minus.x, -plus.x, atol=1e-12)
    np.testing.assert_allclose(minus.torque_left, -plus.torque_left, atol=1e-12)


def test_metrics_match_hand_computation():
    t = np.arange(4) * 0.5
    x_ref = np.array([1.0, 1.0, 1.0, 1.0])
    x = np.array([0.0, 0.5, 1.0, 1.0])
    pitch = np.array([0.1, -0.1, 0.0, 0.0])
    tau = np.array([1.0, 2.0, 0.0, 0.0])
    m = metrics(t, x, x_ref, pitch, tau, -tau, 0.5, 0.8)
    assert m["position"]["mse"] == pytest.approx((1 + 0.25) / 4)
    assert m["position"]["rmse"] == pytest.approx(np.sqrt(1.25 / 4))
    assert m["position"]["mae"] == pytest.approx(1.5 / 4)
    assert m["angle"]["mse"] == pytest.approx(0.02 / 4)
    assert m["angle"]["mae"] == pytest.approx(0.2 / 4)
    assert m["max_abs_pitch"] == pytest.approx(0.1)
    assert m["settling_time"] == pytest.approx(1.0) and m["verdict"] == "settled"
    assert m["control_effort"] == pytest.approx((2 * 1 + 2 * 4) * 0.5)
    assert m["fallen"] is False and m["fall_time"] is None
    fell = metrics(t, x, x_ref, np.array([0, 0.5, 0.9, 2.0]), tau, tau, 0.5, 0.8)
    assert fell["fallen"] is True and fell["fall_time"] == pytest.approx(1.0)
    assert fell["settling_time"] is None


def test_batch_equals_single_runs(paper_model):
    loop = ClosedLoop(paper_model, load_controller(ANPD), compile=True)
    rng = np.random.default_rng(4)
    cp = np.tile(loop.control_parameters(), (5, 1))
    cp[:, :4] *= rng.uniform(0.6, 1.4, (5, 4))
    p = np.tile(loop.numeric.p0, (5, 1)) * rng.uniform(0.9, 1.1, (5, len(loop.numeric.p0)))
    for scenario in (Scenario(case="2"), Scenario(case="noise", seed=7)):
        out = loop.batch(scenario, cp, p, trajectories=True)
        for i in range(5):
            single = loop.simulate(scenario, cp[i], p[i])
            np.testing.assert_allclose(out["results"][i].pitch, single.pitch, rtol=0, atol=1e-12)
            assert out["position.mse"][i] == pytest.approx(single.metrics["position"]["mse"], rel=1e-12)
            assert bool(out["fallen"][i]) == single.metrics["fallen"]


def test_pd_small_tilt_follows_python_control_linearisation(paper_model):
    import control   # here, not at collection: it costs 1-2 s
    controller = load_controller(ANPD, law="pd")
    loop = ClosedLoop(paper_model, controller)
    r = loop.simulate(Scenario(reference="none", initial_tilt=0.005, duration=3.0))
    A, B = upright_linearisation(paper_model)
    sysd = control.c2d(control.ss(A, B, np.eye(6), 0), controller.period)
    # the PD cascade as a state feedback on the full state (SI units, pitch_ref clamp inactive)
    R = paper_model.spec.parameter_values["R"]
    kp1, kd1, kp2, kd2 = (controller.kp1, controller.kd1, controller.kp2, controller.kd2)
    k = np.array([kp2 * kp1 * R / 2, kp2 * kp1 * R / 2, kp2, kp2 * kd1 * R / 2, kp2 * kd1 * R / 2, kd2])
    K = np.vstack([k, k]) / 2
    closed = control.ss(sysd.A + sysd.B @ K, np.zeros((6, 1)), np.eye(6), 0, controller.period)
    x0 = np.array([0, 0, 0.005, 0, 0, 0])
    lin = control.initial_response(closed, T=r.t, X0=x0).outputs
    assert np.max(np.abs(lin[2] - r.pitch)) < 0.02 * 0.005
    assert np.max(np.abs(R * (lin[0] + lin[1]) / 2 - r.x)) < 0.02 * np.max(np.abs(r.x))


def test_jerk_limited_profile_respects_limits():
    t = np.arange(0, 20, 0.001)
    for distance in (0.5, -2.0, 4.0):
        pos, vel, acc = jerk_limited_reference(t, distance, 0.5, 0.1, 0.4)
        assert pos[-1] == distance and vel[-1] == 0 and acc[-1] == 0
        assert np.max(np.abs(vel)) <= 0.5 + 1e-9
        assert np.max(np.abs(acc)) <= 0.1 + 1e-9
        assert np.max(np.abs(np.diff(acc))) / 0.001 <= 0.4 + 1e-6
        np.testing.assert_allclose(np.diff(pos) / 0.001, (vel[1:] + vel[:-1]) / 2, atol=1e-6)
    pos, vel, _ = jerk_limited_reference(np.arange(0, 40, 0.01), 10.0, 0.5, 0.1, 0.4)
    assert np.max(vel) == pytest.approx(0.5)   # long move: cruises at v_max


@pytest.mark.slow
def test_simulate_cli_writes_outputs(tmp_path, run_cli):
    status, out, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller", ANPD,
                               "--case", "2", "--pulse", "gravity_23deg", "--out", tmp_path)
    assert status == 0, err
    assert "case 2: gravity_23deg pulse, 0.04" in out
    m = json.loads((tmp_path / "metrics.json").read_text())
    for key in ("position", "angle", "max_abs_pitch", "verdict", "settling_time", "limit_cycle",
                "control_effort", "fallen", "fall_time"):
        assert key in m
    assert set(m["position"]) == {"mse", "rmse", "mae"} and m["fallen"] is False
    rows = list(csv.reader((tmp_path / "trajectory.csv").open()))
    assert rows[0] == ["t", "x", "x_ref", "pitch", "pitch_ref", "torque_left", "torque_right", "disturbance"]
    assert len(rows) == 1001
    for png in ("position.png", "angle.png", "control.png", "disturbance.png"):
        assert (tmp_path / png).stat().st_size > 1000


@pytest.mark.slow
def test_simulate_cli_compare(tmp_path, run_cli):
    status, out, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller", ANPD,
                               "--case", "1", "--compare", "pd,npd,anpd", "--out", tmp_path)
    assert status == 0, err
    table = (tmp_path / "comparison.md").read_text()
    # PD and NPD run on the ANPD file's gains, and every table and line says so (issue 30)
    assert "| PD on ANPD's gains |" in table and "| NPD [16] on ANPD's gains |" in table
    assert "| ANPD |" in table and "| over PD on ANPD's gains |" in table
    assert [line.split(" case 1")[0].strip() for line in out.splitlines()[:3]] == [
        "PD on ANPD's gains", "NPD [16] on ANPD's gains", "ANPD"]
    for law in ("pd", "npd", "anpd"):
        assert (tmp_path / law / "metrics.json").exists()
    # a law on a gain file of its own is named alone
    status, out, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller", ANPD,
                               "--duration", "0.5", "--compare",
                               f"pd={EXAMPLES / 'tuned_pd.toml'},anpd", "--out", tmp_path / "own")
    assert status == 0, err
    table = (tmp_path / "own" / "comparison.md").read_text()
    assert "| PD |" in table and "on ANPD's gains" not in table + out


BAD_CONTROLLERS = {
    "unknown_law": ('law = "anpd"', 'law = "mpc"', "law", "unknown law 'mpc'"),
    "negative_gain": ("kp2 = 1.6324", "kp2 = -1.6324", "kp2", "must not be negative"),
    "zero_delta": ("delta1 = 0.1", "delta1 = 0.0", "delta1", "must be a positive number"),
    "class_k": ("c1 = 0.5", "c1 = -0.5", "c1", "class-K condition of eq. (37)"),
    "period_zero": ("period = 0.01", "period = 0.0", "period", "must be a positive number"),
    "period_fraction": ("period = 0.01", "period = 0.0105", "period", "not a whole number of integration steps"),
    "nan": ("kd1 = 0.9989", "kd1 = nan", "kd1", "not finite"),
    "unknown_key": ("fall_limit = 0.8", "fall_limit = 0.8\nfal_limit = 0.8", "fal_limit", "unknown key"),
    "bad_unit": ("fall_limit = 0.8", "fall_limit = 0.8\n[units]\nangle = \"grad\"", "units.angle", "unknown unit"),
}


@pytest.mark.parametrize("case", sorted(BAD_CONTROLLERS))
def test_bad_controller_exits_2(case, tmp_path, run_cli):
    old, new, key, problem = BAD_CONTROLLERS[case]
    text = ANPD.read_text()
    assert old in text
    gains = tmp_path / "gains.toml"
    gains.write_text(text.replace(old, new, 1))
    out = tmp_path / "out"
    status, _, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller", gains, "--out", out)
    assert_user_error(status, err, gains, key, problem, out)


def test_bad_scenario_and_law_options(tmp_path, run_cli):
    for args, problem in ((["--initial-tilt", "nan"], "not finite"), (["--law", "mpc"], "Invalid value"),
                          (["--compare", "pd,foo"], "unknown law 'foo'"), (["--dt", "0.003"], "whole number")):
        status, _, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller", ANPD,
                                 "--out", tmp_path / "o", *args)
        assert status == 2 and problem in err, (args, err)
    assert not (tmp_path / "o").exists() or not any((tmp_path / "o").iterdir())


# -- issue 11: case 2 as printed, and verdicts ------------------------------------------------

def test_default_case2_pulse_is_the_printed_one_on_the_pitch_row(paper_model, anpd_loop):
    """Case 2 by default: Xi3 = (23 pi/180) exp(-(t-3)^2/0.5^3) N m, on the pitch row only."""
    scenario = Scenario(case="2")
    assert scenario.pulse == "printed"
    assert anpd_loop.pulse(scenario, 3.0) == pytest.approx(23 * np.pi / 180, rel=1e-15)
    assert anpd_loop.pulse(scenario, 3.0) == pytest.approx(0.4014, abs=5e-5)
    t, ref, xi, noise = anpd_loop.inputs(scenario)
    k = anpd_loop.numeric.k
    slot = anpd_loop.disturbance_slot
    pulse = xi[slot::k].T.ravel()            # substep samples, in time order
    sub_t = (t[:, None] + (np.arange(anpd_loop.substeps) + 0.5) * anpd_loop.dt).ravel()
    assert pulse.max() == pytest.approx(0.4014, abs=1e-4)
    assert sub_t[np.argmax(pulse)] == pytest.approx(3.0, abs=anpd_loop.dt)
    D = np.array(paper_model.disturbance_matrix, dtype=float)
    pitch_row = paper_model.spec.slots[2]
    assert D[pitch_row, slot] == 1 and np.count_nonzero(D[:, slot]) == 1
    gravity = anpd_loop.pulse_amplitude(Scenario(case="2", pulse="gravity_23deg"))
    assert gravity == pytest.approx(0.1 * 9.81 * 0.12 * np.sin(np.radians(23)), rel=1e-9)
    r = anpd_loop.simulate(Scenario(case="2", duration=4.0))
    assert r.disturbance.max() == pytest.approx(0.4014, abs=1e-3)


def test_kept_inputs_are_the_scenarios_and_each_call_gets_its_own_copy(paper_model):
    """ClosedLoop.inputs keeps a scenario's inputs: what it returns equals a first computation
    (a fresh loop's), and writing into one call's arrays does not reach the next call."""
    loop = ClosedLoop(paper_model, load_controller(ANPD))
    scenarios = [Scenario(case="2", with_noise=True), Scenario(case="1", distance=0.3)]
    scenarios += [Scenario(case="1", seed=s, with_noise=True) for s in range(loop.INPUTS_KEPT)]
    for scenario in scenarios + scenarios[:2]:    # the first two again after they were dropped
        first = ClosedLoop(paper_model, load_controller(ANPD)).inputs(scenario)
        again = loop.inputs(scenario)
        for a in again:
            a[...] = np.nan
        for a, b in zip(first, loop.inputs(scenario)):
            np.testing.assert_array_equal(a, b)
    assert len(loop.__dict__["_inputs"]) == loop.INPUTS_KEPT


def test_unstable_band_loop_is_a_limit_cycle_never_settled(paper_model):
    """A run built to oscillate: ANPD with its band loop made linearly unstable (a weak pitch
    damping) stays up, is never called settled and carries its limit cycle."""
    from twsbgen.analysis import BandStability
    c = load_controller(ANPD).replace(kd2=0.9)
    assert BandStability(paper_model, c).radius([{"kd2": 0.9, "kp1": c.kp1, "kd1": c.kd1,
                                                  "kp2": c.kp2}])[0] > 1
    m = ClosedLoop(paper_model, c).simulate(Scenario(case="1")).metrics
    assert not m["fallen"]
    assert m["verdict"] == "limit_cycle" and m["settling_time"] is None
    assert m["limit_cycle"]["pitch_rad"] > 1e-3 and 0.02 < m["limit_cycle"]["pitch_period_s"] < 2


def test_run_that_never_leaves_the_band_is_not_settling_at_zero(anpd_loop):
    r = anpd_loop.simulate(Scenario(reference="none", initial_tilt=0.005, duration=5.0))
    m = r.metrics
    assert np.max(np.abs(r.pitch)) <= 0.02 and np.max(np.abs(r.x)) <= 0.02
    assert m["verdict"] == "in_band" and m["settling_time"] is None and m["limit_cycle"] is None


def test_classify_synthetic_runs():
    """classify on B runs at once: a sustained sine is a limit cycle (its p-p and period), a
    decaying one settles (timed from quiet_from), a drift is not settled, a fall is a fall."""
    from twsbgen.simulate import classify
    t = np.arange(1000) * 0.01
    zero = np.zeros_like(t)
    sine = 0.012 * np.sin(2 * np.pi * 4.3 * t)
    decay = 0.1 * np.exp(-2 * t) * np.sin(2 * np.pi * 2 * t)
    drift = 0.05 * t / t[-1]
    fall = np.where(t > 5, 2.0, 0.0)
    pitch = np.vstack([sine, decay, drift, fall, zero + 0.001])
    quiet = np.array([1.0, 0.1, 1.0, 1.0, 1.0])
    c = classify(t, np.zeros((5, t.size)), np.zeros((5, t.size)), pitch, 0.8, quiet_from=quiet)
    assert list(c["verdict"]) == ["limit_cycle", "settled", "not_settled", "fell", "in_band"]
    assert c["pitch_rad"][0] == pytest.approx(0.024, rel=0.02)
    assert c["pitch_period_s"][0] == pytest.approx(1 / 4.3, rel=0.03)
    assert c["cycle_channel"][0] == "pitch" and np.isnan(c["position_m"][0])
    last_out = t[np.nonzero(np.abs(decay) > 0.02)[0][-1] + 1]
    assert last_out > 0.1 and c["settling_time"][1] == pytest.approx(last_out - 0.1)
    assert np.isnan(c["settling_time"][[0, 2, 3, 4]]).all()

@pytest.mark.filterwarnings("ignore:Mean of empty slice", "ignore:All-NaN slice")  # quiet 9.995: no tail
def test_classify_of_a_batch_is_each_runs_classify_exactly():
    """Runs with different quiet_from (so different tails, one earlier than the rest), cycles,
    decays, noise, a NaN and a fall: classify over the batch gives each run's own result."""
    from twsbgen.simulate import classify
    rng = np.random.default_rng(11)
    t = np.arange(1000) * 0.01
    B = 24
    amp = rng.choice([0.0, 5e-4, 3e-3, 0.03], (B, 1))
    decay = rng.choice([0.0, 0.05, 1.0], (B, 1))
    pitch = amp * np.sin(2 * np.pi * rng.uniform(0.3, 6, (B, 1)) * t) * np.exp(-decay * t)
    pitch += rng.normal(0, 1e-4, (B, t.size))
    pitch[3, 700:] = np.nan
    pitch[4, 600:] += 1.0
    x = 0.03 * np.cos(t) * rng.integers(0, 2, (B, 1))
    quiet = rng.choice([0.0, 2.5, 4.73, 9.0, 9.995], B)
    batch = classify(t, x, np.zeros(t.size), pitch, 0.8, quiet_from=quiet)
    assert len(set(batch["verdict"])) >= 4
    for i in range(B):
        one = classify(t, x[i], np.zeros(t.size), pitch[i], 0.8, quiet_from=quiet[i])
        for key, value in one.items():
            assert np.array_equal(batch[key][i:i + 1], value, equal_nan=value.dtype != object), (i, key)


def test_a_slow_decay_is_not_a_limit_cycle_and_a_wandering_cycle_is_one():
    """The decay is judged on the swings after the transient: a 9 %/s decay is a slow recovery
    (not settled), a cycle whose swing wanders by +-10 % from second to second (the untuned NPD
    of Figs. 7-9 does) is a limit cycle."""
    from twsbgen.simulate import classify
    t = np.arange(2000) * 0.01
    slow = 0.5 * np.exp(-t / 11) * np.cos(2.6 * t)
    wander = 0.3 * (1 + 0.1 * np.sin(2 * np.pi * 0.37 * t)) * np.sin(2 * np.pi * 3.1 * t)
    fast = 0.8 * np.exp(-t / 6) * np.cos(5 * t)          # tail halves 0.85 apart: the old test passed it
    pitch = np.vstack([slow, wander, fast])
    c = classify(t, np.zeros_like(pitch), np.zeros_like(pitch), pitch, 0.8, quiet_from=0.0)
    assert list(c["verdict"]) == ["not_settled", "limit_cycle", "not_settled"]


def test_a_slow_cycle_in_position_alone_is_found_and_a_decaying_or_settled_one_is_not():
    """Issue 25: the limit-cycle test looks at the position error as well as the pitch, over
    the run after its transient, so a cycle of a third of the horizon is seen whatever its
    phase; a decaying oscillation of the same period and a settled run are not cycles."""
    from twsbgen.simulate import classify
    t = np.arange(3000) * 0.01                      # 30 s; the transient ends at 2 s
    period = t[-1] / 3
    phases = np.linspace(0, 2 * np.pi, 8, endpoint=False)[:, None]
    cycles = 0.2 * np.sin(2 * np.pi * t / period + phases)
    decay = 2 * np.exp(-t / 10) * np.sin(2 * np.pi * t / period)     # 10 %/s, 0.2 m at the end
    settled = 0.1 * np.exp(-t)
    x = np.vstack([cycles, decay, settled])
    pitch = 0.001 * np.exp(-t) * np.ones_like(x)    # the pitch is quiet in each
    c = classify(t, x, np.zeros(t.size), pitch, 0.8, quiet_from=2.0)
    assert list(c["verdict"]) == ["limit_cycle"] * 8 + ["not_settled", "settled"]
    assert set(c["cycle_channel"][:8]) == {"position"} and np.isnan(c["pitch_rad"][:8]).all()
    np.testing.assert_allclose(c["position_m"][:8], 0.4, rtol=0.01)
    np.testing.assert_allclose(c["position_period_s"][:8], period, rtol=0.02)


def test_published_and_tuned_gains_hold_their_cycles(paper_model):
    """The untuned NPD of Figs. 7-9 in case 1 (a fast relay cycle in pitch) and the ANPD tuned
    on Table 1's objective alone (the tuned_anpd.toml of before issue 25, fragile) under the
    printed pulse on a 40 s horizon (a swing between the clamps of about 25 s, more than a
    hundred metres peak to peak) are limit cycles, not "up, not settled"."""
    npd = ClosedLoop(paper_model, load_controller(EXAMPLES / "paper_untuned_gains.toml").replace(law="npd"))
    m = npd.simulate(Scenario(case="1")).metrics
    assert m["verdict"] == "limit_cycle" and "pitch" in m["limit_cycle"]["channel"]
    assert m["limit_cycle"]["pitch_rad"] > 0.5 and m["limit_cycle"]["pitch_period_s"] < 1
    table1 = load_controller(EXAMPLES / "anpd_gains.toml").replace(
        kp1=0.799589, kd1=0.0574769, kp2=15.53, kd2=0.910329, c2=1.1)
    anpd = ClosedLoop(paper_model, table1)
    m = anpd.simulate(Scenario(case="2", duration=40.0)).metrics
    assert m["verdict"] == "limit_cycle" and m["limit_cycle"]["channel"] == "position"
    assert m["limit_cycle"]["position_m"] > 100 and 20 < m["limit_cycle"]["position_period_s"] < 30


def _significant_digits(cell):
    """The significant digits a printed figure shows ("0.007276": 4, "2e+01": 1, "n.r.": 0)."""
    if cell == "n.r.":
        return 0
    mantissa = cell.lstrip("-").split("e")[0].replace(".", "")
    return len(mantissa.lstrip("0")) or 1


def test_a_chaotic_run_is_printed_only_to_the_digits_it_reproduces(paper_model, anpd_loop):
    """Issue 25: each figure is printed to the significant digits that survive a 1e-9 rad
    change of the initial pitch. A settled run keeps all 4; the untuned NPD of Figs. 7-9 in case
    1 (chaotic: its MSE position read 2.881, 1.28 and 1.224 in three runs) is flagged with
    fewer, and its table prints no more digits than were measured."""
    from twsbgen.reports.simulate import ERROR_FIGURES, comparison_table
    from twsbgen.simulate.metrics import printed_figures
    settled = anpd_loop.simulate_reproducible(Scenario(case="1")).metrics
    assert set(settled["reproducible_digits"].values()) == {4}
    npd = ClosedLoop(paper_model, load_controller(EXAMPLES / "paper_untuned_gains.toml").replace(law="npd"))
    chaotic = npd.simulate_reproducible(Scenario(case="1")).metrics
    digits = chaotic["reproducible_digits"]
    assert min(digits.values()) < 4 and digits["position.mse"] < 4
    assert int(printed_figures(chaotic)["digits"]) == min(digits.values())
    table = comparison_table({"anpd": settled, "npd": chaotic}, "case 1")
    rows = {line.split(" | ")[0].strip("| "): line.strip("|").split(" | ")
            for line in table.splitlines() if line.startswith("| ANPD") or line.startswith("| NPD")}
    for law, m in (("ANPD", settled), ("NPD [16]", chaotic)):
        cells = rows[law]
        assert cells[-1].strip() == str(min(m["reproducible_digits"].values()))
        for column, (f, q) in enumerate(ERROR_FIGURES, start=1):
            assert _significant_digits(cells[column].strip()) <= m["reproducible_digits"][f"{q}.{f}"], \
                (law, q, f, cells[column])


def test_batch_is_identical_on_one_and_two_threads(paper_model):
    loop = ClosedLoop(paper_model, load_controller(ANPD), compile=True)
    rng = np.random.default_rng(9)
    cp = np.tile(loop.control_parameters(), (6, 1))
    cp[:, :4] *= rng.uniform(0.5, 1.5, (6, 4))
    scenario = Scenario(case="2")
    one = loop.batch(scenario, cp, threads=1, trajectories=True)
    two = loop.batch(scenario, cp, threads=2, trajectories=True)
    for a, b in zip(one["results"], two["results"]):
        assert np.array_equal(a.pitch, b.pitch) and np.array_equal(a.torque_left, b.torque_left)
    assert np.array_equal(one["objective"], two["objective"])


def test_batch_metrics_equal_each_runs_metrics_exactly(paper_model):
    """ClosedLoop.batch computes the metrics over the runs at once (batch_metrics); they are each
    run's Result.metrics to the bit, a falling and unsettled runs included."""
    from twsbgen.simulate import flatten_metrics, objective
    loop = ClosedLoop(paper_model, load_controller(ANPD), compile=True)
    cp = np.tile(loop.control_parameters(), (5, 1))
    cp[:, :4] *= np.array([[1, 1, 1, 1], [0.2, 0.2, 0.2, 0.2], [3, 0.3, 3, 0.3], [1.5, 1, 0.5, 1],
                           [0.05, 2, 0.05, 2]])
    out = loop.batch(Scenario(case="2", pulse="gravity_23deg"), cp, trajectories=True)
    want = flatten_metrics([r.metrics for r in out["results"]])
    assert set(want) <= set(out)
    for key, value in want.items():
        assert np.array_equal(out[key], value, equal_nan=True) if value.dtype != object \
            else list(out[key]) == list(value), key
    assert np.array_equal(out["objective"], [objective(r) for r in out["results"]])
    assert len(set(out["verdict"])) >= 2


def test_the_ranking_figures_are_the_full_metrics_bits_on_every_kind_of_run():
    """tune ranks by ranking_metrics (the objective, the fall and the verdicts fell and
    limit_cycle alone, the cycle test only on the runs still up): the same bits as
    metrics_and_squares on cycling, decaying, settled, falling and non-finite runs, each with its
    own quiet time, in any subset of the runs."""
    from twsbgen.simulate import metrics_and_squares, ranking_metrics
    t = np.arange(1000) * 0.01
    rng = np.random.default_rng(3)
    x = rng.normal(0, 1e-4, (9, t.size))
    pitch = np.vstack([0.01 * np.sin(2 * np.pi * 2 * t),                 # pitch cycle
                       0.05 * np.exp(-t) * np.sin(2 * np.pi * t),        # decays
                       1e-4 * rng.normal(size=t.size),                   # in band
                       np.where(t > 4.0, 2.0, 0.01 * np.sin(3 * t)),     # falls at 4 s
                       np.where(t > 6.0, np.nan, 0.0),                    # not finite
                       0.3 * np.sin(2 * np.pi * 0.5 * t),                # big, over the limit
                       0.002 * np.sin(2 * np.pi * 4 * t),                # small cycle
                       np.where(t > 9.5, -3.0, 0.0),                      # falls late
                       0.0 * t])
    x[8] = 0.5 * np.sin(2 * np.pi * 0.7 * t)                              # a position cycle
    x_ref = np.zeros(t.size)
    quiet = np.array([0.0, 1.0, 2.0, 0.5, 0.0, 3.0, 0.0, 1.5, 0.2])
    full, (position, angle) = metrics_and_squares(t, x, x_ref, pitch, 0 * x, 0 * x, 0.01, 0.25,
                                                  quiet, 1e-3)
    lean = ranking_metrics(t, x, x_ref, pitch, 0.25, quiet, 1e-3)
    assert np.array_equal(lean["objective"], position + angle, equal_nan=True)
    assert np.array_equal(lean["fallen"], full["fallen"])
    assert np.array_equal(lean["fall_time"], full["fall_time"], equal_nan=True)
    assert list(lean["fell"]) == [v == "fell" for v in full["verdict"]]
    assert list(lean["limit_cycle"]) == [v == "limit_cycle" for v in full["verdict"]]
    assert lean["limit_cycle"].sum() >= 2 and lean["fell"].sum() >= 3     # each kind is there
    assert {"in_band", "not_settled"} & set(full["verdict"])
    # a subset of the runs (cut where the whole set is: oscillations' first) keeps its bits
    from twsbgen.simulate import first_sample, oscillations
    rows = [1, 6, 8]
    whole = oscillations(t, pitch, quiet, 1e-3)
    part = oscillations(t, pitch[rows], quiet[rows], 1e-3, first_sample(t, quiet))
    for a, b in zip(whole, part):
        assert np.array_equal(a[rows], b, equal_nan=True)
    # the runs whose verdict is read (tune: the sets that keep their margins): theirs are the
    # same, the others' limit_cycle False, and the rest of the figures unchanged
    read = np.array([True, False, True, True, False, False, False, False, True])
    some = ranking_metrics(t, x, x_ref, pitch, 0.25, quiet, 1e-3, cycles=read)
    assert np.array_equal(some["limit_cycle"], lean["limit_cycle"] & read)
    assert some["limit_cycle"][[0, 8]].all() and lean["limit_cycle"][6] and not some["limit_cycle"][6]
    for key in ("objective", "fallen", "fall_time", "fell"):
        assert np.array_equal(some[key], lean[key], equal_nan=True), key
