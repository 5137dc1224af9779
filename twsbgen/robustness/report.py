"""The campaign's results: samples.csv, summary.md and the fall-rate plots.

This module owns the report of a finished campaign: samples.csv (:func:`samples_csv_lines`,
written with exact floats, and :func:`read_samples_csv`), the statistics it shows
(:func:`wilson_interval`, the 95% Wilson score interval of a fall rate, and
:func:`sensitivity`, Spearman rank correlations and quarter fall rates of a drawn value),
summary.md built with :class:`twsbgen.reports.document.Doc` (:func:`summary_markdown`), the
fall-rate plots drawn with :mod:`twsbgen.reports.plotting` (:func:`plot_fall_rate`) and
:func:`write_report`, which writes them all or nothing. The campaign's use case (run or resume
it) is :mod:`twsbgen.app.robustness`; what the command prints, :mod:`twsbgen.reports.robustness`.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from ..reports.document import Doc
from .campaign import NOISE_UNITS

__all__ = ["wilson_interval", "samples_csv_lines", "read_samples_csv", "sensitivity",
           "plot_fall_rate", "summary_markdown", "write_report", "INT_COLUMNS"]


def wilson_interval(falls, n, confidence=0.95):
    """Wilson score interval of a proportion falls/n: (low, high); (nan, nan) when n is 0.

    scipy.stats.binomtest(falls, n).proportion_ci(method="wilson"): exact enough at 0 falls and
    at small counts, where the normal approximation fails.
    """
    if n == 0:
        return (float("nan"), float("nan"))
    from scipy.stats import binomtest
    ci = binomtest(int(falls), int(n)).proportion_ci(confidence_level=confidence, method="wilson")
    return (float(ci.low), float(ci.high))


def _cell(value):
    if isinstance(value, (str, np.str_)):
        return str(value)
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    value = float(value)
    if math.isnan(value):
        return ""
    return repr(value)


INT_COLUMNS = {"chunk", "sample", "measurement_delay", "actuation_delay", "fallen"}


def samples_csv_lines(table, block=4096):
    """samples.csv as text blocks: one row per closed loop; floats written with repr (exact round
    trip), NaN (no fall time, never settled) as an empty cell."""
    keys = list(table)
    yield ",".join(keys) + "\n"
    count = len(table[keys[0]])
    for start in range(0, count, block):
        columns = []
        for k in keys:
            col = table[k][start:start + block]
            columns.append([str(int(v)) for v in col] if k in INT_COLUMNS else [_cell(v) for v in col])
        yield "".join(",".join(row) + "\n" for row in zip(*columns))


def read_samples_csv(path) -> dict:
    """samples.csv back into columns (strings for case and controller, floats otherwise)."""
    import csv
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    keys, body = rows[0], rows[1:]
    out = {}
    for i, k in enumerate(keys):
        values = [r[i] for r in body]
        out[k] = np.array(values) if k in ("case", "controller") else \
            np.array([float(v) if v != "" else np.nan for v in values])
    return out


def _fmt(x, digits=4):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "n/a"
    return f"{x:.{digits}g}"


def _pct(x):
    return "n/a" if math.isnan(x) else f"{100 * x:.2f}%"


def sensitivity(values, fallen, objective):
    """Spearman rank correlations of one drawn value with falling (all loops) and with the
    objective (loops that did not fall), and the fall rate in its lowest and highest quarter."""
    from scipy.stats import spearmanr
    values, fallen = np.asarray(values, float), np.asarray(fallen, float)
    rho_fall = rho_obj = float("nan")
    if np.ptp(values) > 0 and np.ptp(fallen) > 0:
        rho_fall = float(spearmanr(values, fallen).statistic)
    ok = fallen == 0
    if ok.sum() > 2 and np.ptp(values[ok]) > 0 and np.ptp(objective[ok]) > 0:
        rho_obj = float(spearmanr(values[ok], objective[ok]).statistic)
    low_q, high_q = np.quantile(values, [0.25, 0.75])
    low, high = fallen[values <= low_q], fallen[values >= high_q]
    return {"rho_fall": rho_fall, "rho_objective": rho_obj,
            "fall_low": float(low.mean()) if low.size else float("nan"),
            "fall_high": float(high.mean()) if high.size else float("nan")}


def _ranking_key(row):
    a, b = row["rho_fall"], row["rho_objective"]
    return (-(abs(a) if not math.isnan(a) else -1), -(abs(b) if not math.isnan(b) else -1))


def _bins(var, values):
    """Bin edges for the fall-rate plot of ``var``: whole numbers for delays, else 10 bins."""
    if var.distribution == "integer":
        levels = np.arange(int(var.low), int(var.high) + 1)
        return levels, [values == k for k in levels]
    edges = np.linspace(var.low, var.high, 11)
    centres = (edges[:-1] + edges[1:]) / 2
    idx = np.clip(np.searchsorted(edges, values, side="right") - 1, 0, 9)
    return centres, [idx == k for k in range(10)]


def plot_fall_rate(path, var, table, controllers):
    """PNG: fall rate (with 95% Wilson intervals) against drawn value ``var``, per controller."""
    from ..reports.plotting import figure, save
    fig = figure(6, 3.6)
    ax = fig.add_subplot()
    for k, name in enumerate(controllers):
        rows = table["controller"] == name
        x, masks = _bins(var, table[var.name][rows])
        fallen = table["fallen"][rows]
        rate, lo, hi, xs = [], [], [], []
        for xc, m in zip(x, masks):
            n = int(m.sum())
            if n == 0:
                continue
            f = int(fallen[m].sum())
            a, b = wilson_interval(f, n)
            xs.append(xc)
            rate.append(f / n)
            lo.append(max(0.0, f / n - a))
            hi.append(max(0.0, b - f / n))
        shift = 0.08 * (k - (len(controllers) - 1) / 2) if var.distribution == "integer" else 0
        ax.errorbar(np.array(xs) + shift, np.array(rate) * 100, yerr=np.array([lo, hi]) * 100,
                    marker="o", capsize=3, label=name)
    unit = f" ({var.unit})" if var.unit else ""
    ax.set_xlabel(var.name.replace("_", " ") + unit)
    ax.set_ylabel("fall rate (%)")
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    if var.distribution == "integer":
        ax.set_xticks(x)
    ax.legend(fontsize=8)
    ax.set_title(f"Fall rate against {var.name} (95% Wilson intervals)", fontsize=9)
    save(fig, path, tight=True)


def summary_markdown(plan, campaign, table) -> str:
    """The campaign report (a :class:`Doc`): fall rates with Wilson intervals, quantiles,
    sensitivity, comparison. ``plan``: the runner's Plan; ``campaign``: its Campaign."""
    from ..reports.folders import header_lines
    controllers = [c[0] for c in plan.controllers]
    inputs = [(Path(plan.robot).name, plan.robot_digest), (Path(plan.campaign).name, plan.campaign_digest)]
    inputs += [(Path(p).name, d) for _, p, d in plan.controllers]
    inputs += [(Path(p).name, d) for _, p, d, _ in plan.scenarios]
    doc = Doc()
    for line in header_lines("robustness summary", inputs):
        doc.comment(line)
    doc.h(1, f"Robustness campaign: {Doc.literal(Path(plan.robot).stem)}")
    if campaign.description:
        doc.p(Doc.literal(campaign.description))
    doc.p(f"{plan.samples} draws (seed {plan.seed}, chunks of {plan.chunk_size}) x "
          f"{len(campaign.runs)} scenario(s) ({', '.join(Doc.literal(r) for r in campaign.runs)}) "
          f"x {len(controllers)} controller(s) = {len(table['sample'])} closed loops; "
          "every controller runs the same draws.")
    doc.p("What varies:")
    varied = campaign.varied
    noise = ", ".join(f"{ch} {lvl if isinstance(lvl, str) else f'{lvl:g}'} {NOISE_UNITS[ch]}"
                      for ch, lvl in campaign.noise.items())
    if not campaign.noise_configured:   # then a noisy scenario brings its own levels
        own = [(r, campaign.scenario_of(r)) for r in campaign.runs]
        noise = "; ".join(f"{Doc.literal(r)}: its own, pitch {s.noise_pitch:g} rad, wheel "
                          f"{s.noise_wheel:g} rad" for r, s in own if s.has_noise)
    noise = noise or "none"
    doc.ul([v.describe() for v in campaign.variables]
           + [f"sensor noise (standard deviation per sample): {noise}"]
           + [f'not drawn by parameters."*": {name} ({why})' for name, why in campaign.excluded])

    doc.h(2, "Fall rate")
    rows = []
    for name in controllers:
        for case in list(campaign.runs) + ["all"]:
            m = table["controller"] == name
            if case != "all":
                m = m & (table["case"] == case)
            n, f = int(m.sum()), int(table["fallen"][m].sum())
            a, b = wilson_interval(f, n)
            rows.append([name, Doc.literal(case), n, f, _pct(f / n), f"{_pct(a)} to {_pct(b)}"])
    doc.table(["controller", "scenario", "closed loops", "falls", "fall rate", "95% interval (Wilson)"],
              rows)

    doc.h(2, "Metrics of the closed loops that did not fall")
    doc.p("Quantiles over the closed loops that stayed up (settling time: those that settled).")
    rows = []
    for name in controllers:
        for case in campaign.runs:
            m = (table["controller"] == name) & (table["case"] == case) & (table["fallen"] == 0)
            for metric in ("objective", "position.rmse", "angle.rmse", "max_abs_pitch",
                           "settling_time", "control_effort"):
                v = table[metric][m]
                v = v[~np.isnan(v)]
                qs = np.quantile(v, [0.05, 0.25, 0.5, 0.75, 0.95]) if v.size else [float("nan")] * 5
                rows.append([name, Doc.literal(case), metric] + [_fmt(q) for q in qs])
    doc.table(["controller", "scenario", "metric", "5%", "25%", "50%", "75%", "95%"], rows)

    doc.h(2, "Sensitivity: what changes the outcome most")
    if not varied:
        doc.p("Nothing varies in this campaign.")
    for name in controllers:
        m = table["controller"] == name
        ranked = []
        for v in varied:
            s = sensitivity(table[v.name][m], table["fallen"][m], table["objective"][m])
            ranked.append(dict(s, name=v.name))
        if not ranked:
            continue
        ranked.sort(key=_ranking_key)
        doc.p(f"Controller {name}: drawn values ranked by |Spearman rho| with falling, then with "
              "the objective (closed loops that did not fall).")
        doc.table(["rank", "drawn value", "rho with falling", "fall rate, lowest quarter",
                   "fall rate, highest quarter", "rho with objective"],
                  [[k, r["name"], _fmt(r["rho_fall"], 3), _pct(r["fall_low"]), _pct(r["fall_high"]),
                    _fmt(r["rho_objective"], 3)] for k, r in enumerate(ranked, 1)])

    if len(controllers) > 1:
        doc.h(2, "Comparison on identical draws")
        doc.p("Closed loops (same draw, same scenario) where the row's controller fell and the "
              "column's did not.")
        fallen = {n: table["fallen"][table["controller"] == n] for n in controllers}
        doc.table(["fell \\ stayed up"] + controllers,
                  [[a] + ["-" if a == b else str(int(((fallen[a] == 1) & (fallen[b] == 0)).sum()))
                          for b in controllers] for a in controllers])
        rows = []
        for n in controllers:
            m = table["controller"] == n
            ok = m & (table["fallen"] == 0)
            f, total = int(table["fallen"][m].sum()), int(m.sum())
            a, b = wilson_interval(f, total)
            med = [np.median(table[k][ok]) if ok.any() else float("nan")
                   for k in ("objective", "position.rmse", "angle.rmse")]
            rows.append([n, _pct(f / total), f"{_pct(a)} to {_pct(b)}"] + [_fmt(x) for x in med])
        doc.table(["controller", "fall rate", "95% interval", "median objective (no fall)",
                   "median position rmse (m)", "median angle rmse (rad)"], rows)

    if varied:
        doc.h(2, "Plots")
        for v in varied:
            doc.img(f"plots/fall_rate_{v.name}.png", f"fall rate against {v.name}")
    doc.p("Rows of every closed loop: samples.csv. Falls: |pitch| beyond the controller's "
          "fall_limit. Objective: sum of squared position (m) and pitch (rad) errors over the "
          "samples.")
    return doc.markdown()


def write_report(out, plan, table):
    """Write samples.csv, summary.md and plots/ of ``plan`` (the runner's Plan) into ``out``
    (all or nothing)."""
    from ..reports.folders import output_dir
    campaign = plan.load()[1]
    controllers = [c[0] for c in plan.controllers]
    with output_dir(out) as tmp:
        with open(tmp / "samples.csv", "w") as fh:
            fh.writelines(samples_csv_lines(table))
        (tmp / "summary.md").write_text(summary_markdown(plan, campaign, table))
        if campaign.varied:
            (tmp / "plots").mkdir()
            for v in campaign.varied:
                plot_fall_rate(tmp / "plots" / f"fall_rate_{v.name}.png", v, table, controllers)
