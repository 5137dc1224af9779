"""Closed-loop simulation speed: one 10 s run and batches, against a per-step Python loop.

The baseline runs the same closed loop one control period at a time from Python (the CasADi
period function called N times), i.e. what a straightforward simulator would do.
Run: python benchmarks/simulate_bench.py
"""

from pathlib import Path

import numpy as np

from twsbgen.model import derive
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import load_controller, load_robot
from timing import best_of  # benchmarks/timing.py

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def main():
    model = derive(load_robot(EXAMPLES / "paper_sim.toml"))
    controller = load_controller(EXAMPLES / "anpd_gains.toml")
    scenario = Scenario(case="2")
    interp = ClosedLoop(model, controller)
    loop = ClosedLoop(model, controller, compile=True)
    t, ref, xi, noise = interp.inputs(scenario)
    cp, p = interp.control_parameters(), interp.numeric.p0
    f = interp.period_function

    def python_loop():
        carry = interp.initial_carry(scenario)
        for i in range(len(t)):
            carry, _ = f(carry, ref[:, i], xi[:, i], noise[:, i], cp, p)

    t_python = best_of(python_loop, 1)
    t_single = best_of(lambda: interp.simulate(scenario))
    loop.simulate(scenario)
    t_single_jit = best_of(lambda: loop.simulate(scenario))
    sim_seconds = scenario.duration
    print("one 10 s ANPD run, case 2, 0.01 s period, 1 ms RK4 substeps:")
    print(f"  per-period Python loop      {t_python * 1e3:8.1f} ms  (baseline)")
    print(f"  mapaccum, interpreted       {t_single * 1e3:8.1f} ms  ({t_python / t_single:6.1f}x)")
    print(f"  mapaccum, JIT period        {t_single_jit * 1e3:8.1f} ms  ({t_python / t_single_jit:6.1f}x)")
    for count in (20, 200):
        cps = np.tile(cp, (count, 1))
        loop.batch(scenario, cps)
        t_batch = best_of(lambda: loop.batch(scenario, cps))
        print(f"  batch of {count:4d}, JIT, 2 threads {t_batch * 1e3:8.1f} ms  "
              f"({count * t_python / t_batch:6.1f}x; {count * sim_seconds / t_batch:8.0f} simulated s per wall s)")


if __name__ == "__main__":
    main()
