"""`twsbgen analyze`: the click shell over :func:`twsbgen.app.analyze.analyze`, and the command
line its report prints (:func:`command_line`)."""

from __future__ import annotations

import shlex
from pathlib import Path

import click

from . import ROBOT, controller_option, default_out, out_option

__all__ = ["parse_points", "command_line", "analyze"]


def parse_points(text):
    """--roa-points' value: 'NP,NR' -> (NP, NR); TwsbError on anything else."""
    from ..errors import TwsbError
    try:
        points = tuple(int(v) for v in text.split(","))
    except ValueError:
        points = ()
    if len(points) != 2:
        raise TwsbError(f"--roa-points: expected two whole numbers NP,NR, got '{text}'")
    return points


def command_line(robot, out, controller=None, lqr_file=None, lqr_q=None, lqr_r=None,
                 lqr_integral=None, duration=10.0, roa=None, require_margins=None):
    """The `twsbgen analyze` line that reproduces a run, as its options were given (``roa``:
    (points text, rate, duration, laws text, seed, pitch) with --roa; ``require_margins``: the
    --require-margins text, which the report's verdict follows)."""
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
    if roa is not None:
        points, rate, length, laws, seed, pitch = roa
        command += ["--roa", "--roa-points", points, "--roa-rate", f"{rate:g}",
                    "--roa-duration", f"{length:g}", "--roa-laws", laws, "--roa-seed", str(seed)]
        if pitch is not None:
            command += ["--roa-pitch", f"{pitch:g}"]
    if require_margins is not None:
        command += ["--require-margins", require_margins]
    return shlex.join(command + ["--out", str(out)])


@click.command()
@ROBOT
@controller_option(required=False)
@click.option("--lqr-q", "lqr_q", default=None, metavar="q1,q2,q3,q4[,qi]",
              help="LQR state weights on [x, v, pitch, pitch_rate] (a 5th on the integral of x with "
                   "--lqr-integral; default 100,1,10,0.1).")
@click.option("--lqr-r", "lqr_r", type=float, default=None,
              help="LQR weight on the robot's own inputs, their sum (default 10).")
@click.option("--lqr-integral/--no-lqr-integral", "lqr_integral", default=None,
              help="Add the integral of the position error as an LQR state.")
@click.option("--lqr-weights", "lqr_file", type=click.Path(dir_okay=False, path_type=Path), default=None,
              help="TOML file with q = [...], r = ..., integral = true|false (the options above override it).")
@click.option("--duration", type=float, default=10.0, show_default=True,
              help="Length (s) of the Case 1 and Case 2 simulations.")
@click.option("--require-stable", is_flag=True,
              help="Exit with status 1 unless the controller's own loop (the LQR's without --controller) "
                   "is stable at upright with the margins of --require-margins, broken at the wheel "
                   "command at the control period. NPD and PID (no linear form) pass only on their "
                   "--roa certificate; with --roa the own law must be certified.")
@click.option("--require-margins", "require_margins", default=None,
              metavar="gain=LO:HI,phase=DEG,delay=PERIODS,tau=S",
              help="The margins --require-stable asks: loop-gain range, phase margin (deg), delay "
                   "margin (periods), slowest time constant (s) [default: gain=0.5:2,phase=30,delay=1,tau=0.5].")
@click.option("--roa", is_flag=True,
              help="Also certify each law (a sampled quadratic Lyapunov level set) and map its region "
                   "of attraction over initial pitch x pitch rate: roa.png, roa.json (needs --controller).")
@click.option("--roa-points", default="100,100", show_default=True, metavar="NP,NR",
              help="Grid points along pitch and pitch rate.")
@click.option("--roa-pitch", type=float, default=None, help="Half-range of the initial pitch (rad; default the fall limit).")
@click.option("--roa-rate", type=float, default=5.0, show_default=True, help="Half-range of the initial pitch rate (rad/s).")
@click.option("--roa-duration", type=float, default=20.0, show_default=True, help="Length of each run (s).")
@click.option("--roa-laws", default=None, help="Laws to map, comma-separated: any law of the "
              "registry (the lqr law as lqr_cascade) and lqr, the state-feedback LQR "
              "[default: pd, npd, anpd, the controller's law, lqr].")
@click.option("--roa-seed", type=int, default=0, show_default=True, help="Seed of the certificate's samples.")
@out_option("Output folder (default: out/<robot name>/analyze/).")
def analyze(robot, controller, lqr_q, lqr_r, lqr_integral, lqr_file, duration, require_stable,
            require_margins, roa, roa_points, roa_pitch, roa_rate, roa_duration, roa_laws, roa_seed, out):
    """Linearised stability and Lyapunov-condition report for ROBOT.toml.

    Linearises at upright (exact CasADi Jacobians), reports controllability, the poles and
    margins of each law's linear form and an LQR baseline, the ANPD locus beyond its band, cases
    1 and 2 simulated and the Lyapunov conditions of Theorem 1: OUT/analysis.md (+ .html, .json,
    PNGs), linear.json, poles.json. Unstable or fragile gains are a finding (shown in red); with
    --require-stable, exit status 1. See `twsbgen docs analysis`.
    """
    import sys

    from ..analysis.evidence import RoaOptions, default_roa_laws
    from ..analysis.lqr import load_lqr_weights, parse_weights
    from ..app.analyze import AnalyzeOptions, analyze as run
    from ..reports.analyze import summary_lines, unstable_line
    from ..reports.folders import written_line
    from ..spec import load_controller, load_robot

    spec = load_robot(robot)
    gains = load_controller(controller) if controller is not None else None
    weights = load_lqr_weights(lqr_file, parse_weights(lqr_q) if lqr_q is not None else None,
                               lqr_r, lqr_integral)
    grid = RoaOptions(parse_points(roa_points), roa_pitch, roa_rate, roa_duration,
                      roa_seed) if roa else None
    if roa and roa_laws is None and gains is not None:
        roa_laws = ",".join(default_roa_laws(gains.law))
    laws = (tuple(v.strip() for v in roa_laws.split(",") if v.strip())
            if roa and roa_laws is not None else None)
    out = default_out(out, spec, "analyze")
    command = command_line(robot, out, controller, lqr_file, lqr_q, lqr_r, lqr_integral, duration,
                           (roa_points, roa_rate, roa_duration, roa_laws or "", roa_seed,
                            roa_pitch) if roa else None, require_margins)
    result = run(spec, gains, AnalyzeOptions(duration, weights, grid, laws, command, require_margins), out)
    click.echo("\n".join([*summary_lines(result), written_line(out)]))
    if require_stable and not result.passes:
        click.echo(unstable_line(result), err=True)
        sys.exit(1)   # not click's Exit: with standalone_mode=False it would lose the status
