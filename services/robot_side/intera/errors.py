"""Refusals: raised before anything moves, so the robot's state is unchanged when one is raised."""

from __future__ import annotations

import math
from typing import Any

import numpy as np


class CommandRefused(ValueError):
    """A command the robot will not carry out; nothing was sent to the controller."""

    error_id = "INVALID_TRAJECTORY_MESSAGE"


class UnknownJointError(CommandRefused, KeyError):
    """A joint name the limb does not have (also a KeyError, like Intera's getters)."""

    def __str__(self) -> str:  # KeyError would print the message quoted
        return str(self.args[0]) if self.args else ""


class InvalidValueError(CommandRefused):
    """NaN, infinity or a non-number where a finite number is needed."""


def finite_number(value: Any, what: str) -> float:
    """`value` as a finite float, or InvalidValueError naming `what`.

    A bool or a str is refused although float() takes it: True moved a joint to 1 rad and
    "0.25" to 0.25 rad, where a mistyped request must be refused (as the wire types are strict).
    """
    if isinstance(value, bool | np.bool_ | str | bytes):
        raise InvalidValueError(f"{what} must be a number, got {value!r}")
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InvalidValueError(f"{what} must be a number, got {value!r}") from None
    if not math.isfinite(v):
        raise InvalidValueError(f"{what} must be finite, got {v}")
    return v


class JointLimitError(CommandRefused):
    """A target outside a joint's position limits."""


class UnreachablePoseError(CommandRefused):
    """A Cartesian pose with no inverse-kinematics solution within the joint limits."""

    error_id = "CARTESIAN_INTERPOLATION_FAILED"


class PlannedCollisionError(CommandRefused):
    """A motion whose planned path would take the arm or the fork into the table or the board."""

    error_id = "PLANNED_MOTION_COLLISION"


class UnknownEndpointError(CommandRefused):
    error_id = "ENDPOINT_DOES_NOT_EXIST"


def positive_number(value: Any, what: str) -> float:
    """`value` as a finite float > 0, or InvalidValueError naming `what`."""
    v = finite_number(value, what)
    if v <= 0:
        raise InvalidValueError(f"{what} must be > 0, got {v}")
    return v


def wait_timeout(value: Any, what: str = "timeout", allow_zero: bool = False) -> float | None:
    """A wait's timeout in seconds: None (no limit) or a finite number > 0 (>= 0: a poll, where
    `allow_zero`).

    Checked before a motion starts: a str failed only in the wait, after the arm had moved, and
    NaN waited for ever. Negative and infinite timeouts are refused rather than given the SDK's
    meaning (no limit), which a caller rarely means and cannot see.
    """
    if value is None:
        return None
    try:
        if allow_zero and finite_number(value, what) == 0:
            return 0.0
        return positive_number(value, what)
    except InvalidValueError as exc:
        raise InvalidValueError(f"{exc} (None waits without a limit)") from None
