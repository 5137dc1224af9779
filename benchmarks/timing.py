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
