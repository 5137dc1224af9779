"""Pictures and output listings (issue 15, items 6 and 7): the animation, readable comparison
plots, one colour per law, every written file listed, the default out/<robot>/<command>/."""

from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from conftest import EXAMPLES
from twsbgen.reports.folders import written

pytestmark = pytest.mark.slow   # both tests run whole commands with plots (20 s)


def _listed(stdout, folder):
    line = next(l for l in stdout.splitlines() if l.startswith("wrote "))
    names = written(folder)
    on_disk = sorted(str(p.relative_to(folder)) for p in Path(folder).rglob("*")
                     if p.is_file() and not p.name.startswith(".twsbgen"))
    assert names == on_disk
    assert line.startswith(f"wrote {len(names)} file{'' if len(names) == 1 else 's'} to {folder}")
    return line


def test_simulate_animates_and_lists_every_file(run_cli, tmp_path):
    out = tmp_path / "sim"
    # the ANPD gains tuned on Table 1's objective alone (before issue 25): NPD's commands with
    # them dwarf PD's, which the control plot's own panels are for
    gains = tmp_path / "table1_anpd.toml"
    text = (EXAMPLES / "anpd_gains.toml").read_text()
    for key, value in (("kp1", 0.799589), ("kd1", 0.0574769), ("kp2", 15.53), ("kd2", 0.910329),
                       ("c2", 1.1)):
        text = "\n".join(f"{key} = {value}" if line.split(" = ")[0] == key else line
                         for line in text.splitlines()) + "\n"
    gains.write_text(text)
    status, stdout, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller",
                                  gains, "--case", "2", "--pulse", "gravity_23deg",
                                  "--duration", "4",
                                  "--compare", "pd,npd,anpd", "--animate", "--out", out)
    assert status == 0, err
    line = _listed(stdout, out)
    for name in ("animation.gif", "position.png", "angle.png", "control.png", "disturbance.png",
                 "comparison.md"):
        assert name in line
    gif = Image.open(out / "animation.gif")
    assert gif.format == "GIF" and gif.n_frames > 10
    # The pulse acts around 3 s: a frame then shows the red arrow, one at the start does not.
    def red(frame):
        gif.seek(frame)
        rgb = np.asarray(gif.convert("RGB"), int)
        return int(np.sum((rgb[..., 0] > 180) & (rgb[..., 1] < 80) & (rgb[..., 2] < 80)))
    period = 4.0 / gif.n_frames
    assert red(0) == 0 and red(int(3.0 / period)) > 20
    # NPD's commands dwarf PD's in this run: control.png gives each law its own panel.
    assert Image.open(out / "control.png").size[1] > 1.5 * Image.open(out / "pd" / "control.png").size[1]


def test_plots_use_one_colour_per_law_everywhere():
    from twsbgen.analysis.report import plots
    from twsbgen.laws import LAWS
    from twsbgen.reports.plotting import law_colour
    for law, record in LAWS.items():      # analyze's plots, simulate's and a band form alike
        # analyze keys the lqr law's loop lqr_cascade: its "lqr" is the LQR state feedback
        key = "lqr_cascade" if law == "lqr" else law
        assert plots._colour(key) == law_colour(law) == law_colour(f"{law}_band") == record.colour
    # every law and analyze's other loops (its LQR state feedback, the open loop) apart
    colours = [law_colour(law) for law in LAWS] + [plots._colour(plots.STATE_FEEDBACK),
                                                   plots._colour("open_loop")]
    assert len(set(colours)) == len(colours)


def test_default_output_folders_are_out_robot_command(run_cli, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    robot, gains = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"
    for args, folder in ((("derive", robot), "derive"),
                         (("emit-c", robot, "--controller", gains, "--board", "host"), "emit-c/host"),
                         (("emit-py", robot, "--controller", gains), "emit-py"),
                         (("simulate", robot, "--controller", gains, "--duration", "0.5"), "simulate")):
        status, stdout, err = run_cli(*args)
        assert status == 0, err
        _listed(stdout, Path("out") / "paper_sim" / folder)
    from twsbgen.commands import default_out
    from twsbgen.spec import load_robot
    spec = load_robot(robot)
    for command in ("tune", "analyze", "robustness"):
        assert default_out(None, spec, command) == Path("out") / "paper_sim" / command
