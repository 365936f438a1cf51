from services.robot_side.sdk.messages import *  # noqa: F403
