"""The files `twsbgen analyze` writes: an :class:`~twsbgen.analysis.run.Analysis` as poles.json,
linear.json, analysis.json, analysis.md / .html and the PNG plots (docs/analysis.md).

:func:`write_report` writes them all into a folder. The report is a reports.document.Doc; its
long fixed prose (the paper commentary) is in templates/reports/analysis_<section>.j2, one Jinja
macro per paragraph (:func:`prose`), while the sentences built from the numbers stay here. Plots
are drawn with reports.plotting (no pyplot).
"""

from __future__ import annotations

import functools

import numpy as np

from ..jsonable import jsonable as _jsonable
from ..jsonable import to_json
from ..reports.document import Doc
from ..reports.document import table_number as _g
from ..reports.folders import header_lines
from ..reports.plotting import figure, law_colour, save
from .feedback import band_gains
from .linear import COMMON_INPUT, REDUCED_STATES, REDUCED_UNITS
from .poles import clean, pole_list, pole_table, stability_figure
from .run import Analysis, loop_label, loop_law

__all__ = ["PLOTS", "linear_dict", "poles_dict", "analysis_dict", "to_json", "prose",
           "analysis_doc", "plot_poles", "plot_simulations", "plot_lyapunov", "write_report"]


@functools.lru_cache(maxsize=None)
def _environment():
    """The report's Jinja environment on templates/ (the folder codegen.render finds)."""
    import jinja2

    from ..resources import template_loader
    return jinja2.Environment(loader=template_loader(),
                              undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True, keep_trailing_newline=True, autoescape=False)


def prose(section, paragraph, **values):
    """Paragraph ``paragraph`` (a macro) of templates/reports/analysis_<section>.j2 as one line.

    ``values`` are the macro's arguments, already formatted; the template's lines are joined
    with single spaces, so its wrapping does not reach the report.
    """
    module = _environment().get_template(f"reports/analysis_{section}.j2").module
    text = getattr(module, paragraph)(**values)
    return " ".join(line.strip() for line in str(text).splitlines() if line.strip())


PLOTS = ("poles.png", "simulations.png", "lyapunov.png")


def _matrix(M):
    return [[clean(v) for v in row] for row in np.atleast_2d(M)]


def _header(a: Analysis, kind):
    inputs = [(a.model.spec.path.name, a.model.spec.digest)]
    if a.has_controller:
        inputs.append((a.controller.path.name, a.controller.digest))
    return header_lines(kind, inputs)


def linear_dict(a: Analysis) -> dict:
    """linear.json: the upright linearisation, full and reduced, continuous and at the period."""
    lin = a.lin
    fd_A, fd_B = lin.finite_difference_error
    return {
        "generator": _header(a, "upright linearisation"),
        "robot": a.model.spec.name, "period": lin.period,
        "equilibrium": {"x": [0.0] * len(lin.state_names), "u": [0.0] * len(lin.input_names)},
        "state_names": lin.state_names, "input_names": lin.input_names,
        "A": _matrix(lin.A), "B": _matrix(lin.B), "Ad": _matrix(lin.Ad), "Bd": _matrix(lin.Bd),
        "reduced": {"state_names": list(REDUCED_STATES), "state_units": list(REDUCED_UNITS),
                    "input_names": [COMMON_INPUT],
                    "note": "z = T x; each wheel gets half of u_common (u = S u_common)",
                    "T": _matrix(lin.T), "S": _matrix(lin.S),
                    "A": _matrix(lin.Ar), "B": _matrix(lin.Br),
                    "Ad": _matrix(lin.Ard), "Bd": _matrix(lin.Brd)},
        "finite_difference_check": {"method": "python-control linearize, forward differences, eps 1e-6",
                                    "max_abs_error_A": clean(fd_A), "max_abs_error_B": clean(fd_B)},
    }


def poles_dict(a: Analysis) -> dict:
    """poles.json: open- and closed-loop poles as [re, im], continuous and under "discrete"."""
    P = a.poles

    def group(d):
        return {k: (None if v is None else pole_list(v)) for k, v in d.items()}
    return {
        "generator": _header(a, "poles"),
        "robot": a.model.spec.name, "period": a.lin.period,
        "closed_loop_state": "z = [x, v, pitch, pitch_rate] (+ int_x for an integral LQR), "
                             "common wheel command; closed_loop_full adds the differential "
                             "(heading) mode on the full state",
        "open_loop": pole_list(P["open_loop"]), "open_loop_reduced": pole_list(P["open_loop_reduced"]),
        "closed_loop": group(P["closed_loop"]), "closed_loop_full": group(P["closed_loop_full"]),
        "discrete": {"period": a.lin.period,
                     "open_loop": pole_list(P["discrete"]["open_loop"]),
                     "open_loop_reduced": pole_list(P["discrete"]["open_loop_reduced"]),
                     "closed_loop": group(P["discrete"]["closed_loop"]),
                     "closed_loop_full": group(P["discrete"]["closed_loop_full"])},
        "stable": a.stable,
    }


def analysis_dict(a: Analysis) -> dict:
    """analysis.json: gains, margins, metrics, locus and Lyapunov results (everything but trajectories)."""
    fb = {}
    for name, f in a.feedback.items():
        if f is not None:
            fb[name] = {"gains": f.gains, "K": f.K, "K_full": f.K_full, "outer": f.outer,
                        "inner": f.inner, "inner_ref": f.inner_ref, "cascade_si": f.cascade,
                        "acts_on_differential_mode": f.differential, "residual": f.residual}
    care, gain = a.lqr.riccati_residual
    locus = None
    if a.locus is not None:
        locus = {}
        for name, s in a.locus.items():
            worst, radius = _locus_extremes(s)
            first = s["first_unstable"]
            locus[name] = {
                "error": s["error"],
                "from": s["magnitudes"][0], "to": s["magnitudes"][-1],
                "max_real_part": worst, "max_spectral_radius": radius,
                "first_unstable_at": None if first is None else s["magnitudes"][first],
                "gains": s["gains"] if name != "joint" else None}
    return _jsonable({
        "generator": _header(a, "analysis"),
        "robot": a.model.spec.name,
        "controller": a.controller.path.name if a.has_controller else None,
        "law": a.controller.law if a.has_controller else None,
        "period": a.lin.period,
        "linearisation": {"finite_difference_error": a.lin.finite_difference_error,
                          "reduction_residual": a.lin.reduction_residual},
        "controllability": a.controllability,
        "feedback": fb,
        "anpd_band_equals_pd_with_band_gains": a.band_check,
        "lqr": {"weights": {"q": list(a.weights.q), "r": a.weights.r, "integral": a.weights.integral},
                "states": a.lqr.states, "K": a.lqr.K, "convention": "u_common = -K z",
                "riccati_residual": care, "gain_residual": gain, "cascade_si": a.lqr.cascade},
        "stable": a.stable, "own_loop": a.own, "own_loop_stable": a.own_stable,
        "unstable": a.unstable,
        "margins": a.margins,
        "metrics": a.metrics,
        "scenario_duration": a.duration,
        "max_errors": a.max_errors,
        "anpd_locus": locus,
        "structural_checks": [{"name": c.name, "holds": c.holds, "method": c.method,
                               "detail": c.detail} for c in a.model.checks],
        "class_k": [{"statement": s, "holds": h, "how": how} for s, h, how in a.class_k],
        "lyapunov": {case: v["summary"] for case, v in a.lyapunov.items()},
        "full_actuation": a.full_actuation,
    })


def _pole_text(p, digits=5):
    re, im = clean(p.real, digits), clean(abs(p.imag), digits)
    if im == 0:
        return f"{re:.{digits}g}"
    return f"{re:.{digits}g} ± {im:.{digits}g}j"


def _pole_rows(poles, period=None):
    """Rows (pole, [|z|], wn, zeta) with each conjugate pair once."""
    rows = []
    for r in pole_table(poles, period):
        if r["im"] < -1e-12:
            continue
        row = [_pole_text(complex(r["re"], r["im"]))]
        if period is not None:
            row.append(_g(r["magnitude"], 6))
        row += [_g(r["wn"]), _g(r["zeta"])]
        rows.append(row)
    return rows


def _verdict(stable):
    return "stable" if stable else Doc.bad("UNSTABLE")


def _matrix_table(doc, M, rows, cols):
    doc.table([""] + list(cols), [[f"**{r}**"] + [_g(v, 5) for v in row]
                                  for r, row in zip(rows, np.atleast_2d(M))])


def _interval_text(intervals, limit=8):
    if not intervals:
        return "never"
    parts = [f"{a:.2f}-{b:.2f} s" for a, b in intervals[:limit]]
    if len(intervals) > limit:
        parts.append(f"and {len(intervals) - limit} more")
    return ", ".join(parts)


def analysis_doc(a: Analysis, command: str = "") -> Doc:
    """The report: linearisation, controllability, poles, margins, metrics, Lyapunov conditions."""
    doc = Doc()
    spec, c, lin = a.model.spec, a.controller, a.lin
    for line in _header(a, "analysis report"):
        doc.comment(line)
    title = (f"Stability analysis of {Doc.code(spec.name)}"
             + (f" with {Doc.code(c.path.name)}" if a.has_controller else ""))
    doc.h(1, title)
    if command:
        doc.p(f"Made by `{command}`. Sign convention: a law's linear form is u = K x; "
              f"the LQR is u = -K z. Control period T = {_g(lin.period)} s.")

    # -- summary
    doc.h(2, "Summary")
    items = []
    for name in a.stable:
        s = a.stable[name]
        if s is None:
            continue
        cp = a.poles["closed_loop"][name]
        dp = a.poles["discrete"]["closed_loop"][name]
        items.append(f"**{loop_label(name)}** closed loop at upright: continuous {_verdict(s['continuous'])} "
                     f"(max Re s = {_g(stability_figure(cp))} 1/s), sampled at T {_verdict(s['discrete'])} "
                     f"(max |z| = {_g(stability_figure(dp, True), 6)})")
    if a.has_controller and a.own is None:
        items.append(f"The controller's law is **{c.law}**; it has no linear form this analysis "
                     "checks (its state is not in the static linearisation), so `--require-stable` "
                     "cannot pass it: its simulations below are the evidence.")
    elif a.has_controller:
        own = a.own
        items.append(f"The controller's law is **{c.law}**; its own loop is **{loop_label(own)}** "
                     f"(`--require-stable` checks it): " + _verdict(a.own_stable) + ".")
    if a.locus is not None:
        bad = [k for k, s in a.locus.items() if s["first_unstable"] is not None]
        if bad:
            items.append("ANPD beyond its band: the effective-gain linearisation is "
                         + Doc.bad("unstable") + " for large errors in "
                         + ", ".join(f"{k} ({_locus_onset(a.locus[k])})" for k in bad)
                         + " (a describing-gain argument, not a proof; see the locus below).")
        else:
            items.append("ANPD beyond its band: every effective-gain linearisation up to the "
                         "largest simulated errors is stable.")
    ctr = a.controllability
    items.append(f"Controllability: rank {ctr['full']['rank']}/{ctr['full']['states']} with both wheel "
                 f"inputs, {ctr['common']['rank']}/{ctr['common']['states']} with the common command, "
                 f"{ctr['reduced']['rank']}/{ctr['reduced']['states']} on the reduced state. "
                 + ("The heading (differential wheel mode) is not controlled by any of these laws."
                    if a.lin.structure.has_differential else
                    "The model is planar (mean wheel angle and pitch): it has no heading mode."))
    if a.full_actuation:
        items.append(_full_actuation_summary(a.full_actuation))
    if a.lyapunov:
        shares = " and ".join(f"{100 * v['summary']['share_positive']:.1f} % (case {k})"
                              for k, v in a.lyapunov.items())
        fell = [k for k in a.lyapunov if a.metrics[k]["anpd"]["fallen"]]
        note = (f" (samples before the fall in case {', '.join(fell)})" if fell else "")
        items.append(_cascade_v_text(a) + f" Along the simulated ANPD loops V' > 0 on {shares} of "
                     f"the samples{note}: a description of this V, neither a refutation nor a proof "
                     "of stability.")
    doc.ul(items)

    # -- linearisation
    doc.h(2, "Linearisation at upright")
    fd_A, fd_B = lin.finite_difference_error
    doc.p(f"x' = A x + B u at x = 0, u = 0, ξ = 0 from the exact CasADi Jacobians of the derived "
          f"model; state x = [{', '.join(lin.state_names)}], input u = [{', '.join(lin.input_names)}]. "
          f"Cross-check against python-control's finite-difference `linearize` (forward differences, "
          f"step 1e-6): max |A - A_fd| = {_g(fd_A, 3)}, max |B - B_fd| = {_g(fd_B, 3)}.")
    doc.p("A =")
    _matrix_table(doc, lin.A, lin.state_names, lin.state_names)
    doc.p("B =")
    _matrix_table(doc, lin.B, lin.state_names, lin.input_names)
    doc.p(prose("linearisation", "reduced_state", residual=_g(lin.reduction_residual, 3),
                unit=Doc.literal(a.model.spec.command_unit)))
    doc.p("Ar =")
    _matrix_table(doc, lin.Ar, REDUCED_STATES, REDUCED_STATES)
    doc.p("Br =")
    _matrix_table(doc, lin.Br, REDUCED_STATES, [COMMON_INPUT])
    doc.p(f"Zero-order hold at T = {_g(lin.period)} s (python-control `c2d`): Ad, Bd are in "
          "linear.json.")

    # -- controllability
    doc.h(2, "Controllability")
    rows = []
    for key, label in (("full", "(A, B), both wheel commands"), ("common", "(A, B S), common command"),
                       ("reduced", "(Ar, Br), reduced state")):
        info = ctr[key]
        rows.append([label, f"{info['rank']} / {info['states']}",
                     ", ".join(f"`{d}`" for d in info["uncontrollable"]) or "none"])
    doc.table(["pair", "rank", "uncontrollable directions"], rows)
    doc.p(prose("controllability", "heading" if lin.structure.has_differential else "planar"))

    # -- poles
    doc.h(2, "Poles")
    doc.img("poles.png", "pole map: open loop, PD, ANPD band, LQR and the ANPD locus")
    doc.h(3, "Open loop")
    doc.table(["pole (1/s)", "wn (rad/s)", "ζ"], _pole_rows(a.poles["open_loop"]))
    doc.p("Sampled at T (z-plane; wn and ζ from s = ln z / T):")
    doc.table(["pole", "|z|", "wn (rad/s)", "ζ"], _pole_rows(a.poles["discrete"]["open_loop"], lin.period))
    for name in a.stable:
        if a.stable[name] is None:
            continue
        doc.h(3, f"{loop_label(name)} closed loop")
        doc.p(_law_text(a, name))
        s = a.stable[name]
        doc.p(f"Continuous: {_verdict(s['continuous'])}.")
        doc.table(["pole (1/s)", "wn (rad/s)", "ζ"], _pole_rows(a.poles["closed_loop"][name]))
        doc.p(f"At T = {_g(lin.period)} s (zero-order hold, the command computed at each sample): "
              f"{_verdict(s['discrete'])}.")
        doc.table(["pole", "|z|", "wn (rad/s)", "ζ"],
                  _pole_rows(a.poles["discrete"]["closed_loop"][name], lin.period))

    # -- locus
    if a.locus is not None:
        doc.h(3, "ANPD beyond its band: the locus of effective gains")
        doc.p(prose("locus", "intro", duration=_g(a.duration)))
        rows = []
        for name, sweep in a.locus.items():
            first = sweep["first_unstable"]
            worst, radius = _locus_extremes(sweep)
            if name == "joint":
                span = "all channels, δ to max"
                gains = "-"
            else:
                span = f"|{sweep['error']}| {_g(sweep['magnitudes'][0])} to {_g(sweep['magnitudes'][-1])}"
                gains = f"{_g(sweep['gains'][0])} to {_g(sweep['gains'][-1])}"
            rows.append([name, span, gains, _g(worst), _g(radius, 6),
                         "stable throughout" if first is None else
                         Doc.bad("unstable") + " " + _locus_onset(sweep)])
        doc.table(["sweep", "error range", "effective gain", "max Re s", "max |z|", "verdict"], rows)

    # -- margins
    doc.h(2, "Margins")
    doc.p(prose("margins", "intro"))
    rows = []
    for name in a.margins:
        for m in a.margins[name]:
            fr, rng, dk, ny = m["frequency"], m["gain_range"], m["disk"], m["nyquist"]
            gain = "nominal unstable" if rng is None else f"{_g(rng['low_db'], 3)} / {_g(rng['high_db'], 3)} dB"
            pm = f"{_g(fr['pm_deg'], 3)}° {fr['pm_side'] or ''}".strip()
            rows.append([loop_label(name), m["loop"], "T" if m["discrete"] else "cont.", gain, pm,
                         f"{_g(dk['alpha'], 3)}: {_g(dk['gain_interval'][0], 3)}-{_g(dk['gain_interval'][1], 3)}, "
                         f"±{_g(dk['pm_deg'], 3)}°",
                         f"{ny['Z']}" if ny["Z"] == 0 else Doc.bad(str(ny["Z"]))])
    doc.table(["law", "loop", "time", "gain margin (eigenvalues, low / high)", "phase margin (grid)",
               "disk: α, gains, phase", "Nyquist Z"], rows)
    doc.p(prose("margins", "break_points"))

    # -- simulations
    doc.h(2, "Simulated metrics")
    doc.p(prose("simulations", "intro", duration=_g(a.duration)))
    doc.img("simulations.png", "position and pitch of each law in cases 1 and 2")
    rows = []
    for case, per_law in a.metrics.items():
        for law, m in per_law.items():
            rows.append([case, loop_label(law), _g(m["position"]["rmse"]), _g(m["position"]["mae"]),
                         _g(m["angle"]["rmse"]), _g(m["angle"]["mae"]), _g(m["max_abs_pitch"]),
                         _g(m["settling_time"]), _g(m["control_effort"]),
                         Doc.bad("fell") if m["fallen"] else "no"])
    doc.table(["case", "law", "position RMSE (m)", "position MAE (m)", "angle RMSE (rad)",
               "angle MAE (rad)", "max |pitch| (rad)", "settling (s)", "effort (N² m² s)", "fallen"], rows)

    # -- Lyapunov
    doc.h(2, "Lyapunov conditions of Theorem 1")
    doc.p(prose("lyapunov", "intro"))
    rows = [[ch.name, "yes" if ch.holds else Doc.bad("no"), ch.method + (f" ({ch.detail})" if ch.detail else "")]
            for ch in a.model.checks if ch.name != "upright equilibrium (q = 0, q' = 0, u = 0)"]
    rows += [[s, "yes" if h else Doc.bad("no"), how] for s, h, how in a.class_k]
    doc.table(["condition", "holds", "how"], rows)
    if a.has_controller:
        doc.p(prose("lyapunov", "class_k", c1=_g(c.c1), delta1=_g(c.delta1), phi=_g(c.kp1 / 2)))
    if a.lyapunov:
        doc.p(prose("lyapunov", "function", planar=not lin.structure.has_differential))
        doc.img("lyapunov.png", "V and V' along the ANPD runs of cases 1 and 2")
        rows = []
        for case, v in a.lyapunov.items():
            s = v["summary"]
            share = f"{100 * s['share_positive']:.1f} %"
            rows.append([case, s["samples"], share,
                         f"{100 * s['share_rising']:.1f} %", _g(s["V_max"]), _g(s["Vdot_max"]),
                         _interval_text(s["intervals"])])
        doc.table(["case", "samples", "V' > 0", "V rising between samples", "max V", "max V'",
                   "when V' > 0"], rows)
        doc.p(_cascade_v_text(a) + " " + prose("lyapunov", "shares"))
    if a.full_actuation:
        _full_actuation_section(doc, a)
    doc.h(3, "What holds and what does not")
    items = [_structure_text(a),
             prose("lyapunov", "semi_definite"),
             _actuation_text(a)]
    if a.lyapunov:
        share = ", ".join(f"case {k}: {100 * v['summary']['share_positive']:.1f} %"
                          for k, v in a.lyapunov.items())
        where = []
        for k, v in a.lyapunov.items():
            s = v["summary"]
            parts = []
            if s["while_accelerating"] is not None:
                parts.append(f"{100 * s['while_accelerating']:.0f} % while the reference accelerates")
            if s["while_disturbed"] is not None:
                parts.append(f"{100 * s['while_disturbed']:.0f} % during the pulse")
            if parts:
                where.append(f"case {k}: " + ", ".join(parts))
        items.append(_cascade_v_text(a) + " So V' > 0 on a share of the simulated samples ("
                     + share + ") is a description of this V along two runs, not a refutation of "
                     "stability, and V' ≤ 0 would not have been a proof."
                     + (" Of those samples, " + "; ".join(where) + "." if where else ""))
    if a.full_actuation:
        items.append(_full_actuation_summary(a.full_actuation))
    if a.has_controller and a.stable.get("anpd_band") is not None:
        s = a.stable["anpd_band"]
        items.append("What does hold is local: inside the threshold band ANPD is exactly linear, so "
                     "Lyapunov's indirect method applies to the upright equilibrium; its linearisation "
                     "(the ANPD band loop above) is "
                     + ("asymptotically stable, so upright is locally exponentially stable for the "
                        "balancing and position states" + (" (not the heading)" if lin.structure.has_differential
                                                            else "") if s["continuous"] and s["discrete"]
                        else Doc.bad("not asymptotically stable")) + ".")
    doc.ul(items)
    if a.evidence:
        from .evidence import evidence_section
        evidence_section(doc, a.evidence)
    return doc


def _structure_text(a: Analysis):
    """What the symbolic checks show, from their outcomes."""
    checks = {c.name: c.holds for c in a.model.checks}
    spd = checks.get("mass matrix symmetric") and checks.get("mass matrix positive definite")
    skew = checks.get("M' - 2C skew-symmetric")
    text = ("M(q) is symmetric positive definite" if spd else
            "M(q) is " + Doc.bad("not shown symmetric positive definite")) + " and M' - 2C is " + (
        "skew-symmetric" if skew else Doc.bad("not skew-symmetric")) + \
        " (the structural properties the proof of Theorem 1 uses)"
    if not a.class_k:
        return text + "; without a controller the class-K conditions of eq. (37) are not checked."
    if all(h for _, h, _ in a.class_k):
        return text + ("; the class-K conditions of eq. (37) hold for the given c1 and δ1, so the "
                       "potential term of (34) is positive definite and radially unbounded.")
    return text + "; the class-K conditions of eq. (37) " + Doc.bad("fail") + " for the given c1 and δ1."


def _actuation(a: Analysis):
    """(coordinates n, inputs m, input matrix rank, pitch row of B zero, gravity on the pitch)."""
    import sympy as sp
    model, lin = a.model, a.lin
    n, m = len(model.spec.q), len(model.spec.u)
    ia = lin.slots[2]
    B = model.input_matrix
    if B is None:
        rank, pitch_row_zero = np.linalg.matrix_rank(lin.B[n:]), bool(np.allclose(lin.B[n + ia], 0))
    else:
        rank, pitch_row_zero = B.rank(), all(sp.simplify(v) == 0 for v in B.row(ia))
    return n, m, int(rank), pitch_row_zero, sp.simplify(model.gravity_vector[ia]) != 0


def _cascade_v_text(a: Analysis):
    """One sentence: whether the paper's V can be a Lyapunov function of the loop the robot runs."""
    n, m, rank, pitch_row_zero, _ = _actuation(a)
    if rank >= n:
        return ("The robot could apply (24), but the cascade it runs is not (24), so (39) is not its "
                "closed loop and the paper's V (34) is not shown to be a Lyapunov function of it.")
    why = ("τ3 = 0: no motor acts on the pitch" if pitch_row_zero else
           "the pitch is driven only through the motors' reaction torque")
    return (f"The paper's V (34) is not a Lyapunov function of the under-actuated cascade ({m} inputs "
            f"for {n} coordinates, {why}), because its premise (39) does not hold for it.")


def _form_text(form):
    """A check's form (ASCII in analysis.json) as the report writes it."""
    for ascii_, text in (("<=", "≤"), ("e'^T", "e'ᵀ"), ("Xi", "Ξ")):
        form = form.replace(ascii_, text)
    return form


def _full_actuation_summary(full):
    """The fully actuated variant's verdict in one sentence (summary and "What holds")."""
    diverged = [k for k, r in full.items() if r["diverged_at"] is not None]
    if diverged:
        return ("(41) on the fully actuated variant could " + Doc.bad("not be checked") + " along case "
                + ", ".join(diverged) + ": the integration diverged even at the finest step.")
    ok = all(r["holds"] for r in full.values())
    worst = max(full.values(), key=lambda r: r["worst_margin"])
    samples = sum(r["samples"] for r in full.values())
    forms = "; ".join(f"case {k}: {_form_text(r['form'])}" for k, r in full.items())
    return ("Where its premise holds, (41) is checked: on the fully actuated variant (one input "
            "per coordinate, so (39) is its closed loop) " + forms + ", "
            + ("**holds** at every one of" if ok else Doc.bad("fails") + " on some of")
            + f" {samples} samples (worst V' minus bound {_g(worst['worst_margin'], 3)}, tolerance "
            f"{_g(worst['tolerance'] * worst['scale'], 3)}).")


def _full_actuation_section(doc, a: Analysis):
    """The fully actuated variant: what it is, and (41) along each case."""
    full, c = a.full_actuation, a.controller
    doc.h(3, "Eq. (41) where it applies: the fully actuated variant")
    tilt = next(iter(full.values()))["initial_tilt"]
    doc.p(prose("lyapunov", "full_actuation", tilt=_g(tilt), kp1=_g(c.kp1), kd1=_g(c.kd1),
                kp2=_g(c.kp2), kd2=_g(c.kd2), tolerance=_g(next(iter(full.values()))["tolerance"])))
    # a generalized force is in J per unit of its coordinate (J/rad, a torque, for an angle)
    names = [(s.name, f"J/{s.unit}" if s.unit else "J per unit") for s in a.model.spec.coordinates]
    rows = []
    for case, r in full.items():
        verdict = ("yes" if r["holds"] else Doc.bad("no")) if r["diverged_at"] is None else \
            Doc.bad("diverged, no verdict") + f" at {r['diverged_at']:.3f} s"
        rows.append([case, _form_text(r["form"]), verdict, f"{r['samples']} ({_g(r['step'], 3)} s)",
                     f"{_g(r['worst_margin'], 3)} at {r['worst_time']:.3f} s",
                     f"{_g(r['max_Vdot'], 3)} at {r['max_Vdot_time']:.3f} s",
                     f"{_g(r['tolerance'] * r['scale'], 3)}", f"{_g(r['V_start'], 3)} → {_g(r['V_end'], 3)}",
                     ", ".join(f"{q} {_g(v, 3)} {unit}" for (q, unit), v in zip(names, r["peak_force"]))])
    doc.table(["case", "checked", "holds", "samples (step)", "worst V' - bound", "max V'", "tolerance",
               "V start → end", "peak |τ| per coordinate"], rows)
    doc.p(prose("lyapunov", "full_actuation_meaning"))


def _actuation_text(a: Analysis):
    """Why (39) is not the robot's closed loop, from the model's input matrix and gravity."""
    n, m, rank, pitch_row_zero, gravity = _actuation(a)
    text = ("The closed loop (39) is the computed-torque law (24) applied to every coordinate, i.e. it "
            f"assumes **full actuation**. This robot has {m} inputs for {n} coordinates (input matrix "
            f"rank {rank})")
    if rank >= n:
        return text + ", so (24) can be applied; the cascade it actually runs still differs from (24)."
    if pitch_row_zero:
        text += ("; τ3 = 0 (ERRATA 9): no motor acts on the pitch, so the pitch row of (24)"
                 + (", which carries the gravity torque G_pitch(q)," if gravity else "")
                 + " cannot be applied")
    else:
        text += ("; the motors act on the pitch only through their reaction torque, tied to the wheel "
                 "torques, so the pitch row of (24) cannot be applied independently (ERRATA 9)")
    return text + (". So (39)-(41) are not the robot's closed loop: the cascade of Fig. 2 that it "
                   "runs moves the pitch reference, saturates it and clamps the torque.")


def _locus_extremes(sweep):
    """The largest Re s and the largest |z| over a locus sweep (analysis.json and the report)."""
    return (max(float(np.max(p.real)) for p in sweep["poles"]),
            max(float(np.max(np.abs(q))) for q in sweep["discrete_poles"]))


def _locus_onset(sweep):
    first = sweep["first_unstable"]
    if first == 0:
        return "already at the band (δ)"
    if sweep["error"] == "all":
        return f"from {100 * sweep['magnitudes'][first]:.0f} % of each error range"
    return f"from |{sweep['error']}| = {_g(sweep['magnitudes'][first])}"


def _tiny(v):
    """A residual: "= value", or "< 1e-9" (rounding noise, whose digits differ by machine)."""
    return "< 1e-9" if v < 1e-9 else f"= {_g(v, 2)}"


def _law_text(a: Analysis, name):
    if name == "lqr":
        d, w = a.lqr, a.weights
        care, gain = d.riccati_residual
        txt = (f"Continuous LQR (python-control `lqr`) on [{', '.join(d.states)}], Q = diag({', '.join(_g(v) for v in np.diag(d.Q))}), "
               f"R = {_g(w.r)}: u_c = -K z with K = [{', '.join(_g(v, 5) for v in d.K.ravel())}]. "
               f"Riccati residual {_tiny(care)}, |K - R⁻¹BᵀP| {_tiny(gain)}.")
        cas = d.cascade
        if cas:
            txt += " As cascade PD gains (SI): " + ", ".join(f"{k} = {_g(v)}" for k, v in cas.items()) + "."
        return txt
    fb = a.feedback[name]
    g = fb.gains
    txt = (f"Linear form from differentiating the {loop_label(loop_law(name))} law (CasADi) at upright: "
           f"u_c = K z with K = [{', '.join(_g(v, 5) for v in fb.K.ravel())}] "
           f"(= kp2·kp1, kp2·kd1, kp2, kd2 in SI when the units are SI); pitch_ref = "
           f"[{', '.join(_g(v, 5) for v in fb.outer.ravel())}] z.")
    if not name.endswith("_band"):
        txt += " Gains: " + ", ".join(f"{k} = {_g(v)}" for k, v in g.items()) + "."
    else:
        bg = band_gains(a.controller)
        txt += (" Inside its band ANPD is exactly linear with gains k δ^(c-1): "
                + ", ".join(f"{k} = {_g(v)}" for k, v in bg.items())
                + f"; its linearisation equals PD's with those gains (max |ΔK| = {_g(a.band_check, 2)})"
                + (" (ANPD's model compensation adds nothing at upright)." if a.band_check < 1e-9 else
                   " (the difference is ANPD's model compensation)."))
    if fb.differential > 1e-12:
        txt += f" It acts on the differential mode too (|d(τl - τr)/dx| = {_g(fb.differential, 3)})."
    return txt



# The locus sweeps' colours; a law's or loop's is every command's (reports.plotting.law_colour).
COLOURS = {"kp1": "tab:red", "kd1": "tab:brown", "kp2": "tab:pink", "kd2": "tab:olive", "joint": "black"}
MARKERS = {"open_loop": "x", "pd": "o", "lqr": "^"}   # a band form "s", another own loop "D"


def _colour(name):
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
        label = "open loop (reduced)" if name == "open_loop" else loop_label(name)
        ax_s.plot(ps.real, ps.imag, _marker(name), color=_colour(name), ms=8, mfc="none", mew=1.6, label=label)
        ax_z.plot(pz.real, pz.imag, _marker(name), color=_colour(name), ms=8, mfc="none", mew=1.6)
    # s-plane window: everything but far-left poles (listed in the title instead).
    left = max(-30.0, float(np.min(shown_s.real)))
    re_hi = max(2.0, float(np.max(shown_s.real)))
    im = max(2.0, float(np.max(np.abs(shown_s[shown_s.real >= left].imag))))
    ax_s.set_xlim(left * 1.05 - 0.5, re_hi * 1.05 + 0.5)
    off = sorted({_pole_text(p, 4) for p in markers_s if p.real < ax_s.get_xlim()[0]})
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
    far = sorted({_pole_text(p, 4) for p in markers_z if abs(p - 1) >= span})
    ax_z.set_title(f"sampled at T = {_g(a.lin.period)} s, near z = 1"
                   + (f" (off chart: {', '.join(far[:3])})" if far else ""), fontsize=9)
    fig.suptitle(f"{a.model.spec.name}: poles on z = [x, v, pitch, pitch_rate]", fontsize=10)
    save(fig, path, tight=True)


def plot_simulations(a: Analysis, path):
    """simulations.png: position and pitch of every law in each simulated case."""
    fig = figure(11, 3.25 * len(a.simulations))
    axes = fig.subplots(len(a.simulations), 2, sharex=True, squeeze=False)
    for row, case in enumerate(a.simulations):
        for law, res in a.simulations[case].items():
            axes[row, 0].plot(res.t, res.x, color=_colour(law), lw=1.2, label=loop_label(law))
            axes[row, 1].plot(res.t, res.pitch, color=_colour(law), lw=1.2, label=loop_label(law))
        any_res = next(iter(a.simulations[case].values()))
        axes[row, 0].plot(any_res.t, any_res.x_ref, "k--", lw=0.8, label="reference")
        axes[row, 0].set_ylabel(f"case {case}: position (m)")
        axes[row, 1].set_ylabel(f"case {case}: pitch (rad)")
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    axes[0, 0].legend(fontsize=8)
    save(fig, path, tight=True)


def plot_lyapunov(a: Analysis, path):
    """lyapunov.png: V and V' along the ANPD runs, V' > 0 shaded."""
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
            for start, end in s["intervals"]:
                ax.axvspan(start, end, color="tab:red", alpha=0.15, lw=0)
        axes[row, 0].set_ylabel(f"case {case}: V")
        axes[row, 1].set_ylabel(f"case {case}: V' (red: V' > 0)")
    axes[0, 0].legend(fontsize=8)
    for ax in axes[-1]:
        ax.set_xlabel("t (s)")
    save(fig, path, tight=True)


def write_report(a: Analysis, folder, command=""):
    """Write analysis.md, analysis.html, analysis.json, linear.json, poles.json and the PNGs."""
    from pathlib import Path
    folder = Path(folder)
    doc = analysis_doc(a, command)
    (folder / "linear.json").write_text(to_json(linear_dict(a)))
    (folder / "poles.json").write_text(to_json(poles_dict(a)))
    (folder / "analysis.json").write_text(to_json(analysis_dict(a)))
    (folder / "analysis.md").write_text(doc.markdown())
    (folder / "analysis.html").write_text(doc.html(f"twsbgen analysis: {a.model.spec.name}"))
    plot_poles(a, folder / "poles.png")
    plot_simulations(a, folder / "simulations.png")
    if a.lyapunov:
        plot_lyapunov(a, folder / "lyapunov.png")
    if a.evidence:
        from .evidence import evidence_dict, plot_roa
        plot_roa(a.evidence, folder / "roa.png")
        (folder / "roa.json").write_text(to_json(evidence_dict(a.evidence)))
