"""The emitted C's |x|^a: which exponents ``twsb_powf`` (templates/c/fast_pow.c.j2) serves, the
tables of the step's exponents, and the error bounds stated in the generated header and held by
tests/test_fast_pow.py.

The laws raise |e| to c - 1 (ANPD) or c (NPD) for c in (0, 2], so a in (-1, 2]. newlib's powf
costs about 256 Cortex-M4F instructions and differs from glibc's by up to 5e-5 relative;
twsb_powf is plain float32 arithmetic and fmaf, each operation rounded once as IEEE 754 says,
so host and target compute the same bits. Two paths:

- the step's exponents (each a constant) have a table (:func:`table`): for x in [2^-6, 2^10)
  (the laws' errors beyond their bands) the exponent and top 3 mantissa bits of x pick an
  entry (1/c, c^a) with c near x, and x^a = c^a (1 + r)^a with r = x/c - 1 = fmaf(x, 1/c, -1),
  |r| <= 1/16, (1 + r)^a by a polynomial of degree 4 or 5: 20-22 inlined instructions; other
  positive normal x = 2^(16 s) y with y in [2^-6, 2^10), and x^a = y^a 2^(16 s a) from a row
  of the table (out of line, about 44 instructions with the call); flash TABLE_BYTES per
  exponent (the controller object's 4 KiB goal, tests/test_codegen_target.py);
- every other x or exponent (init's powers of the parameters, 0, subnormals, NaN, infinities,
  negatives) takes one out-of-line function: an exponent/mantissa split with minimax
  polynomials for log2 and exp2 (about 60 instructions).

The printer writes x^a as twsb_powf(x, a) for -1 < a <= 2; integer and half-integer exponents
stay products and sqrtf; anything else stays powf. The Python reference prints twsb_powf too,
ported line by line (templates/python/fast_pow.py.j2), so it computes the C's bits: a law whose
gain is unbounded at e = 0 (NPD) turns a last-bit difference into another command, and the
firmware's estimator, fed that command, into another state (tests/test_fast_pow.py holds the
port to the C's bits).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import mpmath
import numpy as np

__all__ = ["BOUNDS", "MAX_RELATIVE_ERROR", "TABLE_BOUND", "BOUND_TEXT", "MAGNITUDES", "bound",
           "served", "table", "PowTable", "TABLE_BITS", "LOW_OCTAVE", "OCTAVES", "TABLE_BYTES"]

# Bounds on |twsb_powf(x, a) - x^a| / x^a over every float32 x in MAGNITUDES, by the largest a
# they hold for, on the general path: measured by benchmarks/pow_bench.py --stride 1 over all
# 250 million magnitudes (at most 1.51e-7 for a in (-1, 1.5], 1.93e-7 at a = 1.999;
# docs/performance.md). They bound the table path too, which is tighter: TABLE_BOUND.
BOUNDS = ((1.5, 1.6e-7), (2.0, 2.0e-7))
MAX_RELATIVE_ERROR = max(b for _, b in BOUNDS)
MAGNITUDES = (1e-6, 1e3)
# The table path, any a in (-1, 2]: in the table's octaves the last fmaf's rounding (2^-24
# relative) and about 5e-9 of c^a's rounding and the polynomial (at most 7.3e-8 on every 7th
# float); beyond them, one more rounding (the product by 2^(16 s a)); over MAGNITUDES at most
# 1.28e-7 (a = 1.999; pow_bench.py --stride 1, 16 exponents), so 1.4e-7 for the a not swept.
TABLE_BOUND = 1.4e-7
BOUND_TEXT = ("1.4e-7 for the step's exponents (tables); "
              "1.6e-7 for -1 < a <= 1.5, 2.0e-7 for 1.5 < a <= 2 otherwise")

TABLE_BITS = 3                 # 8 entries per octave: |r| <= 1/16
LOW_OCTAVE, OCTAVES = -6, 16   # entries for [2^-6, 2^10), where the laws' errors beyond their
                               # bands are; beyond, x = 2^(16 s) y with y inside
COEFFICIENTS = 5               # (1 + r)^a = 1 + r (q[4] + q[3] r + ... + q[0] r^4) at most;
FIT = 5e-9                     # fewer where that fits (1 + r)^a within FIT (q[0] = ... = 0)
# s for the positive normal floats, 2^-126 to 2^128
LOW_SCALE = (-126 - LOW_OCTAVE) // OCTAVES
HIGH_SCALE = (127 - LOW_OCTAVE) // OCTAVES
TABLE_BYTES = (OCTAVES << TABLE_BITS) * 8 + COEFFICIENTS * 4 + (HIGH_SCALE - LOW_SCALE + 1) * 12 + 4


@dataclass(frozen=True)
class PowTable:
    """One exponent's table (float32 values): ``entries`` (1/c, c^a) by octave then mantissa
    bits; the polynomial ``coefficients`` of ((1 + r)^a - 1) / r, highest power first; and
    leading coefficients 0 where fewer fit (:func:`first`); ``scales``, for s from LOW_SCALE
    to HIGH_SCALE, 2^(OCTAVES s a) as (high, low, second): high + low = 2^f first with f in
    [0, 1), first and second powers of 2 whose product is 2^(OCTAVES s a - f), that exponent
    clamped to [-252, 232], beyond which the result over- or underflows anyway (:func:`table`)."""

    exponent: float
    entries: tuple
    coefficients: tuple
    scales: tuple


def _float32(value) -> float:
    """The float32 nearest the mpmath number ``value`` (rounded once, 24 significant bits)."""
    with mpmath.workprec(24):
        return float(+value)


# Steps (in floats) from the middle's inverse tried for 1/c: near ones, and a sparse wider set
# for the entries where a step changes c^a by almost exactly one of its own float steps.
STEPS = np.array(sorted(set(range(-32, 33)) | {33 * k for k in range(-32, 33)}
                     | {1057 * k for k in range(-32, 33)}, key=abs))


def _entry(start, end, a):
    """(1/c, c^a) for x in [start, end): of the floats STEPS from the inverse of the middle, the
    1/c whose c^a is nearest a float (Gal's accurate tables: c^a rounded to float then errs by
    about 1e-9 relative instead of up to 6e-8), the nearer the middle on a tie. Candidates are
    ranked in double (its 1e-16 is far below their differences), c^a rounded from mpmath."""
    middle = np.array([_float32(2 / (start + end))], dtype=np.float32).view(np.uint32)
    inverses = (middle.astype(np.int64) + STEPS).astype(np.uint32).view(np.float32)
    exact = np.power(1.0 / inverses.astype(np.float64), float(a))
    error = np.abs(exact.astype(np.float32).astype(np.float64) - exact) / exact
    inverse = float(inverses[int(np.argmin(error))])       # the first (nearest) of equals
    return inverse, _float32(mpmath.power(1 / mpmath.mpf(inverse), a))


def _fit_error(poly, a, low, high):
    """max |1 + r q(r) - (1 + r)^a| / (1 + r)^a over 257 points of [low, high], q's float32
    coefficients ``poly`` (highest power first) in exact arithmetic."""
    worst = mpmath.mpf(0)
    for i in range(257):
        r = low + (high - low) * i / 256
        q = mpmath.mpf(0)
        for c in poly:
            q = q * r + c
        exact = mpmath.power(1 + r, a)
        worst = max(worst, abs(1 + r * q - exact) / exact)
    return worst


@functools.lru_cache(maxsize=None)
def table(exponent: float) -> PowTable:
    """The table of float32 exponent ``exponent`` (in (-1, 2]). Entry (k - LOW_OCTAVE) 2^TABLE_BITS
    + j serves x in 2^k [1 + j/N, 1 + (j + 1)/N) (:func:`_entry`); only r's polynomial and the
    roundings of the C approximate."""
    n = 1 << TABLE_BITS
    with mpmath.workprec(96):
        a = mpmath.mpf(exponent)
        entries, low, high = [], mpmath.mpf(0), mpmath.mpf(0)
        for k in range(LOW_OCTAVE, LOW_OCTAVE + OCTAVES):
            for j in range(n):
                start = mpmath.ldexp(1 + mpmath.mpf(j) / n, k)
                end = mpmath.ldexp(1 + mpmath.mpf(j + 1) / n, k)
                inverse, power = _entry(start, end, a)
                entries.append((inverse, power))
                low, high = min(low, start * inverse - 1), max(high, end * inverse - 1)

        def quotient(r):   # ((1 + r)^a - 1) / r, a near r = 0
            return a if r == 0 else mpmath.expm1(a * mpmath.log1p(r)) / r
        for count in range(3, COEFFICIENTS + 1):
            poly = [_float32(c) for c in mpmath.chebyfit(quotient, [low, high], count)]
            if count == COEFFICIENTS or _fit_error(poly, a, low, high) <= FIT:
                break
        scales = []
        for s in range(LOW_SCALE, HIGH_SCALE + 1):
            y = OCTAVES * s * a
            e = int(mpmath.floor(y))
            head = _float32(mpmath.power(2, y - e))        # 2^f = head + tail
            tail = _float32(mpmath.power(2, y - e) - head)
            # 2^e = 2^first 2^second, second normal; first at most 105, so that the product
            # by y^a <= 2^21 stays finite (the high + low sum of the C is no inf - inf). The
            # clamp changes nothing: y^a >= 2^-12, so e > 140 overflows and e < -170 underflows.
            e = min(max(e, -252), 232)
            second = min(max(e, -126), 127)
            first = e - second
            tail = tail * 2.0 ** first
            if abs(tail) < 2.0 ** -126:   # first < -100: the result underflows to 0 anyway
                tail = 0.0
            scales.append((head * 2.0 ** first, tail, 2.0 ** second))
        return PowTable(exponent, tuple(entries),
                        (0.0,) * (COEFFICIENTS - len(poly)) + tuple(poly), tuple(scales))


def first(t: PowTable) -> int:
    """The index of ``t``'s first nonzero coefficient: the inline path starts its Horner there."""
    return next(i for i, c in enumerate(t.coefficients) if c != 0.0)


def bound(exponent) -> float:
    """The stated maximum relative error of twsb_powf(x, exponent) over MAGNITUDES, either path."""
    a = float(exponent)
    return next(b for top, b in BOUNDS if a <= top)


def served(exponent) -> bool:
    """True if the C printer writes base**exponent with twsb_powf (a number in (-1, 2])."""
    return -1.0 < float(exponent) <= 2.0
