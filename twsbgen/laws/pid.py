"""PID: the PD cascade with an integral of the position error in the outer loop.

The integral removes the steady position offset a constant push or a centre of mass off the
wheel axis leaves under PD. It is the law state ``integral1`` (position error units times s),
integrated forward (I+ = I + T e1, T the control period) and clamped to +-integral_limit,
which bounds the pitch reference it can ask for (anti-windup). The law state lives in the
firmware's controller struct, the Python reference's Controller and the simulation's carry.
"""

from .base import Field, Law


def term(cascade, e, gain, c, delta):
    return cascade.gain(gain) * e


def outer(cascade, e1, e1_dot, P):
    import sympy as sp
    limit = cascade.gain("integral_limit")
    integral = cascade.state(
        "integral1", lambda i: sp.Min(sp.Max(i + cascade.period * e1, -limit), limit))
    return P(e1, "kp1") + P(e1_dot, "kd1") + cascade.gain("ki1") * integral


FIELDS = (
    Field("ki1", "", 0.0, "position loop: integral gain (integral of the position error -> "
          "pitch reference)", "gain", param="ki1"),
    Field("integral_limit", "error units s", 1.0, "clamp of the position error's integral "
          "(anti-windup)", "positive", param="integral_limit"),
)

LAW = Law(name="pid", label="PID", title="PID cascade controller (integral position loop)",
          colour="tab:brown", doc="PD cascade with a clamped integral of the position error",
          term=term, outer=outer, fields=FIELDS, linear=None,
          nonlinear="keeps an integral state, which the static linearisation at upright leaves out")
