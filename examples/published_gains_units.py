"""Which readings of the units make the paper's published gains balance paper_sim.toml?

The paper never states the units of kp1, kd1, kp2, kd2. This script simulates the GA gains
(paper_ga_gains.toml) and the untuned gains (paper_untuned_gains.toml) under every reading of
position error (m, cm, mm), angle error (rad, deg) and controller output (N m times 1, 0.1,
0.01, 0.001), for PD and ANPD, in cases 1 and 2, and prints which readings balance the robot,
with case 1's RMSEs to the significant digits that survive a 1e-9 rad change of the initial
pitch (twsbgen simulate's rule; "n.r.": none does). docs/controller.md quotes its output. Run:
python examples/published_gains_units.py
"""

import itertools
from pathlib import Path

import numpy as np

from twsbgen.model import derive
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.simulate.metrics import PERTURBATION, agreeing_digits
from twsbgen.spec import ANGLE_UNITS, POSITION_UNITS, load_controller, load_robot

HERE = Path(__file__).parent
SCALES = (1.0, 0.1, 0.01, 0.001)


def study(gains_file, law, model):
    controller = load_controller(HERE / gains_file, law=law)
    loop = ClosedLoop(model, controller, compile=True)
    readings = list(itertools.product(POSITION_UNITS, ANGLE_UNITS, SCALES))
    cp = np.array([loop.control_parameters(position_scale=POSITION_UNITS[p], angle_scale=ANGLE_UNITS[a],
                                           output_scale=s) for p, a, s in readings])
    # case 2 under the gravity_23deg reading: the table of docs/controller.md was made with it
    cases = {case: loop.batch(Scenario(case=case, pulse="gravity_23deg"), cp) for case in ("1", "2")}
    again = loop.batch(Scenario(case="1", initial_tilt=PERTURBATION), cp)
    return readings, cases, again


def reproduced(value, again):
    """A figure to the significant digits (at most 4) it shares with the perturbed run's."""
    d = agreeing_digits(value, again)
    return f"{value:.{d}g}" if d else "n.r."


def verdict(metrics, i):
    """falls (|pitch| past the fall limit), oscillates (never settles) or balances (settles)."""
    if metrics["fallen"][i]:
        return "falls"
    return "balances" if metrics["verdict"][i] in ("settled", "in_band") else "oscillates"


def main():
    model = derive(load_robot(HERE / "paper_sim.toml"))
    print("| gains | law | position | angle | output (N m per unit) | case 1 | case 2 | pos RMSE 1 (m) | angle RMSE 1 (rad) |")
    print("|---|---|---|---|---|---|---|---|---|")
    for gains_file in ("paper_ga_gains.toml", "paper_untuned_gains.toml"):
        for law in ("pd", "anpd"):
            readings, cases, again = study(gains_file, law, model)
            for i, (p, a, s) in enumerate(readings):
                mark = [verdict(cases[c], i) for c in ("1", "2")]
                if "balances" in mark or (p, a, s) == ("m", "rad", 1.0):
                    print(f"| {gains_file} | {law} | {p} | {a} | {s:g} | {mark[0]} | {mark[1]} | "
                          + " | ".join(reproduced(cases["1"][k][i], again[k][i])
                                       for k in ("position.rmse", "angle.rmse")) + " |")


if __name__ == "__main__":
    main()
