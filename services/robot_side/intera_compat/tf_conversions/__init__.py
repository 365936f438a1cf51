from . import posemath  # noqa: F401
