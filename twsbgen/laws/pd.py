"""PD: each term linear, k e (the paper's baseline)."""

from .base import Law


def term(cascade, e, gain, c, delta):
    return cascade.gain(gain) * e


LAW = Law(name="pd", label="PD", title="PD cascade controller", colour="tab:blue",
          doc="linear P and D terms, k e", term=term, paper=True)
