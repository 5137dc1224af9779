"""The emitted C's sin and cos: ``twsb_sincosf`` (templates/c/fast_sincos.c.j2) and its error
bound, stated in the generated header and held by tests/test_fast_sincos.py.

A law that needs sin(x) or cos(x) (the compensation of examples/experiment.toml: the pitch)
prints twsb_sinf(x) / twsb_cosf(x): both read one twsb_sincosf(x), which GCC computes once for
the two (it is declared const), where newlib's sinf and cosf cost 21-111 Cortex-M4F instructions
each. It is float32 arithmetic, fmaf and 32/64-bit integer arithmetic only, so host and target
compute the same bits: x = q pi/2 + r by fmaf with pi/2 in three parts for |x| < 2^17, by the
bits of 2/pi (Payne-Hanek) beyond; minimax polynomials for sin and cos on [-pi/4, pi/4].
The controller's Python reference runs the same function, ported line by line
(templates/python/fast_sincos.py.j2), so the two compute the same bits.
"""

from __future__ import annotations

__all__ = ["SMALL", "SMALL_ULP", "MAX_ULP", "AVR_SMALL_ULP", "AVR_MAX_ULP", "BOUND_TEXT"]

# Maximum error of twsb_sinf / twsb_cosf in float32 ulps of the exact value (numpy's double
# sin and cos of the float32 x), over every float32 x, by benchmarks/sincos_bench.py --stride 1:
# 1.74 for |x| < SMALL (the fmaf reduction), 2.90 beyond (the bits of 2/pi). On the AVR the
# polynomials' multiply-adds are a rounded product and a sum (twsb_madd, no FMA unit; the
# reduction keeps its exact fmaf): --stride 1 --split-madd gives 1.99 and 2.90.
SMALL = 2.0 ** 17
SMALL_ULP = 1.75
MAX_ULP = 3.0
AVR_SMALL_ULP = 2.0
AVR_MAX_ULP = 3.0
BOUND_TEXT = ("1.75 ulp for |x| < 2^17, 3 ulp for any float x (on the AVR, whose polynomials "
              "round each product: 2 ulp and 3 ulp)")
