"""Issue 14, item 3: the vectorised batch kernel (twsbgen.batch_kernel) behind ClosedLoop.batch.

It must give the single-run path's results (to 1e-9 of each output's scale: its own vector sin
and cos are within 1 ulp of libm's), the same bits for any lane width, instruction set, thread
count and batch size (issue 28), and CasADi's own bits when it uses libm's sin and cos."""

import ctypes
import ctypes.util
import math

import casadi as ca
import numpy as np
import pytest

from functools import lru_cache

from conftest import EXAMPLES, _model, require_tool
from twsbgen import batch_kernel, laws
from twsbgen.errors import TwsbError
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller

ROBOTS = {"paper_sim": "anpd_gains", "experiment": "experiment_gains",
          "nxtway_gs": "nxtway_gs_gains"}
RUNS = 11      # not a multiple of 2, 4 or 8 lanes: the last block is partly padding


@lru_cache(maxsize=None)
def _loop(robot, law):
    controller = load_controller(EXAMPLES / f"{ROBOTS[robot]}.toml", law=law)
    return ClosedLoop(_model(robot), controller, compile=True)


def _gain_sets(loop, seed):
    """RUNS gain sets around the file's, the last one with every gain's sign flipped (positive
    feedback), so that run falls."""
    rng = np.random.default_rng(seed)
    cp = np.tile(loop.control_parameters(), (RUNS, 1))
    cp[:, :4] *= rng.uniform(0.8, 1.25, (RUNS, 4))
    cp[-1, :4] *= -1
    return cp


def _close(batch, single, what):
    """|batch - single| <= 1e-9 of the single run's largest |value| (pitch and torques cross
    zero, so a pointwise relative error would be undefined there)."""
    scale = max(np.max(np.abs(single)), 1e-300)
    assert np.max(np.abs(batch - single)) <= 1e-9 * scale, what


SCENARIO = Scenario(case="1", duration=2.0, initial_tilt=0.05)   # a tilted start, then the move
COMBINATIONS = [(robot, law) for robot in sorted(ROBOTS) for law in laws.LAWS]   # every registered law


# NPD on the voltage robots' gain files (designed for ANPD) chatters: a period-to-period
# oscillation of the command (from t = 1.37 s in one experiment run; from the first period in
# a nxtway_gs run at 4 ms) that multiplies any last-bit difference by 10 per period.
CHATTERING = {("experiment", "npd"), ("nxtway_gs", "npd")}


@pytest.mark.slow
@pytest.mark.parametrize("robot, law", [c for c in COMBINATIONS if c not in CHATTERING])
def test_vectorised_batch_equals_single_runs(robot, law):
    """The default kernel (its own vector sin and cos) against single runs (CasADi's compiled C).

    Left out: the CHATTERING pairs, where no two evaluations that round differently can agree.
    Their exactness is shown by the libm kernel's bit-identity below.
    """
    require_tool("gcc")
    loop = _loop(robot, law)
    cp = _gain_sets(loop, seed=len(robot) + len(law))
    out = loop.batch(SCENARIO, cp, trajectories=True)
    assert loop._batch_kernel.target == batch_kernel.host_target()   # the kernel ran, not CasADi
    assert bool(out["fallen"][-1])
    if law == "anpd":     # the gain files are ANPD designs (PD and NPD topple the experiment robot)
        assert not out["fallen"][0]
    for i in range(RUNS):
        single = loop.simulate(SCENARIO, cp[i])
        # A falling run leaves the upright equilibrium exponentially, and so do the last-bit
        # differences of the vector sin and cos: compare it up to its fall. Its fall (verdict,
        # time) and the balancing runs' whole trajectories agree to 1e-9.
        fell = np.nonzero(np.abs(single.pitch) > loop.controller.fall_limit)[0]
        end = fell[0] + 1 if fell.size else len(single.t)
        for column in ("x", "pitch", "pitch_ref", "torque_left", "torque_right"):
            _close(getattr(out["results"][i], column)[:end], getattr(single, column)[:end],
                   f"{robot} {law} run {i} {column}")
        assert out["verdict"][i] == single.metrics["verdict"]
        if fell.size:
            assert out["fall_time"][i] == single.metrics["fall_time"]
        else:
            assert out["objective"][i] == pytest.approx(
                np.sum((single.x_ref - single.x) ** 2) + np.sum(single.pitch ** 2), rel=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize("robot, law", COMBINATIONS)
def test_libm_kernel_gives_casadis_bits(robot, law):
    """With libm's sin and cos lane by lane, every lane computes exactly what CasADi's compiled
    scalar C computes, falling and chattering runs included: the printer keeps CasADi's
    operations and their order."""
    require_tool("gcc")
    loop = _loop(robot, law)
    kernel = batch_kernel.BatchKernel(loop.period_graph,
                                      batch_kernel.host_target(vector_math=False))
    t, ref, xi, noise = loop.inputs(SCENARIO)
    cp = _gain_sets(loop, seed=len(robot) + len(law))
    feed = (loop.initial_carry(SCENARIO), ref, xi, noise, cp.T, loop.numeric.p0)
    assert np.array_equal(kernel(len(t), RUNS, 2, feed),
                          loop.batch_call(len(t), RUNS, 1, feed, kernel=False))


@pytest.mark.slow
def test_per_run_plant_noise_and_disturbance_follow_each_run(paper_model):
    """Per-run inputs of every kind (plant parameters, per-period noise and disturbance scales)
    reach their own run: the batch equals CasADi's map run by run."""
    require_tool("gcc")
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"), compile=True)
    rng = np.random.default_rng(3)
    scenario = Scenario(case="2", duration=2.0, pulse_centre=0.5)
    steps = 200
    p = np.tile(loop.numeric.p0, (RUNS, 1)) * rng.uniform(0.9, 1.1, (RUNS, len(loop.numeric.p0)))
    noise = rng.standard_normal((RUNS, 6, steps)) * 0.002
    scales = rng.uniform(0.5, 1.5, RUNS)
    kernel = loop.batch(scenario, p_sets=p, noise_sets=noise, xi_scales=scales, trajectories=True)
    t, ref, xi, _ = loop.inputs(scenario)
    reference = loop.batch_call(steps, RUNS, 1, (loop.initial_carry(scenario), ref,
                                                 np.hstack([xi * s for s in scales]),
                                                 np.hstack(list(noise)),
                                                 loop.control_parameters()[:, None], p.T),
                                kernel=False)
    from twsbgen.simulate import grounded
    for i in range(RUNS):   # a run that falls lies on the ground in its Result (issue 30)
        _close(kernel["results"][i].pitch,
               grounded(reference[:, i * steps:(i + 1) * steps], loop.ground)[1], f"run {i}")
    # and the runs differ from each other: the per-run inputs were not shared by mistake
    assert not np.allclose(kernel["results"][0].pitch, kernel["results"][1].pitch)


@pytest.mark.parametrize("count", [1, 3, RUNS, 64 + 5])
def test_identical_bytes_on_one_and_two_threads(paper_model, count):
    require_tool("gcc")
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"), compile=True)
    rng = np.random.default_rng(count)
    scenario = Scenario(case="2", duration=1.0, pulse_centre=0.3)
    t, ref, xi, noise = loop.inputs(scenario)
    cp = np.tile(loop.control_parameters(), (count, 1))
    cp[:, :4] *= rng.uniform(0.5, 1.5, (count, 4))
    feed = (loop.initial_carry(scenario), ref, xi, noise, cp.T, loop.numeric.p0)
    one = loop.batch_call(len(t), count, 1, feed)
    two = loop.batch_call(len(t), count, 2, feed)
    assert one.tobytes() == two.tobytes()
    # a run's result does not depend on the runs beside it in its block
    alone = loop.batch_call(len(t), 1, 1, (*feed[:4], cp[-1:].T, feed[5]))
    assert alone.tobytes() == np.ascontiguousarray(one[:, -len(t):]).tobytes()


def test_batches_started_together_give_the_bytes_of_batches_run_one_by_one(paper_model):
    """tune starts both cases' runs (ClosedLoop.start_batch_call) and ranks while they run: the
    inputs stay alive while the helpers read them, and each batch's bytes are its own batch
    call's whatever the order the calls are finished in and whatever the calling thread does
    meanwhile."""
    import gc
    require_tool("gcc")
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"), compile=True)
    rng = np.random.default_rng(7)
    feeds = []
    for case in ("1", "2"):
        scenario = Scenario(case=case, duration=1.0, pulse_centre=0.3)
        t, ref, xi, noise = loop.inputs(scenario)
        cp = np.tile(loop.control_parameters(), (19, 1))
        cp[:, :4] *= rng.uniform(0.5, 1.5, (19, 4))
        feeds.append((len(t), (loop.initial_carry(scenario), ref, xi, noise, cp.T, loop.numeric.p0)))
    alone = [loop.batch_call(steps, 19, 2, feed) for steps, feed in feeds]
    for order in ((0, 1), (1, 0)):
        pending = [loop.start_batch_call(steps, 19, 2, tuple(np.copy(a) for a in feed))
                   for steps, feed in feeds]
        gc.collect()                            # the callers' copies of the inputs are gone
        np.linalg.eigvals(rng.normal(size=(200, 8, 8)))      # the calling thread busy
        got = {i: pending[i]() for i in order}
        assert all(got[i].tobytes() == alone[i].tobytes() for i in order)


@pytest.mark.parametrize("sets", [3, 11, 16])     # one block for all; a shared block; none shared
def test_scenarios_ranked_together_give_each_scenarios_own_bytes(paper_model, sets):
    """ClosedLoop.start_rankings (tune's runs of every case in one kernel call, a block's lanes
    taking runs of two scenarios) gives each scenario's figures the bytes of its own batch, in
    either order of reading, for three scenarios of which one falls in some runs; scenarios of
    other horizons take one batch each. A pick past an input's columns is refused."""
    require_tool("gcc")
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"), compile=True)
    scenarios = [Scenario(case="1", duration=1.0, initial_tilt=0.05),
                 Scenario(case="2", duration=1.0, pulse_centre=0.3),
                 Scenario(case="2", duration=1.0, pulse_centre=0.5, pulse="gravity_23deg")]
    cp = _gain_sets(loop, seed=sets)[-sets:]
    alone = [loop.start_batch(s, cp, ranking=True)() for s in scenarios]
    assert any(a["fallen"].any() for a in alone) and not all(a["fallen"].all() for a in alone)
    for order in ((0, 1, 2), (2, 0, 1)):
        pending = loop.start_rankings(scenarios, cp)
        got = {k: pending[k]() for k in order}
        for k, a in enumerate(alone):
            assert got[k].keys() == a.keys()
            assert all(got[k][key].tobytes() == a[key].tobytes() for key in a)
    other = [scenarios[0], Scenario(case="2", duration=0.5, pulse_centre=0.3)]
    mixed = [f() for f in loop.start_rankings(other, cp)]
    assert mixed[1]["objective"].tobytes() == loop.start_batch(other[1], cp, ranking=True)()[
        "objective"].tobytes()
    t, ref, xi, noise = loop.inputs(scenarios[0])
    with pytest.raises(TwsbError, match="picks"):
        loop.batch_kernel().start(len(t), 2, 1, [loop.initial_carry(scenarios[0]), ref, xi, noise,
                                                 cp[:2].T, loop.numeric.p0],
                                  picks=[None, [0, 1], None, None, None, None])


def test_without_a_compiler_the_batch_keeps_casadis_path(paper_model, monkeypatch):
    require_tool("gcc")     # for CasADi's JIT, which the fallback uses

    def no_compiler(*args, **kwargs):
        raise TwsbError("the C compiler 'cc' is not installed")
    monkeypatch.setattr(batch_kernel, "compile_shared", no_compiler)
    monkeypatch.setattr(batch_kernel, "_LIBRARIES", {})     # nothing loaded earlier either
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"), compile=True)
    scenario = Scenario(case="2", duration=1.0, pulse_centre=0.3)
    cp = _gain_sets(loop, seed=2)
    out = loop.batch(scenario, cp)
    assert loop._batch_kernel is None
    single = [loop.simulate(scenario, c).metrics["position"]["mse"] for c in cp]
    assert np.array_equal(out["position.mse"], single)     # CasADi's map: the same bits


def test_unknown_operation_is_refused_not_misprinted():
    x = ca.SX.sym("x", 2)
    f = ca.Function("period", [x, ca.SX.sym("u")], [x, ca.atan2(x[0], x[1])])
    with pytest.raises(batch_kernel.UnsupportedOperation, match="OP_ATAN2"):
        batch_kernel.kernel_source(f, batch_kernel.host_target())


@pytest.mark.slow
def test_non_finite_measurements_take_the_guards_path(paper_model):
    """NaN and Inf samples give zero torque for that period, as CasADi's C does, bit for bit
    (libm kernel) and in the default kernel."""
    require_tool("gcc")
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"), compile=True)
    scenario = Scenario(case="1", duration=1.0, initial_tilt=0.05)
    t, ref, xi, _ = loop.inputs(scenario)
    steps, runs = len(t), 5
    noise = np.zeros((runs, 6, steps))
    noise[1, 4, 50] = np.nan          # the pitch sample of run 1 at period 50
    noise[3, 0, 10:13] = np.inf       # a wheel sample of run 3, three periods
    feed = (loop.initial_carry(scenario), ref, xi, np.hstack(list(noise)),
            loop.control_parameters()[:, None], loop.numeric.p0)
    casadi = loop.batch_call(steps, runs, 1, feed, kernel=False)
    exact = batch_kernel.BatchKernel(loop.period_graph, batch_kernel.host_target(vector_math=False))
    assert np.array_equal(exact(steps, runs, 2, feed), casadi, equal_nan=True)
    ours = loop.batch_call(steps, runs, 2, feed)
    for run, periods in ((1, [50]), (3, [10, 11, 12])):
        torque = ours[3, run * steps:(run + 1) * steps]
        assert np.all(torque[periods] == 0) and np.all(np.isfinite(ours[:, run * steps:(run + 1) * steps]))
        assert np.count_nonzero(torque) > steps // 2      # the other periods balance as usual
    _close(ours, casadi, "non-finite samples")


def _special_pairs():
    """Operand pairs of every kind fmin and fmax meet: first 40 ordinary ones (whole blocks
    of lanes without a NaN or a signed zero: the vector path), equal ones among them, then
    ordered, equal, +0 against -0, NaN on either side or both, infinities (the libm path)."""
    ordinary = np.random.default_rng(5).normal(size=(40, 2))
    ordinary[::5, 1] = ordinary[::5, 0]
    ordinary[3] = (np.inf, -np.inf)
    values = [1.5, -2.0, 0.0, -0.0, np.inf, -np.inf, np.nan, 3.0]
    return np.vstack([ordinary, [(a, b) for a in values for b in values]]).T     # 2 x 104


@pytest.mark.parametrize("vector_math", [True, False])
def test_vector_fmin_fmax_give_libms_bits(vector_math):
    """fmin and fmax run on whole vectors, libm's lane by lane only where a lane has a NaN or
    +0 against -0: every pair gives the bits CasADi's evaluation (libm's fmin, fmax) gives."""
    require_tool("gcc")
    carry, u = ca.SX.sym("carry", 2), ca.SX.sym("u", 2)
    f = ca.Function("period", [carry, u],
                    [ca.vertcat(ca.fmin(u[0], u[1]), ca.fmax(u[0], u[1])),
                     ca.vertcat(ca.fmin(u[0], u[1]), ca.fmax(u[0], u[1]))])
    kernel = batch_kernel.BatchKernel(f, batch_kernel.host_target(vector_math), per_step=(1,))
    pairs = _special_pairs()
    y = kernel(1, pairs.shape[1], 1, (np.zeros((2, 1)), pairs))
    expected = np.hstack([np.asarray(f(np.zeros(2), pairs[:, i])[1]) for i in range(pairs.shape[1])])
    assert y.tobytes() == expected.tobytes()


def test_gain_and_parameter_terms_run_once_per_block(paper_model):
    """The instructions of the period that depend on the gains and the robot parameters only
    move to setup() (run once per block); the kernel's runs keep CasADi's bits (the libm test
    above covers every robot and law)."""
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"), compile=True)
    source = batch_kernel.kernel_source(loop.period_graph, batch_kernel.host_target())
    setup = source[source.index("static void setup"):source.index("static void period")]
    period = source[source.index("static void period"):source.index("void twsb_batch_run")]
    hoisted = setup.count("h[")
    assert hoisted >= 20 and "vpow" in setup            # a pow of a gain among them
    assert period.count("h[") >= 1 and "a4[" in setup and "a5[" in setup


def test_a_kernel_source_from_the_cache_is_the_printed_one(paper_model):
    """BatchKernel takes its C from the disk cache when the same period function was printed
    before (keyed by its serialisation, the target and the printer's code): the same text."""
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"), compile=True,
                      measurement_delay=2)
    target = batch_kernel.host_target()
    printed = batch_kernel.kernel_source(loop.period_graph, target)
    assert batch_kernel._cached_source(loop.period_graph, target, (1, 2, 3)) == printed  # stored
    assert batch_kernel._cached_source(loop.period_graph, target, (1, 2, 3)) == printed  # read
    other = loop.with_delays(0, 1)
    assert batch_kernel._cached_source(other.period_graph, target, (1, 2, 3)) == \
        batch_kernel.kernel_source(other.period_graph, target)


def test_with_delays_shares_the_law_and_runs_as_a_new_loop(paper_model):
    """A campaign's delay variants come from one loop (ClosedLoop.with_delays): the law and the
    numeric model are shared, the runs are those of a loop built from scratch."""
    controller = load_controller(EXAMPLES / "anpd_gains.toml")
    base = ClosedLoop(paper_model, controller)
    variant = base.with_delays(measurement_delay=2, actuation_delay=1)
    fresh = ClosedLoop(paper_model, controller, measurement_delay=2, actuation_delay=1)
    assert variant.law is base.law and variant.numeric is base.numeric
    assert (variant.measurement_delay, variant.actuation_delay) == (2, 1)
    assert "_run_functions" not in variant.__dict__ and "period_graph" not in variant.__dict__
    a, b = variant.simulate(SCENARIO), fresh.simulate(SCENARIO)
    assert np.array_equal(a.pitch, b.pitch) and np.array_equal(a.x, b.x)
    assert not np.array_equal(a.pitch, base.simulate(SCENARIO).pitch)   # the delays act
    with pytest.raises(TwsbError):
        base.with_delays(-1, 0)


def _runnable_targets():
    """Every instruction set this machine runs (SSE2, and AVX2 and AVX-512 where it has them),
    each at 2, 4 and 8 lanes (GCC splits a vector wider than the registers: the same operations)."""
    return [batch_kernel.Target(lanes, batch_kernel.ISAS[isa][0])
            for isa in batch_kernel.runnable_isas() for lanes in (2, 4, 8)]


def _math_function():
    carry, u = ca.SX.sym("carry", 1), ca.SX.sym("u", 2)
    return ca.Function("period", [carry, u],
                       [carry, ca.vertcat(ca.sin(u[0]), ca.cos(u[0]), ca.tan(u[0]), ca.exp(u[0]),
                                          ca.log(u[0]), u[0] ** u[1])])


def _math_operands():
    """Angles near 0 and of a few hundred rad, magnitudes from 1e-300 to 1e300, exp's whole
    range, the special values; second row: exponents in (-3, 3)."""
    rng = np.random.default_rng(11)
    x = np.concatenate([rng.uniform(-4, 4, 4000), rng.uniform(-400, 400, 1000),
                        10 ** rng.uniform(-300, 300, 1000), rng.uniform(-745, 710, 1000),
                        [0.0, -0.0, np.inf, -np.inf, np.nan, 5e-324, 2.2e-308, 1.0, -1.0, -2.0]])
    return np.vstack([x, rng.uniform(-3, 3, x.size)])


def test_vector_math_is_accurate_and_keeps_c99s_special_values():
    """sin, cos, exp and log within 1 ulp of libm's (tan 2, pow 2 (|b ln a| + 1)), C99's values
    at zeros, infinities, NaN and negative bases, NaN for an angle past 2^31 rad."""
    require_tool("gcc")
    f = _math_function()
    kernel = batch_kernel.BatchKernel(f, batch_kernel.host_target(), per_step=(1,))
    pairs = _math_operands()
    y = kernel(1, pairs.shape[1], 1, (np.zeros((1, 1)), pairs))
    x, b = pairs
    with np.errstate(all="ignore"):
        far = np.abs(x) >= 2.0 ** 31          # past the exact reduction: NaN
        libm = [np.where(far, np.nan, g(x)) for g in (np.sin, np.cos, np.tan)] + \
            [np.exp(x), np.log(x), np.power(x, b)]
        allowed = [1, 1, 2, 1, 1, 2 * (np.abs(b * np.log(np.abs(x))) + 1)]
    for name, ours, theirs, ulps in zip(("sin", "cos", "tan", "exp", "log", "pow"), y, libm, allowed):
        assert np.array_equal(np.isnan(ours), np.isnan(theirs)), name
        assert np.array_equal(ours[~np.isfinite(theirs)], theirs[~np.isfinite(theirs)],
                              equal_nan=True), name
        finite = np.isfinite(theirs) & (theirs != 0)
        error = np.abs(ours[finite] - theirs[finite]) / np.spacing(np.abs(theirs[finite]))
        assert np.all(error <= np.broadcast_to(ulps, x.shape)[finite]), (name, error.max())
    c_pow = ctypes.CDLL(ctypes.util.find_library("m")).pow
    c_pow.restype, c_pow.argtypes = ctypes.c_double, (ctypes.c_double, ctypes.c_double)
    specials = [0.0, -0.0, 0.5, -0.5, 1.0, -1.0, 2.0, -2.0, np.inf, -np.inf, np.nan]
    grid = np.array([(a, e) for a in specials for e in specials + [3.0, -3.0, 2.5]]).T
    powers = kernel(1, grid.shape[1], 1, (np.zeros((1, 1)), grid))[5]
    for (a, e), ours in zip(grid.T, powers):
        expected = c_pow(a, e)               # C99's, from the C library
        if math.isnan(expected) or expected in (0.0, math.inf, -math.inf) or a in (1.0, -1.0) \
                or e == 0:
            assert repr(float(ours)) == repr(expected), (a, e, ours)
        else:
            assert ours == pytest.approx(expected, rel=1e-15), (a, e)
    assert np.count_nonzero(far) > 400         # and so some were


def test_vector_math_gives_the_same_bytes_for_every_lane_width_and_isa():
    require_tool("gcc")
    f, pairs = _math_function(), _math_operands()
    outputs = {target: batch_kernel.BatchKernel(f, target, per_step=(1,))(
        1, pairs.shape[1], 2, (np.zeros((1, 1)), pairs)).tobytes()
        for target in _runnable_targets()}
    assert len(set(outputs.values())) == 1, list(outputs)


@pytest.mark.slow
def test_closed_loop_runs_are_the_same_bytes_for_every_lane_width_isa_and_thread_count(
        paper_model):
    """Issue 28: the paper robot's ANPD through case 2 with noise, gain sets that settle, one
    that falls and chaotic ones (gains scaled 0.8-1.25): every lane width and ISA this machine
    runs, on 1 and 2 threads, gives the same bytes, and so does TWSBGEN_KERNEL's choice."""
    require_tool("gcc")
    loop = ClosedLoop(paper_model, load_controller(EXAMPLES / "anpd_gains.toml"), compile=True)
    scenario = Scenario(case="2", duration=4.0, with_noise=True)
    t, ref, xi, noise = loop.inputs(scenario)
    cp = _gain_sets(loop, seed=7)
    feed = (loop.initial_carry(scenario), ref, xi, noise, cp.T, loop.numeric.p0)
    outputs = {}
    for target in _runnable_targets():
        kernel = batch_kernel.BatchKernel(loop.period_graph, target)
        for threads in (1, 2):
            outputs[(target, threads)] = kernel(len(t), RUNS, threads, feed).tobytes()
    assert len(set(outputs.values())) == 1
    y = np.frombuffer(next(iter(outputs.values())))
    assert np.all(np.isfinite(y))


def test_twsbgen_kernel_chooses_the_target_and_refuses_nonsense(monkeypatch):
    monkeypatch.setenv("TWSBGEN_KERNEL", "sse2:8")
    assert batch_kernel.host_target() == batch_kernel.Target(8, (), True)
    monkeypatch.setenv("TWSBGEN_KERNEL", "avx2")
    assert batch_kernel.host_target(vector_math=False) == batch_kernel.Target(4, ("-mavx2",), False)
    for bad in ("neon", "avx2:3", "sse2:x"):
        monkeypatch.setenv("TWSBGEN_KERNEL", bad)
        with pytest.raises(TwsbError, match="TWSBGEN_KERNEL"):
            batch_kernel.host_target()


def test_numpys_exp_port_is_the_kernels_bit_for_bit_on_every_cpu_feature_set():
    """batch_kernel.exp (case 2's pulse) is the kernel's vexp, operation for operation: the
    same bits as the compiled kernel, within 1 ulp of libm's, and the same bytes in a process
    whose numpy may use no SIMD dispatch (np.exp's AVX-512 code differs from glibc's)."""
    require_tool("gcc")
    f, pairs = _math_function(), _math_operands()
    kernel = batch_kernel.BatchKernel(f, batch_kernel.host_target(), per_step=(1,))
    x = pairs[0]
    ours = batch_kernel.exp(x)
    assert ours.tobytes() == kernel(1, pairs.shape[1], 1, (np.zeros((1, 1)), pairs))[3].tobytes()
    finite = np.isfinite(ours) & (ours != 0)
    libm = np.array([math.exp(v) for v in x[finite]])
    assert np.all(np.abs(ours[finite] - libm) <= np.spacing(libm))
    assert _without_numpys_dispatch("exp", x) == ours.tobytes()


def test_numpys_log_port_is_the_kernels_bit_for_bit_on_every_cpu_feature_set():
    """batch_kernel.log (the verdicts' limit-cycle fit) is the kernel's vlog, operation for
    operation: the same bits as the compiled kernel on the operands (tiny, huge, zero, negative,
    infinite, NaN), within 1 ulp of libm's, and the same bytes with numpy's SIMD dispatch off."""
    require_tool("gcc")
    f, pairs = _math_function(), _math_operands()
    kernel = batch_kernel.BatchKernel(f, batch_kernel.host_target(), per_step=(1,))
    x = np.concatenate([pairs[0], np.abs(pairs[0])])
    both = np.vstack([x, np.zeros_like(x)])
    ours = batch_kernel.log(x)
    with np.errstate(all="ignore"):
        assert ours.tobytes() == kernel(1, both.shape[1], 1, (np.zeros((1, 1)), both))[4].tobytes()
    finite = np.isfinite(ours)
    libm = np.array([math.log(v) for v in x[finite]])
    assert np.all(np.abs(ours[finite] - libm) <= np.spacing(np.abs(libm)) + (libm == 0))
    assert _without_numpys_dispatch("log", x) == ours.tobytes()


def _without_numpys_dispatch(name, x):
    """The bytes of batch_kernel.<name>(x) computed in a fresh process whose numpy may use no
    SIMD dispatch above its baseline (NPY_DISABLE_CPU_FEATURES)."""
    import os
    import subprocess
    import sys
    script = (f"import sys, numpy as np; from twsbgen.batch_kernel import {name}; "
              f"sys.stdout.buffer.write({name}(np.frombuffer(sys.stdin.buffer.read())).tobytes())")
    plain = subprocess.run([sys.executable, "-c", script], input=x.tobytes(), capture_output=True,
                           env={**os.environ, "NPY_DISABLE_CPU_FEATURES": _npy_features()})
    assert plain.returncode == 0, plain.stderr.decode()
    return plain.stdout


def _npy_features():
    """numpy's SIMD dispatch targets above its baseline on this machine (X86_V3, X86_V4)."""
    from numpy._core._multiarray_umath import __cpu_dispatch__
    return " ".join(f for f in ("X86_V3", "X86_V4") if f in __cpu_dispatch__)


def test_a_scenarios_inputs_are_the_same_bytes_whatever_simd_numpy_dispatches(paper_model):
    """The reference move, case 2's pulse and the sensor noise that every run (and the GA) starts
    from, computed in a process whose numpy may use no SIMD dispatch: the same bytes. (On an
    AVX-512 CPU np.exp and np.power took code whose last bit differs from glibc's, and the
    README's full-budget tune gave another J: the move's s ** 3 is s * s * s now.)"""
    import os
    import subprocess
    import sys
    script = ("import sys; import numpy as np; from twsbgen.model import derive; "
              "from twsbgen.spec import load_robot, load_controller; "
              "from twsbgen.simulate import ClosedLoop, Scenario; "
              f"m = derive(load_robot({str(EXAMPLES / 'paper_sim.toml')!r})); "
              f"loop = ClosedLoop(m, load_controller({str(EXAMPLES / 'anpd_gains.toml')!r})); "
              "t, ref, xi, noise = loop.inputs(Scenario(case='2', with_noise=True, duration=12.0)); "
              "sys.stdout.buffer.write(np.ascontiguousarray(ref).tobytes() "
              "+ np.ascontiguousarray(xi).tobytes() + np.ascontiguousarray(noise).tobytes())")
    runs = [subprocess.run([sys.executable, "-c", script], capture_output=True,
                           env={**os.environ, **extra}) for extra in
            ({}, {"NPY_DISABLE_CPU_FEATURES": _npy_features()})]
    for run in runs:
        assert run.returncode == 0, run.stderr.decode()[-500:]
    assert runs[0].stdout == runs[1].stdout and len(runs[0].stdout) > 10_000
