"""What the margin ranking of issue 25 costs tune: Table 1's GA on examples/paper_sim.toml from
examples/paper_ga_gains.toml (200 generations x 20, cases 1 and 2 with the gravity_23deg pulse,
which some sets survive) ranked by the default margins and by the runs alone
(--require-margins none), in this process, and one generation's margin figures against its
spectral radii (twsbgen.analysis.BandStability). Prints times and ratios.

Run: python benchmarks/margins_bench.py
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def main():
    from twsbgen import tune as T
    from twsbgen.analysis import BandStability
    from twsbgen.model import derive
    from twsbgen.simulate import ClosedLoop
    from twsbgen.spec import load_controller, load_robot

    model = derive(load_robot(EXAMPLES / "paper_sim.toml"))
    start = load_controller(EXAMPLES / "paper_ga_gains.toml")
    loop = ClosedLoop(model, start, compile=True)
    runs = {}
    for name, requirement in (("runs alone", "none"), ("margins", "default")):
        config = T.GAConfig(pulse="gravity_23deg", requirement=requirement)
        T.tune(model, start, T.GAConfig(generations=1, population=4, pulse="gravity_23deg"),
               closed_loop=loop)                  # JIT and caches warm
        runs[name] = T.tune(model, start, config, closed_loop=loop)
    print("Table 1's GA (200 x 20), paper_sim.toml from paper_ga_gains.toml, gravity_23deg:")
    for name, r in runs.items():
        print(f"  {name:10s} wall {r.wall_seconds:6.2f} s, simulation {r.simulation_seconds:6.2f} s, "
              f"GA bookkeeping {r.ga_seconds:5.2f} s, J {r.best_objective:.6g}")
    base, with_margins = runs["runs alone"], runs["margins"]
    print(f"  wall ratio margins / runs alone: {with_margins.wall_seconds / base.wall_seconds:.2f}")

    stability = BandStability(model, start.replace(law="anpd"))
    rng = np.random.default_rng(0)
    sets = [dict(zip(T.GENES, g)) for g in rng.uniform(0, [2, 1, 30, 10], (20, 4))]
    stability.figures(sets)

    def best_of(f, repeats=20):
        times = []
        for _ in range(repeats):
            t0 = time.perf_counter()
            f(sets)
            times.append(time.perf_counter() - t0)
        return min(times)
    radius, figures = best_of(stability.radius), best_of(stability.figures)
    print(f"one generation (20 sets): spectral radii {radius * 1e3:.2f} ms, margin figures "
          f"{figures * 1e3:.2f} ms ({figures / radius:.1f}x)")


if __name__ == "__main__":
    main()
