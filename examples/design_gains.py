"""How examples/anpd_gains.toml, experiment_gains.toml, nxtway_gs_gains.toml and
hobby_12v_gains.toml were designed.

Discrete LQR on the upright linearisation (reduced to position, velocity, pitch, pitch rate
and one common wheel command) gives a linear state feedback; it is written as the cascade's
PD gains, then turned into ANPD gains whose threshold band is exactly that linear design
(k = k_lin delta^(1 - c)). ANPD adds its model compensation (eq. 24) to the PD terms: on a
voltage-driven robot its linear form at upright is not zero (it cancels the back-EMF damping),
so the PD part gets the LQR's feedback less that (twsbgen.analysis.compensation_gains) and the
law as a whole is the design. Run: python examples/design_gains.py
"""

from pathlib import Path

from twsbgen.analysis import anpd_gains_from_linear, cascade_gains_from_lqr, compensation_gains
from twsbgen.model import derive
from twsbgen.spec import controller_defaults, load_robot

HERE = Path(__file__).parent
DESIGNS = [
    # robot, period (s), LQR weights on [x, v, pitch, pitch_rate], r, c1, c2, delta1, delta2
    ("paper_sim.toml", 0.01, (100, 1, 10, 0.1), 10, 0.5, 1.5, 0.1, 0.1),
    # The voltage robots. r = 0.01 per V^2 on the NXTway-GS and the hobby robot puts the slowest
    # mode under analyze's 0.5 s (r = 1 leaves it at 2.4-2.6 s, the position creeping back).
    # delta2 = 1 rad/s: the rate errors of a recovery from a 0.1 rad tilt reach 1-2 rad/s, and
    # with the band at 0.1 rad/s ANPD's D gain there is (|e'| / delta2)^(c2 - 1) times the
    # design's (x3 to x4.5 at c2 = 1.5): the hobby robot then limit-cycles, the NXTway-GS falls.
    ("experiment.toml", 0.001, (100, 1, 10, 0.1), 0.1, 0.1, 0.3, 0.1, 1.0),
    ("nxtway_gs.toml", 0.004, (100, 1, 10, 0.1), 0.01, 0.5, 1.5, 0.1, 1.0),   # Yamamoto's 4 ms
    ("hobby_12v.toml", 0.01, (100, 1, 10, 0.1), 0.01, 0.5, 1.5, 0.1, 1.0),    # an Uno's 10 ms
]

for robot, period, q, r, c1, c2, d1, d2 in DESIGNS:
    model = derive(load_robot(HERE / robot))
    compensation = compensation_gains(model, controller_defaults(law="anpd", period=period))
    linear = cascade_gains_from_lqr(model, period, q, r, compensation)
    anpd = anpd_gains_from_linear(linear, c1, c2, d1, d2)
    print(f"# {robot}: LQR q={q} r={r} at {period} s -> linear {({k: round(float(v), 4) for k, v in linear.items()})}")
    for key, value in anpd.items():
        print(f"{key} = {value:.4f}")

# examples/lqr_gains.toml: the lqr law on paper_sim.toml (its gains are the same discrete LQR at
# 0.01 s as the cascade's linear gains, twsbgen.analysis.lqr_controller), with the default limits.
from twsbgen.analysis import lqr_controller

lqr = lqr_controller(derive(load_robot(HERE / "paper_sim.toml")), controller_defaults(period=0.01))
print("# lqr_gains.toml")
for key in ("kp1", "kd1", "kp2", "kd2"):
    print(f"{key} = {getattr(lqr, key)!r}")
