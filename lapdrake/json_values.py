"""JSON has no NaN or infinity: `finite_json` turns a report's non-finite floats into null, recursively,
so `json.dumps(..., allow_nan=False)` never fails on a figure that could not be computed."""

from __future__ import annotations

import math


def finite_json(value):
    """`value` with every non-finite float (NaN, ±inf) replaced by None, through dicts, lists and tuples."""
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: finite_json(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite_json(v) for v in value]
    return value
