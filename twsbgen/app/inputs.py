"""The inputs every use case shares: a robot given as a description or as its derived model.

This module owns :func:`model_of`, the one way an app function turns the robot it was given (a
:class:`~twsbgen.spec.RobotSpec` from load_robot or robot_summary, or a derived
:class:`~twsbgen.model.Model`) into the model it computes with, and :func:`spec_of`, the
description either way (for names, digests and headers).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..model import Model
    from ..spec import RobotSpec

__all__ = ["model_of", "spec_of"]


def model_of(robot: RobotSpec | Model) -> Model:
    """The Euler-Lagrange model of ``robot``: a Model as it is; a RobotSpec derived
    (twsbgen.model.derive, from the on-disk cache when derived before; a robot_summary is read
    whole first)."""
    from ..spec import RobotSpec, with_expressions
    if isinstance(robot, RobotSpec):
        from ..model import derive
        from ..progress import note
        model = derive(with_expressions(robot))
        note(f"derived the model of {robot.name}")
        return model
    return robot


def spec_of(robot: RobotSpec | Model) -> RobotSpec:
    """The description of ``robot`` (a RobotSpec, or a Model's ``spec``)."""
    from ..spec import RobotSpec
    return robot if isinstance(robot, RobotSpec) else robot.spec
