"""`twsbgen simulate`."""

from __future__ import annotations

import click

from . import ROBOT, LawName, controller_option, law_names, out_option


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
             pulse, pulse_amplitude, noise_pitch, noise_wheel, seed, integration_step, animation, out):
    """Simulate ROBOT.toml in closed loop with the controller of --controller.

    \b
    Writes OUT/metrics.json (position and angle mse/rmse/mae as in Table 2, max |pitch|, verdict,
    settling time, limit cycle, control effort, fallen, fall time), OUT/trajectory.csv
    (t, x, x_ref, pitch, pitch_ref, torque_left, torque_right, disturbance) and plots like
    Figs. 3-6 (position.png, angle.png, control.png with both wheels' commands, disturbance.png).
    With --compare, one subfolder per law plus OUT/comparison.md and the laws' plots together
    (own panels when one law's excursions dwarf the others').
    """
    from pathlib import Path

    from ..reports.painter import Painter
    painter = Painter()     # first: matplotlib loads in another process while this one works
    from ..reports.simulate import simulate_to_folder

    simulate_to_folder(robot=Path(robot), controller=Path(controller), law=law, case=case,
                       compare=compare, duration=duration, initial_tilt=initial_tilt,
                       reference=reference, distance=distance, pulse=pulse,
                       pulse_amplitude=pulse_amplitude,
                       noise_pitch=noise_pitch, noise_wheel=noise_wheel, seed=seed,
                       integration_step=integration_step, out=out, echo=click.echo,
                       animation=animation,
                       scenario_file=Path(scenario_file) if scenario_file else None,
                       painter=painter)
