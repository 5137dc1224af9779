"""One closed-loop run as arrays (:class:`Result`): its own module, with numpy only, so that a
process that only draws or writes runs (reports.plotting's Painter) does not import CasADi or
SymPy to unpickle one."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["Result"]


@dataclass
class Result:
    """One closed-loop run, sampled at the control period (arrays of length N)."""
    t: np.ndarray
    x: np.ndarray
    x_ref: np.ndarray
    pitch: np.ndarray
    pitch_ref: np.ndarray
    torque_left: np.ndarray
    torque_right: np.ndarray
    disturbance: np.ndarray
    fallen: np.ndarray          # bool per sample: the motors are cut (a fall, or the body on the ground)
    period: float
    fall_limit: float
    metrics: dict = field(default_factory=dict)
    # What the plots label: the law (and gains_law, the law of the gain file when it is another
    # law's: "PD on ANPD's gains"), the command's unit and limit, the pitch-reference clamp.
    law: str = ""
    gains_law: str = ""
    command_unit: str = "N m"
    command_limit: float = math.inf
    pitch_ref_limit: float = math.inf

    COLUMNS = ("t", "x", "x_ref", "pitch", "pitch_ref", "torque_left", "torque_right", "disturbance")

    def __repr__(self):
        m = self.metrics
        if not m:
            state = "no metrics"
        elif m["fallen"]:
            state = f"fell at {m['fall_time']:.3g} s"
        else:
            state = ("stayed up, did not settle" if m["settling_time"] is None
                     else f"settled at {m['settling_time']:.3g} s")
        errors = (f"; position RMSE {m['position']['rmse']:.4g} m, angle RMSE "
                  f"{m['angle']['rmse']:.4g} rad" if m else "")
        return (f"Result({len(self.t)} samples every {self.period:g} s over "
                f"{len(self.t) * self.period:g} s: {state}{errors})")

    def arrays(self) -> dict:
        """{column: numpy array} for COLUMNS and ``fallen`` (copies, length N)."""
        out = {c: np.array(getattr(self, c), dtype=float) for c in self.COLUMNS}
        out["fallen"] = np.array(self.fallen, dtype=bool)
        return out

    def to_dict(self) -> dict:
        """Everything as JSON-ready Python values: period, fall_limit, metrics, and each column
        as a list (e.g. ``pandas.DataFrame(result.to_dict()["columns"])``)."""
        return {"period": float(self.period), "fall_limit": float(self.fall_limit),
                "metrics": self.metrics,
                "columns": {k: v.tolist() for k, v in self.arrays().items()}}

    def csv(self):
        rows = [",".join(self.COLUMNS)]
        data = np.column_stack([getattr(self, c) for c in self.COLUMNS])
        rows += [",".join(f"{v:.9g}" for v in row) for row in data]
        return "\n".join(rows) + "\n"
