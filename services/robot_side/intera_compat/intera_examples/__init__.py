"""intera_examples' library part (only inside `teleop intera-run`): services/robot_side/sdk/examples.py."""

from services.robot_side.sdk.examples import JointRecorder  # noqa: F401
