"""A second `twsbgen simulate` on the same robot (issue 14, item 2: goal <= 1 s wall), against
the interpreter, importing SymPy (which a first run pays) and importing matplotlib (which a run
that draws a new plot pays, in its painter).

Two second runs: the same command again (the robot's summary, the closed loop's image and the
plots from the disk caches: no SymPy), and the same robot with other gains (a gain changed by
1e-6 relative each time: the summary and image come from the cache, the plots are new and drawn
by the painter process, which imports matplotlib while the command loads and runs). Each
figure is a fresh process (a command's real cost), best of --repeats, interleaved so that the
load of a shared machine hits all alike; printed with its ratio to the second simulate. Then the phases measured
in one process: the command's own (imports, loading, the caches, the run) and the painter's
(its start with matplotlib, the three PNGs one after another and side by side in its
workers).

Run: python benchmarks/cli_bench.py [--repeats N]
"""

from __future__ import annotations

import argparse
import compileall
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ROBOT, GAINS = ROOT / "examples" / "paper_sim.toml", ROOT / "examples" / "anpd_gains.toml"

PHASES = """
import time
t = [time.perf_counter()]
import click, numpy;                                             t.append(time.perf_counter())
from matplotlib.figure import Figure
from matplotlib.backends.backend_agg import FigureCanvasAgg;     t.append(time.perf_counter())
import sys
from pathlib import Path
from twsbgen.spec import load_controller, robot_summary
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.reports.simulate import plot_runs;                  t.append(time.perf_counter())
spec = robot_summary(Path({robot!r})); ctrl = load_controller(Path({gains!r}))
t.append(time.perf_counter())
loop = ClosedLoop.load(spec, ctrl);                              t.append(time.perf_counter())
result = loop.simulate(Scenario(case="1"));                      t.append(time.perf_counter())
assert "sympy" not in sys.modules, "the cached path imported SymPy"
from twsbgen.reports.painter import Painter
with Painter(parallel=False) as p:
    p.draw_files(plot_runs, Path({out!r}), {{"anpd": result}}, title="phases")
    p.wait()
t.append(time.perf_counter())
from twsbgen.reports.painter import _warm_up;   _warm_up();      t.append(time.perf_counter())
(Path({out!r}) / "again").mkdir(exist_ok=True)
plot_runs({{"anpd": result}}, Path({out!r}) / "again", title="new");  t.append(time.perf_counter())
from twsbgen.reports import painter
from twsbgen.reports.simulate import plot_files
(Path({out!r}) / "workers").mkdir(exist_ok=True)
with Painter(parallel=True) as p:
    p.draw(len, ());  painter._receive(p._child.stdout)          # warm: the painter is ready
    t.append(time.perf_counter())
    for name in plot_files({{"anpd": result}}):
        p.draw(plot_runs, {{"anpd": result}}, Path({out!r}) / "workers", title="side", files=(name,))
    for name in plot_files({{"anpd": result}}):
        painter._receive(p._child.stdout)
    t.append(time.perf_counter())
t[-2:] = [t[-1] - t[-2] + t[-3]]     # only the drawing counts, not the painter's start
print(" ".join(f"{{b - a:.4f}}" for a, b in zip(t, t[1:])))
"""
NAMES = ("click + numpy", "matplotlib (Figure, Agg)", "twsbgen modules",
         "the robot's summary and the gains file", "the closed loop from its image (cache)",
         "the 10 s run and its metrics", "the PNGs from the plot cache",
         "the painter's warm-up (a first drawing)", "the three PNGs, drawn one after another",
         "the three PNGs, drawn side by side (painter's workers)")
COMMAND = (0, 2, 3, 4, 5, 6)    # the phases the command itself pays on the same-inputs run


def wall(command, env):
    start = time.perf_counter()
    subprocess.run(command, check=True, capture_output=True, env=env)
    return time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    # twsbgen byte-compiled, as pip leaves an installed package: an editable install under
    # PYTHONDONTWRITEBYTECODE would be compiled from source in every process (0.15-0.2 s here)
    compileall.compile_dir(str(ROOT / "twsbgen"), quiet=1)
    folder = Path(tempfile.mkdtemp(prefix="twsbgen-cli-bench-"))
    env = dict(os.environ, TWSBGEN_CACHE_DIR=str(folder / "cache"))
    python = sys.executable
    simulate = [python, "-m", "twsbgen", "simulate", str(ROBOT), "--controller", str(GAINS),
                "--out", str(folder / "out")]
    first = wall(simulate, env)      # fills the cache
    gains = GAINS.read_text()
    changed = {"n": 0}

    def other_gains():
        changed["n"] += 1
        path = folder / f"gains{changed['n']}.toml"
        path.write_text(gains.replace("kp1 = 0.1714", f"kp1 = {0.1714 * (1 + 1e-6 * changed['n']):.10g}"))
        return [python, "-m", "twsbgen", "simulate", str(ROBOT), "--controller", str(path),
                "--out", str(folder / "other")]
    assert "kp1 = 0.1714" in gains
    commands = {
        "python -c pass": [python, "-c", "pass"],
        "python -c 'import sympy'": [python, "-c", "import sympy"],
        "python -c 'import matplotlib Figure + Agg'": [
            python, "-c", "from matplotlib.figure import Figure\n"
                          "from matplotlib.backends.backend_agg import FigureCanvasAgg"],
        "twsbgen simulate, second": simulate,
        "twsbgen simulate, second, other gains": other_gains,
    }
    times = {name: [] for name in commands}
    for _ in range(args.repeats):
        for name, command in commands.items():
            times[name].append(wall(command() if callable(command) else command, env))
    best = {name: min(v) for name, v in times.items()}
    second = best["twsbgen simulate, second"]
    print(f"cli_bench: {ROBOT.name} + {GAINS.name}, case 1, best of {args.repeats} "
          f"(load average {os.getloadavg()[0]:.2f}; twsbgen byte-compiled first"
          f"{', PYTHONDONTWRITEBYTECODE is set' if sys.dont_write_bytecode else ''})")
    print(f"  {'twsbgen simulate, first (fills the cache)':44s} {first:6.2f} s "
          f"{first / second:6.2f}x the second")
    for name, t in best.items():
        print(f"  {name:44s} {t:6.2f} s {t / second:6.2f}x the second")
    other = best["twsbgen simulate, second, other gains"]
    print(f"  goal: the second <= 1 s: {'met' if second <= 1.0 else 'NOT met'} "
          f"(other gains: {'met' if other <= 1.0 else 'NOT met'})")

    script = PHASES.format(robot=str(ROBOT), gains=str(GAINS), out=str(folder / "phases"))
    (folder / "phases").mkdir()
    runs = []
    for _ in range(args.repeats):
        out = subprocess.run([python, "-c", script], check=True, capture_output=True, text=True,
                             env=env).stdout.split()
        runs.append([float(v) for v in out])
    phases = [min(r[i] for r in runs) for i in range(len(NAMES))]
    print(f"\nthe phases in one process (best of {args.repeats} each; s; * = the command's own "
          "on the same-inputs run, the rest the painter's or a miss's):")
    for i, (name, t) in enumerate(zip(NAMES, phases)):
        print(f"  {'*' if i in COMMAND else ' '} {name:42s} {t:6.3f} s")
    own = sum(phases[i] for i in COMMAND)
    print(f"  {'sum of *':44s} {own:6.3f} s (+ the interpreter's start)")


if __name__ == "__main__":
    main()
