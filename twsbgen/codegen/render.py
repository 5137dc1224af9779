"""Render a controller :class:`~twsbgen.codegen.ir.Program` into files, through Jinja templates.

Target-agnostic: what differs between C and Python (printer, names, literals, comments, free-
text escaping) is in :mod:`.targets`. Each target has one cached Jinja environment with
StrictUndefined (a missing variable fails generation instead of printing nothing), trim_blocks,
lstrip_blocks and keep_trailing_newline, and a ``finalize`` that passes every piece of free text
from the input files (a :class:`FreeText`: names, units, descriptions, file names) through the
target's escaping function, so a template cannot print one raw. Output is a pure function of
the inputs: no timestamps, no paths, so a regeneration is byte-identical.
"""

from __future__ import annotations

import functools
import math
import types
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import jinja2

from .. import resources
from ..controllers import ControlLaw, build_law
from ..errors import TwsbError
from ..reports.folders import header_lines
from ..laws import LAWS
from ..spec import INPUT_UNIT, ControllerSpec, RobotSpec, law_param_fields
from . import fastatan2, fastpow, fastsincos
from .drive import drive_context
from .ir import Program, build_program
from .printers import EmitError, Float32PythonPrinter, c_float_literal, c_float_value, drop_unread
from . import targets
from .targets import C, MAKE_COMMENT, PYTHON, TARGETS, Target

if TYPE_CHECKING:     # the boards render through this module: no import at run time
    from ..boards import Board

__all__ = ["FreeText", "Generated", "generate", "generate_c", "generate_python", "generate_target", "board_files",
           "render_target", "environment", "TEMPLATES", "CONTROLLER_FILES", "REFERENCE_FILE"]

# templates/ of the source tree (checkout, editable install), else the package's copy.
TEMPLATES = resources.folder("templates")
CONTROLLER_FILES = tuple(name for _, name in C.templates)
REFERENCE_FILE = PYTHON.templates[0][1]


class FreeText(str):
    """Text from an input file: printed only through the target's escaping function."""

MEASUREMENT_DOCS = {
    "phi_left": ("left wheel angle", "rad"), "phi_right": ("right wheel angle", "rad"),
    "phi_left_dot": ("left wheel rate", "rad/s"), "phi_right_dot": ("right wheel rate", "rad/s"),
    "pitch": ("body pitch from upright, positive forward", "rad"),
    "pitch_rate": ("body pitch rate", "rad/s"),
    "position": ("position along the path", "m"), "velocity": ("velocity", "m/s"),
    "acceleration": ("acceleration", "m/s^2"),
}


def _control_docs(law):
    """The params struct's field docs, from the controller's field table and the law's own
    fields (one place each): {param: (doc, unit or None for the input's unit)}."""
    return {f.param: (f.param_doc or f.doc, None if f.unit == INPUT_UNIT else f.unit)
            for f in law_param_fields(law)}


@functools.lru_cache(maxsize=None)
def environment(target: str = "c", folder: str | None = None) -> jinja2.Environment:
    """The Jinja environment of ``target`` on templates/ of the twsbgen tree, or on ``folder``
    (a board family's own templates, Board.template_folder; a registered target's own,
    Target.template_folder)."""
    escape = TARGETS[target].escape
    loader = resources.template_loader() if folder is None else jinja2.FileSystemLoader(folder)
    env = jinja2.Environment(loader=loader,
                             undefined=jinja2.StrictUndefined, trim_blocks=True,
                             lstrip_blocks=True, keep_trailing_newline=True, autoescape=False,
                             finalize=lambda v: escape(v) if isinstance(v, FreeText) else v)
    env.filters["c_cos"] = lambda literal: _literal_of(math.cos, literal)
    env.filters["c_sin"] = lambda literal: _literal_of(math.sin, literal)
    env.filters["c_reciprocal"] = lambda literal: _literal_of(lambda x: 1.0 / x, literal)
    return env


def _literal_of(function, literal: str) -> str:
    """The C float literal of ``function`` (math.cos, math.sin, 1/x) at the float32 a C float literal
    (c_float_literal's 0.1F) reads as: a constant printed at generation time, so every target
    compares against the same bits (the safety layer's angles, without libm on the chip)."""
    return c_float_literal(function(float(c_float_value(literal))))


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
    def both(program, common):
        c_files = render_target(C, program, common, spec, controller)
        reference = render_target(PYTHON, program, common, spec, controller)
        _check_at_rest(reference[REFERENCE_FILE], program.law)
        return Generated(program, c_files, reference)
    return _print_law(spec, controller, law, both)


def _print_law(spec, controller, law, render, language=""):
    """``render(program, common context)`` of the law of ``controller`` (built when ``law`` is
    None), an EmitError naming the robot, the law and the file (and ``language``) if it fails."""
    if law is None:
        from ..model import derive
        law = build_law(derive(spec), controller)
    try:
        program = build_program(law)
        return render(program, _common_context(spec, controller, program))
    except EmitError as exc:
        raise EmitError(f"{spec.path}: cannot emit the {law.law} controller of "
                        f"{FreeText(Path(controller.path).name)}{language}: {exc}") from None


def render_target(target: Target, program: Program, common: dict, spec, controller) -> dict:
    """{file name: text} of ``target``'s templates for ``program``."""
    context = {**common, **_target_context(target, program, spec)}
    folder = None if target.template_folder is None else str(target.template_folder)
    return {name: _render(target.name, template, context,
                          target.comment(_header(name, spec, controller)), folder=folder)
            for template, name in target.templates}


def generate_target(spec: RobotSpec, controller: ControllerSpec, target: str,
                    law: ControlLaw | None = None) -> dict:
    """{file name: text} of the registered target ``target`` (codegen.targets.register): the
    controller printed from the same program as the C and the reference. EmitError as
    :func:`generate`; TwsbError for a target not registered."""
    chosen = targets.get(target)
    return _print_law(spec, controller, law,
                      lambda program, common: render_target(chosen, program, common, spec, controller),
                      f" as {target}")


def board_files(spec: RobotSpec, controller: ControllerSpec, board: Board,
                description=None) -> dict:
    """The board layer's files of the family ``board`` (without the controller), from its
    ``description`` (what board.description() gives: a board file's, or the family's default)."""
    if description is None:
        description = board.default_description()
    variables = {"control_period_us": controller.period_us,
                 "drive": (None if description is None else    # a family without a board file
                           drive_context(spec, description.trajectory, controller.period,
                                         description.drive)),
                 **board.context(spec, controller, description)}
    inputs = [(Path(spec.path).name, spec.digest), (Path(controller.path).name, controller.digest)]
    inputs += board.inputs(description)
    # A family of its own folder renders from there; the shipped ones from templates/board/.
    folder = None if board.template_folder is None else str(board.template_folder)
    prefix = "board/" if folder is None else ""
    regenerate = "Regenerate it with twsbgen emit-c (in the twsbgen tree: make regenerate)."
    files = {}
    for template, name in board.templates + board.user_files:
        user = (template, name) in board.user_files
        lines = (header_lines(name, inputs) + [regenerate] if not user else
                 [f"Written once by twsbgen emit-c for {board.name}: yours to edit; "
                  "emit-c never overwrites it."])
        comment = MAKE_COMMENT(lines) if name in ("Makefile", "CMakeLists.txt") else C.comment(lines)
        files[name] = _render("c", prefix + template, variables, comment,
                              header_comment_user=comment, folder=folder)
    for template, name in board.python_templates:
        comment = PYTHON.comment(header_lines(name, inputs) + [regenerate])
        files[name] = _render("python", prefix + template, variables, comment, folder=folder)
    return files


def generate_c(spec: RobotSpec, controller: ControllerSpec, board: Board,
               law: ControlLaw | None = None, description=None) -> dict:
    """{file name: text} of ``emit-c --board``: the controller and the board layer of the
    family ``board`` (twsbgen.boards.get(name)) from its ``description``."""
    if description is None:
        description = board.default_description()
    board.check(description, controller, spec)     # a bad board file fails before the law is built
    files = dict(generate(spec, controller, law).controller)
    files.update(board_files(spec, controller, board, description))
    return files


def generate_python(spec: RobotSpec, controller: ControllerSpec,
                    law: ControlLaw | None = None) -> dict:
    """{file name: text} of ``emit-py``: twsb_controller_ref.py."""
    return dict(generate(spec, controller, law).reference)


# -- context ------------------------------------------------------------------------------

def _render(target, template, context, header_comment, folder=None, **extra):
    try:
        return environment(target, folder).get_template(template).render(
            header_comment=header_comment, **context, **extra)
    except jinja2.TemplateNotFound as exc:
        raise TwsbError(f"template {exc.name} is missing from {folder or TEMPLATES}") from None


def _header(name, spec, controller):
    lines = header_lines(name, [(Path(spec.path).name, spec.digest),
                                (Path(controller.path).name, controller.digest)])
    return lines + ["Regenerate it with twsbgen emit-c / emit-py (in the twsbgen tree: make regenerate)."]


def _fields(rows, width=0):
    """Padding that aligns the trailing comments: pad (after the name) and value_pad (after
    the name and its value, for a dict entry)."""
    width = max([width] + [len(r["name"]) for r in rows])
    value_width = max((len(r["name"]) + len(r.get("value", "")) for r in rows), default=0)
    for r in rows:
        r["pad"] = width - len(r["name"]) + 1
        r["value_pad"] = value_width - len(r["name"]) - len(r.get("value", "")) + 1
    return rows


def _trim_note(spec, program):
    """The header's words on the trim the law regulates about."""
    if not program.trim_pitch and not any(program.hold):
        return "the robot balances upright, with no holding input"
    held = (f"; each wheel adds the command that holds it there, {program.hold[0]:.6g} and "
            f"{program.hold[1]:.6g} {_output_unit(spec)}" if any(program.hold)
            and not LAWS[program.law].compensation else
            "; the model compensation holds it there" if any(program.hold) else "")
    return (f"the robot rests at pitch {program.trim_pitch:.7g} rad (its trim), so the pitch "
            f"reference is that pitch plus the clamped outer loop{held}")


def _exponent_note(program):
    law = LAWS[program.law]
    if law.power(program.c1) is None:
        return f"unused by the {law.label} law"
    notes = []
    for name, c in (("c1", program.c1), ("c2", program.c2)):
        power = law.power(c)
        if power.is_Integer:
            how = "products"
        elif power.q == 2:
            how = "sqrtf"
        elif fastpow.served(power):
            how = f"twsb_powf (max relative error {fastpow.bound(power):.1e})"
        else:
            how = "powf"
        notes.append(f"{name} = {c}, |e|^({power}) by {how}")
    return "; ".join(notes)


def _names(program, target: Target):
    """Symbol -> text for the printer: struct fields for inputs, parameters, derived values;
    locals for the rest."""
    fmt = target.names
    names = {s: fmt["measurement"].format(s.name) for s in program.measurement}
    names.update({s: fmt["reference"].format(s.name) for s in program.reference})
    names.update({s: fmt["parameter"].format(s.name) for s, _ in program.parameters})
    names.update({s: fmt["derived"].format(s.name) for s in program.derived})
    names.update({s: fmt["derived"].format(s.name) for s, _ in program.state})
    for a in program.init + program.body:
        names.setdefault(a.symbol, a.name)
    return names


def _target_context(target: Target, program: Program, spec) -> dict:
    """What the templates of ``target`` print: assignments, parameter rows, guards."""
    names = _names(program, target)
    printer = target.printer(names)
    derived = set(program.derived)

    def lines(assignments, keep=()):
        # One function's straight-line code: the printer sees through its earlier values
        # (locals, and the struct fields init stores) to print their multiply-adds explicitly;
        # a local only such a fusion read is then dropped (``keep``: the template's reads).
        printer.begin_function()
        rows = []
        for a in assignments:
            try:
                code = printer.expression(a.expr)
            except EmitError as exc:
                raise EmitError(f"{'step' if a.named else 'temporary'} '{a.name}': {exc}") from None
            printer.define(a.symbol, a.expr)
            rows.append({"target": names[a.symbol], "local": a.symbol not in derived, "code": code})
        return drop_unread(rows, {names[s] for s in keep}, lambda row: row["local"])

    output_unit = _output_unit(spec)
    model_docs = {p.name: (p.description, p.unit) for p in spec.parameters}
    control_docs = _control_docs(program.law)
    parameters = []
    for symbol, value in program.parameters:
        doc, unit = control_docs.get(symbol.name) or model_docs.get(symbol.name, ("", ""))
        parameters.append({"name": symbol.name, "value": target.literal(value),
                           "doc": FreeText(doc or "model parameter"),
                           "unit": FreeText(output_unit if unit is None else unit)})
    # What twsb_controller_init checks before it accepts the params (a NaN limit would never
    # cut the motors): every value finite, gains >= 0, limits, thresholds and scales > 0.
    checks = {f.param: f.check for f in law_param_fields(program.law)}
    zero = target.literal(0.0)
    param_checks = []
    for symbol, _ in program.parameters:
        name = names[symbol]
        test = target.finite.format(name)
        check = checks.get(symbol.name)
        if check == "gain":
            test += f"{target.conjunction} ({name} >= {zero})"
        elif check is not None:
            test += f"{target.conjunction} ({name} > {zero})"
        param_checks.append(test)
    law_derived = dict(_derived_exprs(program))
    derived_rows = [{"name": s.name, "doc": f"set by init: {law_derived[s]}", "unit": ""}
                    for s in program.derived]
    # the law's own state (PID's integral): a struct field too, zeroed by init
    derived_rows += [{"name": s.name, "doc": "law state: 0 at init, stored after each step "
                      "whose torques pass the guards", "unit": ""} for s, _ in program.state]
    guards = program.guards
    body = lines(program.body, list(program.outputs.values()) + [n for _, n in program.state])
    printer.begin_function()
    fall = printer.expression(guards.fall)
    # The step's exponents get twsb_powf tables; init's others take its general path.
    step_powers = sorted(getattr(printer, "powers_used", ()))
    init = lines(program.init)
    used = set(getattr(printer, "functions_used", ()))
    return {
        "init": init, "body": body,
        "parameters": _fields(parameters, len("params") + 1),
        "derived": _fields(derived_rows, max(len(p["name"]) for p in parameters)),
        "fall": fall,
        "state": [{"target": names[st], "next": names[nx], "zero": zero} for st, nx in program.state],
        "torque_limit": names[guards.limit],
        "torque_left": names[program.outputs["torque_left"]],
        "torque_right": names[program.outputs["torque_right"]],
        "input_fields": [names[s] for s in program.measurement + program.reference],
        "param_checks": param_checks,
        "libm_calls": ", ".join(sorted({f for f in used if not f.startswith("twsb_")}
                                       | {"fabsf"})),
        "fast_pow": "twsb_powf" in used,
        **_fast_pow_context(step_powers, python=isinstance(printer, Float32PythonPrinter)),
        "fast_sincos": bool(used & {"twsb_sinf", "twsb_cosf"}),
        "fast_sincos_bound": fastsincos.BOUND_TEXT,
    }


def _fast_pow_context(exponents, python=False) -> dict:
    """What templates/c/fast_pow.c.j2 prints (python: templates/python/fast_pow.py.j2): the
    bounds, and fastpow.table(a) of each float32 exponent in ``exponents``, as C literals (as
    Python floats, exact: every value is a float32), three entries a line."""
    literal = (lambda v: repr(float(v))) if python else c_float_literal
    hexadecimal = "0x{:08x}" if python else "0x{:08x}u"
    per_octave = 1 << fastpow.TABLE_BITS
    scale_shift = 23 + (fastpow.OCTAVES.bit_length() - 1)
    tables = []
    for a in exponents:
        t = fastpow.table(a)
        entries = [(f"({literal(i)}, {literal(p)})" if python else
                    f"{{ {literal(i)}, {literal(p)} }}") for i, p in t.entries]
        rows = [", ".join(entries[i:i + 3]) + "," for i in range(0, len(entries), 3)]
        if not python:
            rows[-1] = rows[-1][:-1]
        tables.append({"exponent": literal(a), "rows": rows, "first": fastpow.first(t),
                       "coefficients": [literal(c) for c in t.coefficients],
                       "scales": [[literal(v) for v in row] for row in t.scales]})
    layout = {"bits": fastpow.TABLE_BITS, "per_octave": per_octave,
              "low_octave": fastpow.LOW_OCTAVE, "octaves": fastpow.OCTAVES,
              "high_octave": fastpow.LOW_OCTAVE + fastpow.OCTAVES - 1,
              "low_bits": hexadecimal.format((127 + fastpow.LOW_OCTAVE) << 23),
              "span": hexadecimal.format(fastpow.OCTAVES << 23), "shift": 23 - fastpow.TABLE_BITS,
              "entries": fastpow.OCTAVES * per_octave, "coefficients": fastpow.COEFFICIENTS,
              "scale_shift": scale_shift,
              "low_scale": fastpow.LOW_SCALE, "high_scale": fastpow.HIGH_SCALE,
              "scale_rows": fastpow.HIGH_SCALE - fastpow.LOW_SCALE + 1,
              "scale_bias": hexadecimal.format((-fastpow.LOW_SCALE << scale_shift) % 2**32),
              "offset_mask": hexadecimal.format((fastpow.OCTAVES << 23) - 1)}
    return {"fast_pow_bound": fastpow.BOUND_TEXT, "table_bound": f"{fastpow.TABLE_BOUND:.1e}",
            "pow_tables": tables, "pow_layout": layout}


def _fast_source(name, context) -> str:
    """The C text of templates/c/``name``.c.j2 after the multiply-adds and the float bits it
    uses (needs <math.h> and <stdint.h>)."""
    return (_render("c", "c/fmaf.c.j2", {}, "") + _render("c", "c/float_bits.c.j2", {}, "")
            + _render("c", f"c/{name}.c.j2", context, ""))


def _fast_reference(name, context) -> types.ModuleType:
    """templates/python/``name``.py.j2 after the multiply-adds, run in a module of its own: its
    namespace (for the tests that hold it to the C's bits)."""
    source = ("import math\nimport struct\n\nimport numpy as np\nf32 = np.float32\n"
              + _render("python", "python/fmaf.py.j2", {}, "")
              + "\n" + _render("python", f"python/{name}.py.j2", context, ""))
    module = types.ModuleType(f"twsb_{name}_ref")
    exec(compile(source, f"twsb_{name}_ref.py", "exec"), module.__dict__)
    return module


def fast_pow_source(exponents=()) -> str:
    """The C text of twsb_powf and its helpers, as the controller includes it, with tables for
    the float32 ``exponents`` (for tests and benchmarks that call it alone; it needs <math.h>
    and <stdint.h>)."""
    return _fast_source("fast_pow", _fast_pow_context(exponents))


def fast_pow_reference(exponents=()):
    """The Python references' twsb_powf (templates/python/fast_pow.py.j2) with tables for the
    float32 ``exponents``, run in a module of its own: its namespace (for the tests that hold
    it to the C's bits)."""
    return _fast_reference("fast_pow", _fast_pow_context(exponents, python=True))


def fast_sincos_reference():
    """The Python references' twsb_sincosf (templates/python/fast_sincos.py.j2), run in a module
    of its own: its namespace (for the tests that hold it to the C's bits)."""
    return _fast_reference("fast_sincos", {})


def fast_sincos_source() -> str:
    """The C text of twsb_sincosf, twsb_sinf and twsb_cosf, as the controller includes it
    (needs <math.h> and <stdint.h>)."""
    return _fast_source("fast_sincos", {"fast_sincos_bound": fastsincos.BOUND_TEXT})


def fast_atan2_reference():
    """The Python references' twsb_atan2f (templates/python/fast_atan2.py.j2), run in a module
    of its own: its namespace (for the tests that hold it to the C's bits)."""
    return _fast_reference("fast_atan2", {})


def fast_atan2_source() -> str:
    """The C text of twsb_atan2f, as the estimator includes it (needs <math.h> and
    <stdint.h>)."""
    return _fast_source("fast_atan2", {"fast_atan2_bound": fastatan2.BOUND_TEXT})


def _output_unit(spec):
    return spec.inputs[0].unit if spec.inputs and spec.inputs[0].unit else "N m"


def _common_context(spec, controller, program) -> dict:
    """What every target prints the same way (free text marked for escaping)."""
    return {
        "law_title": LAWS[program.law].title,
        "robot_name": FreeText(spec.name),
        "robot_file": FreeText(Path(spec.path).name),
        "controller_file": FreeText(Path(controller.path).name),
        "output_unit": FreeText(_output_unit(spec)),
        "control_period_us": controller.period_us,
        "control_period_s": C.literal(controller.period),
        "control_period_py": PYTHON.literal(controller.period),
        "c1": str(program.c1), "c2": str(program.c2),
        "c1_literal": C.literal(program.c1), "c2_literal": C.literal(program.c2),
        "exponent_note": _exponent_note(program),
        "trim_note": _trim_note(spec, program),
        "trim_pitch_literal": C.literal(program.trim_pitch),
        "measurement": _fields([_doc_row(s.name) for s in program.measurement]),
        "reference": _fields([_doc_row(s.name) for s in program.reference]),
        "measurement_names": [s.name for s in program.measurement],
        "reference_names": [s.name for s in program.reference],
        "measurement_tuple": repr(tuple(s.name for s in program.measurement)),
        "reference_tuple": repr(tuple(s.name for s in program.reference)),
    }


def _derived_exprs(program):
    # The derived values' own assignments (after CSE they may read temporaries or the terms
    # hoisted before them: show them in the parameters).
    temps = {a.symbol: a.expr for a in program.init}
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
    would have the firmware cut the motors at the upright equilibrium; refuse to emit it.
    The source holds free text only through the target's escaping (see FreeText)."""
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
