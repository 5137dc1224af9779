"""Timing helpers shared by the benchmarks (run them from the repository root or benchmarks/)."""

import time


def best_of(fn, repeat=5):
    """The shortest wall time (s) of ``repeat`` calls of ``fn``: the least disturbed by other load."""
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def interleaved_best(calls, rounds=5):
    """{name: shortest wall time (s)} of each of ``calls`` ({name: fn}) over ``rounds`` rounds
    that call them one after the other (after one warm-up call each), so that the load of a
    shared machine hits all of them alike."""
    for fn in calls.values():
        fn()
    times = {name: [] for name in calls}
    for _ in range(rounds):
        for name, fn in calls.items():
            times[name].append(best_of(fn, 1))
    return {name: min(v) for name, v in times.items()}


class TimedMethod:
    """Replaces ``obj.name`` by itself: every call goes to the original method (``inner``) and its
    wall time adds to ``seconds``."""

    def __init__(self, obj, name):
        self.inner = getattr(type(obj), name).__get__(obj)
        self.seconds = 0.0
        setattr(obj, name, self)

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.inner(*args, **kwargs)
        finally:
            self.seconds += time.perf_counter() - t0
