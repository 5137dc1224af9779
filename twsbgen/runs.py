"""Simulation runs written to a folder: what `twsbgen simulate` does, as a function."""

from __future__ import annotations

import json
from pathlib import Path

from .errors import TwsbError
from .reports.folders import header_lines, output_dir

LAWS = ("pd", "npd", "anpd")
LAW_NAMES = {"pd": "PD", "npd": "NPD [16]", "anpd": "ANPD"}


def parse_laws(text):
    laws = [w.strip().lower() for w in text.split(",") if w.strip()]
    bad = [w for w in laws if w not in LAWS]
    if bad or not laws:
        raise TwsbError(f"--compare: unknown law '{(bad or [text])[0]}' (choose from pd, npd, anpd)")
    return list(dict.fromkeys(laws))


def comparison_table(metrics_by_law: dict, title: str) -> str:
    """A Table-2-style Markdown table: MSE, RMSE, MAE of position (m) and angle (rad) per law."""
    lines = [f"## {title}", "",
             "| controller | MSE position | MSE angle | RMSE position | RMSE angle | MAE position | MAE angle | max abs pitch | settling (s) | fallen |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for law, m in metrics_by_law.items():
        settle = "-" if m["settling_time"] is None else f"{m['settling_time']:.2f}"
        fell = f"yes, at {m['fall_time']:.2f} s" if m["fallen"] else "no"
        lines.append(
            f"| {LAW_NAMES.get(law, law)} | {m['position']['mse']:.4g} | {m['angle']['mse']:.4g} | "
            f"{m['position']['rmse']:.4g} | {m['angle']['rmse']:.4g} | {m['position']['mae']:.4g} | "
            f"{m['angle']['mae']:.4g} | {m['max_abs_pitch']:.4g} | {settle} | {fell} |")
    return "\n".join(lines) + "\n"


def simulate_to_folder(robot: Path, controller: Path, law=None, case="1", compare=None,
                       duration=10.0, initial_tilt=0.0, reference="profile", distance=0.5,
                       pulse_amplitude=None, noise_pitch=0.002, noise_wheel=0.002, seed=0,
                       integration_step=None, out=None, echo=print, default_out=None):
    """Run one law (or several, with ``compare``) on one scenario and write the results.

    Everything is validated and simulated before anything is written.
    """
    from .model import derive
    from .plots import plot_runs
    from .simulate import ClosedLoop, Scenario
    from .spec import load_controller, load_robot

    spec = load_robot(robot)
    ctrl = load_controller(controller, law=law, integration_step=integration_step)
    laws = parse_laws(compare) if compare else [ctrl.law]
    scenario = Scenario(case=case, duration=duration, initial_tilt=initial_tilt, reference=reference,
                        distance=distance, pulse_amplitude=pulse_amplitude, noise_pitch=noise_pitch,
                        noise_wheel=noise_wheel, seed=seed).validate()
    model = derive(spec)
    results = {name: ClosedLoop(model, ctrl.replace(law=name)).simulate(scenario) for name in laws}
    out = Path(out) if out is not None else default_out(None, spec, "") / "simulate"
    stamp = header_lines("simulation", [(spec.path.name, spec.digest), (ctrl.path.name, ctrl.digest)])
    title = f"{spec.name}, case {case}, {ctrl.path.name}"
    with output_dir(out) as tmp:
        for name, result in results.items():
            folder = tmp if len(laws) == 1 else tmp / name
            folder.mkdir(exist_ok=True)
            data = {"law": name, "case": case, **result.metrics, "generator": stamp}
            (folder / "metrics.json").write_text(json.dumps(data, indent=2) + "\n")
            (folder / "trajectory.csv").write_text(result.csv())
            if len(laws) > 1:
                plot_runs({LAW_NAMES[name]: result}, folder, f"{title}, {LAW_NAMES[name]}")
        plot_runs({LAW_NAMES[n]: r for n, r in results.items()}, tmp, title)
        if len(laws) > 1:
            text = [f"<!-- {line} -->" for line in stamp]
            text += [f"# Comparison: {title}", "",
                     "Errors in SI: position in m, angle (pitch from upright) in rad. The paper's "
                     "Table 2 does not state its units.", "",
                     comparison_table({n: r.metrics for n, r in results.items()}, f"Case {case}"),
                     "![position](position.png)\n\n![angle](angle.png)\n\n![control](control.png)\n"]
            (tmp / "comparison.md").write_text("\n".join(text))
    for name, result in results.items():
        m = result.metrics
        if m["fallen"]:
            state = f"FELL at {m['fall_time']:.2f} s"
        elif m["settling_time"] is None:
            state = "stayed up but did not settle"
        else:
            state = f"balanced, settled at {m['settling_time']:.2f} s"
        echo(f"  {LAW_NAMES[name]:9s} case {case}: {state}; position RMSE {m['position']['rmse']:.4g} m, "
             f"angle RMSE {m['angle']['rmse']:.4g} rad")
    echo(f"wrote {out}")
    return results
