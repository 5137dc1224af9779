"""The outputs of `twsbgen simulate`: metrics.json, trajectory.csv, comparison.md and the plots.

This module owns what simulate writes for one law or several (``--compare``) on one scenario:
the per-law metrics.json and trajectory.csv, the Table-2-style comparison.md (built with
:class:`~twsbgen.reports.document.Doc`), and the plots like the paper's Figs. 3-6
(position.png, angle.png, control.png, disturbance.png), and with ``--sweep-pulse`` the
sweep's pulse_sweep.md and pulse_sweep.png (:func:`sweep_markdown`, :func:`plot_sweep`), drawn
with :mod:`twsbgen.reports.plotting` on an Agg canvas, so importing or calling it never changes the
user's matplotlib backend. :func:`write_simulation` writes the folder of a
:class:`~twsbgen.app.simulate.SimulateResult` and :func:`summary_lines` are the lines the command
prints. The closed loops and their metrics are :mod:`twsbgen.simulate`'s, the use case (run the
laws, write) :mod:`twsbgen.app.simulate`, the click shell :mod:`twsbgen.commands.simulate`.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from ..laws import run_label
from ..simulate.metrics import CYCLE_KEYS
from ..units import effort_unit
from .document import Doc
from .folders import header_lines, output_dir
from .plotting import figure, law_colour, own_panels, rms, save

__all__ = ["law_name", "verdict_cell", "improvement", "improvement_cell", "comparison_table", "comparison_markdown",
           "disturbance_label", "plot_files", "plot_runs", "plot_figure", "result_figure",
           "animate", "scenario_text", "sweep_markdown", "plot_sweep", "sweep_lines",
           "write_simulation", "summary_lines"]

PLOT_DPI = 110


def law_name(law, gains=None):
    """A law's name in simulate's tables and lines: its registry label and reference, and
    "on ANPD's gains" when ``gains``, the law of its gain file, is another (laws.run_label)."""
    return run_label(law, gains or None, table=True)


COMPARISON_HEADER = ["controller", "MSE position", "MSE angle", "RMSE position", "RMSE angle",
                     "MAE position", "MAE angle", "max abs pitch", "verdict", "control effort",
                     "reproducible digits"]
# Table 2's six error figures, in its column order.
ERROR_FIGURES = [(f, q) for f in ("mse", "rmse", "mae") for q in ("position", "angle")]


def improvement_cell(anpd, other, digits) -> str:
    """An improvement (%) as printed: two decimals, or ``digits`` significant digits (the
    fewer of the two figures' reproducible digits) when that is less than 4."""
    from ..simulate.metrics import NOT_REPRODUCED
    value = improvement(anpd, other)
    return (f"{value:.2f}" if digits >= 4 else f"{value:.{digits}g}" if digits
            else NOT_REPRODUCED)


def verdict_cell(m):
    """The verdict column: settled (s after the transient), in band, limit cycle, not settled,
    fell; its figures to 2 significant digits, or fewer as the run's figures reproduce
    (simulate.metrics.figure_digits; none: the words alone)."""
    from ..simulate import verdict_text
    from ..simulate.metrics import figure_digits
    digits = min(figure_digits(m).values())
    return verdict_text(m, table=True, digits=min(2, digits))


def improvement(anpd, other):
    """ANPD's improvement over another law (%), as the paper computes it: (other - anpd) / other."""
    return float("nan") if other == 0 else 100.0 * (other - anpd) / other


def _add_comparison(doc, metrics_by_law, title, gains_by_law=None, gains_laws=None):
    from ..simulate.metrics import figure_digits, printed_figures
    gains_laws = gains_laws or {}
    doc.h(2, title)
    rows = []
    for law, m in metrics_by_law.items():
        cells = printed_figures(m)
        rows.append([law_name(law, gains_laws.get(law))] + [cells[f"{q}.{f}"] for f, q in ERROR_FIGURES]
                    + [cells["max_abs_pitch"], verdict_cell(m), cells["control_effort"],
                       cells["digits"]])
    doc.table(COMPARISON_HEADER, rows)
    if "anpd" in metrics_by_law and len(metrics_by_law) > 1:
        a = metrics_by_law["anpd"]
        rows = [[f"over {law_name(law, gains_laws.get(law))}"]
                + [improvement_cell(a[q][f], m[q][f], min(figure_digits(a)[f"{q}.{f}"],
                                                          figure_digits(m)[f"{q}.{f}"]))
                   for f, q in ERROR_FIGURES]
                for law, m in metrics_by_law.items() if law != "anpd"]
        doc.p("ANPD's improvement (%), as the paper computes it: 100 (other - ANPD) / other, per "
              "figure (negative: ANPD is worse).")
        doc.table(["ANPD improvement (%)"] + [f"{f.upper()} {q}" for f, q in ERROR_FIGURES], rows)
    if gains_by_law:
        doc.p("Gains each law ran with:")
        doc.table(["controller", "gain file", "kp1", "kd1", "kp2", "kd2", "c1", "c2", "period (s)"],
                  [[law_name(law, gains_laws.get(law)), Doc.literal(Path(c.path).name)]
                   + [f"{getattr(c, k):.6g}" for k in ("kp1", "kd1", "kp2", "kd2", "c1", "c2", "period")]
                   for law, c in gains_by_law.items()])


def comparison_table(metrics_by_law: dict, title: str, gains_by_law=None, gains_laws=None) -> str:
    """A Table-2-style Markdown table: MSE, RMSE, MAE of position (m) and angle (rad) per law,
    max |pitch|, verdict, control effort, each law's figures to its reproducible digits (the
    last column, simulate.metrics.printed_figures); ANPD's improvement; the gains each law ran
    with (``gains_laws``: {law: the law of its gain file}, named where it is another's)."""
    doc = Doc()
    _add_comparison(doc, metrics_by_law, title, gains_by_law, gains_laws)
    return doc.markdown()


def comparison_markdown(metrics_by_law: dict, title: str, case, stamp, gains_by_law=None,
                        scenario_text="", unit="N m", bound=None, pulse_bound=None,
                        gains_laws=None) -> str:
    """comparison.md: the header lines ``stamp``, the comparison table and the overlaid plots;
    ``unit``: the robot's command unit (RobotSpec.command_unit); ``bound``: (Bound, rows,
    controller) from ``--compare ...,optimal``, which adds the bound's section (reports.bound);
    ``pulse_bound``: the causal bound of the scenario's pulse (a twsbgen.simulate.PulseBound),
    which adds its section beside the laws."""
    doc = Doc()
    for line in stamp:
        doc.comment(line)
    doc.h(1, f"Comparison: {title}")
    doc.p("Errors in SI: position in m, angle (pitch from upright) in rad; control effort "
          f"sum of (torque_left^2 + torque_right^2) T in {Doc.literal(effort_unit(unit))}, "
          "torque_left and torque_right being the law's wheel commands in the robot's input unit "
          f"({Doc.literal(unit)}). The paper's Table 2 does not "
          "state its units. Verdicts (docs/controller.md): settled (errors inside 0.02 m and "
          "0.02 rad to the end, timed from the end of the reference's motion and the "
          "disturbance), never left the bands, limit cycle (a sustained oscillation of the "
          "position error or the pitch after the transient), up but not settled, fell. Each "
          "figure is printed to the significant digits that survive a 1e-9 rad change of the "
          "run's initial pitch, at most 4 (n.r.: none does); reproducible digits: the run's "
          "fewest (a chaotic run keeps few)."
          + (f" Scenario: {scenario_text}." if scenario_text else ""))
    _add_comparison(doc, metrics_by_law, f"Case {case}", gains_by_law, gains_laws)
    from .bound import OPTIMAL_TITLE, PULSE_TITLE, add_bound, add_pulse_bound
    if pulse_bound is not None:
        doc.h(2, PULSE_TITLE)
        add_pulse_bound(doc, pulse_bound)
    if bound is not None:
        doc.h(2, OPTIMAL_TITLE)
        add_bound(doc, *bound, name=lambda law: law_name(law, (gains_laws or {}).get(law)))
    for name in ("position", "angle", "control"):
        doc.img(f"{name}.png", name)
    return doc.markdown()


def disturbance_label(loop) -> str:
    """The axis label of the disturbance a ClosedLoop applies: its name, where, and unit."""
    spec = loop.spec
    if not spec.disturbances:
        return "disturbance"
    d = spec.disturbances[loop.disturbance_slot]
    return f"disturbance {d.name} ({d.unit})" if d.unit else f"disturbance {d.name}"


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


def _draw(ax, law, r, lines):
    """One run's signals on ``ax`` in its law's colour."""
    colour = law_colour(law)
    name = law_name(law, r.gains_law) + (" (fell)" if r.metrics.get("fallen") else "")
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
    excursion is reports.plotting.OWN_PANELS_RATIO times another's, each law gets its own panel and y-scale, so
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
    own = own_panels([rms(lines(r)[0][0] - r.x_ref if name == "position.png" else lines(r)[0][0])
                      for r in results.values()])
    groups = [[law] for law in results] if own else [list(results)]
    fig = figure(7, 3.4 if not own else 1.2 + 2.0 * len(groups))
    axes = fig.subplots(len(groups), 1, sharex=True, squeeze=False)[:, 0]
    for ax, laws in zip(axes, groups):
        _signal_panel(ax, name, first, {law: results[law] for law in laws}, lines, limit,
                      ylabel if not own else
                      f"{law_name(laws[0], results[laws[0]].gains_law)}\n{ylabel}",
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
ANIMATION_WIDTH_PX, ANIMATION_DPI = 840, 80
# The view spans this many (body + wheel radius) lengths; a run that moves further is followed
ANIMATION_VIEW = 12.0


def animate(results: dict, path, wheel_radius, body_length, title=""):
    """animation.gif of runs {law: Result}: one row per law, each robot drawn from its run
    (the wheel at x with a spoke turning through x / R, the body at the pitch angle, an arrow
    on the body while the external torque acts) over the ground (a line with a mark every
    body length, so a followed robot is seen to move), ANIMATION_WIDTH_PX wide, with
    matplotlib.animation's PillowWriter on an Agg figure (no pyplot). A run that goes further
    than ANIMATION_VIEW body lengths is followed: its row's view keeps the robot in the middle.
    ``body_length`` only sets the drawing's proportions (a fallen body lies on the ground:
    twsbgen.simulate.ground)."""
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
    view = ANIMATION_VIEW * (body_length + wheel_radius)
    follow = right - left > view
    fig = figure(ANIMATION_WIDTH_PX / ANIMATION_DPI, 0.9 + 1.3 * len(results), dpi=ANIMATION_DPI)
    axes = fig.subplots(len(results), 1, squeeze=False)[:, 0]
    peak = max(_peak(r.disturbance) for r in results.values())
    marks = np.arange(np.floor(left / body_length), np.ceil(right / body_length) + 1) * body_length
    artists = []
    for ax, (law, r) in zip(axes, results.items()):
        colour = law_colour(law)
        ax.set_xlim(*((r.x[0] - view / 2, r.x[0] + view / 2) if follow else (left, right)))
        ax.set_ylim(-0.2 * body_length, wheel_radius + 1.25 * body_length)
        ax.set_aspect("equal")
        ax.axhline(0, color="0.4", lw=1.5)        # the ground, marked every body length
        ax.plot(np.repeat(marks, 3), np.tile([0, -0.08 * body_length, np.nan], len(marks)),
                color="0.4", lw=1)
        ax.set_yticks([])
        ax.set_ylabel(law_name(law, r.gains_law), fontsize=8)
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
            if follow:
                ax.set_xlim(x - view / 2, x + view / 2)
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
    """Wheel radius (m) and a body length for the drawing: the robot's body_length role when
    it gives one (RobotSpec.body_length), else 2 h when it has a parameter h (the paper's
    centre-of-mass height), else 4 R."""
    R = spec.wheel_radius
    if spec.body_length is not None:
        return R, spec.body_length
    h = next((p.value for p in spec.parameters if p.name == "h"), None)
    return R, 2 * h if h else 4 * R


def scenario_text(result) -> str:
    """The scenario's words in the comparison and the lines (case 2 and scenario files with a
    push: the pulse, and the noise when it is added): "" when there is nothing to say."""
    scenario = result.scenario
    if scenario.case != "2":
        return ""
    text = next(iter(result.loops.values())).pulse_label(scenario)
    if text and scenario.with_noise:
        text += (f", with measurement noise (sigma {scenario.noise_pitch:g} rad on the pitch, "
                 f"{scenario.noise_wheel:g} rad on each wheel, seed {scenario.seed})")
    return text


def _where(result) -> str:
    """"case 1", or "scenario FILE.toml" for a scenario file."""
    if result.scenario_file is None:
        return f"case {result.scenario.case}"
    return f"scenario {Path(result.scenario_file).name}"


# -- --sweep-pulse: settling time and verdict against the pulse's amplitude ------------------

def _sweep_verdicts(runs: dict) -> list:
    """The metrics dicts verdict_text reads, one per amplitude, from a law's sweep arrays."""
    return [{"verdict": str(runs["verdict"][i]), "fall_time": runs["fall_time"][i],
             "settling_time": runs["settling_time"][i], "transient_end": runs["transient_end"][i],
             "limit_cycle": {"channel": str(runs["limit_cycle.channel"][i]),
                             **{k: _number_or_none(runs[f"limit_cycle.{k}"][i]) for k in CYCLE_KEYS}}}
            for i in range(len(runs["verdict"]))]


def _number_or_none(v):
    v = float(v)
    return None if math.isnan(v) else v


def _amplitude(value, unit):
    return f"{value:.4g} {unit}".strip()


def sweep_markdown(sweep, title: str, stamp, names=None) -> str:
    """pulse_sweep.md of a twsbgen.simulate.PulseSweep: per amplitude, the causal bound (impulse,
    forced speed change, shortest stop, the soonest time back where it was) and each law's
    verdict (settling time counted from the end of the transient, as in comparison.md);
    ``names``: {law: its name in the reports}, default :func:`law_name`."""
    from ..simulate import verdict_text
    doc = Doc()
    for line in stamp:
        doc.comment(line)
    doc.h(1, f"Pulse sweep: {title}")
    unit, of = sweep.unit, f" of {sweep.name}" if sweep.name else ""
    doc.p(f"Each law run on {len(sweep.amplitudes)} amplitudes of the scenario's pulse (one "
          "batch of runs per law), beside the causal pulse bound of each (no preview; "
          "comparison.md and docs/analysis.md explain it): the speed change the pulse forces "
          "with the pitch held upright, the shortest stop from it under the pitch-reference "
          "clamp and the torque limit, and the soonest time the base is back at rest where "
          "it was. Verdicts as in comparison.md; a settling time counts from the end of the "
          "transient. The plot: pulse_sweep.png.")
    header = [f"amplitude{of} ({unit})", f"impulse{of} ({unit} s)", "forced Δv (m/s)",
              "shortest stop (s)", "back at (s)"] + [(names or {}).get(law, law_name(law))
                                                     for law in sweep.runs]
    verdicts = {law: _sweep_verdicts(runs) for law, runs in sweep.runs.items()}
    rows = []
    for i, (a, b) in enumerate(zip(sweep.amplitudes, sweep.bounds)):
        bound = (["-"] * 4 if b is None else
                 [f"{b.impulse:.4g}", f"{b.speed_change:.4g}", f"{b.stop_time:.3g}",
                  f"{b.back_at:.3g}"])
        rows.append([f"{a:.4g}"] + bound + [verdict_text(verdicts[law][i], table=True)
                                           for law in sweep.runs])
    doc.table(header, rows)
    doc.img("pulse_sweep.png", "settling time against pulse amplitude")
    return doc.markdown()


def sweep_lines(sweep, names=None):
    """What simulate prints of a sweep: one line per amplitude, the bound then each law
    (``names`` as in :func:`sweep_markdown`)."""
    from ..simulate import verdict_text
    verdicts = {law: _sweep_verdicts(runs) for law, runs in sweep.runs.items()}
    for i, (a, b) in enumerate(zip(sweep.amplitudes, sweep.bounds)):
        bound = ("" if b is None else
                 f"bound: stop {b.stop_time:.3g} s, back from t = {b.back_at:.3g} s; ")
        laws = "; ".join(f"{(names or {}).get(law, law_name(law))} "
                         f"{verdict_text(verdicts[law][i], table=True)}"
                         for law in sweep.runs)
        yield f"  pulse {_amplitude(a, sweep.unit)}: {bound}{laws}"


def _sweep_plot_data(sweep, title, duration, names=None):
    """What :func:`plot_sweep` draws, as plain data (the painter pickles it, the plot cache
    keys on it): amplitudes, unit, title, the run's horizon (s), each law's verdicts and
    settling times, the bound's soonest return less each amplitude's transient end (s)."""
    first = next(iter(sweep.runs.values()))
    bound = [np.nan if b is None else max(0.0, b.back_at - end)
             for b, end in zip(sweep.bounds, first["transient_end"])]
    return {"amplitudes": np.asarray(sweep.amplitudes, float), "unit": sweep.unit,
            "name": sweep.name,
            "title": title, "ceiling": float(duration - np.min(first["transient_end"])),
            "bound": np.asarray(bound, float),
            "laws": {law: {"name": (names or {}).get(law, law_name(law)),
                           "verdict": [str(v) for v in runs["verdict"]],
                           "settling_time": np.asarray(runs["settling_time"], float)}
                     for law, runs in sweep.runs.items()}}


#: how a verdict other than settled is marked on pulse_sweep.png (at the run's horizon)
SWEEP_MARKERS = {"fell": ("x", "fell"), "limit_cycle": ("s", "limit cycle"),
                 "not_settled": ("^", "up, not settled"), "in_band": ("o", "never left the bands")}


def plot_sweep(data, folder):
    """pulse_sweep.png in ``folder``: each law's settling time against the pulse amplitude
    (filled where settled), the other verdicts marked at the run's horizon (in band at 0), and
    the causal bound's soonest return as a dashed line. Returns the file names."""
    fig = figure(8.5, 3.8)
    ax = fig.add_subplot()
    a, ceiling = data["amplitudes"], data["ceiling"]
    if np.isfinite(data["bound"]).any():
        ax.plot(a, data["bound"], "k--", lw=1, label="causal bound: soonest back at rest")
    ax.axhline(ceiling, color="0.5", ls=":", lw=0.8, label="end of the run")
    for k, (law, runs) in enumerate(data["laws"].items()):
        colour = law_colour(law)
        settled = np.array([v == "settled" for v in runs["verdict"]])
        ax.plot(a[settled], runs["settling_time"][settled], "o-", color=colour, ms=4,
                label=f"{runs['name']} settled" if settled.any() else None)
        for verdict, (marker, words) in SWEEP_MARKERS.items():
            where = np.array([v == verdict for v in runs["verdict"]])
            if where.any():
                height = 0.0 if verdict == "in_band" else ceiling * (1 + 0.025 * k)
                ax.plot(a[where], np.full(where.sum(), height), marker, color=colour,
                        mfc="none", ms=6, label=f"{runs['name']} {words}")
    of = f" of {data['name']}" if data["name"] else ""
    ax.set_xlabel(f"pulse amplitude{of} ({data['unit']})" if data["unit"] else
                  f"pulse amplitude{of}")
    ax.set_ylabel("settling time after the transient (s)")
    ax.set_title(f"{data['title']}:\nsettling time against pulse amplitude", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize=7)
    save(fig, Path(folder) / "pulse_sweep.png", dpi=PLOT_DPI, tight=True)
    return ["pulse_sweep.png"]


def write_simulation(result, out, painter, animation=False):
    """simulate's folder for a :class:`~twsbgen.app.simulate.SimulateResult`, all or nothing:
    one law's metrics.json, trajectory.csv and plots in ``out``, or with several laws each in
    ``out``/LAW/ and their plots together in ``out`` with comparison.md; bound.json with the
    bound; animation.gif with ``animation``. The plots are drawn by ``painter`` (a
    reports.painter.Painter; waited for before the folder is made ``out``)."""
    from ..spec import read_toml

    spec, scenario, controllers = result.spec, result.scenario, result.controllers
    results = result.runs
    laws, case, bound = list(results), scenario.case, result.bound
    first = result.loops[laws[0]]
    text = scenario_text(result)
    noise = ({"pitch_sigma_rad": scenario.noise_pitch, "wheel_sigma_rad": scenario.noise_wheel,
              "seed": scenario.seed} if scenario.has_noise else None)
    inputs = [(spec.path.name, spec.digest)] + list(dict.fromkeys(
        (Path(c.path).name, c.digest) for c in controllers.values()))
    if result.scenario_file is not None:
        inputs.append((Path(result.scenario_file).name, read_toml(result.scenario_file)[1]))
    stamp = header_lines("simulation", inputs)
    names = ", ".join(dict.fromkeys(Path(c.path).name for c in controllers.values()))
    where = _where(result)
    title = f"{spec.name}, {where}, {names}"
    disturbance = disturbance_label(first)

    def plots(folder, runs, title):
        for file in plot_files(runs):   # a call each: the painter draws them side by side
            painter.draw_files(plot_runs, folder, runs, title=title, disturbance=disturbance,
                               files=(file,))

    with output_dir(out) as tmp:
        for name, run in results.items():
            folder = tmp if len(laws) == 1 else tmp / name
            folder.mkdir(exist_ok=True)
            data = {"law": name, "case": case, "gains": Path(controllers[name].path).name,
                    **({"scenario": Path(result.scenario_file).name}
                       if result.scenario_file is not None else {}),
                    **({"pulse": text} if text else {}),
                    **({"noise": noise} if noise else {}),
                    **run.metrics, "generator": stamp}
            (folder / "metrics.json").write_text(json.dumps(data, indent=2) + "\n")
            (folder / "trajectory.csv").write_text(run.csv())
            if len(laws) > 1:
                plots(folder, {name: run}, f"{title}, {law_name(name, run.gains_law)}")
        plots(tmp, results, title)
        if animation:
            painter.draw(animate, results, tmp / "animation.gif", *_drawing_lengths(spec), title)
        if len(laws) > 1 or bound is not None:
            (tmp / "comparison.md").write_text(comparison_markdown(
                {n: r.metrics for n, r in results.items()},
                f"{spec.name}, {Doc.literal(where)}, {Doc.literal(names)}", case, stamp,
                controllers, text, spec.command_unit, bound, result.pulse_bound,
                {n: r.gains_law for n, r in results.items()}))
        if result.sweep is not None:
            names = {n: law_name(n, r.gains_law) for n, r in results.items()}
            (tmp / "pulse_sweep.md").write_text(sweep_markdown(result.sweep, title, stamp, names))
            painter.draw_files(plot_sweep, tmp, _sweep_plot_data(result.sweep, title,
                                                                 scenario.duration, names))
        if bound is not None:
            from ..jsonable import to_json
            from .bound import bound_data
            (tmp / "bound.json").write_text(to_json({"case": case, **bound_data(*bound[:2])}))
        painter.wait()      # the plots are in tmp before it becomes the output folder


def summary_lines(result):
    """What `twsbgen simulate` prints: the scenario's pulse (when there is one) and its causal
    bound, each law's verdict and RMSEs (m, rad; to its reproducible digits, which are named
    when fewer than 4), the optimal bound's lines and the sweep's."""
    from ..simulate import verdict_text
    from ..simulate.metrics import SHOWN_DIGITS, figure_digits, printed_figures
    text, where = scenario_text(result), _where(result)
    if text:
        yield f"  {where if result.scenario_file is not None else 'case 2'}: {text}"
    if result.pulse_bound is not None:
        from .bound import pulse_bound_line
        yield pulse_bound_line(result.pulse_bound)
    names = {name: law_name(name, run.gains_law) for name, run in result.runs.items()}
    width = max(9, *map(len, names.values()))
    for name, run in result.runs.items():
        m = run.metrics
        cells, fewest = printed_figures(m), min(figure_digits(m).values())
        yield (f"  {names[name]:{width}s} {where}: {verdict_text(m, digits=min(2, fewest))}; "
               f"position RMSE {cells['position.rmse']} m, angle RMSE {cells['angle.rmse']} rad"
               + ("" if fewest == SHOWN_DIGITS else f" (reproducible digits: {fewest})"))
    if result.bound is not None:
        from .bound import bound_lines
        yield from bound_lines(result.bound[0], result.bound[1], "optimal (bound)")
    if result.sweep is not None:
        yield from sweep_lines(result.sweep, names)
