"""What `twsbgen analyze` prints: each loop's stability, the Lyapunov and (41) verdicts, and the
region-of-attraction counts and certificates, from an :class:`~twsbgen.analysis.run.Analysis`.

The files analyze writes (analysis.md/.html/.json, linear.json, poles.json, the PNGs) are
:mod:`twsbgen.analysis.report`'s, written with the analysis; the analysis is
:mod:`twsbgen.analysis`, the use case :mod:`twsbgen.app.analyze`, the click shell
:mod:`twsbgen.commands.analyze`.
"""

from __future__ import annotations

from ..laws import LAWS

__all__ = ["summary_lines", "unstable_line"]


def summary_lines(result):
    """The lines of stdout: one per loop (stable or UNSTABLE, continuous and at the control
    period), Lyapunov (34) per case, (41) on the fully actuated variant, and per mapped law
    its outcome counts and certified level set (rad, rad/s)."""
    for name, s in result.stable.items():
        if s is None:
            continue
        verdict = "stable" if s["continuous"] and s["discrete"] else "UNSTABLE"
        if verdict == "stable" and result.shortfalls(name):
            verdict = "stable but fragile"
        elif verdict == "stable":
            verdict = "stable with margins"
        yield (f"  {result.label(name):20s} {verdict} (continuous: {'yes' if s['continuous'] else 'no'}, "
               f"at T = {result.lin.period:g} s: {'yes' if s['discrete'] else 'no'})")
    if result.own is not None:
        from ..analysis.report.sections import own_verdict_text
        yield f"  --require-stable checks {result.own}: {own_verdict_text(result)}"
    else:
        law = result.controller.law
        yield (f"  --require-stable: law {law} {LAWS[law].nonlinear}: no linear verdict; "
               + ("its sampled certificate decides" if result.own_certified is not None
                  else "only its sampled certificate (--roa) can pass it"))
    for case, v in result.lyapunov.items():
        yield (f"  Lyapunov (34) along the cascade, case {case} over {result.duration:g} s: V' > 0 on "
               f"{100 * v['summary']['share_positive']:.1f} % of the samples (a description: "
               "this V is not a Lyapunov function of the under-actuated cascade)")
    for case, c in (result.full_actuation or {}).items():
        verdict = ("no verdict (the run diverged)" if c.get("diverged_at") is not None
                   else "holds" if c["holds"] else "VIOLATED")
        yield (f"  eq. (41) on the fully actuated variant, case {case} over {result.duration:g} s "
               f"({c['form']}): {verdict}, "
               f"worst margin {c['worst_margin']:.3g} over {c['samples']} samples")
    if result.evidence:
        from ..analysis.roa import outcome_counts
        for law, e in result.evidence["laws"].items():
            cert = e["certificate"]
            text = (f"certified level c = {cert.c:.4g}: tilt from rest {cert.tilt_from_rest:.4g} "
                    f"rad, rate at upright {cert.rate_at_upright:.4g} rad/s ({cert.samples} "
                    f"samples, seed {cert.seed})" if cert is not None and cert.certified else
                    "no certificate" + (f" ({e['why']})" if e["why"] else ""))
            counts = ", ".join(f"{k} {v}" for k, v in outcome_counts(e["map"][2]).items())
            yield f"  ROA {result.label(law):20s} {counts}; {text}"


def unstable_line(result) -> str:
    """The stderr line of ``--require-stable`` when the own loop does not pass (analysis.run.
    Analysis.passes): unstable, stable but fragile (the margins it misses), not certified with
    --roa, or a law without a linear form and no certificate."""
    if result.has_controller and result.own is None:
        law = result.controller.law
        why = ("no sampled certificate was found (--roa)" if result.own_certified is False
               else "run analyze --roa for its sampled certificate")
        return (f"twsbgen: law {law} {LAWS[law].nonlinear}, so no linear verdict passes it; {why}")
    from ..analysis.report.sections import own_verdict_text
    which = (f"the {result.controller.law} controller's closed loop ({result.own})"
             if result.has_controller else "the LQR closed loop")
    if not result.own_stable:
        return f"twsbgen: {which} is not stable at upright"
    return (f"twsbgen: {which} does not meet --require-stable ({result.requirement.text()}): "
            f"{own_verdict_text(result)}")
