"""docs/architecture.md's recipes followed literally, in a test's own files: a target language
here (a law: tests/test_laws.py; a board family: tests/test_board_registry.py; a controller
field: below). Each recipe's steps are the comments of its test; the test edits no file of the
package."""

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
        names={"measurement": 'm["{}"]', "reference": 'r["{}"]', "parameter": 'p["{}"]',
               "derived": 'd["{}"]'},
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
