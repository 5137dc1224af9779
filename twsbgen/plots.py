"""Plots of closed-loop runs, like the paper's Figs. 3-6 (matplotlib, written as PNG)."""

from __future__ import annotations

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

PNG = {"metadata": {"Software": None}}  # no version string: the same run gives the same bytes


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110, **PNG)
    plt.close(fig)


def plot_runs(results: dict, folder, title=""):
    """Overlay runs {label: Result}: position.png, angle.png, control.png, disturbance.png."""
    panels = [
        ("position.png", "position (m)", lambda r: r.x, lambda r: r.x_ref, "reference"),
        ("angle.png", "pitch (rad)", lambda r: r.pitch, None, None),
        ("control.png", "wheel torque (N m)", lambda r: r.torque_left, None, None),
    ]
    first = next(iter(results.values()))
    for name, ylabel, signal, reference, ref_label in panels:
        fig, ax = plt.subplots(figsize=(7, 3.4))
        if reference is not None:
            ax.plot(first.t, reference(first), "k--", lw=1, label=ref_label)
        for label, r in results.items():
            ax.plot(r.t, signal(r), lw=1.2, label=label + (" (fell)" if r.metrics["fallen"] else ""))
        ax.set_xlabel("time (s)")
        ax.set_ylabel(ylabel)
        ax.set_title(f"{title}: {ylabel.split(' (')[0]}" if title else ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=8)
        _save(fig, folder / name)
    if first.disturbance.any():
        fig, ax = plt.subplots(figsize=(7, 2.6))
        ax.plot(first.t, first.disturbance, "C3")
        ax.set_xlabel("time (s)")
        ax.set_ylabel("external torque on pitch (N m)")
        ax.set_title("external force (ERRATA 6)")
        ax.grid(alpha=0.3)
        _save(fig, folder / "disturbance.png")
