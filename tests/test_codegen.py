"""Issue 5: the float32 printers, the program IR, the templates, `emit-c` / `emit-py`, and the
committed generated/ folder. The compiled C is tested in test_codegen_host.py (gcc) and
test_codegen_target.py (arm-none-eabi-gcc, QEMU)."""

import ast
import difflib
import re
from functools import lru_cache

import numpy as np
import pytest
import sympy as sp

from conftest import EXAMPLES, ROOT
import harness as verify
from twsbgen import boards
from twsbgen.codegen.ir import build_program
from twsbgen.codegen.printers import (EmitError, Float32CPrinter, Float32PythonPrinter,
                                      c_float_literal, python_float_literal)
from twsbgen.codegen.render import generate
from twsbgen.controllers import ControlLaw
from twsbgen.errors import TwsbError
from twsbgen.reports.folders import MANIFEST, header_lines
from twsbgen.spec import load_controller, load_robot


@lru_cache(maxsize=None)
def generated(robot="paper_sim", gains="anpd_gains", **overrides):
    spec = load_robot(EXAMPLES / f"{robot}.toml")
    controller = load_controller(EXAMPLES / f"{gains}.toml", **overrides)
    return generate(spec, controller)


x, y, z, w = sp.symbols("x y z w", real=True)


def c(expr):
    return Float32CPrinter({x: "x", y: "y", z: "z", w: "w"}).expression(expr)


def py(expr):
    return Float32PythonPrinter({x: "x", y: "y", z: "z", w: "w"}).expression(expr)


# -- printers -------------------------------------------------------------------------------

@pytest.mark.parametrize("expr, text", [
    (x ** 2, "(x*x)"),
    (x ** 3, "(x*x*x)"),
    (x ** -2, "(1.0F/(x*x))"),
    (x ** sp.Rational(1, 2), "sqrtf(x)"),
    (x ** sp.Rational(-1, 2), "(1.0F/sqrtf(x))"),
    (x ** sp.Rational(3, 2), "(x*sqrtf(x))"),
    (y * x ** sp.Rational(-1, 2), "y/sqrtf(x)"),
    (x ** sp.Rational(1, 10), "twsb_powf(x, 0.1F)"),
    (x ** sp.Rational(27, 10), "powf(x, 2.7F)"),
    (sp.pi * x, "3.1415927F*x"),
    (sp.sqrt(2) * x, "1.4142135F*x"),
    (sp.sin(x) + sp.cos(y), "sinf(x) + cosf(y)"),
    (sp.Abs(x), "fabsf(x)"),
    (sp.Max(x, y), "((x > y) ? x : y)"),
    (sp.Piecewise((x, x > y), (y, True)), "((x > y) ? x : y)"),
    (sp.sign(x), "((x > 0.0F) ? 1.0F : ((x < 0.0F) ? -1.0F : 0.0F))"),
    (x / 3, "(1.0F/3.0F)*x"),
    (1e30 * x, "1.0e+30F*x"),
])
def test_float32_c_printing(expr, text):
    assert c(expr) == text


def test_python_printer_prints_the_same_trees():
    expr = sp.Piecewise((x * y / sp.sqrt(sp.Abs(x)), sp.Abs(x) > y), (x * z, True)) + x ** 2 / 3
    assert c(expr) == "twsb_madd((1.0F/3.0F), (x*x), ((y < fabsf(x)) ? x*y/sqrtf(fabsf(x)) : x*z))"
    assert py(expr) == ("madd((f32(1.0)/f32(3.0)), (x*x),"
                        " (x*y/np.sqrt(np.abs(x)) if y < np.abs(x) else x*z))")


@pytest.mark.parametrize("expr, text", [
    (x * y + z, "twsb_madd(x, y, z)"),                    # a product first: its madd
    (z - x * y, "twsb_madd(-x, y, z)"),                   # -(x y) = (-x) y exactly
    (x * y - z, "twsb_madd(x, y, -z)"),
    (x * y + z * w, "twsb_madd(x, y, w*z)"),              # the second product fused, the first rounded
    (3 * x * y + z + w, "twsb_madd(3.0F*x, y, w) + z"),
    (x ** 2 + y, "twsb_madd(x, x, y)"),                   # a power printed as a product
    (x * sp.sqrt(x) + y, "twsb_madd(x, sqrtf(x), y)"),
    (x / y + z, "x/y + z"),                                # a quotient: nothing to fuse
    (x + y + z, "x + y + z"),
    (y * (x * y + z), "y*twsb_madd(x, y, z)"),
])
def test_every_product_a_sum_adds_is_an_explicit_multiply_add(expr, text):
    assert c(expr) == text
    assert py(expr) == text.replace("twsb_madd", "madd").replace("3.0F", "f32(3.0)").replace(
        "sqrtf", "np.sqrt")


def test_a_sum_of_an_earlier_product_is_fused_through_the_local():
    v = sp.Symbol("v", real=True)
    printer = Float32CPrinter({x: "x", y: "y", z: "z", v: "v"})
    printer.define(v, -x * y)
    assert printer.expression(z + v) == "twsb_madd(-x, y, z)"     # GCC would fuse z - v too
    assert printer.expression(z + v ** 2) == "twsb_madd(v, v, z)"
    printer.begin_function()
    assert printer.expression(z + v) == "v + z"


def test_python_fmaf_rounds_once():
    from fractions import Fraction
    from twsbgen.codegen.render import _render
    import math
    import struct
    module = {"np": np, "f32": np.float32, "math": math, "struct": struct}
    exec(_render("python", "python/fmaf.py.j2", {}, ""), module)
    fmaf = module["fmaf"]
    rng = np.random.default_rng(5)
    a = rng.standard_normal(4000).astype(np.float32)
    b = rng.standard_normal(4000).astype(np.float32)
    c_ = (-(a.astype(np.float64) * b) * (1 + rng.choice([0, 2.0 ** -24, 2.0 ** -30, 1e-3], 4000))
          ).astype(np.float32)                                # cancellations and near-ties
    for i in range(len(a)):
        exact = Fraction(float(a[i])) * Fraction(float(b[i])) + Fraction(float(c_[i]))
        got = fmaf(a[i], b[i], c_[i])
        below = np.float32(float(exact))                      # float32 neighbours of exact
        candidates = {below, np.nextafter(below, np.float32(np.inf)),
                      np.nextafter(below, np.float32(-np.inf))}
        best = min(candidates, key=lambda f: (abs(Fraction(float(f)) - exact),
                                              int(np.array(f).view(np.uint32)) & 1))
        assert got == best, (a[i], b[i], c_[i])
    with np.errstate(invalid="ignore"):
        assert np.isnan(fmaf(np.float32(np.inf), np.float32(0), np.float32(1)))
    assert np.signbit(fmaf(np.float32(-0.0), np.float32(1), np.float32(-0.0)))
    assert not np.signbit(fmaf(np.float32(2), np.float32(3), np.float32(-6)))
    with np.errstate(over="ignore"):
        assert fmaf(np.float32(3e38), np.float32(2), np.float32(0)) == np.inf


def test_python_madd_is_fmaf_or_the_avrs_product_and_sum():
    """madd is fmaf, unless SPLIT_MADD (an AVR build's reference): then the product is rounded
    first. x = y = 1 + 2^-12, z = -(1 + 2^-11): x y = 1 + 2^-11 + 2^-24 exactly, whose 2^-24 a
    float32 product rounds away (a tie, to even)."""
    from twsbgen.codegen.render import _render
    import math
    import struct
    module = {"np": np, "f32": np.float32, "math": math, "struct": struct}
    exec(_render("python", "python/fmaf.py.j2", {}, ""), module)
    x, z = np.float32(1 + 2.0 ** -12), np.float32(-(1 + 2.0 ** -11))
    assert module["madd"](x, x, z) == module["fmaf"](x, x, z) == np.float32(2.0 ** -24)
    module["SPLIT_MADD"] = True
    assert module["madd"](x, x, z) == np.float32(0.0)
    assert module["madd"](np.float32(3), np.float32(0.1), np.float32(1)) == \
        np.float32(3) * np.float32(0.1) + np.float32(1)


def test_float_literals_round_trip_through_float32():
    rng = np.random.default_rng(0)
    values = np.concatenate([rng.standard_normal(2000) * 10.0 ** rng.integers(-40, 38, 2000),
                             [0.1, 1 / 3, 0.1714, 9.81, 1e-45, 3.4e38, 2.0 ** -126]])
    tiny = np.finfo(np.float32).tiny
    for value in values[(np.abs(values) < tiny) & (values != 0)]:
        with pytest.raises(EmitError, match="underflows float32"):   # refused, not flushed to 0
            c_float_literal(value)
    for value in values[(np.abs(values) >= tiny) & (np.abs(values) <= 3.4028235e38)]:
        want = np.float32(value)
        text = c_float_literal(value)
        assert text.endswith("F") and ("." in text or "e" in text)
        assert np.float32(text[:-1]) == want
        assert eval(python_float_literal(value), {"f32": np.float32}) == want


def test_unprintable_expressions_are_refused():
    with pytest.raises(EmitError, match="gamma"):
        c(sp.gamma(x))
    with pytest.raises(EmitError, match="Infinity"):
        c(sp.oo * x)
    with pytest.raises(EmitError, match="neither an input"):
        Float32CPrinter({x: "x"}).expression(x + y)


# -- the program ----------------------------------------------------------------------------

def _law(steps, derived=()):
    base = generated().program
    return ControlLaw("anpd", base.measurement, base.reference, base.parameters, list(derived),
                      steps, sp.Rational(1, 2), sp.Rational(3, 2), base.guards)


def test_program_validation_names_the_step():
    m = generated().program.measurement
    tl, tr = sp.Symbol("torque_left", real=True), sp.Symbol("torque_right", real=True)
    with pytest.raises(EmitError, match="step 'torque_left' uses 'w'"):
        build_program(_law([(tl, sp.Symbol("w")), (tr, m[0])]))
    with pytest.raises(EmitError, match="cannot emit gamma"):
        build_program(_law([(tl, sp.gamma(m[0])), (tr, m[0])]))
    with pytest.raises(EmitError, match="no step named torque_right"):
        build_program(_law([(tl, m[0])]))
    with pytest.raises(EmitError, match="keyword"):
        build_program(_law([(sp.Symbol("int", real=True), m[0]), (tl, m[0]), (tr, m[0])]))


def test_law_not_finite_at_rest_is_refused(paper_model):
    spec = paper_model.spec
    controller = load_controller(EXAMPLES / "anpd_gains.toml")
    m = generated().program.measurement
    tl, tr = sp.Symbol("torque_left", real=True), sp.Symbol("torque_right", real=True)
    law = _law([(tl, 1 / m[4]), (tr, m[0])])
    with pytest.raises(EmitError, match="not finite at rest"):
        generate(spec, controller, law)


def test_cse_shares_work_and_power_bases_get_temporaries():
    body = generated().program.body
    names = [a.name for a in body]
    assert names.index("x") < names.index("e1") < names.index("outer") < names.index("u")
    # |e| is computed once per error and reused by the condition and the branch.
    c_text = generated().controller["twsb_controller.c"]
    assert c_text.count("fabsf(e1)") == 1 and c_text.count("fabsf(e2)") == 1
    npd = generated(law="npd").controller["twsb_controller.c"]
    assert "fabsf(e1_dot)*sqrtf(fabsf(e1_dot))" not in npd      # |e|^(3/2) -> t*sqrtf(t)
    assert re.search(r"\(t\d+\*sqrtf\(t\d+\)\)", npd)


@pytest.mark.slow
def test_terms_of_the_parameters_only_are_computed_by_init():
    program = generated("experiment", "experiment_gains").program
    params = {s for s, _ in program.parameters} | set(program.derived)
    # No step assignment is a function of the parameters alone, and no product or sum in the
    # step has more than one factor or term of them (1/kt, Mc Ra g h/3 are computed once).
    for a in program.body:
        assert not (a.expr.free_symbols <= params), a
        for node in sp.preorder_traversal(a.expr):
            if isinstance(node, (sp.Add, sp.Mul)):
                fixed = [x for x in node.args if not x.is_number and x.free_symbols <= params]
                assert len(fixed) <= 1, (a, node)
    init = {a.symbol.name: a.expr for a in program.init}
    kt = next(s for s, _ in program.parameters if s.name == "kt")
    assert 1 / kt in init.values()
    step = generated("experiment", "experiment_gains").controller["twsb_controller.c"].split(
        "void twsb_controller_step")[1]
    assert "/p->kt" not in step and "c->t" in step


def test_generated_c_is_float_only_and_specialised():
    for key in [(), (("law", "npd"),), (("law", "pd"),)]:
        text = generated(**dict(key)).controller["twsb_controller.c"]
        assert "double" not in text and "M_PI" not in text and "pow" not in text
        code = re.sub(r"/\*.*?\*/", "", text, flags=re.S)
        literals = re.findall(r"(?<![\w.])(?:\d+\.\d*(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)[\w.]?", code)
        assert literals and all(lit.endswith("F") for lit in literals), literals
    reaction = generated("reaction_torque").controller["twsb_controller.c"]
    assert "twsb_sinf(m->pitch)" in reaction and "twsb_cosf(m->pitch)" in reaction
    paper = generated(c2=1.1).controller["twsb_controller.c"]
    assert "twsb_powf(t4, 0.1F)" in paper                # |e|^(c2 - 1) = |e|^0.1, no powf
    assert "powf(" not in paper.replace("twsb_powf(", "") and "double" not in paper
    code = re.sub(r"/\*.*?\*/", "", paper, flags=re.S)
    literals = re.findall(r"(?<![\w.])(?:\d+\.\d*(?:[eE][+-]?\d+)?|\d+[eE][+-]?\d+)[\w.]?", code)
    assert all(lit.endswith("F") for lit in literals), literals
    assert "1.6e-7 for -1 < a <= 1.5, 2.0e-7 for 1.5 < a <= 2" in paper
    assert "|e|^(1/10) by twsb_powf (max relative error 1.6e-07)" in generated(c2=1.1).controller[
        "twsb_controller.h"]


def test_header_api_contract():
    header = generated().controller["twsb_controller.h"]
    fields = {name: re.search(r"typedef struct \{([^}]*)\} " + name, header).group(1)
              for name in ("twsb_measurement_t", "twsb_reference_t", "twsb_command_t")}
    names = {k: re.findall(r"(?:float|uint32_t) (\w+);", v) for k, v in fields.items()}
    assert names["twsb_measurement_t"] == list(verify.MEASUREMENT)
    assert names["twsb_reference_t"] == list(verify.REFERENCE)
    assert names["twsb_command_t"] == ["torque_left", "torque_right", "status"]
    assert "#define TWSB_CONTROL_PERIOD_US 10000u\n" in header
    for bit, value in (("SATURATED", 1), ("FALLEN", 2), ("INVALID_INPUT", 4), ("INVALID_PARAMS", 8)):
        assert re.search(rf"#define TWSB_STATUS_{bit} {value}u", header)
    assert "extern const twsb_params_t twsb_default_params;" in header
    assert "uint32_t twsb_controller_init(twsb_controller_t *c, const twsb_params_t *p);" in header
    c_text = generated().controller["twsb_controller.c"]
    assert re.findall(r"#include [<\"](.*?)[>\"]", c_text) == ["math.h", "twsb_controller.h"]
    assert re.findall(r"#include [<\"](.*?)[>\"]", header) == ["stdint.h"]
    assert "malloc" not in c_text and "static float" in c_text


def test_headers_stamp_versions_and_input_hashes_without_a_timestamp():
    spec = load_robot(EXAMPLES / "paper_sim.toml")
    controller = load_controller(EXAMPLES / "anpd_gains.toml")
    result = generated()
    for name, text in {**result.controller, **result.reference}.items():
        for line in header_lines(name, [("paper_sim.toml", spec.digest),
                                        ("anpd_gains.toml", controller.digest)]):
            assert line in text, (name, line)
        assert not re.search(r"20\d\d-\d\d-\d\d|\d\d:\d\d:\d\d", text)
    assert "SymPy 1.14.0" in result.controller["twsb_controller.c"]


def test_reference_depends_on_numpy_alone():
    """The reference runs anywhere numpy does: numpy and two modules of Python's own library
    (fmaf's doubles: math, struct), nothing of twsbgen, CasADi or SymPy."""
    tree = ast.parse(generated().reference["twsb_controller_ref.py"])
    imported = {alias.name for node in ast.walk(tree) if isinstance(node, ast.Import)
                for alias in node.names}
    imported |= {node.module for node in ast.walk(tree) if isinstance(node, ast.ImportFrom)}
    assert imported == {"numpy", "math", "struct"}


def test_reference_guards_and_latch():
    ref = verify.load_reference(generated().reference["twsb_controller_ref.py"])
    controller = ref.Controller()
    rest_m, rest_r = dict.fromkeys(ref.MEASUREMENT, 0.0), dict.fromkeys(ref.REFERENCE, 0.0)
    assert controller.step(rest_m, rest_r) == {"torque_left": 0.0, "torque_right": 0.0, "status": 0}
    out = controller.step(dict(rest_m, pitch_rate=1.0), rest_r)
    assert out["status"] == ref.STATUS_SATURATED and abs(out["torque_left"]) == 1.0
    assert controller.step(dict(rest_m, pitch=float("nan")), rest_r)["status"] == ref.STATUS_INVALID_INPUT
    assert controller.step(dict(rest_m, pitch=0.81), rest_r)["status"] == ref.STATUS_FALLEN
    out = controller.step(rest_m, rest_r)
    assert out["status"] == ref.STATUS_FALLEN and out["torque_left"] == 0.0      # latched
    out = controller.step(dict(rest_m, pitch=float("inf")), rest_r)
    assert out["status"] == ref.STATUS_FALLEN | ref.STATUS_INVALID_INPUT
    controller.init()
    assert controller.step(rest_m, rest_r)["status"] == 0
    huge = controller.step(dict(rest_m, pitch_rate=3e38), rest_r)      # the torque overflows
    assert huge["status"] == ref.STATUS_INVALID_INPUT and huge["torque_right"] == 0.0
    with pytest.raises(KeyError, match="missing"):
        ref.Controller({"kp1": 1.0})


def test_generation_is_deterministic():
    spec = load_robot(EXAMPLES / "paper_sim.toml")
    controller = load_controller(EXAMPLES / "anpd_gains.toml")
    again = generate(spec, controller)
    assert again.controller == generated().controller and again.reference == generated().reference


# -- generated/ stays fresh -----------------------------------------------------------------

def test_generated_folder_is_fresh(tmp_path):
    from twsbgen.regenerate import is_build_product, regenerate
    regenerate(tmp_path)
    fresh = {p.relative_to(tmp_path).as_posix(): p.read_text()
             for p in sorted(tmp_path.rglob("*")) if p.is_file()}
    committed_root = ROOT / "generated"
    committed = {p.relative_to(committed_root).as_posix(): p.read_text()
                 for p in sorted(committed_root.rglob("*"))
                 if p.is_file() and not is_build_product(p) and "__pycache__" not in p.parts}
    problems = []
    for name in sorted(set(fresh) | set(committed)):
        if name not in committed:
            problems.append(f"generated/{name} is missing")
        elif name not in fresh:
            problems.append(f"generated/{name} is not produced by the generator any more")
        elif fresh[name] != committed[name]:
            problems.append("".join(difflib.unified_diff(
                committed[name].splitlines(True), fresh[name].splitlines(True),
                f"generated/{name} (committed)", f"generated/{name} (fresh)")))
    assert not problems, "\n".join(problems) + "\ngenerated/ is stale: run make regenerate"


def test_regeneration_uses_the_pinned_sympy():
    import sympy
    from twsbgen.regenerate import SYMPY_PIN
    # The exact pin is in constraints.txt (make test / make regenerate); library users get a range.
    assert f"sympy=={SYMPY_PIN}" in (ROOT / "constraints.txt").read_text().splitlines()
    assert "sympy>=" in (ROOT / "pyproject.toml").read_text()
    assert sympy.__version__ == SYMPY_PIN


# -- the CLI --------------------------------------------------------------------------------

ROBOT, GAINS = EXAMPLES / "paper_sim.toml", EXAMPLES / "anpd_gains.toml"


BOARD_FILES = {
    "stm32f4": {"Makefile", "CMakeLists.txt", "main_stm32f4.c", "startup_stm32f407.c",
                 "stm32f407vg.ld", "twsb_stm32f4.h", "twsb_board.h", "twsb_board.c",
                 "twsb_drivers.c", "twsb_io_replay.c", "twsb_app.c", "twsb_safety.h", "twsb_safety.c",
                 "twsb_estimator.h",
                 "twsb_estimator.c", "twsb_estimator_ref.py", "twsb_trajectory.h",
                 "twsb_trajectory.c", "twsb_user.c"},
    "qemu": {"Makefile", "main_qemu.c", "startup_stm32f407.c", "stm32f407vg.ld"},
    "simavr": {"Makefile", "main_simavr.c", "twsb_fmaf_avr.c", "twsb_simavr_run.c"},
    "host": {"Makefile"},
}
# arduino-uno and arduino-nano: one family, the same files
BOARD_FILES["arduino-uno"] = BOARD_FILES["arduino-nano"] = {
    "Makefile", "twsb_board.h", "twsb_board.c", "twsb_drivers.c", "twsb_safety.c",
    "main_arduino.c", "TwsbRobot.h", "twsb_robot.ino", "library.properties", "twsb_app.c",
    "twsb_safety.h", "twsb_estimator.h", "twsb_estimator.c", "twsb_trajectory.h",
    "twsb_trajectory.c", "twsb_fmaf_avr.c", "twsb_user.c",
    "twsb_pil_probe.c", "twsb_pil_simavr.c", "twsb_estimator_ref.py"}   # PIL in simavr, SIL's reference


def test_every_registered_board_has_its_files_listed():
    from twsbgen import boards
    assert set(BOARD_FILES) == set(boards.BOARDS), "list a new family's files in BOARD_FILES"


@pytest.mark.parametrize("board, files", sorted(BOARD_FILES.items()))
def test_emit_c_writes_controller_and_board(run_cli, tmp_path, board, files):
    status, out, err = run_cli("emit-c", ROBOT, "--controller", GAINS, "--board", board,
                               "--out", tmp_path / board)
    assert status == 0, err
    written = {p.name for p in (tmp_path / board).iterdir()}
    assert written == files | {"twsb_controller.h", "twsb_controller.c", MANIFEST}
    # The manifest lists what the command owns: not twsb_user.c, the user's from now on.
    assert set((tmp_path / board / MANIFEST).read_text().split()) == written - {MANIFEST, "twsb_user.c"}
    assert (tmp_path / board / "twsb_controller.c").read_text() == \
        generated().controller["twsb_controller.c"]
    owned = len(files) + 2 - ("twsb_user.c" in files)    # twsb_user.c is the user's
    assert f"wrote {owned} files" in out or board == "host"


def test_emit_py_writes_the_reference(run_cli, tmp_path):
    status, out, err = run_cli("emit-py", ROBOT, "--controller", GAINS, "--out", tmp_path)
    assert status == 0, err
    assert sorted(p.name for p in tmp_path.iterdir()) == [MANIFEST, "twsb_controller_ref.py"]
    assert (tmp_path / "twsb_controller_ref.py").read_text() == \
        generated().reference["twsb_controller_ref.py"]


def _one_line_error(status, out, err):
    assert status == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("twsbgen: error:"), err
    return lines[0]


def test_unknown_board_is_one_line_and_writes_nothing(run_cli, tmp_path):
    line = _one_line_error(*run_cli("emit-c", ROBOT, "--controller", GAINS, "--board", "arduino",
                                    "--out", tmp_path / "out"))
    assert "unknown board 'arduino'" in line and "stm32f4" in line
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize("rename, message", [("double", "keyword"), ("u", "share a name")])
def test_law_the_generator_cannot_emit(run_cli, tmp_path, rename, message):
    robot = tmp_path / "robot.toml"
    robot.write_text(re.sub(r"\bMc\b", rename, ROBOT.read_text()))
    for command in (("emit-c", "--board", "host"), ("emit-py",)):
        line = _one_line_error(*run_cli(command[0], robot, "--controller", GAINS, *command[1:],
                                        "--out", tmp_path / "out"))
        assert message in line and "robot.toml" in line
        assert not (tmp_path / "out").exists()


def test_unwritable_output_is_one_line(run_cli, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    for command in (("emit-c", "--board", "stm32f4"), ("emit-py",)):
        line = _one_line_error(*run_cli(command[0], ROBOT, "--controller", GAINS, *command[1:],
                                        "--out", blocker / "out"))
        assert "cannot write" in line
    assert blocker.read_text() == "not a folder"


def test_failed_write_leaves_the_target_as_it_was(tmp_path, monkeypatch):
    from twsbgen.app.emit import emit_c
    from twsbgen.reports import folders
    from twsbgen.spec import load_controller, load_robot
    target = tmp_path / "fw"
    target.mkdir()
    (target / "twsb_controller.c").write_text("old")
    real_write = folders.write_files

    def failing(files, out, user_files=()):
        files = dict(files)
        files["missing/folder"] = ""                  # fails: no such folder in the staging area
        real_write(files, out, user_files)
    monkeypatch.setattr(folders, "write_files", failing)
    with pytest.raises((OSError, TwsbError)):
        emit_c(load_robot(ROBOT), load_controller(GAINS), boards.get("host"), out=target)
    assert [p.name for p in target.iterdir()] == ["twsb_controller.c"]
    assert (target / "twsb_controller.c").read_text() == "old"


def test_a_ternary_added_to_a_constant_is_a_local():
    # (c ? a*b : 0) + 1 in one expression: GCC's fold makes it c ? a*b + 1 : 1 and contracts
    from twsbgen.codegen.ir import Assignment, lower, temporaries
    out = sp.Symbol("out", real=True)
    expr = sp.Piecewise((x * y, x > z), (0, True)) + 1
    lines = lower([Assignment(out, expr, True)], temporaries({"x", "y", "z", "out"}), keep={out})
    assert len(lines) == 2 and isinstance(lines[0].expr, sp.Piecewise)
    assert lines[1].expr == lines[0].symbol + 1
