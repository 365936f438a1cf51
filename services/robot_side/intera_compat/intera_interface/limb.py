from services.robot_side.sdk.interface import Limb  # noqa: F401
