"""The emitted C's |x|^a: which exponents ``twsb_powf`` (templates/c/fast_pow.c.j2) serves and
its error bound, stated in the generated header and held by tests/test_fast_pow.py.

The laws raise |e| to c - 1 (ANPD) or c (NPD) for c in (0, 2], so a in (-1, 2]. newlib's powf
costs about 256 Cortex-M4F instructions and differs from glibc's by up to 5e-5 relative;
twsb_powf is plain float32 arithmetic and fmaf (an exponent/mantissa split, minimax polynomials
for log2 on [sqrt(1/2), sqrt(2)) and exp2 on [-1/2, 1/2]), each operation rounded once as IEEE
754 says, so host and target compute the same bits; inlined, it costs about 55 instructions.
The printer writes x^a as twsb_powf(x, a) for -1 < a <= 2 (above 1 it computes x * x^(a - 1),
a - 1 being exact in float32, which keeps the bound); integer and half-integer exponents stay
products and sqrtf; anything else stays powf. The Python reference
keeps numpy's power: the C agrees with it to the bound, far inside the 1e-5 (1 + |u|) tolerance.
"""

from __future__ import annotations

__all__ = ["BOUNDS", "MAX_RELATIVE_ERROR", "BOUND_TEXT", "MAGNITUDES", "bound", "served"]

# Bounds on |twsb_powf(x, a) - x^a| / x^a over every float32 x in MAGNITUDES, by the largest a
# they hold for: measured by benchmarks/pow_bench.py --stride 1 over all 250 million magnitudes
# (at most 1.51e-7 for a in (-1, 1.5], 1.93e-7 at a = 1.999; docs/performance.md).
BOUNDS = ((1.5, 1.6e-7), (2.0, 2.0e-7))
MAX_RELATIVE_ERROR = max(b for _, b in BOUNDS)
MAGNITUDES = (1e-6, 1e3)
BOUND_TEXT = "1.6e-7 for -1 < a <= 1.5, 2.0e-7 for 1.5 < a <= 2"


def bound(exponent) -> float:
    """The stated maximum relative error of twsb_powf(x, exponent) over MAGNITUDES."""
    a = float(exponent)
    return next(b for top, b in BOUNDS if a <= top)


def served(exponent) -> bool:
    """True if the C printer writes base**exponent with twsb_powf (a number in (-1, 2])."""
    return -1.0 < float(exponent) <= 2.0
