"""The outputs of `twsbgen simulate`: metrics.json, trajectory.csv, comparison.md and the plots.

This module owns what simulate writes for one law or several (``--compare``) on one scenario:
the per-law metrics.json and trajectory.csv, the Table-2-style comparison.md (built with
:class:`~twsbgen.reports.document.Doc`), and the plots like the paper's Figs. 3-6
(position.png, angle.png, control.png, disturbance.png), drawn with
:mod:`twsbgen.reports.plotting` on an Agg canvas, so importing or calling it never changes the
user's matplotlib backend. :func:`simulate_to_folder` is the command as a function;
:mod:`twsbgen.commands.simulate` is its click shell.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..errors import TwsbError
from .document import Doc
from .folders import header_lines, output_dir

__all__ = ["LAWS", "LAW_NAMES", "parse_laws", "comparison_table", "comparison_markdown",
           "plot_runs", "simulate_to_folder"]

LAWS = ("pd", "npd", "anpd")
LAW_NAMES = {"pd": "PD", "npd": "NPD [16]", "anpd": "ANPD"}
PLOT_DPI = 110


def parse_laws(text):
    """'pd,npd' -> ['pd', 'npd'] (lower case, duplicates dropped); TwsbError on an unknown law."""
    laws = [w.strip().lower() for w in text.split(",") if w.strip()]
    bad = [w for w in laws if w not in LAWS]
    if bad or not laws:
        raise TwsbError(f"--compare: unknown law '{(bad or [text])[0]}' (choose from pd, npd, anpd)")
    return list(dict.fromkeys(laws))


COMPARISON_HEADER = ["controller", "MSE position", "MSE angle", "RMSE position", "RMSE angle",
                     "MAE position", "MAE angle", "max abs pitch", "settling (s)", "fallen"]


def _add_comparison(doc, metrics_by_law, title):
    doc.h(2, title)
    rows = []
    for law, m in metrics_by_law.items():
        settle = "-" if m["settling_time"] is None else f"{m['settling_time']:.2f}"
        fell = f"yes, at {m['fall_time']:.2f} s" if m["fallen"] else "no"
        rows.append([LAW_NAMES.get(law, law),
                     f"{m['position']['mse']:.4g}", f"{m['angle']['mse']:.4g}",
                     f"{m['position']['rmse']:.4g}", f"{m['angle']['rmse']:.4g}",
                     f"{m['position']['mae']:.4g}", f"{m['angle']['mae']:.4g}",
                     f"{m['max_abs_pitch']:.4g}", settle, fell])
    doc.table(COMPARISON_HEADER, rows)


def comparison_table(metrics_by_law: dict, title: str) -> str:
    """A Table-2-style Markdown table: MSE, RMSE, MAE of position (m) and angle (rad) per law."""
    doc = Doc()
    _add_comparison(doc, metrics_by_law, title)
    return doc.markdown()


def comparison_markdown(metrics_by_law: dict, title: str, case, stamp) -> str:
    """comparison.md: the header lines ``stamp``, the comparison table and the overlaid plots."""
    doc = Doc()
    for line in stamp:
        doc.comment(line)
    doc.h(1, f"Comparison: {title}")
    doc.p("Errors in SI: position in m, angle (pitch from upright) in rad. The paper's "
          "Table 2 does not state its units.")
    _add_comparison(doc, metrics_by_law, f"Case {case}")
    for name in ("position", "angle", "control"):
        doc.img(f"{name}.png", name)
    return doc.markdown()


def plot_runs(results: dict, folder, title=""):
    """Overlay runs {label: Result}: position.png, angle.png, control.png, disturbance.png."""
    from .plotting import figure, save

    folder = Path(folder)
    panels = [
        ("position.png", "position (m)", lambda r: r.x, lambda r: r.x_ref, "reference"),
        ("angle.png", "pitch (rad)", lambda r: r.pitch, None, None),
        ("control.png", "wheel torque (N m)", lambda r: r.torque_left, None, None),
    ]
    first = next(iter(results.values()))
    for name, ylabel, signal, reference, ref_label in panels:
        fig = figure(7, 3.4)
        ax = fig.add_subplot()
        if reference is not None:
            ax.plot(first.t, reference(first), "k--", lw=1, label=ref_label)
        for label, r in results.items():
            ax.plot(r.t, signal(r), lw=1.2, label=label + (" (fell)" if r.metrics["fallen"] else ""))
        ax.set_xlabel("time (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}: {ylabel.split(' (')[0]}" if title else ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        save(fig, folder / name, dpi=PLOT_DPI, tight=True)
    if first.disturbance.any():
        fig = figure(7, 2.6)
        ax = fig.add_subplot()
        ax.plot(first.t, first.disturbance, "C3")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("external torque on pitch (N m)")
        ax.set_title("external force (ERRATA 6)")
        ax.grid(alpha=0.3)
        save(fig, folder / "disturbance.png", dpi=PLOT_DPI, tight=True)


def simulate_to_folder(robot: Path, controller: Path, law=None, case="1", compare=None,
                       duration=10.0, initial_tilt=0.0, reference="profile", distance=0.5,
                       pulse_amplitude=None, noise_pitch=0.002, noise_wheel=0.002, seed=0,
                       integration_step=None, out=None, echo=print):
    """Run one law (or several, with ``compare``) on one scenario and write the results.

    Everything is validated and simulated before anything is written.
    """
    from ..model import derive
    from ..simulate import ClosedLoop, Scenario
    from ..spec import load_controller, load_robot

    spec = load_robot(robot)
    ctrl = load_controller(controller, law=law, integration_step=integration_step)
    laws = parse_laws(compare) if compare else [ctrl.law]
    scenario = Scenario(case=case, duration=duration, initial_tilt=initial_tilt, reference=reference,
                        distance=distance, pulse_amplitude=pulse_amplitude, noise_pitch=noise_pitch,
                        noise_wheel=noise_wheel, seed=seed).validate()
    model = derive(spec)
    results = {name: ClosedLoop(model, ctrl.replace(law=name)).simulate(scenario) for name in laws}
    out = Path(out) if out is not None else Path("out") / spec.name / "simulate"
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
            (tmp / "comparison.md").write_text(comparison_markdown(
                {n: r.metrics for n, r in results.items()},
                f"{spec.name}, case {case}, {Doc.literal(ctrl.path.name)}", case, stamp))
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
