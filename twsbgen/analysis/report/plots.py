"""The analysis report's plots: poles.png, simulations.png and lyapunov.png.

Drawn with reports.plotting (an Agg canvas, no pyplot); a law's or loop's colour is every
command's (reports.plotting.law_colour), the locus sweeps' are :data:`COLOURS`.
"""

from __future__ import annotations

import numpy as np

from ...reports.document import table_number as _g
from ...reports.plotting import LOOP_COLOURS, figure, law_colour, own_panels, rms, save
from ..poles import pole_text
from ..run import STATE_FEEDBACK, Analysis

__all__ = ["COLOURS", "MARKERS", "plot_poles", "plot_simulations", "plot_lyapunov"]

# The locus sweeps' colours; a law's or loop's is every command's (reports.plotting.law_colour).
COLOURS = {"kp1": "tab:red", "kd1": "tab:brown", "kp2": "tab:pink", "kd2": "tab:olive", "joint": "black"}
MARKERS = {"open_loop": "x", "pd": "o", "lqr": "^"}   # a band form "s", another own loop "D"


def _colour(name):
    if name == STATE_FEEDBACK:      # analyze's LQR, not the lqr law of the same name
        return LOOP_COLOURS[name]
    return COLOURS.get(name) or law_colour(name)


def _marker(name):
    return MARKERS.get(name) or ("s" if name.endswith("_band") else "D")


def _tracked(pole_sets):
    """Poles of a sweep (list of arrays) reordered so that column j follows one branch."""
    from scipy.optimize import linear_sum_assignment
    out = [np.asarray(pole_sets[0], complex)]
    for poles in pole_sets[1:]:
        poles = np.asarray(poles, complex)
        cost = np.abs(out[-1][:, None] - poles[None, :])
        _, order = linear_sum_assignment(cost)
        out.append(poles[order])
    return np.array(out)


def plot_poles(a: Analysis, path):
    """poles.png: s-plane (left) and z-plane near z = 1 (right): open loop, closed loops, ANPD locus."""
    fig = figure(11, 5)
    ax_s, ax_z = fig.subplots(1, 2)
    sets = {"open_loop": (a.poles["open_loop_reduced"], a.poles["discrete"]["open_loop_reduced"])}
    for name in a.stable:
        if a.poles["closed_loop"][name] is not None:
            sets[name] = (a.poles["closed_loop"][name], a.poles["discrete"]["closed_loop"][name])
    markers_s = np.concatenate([v[0] for v in sets.values()])
    markers_z = np.concatenate([v[1] for v in sets.values()])
    shown_s, shown_z = markers_s, markers_z
    if a.locus is not None:
        for name, sweep in a.locus.items():
            ps, pz = _tracked(sweep["poles"]), _tracked(sweep["discrete_poles"])
            label = f"locus {name}" + ("" if name == "joint" else f" (|{sweep['error']}|)")
            for j in range(ps.shape[1]):
                ax_s.plot(ps[:, j].real, ps[:, j].imag, "-", color=_colour(name), lw=1, alpha=0.8,
                          label=label if j == 0 else None)
                ax_z.plot(pz[:, j].real, pz[:, j].imag, "-", color=_colour(name), lw=1, alpha=0.8)
            ax_s.plot(ps[-1].real, ps[-1].imag, ".", color=_colour(name), ms=5)
            ax_z.plot(pz[-1].real, pz[-1].imag, ".", color=_colour(name), ms=5)
            shown_s = np.concatenate([shown_s, ps.ravel()])
            shown_z = np.concatenate([shown_z, pz.ravel()])
    for name, (ps, pz) in sets.items():
        label = "open loop (reduced)" if name == "open_loop" else a.label(name)
        ax_s.plot(ps.real, ps.imag, _marker(name), color=_colour(name), ms=8, mfc="none", mew=1.6, label=label)
        ax_z.plot(pz.real, pz.imag, _marker(name), color=_colour(name), ms=8, mfc="none", mew=1.6)
    # s-plane window: everything but far-left poles (listed in the title instead).
    left = max(-30.0, float(np.min(shown_s.real)))
    re_hi = max(2.0, float(np.max(shown_s.real)))
    im = max(2.0, float(np.max(np.abs(shown_s[shown_s.real >= left].imag))))
    ax_s.set_xlim(left * 1.05 - 0.5, re_hi * 1.05 + 0.5)
    off = sorted({pole_text(p, 4) for p in markers_s if p.real < ax_s.get_xlim()[0]})
    ax_s.set_ylim(-1.1 * im, 1.1 * im)
    ax_s.axvline(0, color="0.6", lw=0.8)
    ax_s.axhline(0, color="0.85", lw=0.8)
    ax_s.set_xlabel("Re s (1/s)")
    ax_s.set_ylabel("Im s (rad/s)")
    ax_s.set_title("continuous" + (f" (off chart: {', '.join(off[:3])})" if off else ""), fontsize=9)
    ax_s.legend(fontsize=7, loc="best")
    theta = np.linspace(0, 2 * np.pi, 400)
    ax_z.plot(np.cos(theta), np.sin(theta), color="0.6", lw=0.8)
    near = shown_z[np.abs(shown_z - 1) < 0.5]
    span = max(0.05, float(np.max(np.abs(near - 1)))) * 1.15 if near.size else 0.5
    ax_z.set_xlim(1 - span, 1 + span)
    ax_z.set_ylim(-span, span)
    ax_z.set_aspect("equal")
    ax_z.set_xlabel("Re z")
    ax_z.set_ylabel("Im z")
    far = sorted({pole_text(p, 4) for p in markers_z if abs(p - 1) >= span})
    ax_z.set_title(f"sampled at T = {_g(a.lin.period)} s, near z = 1"
                   + (f" (off chart: {', '.join(far[:3])})" if far else ""), fontsize=9)
    fig.suptitle(f"{a.model.spec.name}: poles on z = [x, v, pitch, pitch_rate]", fontsize=10)
    save(fig, path, tight=True)


def _simulation_rows(a: Analysis):
    """simulations.png's rows: (case, the laws drawn in it). A case where one law's RMS
    position error or pitch dwarfs another's (reports.plotting.own_panels, simulate's rule)
    gets a row per law, each on its own y-scale; otherwise one row overlays them."""
    rows = []
    for case, runs in a.simulations.items():
        own = (own_panels([rms(r.x - r.x_ref) for r in runs.values()])
               or own_panels([rms(r.pitch) for r in runs.values()]))
        rows += [(case, [law]) for law in runs] if own else [(case, list(runs))]
    return rows


def plot_simulations(a: Analysis, path):
    """simulations.png: position and pitch of every law in each simulated case, a panel per
    law where their excursions differ widely (:func:`_simulation_rows`)."""
    rows = _simulation_rows(a)
    fig = figure(11, 1.0 + 2.4 * len(rows))
    axes = fig.subplots(len(rows), 2, sharex=True, squeeze=False)
    for row, (case, laws) in enumerate(rows):
        runs = a.simulations[case]
        for law in laws:
            res = runs[law]
            for ax, values in zip(axes[row], (res.x, res.pitch)):
                ax.plot(res.t, values, color=_colour(law), lw=1.2,
                        label=a.label(law) + (" (fell)" if res.metrics.get("fallen") else ""))
        any_res = runs[laws[0]]
        axes[row, 0].plot(any_res.t, any_res.x_ref, "k--", lw=0.8, label="reference")
        who = f"{a.label(laws[0])}\n" if len(laws) < len(runs) else ""
        axes[row, 0].set_ylabel(f"{who}case {case}: position (m)", fontsize=8 if who else None)
        axes[row, 1].set_ylabel(f"{who}case {case}: pitch (rad)", fontsize=8 if who else None)
        if row == 0 or len(laws) < len(runs):
            axes[row, 0].legend(fontsize=7 if who else 8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    save(fig, path, tight=True)


def plot_lyapunov(a: Analysis, path):
    """lyapunov.png: V and V' along the ANPD runs, V' > 0 shaded."""
    from matplotlib.collections import PolyCollection
    fig = figure(11, 6.5)
    axes = fig.subplots(len(a.lyapunov), 2, sharex=True, squeeze=False)
    for row, (case, v) in enumerate(a.lyapunov.items()):
        t = a.simulations[case]["anpd"].t
        tr, s = v["trace"], v["summary"]
        axes[row, 0].plot(t, tr["V"], color="tab:orange", lw=1.2, label="V")
        axes[row, 0].plot(t, tr["kinetic"], color="0.5", lw=0.8, label="½ e'ᵀ M e'")
        axes[row, 0].plot(t, tr["potential"], color="tab:blue", lw=0.8, label="∫ μᵀ K_p(μ) dμ")
        axes[row, 1].plot(t, tr["Vdot"], color="tab:orange", lw=1.0)
        axes[row, 1].axhline(0, color="0.6", lw=0.8)
        for ax in axes[row]:
            # one collection of spans, not an artist per interval (V' changes sign ~10^3 times)
            spans = [[(a, 0), (a, 1), (b, 1), (b, 0)] for a, b in s["intervals"]]
            ax.add_collection(PolyCollection(spans, transform=ax.get_xaxis_transform(),
                                             color="tab:red", alpha=0.15, lw=0), autolim=False)
        axes[row, 0].set_ylabel(f"case {case}: V")
        axes[row, 1].set_ylabel(f"case {case}: V' (red: V' > 0)")
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    save(fig, path, tight=True)
