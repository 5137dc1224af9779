"""The Table-2-style figures of docs/controller.md ("Reproduction"): per-law tuned gains on cases 1
and 2 as printed, the untuned gains of Figs. 7-9, the c2 = 1.5 speed variant, the readings of case
2, and the Sec. 4.2 robot without and with the attached 0.4 kg item. Prints Markdown. Each
figure is printed to the significant digits that survive a 1e-9 rad change of the run's initial
pitch (twsbgen simulate's rule, ClosedLoop.simulate_reproducible; "n.r.": none does), and the
last column is the run's fewest.

    python examples/reproduction_tables.py
"""

from dataclasses import replace
from pathlib import Path

import numpy as np

from twsbgen import derive, load_controller, load_robot
from twsbgen.analysis import BandStability
from twsbgen.reports.simulate import ERROR_FIGURES, improvement_cell, law_name, verdict_cell
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.simulate.metrics import PERTURBATION, agreeing_digits, figure_digits, printed_figures

HERE = Path(__file__).resolve().parent
TUNED = {"pd": "tuned_pd.toml", "npd": "tuned_npd.toml", "anpd": "tuned_anpd.toml"}


def reproduced(value, again, most=3):
    """A figure of this table's own to the digits it shares with the perturbed run's ("n.r.")."""
    d = agreeing_digits(value, again, most)
    return f"{value:.{d}g}" if d else "n.r."


def ends(r):
    """A run's peak speed (m/s) and final position (m)."""
    return float(np.max(np.abs(np.gradient(r.x, r.t)))), float(r.x[-1])


def row(label, law, m, x_end, speed, radius):
    cells = printed_figures(m)
    return ("| " + " | ".join([label, law_name(law)] + [cells[f"{q}.{f}"] for f, q in ERROR_FIGURES]
                              + [cells["max_abs_pitch"], speed, x_end,
                                 verdict_cell(m), cells["control_effort"],
                                 "-" if radius is None or np.isnan(radius) else f"{radius:.4f}",
                                 cells["digits"]]) + " |")


def table(title, robot, runs, scenario_of):
    """runs: [(label, law, gain file)]; scenario_of: case -> Scenario."""
    model = derive(load_robot(HERE / robot))
    print(f"\n### {title}\n")
    print("| gains | law | " + " | ".join(f"{f.upper()} {q}" for f, q in ERROR_FIGURES)
          + " | max abs pitch | peak speed (m/s) | x at 10 s (m) | verdict | effort | spectral radius"
          " | reproducible digits |")
    print("|" + "---|" * 15)
    metrics = {}
    for case, scenario in scenario_of.items():
        for label, law, gains in runs:
            c = load_controller(HERE / gains).replace(law=law)
            try:
                radius = BandStability(model, c).radius([{g: getattr(c, g) for g in
                                                          ("kp1", "kd1", "kp2", "kd2")}])[0]
            except Exception:          # upright is not an equilibrium (the attached item)
                radius = None
            loop = ClosedLoop(model, c, compile=c.period < 0.005)
            r = loop.simulate_reproducible(scenario)
            # the same rule for this table's own columns: the run from a perturbed initial pitch
            again = loop.simulate(replace(scenario, initial_tilt=scenario.initial_tilt + PERTURBATION))
            speed, x_end = (reproduced(a, b) for a, b in zip(ends(r), ends(again)))
            metrics[(case, law)] = r.metrics
            print(row(f"{label}, case {case}", law, r.metrics, x_end, speed, radius))
    print()
    for case in scenario_of:
        if (case, "anpd") not in metrics:
            continue
        a = metrics[(case, "anpd")]
        for law in ("pd", "npd"):
            if (case, law) in metrics:
                m = metrics[(case, law)]
                print(f"- case {case}, ANPD's improvement over {law_name(law)} (%, MSE/RMSE/MAE "
                      "position, angle): " + ", ".join(
                          improvement_cell(a[q][f], m[q][f], min(figure_digits(a)[f"{q}.{f}"],
                                                                 figure_digits(m)[f"{q}.{f}"]))
                          for f, q in ERROR_FIGURES))


CASES = {"1": Scenario(case="1"), "2": Scenario(case="2")}
table("Per-law GA-tuned gains, cases 1 and 2 as printed", "paper_sim.toml",
      [(TUNED[law], law, TUNED[law]) for law in ("pd", "npd", "anpd")], CASES)
table("The untuned gains of Sec. 4.1 (Figs. 7-9), SI", "paper_sim.toml",
      [("paper_untuned_gains.toml", law, "paper_untuned_gains.toml") for law in ("pd", "npd", "anpd")],
      CASES)
table("ANPD with c2 = 1.5 (the speed variant)", "paper_sim.toml",
      [("tuned_gains_c2_1p5.toml", "anpd", "tuned_gains_c2_1p5.toml")], CASES)
table("Readings of case 2 (tuned_anpd.toml)", "paper_sim.toml",
      [("tuned_anpd.toml", "anpd", "tuned_anpd.toml")],
      {"2 gravity_23deg": Scenario(case="2", pulse="gravity_23deg")})
table("Reading: 0.4014 N at the body's centre of mass (paper_sim_push.toml)", "paper_sim_push.toml",
      [(TUNED[law], law, TUNED[law]) for law in ("pd", "npd", "anpd")], {"2": Scenario(case="2")})
table("Sec. 4.2 robot, case 1 (experiment.toml, experiment_gains.toml, 1 ms)", "experiment.toml",
      [("experiment_gains.toml", law, "experiment_gains.toml") for law in ("pd", "npd", "anpd")],
      {"1": Scenario(case="1")})
table("Sec. 4.2 robot, case 2: the 0.4 kg item attached (experiment_mass.toml)", "experiment_mass.toml",
      [("experiment_gains.toml", law, "experiment_gains.toml") for law in ("pd", "npd", "anpd")],
      {"2 (item)": Scenario(case="1")})
