"""intera_motion_interface on the project's robot (only inside `teleop intera-run`): services/robot_side/sdk/motion.py."""

from services.robot_side.sdk.interaction import InteractionOptions, InteractionPublisher  # noqa: F401
from services.robot_side.sdk.motion import (  # noqa: F401
    MotionTrajectory,
    MotionWaypoint,
    MotionWaypointOptions,
    RandomWalk,
)

from . import utility_functions  # noqa: F401
