"""The JSON form of every number a command writes (analysis.json, poles.json, roa.json, bound.json).

Low in the layers (numpy only), so that simulate's and bound's writers share analyze's JSON
without importing the analysis. :func:`clean` rounds to 10 significant digits (-0.0 as 0.0),
:func:`json_float` also writes inf as "inf" and nan as null, :func:`jsonable` converts numpy
values and tuples throughout, :func:`to_json` is the file's text.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["clean", "json_float", "jsonable", "to_json"]


def clean(v, digits=10):
    """v as a float rounded to ``digits`` significant digits, -0.0 written as 0.0 (JSON numbers)."""
    v = float(f"{float(v):.{digits}g}")
    return 0.0 if v == 0 else v


def json_float(v):
    """JSON-friendly: floats rounded to 10 digits, inf as "inf", nan as None."""
    if v is None:
        return None
    v = float(v)
    if math.isnan(v):
        return None
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return clean(v)


def jsonable(v):
    if isinstance(v, dict):
        return {str(k): jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return jsonable(v.tolist())
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return json_float(v)
    return v


def to_json(d) -> str:
    import json
    return json.dumps(jsonable(d), indent=2) + "\n"
