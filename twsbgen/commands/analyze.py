"""`twsbgen analyze`."""

from __future__ import annotations

from pathlib import Path

import click

from . import ROBOT, controller_option, default_out, out_option


@click.command()
@ROBOT
@controller_option(required=False)
@click.option("--lqr-q", "lqr_q", default=None, metavar="q1,q2,q3,q4[,qi]",
              help="LQR state weights on [x, v, pitch, pitch_rate] (a 5th on the integral of x with "
                   "--lqr-integral; default 100,1,10,0.1).")
@click.option("--lqr-r", "lqr_r", type=float, default=None,
              help="LQR weight on the common wheel command (default 10).")
@click.option("--lqr-integral/--no-lqr-integral", "lqr_integral", default=None,
              help="Add the integral of the position error as an LQR state.")
@click.option("--lqr-weights", "lqr_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="TOML file with q = [...], r = ..., integral = true|false (the options above override it).")
@click.option("--duration", type=float, default=10.0, show_default=True,
              help="Length (s) of the Case 1 and Case 2 simulations.")
@click.option("--require-stable", is_flag=True,
              help="Exit with status 1 when the controller's own closed loop (the LQR's without "
                   "--controller) is not stable at upright.")
@click.option("--roa", is_flag=True,
              help="Also certify each law (a sampled quadratic Lyapunov level set) and map its region "
                   "of attraction over initial pitch x pitch rate: roa.png, roa.json (needs --controller).")
@click.option("--roa-points", default="100,100", show_default=True, metavar="NP,NR",
              help="Grid points along pitch and pitch rate.")
@click.option("--roa-pitch", type=float, default=None, help="Half-range of the initial pitch (rad; default the fall limit).")
@click.option("--roa-rate", type=float, default=5.0, show_default=True, help="Half-range of the initial pitch rate (rad/s).")
@click.option("--roa-duration", type=float, default=20.0, show_default=True, help="Length of each run (s).")
@click.option("--roa-laws", default=None, help="Laws to map, comma-separated: any law of the "
              "registry and lqr [default: pd, npd, anpd, the controller's law, lqr].")
@click.option("--roa-seed", type=int, default=0, show_default=True, help="Seed of the certificate's samples.")
@out_option("Output folder (default: out/<robot name>/analyze/).")
def analyze(robot, controller, lqr_q, lqr_r, lqr_integral, lqr_file, duration, require_stable,
            roa, roa_points, roa_pitch, roa_rate, roa_duration, roa_laws, roa_seed, out):
    """Linearised stability and Lyapunov-condition report for ROBOT.toml.

    Linearises at upright (exact CasADi Jacobians, cross-checked by finite differences), reports
    controllability, the poles of PD, ANPD inside its band, the ANPD locus beyond it and an LQR
    baseline (continuous and at the control period), their margins, simulated metrics of cases
    1 and 2, and the Lyapunov conditions of Theorem 1. Writes OUT/analysis.md (+ .html, .json,
    PNGs), OUT/linear.json and OUT/poles.json. Unstable gains are a finding (shown in red);
    with --require-stable they give exit status 1. See `twsbgen docs analysis`.
    """
    import math
    import shlex
    import sys
    import warnings

    from ..analysis import analyse, load_lqr_weights, parse_weights, write_report
    from ..errors import TwsbError
    from ..model import derive
    from ..reports.folders import output_dir, written_line
    from ..spec import load_controller, load_robot

    if not (math.isfinite(duration) and duration > 0):
        raise TwsbError(f"--duration must be a positive number of seconds, got {duration}")
    options = None
    if roa:
        from ..analysis.evidence import RoaOptions
        if controller is None:
            raise TwsbError("--roa needs --controller (the laws' gains and limits)")
        try:
            points = tuple(int(v) for v in roa_points.split(","))
        except ValueError:
            raise TwsbError(f"--roa-points: expected two whole numbers NP,NR, got '{roa_points}'") from None
        if len(points) != 2:
            raise TwsbError(f"--roa-points: expected two whole numbers NP,NR, got '{roa_points}'")
        options = RoaOptions(points, roa_pitch, roa_rate, roa_duration, roa_seed)
        from ..analysis.evidence import default_roa_laws, roa_laws as known
        if roa_laws is None:
            roa_laws = ",".join(default_roa_laws(load_controller(controller).law))
        laws = tuple(v.strip() for v in roa_laws.split(",") if v.strip())
        for law in laws or ("",):
            if law not in known():
                raise TwsbError(f"--roa-laws: unknown law '{law}' (choose {', '.join(known())})")
    spec = load_robot(robot)
    gains = load_controller(controller) if controller is not None else None
    weights = load_lqr_weights(lqr_file, parse_weights(lqr_q) if lqr_q is not None else None,
                               lqr_r, lqr_integral)
    model = derive(spec)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        result = analyse(model, gains, weights, duration)
        if options is not None:
            from ..analysis.evidence import stability_evidence
            result.evidence = stability_evidence(model, gains, result.lin, result.lqr, options, laws)
    out = default_out(out, spec, "analyze")
    command = ["twsbgen", "analyze", str(robot)]
    if controller is not None:
        command += ["--controller", str(controller)]
    if lqr_file is not None:
        command += ["--lqr-weights", str(lqr_file)]
    if lqr_q is not None:
        command += ["--lqr-q", lqr_q]
    if lqr_r is not None:
        command += ["--lqr-r", f"{lqr_r:g}"]
    if lqr_integral is not None:
        command.append("--lqr-integral" if lqr_integral else "--no-lqr-integral")
    if duration != 10.0:
        command += ["--duration", f"{duration:g}"]
    if roa:
        command += ["--roa", "--roa-points", roa_points, "--roa-rate", f"{roa_rate:g}",
                    "--roa-duration", f"{roa_duration:g}", "--roa-laws", roa_laws,
                    "--roa-seed", str(roa_seed)]
        if roa_pitch is not None:
            command += ["--roa-pitch", f"{roa_pitch:g}"]
    command += ["--out", str(out)]
    with output_dir(out) as tmp:
        write_report(result, tmp, shlex.join(command))

    for name, s in result.stable.items():
        if s is None:
            continue
        verdict = "stable" if s["continuous"] and s["discrete"] else "UNSTABLE"
        click.echo(f"  {name:10s} {verdict} (continuous: {'yes' if s['continuous'] else 'no'}, "
                   f"at T = {result.lin.period:g} s: {'yes' if s['discrete'] else 'no'})")
    for case, v in result.lyapunov.items():
        click.echo(f"  Lyapunov (34) along the cascade, case {case}: V' > 0 on "
                   f"{100 * v['summary']['share_positive']:.1f} % of the samples (a description: "
                   "this V is not a Lyapunov function of the under-actuated cascade)")
    for case, c in (result.full_actuation or {}).items():
        verdict = ("no verdict (the run diverged)" if c.get("diverged_at") is not None
                   else "holds" if c["holds"] else "VIOLATED")
        click.echo(f"  eq. (41) on the fully actuated variant, case {case} ({c['form']}): {verdict}, "
                   f"worst margin {c['worst_margin']:.3g} over {c['samples']} samples")
    if result.evidence:
        from ..analysis.roa import outcome_counts
        for law, e in result.evidence["laws"].items():
            cert = e["certificate"]
            text = (f"certified level c = {cert.c:.4g}: tilt from rest {cert.tilt_from_rest:.4g} rad, "
                    f"rate at upright {cert.rate_at_upright:.4g} rad/s ({cert.samples} samples, seed "
                    f"{cert.seed})" if cert is not None and cert.certified else
                    "no certificate" + (f" ({e['why']})" if e["why"] else ""))
            counts = ", ".join(f"{k} {v}" for k, v in outcome_counts(e["map"][2]).items())
            click.echo(f"  ROA {law:5s} {counts}; {text}")
    click.echo(written_line(out))
    if require_stable and not result.own_stable:
        which = (f"the {result.controller.law} controller's closed loop ({result.own})"
                 if result.has_controller else "the LQR closed loop")
        if result.has_controller and result.own is None:
            click.echo(f"twsbgen: law {result.controller.law} has no linear form analyze checks: "
                       "--require-stable cannot pass it", err=True)
        else:
            click.echo(f"twsbgen: {which} is not stable at upright", err=True)
        # SystemExit, not click's Exit: the CLI runs click with standalone_mode=False, where an
        # Exit is turned into a return value and the status would be lost.
        sys.exit(1)
