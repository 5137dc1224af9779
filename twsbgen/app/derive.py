"""The use case of `twsbgen derive`: a robot description to its Euler-Lagrange model and files.

This module owns :func:`derive`, the workflow the CLI (:mod:`twsbgen.commands.derive`) and the
API (``twsbgen.derive``) both call. The derivation itself is :mod:`twsbgen.model`; what derive
writes (model.json, model.md) and prints is :mod:`twsbgen.reports.derive`.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..model import Model
    from ..spec import RobotSpec

__all__ = ["derive"]


def derive(robot: RobotSpec, out: str | Path | None = None) -> Model:
    """The Euler-Lagrange model of ``robot`` (twsbgen.model.derive): M(q) q'' + C(q, q') q' +
    G(q) = B u + B_xi xi, SI units, with its structural checks (``model.checks``).

    With ``out`` (a folder), model.json and model.md are written there, all or nothing
    (reports.derive.write_model). SpecError on a description the derivation refuses.
    """
    from ..model import derive as derive_model
    model = derive_model(robot)
    if out is not None:
        from ..reports.derive import write_model
        write_model(model, out)
    return model
