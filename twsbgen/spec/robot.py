"""The robot description: what a robot file declares, its roles and structure, and its loaders.

:func:`load_robot` reads and validates a robot file into a :class:`RobotSpec` (parameters in SI,
coordinates, inputs, disturbances, energies and generalized forces as SymPy, with definitions
substituted); the roles place the cascade's measurements in q (:class:`Structure`,
:func:`robot_structure`). :func:`robot_summary` gives a description loaded before without SymPy
(from the cache); :func:`with_expressions` makes a summary whole again. See docs/robot-spec.md.
"""

from __future__ import annotations

import dataclasses
import math
import re
from dataclasses import dataclass
from pathlib import Path

from ..errors import SpecError
from ..text import MAX_DESCRIPTION, MAX_UNIT, visible
from ..units import coherent_dimensions, parameter_to_si, require_si
from .expressions import identifier, parse_expression
from .files import free_text, number, read_toml, table

__all__ = ["ROBOT_NAME", "positive_kind", "Parameter", "Declared", "SLOT_ROLES", "ROLES", "PARAMETER_ROLES",
           "ACCEPTED_STRUCTURES", "Structure", "robot_structure", "RobotSpec", "load_robot",
           "EXPRESSION_FIELDS", "SUMMARY_SOURCES", "robot_summary", "with_expressions"]

ROBOT_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}\Z")

# The dimensions of the physical sizes that must be strictly positive (a parameter is in SI by then, written in any order or form:
# "m^2 kg", "N m s^2/rad"), and gravity's, which must be positive where V uses it.
_POSITIVE_KINDS = (("mass", {"kg": 1}), ("length", {"m": 1}), ("inertia", {"kg": 1, "m": 2}))
_ACCELERATION = {"m": 1, "s": -2}


def positive_kind(unit):
    """"mass", "length" or "inertia" for an SI unit of a physical size, else None."""
    powers = coherent_dimensions(unit)
    return next((kind for kind, dims in _POSITIVE_KINDS if powers == dims), None)


def _require_gravity_positive(parameters, symbols, potential, path):
    """A parameter in m/s^2 that the potential energy uses is the gravitational acceleration:
    g <= 0 turns the inverted pendulum the controller balances into a hanging one (or none)."""
    for p in parameters:
        if (p.value <= 0 and coherent_dimensions(p.unit) == _ACCELERATION
                and symbols[p.name] in potential.free_symbols):
            raise SpecError(path, f"parameters.{p.name}", "gravitational acceleration (a parameter "
                            f"in m/s^2 of the potential energy) must be positive, got "
                            f"{p.given or p.value}")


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
    declare ``limit``, the largest |value| its actuator takes (in its unit), and
    ``rate_limit``, the fastest it may change (its unit per s: a driver's slew rate, a
    current rise the supply takes), which the law enforces (twsbgen.controllers)."""
    name: str
    unit: str
    description: str
    limit: float | None = None
    rate_limit: float | None = None


# Roles that place the cascade's measurements in q: x = R (left + right) / 2, pitch (three
# coordinates), or x = R wheel, pitch (two coordinates: the mean wheel angle and the pitch).
SLOT_ROLES = ("left_wheel", "right_wheel", "pitch")
ROLES = SLOT_ROLES + ("wheel", "wheel_radius", "body_length", "wheel_angles", "wheel_speed_limit",
                      "track_width")
# roles.track_width: the distance between the wheels' contact points (m), an expression of the
# parameters ("2*l", or a parameter's name): what turns the firmware's turn-rate command (rad/s
# of heading) into the differential wheel mode's rate. Optional: without it the heading loop
# holds the heading, and the firmware takes no turn command.
# roles.wheel_angles: how the file measures its wheel coordinates. "absolute": from the
# vertical, as the model and the law use them; "relative": against the body (phi - pitch, what
# a body-mounted encoder counts), converted on loading (_to_absolute_wheel_angles).
WHEEL_ANGLES = ("absolute", "relative")
# The roles that name a parameter (the others name a coordinate).
PARAMETER_ROLES = ("wheel_radius", "body_length", "wheel_speed_limit")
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

    def robot_inputs(self, torque_left, torque_right):
        """The robot's inputs (m x N) from the law's two wheel commands (N samples each):
        U [torque_left, torque_right] (:attr:`input_map`)."""
        import numpy as np
        return self.input_map @ np.vstack([np.ravel(torque_left), np.ravel(torque_right)])

    def wheel_commands(self, inputs) -> list:
        """[torque_left, torque_right] that give the robot's ``inputs`` (m): U^+ u, the inverse
        of :meth:`robot_inputs` (one common input: that input on each wheel)."""
        import numpy as np
        return [float(v) for v in np.linalg.pinv(self.input_map) @ np.asarray(inputs, float)]

    @property
    def position_map(self):
        """c (n,): the position x = R c . q, the mean of the two wheel slots' angles (c = 1 on the
        mean wheel angle of a 2-coordinate robot, 1/2 on each wheel of a 3-coordinate one)."""
        import numpy as np
        c = np.zeros(self.n)
        c[self.left] += 0.5     # += : both slots are one coordinate on a mean-wheel robot
        c[self.right] += 0.5
        return c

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
    # the law's two wheel commands, their clamp (torque_limit) and every gain on them are in one
    # unit: an input in V beside one in N m would be clamped and labelled as the other
    first = spec.inputs[0]
    for other in spec.inputs[1:]:
        if other.unit != first.unit:
            raise SpecError(path, f"inputs.{other.name}.unit", f"'{other.unit}' differs from "
                            f"inputs.{first.name}'s '{first.unit}': the controller's wheel commands "
                            "share one unit (give both inputs the same, e.g. both motor voltages)")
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
    roles: dict              # left_wheel, right_wheel, pitch, wheel_radius, body_length -> names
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
    def input_rate_limits(self) -> list:
        """The declared rate limit of each input (its unit per s), None where none is given."""
        return [i.rate_limit for i in self.inputs]

    @property
    def wheel_speed_limit(self) -> float | None:
        """rad/s: the fastest a wheel may turn against the body (the motor's speed: the value
        of the parameter with the role wheel_speed_limit, e.g. a free speed), None without."""
        name = self.roles.get("wheel_speed_limit")
        return None if name is None else self.parameter_values[name]

    @property
    def command_label(self) -> str:
        """The wheel commands in words, with the inputs' names and unit: "wheel command vl, vr (V)"."""
        return f"wheel command {', '.join(i.name for i in self.inputs)} ({self.command_unit})"

    @property
    def command_unit(self) -> str:
        """The unit of the law's wheel commands: the inputs' unit ("N m" when none is given)."""
        return self.inputs[0].unit if self.inputs and self.inputs[0].unit else "N m"

    # The wheel radius is read one way: its value (wheel_radius), or its entry of a parameter
    # vector (wheel_radius_in: spec.p gives its SymPy symbol, a NumericModel's p its CasADi one).

    @property
    def wheel_radius(self) -> float:
        """The wheel radius (m): the nominal value of the parameter with the role wheel_radius."""
        return self.wheel_radius_in(self.parameters).value

    @property
    def track_width(self) -> float | None:
        """The distance between the wheels (m): the value of roles.track_width (an expression of
        the parameters), None when the file gives none."""
        text = self.roles.get("track_width")
        return None if text is None else _parameter_value(text, self.parameters, self.symbols,
                                                          self.path, "roles.track_width")

    @property
    def body_length(self) -> float | None:
        """The body's length from the wheel axis to its far end (m): the value of the parameter
        with the role body_length, None when the file gives none."""
        name = self.roles.get("body_length")
        return None if name is None else self.parameter_values[name]

    @property
    def ground_pitch(self) -> float:
        """|pitch| (rad) at which the fallen body touches the ground: its far end, body_length L
        from the wheel axis at height R (the wheel radius), reaches the floor at
        pi/2 + asin(R / L); pi/2 (lying flat at the axis' height) when the file gives no
        body_length. The model has no ground: a simulated run stops there
        (twsbgen.simulate.ground)."""
        L = self.body_length
        return math.pi / 2 if L is None else math.pi / 2 + math.asin(self.wheel_radius / L)

    def wheel_radius_in(self, p):
        """The wheel radius's entry of ``p``, any sequence in the order of :attr:`parameters`:
        its SymPy symbol in :attr:`p`, its CasADi symbol in a NumericModel's ``p``, its value in
        a vector of values (NumericModel.p0, a drawn robot's). SpecError naming ``roles`` when no
        parameter has the role wheel_radius."""
        if "wheel_radius" not in self.roles:
            raise SpecError(self.path, "roles", "the controller needs the role wheel_radius")
        return p[[q.name for q in self.parameters].index(self.roles["wheel_radius"])]


def _parameter_value(text, parameters, symbols, path, key) -> float:
    """The value of ``text``, an expression of the parameters alone, at their nominal values
    (roles.track_width); SpecError naming ``key`` for a name that is not a parameter."""
    expr = parse_expression(text, {p.name: symbols[p.name] for p in parameters}, path, key)
    return float(expr.subs({symbols[p.name]: p.value for p in parameters}))


def _declared(data, section, path, required=True):
    entries = []
    for name, info in table(data, section, path, required).items():
        key = f"{section}.{name}"
        identifier(name, path, key)
        if isinstance(info, str):
            info = {"description": info}
        if not isinstance(info, dict):
            raise SpecError(path, key, "expected a table with unit and description")
        allowed = ("unit", "description") + (("limit", "rate_limit") if section == "inputs" else ())
        for field in info:
            if field not in allowed:
                raise SpecError(path, f"{key}.{field}", f"unknown key ({', '.join(allowed)})")
        limits = {}
        for field in ("limit", "rate_limit"):
            if field in info:
                limits[field] = number(info[field], path, f"{key}.{field}")
                if not (limits[field] > 0 and math.isfinite(limits[field])):
                    raise SpecError(path, f"{key}.{field}",
                                    f"must be a positive number, got {limits[field]:g}")
        unit = free_text(info.get("unit", ""), path, key + ".unit", MAX_UNIT)
        require_si(unit, path, key + ".unit", f"{section[:-1]} {name}")
        entries.append(Declared(name, unit,
                                free_text(info.get("description", ""), path, key + ".description",
                                          MAX_DESCRIPTION), limits.get("limit"),
                                limits.get("rate_limit")))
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
        identifier(pname, path, key)
        if not isinstance(info, dict):
            info = {"value": info}
        if "value" not in info:
            raise SpecError(path, key, "missing value")
        value = number(info["value"], path, key + ".value")
        unit = free_text(info.get("unit", ""), path, key + ".unit", MAX_UNIT)
        value, unit, given = parameter_to_si(value, unit, path, key + ".unit")
        if positive_kind(unit) and value <= 0:
            raise SpecError(path, key, f"{positive_kind(unit)} must be positive, got "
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
        identifier(dname, path, key)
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
    _require_gravity_positive(parameters, symbols, potential, path)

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
        identifier(oname, path, f"outputs.{oname}")
        outputs[oname] = parse_expression(text, scope, path, f"outputs.{oname}")

    roles = {}
    for role, target in table(data, "roles", path, required=False).items():
        key = f"roles.{role}"
        if role not in ROLES:
            raise SpecError(path, key, f"unknown role ({', '.join(ROLES)})")
        if role == "track_width":
            value = (_parameter_value(target, parameters, symbols, path, key)
                     if isinstance(target, str) else math.nan)
            if not (math.isfinite(value) and value > 0):
                raise SpecError(path, key, f"{visible(str(target))!r} must be a positive length "
                                "(m), an expression of the parameters, e.g. \"2*l\"")
            roles[role] = target
            continue
        if role == "wheel_angles":
            if target not in WHEEL_ANGLES:
                raise SpecError(path, key, f"'{visible(target)}' is not a convention "
                                f"({' or '.join(WHEEL_ANGLES)})")
            roles[role] = target
            continue
        pool = [p.name for p in parameters] if role in PARAMETER_ROLES else [c.name for c in coordinates]
        if target not in pool:
            raise SpecError(path, key, f"'{target}' is not a declared "
                            + ("parameter" if role in PARAMETER_ROLES else "coordinate"))
        roles[role] = target
    values = {p.name: p.value for p in parameters}
    if "wheel_speed_limit" in roles:
        speed = next(p for p in parameters if p.name == roles["wheel_speed_limit"])
        if coherent_dimensions(speed.unit) != coherent_dimensions("rad/s") or speed.value <= 0:
            raise SpecError(path, "roles.wheel_speed_limit", f"'{speed.name}' must be a positive "
                            f"angular speed (rad/s, rpm, ...), got {speed.given or speed.value} "
                            f"{'' if speed.given else speed.unit}".rstrip())
    if "body_length" in roles and "wheel_radius" in roles and (
            values[roles["body_length"]] <= values[roles["wheel_radius"]]):
        raise SpecError(path, "roles.body_length", f"the body ({values[roles['body_length']]:g} m) "
                        f"must be longer than the wheel radius ({values[roles['wheel_radius']]:g} m) "
                        "to reach the ground")
    if "left_wheel" in roles and roles["left_wheel"] == roles.get("right_wheel"):
        raise SpecError(path, "roles.right_wheel", f"'{roles['left_wheel']}' is both left_wheel and right_wheel: "
                        "a mean wheel angle takes the role wheel (x = R wheel)")
    if "wheel" in roles and {"left_wheel", "right_wheel"} & set(roles):
        raise SpecError(path, "roles.wheel", "give either wheel (2 coordinates) or left_wheel and "
                        "right_wheel (3 coordinates), not both")

    reference = table(data, "reference", path, required=False)
    if roles.get("wheel_angles") == "relative":
        kinetic, potential, input_forces, disturbance_forces, outputs = _to_absolute_wheel_angles(
            path, roles, symbols, kinetic, potential, input_forces, disturbance_forces, outputs,
            [c.name for c in coordinates])

    return RobotSpec(
        path=path, name=name,
        description=free_text(data.get("description", ""), path, "description", MAX_DESCRIPTION),
        parameters=parameters, coordinates=coordinates, inputs=inputs, disturbances=disturbances,
        symbols=symbols, definitions=definitions, kinetic=kinetic, potential=potential,
        input_forces=input_forces, disturbance_forces=disturbance_forces, outputs=outputs,
        roles=roles, reference=reference, digest=digest,
    )


def _to_absolute_wheel_angles(path, roles, symbols, kinetic, potential, input_forces,
                              disturbance_forces, outputs, names):
    """A description written in wheel angles against the body (roles.wheel_angles = "relative":
    w_rel = w - pitch) rewritten in absolute ones, the coordinates keeping their names: w_rel
    -> w - pitch (and the rates) in the energies, forces and outputs, and the generalized forces
    mapped by virtual work, Q_abs = J^T Q_rel with J = d q_rel / d q_abs: each wheel's row
    stays, the pitch row less the wheels' rows. (A motor's torque tau between body and wheel
    is [tau, 0] on [w_rel, pitch], [tau, -tau] on [w, pitch]: docs/robot-spec.md.) A
    [reference]'s equations are compared with the model as derived, in absolute angles."""
    import sympy as sp
    wheels = [roles[r] for r in ("left_wheel", "right_wheel", "wheel") if r in roles]
    if "pitch" not in roles or not wheels:
        raise SpecError(path, "roles.wheel_angles", "relative wheel angles need the roles pitch "
                        "and wheel (or left_wheel and right_wheel)")
    pitch = symbols[roles["pitch"]]
    rate = symbols[roles["pitch"] + "_dot"]
    to_abs = {}
    for w in wheels:
        to_abs[symbols[w]] = symbols[w] - pitch
        to_abs[symbols[w + "_dot"]] = symbols[w + "_dot"] - rate
    rows = [names.index(w) for w in wheels]
    at = names.index(roles["pitch"])

    def forces(q):
        q = [sp.sympify(e).xreplace(to_abs) for e in q]
        q[at] = q[at] - sum(q[i] for i in rows)
        return q
    return (kinetic.xreplace(to_abs), potential.xreplace(to_abs), forces(input_forces),
            forces(disturbance_forces), {k: v.xreplace(to_abs) for k, v in outputs.items()})


#: the fields of a RobotSpec that hold SymPy objects (None in a robot_summary)
EXPRESSION_FIELDS = ("symbols", "definitions", "kinetic", "potential", "input_forces",
                     "disturbance_forces", "outputs")


#: the modules whose code load_robot runs: a robot summary's cache key holds their source
SUMMARY_SOURCES = ("twsbgen.spec.robot", "twsbgen.spec.expressions", "twsbgen.spec.files",
                   "twsbgen.units")


def robot_summary(path) -> RobotSpec:
    """The robot description at ``path``, loaded without SymPy when the same content was loaded
    before: its names, units, values, roles, reference and digest, with the EXPRESSION_FIELDS
    None. The summary comes from the cache (twsbgen.cache, kind "robots"), keyed by the file's
    bytes, its name's stem (the robot's name when it gives none), the twsbgen version and the
    source of SUMMARY_SOURCES (the code load_robot runs), so that it is what load_robot validated
    and returned for that very content. Otherwise (a new file, --no-cache, a corrupt entry) this
    is load_robot(path), whole, and its summary is stored. SpecError as load_robot's."""
    from .. import cache
    from ..version import __version__
    path = Path(path)
    _, digest = read_toml(path)     # the same refusals as load_robot (not a file, too large...)
    name = cache.key("robot", digest, path.stem, __version__, *cache.sources(*SUMMARY_SOURCES))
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
