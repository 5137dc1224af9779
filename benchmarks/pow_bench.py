"""twsb_powf (issue 14): its error over float32 magnitudes and its speed against libm's powf.

    python benchmarks/pow_bench.py [--stride 1] [--exponents 1/10,-9/10,...]

For each exponent: the maximum relative error of the printed x**a (twsb_powf) against the exact
power of the float32 x and a (numpy in double) over every ``stride``-th float32 in [1e-6, 1e3]
(stride 1: all 250 million), on both paths (the table the step's exponents have, and the
general path of init's), and that of the host's powf on the same magnitudes; then the time of a
million calls of each, as a ratio against powf in the same process (host gcc -O2).
The bounds stated in generated headers are twsbgen.codegen.fastpow.TABLE_BOUND and BOUNDS.
"""

from __future__ import annotations

import argparse
import ctypes
import sys
import tempfile
import time
from fractions import Fraction
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import harness as verify  # noqa: E402
from twsbgen.codegen import fastpow  # noqa: E402

LAWS = ["-9/10", "-7/10", "9/10", "7/10", "1/10", "3/10", "11/10"]  # c - 1, 1 - c, c: c = 0.1, 0.3, 1.1
SPREAD = ["-0.999", "-0.3", "0.01", "1.3", "1.7", "1.9", "1.999"]
CHUNK = 1 << 24


def sweep(runs, which, exponent, stride, libm):
    """a, {path: max relative error}, host powf's."""
    low, high = (int(np.float32(v).view(np.uint32)) for v in fastpow.MAGNITUDES)
    a = np.float32(float(Fraction(exponent)))
    worst, worst_libm = dict.fromkeys(runs, 0.0), 0.0
    for start in range(low, high + 1, CHUNK * stride):
        bits = np.arange(start, min(start + CHUNK * stride, high + 1), stride, dtype=np.uint32)
        x = bits.view(np.float32)
        exact = np.power(x.astype(np.float64), float(a))
        for path, run in runs.items():
            worst[path] = max(worst[path], float(np.max(np.abs(run(which, x) - exact) / exact)))
        worst_libm = max(worst_libm, float(np.max(np.abs(libm(x, a) - exact) / exact)))
    return float(a), worst, worst_libm


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stride", type=int, default=97)
    parser.add_argument("--exponents", default=",".join(LAWS + SPREAD))
    args = parser.parse_args(argv)
    exponents = args.exponents.split(",")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        runs = {}
        for path in ("table", "general"):
            (folder / path).mkdir()
            runs[path] = verify.fast_pow_library(folder / path, exponents, tables=path == "table")
        (folder / "libm.c").write_text(
            "#include <math.h>\nvoid libm_sweep(const float *x, float a, float *out, long n)\n"
            "{ for (long i = 0; i < n; i++) out[i] = powf(x[i], a); }\n")
        verify.run_command(["gcc", *verify.HOST_CFLAGS, "-shared", str(folder / "libm.c"), "-lm",
                            "-o", str(folder / "liblibm.so")])
        lib = ctypes.CDLL(str(folder / "liblibm.so"))
        lib.libm_sweep.argtypes = [ctypes.c_void_p, ctypes.c_float, ctypes.c_void_p, ctypes.c_long]

        def libm(x, a):
            x = np.ascontiguousarray(x, dtype=np.float32)
            out = np.empty_like(x)
            lib.libm_sweep(x.ctypes.data, a, out.ctypes.data, len(x))
            return out

        print(f"max relative error, every {args.stride}th float32 in {fastpow.MAGNITUDES} "
              f"(stated bounds: {fastpow.BOUND_TEXT})")
        print(f"{'a':>12} {'table':>10} {'stated':>8} {'general':>10} {'stated':>8} "
              f"{'host powf':>10}")
        beyond = []
        for which, exponent in enumerate(exponents):
            a, worst, worst_libm = sweep(runs, which, exponent, args.stride, libm)
            if worst["table"] > fastpow.TABLE_BOUND or worst["general"] > fastpow.bound(a):
                beyond.append(a)
            print(f"{a:12.7g} {worst['table']:10.3e} {fastpow.TABLE_BOUND:8.1e} "
                  f"{worst['general']:10.3e} {fastpow.bound(a):8.1e} {worst_libm:10.3e}")
        print("every exponent within its stated bounds" if not beyond
              else f"BEYOND the stated bound: a = {beyond}")
        x = (10.0 ** np.random.default_rng(0).uniform(-6, 3, 1_000_000)).astype(np.float32)
        a = np.float32(0.1)
        which = exponents.index("1/10") if "1/10" in exponents else 0
        timings = {}
        for name, call in (("powf", lambda: libm(x, a)),
                           ("table", lambda: runs["table"](which, x)),
                           ("general", lambda: runs["general"](which, x))):
            timings[name] = min(_time(call) for _ in range(5))
        print(f"a million calls of x^0.1 (host, best of 5): powf 1.00, twsb_powf table "
              f"{timings['table'] / timings['powf']:.2f}, general "
              f"{timings['general'] / timings['powf']:.2f} (ratios of times)")


def _time(call):
    start = time.perf_counter()
    call()
    return time.perf_counter() - start


if __name__ == "__main__":
    main()
