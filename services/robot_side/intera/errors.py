"""Refusals: raised before anything moves, so the robot's state is unchanged when one is raised."""

from __future__ import annotations

import math
from typing import Any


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
    """`value` as a finite float, or InvalidValueError naming `what`."""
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
