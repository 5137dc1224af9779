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
import tomllib
from dataclasses import dataclass
from pathlib import Path

import sympy as sp

from .errors import SpecError

# Whitelisted functions of spec expressions and the SymPy function each one builds.
FUNCTIONS = {
    "sin": sp.sin, "cos": sp.cos, "tan": sp.tan, "exp": sp.exp, "log": sp.log,
    "sqrt": sp.sqrt, "abs": sp.Abs, "sign": sp.sign,
}
CONSTANTS = {"pi": sp.pi}
# Units whose parameters are physical sizes: they must be strictly positive.
POSITIVE_UNITS = {"kg", "m", "kg m^2", "kg*m^2", "kg m2"}


def _ordinal(node):
    return f" at column {node.col_offset + 1}" if hasattr(node, "col_offset") else ""


def parse_expression(text, symbols, path, key):
    """Translate the expression string ``text`` into SymPy using only ``symbols`` (name -> expr).

    Raises SpecError(path, key, ...) on anything outside the grammar.
    """
    if isinstance(text, bool) or not isinstance(text, (str, int, float)):
        raise SpecError(path, key, f"expected an expression string, got {type(text).__name__}")
    if not isinstance(text, str):
        if not math.isfinite(text):
            raise SpecError(path, key, f"number {text} is not finite")
        return sp.Integer(text) if isinstance(text, int) else sp.Float(text)
    source = text.strip()
    if not source:
        raise SpecError(path, key, "empty expression")
    try:
        tree = ast.parse(source, mode="eval")
    except SyntaxError as exc:
        raise SpecError(path, key, f"cannot parse {source!r}: {exc.msg}") from None

    def build(node):
        if isinstance(node, ast.Expression):
            return build(node.body)
        if isinstance(node, ast.Constant):
            if isinstance(node.value, bool) or not isinstance(node.value, (int, float)):
                raise SpecError(path, key, f"{node.value!r} is not a number{_ordinal(node)}")
            if isinstance(node.value, float) and not math.isfinite(node.value):
                raise SpecError(path, key, f"number {node.value} is not finite")
            return sp.Integer(node.value) if isinstance(node.value, int) else sp.Float(repr(node.value))
        if isinstance(node, ast.Name):
            if node.id in symbols:
                return symbols[node.id]
            if node.id in CONSTANTS:
                return CONSTANTS[node.id]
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
                return left / right
            if op is ast.Pow:
                return left ** right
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
            return FUNCTIONS[name](build(node.args[0]))
        if isinstance(node, ast.Attribute):
            raise SpecError(path, key, f"attribute access '{ast.unparse(node)}' is not allowed")
        if isinstance(node, ast.Lambda):
            raise SpecError(path, key, "lambda is not allowed")
        token = ast.unparse(node) if hasattr(ast, "unparse") else type(node).__name__
        raise SpecError(path, key, f"'{token}' is not allowed in an expression")

    return build(tree)


def _identifier(name, path, key):
    if not isinstance(name, str) or not name.isidentifier() or name.startswith("_"):
        raise SpecError(path, key, f"'{name}' is not a valid name (letters, digits, _; not leading _)")
    if name in FUNCTIONS or name in CONSTANTS:
        raise SpecError(path, key, f"'{name}' is reserved (a function or constant name)")
    return name


def _read_toml(path):
    path = Path(path)
    try:
        text = path.read_bytes()
    except OSError as exc:
        raise SpecError(path, None, f"cannot read: {exc.strerror}") from None
    try:
        return tomllib.loads(text.decode("utf-8")), hashlib.sha256(text).hexdigest()
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SpecError(path, None, f"malformed TOML: {exc}") from None


def _table(data, key, path, required=True):
    value = data.get(key)
    if value is None:
        if required:
            raise SpecError(path, key, "missing section")
        return {}
    if not isinstance(value, dict):
        raise SpecError(path, key, "expected a table")
    return value


def _number(value, path, key):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise SpecError(path, key, f"expected a number, got {value!r}")
    if not math.isfinite(value):
        raise SpecError(path, key, f"value {value} is not finite")
    return float(value)


@dataclass(frozen=True)
class Parameter:
    name: str
    value: float  # SI
    unit: str
    description: str


@dataclass(frozen=True)
class Declared:
    """A coordinate, input or disturbance: a name with its unit and description."""
    name: str
    unit: str
    description: str


@dataclass
class RobotSpec:
    """A parsed robot description: all expressions are SymPy, with definitions substituted.

    ``input_forces`` and ``disturbance_forces`` hold one generalized force per coordinate.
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
    kinetic: sp.Expr
    potential: sp.Expr
    input_forces: list
    disturbance_forces: list
    outputs: dict            # name -> sympy expression
    roles: dict              # left_wheel, right_wheel, pitch, wheel_radius -> names
    reference: dict          # optional printed equations to compare with
    digest: str              # sha256 of the file bytes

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


def _declared(data, section, path, required=True):
    entries = []
    for name, info in _table(data, section, path, required).items():
        key = f"{section}.{name}"
        _identifier(name, path, key)
        if isinstance(info, str):
            info = {"description": info}
        if not isinstance(info, dict):
            raise SpecError(path, key, "expected a table with unit and description")
        entries.append(Declared(name, str(info.get("unit", "")), str(info.get("description", ""))))
    return entries


def load_robot(path) -> RobotSpec:
    """Read and validate a robot description. Raises SpecError on any problem."""
    path = Path(path)
    data, digest = _read_toml(path)
    name = data.get("name", path.stem)
    if not isinstance(name, str) or not name.replace("-", "_").isidentifier():
        raise SpecError(path, "name", f"'{name}' is not a valid robot name")

    parameters = []
    for pname, info in _table(data, "parameters", path).items():
        key = f"parameters.{pname}"
        _identifier(pname, path, key)
        if not isinstance(info, dict):
            info = {"value": info}
        if "value" not in info:
            raise SpecError(path, key, "missing value")
        value = _number(info["value"], path, key + ".value")
        unit = str(info.get("unit", ""))
        if unit in POSITIVE_UNITS and value <= 0:
            kind = "mass" if unit == "kg" else "length" if unit == "m" else "inertia"
            raise SpecError(path, key, f"{kind} must be positive, got {value}")
        parameters.append(Parameter(pname, value, unit, str(info.get("description", ""))))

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
    for dname, text in _table(data, "definitions", path, required=False).items():
        key = f"definitions.{dname}"
        _identifier(dname, path, key)
        if dname in scope:
            raise SpecError(path, key, f"name '{dname}' is already declared")
        definitions[dname] = parse_expression(text, scope, path, key)
        scope[dname] = definitions[dname]

    energy = _table(data, "energy", path)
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
    forces = _table(data, "generalized_forces", path)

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
    for oname, text in _table(data, "outputs", path, required=False).items():
        _identifier(oname, path, f"outputs.{oname}")
        outputs[oname] = parse_expression(text, scope, path, f"outputs.{oname}")

    roles = {}
    for role, target in _table(data, "roles", path, required=False).items():
        key = f"roles.{role}"
        if role not in {"left_wheel", "right_wheel", "pitch", "wheel_radius"}:
            raise SpecError(path, key, "unknown role (left_wheel, right_wheel, pitch, wheel_radius)")
        pool = [p.name for p in parameters] if role == "wheel_radius" else [c.name for c in coordinates]
        if target not in pool:
            raise SpecError(path, key, f"'{target}' is not a declared "
                            + ("parameter" if role == "wheel_radius" else "coordinate"))
        roles[role] = target

    reference = _table(data, "reference", path, required=False)

    return RobotSpec(
        path=path, name=name, description=str(data.get("description", "")),
        parameters=parameters, coordinates=coordinates, inputs=inputs, disturbances=disturbances,
        symbols=symbols, definitions=definitions, kinetic=kinetic, potential=potential,
        input_forces=input_forces, disturbance_forces=disturbance_forces, outputs=outputs,
        roles=roles, reference=reference, digest=digest,
    )


# --- controller descriptions -------------------------------------------------------------

LAWS = ("pd", "npd", "anpd")
POSITION_UNITS = {"m": 1.0, "cm": 100.0, "mm": 1000.0}      # units per metre
ANGLE_UNITS = {"rad": 1.0, "deg": 180.0 / math.pi}          # units per radian

# Defaults for what the paper does not give; docs/controller.md justifies each.
CONTROLLER_DEFAULTS = {
    "delta1": 0.1, "delta2": 0.1,
    "torque_limit": 1.0, "pitch_ref_limit": 0.3, "fall_limit": 0.8,
    "integration_step": 0.001,
}


@dataclass(frozen=True)
class ControllerSpec:
    """A controller description. Gains act on errors in the given units (SI by default).

    kp1, kd1: position loop (position error -> pitch reference);
    kp2, kd2: pitch loop (pitch error -> wheel torque);
    c1, c2: exponents of the proportional and derivative terms (NPD, ANPD);
    delta1, delta2: thresholds on |e| and |e'| below which ANPD is linear (error units);
    period: control period (s); integration_step: plant RK4 step (s), period a whole multiple;
    torque_limit: per wheel (robot input units, N m for torque inputs);
    pitch_ref_limit: clamp of the outer loop's pitch reference (rad);
    fall_limit: |pitch| beyond which the motors are cut (rad);
    position_scale, angle_scale: error units per metre and per radian;
    output_scale: robot input units (N m) per unit of controller output.
    """
    path: Path
    law: str
    kp1: float
    kd1: float
    kp2: float
    kd2: float
    c1: float
    c2: float
    delta1: float
    delta2: float
    period: float
    torque_limit: float
    pitch_ref_limit: float
    fall_limit: float
    integration_step: float
    position_unit: str = "m"
    angle_unit: str = "rad"
    output_scale: float = 1.0
    digest: str = ""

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
        return {k: getattr(self, k) for k in ("kp1", "kd1", "kp2", "kd2")}

    def replace(self, **changes):
        """A copy with some fields changed, validated again."""
        new = dataclasses.replace(self, **changes)
        validate_controller(new)
        return new


def validate_controller(c: ControllerSpec):
    path = c.path
    if c.law not in LAWS:
        raise SpecError(path, "law", f"unknown law '{c.law}' (choose {', '.join(LAWS)})")
    for key in ("kp1", "kd1", "kp2", "kd2"):
        value = getattr(c, key)
        if not math.isfinite(value):
            raise SpecError(path, key, f"value {value} is not finite")
        if value < 0:
            raise SpecError(path, key, f"gain must not be negative, got {value}")
    for key in ("c1", "c2"):
        value = getattr(c, key)
        if not math.isfinite(value) or value <= 0:
            raise SpecError(path, key, f"exponent {value} fails the class-K condition of eq. (37): "
                            "k |e|^(c-1) e must grow with |e|, so c must be > 0")
    for key in ("delta1", "delta2", "period", "torque_limit", "pitch_ref_limit", "fall_limit",
                "integration_step", "output_scale"):
        value = getattr(c, key)
        if not math.isfinite(value) or value <= 0:
            raise SpecError(path, key, f"must be a positive number, got {value}")
    ratio = c.period / c.integration_step
    if abs(ratio - round(ratio)) > 1e-9 * max(1.0, ratio) or round(ratio) < 1:
        raise SpecError(path, "period", f"control period {c.period} s is not a whole number of "
                        f"integration steps of {c.integration_step} s")
    if c.position_unit not in POSITION_UNITS:
        raise SpecError(path, "units.position", f"unknown unit '{c.position_unit}' (m, cm, mm)")
    if c.angle_unit not in ANGLE_UNITS:
        raise SpecError(path, "units.angle", f"unknown unit '{c.angle_unit}' (rad, deg)")


def load_controller(path, **overrides) -> ControllerSpec:
    """Read and validate a controller description; ``overrides`` replace fields (e.g. law)."""
    path = Path(path)
    data, digest = _read_toml(path)
    known = set(ControllerSpec.__dataclass_fields__) - {"path", "digest", "position_unit",
                                                         "angle_unit", "output_scale"}
    for key in data:
        if key not in known and key != "units" and key != "description":
            raise SpecError(path, key, "unknown key")
    units = _table(data, "units", path, required=False)
    for key in units:
        if key not in ("position", "angle", "output"):
            raise SpecError(path, f"units.{key}", "unknown key (position, angle, output)")
    values = {}
    for key in known:
        if key == "law":
            continue
        if key in data:
            values[key] = _number(data[key], path, key)
        elif key in CONTROLLER_DEFAULTS:
            values[key] = CONTROLLER_DEFAULTS[key]
        else:
            raise SpecError(path, key, "missing")
    law = data.get("law")
    if law is None:
        raise SpecError(path, "law", "missing")
    output = units.get("output", 1.0)
    spec = ControllerSpec(path=path, law=str(law), **values,
                          position_unit=str(units.get("position", "m")),
                          angle_unit=str(units.get("angle", "rad")),
                          output_scale=_number(output, path, "units.output"), digest=digest)
    for key, value in overrides.items():
        if value is not None:
            spec = dataclasses.replace(spec, **{key: value})
    validate_controller(spec)
    return spec

