"""docs/architecture.md's recipes followed literally: a target language (in the test's own
files) and a controller field (on a copy of the tree); a law is tests/test_laws.py's and a board
family tests/test_board_registry.py's. Each recipe's steps are the comments of its test; no test
edits a file of the checkout."""

from pathlib import Path

import numpy as np
import pytest

import harness as verify
from twsbgen.codegen import render, targets
from twsbgen.codegen.printers import Float32PythonPrinter
from twsbgen.laws import LAWS
from twsbgen.spec import load_controller, load_robot

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

# -- How to add a target language ---------------------------------------------------------

# Step 1: a printer, a subclass that changes the leaves. This one prints plain Python floats
# and the math module (a MicroPython board, say): double precision, so it agrees with the
# float32 reference to rounding, not bit for bit.
MATH = {"sin": "math.sin", "cos": "math.cos", "tan": "math.tan", "exp": "math.exp",
        "log": "math.log", "Abs": "abs"}


class PlainPythonPrinter(Float32PythonPrinter):
    multiply_add = False     # a*b + c as it is: no compiler contracts Python floats

    def _literal(self, value):
        return repr(float(value))

    def _function_name(self, sympy_name):
        return MATH[sympy_name]

    def _function_name_sqrt(self):
        return "math.sqrt"

    def _function_name_pow(self):
        return "math.pow"


# Step 3: its templates, which receive the same context keys as the C and Python ones.
TEMPLATE = '''{{ header_comment }}
"""{{ law_title }} for the robot {{ robot_name }}, in plain Python floats."""

import math

MEASUREMENT = {{ measurement_tuple }}
REFERENCE = {{ reference_tuple }}
PARAMETERS = ({% for p in parameters %}"{{ p.name }}", {% endfor %})
DEFAULT_PARAMS = { {% for p in parameters %}"{{ p.name }}": {{ p.value }}, {% endfor %} }


def _clamp(value, limit, status):
    if value > limit:
        return limit, status | 1
    if value < -limit:
        return -limit, status | 1
    return value, status


class Controller:
    def __init__(self, params=DEFAULT_PARAMS):
        self.init(params)

    def init(self, params=DEFAULT_PARAMS):
        p = {name: float(params[name]) for name in PARAMETERS}
        d = {}
{% for a in init %}
        {{ a.target }} = {{ a.code }}
{% endfor %}
{% for s in state %}
        {{ s.target }} = {{ s.zero }}
{% endfor %}
        self._p, self._d = p, d
        self.fallen = False
        self.invalid = not ({{ param_checks | join(" and ") }})
        return 8 if self.invalid else 0

    def step(self, measurement, reference):
        m = {name: float(measurement[name]) for name in MEASUREMENT}
        r = {name: float(reference[name]) for name in REFERENCE}
        p, d = self._p, self._d
        status, left, right = 0, 0.0, 0.0
        if self.invalid:
            status = 8
        elif not all(math.isfinite(v) for v in (*m.values(), *r.values())):
            status = 4 | (2 if self.fallen else 0)
        elif self.fallen or {{ fall }}:
            self.fallen = True
            status = 2
        else:
{% for a in body %}
            {{ a.target }} = {{ a.code }}
{% endfor %}
            if math.isfinite({{ torque_left }}) and math.isfinite({{ torque_right }}):
                left, status = _clamp({{ torque_left }}, {{ torque_limit }}, status)
                right, status = _clamp({{ torque_right }}, {{ torque_limit }}, status)
{% for s in state %}
                {{ s.target }} = {{ s.next }}
{% endfor %}
            else:
                status = 4
        return {"torque_left": left, "torque_right": right, "status": status}
'''


@pytest.fixture
def plain_python(tmp_path):
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "controller.py.j2").write_text(TEMPLATE)
    # Step 2: a Target (printer, names, templates, literals, comments, escaping), registered.
    target = targets.register(targets.Target(
        name="plain-python", printer=PlainPythonPrinter,
        names=targets.PYTHON.names,     # the same dict-style names as the reference
        templates=(("plain/controller.py.j2", "twsb_controller_plain.py"),),
        literal=lambda value: repr(float(value)), comment=targets.python_comment_block,
        escape=targets.python_text, finite="math.isfinite({})", conjunction=" and",
        template_folder=tmp_path))
    yield target
    targets.unregister(target.name)


@pytest.mark.parametrize("law", sorted(LAWS))
def test_a_target_language_added_by_its_recipe_prints_every_law(plain_python, law):
    spec = load_robot(EXAMPLES / "paper_sim.toml")
    gains = EXAMPLES / ("pid_gains.toml" if law == "pid" else "anpd_gains.toml")
    controller = load_controller(gains, law=law)
    files = render.generate_target(spec, controller, plain_python.name)
    assert list(files) == ["twsb_controller_plain.py"]
    source = files["twsb_controller_plain.py"]
    assert "np." not in source and "f32(" not in source, "printed with the new printer's leaves"
    assert source.startswith("# Generated by twsbgen") and "twsb_controller_plain.py" in source.splitlines()[0]
    # Step 4: its outputs against the Python reference on the harness's vectors.
    module = verify.load_reference(source)
    reference = verify.load_reference(render.generate_python(spec, controller)["twsb_controller_ref.py"])
    vectors = verify.random_vectors(500, 11, reference.DEFAULT_PARAMS)
    (ta, sa), (tb, sb) = verify.run_reference(module, vectors), verify.run_reference(reference, vectors)
    assert np.abs(tb).max() > 0.01, "the vectors drive the law"
    # double against float32: the same numbers to float32's rounding (a band edge or a clamp
    # may flip on one vector in a thousand; none here)
    assert verify.agree(ta, sa, tb, sb, tolerance=1e-4).size == 0


def test_a_target_name_is_registered_once_and_unknown_ones_are_named(plain_python):
    from twsbgen.errors import TwsbError
    with pytest.raises(TwsbError, match="already registered"):
        targets.register(plain_python)
    with pytest.raises(TwsbError, match=r"unknown target 'cobol' \(registered: c, python, plain-python\)"):
        render.generate_target(load_robot(EXAMPLES / "paper_sim.toml"),
                               load_controller(EXAMPLES / "anpd_gains.toml"), "cobol")


# -- How to add a controller field ----------------------------------------------------------

FIELD = ('''    Field("rate_limit", "rad/s", 50.0, "abs(pitch rate) the estimator is trusted up to",
          "positive", param="rate_limit"),
''')


def _edit(path, anchor, text, after=True):
    source = path.read_text()
    assert source.count(anchor) == 1, f"{path.name}: the recipe's anchor {anchor!r} moved"
    path.write_text(source.replace(anchor, anchor + text if after else text + anchor))


@pytest.mark.slow
def test_a_controller_field_added_by_its_recipe_reaches_every_output(tmp_path):
    import shutil
    import subprocess
    import sys
    root = Path(__file__).resolve().parents[1]
    tree = tmp_path / "tree"
    for name in ("twsbgen", "templates", "docs", "examples", "tests"):
        shutil.copytree(root / name, tree / name, ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(root / "pyproject.toml", tree)
    controller_py = tree / "twsbgen" / "spec" / "controller.py"
    # Step 1: a Field in CONTROLLER_FIELDS.
    _edit(controller_py, '''          param="output_scale", key="units.output"),
''', FIELD)
    # Step 2: ControllerSpec's attribute (order, default) and its docstring line.
    _edit(controller_py, "    output_scale: float = 1.0\n", "    rate_limit: float = 50.0\n")
    _edit(controller_py, "    extra: the law's own fields",
          "    rate_limit: abs(pitch rate) the estimator is trusted up to (rad/s);\n", after=False)
    # Step 3 (use it in the law) is for a field that changes the law; this one only travels.
    # Step 4: its row in docs/controller.md.
    _edit(tree / "docs" / "controller.md", "| 1.0 |\n\nA law may have fields of its own",
          "| `rate_limit` | abs(pitch rate) the estimator is trusted up to (rad/s) | 50.0 |\n", after=False)
    gains = tmp_path / "gains.toml"
    gains.write_text((root / "examples" / "anpd_gains.toml").read_text() + "rate_limit = 20.0\n")
    check = f"""
import re
from pathlib import Path
import twsbgen
assert Path(twsbgen.__file__).is_relative_to({str(tree)!r}), twsbgen.__file__
from twsbgen.codegen.render import generate
from twsbgen.spec import load_controller, load_robot, controller_defaults
c = load_controller({str(gains)!r})
assert c.rate_limit == 20.0 and "rate_limit" in c.given
assert c.param_values()["rate_limit"] == 20.0
assert controller_defaults(period=0.01).rate_limit == 50.0
out = generate(load_robot({str(tree / "examples" / "paper_sim.toml")!r}), c)
header = out.controller["twsb_controller.h"]
assert re.search(r"float rate_limit;.*trusted up to", header), header
assert "20.0f" in out.controller["twsb_controller.c"] or "20.0F" in out.controller["twsb_controller.c"]
assert '"rate_limit": 20.0' in out.reference["twsb_controller_ref.py"]
print("ok")
"""
    env = {k: v for k, v in __import__("os").environ.items() if k != "PYTHONPATH"}
    env["PYTHONPATH"] = str(tree)
    run = subprocess.run([sys.executable, "-c", check], cwd=tree, env=env, capture_output=True,
                         text=True, timeout=600)
    assert run.returncode == 0 and run.stdout.strip() == "ok", run.stderr[-3000:]
    # The checks docs/architecture.md names hold on the edited tree.
    tests = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-x",
                            "tests/test_architecture.py", "-k", "field or controller_spec"],
                           cwd=tree, env=env, capture_output=True, text=True, timeout=600)
    assert tests.returncode == 0, tests.stdout[-3000:]
    assert " passed" in tests.stdout
