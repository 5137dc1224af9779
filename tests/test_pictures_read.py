"""Issue 30, item 4: pictures that read: the animation (800 px or more, the ground, a view that
follows a robot that runs away) and convergence.png (best and median, the penalties clipped)."""

import math

import numpy as np
import pytest
from PIL import Image

from twsbgen.reports.plotting import law_colour
from twsbgen.result import Result


def _run(x, pitch, law="anpd", period=0.05):
    n = len(x)
    zeros = np.zeros(n)
    return Result(t=np.arange(n) * period, x=np.asarray(x, float), x_ref=zeros + 0.5,
                  pitch=np.asarray(pitch, float), pitch_ref=zeros, torque_left=zeros,
                  torque_right=zeros, disturbance=zeros, fallen=np.abs(pitch) >= 0.8,
                  period=period, fall_limit=0.8, law=law)


def _colour_pixels(rgb, law):
    target = np.array([int(law_colour(law)[i:i + 2], 16) for i in (1, 3, 5)]) if \
        law_colour(law).startswith("#") else None
    if target is None:
        from matplotlib.colors import to_rgb
        target = np.array(to_rgb(law_colour(law))) * 255
    return np.all(np.abs(rgb - target) < 40, axis=-1)


@pytest.mark.slow     # 5 s of frames: the fast tier draws simulate's other pictures
def test_the_animation_is_wide_follows_a_runaway_and_lies_on_the_ground(tmp_path):
    """A robot that runs 20 m away and falls stays in view, drawn as large as at the start,
    in a GIF at least 800 px wide, lying on the ground line, never below it."""
    from twsbgen.reports.simulate import animate
    n = 120
    x = np.linspace(0, 20, n)
    pitch = np.where(np.arange(n) < 80, 0.05, math.pi / 2)
    animate({"anpd": _run(x, pitch)}, tmp_path / "a.gif", 0.05, 0.24)
    gif = Image.open(tmp_path / "a.gif")
    assert gif.size[0] >= 800
    frames = []
    for k in (0, gif.n_frames - 1):
        gif.seek(k)
        frames.append(np.asarray(gif.convert("RGB"), int))
    robot = [_colour_pixels(f, "anpd") for f in frames]
    assert robot[1].sum() > 0.5 * robot[0].sum() > 0          # in view, not shrunk to a dot
    # lines across the axes: its frame (top and bottom) and, between them, the ground
    across = np.flatnonzero((frames[1].sum(axis=-1) < 600).sum(axis=1) > 0.6 * gif.size[0])
    ground = across[(across > across.min() + 1) & (across < across.max() - 1)]
    assert ground.size
    assert np.flatnonzero(robot[1].any(axis=1)).max() <= ground.max()   # nothing below the floor


def test_convergence_shows_the_improvement_past_the_penalties(monkeypatch, tmp_path):
    """The first generation's fall penalties (1e9) do not set the scale: the plot spans a few
    decades above the best J and draws the best and the median."""
    from conftest import EXAMPLES, tune_result
    from twsbgen.reports import plotting, tune as reports_tune
    from twsbgen.spec import load_controller
    drawn = []
    monkeypatch.setattr(plotting, "save", lambda fig, path, **kw: drawn.append(fig))
    result = tune_result(load_controller(EXAMPLES / "anpd_gains.toml"))
    result.history = [(0, 2.0, 5e8, 1e9), (1, 1.0, 3e8, 40.0), (2, 0.5, 1e8, 3.0), (3, 0.2, 2.0, 0.9)]
    reports_tune.convergence_plot(result, tmp_path / "c.png")
    ax = drawn[0].axes[0]
    low, high = ax.get_ylim()
    assert high < 1e5 and low < 0.2
    labels = [line.get_label() for line in ax.get_lines()]
    assert "best J" in labels and any("median" in label for label in labels)
    assert any("off the chart" in label for label in labels)
    rows = reports_tune.history_csv(result).splitlines()
    assert rows[0].endswith(",median_objective") and rows[1] == "0,2.0,500000000.0,1000000000.0"
