"""argparse `type=` checks shared by the commands whose options are plain flags (the offline jobs).

A bad number is refused by argparse with the flag's name, instead of dividing by zero or
crashing deep inside the job (a --stride of 0, an --fps of 0 did).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable
from typing import TypeVar

N = TypeVar("N", int, float)


def _parsed(text: str, convert: Callable[[str], N], what: str) -> N:
    try:
        return convert(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None


def positive_int(text: str) -> int:
    """argparse type: an integer >= 1 (a stride of 0 divided by zero, a negative one was taken as 1)."""
    value = _parsed(text, int, "a whole number")
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def positive_float(text: str) -> float:
    """argparse type: a finite number > 0 (--fps 0 divided by zero, a negative one crashed)."""
    value = _parsed(text, float, "a number")
    if not 0 < value < math.inf:
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text!r}")
    return value


def int_at_least(low: int) -> Callable[[str], int]:
    """argparse type: an integer >= `low` (a bad count was a traceback from deep in the job)."""

    def parse(text: str) -> int:
        value = _parsed(text, int, "an integer")
        if value < low:
            raise argparse.ArgumentTypeError(f"must be at least {low}, got {value}")
        return value

    return parse


def fraction(text: str) -> float:
    """argparse type: a score in [0, 1]."""
    value = _parsed(text, float, "a number")
    if not 0.0 <= value <= 1.0:  # NaN fails too
        raise argparse.ArgumentTypeError(f"a score floor is between 0 and 1, got {value}")
    return value
