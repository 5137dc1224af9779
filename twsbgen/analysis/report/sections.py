"""The analysis report (analysis.md and .html): its sections, as a reports.document.Doc.

:func:`analysis_doc` builds the report: summary, linearisation, controllability, poles and the
ANPD locus, margins, simulated metrics, the Lyapunov conditions of Theorem 1 and what holds.
Its long fixed prose (the paper commentary) is in templates/reports/analysis_<section>.j2, one
Jinja macro per paragraph (:func:`prose`), while the sentences built from the numbers stay here.
"""

from __future__ import annotations

import functools

import numpy as np

from ...laws import LAWS
from ...model import EQUILIBRIUM
from ...reports.document import Doc
from ...reports.document import table_number as _g
from ...units import effort_unit
from ..feedback import band_gains, cascade_form
from ..linear import COMMON_INPUT, REDUCED_STATES
from ..poles import pole_table, pole_text, stability_figure
from ..run import LOCUS_HORIZON, Analysis, loop_label, loop_law
from .data import header, locus_extremes

__all__ = ["prose", "analysis_doc", "own_verdict_text"]


def own_verdict_text(a: Analysis, bad=lambda text: text):
    """The own loop's verdict in words: "stable with margins (...)", "stable but fragile: ...",
    "UNSTABLE (...)" (``bad`` marks the last two), with --roa's certificate when it decides."""
    f = a.figures[a.own]["wheel command"]
    short = a.shortfalls(a.own)
    if not f["stable"] or not a.own_stable:
        text = bad("UNSTABLE") + f" (max |z| {f['radius']:.6g})"
    elif short:
        text = bad("stable but fragile") + ": " + "; ".join(short)
    else:
        text = (f"stable with margins (loop gain x{f['k_min']:.3g} to x{f['k_max']:.3g}, phase "
                f"{f['phase_deg']:.3g} deg, delay {f['delay_periods']:.3g} periods, slowest tau "
                f"{f['time_constant']:.3g} s)")
    if a.own_certified is False:
        text += "; " + bad("no sampled certificate") + " (--roa)"
    return text


@functools.lru_cache(maxsize=None)
def _environment():
    """The report's Jinja environment on templates/ (the folder codegen.render finds)."""
    import jinja2

    from ...resources import template_loader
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



def _pole_rows(poles, period=None):
    """Rows (pole, [|z|], wn, zeta) with each conjugate pair once."""
    rows = []
    for r in pole_table(poles, period):
        if r["im"] < -1e-12:
            continue
        row = [pole_text(complex(r["re"], r["im"]))]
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
    for line in header(a, "analysis report"):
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
        items.append(f"**{a.label(name)}** closed loop at upright: continuous {_verdict(s['continuous'])} "
                     f"(max Re s = {_g(stability_figure(cp))} 1/s), sampled at T {_verdict(s['discrete'])} "
                     f"(max |z| = {_g(stability_figure(dp, True), 6)})")
    if a.has_controller and a.own is None:
        items.append(f"The controller's law is **{c.law}**; it {LAWS[c.law].nonlinear}, so no "
                     "linear verdict or margins are its own: `--require-stable` passes it only on "
                     "its sampled certificate (`--roa`), and its simulations below are the evidence.")
    elif a.has_controller:
        items.append(f"The controller's law is **{c.law}**; its own loop is **{a.label(a.own)}** "
                     f"(`--require-stable` checks it): {own_verdict_text(a, Doc.bad)}.")
    else:
        items.append(f"Without a controller `--require-stable` checks the LQR loop: "
                     f"{own_verdict_text(a, Doc.bad)}.")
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
                 + ("The heading (differential wheel mode) is held by each law's heading loop, "
                    "not by the LQR designed here."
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
    trim = a.model.trim
    fd_A, fd_B = lin.finite_difference_error
    if trim.upright:
        doc.h(2, "Linearisation at upright")
        at = "x = 0, u = 0, ξ = 0"
    else:   # a robot that rests leaning: the operating point is its trim
        doc.h(2, "Linearisation at the trim")
        held = ", ".join(_g(v, 6) for v in trim.inputs)
        at = (f"the trim (the rest state near upright: pitch {_g(trim.pitch, 6)} rad, holding "
              f"inputs [{held}] {a.model.spec.command_unit}, every law regulating about it), "
              "ξ = 0, x and u the deviations from it,")
    doc.p(f"x' = A x + B u at {at} from the exact CasADi Jacobians of the derived "
          f"model; state x = [{', '.join(lin.state_names)}], input u = [{', '.join(lin.input_names)}]. "
          f"Cross-check against python-control's finite-difference `linearize` (forward differences, "
          f"step 1e-6): max |A - A_fd| = {_g(fd_A, 3)}, max |B - B_fd| = {_g(fd_B, 3)}.")
    doc.p("A =")
    _matrix_table(doc, lin.A, lin.state_names, lin.state_names)
    doc.p("B =")
    _matrix_table(doc, lin.B, lin.state_names, lin.input_names)
    doc.p(prose("linearisation", "reduced_state", residual=_g(lin.reduction_residual, 3),
                unit=Doc.literal(a.model.spec.command_unit), one_input=lin.structure.inputs == 1))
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
        doc.h(3, f"{a.label(name)} closed loop")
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
        doc.p(prose("locus", "intro", duration=_g(LOCUS_HORIZON)))
        rows = []
        for name, sweep in a.locus.items():
            first = sweep["first_unstable"]
            worst, radius = locus_extremes(sweep)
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
            rows.append([a.label(name), m["loop"], "T" if m["discrete"] else "cont.", gain, pm,
                         f"{_g(dk['alpha'], 3)}: {_g(dk['gain_interval'][0], 3)}-{_g(dk['gain_interval'][1], 3)}, "
                         f"±{_g(dk['pm_deg'], 3)}°",
                         f"{ny['Z']}" if ny["Z"] == 0 else Doc.bad(str(ny["Z"]))])
    doc.table(["law", "loop", "time", "gain margin (eigenvalues, low / high)", "phase margin (grid)",
               "disk: α, gains, phase", "Nyquist Z"], rows)
    doc.p(prose("margins", "break_points"))
    doc.p(prose("margins", "requirement", text=a.requirement.text(), period=_g(a.lin.period)))
    rows = []
    for name, points in (a.figures or {}).items():
        for point, f in points.items():
            short = a.requirement.shortfalls(f) if point == "wheel command" else None
            verdict = ("—" if short is None else "stable with margins" if not short
                       else Doc.bad("unstable") if not f["stable"] else Doc.bad("fragile"))
            rows.append([a.label(name), point, f"x{_g(f['k_min'], 3)} to x{_g(f['k_max'], 3)}",
                         f"{_g(f['phase_deg'], 3)}°", _g(f["delay_periods"], 3),
                         _g(f["radius_delayed"], 6), _g(f["time_constant"], 3),
                         _g(f["damping"], 2), verdict])
    doc.table(["law", "broken at", "stable loop gains", "phase margin", "delay margin (periods)",
               "max |z|, one period late", "slowest τ (s)", "its damping", "verdict"], rows)

    # -- simulations
    doc.h(2, "Simulated metrics")
    doc.p(prose("simulations", "intro", duration=_g(a.duration)))
    doc.img("simulations.png", "position and pitch of each law in cases 1 and 2")
    rows = []
    from ...simulate.metrics import printed_figures     # to the digits that reproduce
    for case, per_law in a.metrics.items():
        for law, m in per_law.items():
            f = printed_figures(m)
            rows.append([case, a.label(law), f["position.rmse"], f["position.mae"],
                         f["angle.rmse"], f["angle.mae"], f["max_abs_pitch"],
                         _g(m["settling_time"]), f["control_effort"],
                         Doc.bad("fell") if m["fallen"] else "no", f["digits"]])
    doc.table(["case", "law", "position RMSE (m)", "position MAE (m)", "angle RMSE (rad)",
               "angle MAE (rad)", "max |pitch| (rad)", "settling (s)",
               f"effort ({effort_unit(a.model.spec.command_unit).replace('^2', '²')})", "fallen",
               "reproducible digits"], rows)

    # -- Lyapunov
    doc.h(2, "Lyapunov conditions of Theorem 1")
    doc.p(prose("lyapunov", "intro"))
    rows = [[ch.name, "yes" if ch.holds else Doc.bad("no"), ch.method + (f" ({ch.detail})" if ch.detail else "")]
            for ch in a.model.checks if ch.name != EQUILIBRIUM]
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
        from ..evidence import evidence_section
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


def _on_inputs(a: Analysis, K, sign=""):
    """A gain on u_c as the gain on the robot's declared inputs (u = S u_c), with their names
    and unit: "on the inputs: vl = vr = -[...] z (V)"."""
    rows = a.lin.S @ np.atleast_2d(K)
    spec = a.model.spec
    names = [i.name for i in spec.inputs]
    text = lambda row: f"{sign}[{', '.join(_g(v, 5) for v in row)}] z"
    if all(np.array_equal(r, rows[0]) for r in rows):
        return f"on the robot's inputs, {' = '.join(names)} = {text(rows[0])} ({spec.command_unit})"
    return ("on the robot's inputs, " + ", ".join(f"{n} = {text(r)}" for n, r in zip(names, rows))
            + f" ({spec.command_unit})")


def _law_text(a: Analysis, name):
    if name == "lqr":
        d, w = a.lqr, a.weights
        care, gain = d.riccati_residual
        txt = (f"Continuous LQR (python-control `lqr`) on [{', '.join(d.states)}], Q = diag({', '.join(_g(v) for v in np.diag(d.Q))}), "
               f"r = {_g(w.r)} on the robot's inputs (their sum): u_c = -K z with K = "
               f"[{', '.join(_g(v, 5) for v in d.K.ravel())}], {_on_inputs(a, d.K, '-')}. "
               f"Riccati residual {_tiny(care)}, |K - R⁻¹BᵀP| {_tiny(gain)}.")
        cas = d.cascade
        if cas:
            txt += " As cascade PD gains (SI): " + ", ".join(f"{k} = {_g(v)}" for k, v in cas.items()) + "."
        comp = a.compensation
        band = None if comp is None or d.integral or np.max(np.abs(comp)) < 1e-9 else cascade_form(-d.K[0, :4] - comp)
        if band:    # ANPD adds its model terms to these: its band must make up only the rest
            txt += (" ANPD's model compensation adds u_c = [" + ", ".join(_g(v, 4) for v in comp)
                    + "] z at upright, so its band gains that give this design are: "
                    + ", ".join(f"{k} = {_g(v)}" for k, v in band.items()) + ".")
        return txt
    fb = a.feedback[name]
    g = fb.gains
    txt = (f"Linear form from differentiating the {loop_label(loop_law(name))} law (CasADi) at upright: "
           f"u_c = K z with K = [{', '.join(_g(v, 5) for v in fb.K.ravel())}] "
           f"(= kp2·kp1, kp2·kd1, kp2, kd2 in SI when the units are SI), {_on_inputs(a, fb.K)}; pitch_ref = "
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
