"""NPD (the paper's ref. [16]): k |e|^c sign(e), zero at e = 0 even for c < 1.

Its gain |e|^(c-1) is unbounded (c < 1) or zero (c > 1) at e = 0, so it has no linearisation
at upright (linear=None): no linear verdict, poles or margins of its own; analyze's sampled
certificate (--roa) and the runs are its evidence.
"""

from .base import Law
from .seeds import band_seed


def term(cascade, e, gain, c, delta):
    import sympy as sp
    return cascade.gain(gain) * sp.sign(e) * sp.Abs(e) ** c


LAW = Law(name="npd", label="NPD", cite="[16]", title="Nonlinear PD (NPD) cascade controller",
          colour="tab:purple", doc="power-law terms k |e|^c sign(e) (ref. [16])", term=term,
          power=lambda c: c, linear=None,
          nonlinear="has no linearisation at e = 0 (its gain |e|^(c-1) is unbounded there for c < 1)", seed=band_seed, paper=True)
