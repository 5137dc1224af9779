"""What the margin ranking of issue 25 costs tune: Table 1's GA on examples/paper_sim.toml from
examples/paper_ga_gains.toml (200 generations x 20, cases 1 and 2 with the gravity_23deg pulse,
which some sets survive) ranked by the default margins and by the runs alone
(--require-margins none), in this process, and one generation's margin figures against its
spectral radii (twsbgen.analysis.BandStability), and analyze's disk margins of the cascade loops
(twsbgen.analysis.disk_margins, the whole grid at once) against python-control's disk_margins
(point by point). Prints times and ratios.

Run: python benchmarks/margins_bench.py
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from timing import interleaved_best  # noqa: E402  benchmarks/timing.py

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
    disk_margins_against_python_control(model)


def disk_margins_against_python_control(model):
    import control

    from twsbgen import analysis as an
    from twsbgen.spec import load_controller
    controller = load_controller(EXAMPLES / "tuned_anpd.toml")
    result = an.analyse(model, controller, duration=1.0, locus_points=3)
    lin = an.linear_model(model, controller.period)
    loops = [L for fb in result.feedback.values() if fb is not None
             for d in (False, True) for L in an.cascade_loops(lin, fb, d)]
    best = interleaved_best({
        "python-control": lambda: [control.disk_margins(L.system(), an.disk_omega(L), skew=0.0)
                                   for L in loops],
        "twsbgen": lambda: [an.disk_margins(L) for L in loops]}, rounds=3)
    print(f"disk margins of analyze's {len(loops)} cascade loops (tuned_anpd, 4000 frequencies): "
          f"python-control {best['python-control']:.3f} s, twsbgen {best['twsbgen']:.3f} s "
          f"({best['python-control'] / best['twsbgen']:.0f}x)")


if __name__ == "__main__":
    main()
