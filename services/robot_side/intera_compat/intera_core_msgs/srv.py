from services.robot_side.sdk.messages import (  # noqa: F401
    SolvePositionFK,
    SolvePositionFKRequest,
    SolvePositionFKResponse,
    SolvePositionIK,
    SolvePositionIKRequest,
    SolvePositionIKResponse,
)
