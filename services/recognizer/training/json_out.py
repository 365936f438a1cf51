"""Results as strict JSON: a metric with nothing to measure (NaN) is `null`, never a bare `NaN`.

Python's json writes NaN and Infinity, which is not JSON: `JSON.parse`, jq and strict parsers
refuse the whole file (a class without windows made `teleop eval --json` unreadable).
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np


def _clean(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_clean(v) for v in value]
    if isinstance(value, np.ndarray):
        return _clean(value.tolist())
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def dumps(value: Any, indent: int | None = None) -> str:
    return json.dumps(_clean(value), indent=indent, allow_nan=False, default=float)
