from services.robot_side.sdk.ros import (  # noqa: F401
    ROSException,
    ROSInitException,
    ROSInterruptException,
    ServiceException,
)
