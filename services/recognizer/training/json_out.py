"""Results as strict JSON: a metric with nothing to measure (NaN) is `null`, never a bare `NaN`.

Python's json writes NaN and Infinity, which is not JSON: `JSON.parse`, jq and strict parsers
refuse the whole file (a class without windows made `teleop eval --json` unreadable).
"""

from __future__ import annotations

import json
from typing import Any

from shared.json_ready import json_ready


def dumps(value: Any, indent: int | None = None) -> str:
    return json.dumps(json_ready(value), indent=indent, allow_nan=False, default=float)
