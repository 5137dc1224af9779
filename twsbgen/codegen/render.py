"""Render a controller :class:`~twsbgen.codegen.ir.Program` into files, through Jinja templates.

templates/c/ (twsb_controller.h, twsb_controller.c), templates/python/ (twsb_controller_ref.py)
and templates/board/<board>/ are rendered by one cached Jinja environment with StrictUndefined
(a missing variable fails generation instead of printing nothing), trim_blocks, lstrip_blocks
and keep_trailing_newline. The printers produce each assignment's text; the templates lay out
the files around them. Output is a pure function of the inputs: no timestamps, no paths, so a
regeneration is byte-identical.
"""

from __future__ import annotations

import functools
import math
import sys
import types
from dataclasses import dataclass
from pathlib import Path

import jinja2

from ..controllers import ControlLaw, build_law
from ..errors import TwsbError
from ..reports.folders import header_lines
from ..spec import INPUT_UNIT, PARAM_FIELDS, ControllerSpec, RobotSpec
from .boards import Board, board as board_profile
from .ir import Program, build_program
from .printers import EmitError, Float32CPrinter, Float32PythonPrinter, c_float_literal

def _templates_folder():
    """templates/ of the source tree (editable install, checkout), else the installed copy."""
    tree = Path(__file__).resolve().parents[2] / "templates"
    return tree if tree.is_dir() else Path(sys.prefix) / "share" / "twsbgen" / "templates"


TEMPLATES = _templates_folder()
CONTROLLER_FILES = ("twsb_controller.h", "twsb_controller.c")
REFERENCE_FILE = "twsb_controller_ref.py"

LAW_TITLES = {"pd": "PD cascade controller", "npd": "Nonlinear PD (NPD) cascade controller",
              "anpd": "Adaptive nonlinear PD (ANPD) cascade controller"}
MEASUREMENT_DOCS = {
    "phi_left": ("left wheel angle", "rad"), "phi_right": ("right wheel angle", "rad"),
    "phi_left_dot": ("left wheel rate", "rad/s"), "phi_right_dot": ("right wheel rate", "rad/s"),
    "pitch": ("body pitch from upright, positive forward", "rad"),
    "pitch_rate": ("body pitch rate", "rad/s"),
    "position": ("position along the path", "m"), "velocity": ("velocity", "m/s"),
    "acceleration": ("acceleration", "m/s^2"),
}
# The params struct's field docs come from the controller's field table (one place each).
CONTROL_DOCS = {f.param: (f.param_doc or f.doc, None if f.unit == INPUT_UNIT else f.unit)
                for f in PARAM_FIELDS}


@functools.lru_cache(maxsize=None)
def environment() -> jinja2.Environment:
    """The one Jinja environment of the generator (templates/ of the twsbgen tree)."""
    return jinja2.Environment(loader=jinja2.FileSystemLoader(str(TEMPLATES)),
                              undefined=jinja2.StrictUndefined, trim_blocks=True,
                              lstrip_blocks=True, keep_trailing_newline=True, autoescape=False)


@dataclass
class Generated:
    """Everything generated for one robot + controller: {file name: text} per target."""
    program: Program
    controller: dict       # twsb_controller.h, twsb_controller.c
    reference: dict        # twsb_controller_ref.py


def generate(spec: RobotSpec, controller: ControllerSpec, law: ControlLaw | None = None) -> Generated:
    """Print the controller of ``controller`` on ``spec`` as C and as the Python reference.

    ``law`` may be given when already built (build_law(derive(spec), controller)).
    Raises EmitError (a TwsbError) for a law the generator cannot emit.
    """
    if law is None:
        from ..model import derive
        law = build_law(derive(spec), controller)
    try:
        program = build_program(law)
        context = _context(spec, controller, program)
        c_files = {name: _render(f"c/{name}.j2", context,
                                 _c_comment(_header(name, spec, controller)))
                   for name in CONTROLLER_FILES}
        reference = {REFERENCE_FILE: _render(f"python/{REFERENCE_FILE}.j2", context,
                                             _py_comment(_header(REFERENCE_FILE, spec, controller)))}
        _check_at_rest(reference[REFERENCE_FILE], law.law)
    except EmitError as exc:
        raise EmitError(f"{spec.path}: cannot emit the {law.law} controller of "
                        f"{Path(controller.path).name}: {exc}") from None
    return Generated(program, c_files, reference)


def board_files(spec: RobotSpec, controller: ControllerSpec, board: Board) -> dict:
    """The board layer's files for ``board`` (without the controller)."""
    variables = {"control_period_us": controller.period_us,
                 "core_clock_hz": board.core_clock_hz or 0, **board.variables}
    files = {}
    for template, name in board.templates:
        lines = _header(name, spec, controller)
        comment = "\n".join(lines) if name == "Makefile" else _c_comment(lines)
        files[name] = _render(f"board/{template}", variables, comment)
    return files


def generate_c(spec: RobotSpec, controller: ControllerSpec, board_name: str,
               law: ControlLaw | None = None) -> dict:
    """{file name: text} of ``emit-c --board board_name``: the controller and the board layer."""
    board = board_profile(board_name)
    files = dict(generate(spec, controller, law).controller)
    files.update(board_files(spec, controller, board))
    return files


def generate_python(spec: RobotSpec, controller: ControllerSpec,
                    law: ControlLaw | None = None) -> dict:
    """{file name: text} of ``emit-py``: twsb_controller_ref.py."""
    return dict(generate(spec, controller, law).reference)


# -- context ------------------------------------------------------------------------------

def _render(template, context, header_comment):
    try:
        return environment().get_template(template).render(header_comment=header_comment,
                                                           **context)
    except jinja2.TemplateNotFound as exc:
        raise TwsbError(f"template {exc.name} is missing from {TEMPLATES}") from None


def _header(name, spec, controller):
    lines = header_lines(name, [(Path(spec.path).name, spec.digest),
                                (Path(controller.path).name, controller.digest)])
    return lines + ["Regenerate it with twsbgen emit-c / emit-py (in the twsbgen tree: make regenerate)."]


def _c_comment(lines):
    return "/*\n" + "".join(f" * {line}\n" for line in lines) + " */"


def _py_comment(lines):
    return "".join(f"# {line}\n" for line in lines).rstrip("\n")


def _fields(rows, width=0):
    """Padding that aligns the trailing comments: pad (C field) and py_pad (Python dict entry)."""
    width = max([width] + [len(r["name"]) for r in rows])
    py_width = max((len(r["name"]) + len(r.get("py_value", ""))for r in rows), default=0)
    for r in rows:
        r["pad"] = width - len(r["name"]) + 1
        r["py_pad"] = py_width - len(r["name"]) - len(r.get("py_value", "")) + 1
    return rows


def _exponent_note(program):
    if program.law == "pd":
        return "unused by the PD law"
    notes = []
    for name, c in (("c1", program.c1), ("c2", program.c2)):
        power = c - 1 if program.law == "anpd" else c
        if power.is_Integer:
            how = "products"
        elif power.q == 2:
            how = "sqrtf"
        else:
            how = "powf"
        notes.append(f"{name} = {c}, |e|^({power}) by {how}")
    return "; ".join(notes)


def _names(program, language):
    """Symbol -> text for the printers: struct fields for inputs, parameters, derived values."""
    if language == "c":
        inputs, param, derived = "m->{}", "p->{}", "c->{}"
        reference = "r->{}"
    else:
        inputs, param, derived = 'm["{}"]', 'p["{}"]', 'd["{}"]'
        reference = 'r["{}"]'
    names = {s: inputs.format(s.name) for s in program.measurement}
    names.update({s: reference.format(s.name) for s in program.reference})
    names.update({s: param.format(s.name) for s, _ in program.parameters})
    names.update({s: derived.format(s.name) for s in program.derived})
    for a in program.init + program.body:
        names.setdefault(a.symbol, a.name)
    return names


def _context(spec, controller, program):
    c_names, py_names = _names(program, "c"), _names(program, "python")
    c_printer, py_printer = Float32CPrinter(c_names), Float32PythonPrinter(py_names)
    derived = set(program.derived)

    def lines(assignments):
        c_rows, py_rows = [], []
        for a in assignments:
            try:
                c_text, py_text = c_printer.expression(a.expr), py_printer.expression(a.expr)
            except EmitError as exc:
                raise EmitError(f"{'step' if a.named else 'temporary'} '{a.name}': {exc}") from None
            local = a.symbol not in derived
            c_rows.append({"target": c_names[a.symbol], "local": local, "c": c_text})
            py_rows.append({"target": py_names[a.symbol], "local": local, "py": py_text})
        return c_rows, py_rows
    c_init, py_init = lines(program.init)
    c_body, py_body = lines(program.body)

    output_unit = spec.inputs[0].unit if spec.inputs and spec.inputs[0].unit else "N m"
    model_docs = {p.name: (p.description, p.unit) for p in spec.parameters}
    parameters = []
    for symbol, value in program.parameters:
        doc, unit = CONTROL_DOCS.get(symbol.name) or model_docs.get(symbol.name, ("", ""))
        if unit is None:
            unit = output_unit
        parameters.append({"name": symbol.name, "c_value": c_float_literal(value),
                           "py_value": repr(float(value)), "doc": doc or "model parameter",
                           "unit": unit})
    law_derived = {s: e for s, e in _derived_exprs(program)}
    derived_rows = [{"name": s.name, "doc": f"set by init: {law_derived[s]}", "unit": ""}
                    for s in program.derived]
    functions = set(c_printer.functions_used) | {"fabsf", "isfinite"}
    return {
        "law_title": LAW_TITLES.get(program.law, program.law),
        "robot_name": spec.name,
        "robot_file": Path(spec.path).name,
        "controller_file": Path(controller.path).name,
        "output_unit": output_unit,
        "control_period_us": controller.period_us,
        "control_period_s": c_float_literal(controller.period),
        "control_period_py": repr(float(controller.period)),
        "c1": str(program.c1), "c2": str(program.c2),
        "c1_literal": c_float_literal(program.c1), "c2_literal": c_float_literal(program.c2),
        "exponent_note": _exponent_note(program),
        "measurement": _fields([_doc_row(s.name) for s in program.measurement]),
        "reference": _fields([_doc_row(s.name) for s in program.reference]),
        "measurement_names": [s.name for s in program.measurement],
        "reference_names": [s.name for s in program.reference],
        "measurement_tuple": repr(tuple(s.name for s in program.measurement)),
        "reference_tuple": repr(tuple(s.name for s in program.reference)),
        "parameters": _fields(parameters, len("params") + 1),
        "derived": _fields(derived_rows, max(len(p["name"]) for p in parameters)),
        "c_init": c_init, "c_body": c_body, "py_init": py_init, "py_body": py_body,
        "finite_terms": [f"isfinite({c_names[s]})" for s in program.measurement + program.reference],
        "pitch": c_names[program.pitch], "fall_limit": c_names[program.fall_limit],
        "torque_limit": c_names[program.torque_limit],
        "pitch_py": py_names[program.pitch], "fall_limit_py": py_names[program.fall_limit],
        "torque_limit_py": py_names[program.torque_limit],
        "torque_left": c_names[program.outputs["torque_left"]],
        "torque_right": c_names[program.outputs["torque_right"]],
        "libm_calls": ", ".join(sorted(f for f in functions if f != "isfinite")),
    }


def _derived_exprs(program):
    # The derived values' own assignments (after CSE they may read temporaries: show the law's).
    temps = {a.symbol: a.expr for a in program.init if not a.named}
    out = []
    for a in program.init:
        if a.named:
            expr = a.expr
            for _ in range(len(temps) + 1):
                expr = expr.xreplace(temps)
            out.append((a.symbol, expr))
    return out


def _doc_row(name):
    doc, unit = MEASUREMENT_DOCS.get(name, (name, ""))
    return {"name": name, "doc": doc, "unit": unit}


def _check_at_rest(source, law):
    """Run the generated reference once at rest (all inputs 0): a law that is not finite there
    would have the firmware cut the motors at the upright equilibrium; refuse to emit it."""
    module = types.ModuleType("twsb_controller_ref")
    exec(compile(source, REFERENCE_FILE, "exec"), module.__dict__)
    controller = module.Controller()
    zeros_m = {name: 0.0 for name in module.MEASUREMENT}
    zeros_r = {name: 0.0 for name in module.REFERENCE}
    out = controller.step(zeros_m, zeros_r)
    if out["status"] & module.STATUS_INVALID_INPUT or not all(
            math.isfinite(out[k]) for k in ("torque_left", "torque_right")):
        raise EmitError(f"the {law} law is not finite at rest (all inputs 0): the firmware would "
                        "cut the motors at the upright equilibrium; the generator cannot emit it")
