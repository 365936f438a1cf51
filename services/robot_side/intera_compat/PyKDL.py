"""PyKDL's frames (only inside `teleop intera-run`): services/robot_side/sdk/kdl.py."""

from services.robot_side.sdk.kdl import Frame, Rotation, Vector  # noqa: F401
