"""rospy on the project's robot (only inside `teleop intera-run`): services/robot_side/sdk/ros.py."""

from services.robot_side.sdk.ros import *  # noqa: F403
from services.robot_side.sdk.ros import _reset, run_shutdown_hooks  # noqa: F401
