"""Load and validate robot and controller descriptions (TOML).

Expressions in a description are parsed with :mod:`ast` and translated node by node into
SymPy; they are never evaluated. Only declared names, numbers, ``+ - * / **``, unary minus and
the functions in :data:`FUNCTIONS` are accepted. Anything else raises :class:`SpecError`
naming the file, the key and the offending token. See docs/robot-spec.md.
"""

from __future__ import annotations

import ast
import dataclasses
import hashlib
import math
import os
import re
import stat
import tomllib
from dataclasses import dataclass
from pathlib import Path

from .errors import SpecError
from .laws import LAWS
from .laws.base import INPUT_UNIT, Field
from .text import MAX_DESCRIPTION, MAX_UNIT, visible
from .units import parameter_to_si, require_si

ROBOT_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}\Z")

# Whitelisted functions of spec expressions and the SymPy function each one builds (by name:
# SymPy is imported where expressions are parsed, so that a plain description, robot_summary,
# needs none).
FUNCTIONS = {
    "sin": "sin", "cos": "cos", "tan": "tan", "exp": "exp", "log": "log",
    "sqrt": "sqrt", "abs": "Abs", "sign": "sign",
}
CONSTANTS = {"pi": "pi"}

# Budgets: what a description may ask of the parser and of SymPy before it is refused with a
# clear error, instead of hanging or exhausting memory (a robot needs far less than this).
MAX_FILE_BYTES = 1 << 20         # a description file
MAX_EXPRESSION = 10_000          # characters of one expression
MAX_NODES = 2_000                # syntax-tree nodes of one expression
MAX_DEPTH = 200                  # nesting depth of one expression (a flat sum of n terms is n deep)
MAX_CONSTANT = 1e15              # magnitude of a number written in an expression
MAX_POWER = 64                   # |integer exponent| of a power of a symbolic base
MAX_TERMS = 100_000              # size (tree nodes) of a definition or energy after substitution
# Units whose parameters are physical sizes: they must be strictly positive.
POSITIVE_UNITS = {"kg", "m", "kg m^2", "kg*m^2", "kg m2"}


def _positive_kind(unit):
    """"mass", "length" or "inertia" for an SI unit of a physical size, else None."""
    compact = unit.replace("**", "^").replace("*", "").replace(" ", "")
    return {"kg": "mass", "m": "length", "kgm^2": "inertia", "kgm2": "inertia"}.get(compact)


def free_text(value, path, key, limit):
    """A unit or description: a single printable line of at most ``limit`` characters."""
    if isinstance(value, bool) or not isinstance(value, (str, int, float)):
        raise SpecError(path, key, f"expected text, got {type(value).__name__}")
    text = str(value)
    if not text.isprintable():
        raise SpecError(path, key, f"'{visible(text[:60])}' is not a single printable line "
                        "(no newlines or control characters)")
    if len(text) > limit:
        raise SpecError(path, key, f"is {len(text)} characters long (at most {limit})")
    return text


def _ordinal(node):
    return f" at column {node.col_offset + 1}" if hasattr(node, "col_offset") else ""


def parse_expression(text, symbols, path, key):
    """Translate the expression string ``text`` into SymPy using only ``symbols`` (name -> expr).

    Raises SpecError(path, key, ...) on anything outside the grammar.
    """
    import sympy as sp
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise SpecError(path, key, f"expected an expression string, got {type(text).__name__}")
    if not isinstance(text, str):
        if not math.isfinite(text):
            raise SpecError(path, key, f"number {text} is not finite")
        return sp.Integer(text) if isinstance(text, int) else sp.Float(text)
    source = text.strip()
    if not source:
        raise SpecError(path, key, "empty expression")
    stray = next((ch for ch in source if not (32 <= ord(ch) < 127)), None)
    if stray is not None:
        raise SpecError(path, key, f"character '{visible(stray)}' at column "
                        f"{source.index(stray) + 1} is not allowed (expressions are ASCII)")
    if len(source) > MAX_EXPRESSION:
        raise SpecError(path, key, f"expression is {len(source)} characters long "
                        f"(at most {MAX_EXPRESSION})")
    try:
        tree = ast.parse(source, mode="eval")
    except (SyntaxError, RecursionError, MemoryError) as exc:
        raise SpecError(path, key, f"cannot parse {visible(source[:80])!r}: "
                        f"{getattr(exc, 'msg', 'too deeply nested')}") from None
    if sum(1 for _ in ast.walk(tree)) > MAX_NODES:
        raise SpecError(path, key, f"expression has more than {MAX_NODES} terms")
    stack = [(tree, 0)]
    while stack:
        node, depth = stack.pop()
        if depth > MAX_DEPTH:
            raise SpecError(path, key, f"expression is nested more than {MAX_DEPTH} deep")
        stack += [(child, depth + 1) for child in ast.iter_child_nodes(node)]

    def build(node):
        if isinstance(node, ast.Expression):
            return build(node.body)
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise SpecError(path, key, f"{node.value!r} is not a number{_ordinal(node)}")
            if isinstance(node.value, float) and not math.isfinite(node.value):
                raise SpecError(path, key, f"number {node.value} is not finite")
            if abs(node.value) > MAX_CONSTANT:
                raise SpecError(path, key, f"number {node.value:.6g} is larger than "
                                f"{MAX_CONSTANT:g}{_ordinal(node)}")
            return sp.Integer(node.value) if isinstance(node.value, int) else sp.Float(repr(node.value))
        if isinstance(node, ast.Name):
            if node.id in symbols:
                return symbols[node.id]
            if node.id in CONSTANTS:
                return getattr(sp, CONSTANTS[node.id])
            if node.id in FUNCTIONS:
                raise SpecError(path, key, f"function '{node.id}' used without a call")
            raise SpecError(path, key, f"unknown name '{node.id}'{_ordinal(node)}")
        if isinstance(node, ast.BinOp):
            left, right = build(node.left), build(node.right)
            op = type(node.op)
            if op is ast.Add:
                return left + right
            if op is ast.Sub:
                return left - right
            if op is ast.Mult:
                return left * right
            if op is ast.Div:
                if right.is_zero:
                    raise SpecError(path, key, f"division by zero in '{visible(ast.unparse(node))}'")
                return left / right
            if op is ast.Pow:
                return _power(left, right, node)
            hint = " (use ** for powers)" if op is ast.BitXor else ""
            raise SpecError(path, key, f"operator '{ast.unparse(node)}' is not allowed{hint}")
        if isinstance(node, ast.UnaryOp) and isinstance(node.op, (ast.USub, ast.UAdd)):
            value = build(node.operand)
            return -value if isinstance(node.op, ast.USub) else value
        if isinstance(node, ast.Call):
            if not isinstance(node.func, ast.Name):
                raise SpecError(path, key, f"call of '{ast.unparse(node.func)}' is not allowed")
            name = node.func.id
            if name not in FUNCTIONS:
                allowed = ", ".join(sorted(FUNCTIONS))
                raise SpecError(path, key, f"function '{name}' is not allowed (allowed: {allowed})")
            if node.keywords or len(node.args) != 1:
                raise SpecError(path, key, f"function '{name}' takes exactly one argument")
            return getattr(sp, FUNCTIONS[name])(build(node.args[0]))
        if isinstance(node, ast.Attribute):
            raise SpecError(path, key, f"attribute access '{ast.unparse(node)}' is not allowed")
        if isinstance(node, ast.Lambda):
            raise SpecError(path, key, "lambda is not allowed")
        token = ast.unparse(node) if hasattr(ast, "unparse") else type(node).__name__
        raise SpecError(path, key, f"'{token}' is not allowed in an expression")

    def _power(base, exponent, node):
        # Fold powers safely: 10**10**10 or x**10**10 would hang SymPy or exhaust memory.
        where = f"'{visible(ast.unparse(node))}'"
        if not exponent.is_number:
            return base ** exponent
        if not exponent.is_real or abs(float(exponent)) > MAX_POWER:
            raise SpecError(path, key, f"exponent in {where} is larger than {MAX_POWER}")
        if base.is_number:
            if base.is_zero and float(exponent) <= 0:
                raise SpecError(path, key, f"division by zero in {where}")
            magnitude = abs(float(exponent)) * math.log10(max(abs(complex(base)), 1e-300))
            if magnitude > 300:
                raise SpecError(path, key, f"{where} is larger than 1e300")
        return base ** exponent

    try:
        value = build(tree)
    except RecursionError:
        raise SpecError(path, key, "expression is nested too deeply") from None
    if value.has(sp.zoo, sp.oo, -sp.oo, sp.nan):
        raise SpecError(path, key, f"'{visible(source[:80])}' is not finite (a division by zero or log(0)?)")
    _check_size(value, path, key)
    return value


def expression_size(expr) -> int:
    """Nodes of ``expr`` as a tree (a shared subexpression counts each time it is used),
    computed on the DAG, so that an exponentially large tree is measured in linear time."""
    sizes = {}
    stack = [expr]
    while stack:
        e = stack[-1]
        if e in sizes:
            stack.pop()
            continue
        pending = [a for a in e.args if a not in sizes]
        if pending:
            stack += pending
            continue
        stack.pop()
        sizes[e] = 1 + sum(sizes[a] for a in e.args)
    return sizes[expr]


def _check_size(expr, path, key):
    size = expression_size(expr)
    if size > MAX_TERMS:
        raise SpecError(path, key, f"expands to {size} terms after substituting the definitions "
                        f"(at most {MAX_TERMS}); simplify it or split it")


NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]{0,63}\Z")


def _identifier(name, path, key):
    # ASCII only: Python's parser folds Unicode names by NFKC (h-with-stroke reads as h), so
    # a non-ASCII name could silently alias another.
    if not isinstance(name, str) or not NAME.match(name):
        raise SpecError(path, key, f"'{visible(name)}' is not a valid name (ASCII letters, "
                        "digits and _, starting with a letter, at most 64 characters)")
    if name in FUNCTIONS or name in CONSTANTS:
        raise SpecError(path, key, f"'{name}' is reserved (a function or constant name)")
    return name


def read_toml(path):
    """(data, sha256 of the bytes) of a TOML file; SpecError naming the file on any problem."""
    path = Path(path)
    try:
        # Regular files only (a FIFO would block, /dev/zero never ends), and a bounded size.
        with open(path, "rb", opener=lambda p, flags: os.open(p, flags | os.O_NONBLOCK)) as f:
            info = os.fstat(f.fileno())
            if not stat.S_ISREG(info.st_mode):
                raise SpecError(path, None, "not a regular file")
            text = f.read(MAX_FILE_BYTES + 1)
    except OSError as exc:
        raise SpecError(path, None, f"cannot read: {exc.strerror or exc}") from None
    if len(text) > MAX_FILE_BYTES:
        raise SpecError(path, None, f"file is larger than {MAX_FILE_BYTES} bytes")
    try:
        return tomllib.loads(text.decode("utf-8")), hashlib.sha256(text).hexdigest()
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SpecError(path, None, f"malformed TOML: {exc}") from None


def table(data, key, path, required=True):
    """data[key] as a table ({} when absent and not required); SpecError otherwise."""
    value = data.get(key)
    if value is None:
        if required:
            raise SpecError(path, key, "missing section")
        return {}
    if not isinstance(value, dict):
        raise SpecError(path, key, "expected a table")
    return value


def number(value, path, key):
    """value as a finite float; SpecError(path, key) for anything else (bools included)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(path, key, f"expected a number, got {value!r}")
    if not math.isfinite(value):
        raise SpecError(path, key, f"value {value} is not finite")
    return float(value)


@dataclass(frozen=True)
class Parameter:
    """A named constant of the robot. value is SI; unit is SI (a value the file gives in another
    unit is converted on loading, twsbgen.units, and ``given`` keeps what was written, "50 mm")."""
    name: str
    value: float  # SI
    unit: str
    description: str
    given: str = ""


@dataclass(frozen=True)
class Declared:
    """A coordinate, input or disturbance: a name with its unit and description; an input may
    declare ``limit``, the largest |value| its actuator takes (in its unit)."""
    name: str
    unit: str
    description: str
    limit: float | None = None


# Roles that place the cascade's measurements in q: x = R (left + right) / 2, pitch (three
# coordinates), or x = R wheel, pitch (two coordinates: the mean wheel angle and the pitch).
SLOT_ROLES = ("left_wheel", "right_wheel", "pitch")
ROLES = SLOT_ROLES + ("wheel", "wheel_radius")
ACCEPTED_STRUCTURES = ("3 coordinates with roles left_wheel, right_wheel, pitch and 2 inputs "
                       "(left, right); or 2 coordinates with roles wheel (the mean wheel angle), "
                       "pitch and 1 input (a common command) or 2 inputs (left, right)")


@dataclass(frozen=True)
class Structure:
    """How the cascade's law meets a planar two-wheeled robot (docs/robot-spec.md, "Structures").

    kind: "wheels" (q holds both wheel angles and the pitch, 2 inputs) or "mean_wheel" (q holds
    the mean wheel angle and the pitch, 1 or 2 inputs). left, right, pitch: indices in q of the
    coordinates the law reads as phi_left, phi_right and pitch (left == right == the mean wheel
    for "mean_wheel": both wheels read it). n: coordinates; inputs: robot inputs (m).
    """
    kind: str
    n: int
    left: int
    right: int
    pitch: int
    inputs: int

    @property
    def slots(self) -> tuple:
        return self.left, self.right, self.pitch

    @property
    def measurement_indices(self) -> tuple:
        """Indices in x = [q, q'] (2n) of the law's six measurements [phi_left, phi_right,
        phi_left_dot, phi_right_dot, pitch, pitch_rate]."""
        n = self.n
        return (self.left, self.right, n + self.left, n + self.right, self.pitch, n + self.pitch)

    @property
    def input_map(self):
        """U (m x 2): the robot's inputs u = U [torque_left, torque_right]. Two inputs: each wheel
        its own (U = I); one input: the common command, the mean of the two."""
        import numpy as np
        return np.eye(2) if self.inputs == 2 else np.array([[0.5, 0.5]])

    @property
    def has_differential(self) -> bool:
        """Whether q holds a differential wheel mode (the heading), phi_left - phi_right."""
        return self.kind == "wheels"


def robot_structure(spec) -> Structure:
    """The :class:`Structure` of ``spec`` (its roles, coordinates and inputs); SpecError naming
    the file and key, with what would be accepted, for any other structure."""
    roles, path = spec.roles, spec.path
    n, m = len(spec.coordinates), len(spec.inputs)
    index = {c.name: i for i, c in enumerate(spec.coordinates)}
    if "wheel_radius" not in roles:
        raise SpecError(path, "roles", "the controller needs the role wheel_radius")
    if "pitch" not in roles:
        raise SpecError(path, "roles", f"the controller needs the role pitch ({ACCEPTED_STRUCTURES})")
    if "left_wheel" in roles and roles.get("left_wheel") == roles.get("right_wheel"):
        raise SpecError(path, "roles.right_wheel", f"'{roles['left_wheel']}' is both left_wheel and "
                        "right_wheel: a mean wheel angle takes the role wheel (x = R wheel), "
                        "and the robot then has 2 coordinates")
    if "wheel" in roles:
        if {"left_wheel", "right_wheel"} & set(roles):
            raise SpecError(path, "roles.wheel", "give either wheel (2 coordinates) or left_wheel "
                            f"and right_wheel (3 coordinates), not both ({ACCEPTED_STRUCTURES})")
        if n != 2 or m not in (1, 2):
            raise SpecError(path, "coordinates" if n != 2 else "inputs",
                            f"the role wheel needs 2 coordinates and 1 or 2 inputs, got {n} and {m} "
                            f"({ACCEPTED_STRUCTURES})")
        w = index[roles["wheel"]]
        kind, left, right = "mean_wheel", w, w
    else:
        missing = [r for r in SLOT_ROLES if r not in roles]
        if missing:
            raise SpecError(path, "roles", f"the controller needs roles {', '.join(missing)} "
                            f"({ACCEPTED_STRUCTURES})")
        if n != 3 or m != 2:
            raise SpecError(path, "coordinates" if n != 3 else "inputs",
                            f"the roles left_wheel, right_wheel, pitch need 3 coordinates and 2 "
                            f"inputs, got {n} and {m} ({ACCEPTED_STRUCTURES})")
        kind, left, right = "wheels", index[roles["left_wheel"]], index[roles["right_wheel"]]
    pitch = index[roles["pitch"]]
    if pitch in (left, right):
        raise SpecError(path, "roles.pitch", f"'{roles['pitch']}' is also a wheel coordinate")
    return Structure(kind, n, left, right, pitch, m)


@dataclass
class RobotSpec:
    """A parsed robot description: all expressions are SymPy, with definitions substituted.

    ``input_forces`` and ``disturbance_forces`` hold one generalized force per coordinate. A
    :func:`robot_summary` has the fields of EXPRESSION_FIELDS None (:attr:`has_expressions`);
    :func:`with_expressions` gives the whole description.
    """
    path: Path
    name: str
    description: str
    parameters: list[Parameter]
    coordinates: list[Declared]
    inputs: list[Declared]
    disturbances: list[Declared]
    symbols: dict            # name -> sympy.Symbol (parameters, coordinates, velocities, inputs, disturbances)
    definitions: dict        # name -> sympy expression (definitions already substituted)
    kinetic: object          # sympy.Expr
    potential: object        # sympy.Expr
    input_forces: list
    disturbance_forces: list
    outputs: dict            # name -> sympy expression
    roles: dict              # left_wheel, right_wheel, pitch, wheel_radius -> names
    reference: dict          # optional printed equations to compare with
    digest: str              # sha256 of the file bytes

    @property
    def has_expressions(self) -> bool:
        return self.kinetic is not None

    @property
    def q(self):
        return [self.symbols[c.name] for c in self.coordinates]

    @property
    def qd(self):
        return [self.symbols[c.name + "_dot"] for c in self.coordinates]

    @property
    def u(self):
        return [self.symbols[i.name] for i in self.inputs]

    @property
    def xi(self):
        return [self.symbols[d.name] for d in self.disturbances]

    @property
    def p(self):
        return [self.symbols[p.name] for p in self.parameters]

    @property
    def parameter_values(self):
        return {p.name: p.value for p in self.parameters}

    @property
    def structure(self) -> Structure:
        """How the law's measurements and torques meet this robot (:func:`robot_structure`)."""
        return robot_structure(self)

    @property
    def slots(self) -> tuple:
        """Indices in q of the coordinates read as left wheel, right wheel and pitch (both
        wheels read the mean wheel angle of a 2-coordinate robot)."""
        return self.structure.slots

    @property
    def input_limits(self) -> list:
        """The declared limit of each input (its unit), None where an input declares none."""
        return [i.limit for i in self.inputs]

    @property
    def command_label(self) -> str:
        """The wheel commands in words, with the inputs' names and unit: "wheel command vl, vr (V)"."""
        return f"wheel command {', '.join(i.name for i in self.inputs)} ({self.command_unit})"

    @property
    def command_unit(self) -> str:
        """The unit of the law's wheel commands: the inputs' unit ("N m" when none is given)."""
        return self.inputs[0].unit if self.inputs and self.inputs[0].unit else "N m"

    @property
    def wheel_radius_index(self) -> int:
        """Index in the parameter vector p of the parameter with the role wheel_radius."""
        if "wheel_radius" not in self.roles:
            raise SpecError(self.path, "roles", "the controller needs the role wheel_radius")
        return [p.name for p in self.parameters].index(self.roles["wheel_radius"])

    @property
    def wheel_radius(self) -> float:
        """The wheel radius (m): the nominal value of the wheel_radius parameter."""
        return self.parameters[self.wheel_radius_index].value


def _declared(data, section, path, required=True):
    entries = []
    for name, info in table(data, section, path, required).items():
        key = f"{section}.{name}"
        _identifier(name, path, key)
        if isinstance(info, str):
            info = {"description": info}
        if not isinstance(info, dict):
            raise SpecError(path, key, "expected a table with unit and description")
        allowed = ("unit", "description") + (("limit",) if section == "inputs" else ())
        for field in info:
            if field not in allowed:
                raise SpecError(path, f"{key}.{field}", f"unknown key ({', '.join(allowed)})")
        limit = None
        if "limit" in info:
            limit = number(info["limit"], path, key + ".limit")
            if limit <= 0:
                raise SpecError(path, key + ".limit", f"must be a positive number, got {limit:g}")
        unit = free_text(info.get("unit", ""), path, key + ".unit", MAX_UNIT)
        require_si(unit, path, key + ".unit", f"{section[:-1]} {name}")
        entries.append(Declared(name, unit,
                                free_text(info.get("description", ""), path, key + ".description",
                                          MAX_DESCRIPTION), limit))
    return entries


def load_robot(path) -> RobotSpec:
    """Read and validate a robot description. Raises SpecError on any problem."""
    import sympy as sp
    path = Path(path)
    data, digest = read_toml(path)
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not ROBOT_NAME.match(name):
        raise SpecError(path, "name", f"'{visible(name)}' is not a valid robot name (ASCII "
                        "letters, digits, _ and -, starting with a letter, at most 64 characters)")

    parameters = []
    for pname, info in table(data, "parameters", path).items():
        key = f"parameters.{pname}"
        _identifier(pname, path, key)
        if not isinstance(info, dict):
            info = {"value": info}
        if "value" not in info:
            raise SpecError(path, key, "missing value")
        value = number(info["value"], path, key + ".value")
        unit = free_text(info.get("unit", ""), path, key + ".unit", MAX_UNIT)
        value, unit, given = parameter_to_si(value, unit, path, key + ".unit")
        if _positive_kind(unit) and value <= 0:
            raise SpecError(path, key, f"{_positive_kind(unit)} must be positive, got "
                            f"{given or value}")
        parameters.append(Parameter(pname, value, unit, free_text(
            info.get("description", ""), path, key + ".description", MAX_DESCRIPTION), given))

    coordinates = _declared(data, "coordinates", path)
    if not coordinates:
        raise SpecError(path, "coordinates", "no generalized coordinates declared")
    inputs = _declared(data, "inputs", path)
    disturbances = _declared(data, "disturbances", path, required=False)

    symbols = {}

    def declare(sym_name, key, **assumptions):
        if sym_name in symbols:
            raise SpecError(path, key, f"name '{sym_name}' is declared twice")
        symbols[sym_name] = sp.Symbol(sym_name, **assumptions)

    for p in parameters:
        declare(p.name, f"parameters.{p.name}", positive=True) if p.value > 0 else \
            declare(p.name, f"parameters.{p.name}", real=True)
    for c in coordinates:
        declare(c.name, f"coordinates.{c.name}", real=True)
        declare(c.name + "_dot", f"coordinates.{c.name}", real=True)
    for i in inputs:
        declare(i.name, f"inputs.{i.name}", real=True)
    for d in disturbances:
        declare(d.name, f"disturbances.{d.name}", real=True)

    # Definitions are substituted in order, so each may use the ones above it.
    scope = dict(symbols)
    definitions = {}
    for dname, text in table(data, "definitions", path, required=False).items():
        key = f"definitions.{dname}"
        _identifier(dname, path, key)
        if dname in scope:
            raise SpecError(path, key, f"name '{dname}' is already declared")
        definitions[dname] = parse_expression(text, scope, path, key)
        scope[dname] = definitions[dname]

    energy = table(data, "energy", path)
    for part in ("kinetic", "potential"):
        if part not in energy:
            raise SpecError(path, f"energy.{part}", "missing expression")
    kinetic = parse_expression(energy["kinetic"], scope, path, "energy.kinetic")
    potential = parse_expression(energy["potential"], scope, path, "energy.potential")

    # Every coordinate must enter the energy, or its row of M is zero and M is singular.
    energy_symbols = (kinetic.free_symbols | potential.free_symbols)
    for c in coordinates:
        if not {symbols[c.name], symbols[c.name + "_dot"]} & energy_symbols:
            raise SpecError(path, f"coordinates.{c.name}", "no energy term depends on this coordinate")
    for e, key in ((kinetic, "energy.kinetic"), (potential, "energy.potential")):
        stray = {str(s) for s in e.free_symbols} & {x.name for x in inputs + disturbances}
        if stray:
            raise SpecError(path, key, f"energy depends on input {', '.join(sorted(stray))}")

    n = len(coordinates)
    forces = table(data, "generalized_forces", path)

    def force_vector(which, allowed):
        key = f"generalized_forces.{which}"
        vec = forces.get(which)
        if vec is None:
            if which == "disturbances" and not disturbances:
                return [sp.Integer(0)] * n
            raise SpecError(path, key, "missing: one expression per coordinate")
        if not isinstance(vec, list):
            raise SpecError(path, key, "expected a list with one expression per coordinate")
        if len(vec) != n:
            raise SpecError(path, key, f"has {len(vec)} entries but there are {n} coordinates")
        out = [parse_expression(e, scope, path, f"{key}[{k}]") for k, e in enumerate(vec)]
        stray = {str(s) for e in out for s in e.free_symbols} & allowed
        if stray:
            raise SpecError(path, key, f"uses {', '.join(sorted(stray))}, which belong elsewhere")
        return out

    input_forces = force_vector("inputs", {d.name for d in disturbances})
    disturbance_forces = force_vector("disturbances", {i.name for i in inputs})

    outputs = {}
    for oname, text in table(data, "outputs", path, required=False).items():
        _identifier(oname, path, f"outputs.{oname}")
        outputs[oname] = parse_expression(text, scope, path, f"outputs.{oname}")

    roles = {}
    for role, target in table(data, "roles", path, required=False).items():
        key = f"roles.{role}"
        if role not in ROLES:
            raise SpecError(path, key, f"unknown role ({', '.join(ROLES)})")
        pool = [p.name for p in parameters] if role == "wheel_radius" else [c.name for c in coordinates]
        if target not in pool:
            raise SpecError(path, key, f"'{target}' is not a declared "
                            + ("parameter" if role == "wheel_radius" else "coordinate"))
        roles[role] = target
    if "left_wheel" in roles and roles["left_wheel"] == roles.get("right_wheel"):
        raise SpecError(path, "roles.right_wheel", f"'{roles['left_wheel']}' is both left_wheel and right_wheel: "
                        "a mean wheel angle takes the role wheel (x = R wheel)")
    if "wheel" in roles and {"left_wheel", "right_wheel"} & set(roles):
        raise SpecError(path, "roles.wheel", "give either wheel (2 coordinates) or left_wheel and "
                        "right_wheel (3 coordinates), not both")

    reference = table(data, "reference", path, required=False)

    return RobotSpec(
        path=path, name=name,
        description=free_text(data.get("description", ""), path, "description", MAX_DESCRIPTION),
        parameters=parameters, coordinates=coordinates, inputs=inputs, disturbances=disturbances,
        symbols=symbols, definitions=definitions, kinetic=kinetic, potential=potential,
        input_forces=input_forces, disturbance_forces=disturbance_forces, outputs=outputs,
        roles=roles, reference=reference, digest=digest,
    )


#: the fields of a RobotSpec that hold SymPy objects (None in a robot_summary)
EXPRESSION_FIELDS = ("symbols", "definitions", "kinetic", "potential", "input_forces",
                     "disturbance_forces", "outputs")


def robot_summary(path) -> RobotSpec:
    """The robot description at ``path``, loaded without SymPy when the same content was loaded
    before: its names, units, values, roles, reference and digest, with the EXPRESSION_FIELDS
    None. The summary comes from the cache (twsbgen.cache, kind "robots"), keyed by the file's
    bytes, its name's stem (the robot's name when it gives none), the twsbgen version and this
    module's and twsbgen.units' source, so that it is what load_robot validated and returned for
    that very content. Otherwise (a new file, --no-cache, a corrupt entry) this is load_robot(path),
    whole, and its summary is stored. SpecError as load_robot's."""
    from . import cache
    from .version import __version__
    path = Path(path)
    _, digest = read_toml(path)     # the same refusals as load_robot (not a file, too large...)
    name = cache.key("robot", digest, path.stem, __version__,
                     *cache.sources(__name__, "twsbgen.units"))
    summary = cache.read_value("robots", name)
    if isinstance(summary, RobotSpec) and summary.digest == digest:
        return dataclasses.replace(summary, path=path)
    spec = load_robot(path)
    cache.write_value("robots", name, dataclasses.replace(
        spec, path=None, **{f: None for f in EXPRESSION_FIELDS}))
    return spec


def with_expressions(spec: RobotSpec) -> RobotSpec:
    """``spec`` whole: itself when it has its expressions, else load_robot(spec.path), refused
    (SpecError) when the file no longer holds the content the summary was read from."""
    if spec.has_expressions:
        return spec
    whole = load_robot(spec.path)
    if whole.digest != spec.digest:
        raise SpecError(spec.path, None, "the file changed while twsbgen was reading it; run again")
    return whole


# --- controller descriptions -------------------------------------------------------------

POSITION_UNITS = {"m": 1.0, "cm": 100.0, "mm": 1000.0}      # units per metre
ANGLE_UNITS = {"rad": 1.0, "deg": 180.0 / math.pi}          # units per radian
FLOAT32_NORMAL, FLOAT32_MAX = 1.1754944e-38, 3.4028235e38   # what the firmware's float holds
MAX_PERIOD = 1.0       # s: a longer control period cannot balance a robot
MAX_SUBSTEPS = 1000    # plant RK4 steps per control period in simulation


# The controller description, field by field. Defaults are for what the paper does not give;
# docs/controller.md justifies each. The order of the fields with a ``param`` is the order of
# twsb_params_t in the generated C.
CONTROLLER_FIELDS = (
    Field("kp1", "", None, "position loop: proportional gain (position error -> pitch reference)",
          "gain", param="kp1"),
    Field("kd1", "", None, "position loop: derivative gain (velocity error -> pitch reference)",
          "gain", param="kd1"),
    Field("kp2", "", None, "pitch loop: proportional gain (pitch error -> wheel command)",
          "gain", param="kp2"),
    Field("kd2", "", None, "pitch loop: derivative gain (pitch rate -> wheel command)",
          "gain", param="kd2"),
    Field("c1", "", None, "exponent of the proportional terms (NPD, ANPD)", "exponent"),
    Field("c2", "", None, "exponent of the derivative terms (NPD, ANPD)", "exponent"),
    Field("delta1", "error units", 0.1, "|e| below which the P terms are linear (ANPD)",
          "positive", param="delta1"),
    Field("delta2", "error units/s", 0.1, "|e'| below which the D terms are linear (ANPD)",
          "positive", param="delta2"),
    Field("pitch_ref_limit", "rad", 0.3, "clamp of the pitch reference", "positive",
          param="pitch_ref_limit"),
    Field("torque_limit", INPUT_UNIT, 1.0, "clamp of each wheel command", "positive",
          param="torque_limit"),
    Field("fall_limit", "rad", 0.8, "|pitch| beyond which the motors are cut until init",
          "positive", param="fall_limit"),
    Field("period", "s", None, "control period", "period"),
    Field("integration_step", "s", 0.001,
          "plant RK4 step in simulation; the period is a whole number of them", "positive"),
    Field("position_unit", "", "m", "unit of the position error (m, cm, mm)", "choice",
          param="position_scale", key="units.position", choices=POSITION_UNITS,
          param_doc="position error units per metre"),
    Field("angle_unit", "", "rad", "unit of the angle error (rad, deg)", "choice",
          param="angle_scale", key="units.angle", choices=ANGLE_UNITS,
          param_doc="angle error units per radian"),
    Field("output_scale", "", 1.0, "command units per unit of controller output", "positive",
          param="output_scale", key="units.output"),
)
FIELDS = {f.name: f for f in CONTROLLER_FIELDS}
GAINS = tuple(f.name for f in CONTROLLER_FIELDS if f.check == "gain")
# Fields of the firmware's params struct common to every law, in struct order; a law's own
# fields (twsbgen.laws: Law.fields) follow them for that law (law_param_fields).
PARAM_FIELDS = tuple(f for f in CONTROLLER_FIELDS if f.param)
CONTROL_PARAMETERS = tuple(f.param for f in PARAM_FIELDS)
CONTROLLER_DEFAULTS = {f.name: f.default for f in CONTROLLER_FIELDS if f.default is not None}


def law_fields(law: str) -> tuple:
    """The fields of a controller of law ``law``: CONTROLLER_FIELDS, then the law's own."""
    return CONTROLLER_FIELDS + LAWS[law].fields if law in LAWS else CONTROLLER_FIELDS


def law_param_fields(law: str) -> tuple:
    """The params-struct fields of law ``law``, in struct order."""
    return tuple(f for f in law_fields(law) if f.param)


@dataclass(frozen=True, kw_only=True)
class ControllerSpec:
    """A controller description (law, gains, limits), one attribute per CONTROLLER_FIELDS
    entry (tests/test_architecture.py checks that the two agree). Gains act on errors in the
    given units (SI by default).

    path: the description's file; law: a name of the law registry (twsbgen.laws);
    kp1, kd1: position loop gains (position error -> pitch reference);
    kp2, kd2: pitch loop gains (pitch error -> wheel command);
    c1, c2: exponents of the proportional and derivative terms (NPD, ANPD);
    delta1, delta2: |e| and |e'| below which the P and D terms are linear (ANPD) (error units, /s);
    pitch_ref_limit: clamp of the pitch reference (rad);
    torque_limit: clamp of each wheel command (input units);
    fall_limit: |pitch| beyond which the motors are cut until init (rad);
    period: control period (s); integration_step: plant RK4 step in simulation (s);
    position_unit, angle_unit: units of the position and angle errors; output_scale: command
    units per unit of controller output;
    extra: the law's own fields (Law.fields) as (name, value) pairs, read with :meth:`value`;
    digest: the file's SHA-256; given: the fields the description (or a replace) set.
    """
    path: Path
    law: str
    kp1: float
    kd1: float
    kp2: float
    kd2: float
    c1: float
    c2: float
    delta1: float = 0.1
    delta2: float = 0.1
    pitch_ref_limit: float = 0.3
    torque_limit: float = 1.0
    fall_limit: float = 0.8
    period: float
    integration_step: float = 0.001
    position_unit: str = "m"
    angle_unit: str = "rad"
    output_scale: float = 1.0
    extra: tuple = ()
    digest: str = ""
    given: frozenset = dataclasses.field(default=frozenset(), compare=False)

    @property
    def position_scale(self):
        return POSITION_UNITS[self.position_unit]

    @property
    def angle_scale(self):
        return ANGLE_UNITS[self.angle_unit]

    @property
    def substeps(self):
        return int(round(self.period / self.integration_step))

    @property
    def gains(self):
        return {k: getattr(self, k) for k in GAINS}

    @property
    def period_us(self) -> int:
        """The control period in whole microseconds (validated at load time)."""
        return int(round(self.period * 1e6))

    def value(self, name):
        """The value of field ``name``: a common field, or one of the law's own (Law.fields)."""
        if name in FIELDS:
            return getattr(self, name)
        own = dict(self.extra)
        if name in own:
            return own[name]
        raise KeyError(f"law {self.law} has no field '{name}'")

    def param_values(self) -> dict:
        """{params-struct name: value} in struct order: what the firmware's params hold."""
        return {f.param: float(f.choices[self.value(f.name)] if f.choices else self.value(f.name))
                for f in law_param_fields(self.law)}

    def replace(self, **changes):
        """A copy with some fields changed (they count as given), validated again. A change of
        law keeps the common fields and gives the new law's own fields (Law.fields) the values
        this one has for them, else their defaults."""
        law = changes.pop("law", self.law)
        own = {f.name: f for f in law_fields(law)[len(CONTROLLER_FIELDS):]}
        values = dict(self.extra)
        set_own = {k for k in changes if k in own}
        values.update({k: changes.pop(k) for k in set_own})
        extra = tuple((k, values.get(k, f.default)) for k, f in own.items())
        given = (self.given & (set(FIELDS) | set(own))) | {k for k in changes if k in FIELDS} | set_own
        new = dataclasses.replace(self, law=law, extra=extra, **changes, given=frozenset(given))
        validate_controller(new)
        return new


def validate_controller(c) -> None:
    """Check every field of ``c`` as its CONTROLLER_FIELDS entry says; SpecError naming the key."""
    path = c.path
    if c.law not in LAWS:
        raise SpecError(path, "law", f"unknown law '{c.law}' (choose {', '.join(LAWS)})")
    fields = law_fields(c.law)
    if tuple(k for k, _ in c.extra) != tuple(f.name for f in fields[len(CONTROLLER_FIELDS):]):
        raise SpecError(path, "law", f"the fields {[k for k, _ in c.extra]} are not law "
                        f"{c.law}'s own fields")
    for f in fields:
        value, key = c.value(f.name), f.toml_key
        if f.check == "choice":
            if value not in f.choices:
                raise SpecError(path, key, f"unknown unit '{value}' ({', '.join(f.choices)})")
            continue
        if not math.isfinite(value):
            raise SpecError(path, key, f"value {value} is not finite")
        if f.check == "gain" and value < 0:
            raise SpecError(path, key, f"gain must not be negative, got {value}")
        if f.check == "exponent" and value <= 0:
            raise SpecError(path, key, f"exponent {value} fails the class-K condition of eq. (37): "
                            "k |e|^(c-1) e must grow with |e|, so c must be > 0")
        if f.check in ("positive", "period") and value <= 0:
            raise SpecError(path, key, f"must be a positive number, got {value}")
    for f in fields:
        value = c.value(f.name)
        if f.check != "choice" and value != 0 and not FLOAT32_NORMAL <= abs(value) <= FLOAT32_MAX:
            raise SpecError(path, f.toml_key, f"{value:g} is outside float32's normal range "
                            f"({FLOAT32_NORMAL:.4g} to {FLOAT32_MAX:.4g}): the firmware computes in float")
    if c.period > MAX_PERIOD:
        raise SpecError(path, "period", f"control period {c.period:g} s is longer than {MAX_PERIOD:g} s")
    ratio = c.period / c.integration_step
    if ratio > MAX_SUBSTEPS:
        raise SpecError(path, "integration_step", f"period / integration_step = {ratio:.4g} plant "
                        f"steps per control period (at most {MAX_SUBSTEPS})")
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise SpecError(path, "period", f"control period {c.period} s is not a whole number of "
                        f"integration steps of {c.integration_step} s")
    us = c.period * 1e6
    if abs(us - round(us)) > 1e-6 * max(1.0, us) or round(us) < 1:
        raise SpecError(path, "period", f"{c.period} s is not a whole number of microseconds, "
                        "which the firmware's tick needs")


def controller_defaults(path="(no controller)", **values):
    """A ControllerSpec from the defaults of CONTROLLER_FIELDS, with ``values`` for the rest
    (a required field not given is 0 for gains, 1 for exponents)."""
    filled = {f.name: (1.0 if f.check == "exponent" else 0.0) for f in CONTROLLER_FIELDS
              if f.default is None and f.name != "period"}
    filled.setdefault("law", values.pop("law", "pd"))
    own = law_fields(filled["law"])[len(CONTROLLER_FIELDS):]
    extra = tuple((f.name, values.pop(f.name, f.default)) for f in own)
    filled.update(values)
    given = frozenset(k for k in values if k in FIELDS) | {k for k, _ in extra if k in values}
    spec = ControllerSpec(path=Path(path), given=given, extra=extra, **filled)
    validate_controller(spec)
    return spec


def for_robot(controller, spec):
    """``controller`` bound to the robot ``spec``'s inputs. Where the inputs declare a limit
    (``inputs.NAME.limit``, the smallest when they differ), torque_limit defaults to it when the
    controller description does not set it; a torque_limit above it is refused (SpecError on the
    controller's torque_limit naming the robot's key): the clamp would promise the actuator more
    than it takes. Idempotent."""
    limits = [(i.limit, i.name) for i in spec.inputs if i.limit is not None]
    if not limits:
        return controller
    limit, name = min(limits)
    if "torque_limit" not in controller.given:
        if controller.torque_limit == limit:
            return controller
        new = dataclasses.replace(controller, torque_limit=limit)
        validate_controller(new)
        return new
    if controller.torque_limit > limit:
        unit = spec.command_unit
        raise SpecError(controller.path, "torque_limit", f"{controller.torque_limit:g} {unit} is above "
                        f"the robot's input limit {limit:g} {unit} ({Path(spec.path).name}: "
                        f"inputs.{name}.limit); lower it, or leave it out to use the input's limit")
    return controller


def load_controller(path, **overrides):
    """Read and validate a controller description; ``overrides`` replace fields (e.g. law)."""
    path = Path(path)
    data, digest = read_toml(path)
    law = data.get("law")
    if law is None:
        raise SpecError(path, "law", "missing")
    law = str(law)
    if law not in LAWS:
        raise SpecError(path, "law", f"unknown law '{law}' (choose {', '.join(LAWS)})")
    fields = law_fields(law)
    top = {f.toml_key for f in fields if "." not in f.toml_key} | {"law", "description"}
    others = {f.toml_key: other.name for other in LAWS.values() for f in other.fields}
    for key in data:
        if key in others and key not in top:
            raise SpecError(path, key, f"a field of law {others[key]}, not of law {law}")
        if key not in top and key != "units":
            raise SpecError(path, key, "unknown key")
    units = table(data, "units", path, required=False)
    unit_keys = [f.toml_key.split(".", 1)[1] for f in fields if f.toml_key.startswith("units.")]
    for key in units:
        if key not in unit_keys:
            raise SpecError(path, f"units.{key}", f"unknown key ({', '.join(unit_keys)})")
    values = {}
    for f in fields:
        section, _, name = f.toml_key.rpartition(".")
        source = units if section == "units" else data
        if name not in source:
            if f.default is None:
                raise SpecError(path, f.toml_key, "missing")
            values[f.name] = f.default
        elif f.check == "choice":
            values[f.name] = str(source[name])
        else:
            values[f.name] = number(source[name], path, f.toml_key)
    free_text(data.get("description", ""), path, "description", MAX_DESCRIPTION)
    given = frozenset(f.name for f in fields
                      if f.toml_key.rpartition(".")[2] in (units if f.toml_key.startswith("units.") else data))
    extra = tuple((f.name, values.pop(f.name)) for f in fields[len(CONTROLLER_FIELDS):])
    spec = ControllerSpec(path=path, law=law, digest=digest, given=given, extra=extra, **values)
    validate_controller(spec)
    changes = {key: value for key, value in overrides.items() if value is not None}
    return spec.replace(**changes) if changes else spec