"""The controller description: the one table of its fields and its loaders.

:data:`CONTROLLER_FIELDS` lists the fields common to every law (name, unit, default, doc, check,
and the firmware's params-struct name); a law's own fields come from its record (twsbgen.laws,
:func:`law_fields`). :class:`ControllerSpec` holds one attribute per field;
:func:`load_controller` reads and validates a controller file, :func:`validate_controller` checks
a spec, :func:`controller_defaults` builds one from the defaults and :func:`for_robot` binds one
to a robot's input limits. See docs/controller.md.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path

from ..errors import SpecError
from ..laws import LAWS
from ..laws.base import INPUT_UNIT, Field
from ..text import MAX_DESCRIPTION
from .files import free_text, number, read_toml, table

__all__ = ["POSITION_UNITS", "ANGLE_UNITS", "FLOAT32_NORMAL", "FLOAT32_MAX", "MAX_PERIOD",
           "MAX_SUBSTEPS", "CONTROLLER_FIELDS", "FIELDS", "GAINS", "PARAM_FIELDS",
           "CONTROL_PARAMETERS", "CONTROLLER_DEFAULTS", "law_fields", "law_param_fields",
           "ControllerSpec", "validate_controller", "controller_defaults", "for_robot",
           "load_controller"]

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
