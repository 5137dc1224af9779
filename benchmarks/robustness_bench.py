"""Robustness campaigns (issue 7): closed loops per second, how the cost grows with the number of
draws, and what the backends cost on the same work.

    python benchmarks/robustness_bench.py            # about 6 minutes on 2 quiet cores
    python benchmarks/robustness_bench.py --quick    # without the 10^5-draw run

Work: examples/robustness.toml on examples/paper_sim.toml with examples/anpd_gains.toml
(+-20 % on every mass and length, 0-3 periods of measurement delay, Cases 1 and 2 of 10 s at
0.01 s with 1 ms RK4 substeps), so one draw is two closed loops. Every figure is printed as a
ratio to a baseline measured in the same process: the batched engine alone
(ClosedLoop.batch on 1000 nominal robots per case, in-process, 2 threads), which is what a
campaign can at best reach on this machine. Wall times include everything a user waits for (warm-up:
deriving the model and JIT-compiling one closed loop per delay, in each process; writing the
chunks), except the report (timed separately) and the Dask cluster's start.
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import os
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from twsbgen import robustness as rb  # noqa: E402

ROBOT = ROOT / "examples" / "paper_sim.toml"
GAINS = ROOT / "examples" / "anpd_gains.toml"
CAMPAIGN = ROOT / "examples" / "robustness.toml"


def _timed(fn, *args):
    """Run fn(*args) where the executor puts it; return (result, seconds of compute there)."""
    start = time.perf_counter()
    result = fn(*args)
    return result, time.perf_counter() - start


class Timed(cf.Executor):
    """Wraps an executor and records, per task, the compute time inside the worker."""

    def __init__(self, inner, in_process=False):
        self.inner, self.in_process, self.seconds = inner, in_process, []

    def submit(self, fn, /, *args):
        outer = cf.Future()

        def done(f):
            try:
                result, seconds = f.result()
            except BaseException as exc:  # noqa: BLE001 - handed to the caller
                outer.set_exception(exc)
                return
            self.seconds.append(seconds)
            outer.set_result(result)
        self.inner.submit(_timed, fn, *args).add_done_callback(done)
        return outer


def campaign(samples, executor=None, threads=2, window=None, chunk_size=1000):
    """Run a fresh campaign of ``samples`` draws; returns (seconds, closed loops, report seconds).
    The CPU time of this process during the run (all its threads; worker processes not
    counted) is left in CPU_MS[-1], in ms per closed loop."""
    plan = rb.make_plan(ROBOT, [GAINS], CAMPAIGN, samples=samples, seed=1, chunk_size=chunk_size)
    out = Path(tempfile.mkdtemp(prefix="twsbgen-rbench-"))
    try:
        rb.runner._ENGINES.clear()  # every run pays its own warm-up
        start, cpu = time.perf_counter(), time.process_time()
        table = rb.run_campaign(plan, out, executor, threads=threads, window=window,
                                progress=False, write_outputs=False)
        seconds = time.perf_counter() - start
        CPU_MS.append(1e3 * (time.process_time() - cpu) / len(table["sample"]))
        start = time.perf_counter()
        rb.write_report(out, plan, table)
        report = time.perf_counter() - start
        return seconds, len(table["sample"]), report
    finally:
        shutil.rmtree(out, ignore_errors=True)


CPU_MS = []


def baseline():
    """Closed loops per second of ClosedLoop.batch alone (warm: compiled, its map for 1000 runs
    built): 1000 nominal robots, Cases 1 and 2; and of the campaign's Batcher on the same work."""
    from twsbgen.model import derive
    from twsbgen.simulate import ClosedLoop
    from twsbgen.spec import load_controller, load_robot
    camp_spec = load_robot(ROBOT)
    loop = ClosedLoop(derive(camp_spec), load_controller(GAINS), compile=True)
    scenarios = [rb.load_campaign(CAMPAIGN, camp_spec).make_scenario(c) for c in ("1", "2")]
    p = np.tile(loop.numeric.p0, (1000, 1))
    for s in scenarios:                              # JIT and map warm-up at the timed size
        loop.batch(s, p_sets=p, threads=2)
    start = time.perf_counter()
    for s in scenarios:
        loop.batch(s, p_sets=p, threads=2)
    engine = 2000 / (time.perf_counter() - start)
    batcher = {}
    for threads in (1, 2):
        runs = [rb.Batcher(loop, s, threads) for s in scenarios]
        cp = np.tile(loop.control_parameters(), (1000, 1))
        for b in runs:
            b(cp, p)
        start = time.perf_counter()
        for b in runs:
            b(cp, p)
        batcher[threads] = 2000 / (time.perf_counter() - start)
    return engine, batcher


def dask_run(n, chunk_size):
    """The campaign on a fresh LocalCluster of 2 workers: (seconds, loops, timed executor, start s)."""
    import logging

    from dask.distributed import Client, LocalCluster
    start = time.perf_counter()
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        startup = time.perf_counter() - start
        timed = Timed(client.get_executor())
        seconds, loops, _ = campaign(n, timed, window=4, chunk_size=chunk_size)
    return seconds, loops, timed, startup


def pool_run(n, chunk_size=1000):
    with rb.process_executor(2) as pool:
        timed = Timed(pool)
        seconds, loops, report = campaign(n, timed, window=4, chunk_size=chunk_size)
    return seconds, loops, report, timed


def row(label, seconds, loops, reference, timed, chunks, workers):
    compute = statistics.median(timed.seconds)
    overhead = (workers * seconds - sum(timed.seconds)) / chunks
    print(f"  {label:<42} {seconds:>7.1f} {loops / seconds:>8.0f} {reference / seconds:>8.2f} "
          f"{compute:>15.2f} {overhead:>16.3f} {load():>5.1f}")


def load():
    """The 1-minute load average: above 2 on 2 cores, other work shared the cores."""
    return os.getloadavg()[0]


def main():
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="skip 10^5 draws (about 2 minutes)")
    args = parser.parse_args()

    print(f"load average at start: {load():.1f} (2 cores; 'load' columns: 1-minute load average "
          "after each measurement)")
    engine, batcher = baseline()
    print(f"baseline: ClosedLoop.batch, 2 x 1000 nominal closed loops, in-process, 2 threads: "
          f"{engine:.0f} closed loops/s (= 1.00)")
    print(f"  the campaign's Batcher on the same work: 1 thread {batcher[1]:.0f}/s "
          f"({batcher[1] / engine:.2f}), 2 threads {batcher[2]:.0f}/s ({batcher[2] / engine:.2f})")

    print("\nlocal backend (default: in-process, 2 CasADi threads), chunks of 1000 draws, 2 closed "
          "loops per draw, wall time incl. warm-up:")
    print(f"  {'draws':>7} {'closed loops':>12} {'wall s':>8} {'loops/s':>8} {'vs baseline':>11} "
          f"{'report s':>8} {'CPU ms/loop':>11} {'load':>5}")
    for n in [10 ** 3, 10 ** 4] + ([] if args.quick else [10 ** 5]):
        seconds, loops, report = campaign(n, threads=2)
        print(f"  {n:>7} {loops:>12} {seconds:>8.1f} {loops / seconds:>8.0f} "
              f"{loops / seconds / engine:>11.2f} {report:>8.1f} {CPU_MS[-1]:>11.3f} {load():>5.1f}")

    n = 10 ** 4
    print(f"\nsame work ({n} draws = {2 * n} closed loops) on the 2 cores:")
    print(f"  {'backend':<42} {'wall s':>7} {'loops/s':>8} {'vs 1st':>8} {'compute s/chunk':>15} "
          f"{'overhead s/chunk':>16} {'load':>5}")
    inline2 = Timed(rb.InlineExecutor(), in_process=True)
    s_ref, loops, _ = campaign(n, inline2, threads=2)
    row("in-process, 2 threads, chunk by chunk", s_ref, loops, s_ref, inline2, 10, 1)
    inline1 = Timed(rb.InlineExecutor(), in_process=True)
    s1, _, _ = campaign(n, inline1, threads=1)
    row("in-process, 1 thread, chunk by chunk", s1, loops, s_ref, inline1, 10, 1)
    for threads in (2, 1):      # the default: no executor, the chunks' batches in one pipeline
        s_p, _, _ = campaign(n, threads=threads)
        print(f"  {f'in-process, {threads} thread(s), pipelined (default)':<42} {s_p:>7.1f} "
              f"{loops / s_p:>8.0f} {s_ref / s_p:>8.2f} {'CPU ms/loop ' + format(CPU_MS[-1], '.3f'):>32} "
              f"{load():>5.1f}")
    s_pool, _, _, timed = pool_run(n)
    row("local --workers 2 (processes, 10 chunks)", s_pool, loops, s_ref, timed, 10, 2)
    starts = []
    for chunk in (1000, 250):
        s_dask, _, timed, startup = dask_run(n, chunk)
        starts.append(startup)
        row(f"dask LocalCluster 2 workers ({n // chunk} chunks)", s_dask, loops, s_ref, timed,
            n // chunk, 2)
    print(f"  (LocalCluster start {min(starts):.1f}-{max(starts):.1f} s, not included. "
          "compute s/chunk: median time inside run_chunk; overhead s/chunk: (workers x wall - total "
          "compute) / chunks: scheduling, transfer, saving and idle worker time per chunk. Each "
          "process's first chunk also derives the model and JIT-compiles the delay variants, which "
          "counts as compute but not in the median)")


if __name__ == "__main__":
    main()
