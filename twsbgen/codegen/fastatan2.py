"""The firmware's atan2: ``twsb_atan2f`` (templates/c/fast_atan2.c.j2) and its error bound,
stated in the generated C and held by tests/test_fast_atan2.py.

The estimator's accelerometer pitch and the safety logic's tilt are atan2(-a_forward, a_up). A C
libm's atan2f is a different program on each target (glibc's, newlib's, avr-libc's) and
numpy's float32 arctan2 another on each CPU (its SIMD variants), so the firmware and its Python
references agreed to an ulp at best, and SIL and PIL parted there. twsb_atan2f is float32
division and twsb_madd only, so every IEEE-754 single-precision FPU computes the same bits
whatever the flags, and the references run the same function ported line by line
(templates/python/fast_atan2.py.j2): the estimator's C equals its reference bit for bit.
"""

from __future__ import annotations

__all__ = ["MAX_ULP", "BOUND_TEXT"]

# Maximum error of twsb_atan2f in float32 ulps of the exact value (numpy's double arctan2 of the
# float32 pair), measured by tests/test_fast_atan2.py: 2.47 over every float32 ratio in
# [2^-30, 1] at four scales and signs, 2.31 over 20 million pairs of every magnitude and angle
# (the AVR's split multiply-add: 2.42 and 2.31). It comes from rounding the ratio n / d (or
# (n - d) / (n + d)), Cephes' polynomial and the sum with k pi/4; the bound leaves half an ulp
# for the pairs no sweep met.
MAX_ULP = 3.0
BOUND_TEXT = "3 ulp for any pair of floats (2.5 measured)"
