"""An Intera-SDK-style API on the simulated Sawyer: script it from a Python prompt.

    >>> from services.robot_side.intera import Limb, SawyerSim
    >>> sim = SawyerSim(); limb = Limb(sim)          # realtime; SawyerSim(realtime=False) runs flat out
    >>> limb.joint_angles()["right_j1"]
    -1.18
    >>> limb.move_to_joint_positions({"right_j0": 0.4, "right_j3": 2.0})
    True
    >>> limb.endpoint_pose()["position"]
    Point(x=..., y=..., z=...)

The same calls work on the remote robot through `services.robot_side.client.RobotClient`
(Zenoh request/reply). See docs/robot.md.
"""

from ..sim import SawyerSim
from .errors import (
    CommandRefused,
    InvalidValueError,
    JointLimitError,
    UnknownEndpointError,
    UnknownJointError,
    UnreachablePoseError,
)
from .limb import JOINT_ANGLE_TOLERANCE, JointLimits, Limb
from .motion import (
    MotionTrajectory,
    MotionWaypoint,
    MotionWaypointOptions,
    TrajectoryOptions,
    get_speed_ratio_preset,
)
from .msgs import FKResponse, MotionCommandResult, Point, Pose, PoseStamped, Quaternion

__all__ = [
    "JOINT_ANGLE_TOLERANCE",
    "CommandRefused",
    "FKResponse",
    "InvalidValueError",
    "JointLimitError",
    "JointLimits",
    "Limb",
    "MotionCommandResult",
    "MotionTrajectory",
    "MotionWaypoint",
    "MotionWaypointOptions",
    "Point",
    "Pose",
    "PoseStamped",
    "Quaternion",
    "SawyerSim",
    "TrajectoryOptions",
    "UnknownEndpointError",
    "UnknownJointError",
    "UnreachablePoseError",
    "get_speed_ratio_preset",
]
