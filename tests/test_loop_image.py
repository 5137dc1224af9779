"""Issue 14, item 2: a robot and law simulated before run again without SymPy. robot_summary
gives the description's plain fields from the cache, ClosedLoop.load the closed loop from its
image (the period function's CasADi serialisation); the loaded loop gives the same bits as the
loop built anew, builds its model only when asked, and a corrupt or stale entry is rebuilt."""

import dataclasses
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from conftest import EXAMPLES
from twsbgen import cache
from twsbgen.errors import SpecError
from twsbgen.simulate import ClosedLoop, Scenario
from twsbgen.spec import (EXPRESSION_FIELDS, load_controller, load_robot, robot_summary,
                          with_expressions)

SIGNALS = ("x", "pitch", "pitch_ref", "torque_left", "torque_right", "disturbance")


def _loaded(robot, controller):
    """(the loop built on a miss, the loop loaded from its image on the hit that follows)."""
    built = ClosedLoop.load(robot_summary(robot), controller)
    summary = robot_summary(robot)
    assert not summary.has_expressions
    loaded = ClosedLoop.load(summary, controller)
    assert "model" in built.__dict__ and "model" not in loaded.__dict__
    return built, loaded


def _same_run(a, b):
    for name in SIGNALS:
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert json.dumps(a.metrics, sort_keys=True) == json.dumps(b.metrics, sort_keys=True)


@pytest.mark.slow
@pytest.mark.parametrize("robot, gains", [
    ("paper_sim.toml", "anpd_gains.toml"),           # 3 coordinates, torques, ANPD's compensation
    ("experiment.toml", "experiment_gains.toml"),    # voltage inputs, c1 0.1, c2 0.3
    ("nxtway_gs.toml", "nxtway_gs_gains.toml"),
])
def test_a_loaded_loop_gives_the_bits_of_a_built_one(cache_dir, robot, gains):
    controller = load_controller(EXAMPLES / gains)
    built, loaded = _loaded(EXAMPLES / robot, controller)
    assert np.array_equal(built.control_parameters(), loaded.control_parameters())
    assert loaded.control_names == built.control_names
    assert np.array_equal(built.p0, loaded.p0) and built.command_unit == loaded.command_unit
    scenarios = [Scenario(case="1"), Scenario(case="noise", seed=3)]
    if built.spec.disturbances:
        scenarios.append(Scenario(case="2"))
    for scenario in scenarios:
        _same_run(built.simulate(scenario), loaded.simulate(scenario))
    assert "model" not in loaded.__dict__          # none of it needed the model
    # Other gains are parameters of the same image.
    other = controller.replace(kp1=controller.kp1 * 1.01, torque_limit=controller.torque_limit / 2)
    _same_run(ClosedLoop(built.model, other).simulate(), ClosedLoop.load(robot_summary(
        EXAMPLES / robot), other).simulate())


@pytest.mark.slow
def test_a_loaded_loop_builds_its_model_when_asked(cache_dir, tmp_path):
    robot = tmp_path / "robot.toml"
    robot.write_bytes((EXAMPLES / "paper_sim.toml").read_bytes())
    controller = load_controller(EXAMPLES / "anpd_gains.toml")
    built, loaded = _loaded(robot, controller)
    # gravity_23deg reads the gravity torque from the model: derived (from the model cache) on use
    scenario = Scenario(case="2", pulse="gravity_23deg")
    _same_run(built.simulate(scenario), loaded.simulate(scenario))
    assert "model" in loaded.__dict__ and loaded.law.law == "anpd"
    # A summary of content the file no longer holds is refused where the expressions are needed.
    summary = robot_summary(robot)
    robot.write_text(robot.read_text().replace("name = \"paper_sim\"", "name = \"edited\""))
    with pytest.raises(SpecError, match="changed"):
        with_expressions(summary)


def test_the_summary_is_load_robot_without_expressions(cache_dir, tmp_path):
    whole = load_robot(EXAMPLES / "nxtway_gs.toml")
    assert robot_summary(EXAMPLES / "nxtway_gs.toml").has_expressions      # a miss: load_robot
    summary = robot_summary(EXAMPLES / "nxtway_gs.toml")
    for field in dataclasses.fields(whole):
        expected = None if field.name in EXPRESSION_FIELDS else getattr(whole, field.name)
        assert getattr(summary, field.name) == expected, field.name
    assert summary.structure == whole.structure and summary.command_label == whole.command_label
    # A robot without a name is named after its file: two names of the same bytes, two robots.
    text = (EXAMPLES / "paper_sim.toml").read_text().replace('name = "paper_sim"\n', "")
    for stem in ("first", "second", "first"):
        (tmp_path / f"{stem}.toml").write_text(text)
        assert robot_summary(tmp_path / f"{stem}.toml").name == stem
        assert robot_summary(tmp_path / f"{stem}.toml").path == tmp_path / f"{stem}.toml"
    for bad in (tmp_path, tmp_path / "missing.toml"):     # load_robot's refusals, word for word
        with pytest.raises(SpecError) as summary_error:
            robot_summary(bad)
        with pytest.raises(SpecError) as load_error:
            load_robot(bad)
        assert str(summary_error.value) == str(load_error.value)


@pytest.mark.slow
def test_corrupt_or_stale_images_are_rebuilt(cache_dir, tmp_path):
    robot = tmp_path / "robot.toml"
    text = (EXAMPLES / "paper_sim.toml").read_text()
    robot.write_text(text)
    controller = load_controller(EXAMPLES / "anpd_gains.toml")
    built, _ = _loaded(robot, controller)
    reference = built.simulate()
    for kind in ("loops", "robots"):
        for entry in (cache_dir / kind).iterdir():
            entry.write_bytes(entry.read_bytes()[:-7] + b"garbage")
    again = ClosedLoop.load(robot_summary(robot), controller)
    assert "model" in again.__dict__                       # built: the entries failed their check
    _same_run(again.simulate(), reference)
    assert "model" not in ClosedLoop.load(robot_summary(robot), controller).__dict__  # rewritten
    # A whole entry this code cannot use (its check passes) is not trusted either.
    key = ClosedLoop._image_key(robot_summary(robot), controller)
    good = cache.read_value("loops", key)
    for image in ({"period": "not a function"}, {**good, "control_names": good["control_names"][1:]}):
        cache.write_value("loops", key, image)
        rebuilt = ClosedLoop.load(robot_summary(robot), controller)
        assert "model" in rebuilt.__dict__
        _same_run(rebuilt.simulate(), reference)
    # Another content (a mass 1 % heavier), law, exponent or integration step: another image.
    keys = {ClosedLoop._image_key(robot_summary(robot), controller)}
    for other in (controller.replace(law="pd"), controller.replace(c1=0.6),
                  controller.replace(integration_step=controller.period / 2)):
        keys.add(ClosedLoop._image_key(robot_summary(robot), other))
    robot.write_text(text.replace("Mc = { value = 0.1,", "Mc = { value = 0.101,", 1))
    assert robot.read_text() != text
    heavier = ClosedLoop.load(robot_summary(robot), controller)
    keys.add(ClosedLoop._image_key(robot_summary(robot), controller))
    assert len(keys) == 5
    fresh = ClosedLoop(heavier.model, controller)
    _same_run(heavier.simulate(), fresh.simulate())
    assert not np.array_equal(heavier.simulate().x, reference.x)
    # The same key for other gains, torque limit and fall limit: they are the law's parameters.
    assert ClosedLoop._image_key(robot_summary(robot), controller.replace(
        kp2=controller.kp2 * 2, fall_limit=0.5)) == ClosedLoop._image_key(robot_summary(robot), controller)


PROBE = """
import atexit, sys
atexit.register(lambda: print("sympy imported:", "sympy" in sys.modules, file=sys.stderr))
from twsbgen.cli import main
main(sys.argv[1:])
"""


@pytest.mark.slow
def test_a_second_simulate_imports_no_sympy(cache_dir, tmp_path):
    env = {**os.environ, "TWSBGEN_CACHE_DIR": str(cache_dir)}
    other = tmp_path / "other_gains.toml"
    other.write_text((EXAMPLES / "anpd_gains.toml").read_text().replace("kp1 = 0.1714", "kp1 = 0.175"))
    assert other.read_text() != (EXAMPLES / "anpd_gains.toml").read_text()

    def simulate(out, gains, *flags):
        done = subprocess.run([sys.executable, "-c", PROBE, *flags, "simulate",
                               str(EXAMPLES / "paper_sim.toml"), "--controller", str(gains),
                               "--case", "2", "--out", str(tmp_path / out)],
                              env=env, capture_output=True, text=True, cwd=tmp_path, timeout=600)
        assert done.returncode == 0, done.stderr
        return done.stderr.strip().splitlines()[-1]

    assert simulate("first", EXAMPLES / "anpd_gains.toml") == "sympy imported: True"
    assert simulate("second", EXAMPLES / "anpd_gains.toml") == "sympy imported: False"
    assert simulate("other", other) == "sympy imported: False"
    assert simulate("fresh", other, "--no-cache") == "sympy imported: True"
    for first, second in (("first", "second"), ("other", "fresh")):
        names = sorted(p.name for p in (tmp_path / first).iterdir())
        assert names == sorted(p.name for p in (tmp_path / second).iterdir())
        assert "disturbance.png" in names
        for name in names:
            assert (tmp_path / first / name).read_bytes() == (tmp_path / second / name).read_bytes(), name
    assert (tmp_path / "other" / "metrics.json").read_bytes() != (tmp_path / "first" / "metrics.json").read_bytes()
