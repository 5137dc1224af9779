"""`twsbgen simulate`: the click shell over :func:`twsbgen.app.simulate.simulate`, and the syntax
of ``--compare`` (:func:`parse_compare`)."""

from __future__ import annotations

from pathlib import Path

import click

from . import ROBOT, LawName, Parsed, controller_option, default_out, law_names, out_option

__all__ = ["parse_compare", "simulate"]


def parse_compare(text):
    """--compare's value -> ({law: gain file or None}, optimal): 'pd,npd' runs each law on
    --controller's gains (None), 'pd=a.toml,anpd=b.toml' each law on its own file; 'optimal'
    among them asks for the bound. Lower case, the first mention of a law wins; TwsbError on
    an unknown law, a law without its file, or 'optimal' alone."""
    from ..errors import TwsbError
    from ..laws import LAWS
    from ..reports.bound import OPTIMAL

    items = [w.strip() for w in text.split(",")]
    laws = [w for w in items if w.lower() != OPTIMAL]
    optimal = len(laws) != len(items)
    if optimal and not any(laws):
        raise TwsbError("--compare optimal needs at least one law to compare with it "
                        "(e.g. pd,anpd,optimal)")
    text = ",".join(laws) if optimal else text
    files = {}
    for item in (w.strip() for w in text.split(",")):
        if not item:
            continue
        name, sep, path = item.partition("=")
        name = name.strip().lower()
        if name not in LAWS:
            raise TwsbError(f"--compare: unknown law '{name}' (choose from {', '.join(LAWS)})")
        if sep and not path.strip():
            raise TwsbError(f"--compare: '{item}' names no gain file (LAW=FILE.toml)")
        files.setdefault(name, Path(path.strip()) if sep else None)
    if not files:
        raise TwsbError(f"--compare: unknown law '{text}' (choose from {', '.join(LAWS)})")
    return files, optimal


def _amplitudes(text):
    from ..app.simulate import AmplitudeRange
    return AmplitudeRange.parse(text)


@click.command()
@ROBOT
@controller_option()
@click.option("--law", type=LawName(), default=None,
              help=f"Override the controller file's law ({law_names()}).")
@click.option("--case", "case", type=click.Choice(["1", "2", "noise"]), default="1", show_default=True,
              help="1: no external force; 2: the pitch pulse at 3 s (ERRATA 6); noise: case 1 "
                   "with seeded Gaussian noise on the measured pitch and wheel angles.")
@click.option("--scenario", "scenario_file", type=click.Path(dir_okay=False), default=None,
              metavar="FILE", help="A scenario file (TOML: horizon, reference profile, disturbance, "
              "initial pitch, noise; docs/scenarios.md) instead of --case and the options below.")
@click.option("--compare", default=None, metavar="LAWS",
              help=f"Run several laws on the same scenario ({law_names()}): pd,npd,anpd (each on --controller's "
                   "gains) or pd=FILE.toml,anpd=FILE.toml (each on its own gain file); writes "
                   "comparison.md. Adding optimal (e.g. pd,npd,anpd,optimal) also solves the "
                   "scenario as an optimal-control problem under --controller's limits (as "
                   "`twsbgen bound`; cases 1 and 2 only) and adds its row, the bound, with each "
                   "law's distance from it, and OUT/bound.json.")
@click.option("--duration", type=float, default=10.0, show_default=True, help="Simulated time (s).")
@click.option("--initial-tilt", type=float, default=0.0, show_default=True, help="Initial pitch (rad).")
@click.option("--reference", type=click.Choice(["profile", "step", "none"]), default="profile",
              show_default=True, help="Position reference: the jerk-limited move of Sec. 4.2, a step, or hold 0.")
@click.option("--distance", type=float, default=0.5, show_default=True, help="Length of the move (m).")
@click.option("--pulse", type=click.Choice(["printed", "gravity_23deg"]), default="printed",
              show_default=True,
              help="Case 2's pulse: printed is 23 pi/180 = 0.4014 on the pitch disturbance input "
                   "(N m on paper_sim); gravity_23deg is a reading, the gravity torque at 23 deg.")
@click.option("--pulse-amplitude", type=float, default=None,
              help="Case 2 pulse amplitude in the disturbance input's unit (replaces --pulse's).")
@click.option("--sweep-pulse", type=Parsed(_amplitudes, "A0:A1:N"), default=None,
              help="Case 2: also run each law on N pulse amplitudes from A0 to A1 (the "
                   "disturbance's unit) and write OUT/pulse_sweep.md and .png: settling time and "
                   "verdict against amplitude, beside each pulse's causal bound.")
@click.option("--noise-pitch", type=float, default=0.002, show_default=True, help="Noise s.d. on pitch (rad).")
@click.option("--noise-wheel", type=float, default=0.002, show_default=True, help="Noise s.d. on wheel angles (rad).")
@click.option("--seed", type=int, default=0, show_default=True, help="Seed of the noise.")
@click.option("--dt", "integration_step", type=float, default=None,
              help="Plant RK4 step (s); the control period must be a whole number of them.")
@click.option("--animate", "animation", is_flag=True,
              help="Also write OUT/animation.gif: the robot (wheels, body, the external force while "
                   "it acts), one row per law.")
@out_option("Output folder (default: out/<robot name>/simulate/).")
def simulate(robot, controller, law, case, scenario_file, compare, duration, initial_tilt, reference, distance,
             pulse, pulse_amplitude, sweep_pulse, noise_pitch, noise_wheel, seed, integration_step, animation, out):
    """Simulate ROBOT.toml in closed loop with the controller of --controller.

    \b
    Writes OUT/metrics.json (position and angle mse/rmse/mae as in Table 2, max |pitch|, verdict,
    settling time, limit cycle, control effort, fallen, fall time), OUT/trajectory.csv
    (t, x, x_ref, pitch, pitch_ref, torque_left, torque_right, disturbance) and plots like
    Figs. 3-6 (position.png, angle.png, control.png with both wheels' commands, disturbance.png).
    With --compare, one subfolder per law plus OUT/comparison.md and the laws' plots together
    (own panels when one law's excursions dwarf the others').
    """
    from ..reports.painter import Painter
    with Painter() as painter:  # first: matplotlib loads in another process while this one works
        from ..app.simulate import SimulateOptions, law_controllers, simulate as run
        from ..reports.folders import written_line
        from ..reports.simulate import summary_lines
        from ..scenarios import preset
        from ..spec import load_controller, robot_summary

        spec = robot_summary(robot)     # a robot run before loads without SymPy
        ctrl = load_controller(controller, integration_step=integration_step)
        files, optimal = parse_compare(compare) if compare else ({law or ctrl.law: None}, False)
        controllers = law_controllers(ctrl, files, integration_step)
        scenario = Path(scenario_file) if scenario_file else preset(
            case, duration=duration, initial_tilt=initial_tilt, reference=reference,
            distance=distance, pulse=pulse, pulse_amplitude=pulse_amplitude,
            noise_pitch=noise_pitch, noise_wheel=noise_wheel, seed=seed).validate()
        out = default_out(out, spec, "simulate")
        result = run(spec, controllers, scenario, SimulateOptions(optimal, ctrl, animation, sweep_pulse), out,
                     painter=painter)
    for line in summary_lines(result):
        click.echo(line)
    click.echo(written_line(out))
