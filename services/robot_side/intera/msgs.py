"""The message shapes the Intera SDK hands back, as small Python types (no ROS needed).

`Point` and `Quaternion` are namedtuples like `Limb.Point` / `Limb.Quaternion` in intera_interface;
`Pose`, `PoseStamped`, `FKResponse` mirror geometry_msgs / SolvePositionFK field names, and
`MotionCommandResult` mirrors intera_motion_msgs' result (`result`, `errorId`,
`last_successful_waypoint`) — but it is truthy exactly when the motion succeeded, as the SDK's
docstring promised and its code did not deliver.
"""

from __future__ import annotations

from collections import namedtuple
from dataclasses import dataclass
from typing import Any

import numpy as np

Point = namedtuple("Point", ["x", "y", "z"])
Quaternion = namedtuple("Quaternion", ["x", "y", "z", "w"])


@dataclass
class Pose:
    position: Point
    orientation: Quaternion

    @classmethod
    def from_arrays(cls, position, orientation) -> Pose:
        return cls(Point(*map(float, position)), Quaternion(*map(float, orientation)))


@dataclass
class Header:
    frame_id: str = "base"
    stamp: float = 0.0


@dataclass
class PoseStamped:
    header: Header
    pose: Pose


@dataclass
class FKResponse:
    """SolvePositionFK's response: one entry per requested configuration."""

    pose_stamp: list[PoseStamped]
    isValid: list[bool]
    inCollision: list[bool]


@dataclass
class MotionCommandResult:
    """Outcome of a motion: `result` True on success, else `errorId` names why."""

    result: bool
    errorId: str = ""
    last_successful_waypoint: int = -1
    message: str = ""
    trajectory_duration: float = 0.0

    def __bool__(self) -> bool:
        return self.result

    def to_dict(self) -> dict[str, Any]:
        return {
            "result": self.result,
            "errorId": self.errorId,
            "last_successful_waypoint": self.last_successful_waypoint,
            "message": self.message,
            "trajectory_duration": self.trajectory_duration,
        }


# errorId values of intera_motion_msgs/MotionCommand.action, plus the few this simulation adds.
FAILED_TO_PARAMETERIZE = "FAILED_TO_PARAMETERIZE"
INVALID_TRAJECTORY_MESSAGE = "INVALID_TRAJECTORY_MESSAGE"
ENDPOINT_DOES_NOT_EXIST = "ENDPOINT_DOES_NOT_EXIST"
CARTESIAN_INTERPOLATION_FAILED = "CARTESIAN_INTERPOLATION_FAILED"
FINAL_POSE_NOT_WITHIN_TOLERANCE = "FINAL_POSE_NOT_WITHIN_TOLERANCE"
PLANNED_JOINT_ACCEL_LIMIT = "PLANNED_JOINT_ACCEL_LIMIT"
PLANNED_MOTION_COLLISION = "PLANNED_MOTION_COLLISION"
PREEMPTED = "PREEMPTED"  # not in Intera: a newer motion replaced this one
STOPPED = "STOPPED"  # not in Intera: stop_trajectory() ended this one
TIMEOUT = "TIMEOUT"  # not in Intera: wait_for_result timed out; the motion goes on


def pose_arrays(pose: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """(position (3,), quaternion xyzw (4,) or None) from any pose spelling a user may pass.

    Accepts `Pose`/`PoseStamped` (or any object with .position.x ... / .pose), a dict
    {'position': ..., 'orientation': ...} as `Limb.endpoint_pose()` returns, or a
    (position, orientation) pair; a missing orientation is None (position-only IK).
    """
    if hasattr(pose, "pose") and not isinstance(pose, dict):
        pose = pose.pose
    if isinstance(pose, dict):
        pos, ori = pose.get("position"), pose.get("orientation")
    elif isinstance(pose, tuple | list) and len(pose) == 2 and not np.isscalar(pose[0]):
        pos, ori = pose
    elif hasattr(pose, "position"):
        pos, ori = pose.position, getattr(pose, "orientation", None)
    else:
        raise TypeError(f"not a pose: {pose!r}")

    def vec(v, n):
        if v is None:
            return None
        if hasattr(v, "x") and not isinstance(v, np.ndarray):
            v = [v.x, v.y, v.z] + ([v.w] if n == 4 else [])
        a = np.asarray(v, dtype=float).reshape(-1)
        if a.size != n:
            raise ValueError(f"expected {n} numbers, got {a.size}")
        return a

    p = vec(pos, 3)
    if p is None:
        raise ValueError("pose has no position")
    return p, vec(ori, 4)
