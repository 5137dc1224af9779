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

__all__ = ["LAWS", "LAW_NAMES", "parse_laws", "verdict_cell", "improvement", "comparison_table",
           "comparison_markdown", "plot_runs", "simulate_to_folder"]

LAWS = ("pd", "npd", "anpd")
LAW_NAMES = {"pd": "PD", "npd": "NPD [16]", "anpd": "ANPD"}
PLOT_DPI = 110


def parse_laws(text, controller=None):
    """--compare's value -> {law: gain file or None}: 'pd,npd' runs each law on --controller's
    gains (None), 'pd=a.toml,anpd=b.toml' each law on its own file (a bare law takes
    ``controller``). Lower case, the first mention of a law wins; TwsbError on an unknown law."""
    laws = {}
    for item in (w.strip() for w in text.split(",")):
        if not item:
            continue
        name, sep, path = item.partition("=")
        name = name.strip().lower()
        if name not in LAWS:
            raise TwsbError(f"--compare: unknown law '{name}' (choose from pd, npd, anpd)")
        if sep and not path.strip():
            raise TwsbError(f"--compare: '{item}' names no gain file (LAW=FILE.toml)")
        laws.setdefault(name, Path(path.strip()) if sep else controller)
    if not laws:
        raise TwsbError(f"--compare: unknown law '{text}' (choose from pd, npd, anpd)")
    return laws


COMPARISON_HEADER = ["controller", "MSE position", "MSE angle", "RMSE position", "RMSE angle",
                     "MAE position", "MAE angle", "max abs pitch", "verdict", "control effort"]
# Table 2's six error figures, in its column order.
ERROR_FIGURES = [(f, q) for f in ("mse", "rmse", "mae") for q in ("position", "angle")]


def verdict_cell(m):
    """The verdict column: settled (s after the transient), in band, limit cycle, not settled, fell."""
    v = m["verdict"]
    if v == "fell":
        return f"fell at {m['fall_time']:.2f} s"
    if v == "limit_cycle":
        lc = m["limit_cycle"]
        return f"limit cycle {lc['amplitude_rad']:.2g} rad p-p at {lc['frequency_hz']:.2g} Hz"
    if v == "settled":
        return f"settled {m['settling_time']:.2f} s after {m['transient_end']:.2f} s"
    return {"in_band": "never left the bands", "not_settled": "up, not settled"}[v]


def improvement(anpd, other):
    """ANPD's improvement over another law (%), as the paper computes it: (other - anpd) / other."""
    return float("nan") if other == 0 else 100.0 * (other - anpd) / other


def _add_comparison(doc, metrics_by_law, title, gains_by_law=None):
    doc.h(2, title)
    rows = []
    for law, m in metrics_by_law.items():
        rows.append([LAW_NAMES.get(law, law)]
                    + [f"{m[q][f]:.4g}" for f, q in ERROR_FIGURES]
                    + [f"{m['max_abs_pitch']:.4g}", verdict_cell(m), f"{m['control_effort']:.4g}"])
    doc.table(COMPARISON_HEADER, rows)
    if "anpd" in metrics_by_law and len(metrics_by_law) > 1:
        a = metrics_by_law["anpd"]
        rows = [[f"over {LAW_NAMES.get(law, law)}"]
                + [f"{improvement(a[q][f], m[q][f]):.2f}" for f, q in ERROR_FIGURES]
                for law, m in metrics_by_law.items() if law != "anpd"]
        doc.p("ANPD's improvement (%), as the paper computes it: 100 (other - ANPD) / other, per "
              "figure (negative: ANPD is worse).")
        doc.table(["ANPD improvement (%)"] + [f"{f.upper()} {q}" for f, q in ERROR_FIGURES], rows)
    if gains_by_law:
        doc.p("Gains each law ran with:")
        doc.table(["controller", "gain file", "kp1", "kd1", "kp2", "kd2", "c1", "c2", "period (s)"],
                  [[LAW_NAMES.get(law, law), Doc.literal(Path(c.path).name)]
                   + [f"{getattr(c, k):.6g}" for k in ("kp1", "kd1", "kp2", "kd2", "c1", "c2", "period")]
                   for law, c in gains_by_law.items()])


def comparison_table(metrics_by_law: dict, title: str, gains_by_law=None) -> str:
    """A Table-2-style Markdown table: MSE, RMSE, MAE of position (m) and angle (rad) per law,
    max |pitch|, verdict, control effort; ANPD's improvement; the gains each law ran with."""
    doc = Doc()
    _add_comparison(doc, metrics_by_law, title, gains_by_law)
    return doc.markdown()


def comparison_markdown(metrics_by_law: dict, title: str, case, stamp, gains_by_law=None,
                        scenario_text="", unit="N m") -> str:
    """comparison.md: the header lines ``stamp``, the comparison table and the overlaid plots;
    ``unit``: the robot's command unit (RobotSpec.command_unit)."""
    doc = Doc()
    for line in stamp:
        doc.comment(line)
    doc.h(1, f"Comparison: {title}")
    doc.p("Errors in SI: position in m, angle (pitch from upright) in rad; control effort "
          f"sum of (torque_left^2 + torque_right^2) T in ({Doc.literal(unit)})^2 s. The paper's Table 2 does not "
          "state its units. Verdicts (docs/controller.md): settled (errors inside 0.02 m and "
          "0.02 rad to the end, timed from the end of the reference's motion and the "
          "disturbance), never left the bands, limit cycle (a sustained oscillation in the last "
          "2 s), up but not settled, fell." + (f" Scenario: {scenario_text}." if scenario_text else ""))
    _add_comparison(doc, metrics_by_law, f"Case {case}", gains_by_law)
    for name in ("position", "angle", "control"):
        doc.img(f"{name}.png", name)
    return doc.markdown()


def disturbance_label(loop) -> str:
    """The axis label of the disturbance a ClosedLoop applies: its name, where, and unit."""
    spec = loop.model.spec
    if not spec.disturbances:
        return "disturbance"
    d = spec.disturbances[loop.disturbance_slot]
    return f"disturbance {d.name} ({d.unit})" if d.unit else f"disturbance {d.name}"


def plot_runs(results: dict, folder, title="", command="wheel command (N m)",
              disturbance="disturbance on the pitch (N m)"):
    """Overlay runs {label: Result}: position.png, angle.png, control.png, disturbance.png.
    command, disturbance: axis labels with the robot's names and units (RobotSpec.command_label,
    :func:`disturbance_label`)."""
    from .plotting import figure, save

    folder = Path(folder)
    panels = [
        ("position.png", "position (m)", lambda r: r.x, lambda r: r.x_ref, "reference"),
        ("angle.png", "pitch (rad)", lambda r: r.pitch, None, None),
        ("control.png", command, lambda r: r.torque_left, None, None),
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
        ax.set_ylabel(disturbance)
        ax.set_title("external force (ERRATA 6)")
        ax.grid(alpha=0.3)
        save(fig, folder / "disturbance.png", dpi=PLOT_DPI, tight=True)


def simulate_to_folder(robot: Path, controller: Path, law=None, case="1", compare=None,
                       duration=10.0, initial_tilt=0.0, reference="profile", distance=0.5,
                       pulse="printed", pulse_amplitude=None, noise_pitch=0.002, noise_wheel=0.002,
                       seed=0, integration_step=None, out=None, echo=print, default_out=None,
                       scenario_file=None):
    """Run one law (or several, with ``compare``: 'pd,npd,anpd' on ``controller``'s gains, or
    'pd=FILE,anpd=FILE' each on its own) on one scenario and write the results.

    With ``scenario_file`` (a scenario TOML, twsbgen.scenarios) the scenario comes from it and
    the case and scenario arguments are not used. Everything is validated and simulated before
    anything is written.
    """
    from ..model import derive
    from ..simulate import ClosedLoop, Scenario, verdict_text
    from ..spec import load_controller, load_robot

    spec = load_robot(robot)
    ctrl = load_controller(controller, law=law, integration_step=integration_step)
    files = parse_laws(compare, None) if compare else {ctrl.law: None}
    controllers = {name: (ctrl if path is None else
                          load_controller(path, integration_step=integration_step)).replace(law=name)
                   for name, path in files.items()}
    laws = list(controllers)
    if scenario_file is not None:
        from ..scenarios import load_scenario
        scenario = load_scenario(scenario_file, spec)
        case = scenario.case
    else:
        scenario = Scenario(case=case, duration=duration, initial_tilt=initial_tilt,
                            reference=reference, distance=distance, pulse=pulse,
                            pulse_amplitude=pulse_amplitude, noise_pitch=noise_pitch,
                            noise_wheel=noise_wheel, seed=seed).validate()
    model = derive(spec)
    loops = {name: ClosedLoop(model, c) for name, c in controllers.items()}
    results = {name: loop.simulate(scenario) for name, loop in loops.items()}
    scenario_text = loops[laws[0]].pulse_label(scenario) if case == "2" else ""
    out = Path(out) if out is not None else default_out(None, spec, "") / "simulate"
    inputs = [(spec.path.name, spec.digest)] + list(dict.fromkeys(
        (Path(c.path).name, c.digest) for c in controllers.values()))
    if scenario_file is not None:
        from ..spec import read_toml
        inputs.append((Path(scenario_file).name, read_toml(scenario_file)[1]))
    stamp = header_lines("simulation", inputs)
    names = ", ".join(dict.fromkeys(Path(c.path).name for c in controllers.values()))
    where = f"case {case}" if scenario_file is None else f"scenario {Path(scenario_file).name}"
    title = f"{spec.name}, {where}, {names}"
    labels = {"command": spec.command_label,
              "disturbance": disturbance_label(loops[laws[0]])}
    with output_dir(out) as tmp:
        for name, result in results.items():
            folder = tmp if len(laws) == 1 else tmp / name
            folder.mkdir(exist_ok=True)
            data = {"law": name, "case": case, "gains": Path(controllers[name].path).name,
                    **({"scenario": Path(scenario_file).name} if scenario_file is not None else {}),
                    **({"pulse": scenario_text} if scenario_text else {}),
                    **result.metrics, "generator": stamp}
            (folder / "metrics.json").write_text(json.dumps(data, indent=2) + "\n")
            (folder / "trajectory.csv").write_text(result.csv())
            if len(laws) > 1:
                plot_runs({LAW_NAMES[name]: result}, folder, f"{title}, {LAW_NAMES[name]}", **labels)
        plot_runs({LAW_NAMES[n]: r for n, r in results.items()}, tmp, title, **labels)
        if len(laws) > 1:
            (tmp / "comparison.md").write_text(comparison_markdown(
                {n: r.metrics for n, r in results.items()},
                f"{spec.name}, {Doc.literal(where)}, {Doc.literal(names)}", case, stamp, controllers,
                scenario_text, spec.command_unit))
    if scenario_text:
        echo(f"  {where if scenario_file is not None else 'case 2'}: {scenario_text}")
    for name, result in results.items():
        m = result.metrics
        echo(f"  {LAW_NAMES[name]:9s} {where}: {verdict_text(m)}; position RMSE "
             f"{m['position']['rmse']:.4g} m, angle RMSE {m['angle']['rmse']:.4g} rad")
    echo(f"wrote {out}")
    return results
