"""Free text from input files is data in every target (issue 16, item 1).

Each hostile string is sent through every free-text field (robot and controller file names,
the robot description, parameter, coordinate and input descriptions and units) into every
generated target: C (controller and each board's files), the Python reference, and the
derive/emit commands that run it. No payload may run, change the code, or break its syntax.
"""

import io
import subprocess
import sys
import tokenize

import pytest

from conftest import EXAMPLES, assert_user_error, require_tool, tune_result

# A payload per way out of a comment or a string literal, in C, Python and Make.
HOSTILE = [
    "wheel */ #undef isfinite /* x",
    "wheel \"\"\" + __import__('os').system('touch MARKER') + \"\"\"",
    "wheel ''' ; import os ; os.system('touch MARKER') ; '''",
    "wheel \\",
    "wheel ??/",
    "wheel \u210e \u00e9 \u6587 text",
    "<script>alert(1)</script> | ** [x](y) `z` $x$",
]
# Multi-line text is refused at load time (each field names its key).
MULTILINE = "wheel radius\n    \"zz\": __import__('os').system('touch MARKER'),\n#"


def _robot_text(text):
    source = (EXAMPLES / "paper_sim.toml").read_text()
    quoted = '"' + text.replace("\\", "\\\\").replace('"', '\\"') + '"'
    source = source.replace('description = "TWSB robot of Sec. 4.1 (paper preset)"',
                            f"description = {quoted}")
    source = source.replace('description = "wheel radius"', f"description = {quoted}")
    source = source.replace('description = "gravitational acceleration"', f"description = {quoted}")
    source = source.replace('description = "left wheel angle"', f"description = {quoted}")
    source = source.replace('description = "left motor torque"', f"description = {quoted}")
    return source


@pytest.mark.slow
@pytest.mark.parametrize("text", HOSTILE)
def test_hostile_text_stays_text_in_every_target(tmp_path, text, monkeypatch):
    from twsbgen.boards import BOARDS
    from twsbgen.codegen.render import generate_c, generate_python
    from twsbgen.spec import load_controller, load_robot

    monkeypatch.chdir(tmp_path)
    name = "x\nimport os; os.system('touch MARKER')\n#" if sys.platform != "win32" else "x"
    robot = tmp_path / f"{name}.toml"
    robot.write_text('name = "hostile"\n' + _robot_text(text).replace('name = "paper_sim"\n', ""))
    gains = tmp_path / f"g * ?? {name} ''' \"\"\".toml"   # '/' cannot be in a file name
    gains.write_text((EXAMPLES / "anpd_gains.toml").read_text())
    spec, controller = load_robot(robot), load_controller(gains)
    files = {}
    for name, board in BOARDS.items():
        files.update({f"{name}/{k}": v for k, v in generate_c(spec, controller, board).items()})
    reference = generate_python(spec, controller)["twsb_controller_ref.py"]
    assert not (tmp_path / "MARKER").exists()
    for path, source in files.items():
        if path.endswith((".c", ".h", ".ld", ".ino")):   # payloads only inside comments (an
            # Arduino sketch is C++: its block comments are C's)
            code = _code_lines(source)
            assert "#undef" not in code and "MARKER" not in code and "\u210e" not in code, path
        else:                                # Makefile: only in comment lines
            assert all(line.startswith("#") for line in source.splitlines() if "MARKER" in line)
    tokens = tokenize.generate_tokens(io.StringIO(reference).readline)
    assert all(t.type == tokenize.COMMENT for t in tokens if "MARKER" in t.string)
    namespace = {}
    exec(compile(reference, "twsb_controller_ref.py", "exec"), namespace)
    assert not (tmp_path / "MARKER").exists()
    assert set(namespace["DEFAULT_PARAMS"]) == set(namespace["PARAMETERS"])
    out = namespace["Controller"]().step(dict.fromkeys(namespace["MEASUREMENT"], float("nan")),
                                         dict.fromkeys(namespace["REFERENCE"], 0.0))
    assert out["status"] & namespace["STATUS_INVALID_INPUT"] and out["torque_left"] == 0.0


@pytest.mark.parametrize("text", HOSTILE)
@pytest.mark.parametrize("field", ["parameters.g", "inputs.Ml", "coordinates.phi1"])
def test_hostile_units_are_refused_with_their_key(tmp_path, run_cli, text, field):
    """A unit is read as a unit (twsbgen.units), so no payload can pass through one."""
    old = {"parameters.g": 'unit = "m/s^2"', "inputs.Ml": 'Ml = { unit = "N m"',
           "coordinates.phi1": 'phi1  = { unit = "rad"'}[field]
    quoted = '"' + text[:40].replace("\\", "\\\\").replace('"', '\\"') + '"'
    source = (EXAMPLES / "paper_sim.toml").read_text()
    assert old in source
    robot = tmp_path / "r.toml"
    robot.write_text(source.replace(old, old.rsplit('"', 2)[0].rsplit('"', 1)[0] + quoted, 1))
    status, _, stderr = run_cli("derive", robot, "--out", tmp_path / "out")
    assert_user_error(status, stderr, robot, f"{field}.unit", "unit", tmp_path / "out")


def _code_lines(source):
    """The C source without its comments (what the compiler sees)."""
    out, i = [], 0
    while i < len(source):
        if source.startswith("/*", i):
            i = source.index("*/", i) + 2
        else:
            out.append(source[i])
            i += 1
    return "".join(out)


@pytest.mark.slow
@pytest.mark.parametrize("text", HOSTILE[:2])
def test_hostile_text_gives_the_same_c_code(tmp_path, text):
    """Only comments differ from the plain robot's C: the code the compiler sees is the same,
    and the generated C builds with -Werror."""
    from twsbgen import boards
    from twsbgen.codegen.render import generate_c
    from twsbgen.spec import load_controller, load_robot

    robot = tmp_path / "r.toml"
    robot.write_text(_robot_text(text))
    plain = tmp_path / "p.toml"
    plain.write_text((EXAMPLES / "paper_sim.toml").read_text())
    controller = load_controller(EXAMPLES / "anpd_gains.toml")
    hostile, clean = (generate_c(load_robot(p), controller, boards.get("host")) for p in (robot, plain))
    for name in ("twsb_controller.c", "twsb_controller.h"):
        assert _code_lines(hostile[name]).split() == _code_lines(clean[name]).split()
    gcc = require_tool("gcc")
    for name, source in hostile.items():
        (tmp_path / name).write_text(source)
    subprocess.run([gcc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-c", "twsb_controller.c"],
                   cwd=tmp_path, check=True)


@pytest.mark.parametrize("field", ["description", "parameters.R.description",
                                   "parameters.g.unit", "coordinates.phi1.description",
                                   "inputs.Ml.unit"])
def test_multiline_text_is_refused_with_its_key(tmp_path, run_cli, field):
    source = (EXAMPLES / "paper_sim.toml").read_text()
    bad = '"' + MULTILINE.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    replacements = {
        "description": ('description = "TWSB robot of Sec. 4.1 (paper preset)"', f"description = {bad}"),
        "parameters.R.description": ('description = "wheel radius"', f"description = {bad}"),
        "parameters.g.unit": ('unit = "m/s^2"', f"unit = {bad}"),
        "coordinates.phi1.description": ('description = "left wheel angle"', f"description = {bad}"),
        "inputs.Ml.unit": ('Ml = { unit = "N m"', f"Ml = {{ unit = {bad}"),
    }
    old, new = replacements[field]
    robot = tmp_path / "r.toml"
    robot.write_text(source.replace(old, new))
    out = tmp_path / "out"
    status, _, err = run_cli("emit-py", robot, "--controller", EXAMPLES / "anpd_gains.toml",
                             "--out", out)
    assert_user_error(status, err, robot, field, "single printable line", out)
    assert not (tmp_path / "MARKER").exists()


def test_non_ascii_names_and_expressions_are_refused(tmp_path, run_cli):
    source = (EXAMPLES / "paper_sim.toml").read_text()
    robot = tmp_path / "r.toml"
    robot.write_text(source.replace('h  = { value = 0.12', '"\u210e"  = { value = 0.12'))
    status, _, err = run_cli("derive", robot, "--out", tmp_path / "o1")
    assert_user_error(status, err, robot, "parameters.\\u210e", "not a valid name", tmp_path / "o1")
    robot.write_text(source.replace('"4*Mc*h**2/3"', '"4*Mc*\u210e**2/3"', 1))
    status, _, err = run_cli("derive", robot, "--out", tmp_path / "o2")
    assert status == 2 and "is not allowed (expressions are ASCII)" in err and len(err.strip().splitlines()) == 1


def test_a_file_name_with_a_newline_is_one_error_line(tmp_path, run_cli):
    robot = tmp_path / "x\nimport os\n#.toml"
    robot.write_text("not toml [")
    status, _, err = run_cli("derive", robot, "--out", tmp_path / "o")
    assert status == 2 and len(err.strip().splitlines()) == 1 and "\\n" in err


def test_a_gains_file_name_cannot_inject_toml_keys(tmp_path):
    """tune's gains.toml names its inputs in comments: a newline in a file name stays a comment."""
    from twsbgen.reports.tune import gains_toml
    from twsbgen.spec import load_controller
    source = tmp_path / "g\nkp1 = 1000.0\n#.toml"
    source.write_text((EXAMPLES / "anpd_gains.toml").read_text())
    c = load_controller(source)
    result = tune_result(c)
    out = tmp_path / "tuned.toml"
    out.write_text(gains_toml(result))
    assert load_controller(out).kp1 == c.kp1 != 1000.0


def test_click_usage_errors_are_one_line(run_cli):
    for args in (["simulate"], ["simulate", EXAMPLES / "paper_sim.toml", "--case", "7"], ["bogus"]):
        status, _, err = run_cli(*args)
        assert status == 2 and len(err.strip().splitlines()) == 1 and err.startswith("twsbgen: error:"), err


@pytest.mark.slow
def test_hostile_text_is_literal_in_markdown_and_html(tmp_path, run_cli):
    """model.md and comparison.md show descriptions and file names as text, never markup."""
    text = "<script>alert(1)</script> ![x](http://e/x.png) **b** $x$ | ` -->"
    robot = tmp_path / "r.toml"
    robot.write_text(_robot_text(text))
    status, _, err = run_cli("derive", robot, "--out", tmp_path / "model")
    assert status == 0, err
    md = (tmp_path / "model" / "model.md").read_text()
    assert "<script>" not in md and "![x]" not in md and "**b**" not in md and "$x$" not in md
    assert "&lt;script&gt;" in md
    gains = tmp_path / "g <img src=x> -->.toml"
    gains.write_text((EXAMPLES / "anpd_gains.toml").read_text())
    status, _, err = run_cli("simulate", EXAMPLES / "paper_sim.toml", "--controller", gains,
                             "--compare", "pd,anpd", "--duration", "1", "--out", tmp_path / "sim")
    assert status == 0, err
    comparison = (tmp_path / "sim" / "comparison.md").read_text()
    assert "<img" not in comparison and comparison.count("-->") == comparison.count("<!--")
