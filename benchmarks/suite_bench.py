"""The test suite's own times (issue 24, item 6): collection (`pytest --collect-only`) and the
fast tier (`make test-fast`'s selection), each a fresh process as a developer runs it, with the
load average before and after (a 2-core machine shared with others gives noisy times: compare
runs at similar load). The fast tier runs one test at a time (the baseline) and then as the
Makefile runs it, on every core (pytest-xdist), and prints the ratio. --full adds the whole
suite as `make test` runs it (several minutes). A benchmark: it prints times and never asserts
on them; it fails only if pytest does.

Run: python benchmarks/suite_bench.py [--repeats N] [--full]
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The Makefile's test-fast selection (README, "Tests").
FAST = "not slow"
PYTEST = [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider"]
# The Makefile's PYTEST: every core, work stealing.
PARALLEL = ["-n", "auto", "--dist", "worksteal"]


def load():
    try:
        return Path("/proc/loadavg").read_text().split()[0]
    except OSError:
        return "?"


def timed(args):
    """(wall seconds, pytest's last summary line) of one pytest process; exits on failure."""
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    t0 = time.perf_counter()
    proc = subprocess.run(PYTEST + args, cwd=ROOT, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    lines = [line for line in proc.stdout.splitlines() if line.strip()]
    summary = lines[-1] if lines else ""
    if proc.returncode != 0:
        sys.exit(f"pytest {' '.join(args)} exited {proc.returncode}:\n{proc.stdout[-3000:]}{proc.stderr[-2000:]}")
    return wall, summary


def report(name, args, repeats):
    walls, before = [], load()
    for _ in range(repeats):
        wall, summary = timed(args)
        walls.append(wall)
    inner = re.search(r"in ([\d.]+)s", summary)
    print(f"{name:<12} wall best {min(walls):6.1f} s  median {statistics.median(walls):6.1f} s "
          f"(n={repeats}; pytest: {summary.strip('= ')}; load {before} -> {load()})")
    return min(walls), float(inner.group(1)) if inner else None


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="runs of each (default 3)")
    parser.add_argument("--full", action="store_true", help="also the whole suite, once")
    options = parser.parse_args()
    print(f"{os.cpu_count()} cores, load {load()}")
    report("collection", ["--collect-only"], options.repeats)
    serial, _ = report("fast serial", ["-m", FAST, "-n", "0"], options.repeats)
    parallel, _ = report("fast tier", ["-m", FAST] + PARALLEL, options.repeats)
    print(f"fast tier on every core: {parallel / serial:.2f}x the one-at-a-time wall time")
    if options.full:
        report("full suite", PARALLEL, 1)


if __name__ == "__main__":
    main()
