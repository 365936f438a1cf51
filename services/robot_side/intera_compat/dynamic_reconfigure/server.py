from services.robot_side.sdk.examples import ReconfigureServer as Server  # noqa: F401
