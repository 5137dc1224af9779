"""ANPD: Han's fal, k |e|^(c-1) e above delta, k delta^(c-1) e inside the band, plus the
model compensation of eq. (24). Inside the band it is linear: analyze checks that band."""

from .base import Law
from .seeds import band_seed


def _power_term(e, c):
    """|e|^c sign(e), written e |e|^(c-1) so that c = 1/2 prints as e / sqrt(|e|)."""
    import sympy as sp
    return e if c == 1 else e * sp.Abs(e) ** (c - 1)


def term(cascade, e, gain, c, delta):
    import sympy as sp
    k, d = cascade.gain(gain), cascade.gain(delta)
    band = cascade.derived(f"{gain}_band", k * d ** (c - 1))
    return sp.Piecewise((k * _power_term(e, c), sp.Abs(e) > d), (band * e, True))


LAW = Law(name="anpd", label="ANPD", title="Adaptive nonlinear PD (ANPD) cascade controller",
          colour="tab:orange", doc="Han's fal terms with a linear band, plus model compensation",
          term=term, power=lambda c: c - 1, linear="band", compensation=True, seed=band_seed, paper=True)
