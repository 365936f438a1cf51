"""intera_interface on the project's robot (only inside `teleop intera-run`): services/robot_side/sdk/interface.py."""

from services.robot_side.sdk.interface import *  # noqa: F403

from . import limb, settings  # noqa: F401
