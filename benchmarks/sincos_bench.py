"""twsb_sincosf (issue 14): its error over float32 arguments, in ulps of the exact value.

    python benchmarks/sincos_bench.py [--stride 1] [--numpy] [--split-madd]

For every ``stride``-th float32 x >= 0 and for -x (stride 1: all 4.3 billion, about 20 minutes):
the largest error of twsb_sinf(x) and twsb_cosf(x), the emitted C built on the host, against
numpy's double sin and cos of the float32 x, in float32 ulps of the exact value, below 2^17
(the fmaf reduction) and above (the bits of 2/pi); with --numpy the same for numpy's float32
sin and cos; with --split-madd the AVR's arithmetic (its polynomials' multiply-adds a rounded
product and a sum).
The bound stated in generated headers is twsbgen.codegen.fastsincos.BOUND_TEXT.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests")]

import harness as verify  # noqa: E402
from twsbgen.codegen import fastsincos  # noqa: E402

CHUNK = 1 << 24
SPLIT = np.float32(2.0 ** 17)


def ulps(got, exact):
    """|got - exact| in float32 ulps of exact (the spacing at |exact| rounded to float32)."""
    spacing = np.spacing(np.abs(exact).astype(np.float32)).astype(np.float64)
    return np.abs(got.astype(np.float64) - exact) / spacing


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--stride", type=int, default=97)
    parser.add_argument("--numpy", action="store_true", help="also numpy's float32 sin/cos")
    parser.add_argument("--split-madd", action="store_true",
                        help="the AVR's arithmetic (TWSB_SPLIT_MADD: its polynomials' "
                             "multiply-adds a rounded product and a sum)")
    args = parser.parse_args(argv)
    high = int(np.float32(np.finfo(np.float32).max).view(np.uint32))
    split = int(SPLIT.view(np.uint32))
    with tempfile.TemporaryDirectory() as tmp:
        run = verify.fast_sincos_library(
            Path(tmp), extra_flags=verify.SPLIT_MADD_FLAGS if args.split_madd else ())
        worst = {}
        for start in range(0, high + 1, CHUNK * args.stride):
            bits = np.arange(start, min(start + CHUNK * args.stride, high + 1), args.stride,
                             dtype=np.uint32)
            for sign in (1.0, -1.0):
                x = bits.view(np.float32) * np.float32(sign)
                exact = {"sin": np.sin(x.astype(np.float64)), "cos": np.cos(x.astype(np.float64))}
                got = dict(zip(("sin", "cos"), run(x)))
                large = bits >= split
                for name in ("sin", "cos"):
                    runs = [("twsb", got[name])]
                    if args.numpy:
                        runs.append(("numpy float32", np.sin(x) if name == "sin" else np.cos(x)))
                    for label, values in runs:
                        error = ulps(values, exact[name])
                        for part, mask in (("|x| < 2^17", ~large), ("|x| >= 2^17", large)):
                            if mask.any():
                                key = (name, label, part)
                                worst[key] = max(worst.get(key, 0.0), float(error[mask].max()))
    print(f"max error in float32 ulps of the exact value, every {args.stride}th float32 and its "
          f"negative (stated: {fastsincos.BOUND_TEXT})")
    for (name, label, part), value in sorted(worst.items()):
        print(f"  {name} {label:14s} {part:12s} {value:6.3f}")
    small, most = ((fastsincos.AVR_SMALL_ULP, fastsincos.AVR_MAX_ULP) if args.split_madd
                   else (fastsincos.SMALL_ULP, fastsincos.MAX_ULP))
    beyond = [k for k, v in worst.items() if k[1] == "twsb" and v > (
        small if k[2] == "|x| < 2^17" else most)]
    print("within the stated bound" if not beyond else f"BEYOND the stated bound: {beyond}")


if __name__ == "__main__":
    main()
