"""The batched closed loop near hardware speed (issue 14, item 3): the vectorised batch kernel
(twsbgen.batch_kernel) against CasADi's compiled map (the path before it) and the hand-written C
loop (benchmarks/closed_loop.c), all in this process, printed as ratios.

1. Table 1's GA (200 generations x 20, cases 1 and 2: 8040 runs of 10 s at the 0.01 s period,
   1 ms RK4 substeps; tune simulates each distinct gain set once and answers a repeated one
   from its memo) on examples/paper_sim.toml from examples/anpd_gains.toml, run by
   twsbgen.tune with the kernel (the default) and with CasADi's map (``kernel=False``): wall
   time, its split, and whether both find the same gains. Then a third GA whose every batch is
   followed by the same gain sets through CasADi's map and the C loop, interleaved so that the
   load of the shared machine hits all three alike: the batch calls alone, and how far the
   kernel's runs are from CasADi's. Goal: the GA <= 3 s on 2 cores (<= 0.375 ms per run).
2. Per run on one batch of 20 (best of 5, interleaved): C 1 thread, CasADi 1 and 2 threads,
   kernel 1 and 2 threads.
3. Robustness-style: ClosedLoop.batch on 2 x 1000 robots (every mass and length of paper_sim
   drawn in +-20 %, Cases 1 and 2 of examples/robustness.toml), kernel against CasADi's map; and
   a whole campaign (examples/robustness.toml, 10^4 draws = 2 x 10^4 closed loops, warm-up
   included) with each. Goal: >= 5000 closed loops of 10 s per second on 2 cores.

Section 3 also prints the CPU time (all threads) per closed loop: on a shared machine the wall
time says how busy the cores were, the CPU time what the work costs; 2 / (CPU s per loop) is what
2 free cores could at most reach.

Run: python benchmarks/batch_bench.py [--generations N] [--draws N] [--robustness-only]
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from twsbgen import batch_kernel  # noqa: E402
from twsbgen import tune as T  # noqa: E402
from twsbgen.model import derive  # noqa: E402
from twsbgen.simulate import ClosedLoop, Scenario  # noqa: E402
from twsbgen.spec import load_controller, load_robot  # noqa: E402
from timing import TimedMethod, interleaved_best  # noqa: E402
from tune_bench import CLoop, c_library  # noqa: E402


def load():
    return ", ".join(f"{v:.2f}" for v in os.getloadavg())


class Interleaved(T.CaseEvaluator):
    """The GA's evaluator (kernel path), and after each generation's runs the same gain sets
    through the kernel alone (timed: the batch calls without their metrics), CasADi's map and
    the C loop (each timed apart)."""

    def __init__(self, loop, cases, c_loops):
        super().__init__(loop, cases, threads=2)
        self.c_loops = c_loops
        self.kernel_s = self.casadi_s = self.c_s = 0.0
        self.differences = []

    def start(self, cp_sets):      # what tune's Scorer calls
        finish = super().start(cp_sets)

        def compared(needed=None):
            J, bad = finish(needed)
            self.compare(np.atleast_2d(cp_sets))
            return J, bad
        return compared

    def compare(self, cp_sets):
        for scenario, steps, c in zip(self.scenarios, self.steps, self.c_loops or [None] * 2):
            t, ref, xi, noise = self.closed_loop.inputs(scenario)
            feed = (self.closed_loop.initial_carry(scenario), ref, xi, noise, cp_sets.T,
                    self.closed_loop.numeric.p0)
            start = time.perf_counter()
            casadi = self.closed_loop.batch_call(steps, len(cp_sets), 2, feed, kernel=False)
            self.casadi_s += time.perf_counter() - start
            start = time.perf_counter()
            kernel = self.closed_loop.batch_call(steps, len(cp_sets), 2, feed)
            self.kernel_s += time.perf_counter() - start
            scale = np.abs(casadi).reshape(6, len(cp_sets), steps).max(axis=2)
            diff = np.abs(kernel - casadi).reshape(6, len(cp_sets), steps).max(axis=2)
            self.differences.append(np.max(diff[:5] / np.maximum(scale[:5], 1e-300), axis=0))
            if c is not None:
                start = time.perf_counter()
                c.run(cp_sets)
                self.c_s += time.perf_counter() - start


def ga(model, controller, generations, population):
    config = T.GAConfig(generations=generations, population=population)
    start = time.perf_counter()
    loop = ClosedLoop(model, controller, compile=True)
    T.CaseEvaluator(loop, config.cases)          # builds (JIT-compiles) the run functions
    loop.batch(Scenario(), np.tile(loop.control_parameters(), (2, 1)))     # and the kernel
    setup = time.perf_counter() - start
    print(f"## Table 1's GA: {generations} x {population}, cases 1 and 2 (set-up once per "
          f"process: closed loop, run functions and kernel {setup:.2f} s)")

    # The GA itself, with the kernel (today's default) and with CasADi's map (the path before).
    results = {}
    for kernel in (True, False):
        loop = ClosedLoop(model, controller, compile=True)
        if kernel:      # the kernel GA's loop split: the metrics, the rest
            metrics = TimedMethod(loop, "runs_metrics")
        else:
            inner = type(loop).start_batch_call.__get__(loop)
            loop.start_batch_call = lambda *a, kernel=True, eager=True: inner(*a[:4], kernel=False)
        evaluator = T.CaseEvaluator(loop, config.cases, threads=2)
        results[kernel] = T.tune(model, controller, config, evaluator=evaluator, closed_loop=loop)
    # runs simulated: tune answers a repeated gain set from its memo (the same GA either way)
    runs = results[True].evaluations - results[True].repeats * len(config.cases)
    print(f"{'':36s} {'wall s':>7} {'GA loop s':>9} {'ms/run':>7} {'simulation s':>12} "
          f"{'GA s':>6} {'tune set-up s':>13}   (load {load()})")
    for kernel, r in results.items():
        loop_s = r.simulation_seconds + r.ga_seconds
        print(f"  {'tune, kernel' if kernel else 'tune, CasADi map (before)':34s} "
              f"{r.wall_seconds:7.2f} {loop_s:9.2f} {1e3 * loop_s / runs:7.3f} "
              f"{r.simulation_seconds:12.2f} {r.ga_seconds:6.2f} {r.setup_seconds:13.2f}")
    new, old = results[True], results[False]
    rest = new.simulation_seconds + new.ga_seconds - metrics.seconds
    print(f"  kernel GA loop: the ranking's metrics {metrics.seconds:.2f} s, the rest {rest:.2f} s "
          "(the batch calls, which run while tune computes the margins, GA bookkeeping, objectives)")
    ratio = (old.simulation_seconds + old.ga_seconds) / (new.simulation_seconds + new.ga_seconds)
    print(f"  GA loop (simulation + GA bookkeeping, {runs} runs simulated of "
          f"{new.evaluations}; {new.repeats} repeated sets from the memo): kernel {ratio:.2f}x faster "
          f"(goal: <= 3 s); tune's own set-up (band stability, LQR seed) and final check are "
          f"the rest of the wall time")
    same = new.gains == old.gains
    print(f"  best gains: {'the same' if same else 'different'} ({new.gains} J {new.best_objective:.9g}"
          + ("" if same else f"; CasADi map: {old.gains} J {old.best_objective:.9g}") + ")")

    # The batch calls alone, on exactly the GA's gain sets, interleaved with CasADi and C.
    tmp = tempfile.TemporaryDirectory()
    lib = c_library(tmp.name)
    loop = ClosedLoop(model, controller, compile=True)
    scenarios = [Scenario(case=c) for c in config.cases]
    c_loops = [CLoop(lib, loop, s) for s in scenarios] if lib is not None else None
    evaluator = Interleaved(loop, config.cases, c_loops)
    T.tune(model, controller, config, evaluator=evaluator, closed_loop=loop)
    diffs = np.concatenate(evaluator.differences)
    print(f"\nthe batch calls alone, on the same {runs} runs, interleaved generation by generation "
          f"(load {load()}):")
    print(f"  kernel, 2 threads            {evaluator.kernel_s:7.2f} s  "
          f"({1e3 * evaluator.kernel_s / runs:.3f} ms per run)")
    print(f"  CasADi's map, 2 threads      {evaluator.casadi_s:7.2f} s  "
          f"(kernel {evaluator.casadi_s / evaluator.kernel_s:.2f}x faster)")
    if c_loops is not None:
        print(f"  plain C loop, 1 thread       {evaluator.c_s:7.2f} s  "
              f"(kernel {evaluator.c_s / evaluator.kernel_s:.2f}x faster)")
    print(f"  kernel vs CasADi, all {len(diffs)} runs (largest |difference| / the run's largest "
          f"|value|, worst output): median {np.median(diffs):.1e}; within 1e-12 "
          f"{np.mean(diffs <= 1e-12):.1%}, within 1e-9 {np.mean(diffs <= 1e-9):.1%}; worst "
          f"{diffs.max():.1e} (falling, limit-cycle and chattering runs amplify the vector "
          "sin/cos's last-bit differences)")
    return tmp, loop, c_loops, scenarios


def per_run(loop, c_loops, scenarios, count=20):
    rng = np.random.default_rng(20)
    bounds = np.array(list(T.TABLE1_BOUNDS.values()))
    cp = np.tile(loop.control_parameters(), (count, 1))
    cp[:, :4] = rng.uniform(bounds[:, 0], bounds[:, 1], (count, 4))
    scenario = scenarios[-1]
    t, ref, xi, noise = loop.inputs(scenario)
    feed = (loop.initial_carry(scenario), ref, xi, noise, cp.T, loop.numeric.p0)
    steps = len(t)
    calls = {"CasADi map, 1 thread": lambda: loop.batch_call(steps, count, 1, feed, kernel=False),
             "CasADi map, 2 threads": lambda: loop.batch_call(steps, count, 2, feed, kernel=False),
             "kernel, 1 thread": lambda: loop.batch_call(steps, count, 1, feed),
             "kernel, 2 threads": lambda: loop.batch_call(steps, count, 2, feed)}
    if c_loops is not None:
        calls = {"C loop, 1 thread": lambda: c_loops[-1].run(cp), **calls}
    rows = interleaved_best(calls)
    base_name = "C loop, 1 thread" if c_loops is not None else "CasADi map, 1 thread"
    base = rows[base_name]
    print(f"\n## per run, one batch of {count} random Table 1 gain sets (case 2), best of 5 "
          f"interleaved (load {load()}); kernel: {loop._batch_kernel.target}")
    for name, v in rows.items():
        print(f"  {name:22s} {1e3 * v / count:7.3f} ms   {base_name} / this "
              f"{base / v:5.2f}x")


def cpu_seconds():
    """CPU time (user + system) of this process, all threads: what the work costs whatever else
    shares the cores."""
    t = os.times()
    return t.user + t.system


def robustness(model, controller, draws):
    from twsbgen import robustness as rb
    camp_path = ROOT / "examples" / "robustness.toml"
    spec = load_robot(ROOT / "examples" / "paper_sim.toml")
    campaign = rb.load_campaign(camp_path, spec)
    scenarios = [campaign.make_scenario(c) for c in ("1", "2")]
    loop = ClosedLoop(model, controller, compile=True)
    rng = np.random.default_rng(7)
    p = np.tile(loop.numeric.p0, (1000, 1))
    vary = [i for i, n in enumerate(loop.numeric.parameter_names) if n != "g"]
    p[:, vary] *= rng.uniform(0.8, 1.2, (1000, len(vary)))
    rates, cpu = {}, {}
    for kernel in (True, False):
        for s in scenarios:                                     # warm-up at the timed size
            loop.batch(s, p_sets=p, threads=2, kernel=kernel)
        start, busy = time.perf_counter(), cpu_seconds()
        for s in scenarios:
            loop.batch(s, p_sets=p, threads=2, kernel=kernel)
        rates[kernel] = 2000 / (time.perf_counter() - start)
        cpu[kernel] = (cpu_seconds() - busy) / 2000
    print(f"\n## robustness-style: ClosedLoop.batch, 2 x 1000 robots (+-20 % masses and lengths), "
          f"Cases 1 and 2, 2 threads, metrics included (load {load()})")
    print(f"  CasADi map  {rates[False]:7.0f} closed loops/s   CPU {1e3 * cpu[False]:.3f} ms per loop")
    print(f"  kernel      {rates[True]:7.0f} closed loops/s   CPU {1e3 * cpu[True]:.3f} ms per loop"
          f"   ({rates[True] / rates[False]:.2f}x)")

    out = Path(tempfile.mkdtemp(prefix="twsbgen-bbench-"))
    seconds, cpu = {}, {}
    build = batch_kernel.build
    for kernel in (False, True):
        batch_kernel.build = build if kernel else (lambda period: None)
        plan = rb.make_plan(ROOT / "examples" / "paper_sim.toml",
                            [ROOT / "examples" / "anpd_gains.toml"], camp_path, samples=draws,
                            seed=1, chunk_size=1000)
        rb.runner._ENGINES.clear()
        start, busy = time.perf_counter(), cpu_seconds()
        table = rb.run_campaign(plan, out / str(kernel), None, threads=2, progress=False,
                                write_outputs=False)
        seconds[kernel] = time.perf_counter() - start
        loops = len(table["sample"])
        cpu[kernel] = (cpu_seconds() - busy) / loops
    batch_kernel.build = build
    print(f"  campaign examples/robustness.toml, {draws} draws = {loops} closed loops, warm-up "
          f"(derive, compile 4 delay variants, from the disk cache when there) included "
          f"(load {load()}):")
    for kernel in (False, True):
        print(f"    {'kernel' if kernel else 'CasADi map':10s} {seconds[kernel]:6.1f} s  "
              f"{loops / seconds[kernel]:7.0f} closed loops/s   CPU {1e3 * cpu[kernel]:.3f} ms "
              f"per loop (2 free cores: at most {2 / cpu[kernel]:.0f} loops/s)")
    print(f"    kernel / CasADi: {seconds[False] / seconds[True]:.2f}x (goal >= 5000 loops/s)")


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--generations", type=int, default=200)
    parser.add_argument("--population", type=int, default=20)
    parser.add_argument("--draws", type=int, default=10_000)
    parser.add_argument("--robustness-only", action="store_true", help="section 3 only")
    args = parser.parse_args()
    print(f"load average at start: {load()} (2 shared cores)")
    model = derive(load_robot(ROOT / "examples" / "paper_sim.toml"))
    controller = load_controller(ROOT / "examples" / "anpd_gains.toml")
    if not args.robustness_only:
        tmp, loop, c_loops, scenarios = ga(model, controller, args.generations, args.population)
        per_run(loop, c_loops, scenarios)
        tmp.cleanup()
    robustness(model, controller, args.draws)
    print(f"load average at the end: {load()}")


if __name__ == "__main__":
    main()
