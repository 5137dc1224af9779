"""Timing helper shared by the benchmarks (run them from the repository root or benchmarks/)."""

import time


def best_of(fn, repeat=5):
    """The shortest wall time (s) of ``repeat`` calls of ``fn``: the least disturbed by other load."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)
