"""Robot and controller descriptions (TOML), read and validated: one module per job.

``expressions`` the whitelisted expression parser and its budgets; ``files`` reading a
description file and the checked lookups of its values (read_toml, parse_toml, table, number, free_text);
``robot`` the robot description (RobotSpec, roles, load_robot, robot_summary); ``controller``
the controller description (CONTROLLER_FIELDS, ControllerSpec, load_controller). This package
re-exports their names, so ``from twsbgen.spec import load_robot`` reads from where it lives.
"""

from __future__ import annotations

from ..laws import LAWS
from ..laws.base import INPUT_UNIT, Field
from .controller import (ANGLE_UNITS, CONTROL_PARAMETERS, CONTROLLER_DEFAULTS, CONTROLLER_FIELDS,
                         FIELDS, FLOAT32_MAX, FLOAT32_NORMAL, GAINS, MAX_PERIOD, MAX_SUBSTEPS,
                         PARAM_FIELDS, POSITION_UNITS, ControllerSpec, controller_defaults,
                         for_robot, law_fields, law_param_fields, load_controller,
                         validate_controller)
from .expressions import (CONSTANTS, FUNCTIONS, MAX_CONSTANT, MAX_DEPTH, MAX_EXPRESSION, MAX_NODES,
                          MAX_POWER, MAX_TERMS, NAME, expression_size, identifier, parse_expression)
from .files import MAX_FILE_BYTES, MAX_NESTING, free_text, number, parse_toml, read_toml, table
from .robot import (ACCEPTED_STRUCTURES, EXPRESSION_FIELDS, PARAMETER_ROLES, ROBOT_NAME, ROLES,
                    SLOT_ROLES, positive_kind, SUMMARY_SOURCES, Declared, Parameter, RobotSpec, Structure,
                    load_robot, robot_structure, robot_summary, with_expressions)

__all__ = [
    # expressions
    "FUNCTIONS", "CONSTANTS", "MAX_EXPRESSION", "MAX_NODES", "MAX_DEPTH", "MAX_CONSTANT",
    "MAX_POWER", "MAX_TERMS", "NAME", "parse_expression", "expression_size", "identifier",
    # files
    "MAX_FILE_BYTES", "MAX_NESTING", "read_toml", "parse_toml", "table", "number", "free_text",
    # robot
    "ROBOT_NAME", "positive_kind", "Parameter", "Declared", "SLOT_ROLES", "ROLES", "PARAMETER_ROLES",
    "ACCEPTED_STRUCTURES", "Structure", "robot_structure", "RobotSpec", "load_robot",
    "EXPRESSION_FIELDS", "SUMMARY_SOURCES", "robot_summary", "with_expressions",
    # controller
    "POSITION_UNITS", "ANGLE_UNITS", "FLOAT32_NORMAL", "FLOAT32_MAX", "MAX_PERIOD",
    "MAX_SUBSTEPS", "CONTROLLER_FIELDS", "FIELDS", "GAINS", "PARAM_FIELDS", "CONTROL_PARAMETERS",
    "CONTROLLER_DEFAULTS", "law_fields", "law_param_fields", "ControllerSpec",
    "validate_controller", "controller_defaults", "for_robot", "load_controller",
    # the law registry's names a controller file is checked against
    "LAWS", "INPUT_UNIT", "Field",
]
