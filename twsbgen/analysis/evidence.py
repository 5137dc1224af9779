"""Stability as evidence (`twsbgen analyze --roa`): certificates and measured regions of attraction.

:func:`stability_evidence` certifies each law's loop (analysis.certificate: V = z^T P z of the
sampled linear loop, the largest sampled level set on which the nonlinear loop decreases V) and
measures its region of attraction on a pitch x pitch-rate grid (analysis.roa), for PD, NPD and
ANPD with the controller file's gains and limits and for the LQR baseline under the same limits.
:func:`evidence_section` adds it to the analysis report, :func:`plot_roa` draws roa.png (the
maps side by side, each with its certified ellipse) and :func:`evidence_dict` is roa.json.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import TwsbError
from ..laws import LAWS
from ..progress import note
from .certificate import certify, linear_loop_matrix
from .lqr import controller_as, state_feedback_loop
from .run import STATE_FEEDBACK, law_key, loop_label, loop_law
from .roa import OUTCOMES, ellipse_inside, outcome_counts, roa_grid

__all__ = ["roa_laws", "default_roa_laws", "RoaOptions", "stability_evidence", "evidence_dict", "evidence_section",
           "plot_roa"]



def roa_laws():
    """What analyze --roa can map: every law of the registry (by its key, run.law_key: the lqr
    law is lqr_cascade), and analyze's LQR state feedback ("lqr")."""
    return tuple(law_key(n) for n in LAWS) + (STATE_FEEDBACK,)


def default_roa_laws(law):
    """What analyze --roa maps by default: the paper's three laws, the controller's, the LQR."""
    return tuple(dict.fromkeys([n for n, r in LAWS.items() if r.paper] + [law_key(law), STATE_FEEDBACK]))


class RoaOptions:
    """Grid and run of the map: points per axis, pitch and rate half-ranges (rad, rad/s; None:
    the fall limit and 5 rad/s), run duration (s), certificate seed and sample count."""

    def __init__(self, points=(100, 100), pitch_range=None, rate_range=5.0, duration=20.0,
                 seed=0, samples=100000):
        points = tuple(int(p) for p in points)
        if len(points) != 2 or min(points) < 1:
            raise TwsbError(f"--roa-points: the grid is empty ({points}); give two counts >= 1")
        for name, v in (("--roa-pitch", pitch_range), ("--roa-rate", rate_range),
                        ("--roa-duration", duration)):
            if v is not None and not (np.isfinite(v) and v > 0):
                raise TwsbError(f"{name} must be a positive number, got {v}")
        if samples < 1:
            raise TwsbError(f"--roa-samples must be >= 1, got {samples}")
        self.points, self.pitch_range, self.rate_range = points, pitch_range, rate_range
        self.duration, self.seed, self.samples = duration, int(seed), int(samples)


def _controller(model, controller, law):
    """The controller of key ``law`` (run.law_key): the lqr law's gains are the design's."""
    return controller if law == STATE_FEEDBACK else controller_as(model, controller, loop_law(law))


def _loop(model, controller, lqr, law):
    from ..simulate import ClosedLoop
    if law != STATE_FEEDBACK:
        return ClosedLoop(model, controller, compile=True)
    loop = state_feedback_loop(model, controller, lqr.K, lqr.integral)
    loop.compile = True
    return loop


def stability_evidence(model, controller, lin, lqr, options: RoaOptions = RoaOptions(),
                       laws=None, threads=2):
    """{law: {"certificate": Certificate or None, "why": text, "map": (pitch, rate, codes),
    "seconds": map time}} plus "options"."""
    laws = default_roa_laws(controller.law) if laws is None else laws
    for law in laws:
        if law not in roa_laws():
            raise TwsbError(f"unknown law '{law}' (choose {', '.join(roa_laws())})")
    pitch_range = options.pitch_range or controller.fall_limit
    out = {"options": options, "laws": {}, "gains": controller.law}   # whose gains the laws run
    for law in laws:
        run_as = _controller(model, controller, law)
        loop = _loop(model, run_as, lqr, law)
        entry = {"certificate": None, "why": ""}
        try:
            if law == STATE_FEEDBACK and lqr.integral:
                raise TwsbError("the LQR has integral action (a fifth state): no certificate on z")
            Acd = linear_loop_matrix(law, lin, model, run_as, lqr)
            entry["certificate"] = certify(loop, lin, Acd, law, seed=options.seed,
                                           samples=options.samples, threads=threads)
        except TwsbError as exc:
            entry["why"] = str(exc)
        start = time.perf_counter()
        entry["map"] = roa_grid(loop, pitch_range, options.rate_range, options.points,
                                options.duration, threads, desc=f"roa {law}")
        entry["seconds"] = time.perf_counter() - start
        note(f"analyze --roa: {law}'s certificate and map ({entry['seconds']:.1f} s for the map)")
        out["laws"][law] = entry
    return out


def _ellipse_check(cert, pa, ra, codes):
    """(grid points inside the ellipse, how many of them recovered)."""
    P, R = np.meshgrid(pa, ra)
    inside = ellipse_inside(cert.slice_matrix(), cert.c, P, R)
    return int(inside.sum()), int(np.sum(inside & (codes == OUTCOMES.index("recovered"))))


def evidence_dict(ev):
    o = ev["options"]
    out = {"grid": {"points": list(o.points), "duration_s": o.duration,
                    "classes": list(OUTCOMES)}, "laws": {}}
    for law, e in ev["laws"].items():
        pa, ra, codes = e["map"]
        cert = e["certificate"]
        entry = {"pitch_rad": pa.tolist(), "rate_rad_s": ra.tolist(),
                 "outcome": codes.tolist(), "counts": outcome_counts(codes),
                 "map_seconds": e["seconds"],
                 "certificate": cert.as_dict() if cert is not None else None,
                 "no_certificate": e["why"] or None}
        if cert is not None:
            entry["ellipse_grid_points"], entry["ellipse_recovered"] = _ellipse_check(cert, pa, ra, codes)
        out["laws"][law] = entry
    return out


def evidence_section(doc, ev):
    """Append the certificate and region-of-attraction section to an analysis Doc."""
    from ..reports.document import Doc
    from ..reports.document import table_number as _g
    o = ev["options"]
    doc.h(2, "Stability as evidence: certificate and region of attraction")
    doc.p("Certificate: V = zᵀ P z with Acdᵀ P Acd − P = −I, Acd the sampled linear closed loop "
          "on z = [x, v, pitch, pitch_rate]; c is the largest level found on which the nonlinear "
          "loop (the law with its guards, torque clamp and pitch-reference clamp, the RK4 plant) "
          "decreases V over one period at every sampled state of {V ≤ c} (half on the shell "
          "V = c), 10 % below the last level that passed. A sampled check, not a proof; it "
          "covers the balancing states with both wheels alike (not the heading).")
    rows = []
    for law, e in ev["laws"].items():
        cert = e["certificate"]
        if cert is None:
            rows.append([loop_label(law, ev.get("gains")), Doc.literal(e["why"]), "-", "-", "-", "-"])
            continue
        pa, ra, codes = e["map"]
        inside, rec = _ellipse_check(cert, pa, ra, codes)
        rows.append([loop_label(law, ev.get("gains")),
                     _g(cert.c) if cert.certified else Doc.bad("none found"),
                     _g(cert.tilt_from_rest), _g(cert.rate_at_upright),
                     f"{cert.samples} (seed {cert.seed}), worst ΔV/V {_g(cert.worst)}",
                     f"{rec} of {inside}"])
    doc.table(["law", "level c", "tilt from rest (rad)", "rate at upright (rad/s)",
               "samples", "grid points in the ellipse that recovered"], rows)
    doc.p(f"Region of attraction: a {o.points[0]} × {o.points[1]} grid of initial pitch and pitch "
          f"rate (position and velocity zero), each run {o.duration:g} s with no reference move, "
          "no disturbance and no noise, classified by simulate's own verdict (docs/controller.md): "
          "recovered (settled or never left the bands: |pitch| ≤ 0.02 rad and |x| ≤ 0.02 m to the "
          "end), limit cycle (the position or the pitch still swings and does not decay), not "
          "settled (neither yet), "
          "fell (the fall guard cut the motors).")
    doc.img("roa.png", "regions of attraction with the certified ellipses")
    rows = [[loop_label(law, ev.get("gains"))] + [outcome_counts(e["map"][2])[k] for k in OUTCOMES]
            + [f"{e['seconds']:.1f}"] for law, e in ev["laws"].items()]
    doc.table(["law"] + [k.replace("_", " ") for k in OUTCOMES] + ["map time (s)"], rows)


def plot_roa(ev, path):
    """roa.png: one map per law, outcomes coloured, the certified ellipse drawn over it."""
    from matplotlib.colors import ListedColormap
    from matplotlib.patches import Patch

    from ..reports.plotting import figure, save
    laws = list(ev["laws"])
    fig = figure(4 * len(laws), 4)
    axes = fig.subplots(1, len(laws), squeeze=False)[0]
    cmap = ListedColormap(["#4caf50", "#ff9800", "#ffeb3b", "#e53935"])
    for ax, law in zip(axes, laws):
        e = ev["laws"][law]
        pa, ra, codes = e["map"]
        ax.pcolormesh(pa, ra, codes, cmap=cmap, vmin=-0.5, vmax=len(OUTCOMES) - 0.5, shading="nearest")
        cert = e["certificate"]
        if cert is not None and cert.certified:
            P, R = np.meshgrid(np.linspace(pa[0], pa[-1], 400), np.linspace(ra[0], ra[-1], 400))
            P2 = cert.slice_matrix()
            V = P2[0, 0] * P ** 2 + 2 * P2[0, 1] * P * R + P2[1, 1] * R ** 2
            ax.contour(P, R, V, levels=[cert.c], colors="k", linewidths=1.5)
        ax.set_title(loop_label(law, ev.get("gains")))
        ax.set_xlabel("initial pitch (rad)")
    axes[0].set_ylabel("initial pitch rate (rad/s)")
    handles = [Patch(color=cmap(i), label=k.replace("_", " ")) for i, k in enumerate(OUTCOMES)]
    fig.legend(handles=handles, loc="lower center", ncol=len(OUTCOMES), fontsize=8)
    fig.tight_layout(rect=(0, 0.07, 1, 1))
    save(fig, path)
