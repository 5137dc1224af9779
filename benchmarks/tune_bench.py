"""GA tuning speed (issue 4): the paper's configuration against a plain C loop and solve_ivp.

Runs `twsbgen tune`'s API with Table 1's configuration (200 generations x 20, crossover 0.2,
mutation 0.8) on examples/paper_sim.toml from examples/anpd_gains.toml, cases 1 and 2, 10 s at the
0.01 s period with 1 ms RK4 substeps, and prints:

- wall time, closed-loop seconds simulated per wall second, and the time split (set-up and JIT,
  simulation: the batch calls and the Python metrics, GA bookkeeping);
- the ratio against benchmarks/closed_loop.c (the same closed loop written by hand, compiled -O2
  here, single-threaded) running exactly the gain sets the GA evaluated; the C results are checked
  against the GA's objectives;
- the ratio against a straightforward scipy.integrate.solve_ivp loop (RK45 over each control
  period with the command held, NumPy dynamics lambdified from the derived M, C, G) on a sample:
  the starting and the best gains in cases 1 and 2;
- a per-run breakdown (best of 5, interleaved): C, CasADi's map and the batch kernel on 1 and 2 threads.

Goals (issue 4): no slower than the C loop, more than 100x faster than solve_ivp.
Run: python benchmarks/tune_bench.py [--repeats N] (or make bench)
"""

from __future__ import annotations

import argparse
import ctypes
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import twsbgen  # noqa: E402,F401  (before numpy, as the CLI: it sets OpenBLAS's threads)
import numpy as np  # noqa: E402

from twsbgen import tune as T  # noqa: E402
from twsbgen.reports import tune as R  # noqa: E402
from twsbgen.model import derive  # noqa: E402
from twsbgen.simulate import ClosedLoop, Scenario  # noqa: E402
from twsbgen.spec import load_controller, load_robot  # noqa: E402
from timing import interleaved_best  # benchmarks/timing.py

GAINS_FIELDS = ("kp1", "kd1", "kp2", "kd2", "c1", "c2", "delta1", "delta2", "pitch_ref_limit",
                "torque_limit", "fall_limit", "position_scale", "angle_scale", "output_scale")
PLANT_FIELDS = ("M", "R", "Mc", "h", "g")


class Plant(ctypes.Structure):
    _fields_ = [(n, ctypes.c_double) for n in PLANT_FIELDS]


class LoggingEvaluator(T.CaseEvaluator):
    """The GA's evaluator, keeping every gain set and objective it saw and, given C loops,
    running the same gain sets through C right after each generation's runs (interleaved, so
    that the load of a shared machine hits both alike). c_seconds is then to be subtracted from
    tune's timings."""

    def __init__(self, *args, c_loops=None, **kwargs):
        super().__init__(*args, **kwargs)
        self.log, self.c_seconds = [], 0.0
        self.c_loops, self.differences = c_loops, []

    def start(self, cp_sets):      # what tune's Scorer calls (the runs go on while it ranks)
        finish = super().start(cp_sets)

        def logged(needed=None):
            J, bad = finish(needed)
            self.log.append((np.array(cp_sets), np.array(J)))
            if self.c_loops is not None:
                t0 = time.perf_counter()
                ys = [c.run(cp_sets) for c in self.c_loops]
                self.c_seconds += time.perf_counter() - t0
                fall_limit = self.closed_loop.controller.fall_limit
                parts = [c.objectives(y, fall_limit) for c, y in zip(self.c_loops, ys)]
                J_c = T.penalised_objective([p[0] for p in parts], [p[1] for p in parts],
                                            [p[2] for p in parts], sum(self.steps))
                self.differences.append(np.abs(J_c - J) / np.maximum(np.abs(J), 1e-300))
            return J, bad
        return logged

    def replay(self):
        """Wall time (s) of the compiled batch calls alone on every logged gain set, both cases
        (ClosedLoop.batch_call on 2 threads, no metrics), and of the C loops on the same sets,
        generation by generation in turn: the simulation's own cost against C's."""
        loop, kernel, c_time = self.closed_loop, 0.0, 0.0
        feeds = []
        for scenario in self.scenarios:
            t, ref, xi, noise = loop.inputs(scenario)
            feeds.append((len(t), (loop.initial_carry(scenario), ref, xi, noise)))
        for cp_sets, _ in self.log:
            t0 = time.perf_counter()
            for steps, feed in feeds:
                loop.batch_call(steps, len(cp_sets), self.threads, (*feed, cp_sets.T, loop.p0))
            t1 = time.perf_counter()
            if self.c_loops is not None:
                for c in self.c_loops:
                    c.run(cp_sets)
            kernel, c_time = kernel + t1 - t0, c_time + time.perf_counter() - t1
        return kernel, c_time


def c_library(tmp):
    gcc = shutil.which("gcc")
    if gcc is None:
        return None
    so = Path(tmp) / "closed_loop.so"
    subprocess.run([gcc, "-O2", "-shared", "-fPIC", str(ROOT / "benchmarks" / "closed_loop.c"),
                    "-o", str(so), "-lm"], check=True)
    lib = ctypes.CDLL(str(so))
    lib.closed_loop_batch.restype = None
    return lib


class CLoop:
    """benchmarks/closed_loop.c on the inputs of a scenario, for gain sets in control_names order."""

    def __init__(self, lib, loop: ClosedLoop, scenario: Scenario):
        self.lib, self.loop, self.scenario = lib, loop, scenario
        t, ref, xi, noise = loop.inputs(scenario)
        if loop.numeric.k != 1 or loop.measurement_delay or loop.actuation_delay:
            raise SystemExit("the C loop is written for paper_sim (one disturbance, no delays)")
        self.steps = len(t)
        self.ref = np.ascontiguousarray(ref.T)
        self.xi = np.ascontiguousarray(xi.T)
        self.x_ref = ref[0]
        self.carry = np.ascontiguousarray(loop.initial_carry(scenario))
        P = dict(zip(loop.numeric.parameter_names, loop.numeric.p0))
        self.plant = Plant(*(P[n] for n in PLANT_FIELDS))
        c = loop.controller
        self.c = (c.c1, c.c2)

    def gains(self, cp_sets):
        names = self.loop.control_names
        g = np.zeros((len(cp_sets), len(GAINS_FIELDS)))
        for j, name in enumerate(GAINS_FIELDS):
            g[:, j] = self.c[0] if name == "c1" else self.c[1] if name == "c2" else \
                cp_sets[:, names.index(name)]
        return np.ascontiguousarray(g)

    def run(self, cp_sets):
        """(J squared, fallen, fall fraction) per gain set; y is 6 x steps per run."""
        g = self.gains(cp_sets)
        y = np.zeros((len(cp_sets), self.steps, 6))
        dp = ctypes.POINTER(ctypes.c_double)
        loop = self.loop
        self.lib.closed_loop_batch(ctypes.byref(self.plant), g.ctypes.data_as(dp), len(cp_sets),
                                   self.steps, loop.substeps, ctypes.c_double(loop.dt),
                                   self.carry.ctypes.data_as(dp), self.ref.ctypes.data_as(dp),
                                   self.xi.ctypes.data_as(dp), y.ctypes.data_as(dp))
        return y

    def objectives(self, y, fall_limit):
        x, pitch = y[:, :, 0], y[:, :, 1]
        J = np.sum((self.x_ref - x) ** 2, axis=1) + np.sum(pitch ** 2, axis=1)
        over = np.abs(pitch) > fall_limit
        fallen = over.any(axis=1)
        first = np.where(fallen, over.argmax(axis=1), self.steps)
        return J, fallen, first * self.loop.controller.period / self.scenario.duration


def ivp_run(model, loop: ClosedLoop, scenario: Scenario, cp, **tolerances):
    """A straightforward solve_ivp loop: RK45 (default tolerances unless given) over each control
    period with the command held; NumPy dynamics from the derived M, C, G; the law written out
    in Python."""
    import sympy as sp
    from scipy.integrate import solve_ivp

    spec = model.spec
    syms = spec.q + spec.qd + spec.u + spec.xi + spec.p
    mats = sp.lambdify(syms, [model.mass_matrix, model.coriolis_matrix * sp.Matrix(spec.qd),
                              model.gravity_vector, model.generalized_forces,
                              model.disturbance_forces], "numpy")
    p = list(loop.numeric.p0)
    P = dict(zip(loop.numeric.parameter_names, p))
    t, ref, xi, noise = loop.inputs(scenario)
    amp = loop.pulse_amplitude(scenario) if scenario.case == "2" else 0.0

    def xi_of(time_):
        return amp * np.exp(-(time_ - scenario.pulse_centre) ** 2 / scenario.pulse_width ** 3)

    def f(time_, x, u):
        M, Cq, G, Q, D = mats(*x, *u, xi_of(time_), *p)
        qdd = np.linalg.solve(np.array(M, float),
                              (np.array(Q, float) + np.array(D, float) - np.array(Cq, float)
                               - np.array(G, float)).ravel())
        return np.concatenate([x[3:], qdd])

    names = loop.control_names
    k = dict(zip(names, cp))
    c1, c2 = loop.controller.c1, loop.controller.c2

    def fal(e, gain, c, delta):
        return gain * e * abs(e) ** (c - 1) if abs(e) > delta else gain * delta ** (c - 1) * e

    x = np.zeros(6)
    x[2] = scenario.initial_tilt
    fallen, xs, pitches = False, [], []
    R = P["R"]
    for n, tn in enumerate(t):
        position, velocity = R * (x[0] + x[1]) / 2, R * (x[3] + x[4]) / 2
        e1, e1d = ref[0, n] - position, ref[1, n] - velocity
        outer = fal(e1, k["kp1"], c1, k["delta1"]) + fal(e1d, k["kd1"], c2, k["delta2"])
        pitch_ref = min(max(outer, -k["pitch_ref_limit"]), k["pitch_ref_limit"])
        command = -(fal(pitch_ref - x[2], k["kp2"], c1, k["delta1"])
                    + fal(-x[5], k["kd2"], c2, k["delta2"]))
        ff = R * ref[2, n] * (4 * P["M"] + P["Mc"]) / 2
        fallen = fallen or abs(x[2]) > k["fall_limit"]
        torque = 0.0 if fallen else min(max(command / 2 + ff, -k["torque_limit"]), k["torque_limit"])
        xs.append(position)
        pitches.append(x[2])
        sol = solve_ivp(f, (tn, tn + loop.controller.period), x, args=((torque, torque),),
                        **tolerances)
        x = sol.y[:, -1]
    xs, pitches = np.array(xs), np.array(pitches)
    return float(np.sum((ref[0] - xs) ** 2) + np.sum(pitches ** 2)), fallen


def run_tune(model, controller, config, loop, c_loops):
    evaluator = LoggingEvaluator(loop, config.cases, config.objective, threads=2, c_loops=c_loops)
    result = T.tune(model, controller, config, evaluator=evaluator, closed_loop=loop)
    # The C runs happened inside the evaluator calls: take them out of tune's figures.
    result.wall_seconds -= evaluator.c_seconds
    result.simulation_seconds -= evaluator.c_seconds
    return result, evaluator


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=1,
                        help="run the GA (with the C loop interleaved) this many times, keep the best")
    parser.add_argument("--generations", type=int, default=200)
    parser.add_argument("--population", type=int, default=20)
    args = parser.parse_args()

    import os
    model = derive(load_robot(ROOT / "examples" / "paper_sim.toml"))
    controller = load_controller(ROOT / "examples" / "anpd_gains.toml")
    config = T.GAConfig(generations=args.generations, population=args.population)
    print(f"GA: {config.generations} generations x {config.population}, crossover "
          f"{config.crossover}, mutation {config.mutation}, cases 1 and 2, 10 s at "
          f"{controller.period} s, RK4 step {controller.integration_step} s "
          f"({controller.substeps} substeps); load average before: "
          f"{', '.join(f'{v:.2f}' for v in os.getloadavg())}")

    from twsbgen import cache
    warm = cache.enabled() and any(cache.directory("functions").iterdir())
    t0 = time.perf_counter()
    loop = ClosedLoop(model, controller, compile=True)
    T.CaseEvaluator(loop, config.cases)        # builds and JIT-compiles the run functions
    build = time.perf_counter() - t0
    tmp = tempfile.TemporaryDirectory()
    lib = c_library(tmp.name)
    scenarios = [Scenario(case=c) for c in config.cases]
    c_loops = [CLoop(lib, loop, s) for s in scenarios] if lib is not None else None
    tunes = [run_tune(model, controller, config, loop, c_loops) for _ in range(args.repeats)]
    result, evaluator = min(tunes, key=lambda te: te[0].wall_seconds)
    assert all(R.history_csv(r) == R.history_csv(result) for r, _ in tunes)
    wall = result.wall_seconds
    # runs simulated: tune answers a repeated gain set from its memo
    runs = result.evaluations - result.repeats * evaluator.runs_per_set
    simulated = runs * 10.0
    calls, c_replayed = evaluator.replay()
    print(f"set-up: build the closed loop and JIT-compile the two run functions: {build:.2f} s "
          "(once per process; not in the figures below)")
    print(f"\n## twsbgen tune (the batch kernel on 2 threads), best of {args.repeats}; "
          "C time taken out")
    print(f"J {result.best_objective:.6g} from {result.initial_objective:.6g}; {runs} closed-loop "
          f"runs, {simulated:.0f} s simulated ({result.repeats} repeated gain sets from the memo)")
    print(f"wall time            {wall:8.2f} s   ({simulated / wall:,.0f} simulated s per wall s; "
          f"all runs: {', '.join(f'{r.wall_seconds:.2f}' for r, _ in tunes)} s)")
    print(f"  simulation         {result.simulation_seconds:8.2f} s   "
          f"({100 * result.simulation_seconds / wall:.0f} %: starting the runs, then waiting for "
          "them and their ranking figures; the margins are computed while they run)")
    print(f"  (the same runs' batch calls alone, replayed after the GA: {calls:.2f} s, "
          f"{1e3 * calls / runs:.3f} ms per run)")
    print(f"  ranking, breeding  {result.ga_seconds:8.2f} s   "
          f"({100 * result.ga_seconds / wall:.1f} %: the margins' figures, varOr, selBest, "
          "statistics, progress)")
    print(f"  set-up, checks     {wall - result.simulation_seconds - result.ga_seconds:8.2f} s")

    if c_loops is None:
        print("\ngcc not found: the C comparison is skipped")
    else:
        c_seconds = evaluator.c_seconds
        differences = np.concatenate(evaluator.differences)
        start, best = (loop.control_parameters(**g) for g in (result.initial_gains, result.gains))
        stable = []
        for c in c_loops:
            y = c.run(np.vstack([start, best]))
            J_c = c.objectives(y, controller.fall_limit)[0]
            from twsbgen.simulate import objective
            J_k = np.array([objective(loop.simulate(c.scenario, cp=cp)) for cp in (start, best)])
            stable.append(np.max(np.abs(J_c - J_k) / J_k))
        print(f"\n## plain C loop (benchmarks/closed_loop.c, gcc -O2, 1 thread), the same {runs} "
              "runs, interleaved generation by generation with the GA's")
        print(f"C time               {c_seconds:8.2f} s   ({simulated / c_seconds:,.0f} simulated s "
              f"per wall s, {1e3 * c_seconds / runs:.3f} ms per run)")
        print(f"J, C vs CasADi: starting and best gains agree to {max(stable):.1e} (relative); "
              f"{np.mean(differences < 1e-9):.0%} of all evaluated gain sets agree to 1e-9, the "
              "others are high-gain limit cycles on the torque clamp, chaotic, where the two 3x3 "
              "solves' rounding differences (1e-16) grow after about a second")
        print(f"ratio C time / tune wall time         {c_seconds / wall:6.2f}x  (goal >= 1)")
        print(f"ratio C time / (tune wall + set-up)   {c_seconds / (wall + build):6.2f}x  (set-up "
              f"{build:.2f} s, {'compiled functions from the disk cache' if warm else 'cold cache'})")
        print(f"ratio C time / tune simulation time   {c_seconds / result.simulation_seconds:6.2f}x")
        print(f"ratio C time / batch call time        {c_replayed / calls:6.2f}x  (replayed "
              f"in turns: C {c_replayed:.2f} s, batch calls {calls:.2f} s)")
        print(f"tune wall / C time                    {wall / c_seconds:6.3f}   (issue 28: at "
              f"most 0.12); batch calls / C {calls / c_replayed:.3f}")

        # Per-run cost, interleaved so that machine load hits all three alike.
        cp20 = evaluator.log[-1][0]
        c2 = c_loops[-1]
        inputs = loop.inputs(scenarios[-1])
        steps = len(inputs[0])
        feed = (loop.initial_carry(scenarios[-1]), inputs[1], inputs[2], inputs[3],
                cp20.T, loop.numeric.p0)
        calls = {"C, 1 thread": lambda: c2.run(cp20),
                 "CasADi map, 1 thread": lambda: loop.batch_call(steps, len(cp20), 1, feed, False),
                 "CasADi map, 2 threads": lambda: loop.batch_call(steps, len(cp20), 2, feed, False),
                 "kernel, 1 thread": lambda: loop.batch_call(steps, len(cp20), 1, feed),
                 "kernel, 2 threads": lambda: loop.batch_call(steps, len(cp20), 2, feed)}
        rows = interleaved_best(calls)
        print(f"per run, one batch of {len(cp20)} (case 2), best of 5 interleaved:")
        base = rows["C, 1 thread"]
        for name, v in rows.items():
            print(f"  {name:22s} {1e3 * v / len(cp20):7.3f} ms   C / this {base / v:5.2f}x")
    tmp.cleanup()

    # solve_ivp on the starting and the best gains, cases 1 and 2 (stable runs: J comparable).
    from twsbgen.simulate import objective
    ivp_seconds, notes, count = 0.0, [], 0
    for name, gains in (("start", result.initial_gains), ("best", result.gains)):
        cp = loop.control_parameters(**gains)
        for scenario in scenarios:
            t0 = time.perf_counter()
            J_ivp, fell = ivp_run(model, loop, scenario, cp)
            ivp_seconds += time.perf_counter() - t0
            count += 1
            notes.append(f"{name} gains, case {scenario.case}: J solve_ivp {J_ivp:.6g}, "
                         f"RK4 1 ms {objective(loop.simulate(scenario, cp=cp)):.6g}"
                         f"{' (falls)' if fell else ''}")
    per_ivp = ivp_seconds / count
    per_tune = wall / runs
    print(f"\n## solve_ivp loop (RK45, default tolerances, one call per control period), {count} runs")
    print(f"solve_ivp            {per_ivp:8.3f} s per run ({10.0 / per_ivp:.1f} simulated s per wall s)")
    for n in notes:
        print(f"  {n}")
    print(f"ratio solve_ivp / tune, per run (tune wall incl. GA)   {per_ivp / per_tune:8.0f}x  (goal > 100)")
    print(f"load average after: {', '.join(f'{v:.2f}' for v in os.getloadavg())}")


if __name__ == "__main__":
    main()
