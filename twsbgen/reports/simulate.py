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
import math
from pathlib import Path

import numpy as np

from ..errors import TwsbError
from ..laws import LAWS
from .document import Doc
from .folders import header_lines, output_dir, written_line
from .plotting import figure, law_colour, save

__all__ = ["law_name", "parse_laws", "verdict_cell", "improvement", "comparison_table",
           "comparison_markdown", "plot_files", "plot_runs", "plot_figure", "result_figure",
           "animate", "simulate_to_folder"]

PLOT_DPI = 110


def law_name(law):
    """A law's name in simulate's tables and lines: its registry label and reference."""
    return LAWS[law].table_label if law in LAWS else law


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
            raise TwsbError(f"--compare: unknown law '{name}' (choose from {', '.join(LAWS)})")
        if sep and not path.strip():
            raise TwsbError(f"--compare: '{item}' names no gain file (LAW=FILE.toml)")
        laws.setdefault(name, Path(path.strip()) if sep else controller)
    if not laws:
        raise TwsbError(f"--compare: unknown law '{text}' (choose from {', '.join(LAWS)})")
    return laws


COMPARISON_HEADER = ["controller", "MSE position", "MSE angle", "RMSE position", "RMSE angle",
                     "MAE position", "MAE angle", "max abs pitch", "verdict", "control effort"]
# Table 2's six error figures, in its column order.
ERROR_FIGURES = [(f, q) for f in ("mse", "rmse", "mae") for q in ("position", "angle")]


def verdict_cell(m):
    """The verdict column: settled (s after the transient), in band, limit cycle, not settled, fell."""
    from ..simulate import verdict_text
    return verdict_text(m, table=True)


def improvement(anpd, other):
    """ANPD's improvement over another law (%), as the paper computes it: (other - anpd) / other."""
    return float("nan") if other == 0 else 100.0 * (other - anpd) / other


def _add_comparison(doc, metrics_by_law, title, gains_by_law=None):
    doc.h(2, title)
    rows = []
    for law, m in metrics_by_law.items():
        rows.append([law_name(law)]
                    + [f"{m[q][f]:.4g}" for f, q in ERROR_FIGURES]
                    + [f"{m['max_abs_pitch']:.4g}", verdict_cell(m), f"{m['control_effort']:.4g}"])
    doc.table(COMPARISON_HEADER, rows)
    if "anpd" in metrics_by_law and len(metrics_by_law) > 1:
        a = metrics_by_law["anpd"]
        rows = [[f"over {law_name(law)}"]
                + [f"{improvement(a[q][f], m[q][f]):.2f}" for f, q in ERROR_FIGURES]
                for law, m in metrics_by_law.items() if law != "anpd"]
        doc.p("ANPD's improvement (%), as the paper computes it: 100 (other - ANPD) / other, per "
              "figure (negative: ANPD is worse).")
        doc.table(["ANPD improvement (%)"] + [f"{f.upper()} {q}" for f, q in ERROR_FIGURES], rows)
    if gains_by_law:
        doc.p("Gains each law ran with:")
        doc.table(["controller", "gain file", "kp1", "kd1", "kp2", "kd2", "c1", "c2", "period (s)"],
                  [[law_name(law), Doc.literal(Path(c.path).name)]
                   + [f"{getattr(c, k):.6g}" for k in ("kp1", "kd1", "kp2", "kd2", "c1", "c2", "period")]
                   for law, c in gains_by_law.items()])


def comparison_table(metrics_by_law: dict, title: str, gains_by_law=None) -> str:
    """A Table-2-style Markdown table: MSE, RMSE, MAE of position (m) and angle (rad) per law,
    max |pitch|, verdict, control effort; ANPD's improvement; the gains each law ran with."""
    doc = Doc()
    _add_comparison(doc, metrics_by_law, title, gains_by_law)
    return doc.markdown()


def comparison_markdown(metrics_by_law: dict, title: str, case, stamp, gains_by_law=None,
                        scenario_text="", unit="N m", bound=None) -> str:
    """comparison.md: the header lines ``stamp``, the comparison table and the overlaid plots;
    ``unit``: the robot's command unit (RobotSpec.command_unit); ``bound``: (Bound, rows,
    controller) from ``--compare ...,optimal``, which adds the bound's section (reports.bound)."""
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
    if bound is not None:
        from .bound import add_bound
        doc.h(2, "Optimal-control bound")
        add_bound(doc, *bound, name=law_name)
    for name in ("position", "angle", "control"):
        doc.img(f"{name}.png", name)
    return doc.markdown()


def _split_optimal(compare):
    """--compare's value without its 'optimal' entry, and whether it had one."""
    from .bound import OPTIMAL
    if not compare:
        return compare, False
    items = [w.strip() for w in compare.split(",")]
    laws = [w for w in items if w.lower() != OPTIMAL]
    if len(laws) == len(items):
        return compare, False
    if not any(laws):
        raise TwsbError("--compare optimal needs at least one law to compare with it "
                        "(e.g. pd,anpd,optimal)")
    return ",".join(laws), True


def _optimal(model, ctrl, controllers, scenario):
    """(Bound, rows, controller) for --compare ...,optimal: the bound under --controller's limits,
    warm started from each compared law's run (on its own gains)."""
    from ..bound import optimal_bound
    from .bound import law_runs
    rows, starts = law_runs(model, controllers, scenario)
    return optimal_bound(model, ctrl, scenario, starts), rows, ctrl


def disturbance_label(loop) -> str:
    """The axis label of the disturbance a ClosedLoop applies: its name, where, and unit."""
    spec = loop.spec
    if not spec.disturbances:
        return "disturbance"
    d = spec.disturbances[loop.disturbance_slot]
    return f"disturbance {d.name} ({d.unit})" if d.unit else f"disturbance {d.name}"


# A law whose RMS excursion (error, for the position) is this many times another's gets
# panels of its own, each law on its own y-scale (else one overlay).
OWN_PANELS_RATIO = 4.0
# A limit or clamp line is drawn when the signal reaches this share of it (else it is named).
SHOW_LIMIT_SHARE = 0.3


def _signals(unit):
    """(file, y label, the signals of a run [(values, style, label)], the limit line)."""
    return [
        ("position.png", "position (m)",
         lambda r: [(r.x, "-", "")], None),
        ("angle.png", "pitch (rad)",
         lambda r: [(r.pitch, "-", ""), (r.pitch_ref, ":", "pitch reference")],
         lambda r: (r.pitch_ref_limit, "pitch-reference clamp", "rad")),
        ("control.png", f"wheel command ({unit})",
         lambda r: [(r.torque_left, "-", "left wheel"), (r.torque_right, "--", "right wheel")],
         lambda r: (r.command_limit, "command limit", unit)),
    ]


def _peak(values):
    return float(np.max(np.abs(values))) if len(values) else 0.0


def _rms(values):
    return float(np.sqrt(np.mean(np.square(values)))) if len(values) else 0.0


def _draw(ax, law, r, lines):
    """One run's signals on ``ax`` in its law's colour."""
    colour = law_colour(law)
    name = law_name(law) + (" (fell)" if r.metrics.get("fallen") else "")
    for values, style, what in lines(r):
        ax.plot(r.t, values, style, color=colour, lw=1.2 if style == "-" else 0.9,
                label=f"{name}, {what}" if what else name)


def _signal_panel(ax, name, reference, runs, lines, limit, ylabel, fontsize):
    """One signal (plot file ``name``'s) of runs {law: Result} on ``ax``: the position
    reference (from the run ``reference``) on the position panel, each run in its law's colour,
    the limit lines, the y label (``fontsize``: None for matplotlib's), grid and legend."""
    if name == "position.png":
        ax.plot(reference.t, reference.x_ref, "k--", lw=1, label="reference")
    for law, r in runs.items():
        _draw(ax, law, r, lines)
    _limit_lines(ax, list(runs.values()), lines, limit)
    ax.set_ylabel(ylabel, fontsize=fontsize)
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=7)


def _limit_lines(ax, runs, lines, limit):
    """The limit (or clamp) of the runs on ``ax`` as two labelled lines when a signal reaches
    SHOW_LIMIT_SHARE of it, else named in a corner (a far line would flatten the curves)."""
    if limit is None:
        return
    value, what, unit = limit(runs[0])
    if not math.isfinite(value):
        return
    reach = max(_peak(v) for r in runs for v, _, _ in lines(r))
    if reach >= SHOW_LIMIT_SHARE * value:
        for sign in (1, -1):
            ax.axhline(sign * value, color="0.35", ls="-.", lw=0.8,
                       label=f"{what} ±{value:g} {unit}" if sign > 0 else None)
    else:
        ax.text(0.99, 0.03, f"{what} ±{value:g} {unit}: not reached", transform=ax.transAxes,
                ha="right", va="bottom", fontsize=7, color="0.35")


def plot_files(results: dict) -> list[str]:
    """The files :func:`plot_runs` writes for runs {law: Result}."""
    first = next(iter(results.values()))
    return ([name for name, *_ in _signals(first.command_unit)]
            + (["disturbance.png"] if first.disturbance.any() else []))


def plot_runs(results: dict, folder, title="", disturbance="disturbance on the pitch (N m)",
              files=None):
    """Plots of runs {law: Result}: position.png, angle.png, control.png (both wheels'
    commands), disturbance.png (when there is one; ``disturbance``: its axis label with the
    robot's name and unit, :func:`disturbance_label`); ``files``: only these of them (default
    all, :func:`plot_files`). Each law has its colour (reports.plotting); when one law's RMS
    excursion is OWN_PANELS_RATIO times another's, each law gets its own panel and y-scale, so
    a large excursion does not flatten the others. Returns the file names."""
    folder = Path(folder)
    files = plot_files(results) if files is None else list(files)
    for name in files:
        save(plot_figure(results, name, title, disturbance), folder / name, dpi=PLOT_DPI,
             tight=True)
    return files


def plot_figure(results: dict, name, title="", disturbance="disturbance on the pitch (N m)"):
    """The Figure of :func:`plot_runs`'s file ``name`` (one of :func:`plot_files`)."""
    first = next(iter(results.values()))
    if name not in plot_files(results):
        raise ValueError(f"no plot {name!r} for these runs (there are {plot_files(results)})")
    if name == "disturbance.png":
        fig = figure(7, 2.6)
        ax = fig.add_subplot()
        ax.plot(first.t, first.disturbance, "C3")
        ax.set_xlabel("time (s)")
        ax.set_ylabel(disturbance)
        ax.set_title("external force (ERRATA 6)")
        ax.grid(alpha=0.3)
        return fig
    ylabel, lines, limit = next(rest for file, *rest in _signals(first.command_unit)
                                if file == name)
    # RMS, not the peak: a clamped command peaks at the limit whatever its law does.
    sizes = [_rms(lines(r)[0][0] - r.x_ref if name == "position.png" else lines(r)[0][0])
             for r in results.values()]
    own = len(results) > 1 and max(sizes) > OWN_PANELS_RATIO * max(min(sizes), 1e-12)
    groups = [[law] for law in results] if own else [list(results)]
    fig = figure(7, 3.4 if not own else 1.2 + 2.0 * len(groups))
    axes = fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
    for ax, laws in zip(axes, groups):
        _signal_panel(ax, name, first, {law: results[law] for law in laws}, lines, limit,
                      ylabel if not own else f"{law_name(laws[0])}\n{ylabel}",
                      8 if own else None)
    axes[-1].set_xlabel("time (s)")
    what = ylabel.split(" (")[0]
    axes[0].set_title((f"{title}: {what}" if title else what)
                      + (" (own panels: excursions differ widely)" if own else ""), fontsize=9)
    return fig


def result_figure(result, title=""):
    """One run as a Figure (twsbgen.result_figure): position, pitch, both wheels' commands with the
    limit and clamp lines, and the disturbance when there is one."""
    signals = _signals(result.command_unit)
    rows = len(signals) + bool(result.disturbance.any())
    fig = figure(7, 1.0 + 1.9 * rows)
    axes = fig.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]
    for ax, (name, ylabel, lines, limit) in zip(axes, signals):
        _signal_panel(ax, name, result, {result.law: result}, lines, limit, ylabel, 8)
    if result.disturbance.any():
        axes[-1].plot(result.t, result.disturbance, "C3")
        axes[-1].set_ylabel("external torque\non pitch (N m)", fontsize=8)
        axes[-1].grid(alpha=0.3)
    axes[-1].set_xlabel("time (s)")
    if title:
        axes[0].set_title(title, fontsize=9)
    fig.tight_layout()
    return fig


ANIMATION_FPS = 10
ANIMATION_FRAMES = 100      # at most: long runs are shown faster than real time


def animate(results: dict, path, wheel_radius, body_length, title=""):
    """animation.gif of runs {law: Result}: one row per law, each robot drawn from its run
    (the wheel at x with a spoke turning through x / R, the body at the pitch angle, an arrow
    on the body while the external torque acts), with matplotlib.animation's PillowWriter on
    an Agg figure (no pyplot). ``body_length`` only sets the drawing's proportions."""
    from matplotlib.animation import FuncAnimation, PillowWriter
    from matplotlib.patches import Circle, FancyArrow

    first = next(iter(results.values()))
    count = len(first.t)
    stride = max(1, int(np.ceil(count / ANIMATION_FRAMES)),
                 int(round(1 / (ANIMATION_FPS * first.period))) if first.period else 1)
    frames = list(range(0, count, stride))
    xs = np.concatenate([r.x for r in results.values()] + [first.x_ref])
    margin = body_length + 2 * wheel_radius
    left, right = float(np.min(xs)) - margin, float(np.max(xs)) + margin
    fig = figure(min(9.0, 3 + 0.9 * (right - left) / max(body_length, 1e-9)),
                 1.0 + 1.6 * len(results), dpi=60)
    axes = fig.subplots(len(results), 1, squeeze=False)[:, 0]
    peak = max(_peak(r.disturbance) for r in results.values())
    artists = []
    for ax, (law, r) in zip(axes, results.items()):
        colour = law_colour(law)
        ax.set_xlim(left, right)
        ax.set_ylim(-0.2 * body_length, wheel_radius + 1.25 * body_length)
        ax.set_aspect("equal")
        ax.axhline(0, color="0.4", lw=1)          # the ground
        ax.set_yticks([])
        ax.set_ylabel(law_name(law), fontsize=8)
        ax.tick_params(labelsize=7)
        wheel = Circle((0, wheel_radius), wheel_radius, fill=False, color=colour, lw=1.5)
        ax.add_patch(wheel)
        spoke, = ax.plot([], [], color=colour, lw=1)
        body, = ax.plot([], [], color=colour, lw=4, solid_capstyle="round")
        target, = ax.plot([], [], "k|", ms=12)
        label = ax.text(0.01, 0.92, "", transform=ax.transAxes, fontsize=7, va="top")
        artists.append((r, wheel, spoke, body, target, label, ax, [None]))
    axes[-1].set_xlabel("position (m)", fontsize=8)
    if title:
        axes[0].set_title(title, fontsize=9)

    def draw(k):
        out = []
        for r, wheel, spoke, body, target, label, ax, arrow in artists:
            x, pitch, turn = r.x[k], r.pitch[k], r.x[k] / wheel_radius
            centre = (x, wheel_radius)
            wheel.center = centre
            spoke.set_data([x, x + wheel_radius * np.sin(turn)],
                           [wheel_radius, wheel_radius + wheel_radius * np.cos(turn)])
            top = (x + body_length * np.sin(pitch), wheel_radius + body_length * np.cos(pitch))
            body.set_data([x, top[0]], [wheel_radius, top[1]])
            target.set_data([r.x_ref[k]], [0])
            if arrow[0] is not None:
                arrow[0].remove()
                arrow[0] = None
            torque = r.disturbance[k]
            if peak > 0 and abs(torque) > 0.02 * peak:
                # Pushes the body the way the torque turns it (positive: pitch forward).
                length = 0.6 * body_length * abs(torque) / peak * np.sign(torque)
                arrow[0] = FancyArrow(top[0] - length, top[1], length, 0, width=0.012 * body_length,
                                      head_width=0.08 * body_length,
                                      head_length=0.08 * body_length, color="C3",
                                      length_includes_head=True)
                ax.add_patch(arrow[0])
                out.append(arrow[0])
            state = " fell" if r.fallen[k] else ""
            push = f", external torque {torque:.3g} N m" if arrow[0] is not None else ""
            label.set_text(f"t = {r.t[k]:.2f} s{state}{push}")
            out += [wheel, spoke, body, target, label]
        return out

    animation = FuncAnimation(fig, draw, frames=frames, blit=False)
    fps = max(1, round(1 / (stride * first.period))) if first.period else ANIMATION_FPS
    animation.save(str(path), writer=PillowWriter(fps=min(fps, 50)))


def _drawing_lengths(spec):
    """Wheel radius (m) and a body length for the drawing: 2 h when the robot has a parameter
    h (the paper's centre-of-mass height), else 4 R."""
    R = spec.wheel_radius
    h = next((p.value for p in spec.parameters if p.name == "h"), None)
    return R, 2 * h if h else 4 * R


def simulate_to_folder(robot: Path, controller: Path, law=None, case="1", compare=None,
                       duration=10.0, initial_tilt=0.0, reference="profile", distance=0.5,
                       pulse="printed", pulse_amplitude=None, noise_pitch=0.002, noise_wheel=0.002,
                       seed=0, integration_step=None, out=None, echo=print, animation=False,
                       scenario_file=None, *, painter):
    """Run one law (or several, with ``compare``: 'pd,npd,anpd' on ``controller``'s gains, or
    'pd=FILE,anpd=FILE' each on its own) on one scenario and write the results.

    With ``scenario_file`` (a scenario TOML, twsbgen.scenarios) the scenario comes from it and
    the case and scenario arguments are not used. Everything is validated and simulated before
    anything is written. With ``animation``, also animation.gif (:func:`animate`). Returns the
    Results; ``echo`` gets the summary and every file written. The plots are drawn by
    ``painter`` (a reports.painter.Painter, closed here), which the caller starts first, so that
    matplotlib loads in its process while this one works (the painter imports this module).
    """
    with painter:
        from ..simulate import ClosedLoop, Scenario, verdict_text
        from ..spec import load_controller, robot_summary

        # A robot and laws run before load without SymPy (robot_summary, ClosedLoop.load)
        spec = robot_summary(robot)
        ctrl = load_controller(controller, law=law, integration_step=integration_step)
        compare, optimal = _split_optimal(compare)
        files = parse_laws(compare, None) if compare else {ctrl.law: None}
        controllers = {
            name: (ctrl if path is None else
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
        if optimal and scenario.has_noise:
            raise TwsbError("--compare optimal: the bound is computed for noise-free scenarios "
                            "(cases 1 and 2, or a scenario file without [noise])")
        loops = {name: ClosedLoop.load(spec, c) for name, c in controllers.items()}
        results = {name: loop.simulate(scenario) for name, loop in loops.items()}
        bound = _optimal(loops[laws[0]].model, ctrl, controllers, scenario) if optimal else None
        scenario_text = loops[laws[0]].pulse_label(scenario) if case == "2" else ""
        noise = ({"pitch_sigma_rad": scenario.noise_pitch, "wheel_sigma_rad": scenario.noise_wheel,
                  "seed": scenario.seed} if scenario.has_noise else None)
        if scenario_text and scenario.with_noise:
            scenario_text += (f", with measurement noise (sigma {scenario.noise_pitch:g} rad on "
                              f"the pitch, {scenario.noise_wheel:g} rad on each wheel, seed "
                              f"{scenario.seed})")
        out = Path(out) if out is not None else Path("out") / spec.name / "simulate"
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

        def plots(folder, runs, title):
            for file in plot_files(runs):   # a call each: the painter draws them side by side
                painter.draw_files(plot_runs, folder, runs, title=title,
                                   disturbance=labels["disturbance"], files=(file,))

        with output_dir(out) as tmp:
            for name, result in results.items():
                folder = tmp if len(laws) == 1 else tmp / name
                folder.mkdir(exist_ok=True)
                data = {"law": name, "case": case, "gains": Path(controllers[name].path).name,
                        **({"scenario": Path(scenario_file).name} if scenario_file is not None else {}),
                        **({"pulse": scenario_text} if scenario_text else {}),
                        **({"noise": noise} if noise else {}),
                        **result.metrics, "generator": stamp}
                (folder / "metrics.json").write_text(json.dumps(data, indent=2) + "\n")
                (folder / "trajectory.csv").write_text(result.csv())
                if len(laws) > 1:
                    plots(folder, {name: result}, f"{title}, {law_name(name)}")
            plots(tmp, results, title)
            if animation:
                painter.draw(animate, results, tmp / "animation.gif", *_drawing_lengths(spec), title)
            if len(laws) > 1 or bound is not None:
                (tmp / "comparison.md").write_text(comparison_markdown(
                    {n: r.metrics for n, r in results.items()},
                    f"{spec.name}, {Doc.literal(where)}, {Doc.literal(names)}", case, stamp, controllers,
                    scenario_text, spec.command_unit, bound))
            if bound is not None:
                from ..jsonable import to_json
                from .bound import bound_data
                (tmp / "bound.json").write_text(to_json({"case": case, **bound_data(*bound[:2])}))
            painter.wait()      # the plots are in tmp before it becomes the output folder
        if scenario_text:
            echo(f"  {where if scenario_file is not None else 'case 2'}: {scenario_text}")
        for name, result in results.items():
            m = result.metrics
            echo(f"  {law_name(name):9s} {where}: {verdict_text(m)}; position RMSE "
                 f"{m['position']['rmse']:.4g} m, angle RMSE {m['angle']['rmse']:.4g} rad")
        if bound is not None:
            from .bound import bound_lines
            for line in bound_lines(bound[0], bound[1], "optimal (bound)"):
                echo(line)
        echo(written_line(out))
        return results
