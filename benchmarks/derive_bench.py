"""Derive time per example, and CasADi forward dynamics against sympy.lambdify + numpy.

Prints wall times for scale and ratios (the figures to trust on a shared machine).
Run: python benchmarks/derive_bench.py
"""

from pathlib import Path

import numpy as np
import sympy as sp

from twsbgen.model import derive
from twsbgen.numeric import NumericModel
from twsbgen.spec import load_robot
from timing import best_of  # benchmarks/timing.py

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
N = 10_000


def main():
    print("derive wall time (load + Euler-Lagrange + checks):")
    for name in ("paper_sim", "reaction_torque", "experiment"):
        t = best_of(lambda: derive(load_robot(EXAMPLES / f"{name}.toml")), repeat=3)
        print(f"  {name:16s} {t * 1e3:8.1f} ms")

    model = derive(load_robot(EXAMPLES / "paper_sim.toml"))
    spec = model.spec
    rng = np.random.default_rng(0)
    X = rng.uniform(-1, 1, (N, 6))
    U = rng.uniform(-1, 1, (N, 2))
    XI = np.zeros((N, 1))

    # Baseline: the same forward dynamics with sympy.lambdify over numpy arrays (vectorised).
    qdd = model.mass_matrix.LUsolve(model.generalized_forces + model.disturbance_forces - model.bias())
    f_np = sp.lambdify(spec.q + spec.qd + spec.u + spec.xi + spec.p, list(qdd), "numpy")
    p0 = [p.value for p in spec.parameters]
    cols = [X[:, i] for i in range(6)] + [U[:, 0], U[:, 1], XI[:, 0]]
    t_np = best_of(lambda: f_np(*cols, *p0))
    t_np_single = best_of(lambda: [f_np(*X[i], *U[i], 0.0, *p0) for i in range(1000)]) / 1000

    for compiled in (False, True):
        nm = NumericModel(model, compile=compiled)
        nm.forward_dynamics(X, U, XI)  # compile / warm up
        t_batch = best_of(lambda: nm.forward_dynamics(X, U, XI))
        batch = nm.batch(nm.dynamics, N)
        t_plain = best_of(lambda: batch(X.T, U.T, XI.T, nm.p0))
        f = nm.dynamics
        t_single = best_of(lambda: [f(X[i], U[i], XI[i], nm.p0) for i in range(1000)]) / 1000
        label = "CasADi JIT (gcc -O2)" if compiled else "CasADi interpreted"
        print(f"{label}:")
        print(f"  batched, forward_dynamics (map + numpy buffers), {N} states: {N / t_batch:10.0f} evals/s "
              f"({t_np / t_batch:5.1f}x lambdify+numpy vectorised, {N / t_np:.0f} evals/s)")
        print(f"  the same map called with numpy arguments (DM conversion): {N / t_plain:10.0f} evals/s "
              f"({t_np / t_plain:5.1f}x)")
        print(f"  single calls from Python:    {1 / t_single:12.0f} evals/s "
              f"({t_np_single / t_single:6.1f}x lambdify single calls, {1 / t_np_single:.0f} evals/s)")


if __name__ == "__main__":
    main()
