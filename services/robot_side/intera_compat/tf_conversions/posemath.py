from services.robot_side.sdk.kdl import fromMsg, toMsg  # noqa: F401
