"""Poles: their deterministic order, the poles.json and report tables, and stability tests.

Continuous poles are in rad/s (stable when every Re s < -STABILITY_TOLERANCE), discrete poles
are eigenvalues of the sampled loop (stable when every |z| < 1 - STABILITY_TOLERANCE). Also gives
:func:`clean`, the 10-significant-digit rounding every JSON number of `twsbgen analyze` goes
through (its home is twsbgen.jsonable).
"""

from __future__ import annotations

import numpy as np

from ..jsonable import clean

__all__ = ["STABILITY_TOLERANCE", "clean", "sorted_poles", "pole_list", "pole_table", "pole_text",
           "is_stable", "stability_figure"]

STABILITY_TOLERANCE = 1e-9      # a pole with Re s > -tol (or |z| > 1 - tol) is not asymptotically stable


def sorted_poles(poles):
    """Poles sorted by real then imaginary part (deterministic order), as complex numbers."""
    poles = np.asarray(poles, complex).ravel()
    return sorted(poles, key=lambda p: (round(p.real, 8), round(p.imag, 8)))


def pole_list(poles):
    """[[re, im], ...] rounded to 10 significant digits: the poles.json form."""
    return [[clean(p.real), clean(p.imag)] for p in sorted_poles(poles)]


def pole_table(poles, period=None):
    """Per pole: re, im, natural frequency wn (rad/s) and damping ratio zeta.

    Discrete poles (``period`` given) are mapped with s = ln(z) / T first; a pole at z = 0 has
    wn = inf. A pole at s = 0 has wn = 0 and no damping ratio (None).
    """
    rows = []
    for p in sorted_poles(poles):
        if period is not None:
            s = complex(-np.inf) if abs(p) == 0 else np.log(p) / period
        else:
            s = p
        wn = abs(s)
        zeta = None if wn == 0 or not np.isfinite(wn) else -s.real / wn
        rows.append({"re": p.real, "im": p.imag, "wn": wn, "zeta": zeta,
                     "magnitude": abs(p) if period is not None else None})
    return rows


def pole_text(p, digits=5):
    """A pole as the report writes it: "re" or "re ± imj" to ``digits`` significant digits."""
    re, im = clean(p.real, digits), clean(abs(p.imag), digits)
    if im == 0:
        return f"{re:.{digits}g}"
    return f"{re:.{digits}g} ± {im:.{digits}g}j"


def is_stable(poles, discrete=False, tol=STABILITY_TOLERANCE):
    """Asymptotically stable: every Re s < 0 (continuous) or every |z| < 1 (discrete)."""
    poles = np.asarray(poles, complex)
    if discrete:
        return bool(np.all(np.abs(poles) < 1 - tol))
    return bool(np.all(poles.real < -tol))


def stability_figure(poles, discrete=False):
    """Spectral abscissa max Re s (continuous) or spectral radius max |z| (discrete)."""
    poles = np.asarray(poles, complex)
    return float(np.max(np.abs(poles))) if discrete else float(np.max(poles.real))
