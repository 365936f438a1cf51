from services.robot_side.sdk.motion import (  # noqa: F401
    bool2int,
    boolToggle,
    clamp_float_warn,
    ensure_path_to_file_exists,
    int2bool,
)
