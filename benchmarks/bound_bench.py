"""The optimal-control bound and the region-of-attraction map: solve times against in-process
baselines.

OCP (twsbgen.bound.optimal_bound, paper_sim with anpd_gains.toml, warm started from the ANPD
run): ipopt's derivatives compiled (one period's Jacobian and Lagrangian Hessian in C, mapped
over the N periods) against CasADi's AD of the mapped period in its virtual machine, the path
twsbgen used before. 1 s horizon (100 intervals): both solved to the end. 10 s (1,000
intervals, the paper's scenarios): the compiled path solved to the end for cases 1 and 2; the
virtual machine for --vm-iterations iterations (it takes minutes to the end; --vm-full runs it),
compared per iteration.

ROA map (twsbgen.analysis.roa.roa_outcomes, 20 s runs, ANPD): 10^4 initial states in batches of
one compiled function, against the single-run loop (ClosedLoop.simulate, compiled, one
initial state at a time, timed on --single-runs states and scaled).

Run: python benchmarks/bound_bench.py [--skip-roa] [--skip-ocp] [--vm-full]
"""

import argparse
import math
import os
import time
from pathlib import Path

import numpy as np

from twsbgen.analysis import roa
from twsbgen.bound import law_runs, optimal_bound
from twsbgen.model import derive
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller, load_robot

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def per_evaluation(b, name):
    calls, seconds = b.timings.get(name, (0, 0.0))
    return 1e3 * seconds / calls if calls else float("nan")


def describe(label, b):
    print(f"  {label:34s} {b.iterations:4d} iterations {b.solve_time:7.1f} s  "
          f"({b.solve_time / max(b.iterations, 1) * 1e3:6.0f} ms/iteration; Hessian "
          f"{per_evaluation(b, 'nlp_hess_l'):6.1f} ms, Jacobian {per_evaluation(b, 'nlp_jac_g'):6.1f} ms "
          f"per evaluation) objective {b.objective:.8g} {b.status}")


def ocp(model, c, vm_iterations, vm_full):
    print("OCP bound, paper_sim, anpd_gains.toml, warm start: the ANPD run")
    for duration, cases in ((1.0, ("1",)), (10.0, ("1", "2"))):
        for case in cases:
            scenario = Scenario(case=case, duration=duration,
                                pulse_amplitude=23 * math.pi / 180 if case == "2" else None)
            _, starts = law_runs(model, {"anpd": c.replace(law="anpd")}, scenario)
            print(f" {duration:g} s horizon ({int(round(duration / c.period))} intervals), case {case}:")
            optimal_bound(model, c, scenario, starts, max_iter=1)        # compile (or load) first
            fast = optimal_bound(model, c, scenario, starts, derivatives="compiled")
            describe("compiled derivatives", fast)
            full = duration < 2 or vm_full
            slow = optimal_bound(model, c, scenario, starts, derivatives="casadi",
                                 max_iter=1000 if full else vm_iterations)
            describe("virtual machine (baseline)" + ("" if full else f", {vm_iterations} it."), slow)
            per_it = (slow.solve_time / max(slow.iterations, 1)) / (fast.solve_time / max(fast.iterations, 1))
            whole = f"; whole solve {slow.solve_time / fast.solve_time:.1f}x" if full else ""
            print(f"  ratio: {per_it:.1f}x per iteration{whole}; objectives differ by "
                  f"{abs(fast.objective - slow.objective) / abs(slow.objective):.1e} (relative)"
                  + ("" if full else " (baseline not converged)"))


def roa_map(model, c, runs, single_runs, duration=20.0):
    print(f"ROA map, ANPD, {runs} runs of {duration:g} s from (pitch, pitch rate) on a grid")
    loop = ClosedLoop(model, c.replace(law="anpd"), compile=True)
    side = int(round(math.sqrt(runs)))
    P, R = np.meshgrid(np.linspace(-0.8, 0.8, side), np.linspace(-5, 5, side))
    roa.roa_outcomes(loop, P.ravel()[:500], R.ravel()[:500], duration)   # compile first
    start = time.perf_counter()
    codes = roa.roa_outcomes(loop, P.ravel(), R.ravel(), duration)
    t_map = time.perf_counter() - start
    pick = np.random.default_rng(0).choice(P.size, single_runs, replace=False)
    loop.simulate(Scenario(case="1", reference="none", duration=duration))
    start = time.perf_counter()
    for i in pick:
        # the single-run loop starts from a tilt only; the rate does not change its cost
        loop.simulate(Scenario(case="1", reference="none", duration=duration,
                               initial_tilt=float(P.ravel()[i])))
    t_single = (time.perf_counter() - start) / single_runs * P.size
    print(f"  single-run loop (baseline)  {t_single:8.1f} s (scaled from {single_runs} runs)")
    print(f"  batched map                 {t_map:8.1f} s  ({t_single / t_map:.1f}x; "
          f"{P.size * duration / t_map:,.0f} simulated s per wall s)")
    print(f"  outcomes: {roa.outcome_counts(codes)}")


def main():
    parser = argparse.ArgumentParser()
    parser.add_argument("--skip-ocp", action="store_true")
    parser.add_argument("--skip-roa", action="store_true")
    parser.add_argument("--vm-iterations", type=int, default=10)
    parser.add_argument("--vm-full", action="store_true")
    parser.add_argument("--runs", type=int, default=10_000)
    parser.add_argument("--single-runs", type=int, default=100)
    args = parser.parse_args()
    print(f"load average before: {open('/proc/loadavg').read().split()[:3]} on {os.cpu_count()} cores")
    model = derive(load_robot(EXAMPLES / "paper_sim.toml"))
    c = load_controller(EXAMPLES / "anpd_gains.toml")
    if not args.skip_ocp:
        ocp(model, c, args.vm_iterations, args.vm_full)
    if not args.skip_roa:
        roa_map(model, c, args.runs, args.single_runs)
    print(f"load average after: {open('/proc/loadavg').read().split()[:3]}")


if __name__ == "__main__":
    main()
