"""Values as strict JSON can hold them, for every writer of JSON results (the lab's `--json`
outputs, the recorder's messages): arrays and numpy scalars to lists and numbers, bytes to base64,
and a non-finite float to null. Python's json writes NaN and Infinity, which is not JSON:
`JSON.parse`, jq and strict parsers refuse the whole document."""

from __future__ import annotations

import base64
import math
from typing import Any

import numpy as np


def json_ready(value: Any) -> Any:
    """`value` with every array, numpy scalar, bytes and NaN/inf replaced (dicts and lists walked)."""
    if isinstance(value, np.ndarray):
        if value.dtype.kind == "f":
            return json_ready(value.tolist())
        return value.tolist()  # no float in it: nothing to walk (the recorder's hot path)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, bytes | bytearray | memoryview):
        return base64.b64encode(value).decode("ascii")
    if isinstance(value, dict):
        return {k: json_ready(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [json_ready(v) for v in value]
    if isinstance(value, np.generic):
        return json_ready(value.item())
    return value
