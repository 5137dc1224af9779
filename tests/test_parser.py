"""spec.py's safe expression parser and the loaders' helpers, as such (issue 24, item 6): what an
expression may say (declared names, numbers, + - * / **, unary signs, the whitelisted functions,
pi), what it may not (anything else, refused with one error naming the file, the key and the
token), and the TOML helpers every loader uses. The loaders' errors through the CLI are in
test_bad_robot_input.py; here the Python API is called directly."""

import hashlib
import os

import pytest
import sympy as sp

from conftest import EXAMPLES
# The public names under test, in one place: spec.py may become a package.
from twsbgen.errors import SpecError
from twsbgen.spec import (FUNCTIONS, MAX_CONSTANT, MAX_EXPRESSION, MAX_FILE_BYTES, MAX_POWER,
                          load_controller, load_robot, number, parse_expression, read_toml, table)

PATH = "robot.toml"
KEY = "energy.kinetic"
a, b, c = sp.symbols("a b c", real=True)
alpha_dot = sp.Symbol("alpha_dot", real=True)
SYMBOLS = {"a": a, "b": b, "c": c, "alpha_dot": alpha_dot}


def parse(text, symbols=SYMBOLS):
    return parse_expression(text, symbols, PATH, KEY)


def refused(text, *tokens, symbols=SYMBOLS):
    """The SpecError of parsing ``text``: one line `robot.toml: energy.kinetic: ...` naming
    each of ``tokens``."""
    with pytest.raises(SpecError) as info:
        parse(text, symbols)
    message = str(info.value)
    assert message.startswith(f"{PATH}: {KEY}: "), message
    assert "\n" not in message, message
    for token in tokens:
        assert token in message, message
    return message


# --- what is accepted -----------------------------------------------------------------------

@pytest.mark.parametrize("text, expected", [
    ("a + b", a + b),
    ("a - b", a - b),
    ("a * b", a * b),
    ("a / b", a / b),
    ("a ** 2", a ** 2),
    ("a ** b", a ** b),
    ("-a", -a),
    ("+a", a),
    ("--a", a),
    ("(a)", a),
])
def test_every_operator(text, expected):
    assert sp.simplify(parse(text) - expected) == 0


@pytest.mark.parametrize("name", sorted(FUNCTIONS))
def test_every_whitelisted_function(name):
    built = getattr(sp, FUNCTIONS[name])(a)
    assert parse(f"{name}(a)") == built
    assert parse(f"{name}( a + b )") == getattr(sp, FUNCTIONS[name])(a + b)


def test_the_function_whitelist_is_the_documented_one():
    # DESIGN.md: sin, cos, tan, exp, log, sqrt, abs, sign
    assert set(FUNCTIONS) == {"sin", "cos", "tan", "exp", "log", "sqrt", "abs", "sign"}
    assert parse("abs(a)") == sp.Abs(a)


def test_pi_is_the_one_constant():
    assert parse("pi") == sp.pi
    assert parse("2*pi*a") == 2 * sp.pi * a


@pytest.mark.parametrize("text, expected", [
    ("a + b*c", a + b * c),          # * before +
    ("(a + b)*c", (a + b) * c),
    ("a - b - c", a - b - c),        # left to right
    ("a / b / c", a / (b * c)),
    ("a / b * c", a * c / b),
    ("-a**2", -(a ** 2)),            # ** binds tighter than unary minus
    ("(-a)**2", a ** 2),
    ("a**-1", 1 / a),                # unary minus in an exponent
    ("2**3**2", sp.Integer(512)),    # ** is right-associative: 2**9
    ("a*b**2", a * b ** 2),
    ("-a*b", -(a * b)),
    ("a - -b", a + b),
])
def test_precedence_and_associativity(text, expected):
    assert sp.expand(parse(text) - expected) == 0


@pytest.mark.parametrize("text, expected", [
    ("3", sp.Integer(3)),
    ("0", sp.Integer(0)),
    ("2.5", sp.Float(2.5)),
    (".5", sp.Float(0.5)),
    ("5.", sp.Float(5.0)),
    ("1e-3", sp.Float(1e-3)),
    ("2.5E2", sp.Float(250.0)),
    ("1_000", sp.Integer(1000)),
])
def test_numbers_in_their_written_forms(text, expected):
    value = parse(text)
    assert value == expected
    assert value.is_Integer == expected.is_Integer


def test_integers_stay_exact_and_floats_are_floats():
    assert parse("a/2") == a * sp.Rational(1, 2)
    assert isinstance(parse("0.1"), sp.Float)


@pytest.mark.parametrize("value, expected", [(2, sp.Integer(2)), (0.25, sp.Float(0.25))])
def test_a_toml_number_is_an_expression(value, expected):
    assert parse_expression(value, SYMBOLS, PATH, KEY) == expected


def test_velocity_names_are_declared_symbols():
    assert parse("a*alpha_dot**2/2") == a * alpha_dot ** 2 / 2
    refused("beta_dot", "unknown name 'beta_dot'")


def test_a_robot_file_declares_name_dot_for_each_coordinate():
    spec = load_robot(EXAMPLES / "paper_sim.toml")
    for coordinate in spec.coordinates:
        velocity = spec.symbols[coordinate.name + "_dot"]
        assert velocity.is_real
    assert spec.symbols["alpha_dot"] in spec.kinetic.free_symbols


def test_whitespace_around_an_expression_is_ignored():
    assert parse("  a + b\t") == a + b


# --- what is refused ------------------------------------------------------------------------

@pytest.mark.parametrize("text, tokens", [
    ("a.real", ["attribute access", "a.real"]),
    ("sp.sin(a)", ["sp.sin", "not allowed"]),
    ("().__class__", ["__class__"]),
    ("os.system('ls')", ["os.system"]),
])
def test_attribute_access_is_refused(text, tokens):
    refused(text, *tokens)


@pytest.mark.parametrize("name", ["__import__", "eval", "exec", "open", "getattr", "asin", "Symbol"])
def test_calls_of_names_outside_the_whitelist_are_refused(name):
    message = refused(f"{name}(a)", f"function '{name}' is not allowed")
    assert "sin" in message and "sqrt" in message      # the error lists what is allowed


@pytest.mark.parametrize("text, tokens", [
    ("lambda: a", ["lambda"]),
    ("(lambda x: x)(a)", ["lambda"]),
    ("a[0]", ["a[0]", "not allowed"]),
    ("[a, b]", ["[a, b]"]),
    ("(a, b)", ["(a, b)"]),
    ("{a: b}", ["{a: b}"]),
    ("[x for x in a]", ["[x for x in a]"]),
    ("(x for x in a)", ["for x in a"]),
    ("a if b else c", ["a if b else c"]),
    ("a < b", ["a < b"]),
    ("a and b", ["a and b"]),
    ("not a", ["not a"]),
    ("~a", ["~a"]),
    ("f'{a}'", ["not allowed"]),
    ("(a := 1)", ["a := 1"]),
])
def test_constructs_outside_the_grammar_are_refused(text, tokens):
    refused(text, *tokens)


@pytest.mark.parametrize("text, token", [("'a'", "'a'"), ('"kg"', "'kg'"), ("b'x'", "b'x'")])
def test_strings_are_refused(text, token):
    refused(text, token, "is not a number")


@pytest.mark.parametrize("text, token", [("True", "True"), ("None", "None"), ("1j", "1j")])
def test_constants_that_are_not_real_numbers_are_refused(text, token):
    refused(text, token, "is not a number")


@pytest.mark.parametrize("text, op", [("a % b", "a % b"), ("a // b", "a // b"), ("a @ b", "a @ b"),
                                      ("a | b", "a | b"), ("a << b", "a << b")])
def test_other_operators_are_refused(text, op):
    refused(text, f"operator '{op}' is not allowed")


def test_caret_is_refused_with_a_hint():
    refused("a ^ 2", "operator 'a ^ 2'", "use ** for powers")


def test_undeclared_symbols_are_refused_with_their_column():
    refused("zeta", "unknown name 'zeta' at column 1")
    refused("a + b*zeta", "unknown name 'zeta' at column 7")


def test_a_declared_name_in_another_scope_is_unknown():
    refused("a", "unknown name 'a'", symbols={})


@pytest.mark.parametrize("text, problem", [
    ("sin", "function 'sin' used without a call"),
    ("sin(a, b)", "function 'sin' takes exactly one argument"),
    ("sin()", "function 'sin' takes exactly one argument"),
    ("sin(x=a)", "function 'sin' takes exactly one argument"),
    ("sin(*a)", "'*a' is not allowed"),
])
def test_whitelisted_functions_take_one_positional_argument(text, problem):
    refused(text, problem)


@pytest.mark.parametrize("text, problem", [
    ("", "empty expression"),
    ("   ", "empty expression"),
    ("a +", "cannot parse"),
    ("a b", "cannot parse"),
    ("(a", "cannot parse"),
    ("a = 1", "cannot parse"),
    ("import os", "cannot parse"),
])
def test_text_that_is_not_an_expression_is_refused(text, problem):
    refused(text, problem)


def test_non_ascii_is_refused_with_its_column():
    refused("a + \u210e", "character", "column 5", "ASCII")


@pytest.mark.parametrize("text, problem", [
    ("a/0", "division by zero"),
    ("a/(b - b)", "division by zero"),
    ("0**-1", "division by zero"),
    ("log(0)", "not finite"),
    (f"a*{MAX_CONSTANT * 10:.0f}", "is larger than"),
    ("1e999", "not finite"),
    (f"a**{MAX_POWER + 1}", f"larger than {MAX_POWER}"),
    ("10**10**10", f"larger than {MAX_POWER}"),
    ("1e10**40", "larger than 1e300"),
])
def test_values_that_would_not_be_finite_or_would_hang_are_refused(text, problem):
    refused(text, problem)


def test_a_power_at_the_limit_is_accepted():
    assert parse(f"a**{MAX_POWER}") == a ** MAX_POWER
    assert parse(f"a**-{MAX_POWER}") == a ** -MAX_POWER


@pytest.mark.parametrize("value, problem", [
    (True, "expected an expression string, got bool"),
    ([1], "expected an expression string, got list"),
    ({"a": 1}, "expected an expression string, got dict"),
    (float("inf"), "not finite"),
    (float("nan"), "not finite"),
])
def test_a_toml_value_that_is_no_expression_is_refused(value, problem):
    with pytest.raises(SpecError, match=problem) as info:
        parse_expression(value, SYMBOLS, PATH, KEY)
    assert str(info.value).startswith(f"{PATH}: {KEY}: ")


def test_budgets_of_length_nodes_and_depth():
    refused("a+" * (MAX_EXPRESSION // 2) + "a", "characters long")
    refused("+".join(["a"] * 1500), "more than")
    refused("(" * 300 + "a" + ")" * 300)


def test_nothing_in_an_expression_runs(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    for text in ("__import__('os').system('touch MARKER')", "open('MARKER', 'w')",
                 "exec('open(\"MARKER\", \"w\")')"):
        with pytest.raises(SpecError):
            parse(text)
    assert not list(tmp_path.iterdir())


# --- the loaders' helpers -------------------------------------------------------------------

def test_read_toml_returns_the_data_and_the_digest_of_the_bytes(tmp_path):
    path = tmp_path / "x.toml"
    path.write_bytes(b'law = "pd"\n[units]\nangle = "deg"\n')
    data, digest = read_toml(path)
    assert data == {"law": "pd", "units": {"angle": "deg"}}
    assert digest == hashlib.sha256(path.read_bytes()).hexdigest()


def read_toml_error(path):
    with pytest.raises(SpecError) as info:
        read_toml(path)
    message = str(info.value)
    assert message.startswith(f"{path}: "), message
    return message


def test_read_toml_refuses_what_it_cannot_read(tmp_path):
    assert "cannot read" in read_toml_error(tmp_path / "absent.toml")
    assert "cannot read" in read_toml_error(tmp_path) or "not a regular file" in read_toml_error(tmp_path)
    fifo = tmp_path / "fifo.toml"
    os.mkfifo(fifo)
    assert "not a regular file" in read_toml_error(fifo)      # and does not block on it


def test_read_toml_refuses_malformed_and_oversized_files(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("law = \n")
    assert "malformed TOML" in read_toml_error(bad)
    latin = tmp_path / "latin.toml"
    latin.write_bytes(b'description = "caf\xe9"\n')
    assert "malformed TOML" in read_toml_error(latin)
    big = tmp_path / "big.toml"
    big.write_bytes(b"#" * (MAX_FILE_BYTES + 1))
    assert f"larger than {MAX_FILE_BYTES} bytes" in read_toml_error(big)


def test_table():
    data = {"parameters": {"M": 1}, "name": "x"}
    assert table(data, "parameters", PATH) == {"M": 1}
    assert table(data, "outputs", PATH, required=False) == {}
    with pytest.raises(SpecError, match=f"^{PATH}: outputs: missing section$"):
        table(data, "outputs", PATH)
    with pytest.raises(SpecError, match=f"^{PATH}: name: expected a table$"):
        table(data, "name", PATH)


def test_number():
    assert number(3, PATH, "k") == 3.0 and isinstance(number(3, PATH, "k"), float)
    assert number(-0.5, PATH, "k") == -0.5
    for value, problem in ((True, "expected a number, got True"), ("1", "expected a number, got '1'"),
                           (None, "expected a number"), ([1], "expected a number"),
                           (float("inf"), "not finite"), (float("nan"), "not finite")):
        with pytest.raises(SpecError, match=problem) as info:
            number(value, PATH, "parameters.M.value")
        assert str(info.value).startswith(f"{PATH}: parameters.M.value: ")


ROBOT = (EXAMPLES / "paper_sim.toml").read_text()
GAINS = (EXAMPLES / "anpd_gains.toml").read_text()


@pytest.mark.parametrize("old, new, key, problem", [
    ('v1 = "R*phi1_dot"', 'v1 = "R*phi1_dot.real"', "definitions.v1", "attribute access"),
    ('v1 = "R*phi1_dot"', 'v1 = "R*omega"', "definitions.v1", "unknown name 'omega'"),
    ('v1 = "R*phi1_dot"', 'v1 = "R*__import__(1)"', "definitions.v1", "'__import__'"),
    ('kinetic = "T"', 'kinetic = "T[0]"', "energy.kinetic", "T[0]"),
    ('kinetic = "T"\n', "", "energy.kinetic", "missing expression"),
    ('inputs = ["Ml", "Mr", "0"]', 'inputs = ["Ml", "Mr"]', "generalized_forces.inputs", "has 2 entries"),
    ('inputs = ["Ml", "Mr", "0"]', 'inputs = ["Ml", "Mr", "lambda: 0"]', "generalized_forces.inputs[2]",
     "lambda"),
    ("value = 0.3,", 'value = "heavy",', "parameters.M.value", "expected a number"),
    ("value = 0.3,", "value = -0.3,", "parameters.M", "mass must be positive"),
    ('pitch = "alpha"\n', 'pitch = "alpha.x"\n', "outputs.pitch", "attribute access"),
    ('left_wheel = "phi1"', 'left_wheel = "phi9"', "roles.left_wheel", "'phi9'"),
])
def test_load_robot_errors_name_the_file_and_the_key(tmp_path, old, new, key, problem):
    path = tmp_path / "robot.toml"
    assert old in ROBOT
    path.write_text(ROBOT.replace(old, new, 1))
    with pytest.raises(SpecError) as info:
        load_robot(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: "), message
    assert problem in message, message


@pytest.mark.parametrize("old, new, key, problem", [
    ('law = "anpd"', 'law = "lead"', "law", "unknown law 'lead'"),
    ('law = "anpd"\n', "", "law", "missing"),
    ("kp1 = 0.1714", 'kp1 = "fast"', "kp1", "expected a number"),
    ("kp1 = 0.1714", "kp1 = -1.0", "kp1", "must not be negative"),
    ("kp1 = 0.1714\n", "", "kp1", "missing"),
    ("c1 = 0.5", "c1 = 0.0", "c1", "class-K"),
    ("period = 0.01", "period = 0.0105", "period", "whole number"),
    ("period = 0.01", "period = 0.01\ngain = 3", "gain", "unknown key"),
])
def test_load_controller_errors_name_the_file_and_the_key(tmp_path, old, new, key, problem):
    path = tmp_path / "gains.toml"
    assert old in GAINS
    path.write_text(GAINS.replace(old, new, 1))
    with pytest.raises(SpecError) as info:
        load_controller(path)
    message = str(info.value)
    assert message.startswith(f"{path}: {key}: "), message
    assert problem in message, message


def test_the_loaders_read_the_examples():
    spec = load_robot(EXAMPLES / "paper_sim.toml")
    assert [c.name for c in spec.coordinates] == ["phi1", "phi2", "alpha"]
    controller = load_controller(EXAMPLES / "anpd_gains.toml")
    assert controller.law == "anpd" and controller.period == 0.01
