"""How examples/anpd_gains.toml, experiment_gains.toml, nxtway_gs_gains.toml and
hobby_12v_gains.toml were designed.

Discrete LQR on the upright linearisation (reduced to position, velocity, pitch, pitch rate
and one common wheel command) gives a linear state feedback; it is written as the cascade's
PD gains, then turned into ANPD gains whose threshold band is exactly that linear design
(k = k_lin delta^(1 - c)). Run: python examples/design_gains.py
"""

from pathlib import Path

from twsbgen.analysis import anpd_gains_from_linear, cascade_gains_from_lqr
from twsbgen.model import derive
from twsbgen.spec import load_robot

HERE = Path(__file__).parent
DESIGNS = [
    # robot, period (s), LQR weights on [x, v, pitch, pitch_rate], r, c1, c2, delta1, delta2
    ("paper_sim.toml", 0.01, (100, 1, 10, 0.1), 10, 0.5, 1.5, 0.1, 0.1),
    ("experiment.toml", 0.001, (100, 1, 10, 0.1), 0.1, 0.1, 0.3, 0.1, 0.1),
    ("nxtway_gs.toml", 0.001, (100, 1, 10, 0.1), 1, 0.5, 1.5, 0.1, 0.1),
    ("hobby_12v.toml", 0.005, (100, 1, 10, 0.1), 1, 0.5, 1.5, 0.1, 0.1),
]

for robot, period, q, r, c1, c2, d1, d2 in DESIGNS:
    model = derive(load_robot(HERE / robot))
    linear = cascade_gains_from_lqr(model, period, q, r)
    anpd = anpd_gains_from_linear(linear, c1, c2, d1, d2)
    print(f"# {robot}: LQR q={q} r={r} at {period} s -> linear {({k: round(float(v), 4) for k, v in linear.items()})}")
    for key, value in anpd.items():
        print(f"{key} = {value:.4f}")

# examples/lqr_gains.toml: the lqr law on paper_sim.toml (its gains are the same discrete LQR at
# 0.01 s as the cascade's linear gains, twsbgen.analysis.lqr_controller), with the default limits.
from twsbgen.analysis import lqr_controller
from twsbgen.spec import controller_defaults

lqr = lqr_controller(derive(load_robot(HERE / "paper_sim.toml")), controller_defaults(period=0.01))
print("# lqr_gains.toml")
for key in ("kp1", "kd1", "kp2", "kd2"):
    print(f"{key} = {getattr(lqr, key)!r}")
