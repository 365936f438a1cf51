"""ROS message classes as the Intera SDK's scripts use them, without ROS: mutable fields with
defaults, constructors by keyword or position, `__str__` in the YAML-like shape rospy prints,
and the dictionary form of rospy_message_converter (which the SDK's YAML files are written in).

    >>> from services.robot_side.sdk.messages import Pose, message_to_dict
    >>> p = Pose(); p.position.x = 0.4
    >>> message_to_dict(p)["position"]
    {'x': 0.4, 'y': 0.0, 'z': 0.0}

Only the fields the SDK's examples and intera_interface touch are defined; the field names and
types follow the .msg files of geometry_msgs, std_msgs, sensor_msgs, intera_core_msgs and
intera_motion_msgs.
"""

from __future__ import annotations

import copy
import math
import time as _time
from typing import Any, ClassVar


class Time:
    """rospy.Time: seconds and nanoseconds; `now()` is the run's clock (sim time with --sim)."""

    _clock: ClassVar[Any] = staticmethod(_time.time)

    def __init__(self, secs: float = 0, nsecs: int = 0) -> None:
        total = float(secs) + nsecs * 1e-9
        self.secs = int(math.floor(total))
        self.nsecs = int(round((total - self.secs) * 1e9))

    @classmethod
    def now(cls) -> Time:
        return cls(cls._clock())

    @classmethod
    def from_sec(cls, s: float) -> Time:
        return cls(s)

    def to_sec(self) -> float:
        return self.secs + self.nsecs * 1e-9

    def to_nsec(self) -> int:
        return self.secs * 1_000_000_000 + self.nsecs

    def is_zero(self) -> bool:
        return self.secs == 0 and self.nsecs == 0

    def __sub__(self, other: Any) -> Any:
        if isinstance(other, Duration):
            return type(self)(self.to_sec() - other.to_sec())
        return Duration(self.to_sec() - other.to_sec())

    def __add__(self, other: Duration) -> Time:
        return type(self)(self.to_sec() + other.to_sec())

    def __lt__(self, other: Any) -> bool:
        return self.to_sec() < other.to_sec()

    def __le__(self, other: Any) -> bool:
        return self.to_sec() <= other.to_sec()

    def __eq__(self, other: object) -> bool:
        return isinstance(other, Time | Duration) and self.to_nsec() == other.to_nsec()

    def __hash__(self) -> int:
        return hash(self.to_nsec())

    def __repr__(self) -> str:
        return f"{type(self).__name__}[{self.to_nsec()}]"


class Duration(Time):
    """rospy.Duration."""

    def __sub__(self, other: Any) -> Duration:
        return Duration(self.to_sec() - other.to_sec())

    def __add__(self, other: Any) -> Any:
        if isinstance(other, Duration):
            return Duration(self.to_sec() + other.to_sec())
        return other + self

    def __neg__(self) -> Duration:
        return Duration(-self.to_sec())

    def __mul__(self, k: float) -> Duration:
        return Duration(self.to_sec() * k)

    def __truediv__(self, k: float) -> Duration:
        return Duration(self.to_sec() / k)


class Message:
    """A ROS message: `_fields` maps each field to a default (copied per instance) or a factory."""

    _fields: ClassVar[dict[str, Any]] = {}
    _type: ClassVar[str] = ""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        names = list(self._fields)
        if len(args) > len(names):
            raise TypeError(f"{type(self).__name__} takes {len(names)} fields, got {len(args)}")
        for name, value in zip(names, args, strict=False):
            if name in kwargs:
                raise TypeError(f"{type(self).__name__}: {name} given twice")
            kwargs[name] = value
        unknown = [k for k in kwargs if k not in self._fields]
        if unknown:
            raise AttributeError(f"{type(self).__name__} has no field(s) {unknown}; fields: {names}")
        for name, default in self._fields.items():
            if name in kwargs:
                value = kwargs[name]
            elif isinstance(default, type):
                value = default()
            else:
                value = copy.deepcopy(default)
            object.__setattr__(self, name, value)

    def __eq__(self, other: object) -> bool:
        return type(other) is type(self) and all(getattr(self, k) == getattr(other, k) for k in self._fields)

    __hash__ = None  # type: ignore[assignment]

    def __repr__(self) -> str:
        return _yaml(self, 0).strip()

    __str__ = __repr__


def _yaml(value: Any, indent: int) -> str:
    pad = "  " * indent
    if isinstance(value, Message):
        lines = []
        for k in value._fields:
            v = getattr(value, k)
            if isinstance(v, Message | Time):
                lines.append(f"{pad}{k}:\n{_yaml(v, indent + 1)}")
            elif isinstance(v, list) and v and isinstance(v[0], Message):
                lines.append(f"{pad}{k}:")
                for item in v:
                    body = _yaml(item, indent + 2).lstrip()
                    lines.append(f"{pad}  -\n{pad}    {body}" if body else f"{pad}  - {{}}")
            else:
                lines.append(f"{pad}{k}: {_scalar(v)}")
        return "\n".join(lines)
    if isinstance(value, Time):
        return f"{pad}secs: {value.secs}\n{pad}nsecs: {value.nsecs:9d}"
    return f"{pad}{_scalar(value)}"


def _scalar(v: Any) -> str:
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, bool):
        return str(v)
    if isinstance(v, list | tuple):
        return "[" + ", ".join(_scalar(x) for x in v) + "]"
    return repr(v) if isinstance(v, float) else str(v)


def message_to_dict(msg: Any) -> Any:
    """rospy_message_converter.convert_ros_message_to_dictionary."""
    if isinstance(msg, Message):
        return {k: message_to_dict(getattr(msg, k)) for k in msg._fields}
    if isinstance(msg, Time):
        return {"secs": msg.secs, "nsecs": msg.nsecs}
    if isinstance(msg, list | tuple):
        return [message_to_dict(v) for v in msg]
    return msg


def dict_to_message(cls: type[Message], d: Any, where: str = "") -> Message:
    """convert_dictionary_to_ros_message: a field the message lacks is refused (ValueError naming
    it), as the converter does; lists of messages and times are rebuilt."""
    where = where or cls.__name__
    if not isinstance(d, dict):
        raise ValueError(f"{where} must be a mapping, got {type(d).__name__}")
    unknown = [k for k in d if k not in cls._fields]
    if unknown:
        raise ValueError(f"{where} has no field(s) {unknown}; fields: {list(cls._fields)}")
    kwargs = {}
    for k, v in d.items():
        default = cls._fields[k]
        kind = default if isinstance(default, type) else type(default)
        item = _LIST_OF.get((cls, k))
        if item is not None:
            if not isinstance(v, list):
                raise ValueError(f"{where}.{k} must be a list, got {type(v).__name__}")
            kwargs[k] = [dict_to_message(item, x, f"{where}.{k}[{i}]") for i, x in enumerate(v)]
        elif isinstance(kind, type) and issubclass(kind, Message):
            kwargs[k] = dict_to_message(kind, v, f"{where}.{k}")
        elif isinstance(kind, type) and issubclass(kind, Time):
            if not isinstance(v, dict):
                raise ValueError(f"{where}.{k} must be {{secs, nsecs}}, got {v!r}")
            kwargs[k] = kind(v.get("secs", 0), v.get("nsecs", 0))
        else:
            kwargs[k] = v
    return cls(**kwargs)


# (message class, field) -> the message type of the list's items
_LIST_OF: dict[tuple[type, str], type[Message]] = {}


def _msg(name: str, ros_type: str, fields: dict[str, Any], **consts: Any) -> type[Message]:
    cls = type(name, (Message,), {"_fields": fields, "_type": ros_type, **consts})
    return cls


# ---------------------------------------------------------------- std_msgs

Header = _msg("Header", "std_msgs/Header", {"seq": 0, "stamp": Time, "frame_id": ""})
Empty = _msg("Empty", "std_msgs/Empty", {})
Bool = _msg("Bool", "std_msgs/Bool", {"data": False})
UInt16 = _msg("UInt16", "std_msgs/UInt16", {"data": 0})
Int32 = _msg("Int32", "std_msgs/Int32", {"data": 0})
Float64 = _msg("Float64", "std_msgs/Float64", {"data": 0.0})
String = _msg("String", "std_msgs/String", {"data": ""})

# ---------------------------------------------------------------- geometry_msgs

Point = _msg("Point", "geometry_msgs/Point", {"x": 0.0, "y": 0.0, "z": 0.0})
Vector3 = _msg("Vector3", "geometry_msgs/Vector3", {"x": 0.0, "y": 0.0, "z": 0.0})
Quaternion = _msg("Quaternion", "geometry_msgs/Quaternion", {"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0})
Pose = _msg("Pose", "geometry_msgs/Pose", {"position": Point, "orientation": Quaternion})
PoseStamped = _msg("PoseStamped", "geometry_msgs/PoseStamped", {"header": Header, "pose": Pose})
Twist = _msg("Twist", "geometry_msgs/Twist", {"linear": Vector3, "angular": Vector3})
Wrench = _msg("Wrench", "geometry_msgs/Wrench", {"force": Vector3, "torque": Vector3})

# ---------------------------------------------------------------- sensor_msgs

JointState = _msg(
    "JointState",
    "sensor_msgs/JointState",
    {"header": Header, "name": [], "position": [], "velocity": [], "effort": []},
)

# ---------------------------------------------------------------- intera_core_msgs

EndpointState = _msg(
    "EndpointState",
    "intera_core_msgs/EndpointState",
    {"header": Header, "pose": Pose, "twist": Twist, "wrench": Wrench, "valid": True},
)
JointLimits = _msg(
    "JointLimits",
    "intera_core_msgs/JointLimits",
    {
        "joint_names": [],
        "position_lower": [],
        "position_upper": [],
        "velocity": [],
        "accel": [],
        "effort": [],
    },
)
JointCommand = _msg(
    "JointCommand",
    "intera_core_msgs/JointCommand",
    {
        "header": Header,
        "mode": 0,
        "names": [],
        "position": [],
        "velocity": [],
        "acceleration": [],
        "effort": [],
    },
    POSITION_MODE=1,
    VELOCITY_MODE=2,
    TORQUE_MODE=3,
    TRAJECTORY_MODE=4,
)
InteractionControlCommand = _msg(
    "InteractionControlCommand",
    "intera_core_msgs/InteractionControlCommand",
    {
        "header": Header,
        "interaction_control_active": True,
        "K_impedance": [],
        "max_impedance": [],
        "D_impedance": [],
        "K_nullspace": [],
        "force_command": [],
        "interaction_frame": Pose,
        "endpoint_name": "right_hand",
        "in_endpoint_frame": False,
        "disable_damping_in_force_control": False,
        "disable_reference_resetting": False,
        "interaction_control_mode": [],
        "rotations_for_constrained_zeroG": False,
    },
    IMPEDANCE_MODE=1,
    FORCE_MODE=2,
    IMPEDANCE_WITH_FORCE_LIMIT_MODE=3,
    FORCE_WITH_MOTION_LIMIT_MODE=4,
)
SolvePositionIKRequest = _msg(
    "SolvePositionIKRequest",
    "intera_core_msgs/SolvePositionIKRequest",
    {
        "pose_stamp": [],
        "tip_names": [],
        "seed_mode": 0,
        "seed_angles": [],
        "use_nullspace_goal": [],
        "nullspace_goal": [],
        "nullspace_gain": [],
        "allow_collision": False,
    },
    SEED_AUTO=0,
    SEED_USER=1,
    SEED_CURRENT=2,
    SEED_NS_MAP=3,
)
SolvePositionIKResponse = _msg(
    "SolvePositionIKResponse",
    "intera_core_msgs/SolvePositionIKResponse",
    {"joints": [], "result_type": []},
    RESULT_INVALID=0,
)
SolvePositionFKRequest = _msg(
    "SolvePositionFKRequest",
    "intera_core_msgs/SolvePositionFKRequest",
    {"configuration": [], "tip_names": []},
)
SolvePositionFKResponse = _msg(
    "SolvePositionFKResponse",
    "intera_core_msgs/SolvePositionFKResponse",
    {"pose_stamp": [], "isValid": [], "inCollision": []},
)


class SolvePositionIK:
    """The service type (rospy.ServiceProxy's second argument)."""

    _request_class = SolvePositionIKRequest
    _response_class = SolvePositionIKResponse
    _name = "ik"


class SolvePositionFK:
    _request_class = SolvePositionFKRequest
    _response_class = SolvePositionFKResponse
    _name = "fk"


# ---------------------------------------------------------------- intera_motion_msgs

WaypointOptions = _msg(
    "WaypointOptions",
    "intera_motion_msgs/WaypointOptions",
    {
        "label": "",
        "max_joint_speed_ratio": 0.0,
        "joint_tolerances": [],
        "max_joint_accel": [],
        "max_linear_speed": 0.0,
        "max_linear_accel": 0.0,
        "max_rotational_speed": 0.0,
        "max_rotational_accel": 0.0,
        "corner_distance": 0.0,
    },
)
Waypoint = _msg(
    "Waypoint",
    "intera_motion_msgs/Waypoint",
    {"joint_positions": [], "active_endpoint": "", "pose": PoseStamped, "options": WaypointOptions},
)
TrackingOptions = _msg(
    "TrackingOptions",
    "intera_motion_msgs/TrackingOptions",
    {
        "use_min_time_rate": False,
        "min_time_rate": 0.0,
        "use_max_time_rate": False,
        "max_time_rate": 0.0,
        "goal_joint_tolerance": [],
        "use_settling_time_at_goal": False,
        "settling_time_at_goal": 0.0,
    },
)
TrajectoryOptions = _msg(
    "TrajectoryOptions",
    "intera_motion_msgs/TrajectoryOptions",
    {
        "interpolation_type": "",
        "interaction_control": False,
        "interaction_params": InteractionControlCommand,
        "nso_start_offset_allowed": False,
        "nso_check_end_offset": False,
        "tracking_options": TrackingOptions,
        "end_time": Time,
        "path_interpolation_step": 0.0,
    },
    CARTESIAN="CARTESIAN",
    JOINT="JOINT",
)
Trajectory = _msg(
    "Trajectory",
    "intera_motion_msgs/Trajectory",
    {"label": "", "joint_names": [], "waypoints": [], "trajectory_options": TrajectoryOptions},
)
MotionStatus = _msg(
    "MotionStatus",
    "intera_motion_msgs/MotionStatus",
    {"header": Header, "motion_status": "", "current_trajectory": "", "current_waypoint": 0},
)

_LIST_OF.update(
    {
        (Trajectory, "waypoints"): Waypoint,
        (SolvePositionIKRequest, "pose_stamp"): PoseStamped,
        (SolvePositionIKRequest, "seed_angles"): JointState,
        (SolvePositionIKRequest, "nullspace_goal"): JointState,
        (SolvePositionIKResponse, "joints"): JointState,
        (SolvePositionFKRequest, "configuration"): JointState,
        (SolvePositionFKResponse, "pose_stamp"): PoseStamped,
    }
)
