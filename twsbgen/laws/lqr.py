"""LQR: the discrete LQR design at the control period, run as the clamped PD cascade.

The fair causal baseline beside PD, NPD and ANPD: the same cascade, terms k e, the same limits
(torque_limit on each wheel, the pitch_ref_limit clamp, fall_limit, period); only the gains
differ. They are the design's, not the user's: K of the discrete LQR on z = [x, v, pitch,
pitch_rate] at the controller's period (weights q = 100, 1, 10, 0.1, r = 10 on the common
command), written as kp1 = k_x / k_pitch, kd1 = k_v / k_pitch (rad of pitch reference per m,
per m/s), kp2 = k_pitch (N m per rad), kd2 = k_rate (N m s per rad): an exact rewriting of
u = -K z while the clamp is not reached. twsbgen.analysis.lqr_controller writes them
(docs/controller.md, "The LQR law").
"""

from .base import Law
from .pd import term

LAW = Law(name="lqr", label="LQR", cite="(clamped cascade)",
          title="LQR design run as a clamped PD cascade controller", colour="darkgreen",
          doc="the discrete LQR design's gains in the clamped PD cascade (a baseline)", term=term,
          design="the discrete LQR at the control period (twsbgen.analysis.lqr_controller)")
