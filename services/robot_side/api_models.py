"""The robot API's arguments as strict pydantic models: the same contract style as the wire
messages (shared/schemas.py), and the refusals the hand-written checks gave, with their messages.

    >>> from services.robot_side.api_models import TrajectoryModel, validate
    >>> validate(TrajectoryModel, {"waypoints": [{"joint_angles": [0.0] * 7}]}).waypoints[0].joint_angles
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]

Strict (a str or a bool is not a number, an int is), extra keys forbidden (a misspelt option is
refused naming it, where it was dropped and the motion ran at the default), NaN and infinity
refused. `validate` turns pydantic's `ValidationError` into the project's refusals
(`CommandRefused` and its `InvalidValueError`), so that a caller catching those, and the API's
reply text, stay as they were. Values whose refusal belongs to the robot (joint names, limits,
reachability, the sponge's reach) are passed through to it.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, ValidationError

from .intera.errors import CommandRefused, InvalidValueError
from .intera.limb import JOINT_ANGLE_TOLERANCE

M = TypeVar("M", bound=BaseModel)


class Strict(BaseModel):
    model_config = ConfigDict(strict=True, extra="forbid", allow_inf_nan=False)


# ---------------------------------------------------------------- a trajectory (MotionTrajectory.to_dict)


class OptionsModel(Strict):
    """MotionWaypointOptions' constructor arguments (what its to_dict writes, and n_dim)."""

    n_dim: int = 0
    label: str = "default"
    max_joint_speed_ratio: float | None = None
    joint_tolerances: float | list[float] | None = None
    max_joint_accel: str | float | list[float] | None = None
    max_linear_speed: float | None = None
    max_linear_accel: float | None = None
    max_rotational_speed: float | None = None
    max_rotational_accel: float | None = None
    corner_distance: float | None = None


class PoseModel(Strict):
    position: list[float]
    orientation: list[float] | None = None


class WaypointModel(Strict):
    joint_angles: dict[str, float] | list[float] | None = None
    active_endpoint: str | None = None
    options: OptionsModel | None = None
    pose: PoseModel | None = None


class TrajectoryOptionsModel(Strict):
    interpolation_type: str = "JOINT"
    end_time: float = 0.0
    goal_joint_tolerance: list[float] = []


class TrajectoryModel(Strict):
    label: str | None = None
    joint_names: list[str] | None = None
    trajectory_options: TrajectoryOptionsModel | None = None
    waypoints: list[WaypointModel] = []


# Where each model sits, for the refusal's wording ("unknown key 'x' in waypoint options").
_WHAT = {
    OptionsModel: "waypoint options",
    WaypointModel: "a waypoint",
    TrajectoryOptionsModel: "trajectory_options",
    TrajectoryModel: "a trajectory",
    PoseModel: "a pose",
}

# ---------------------------------------------------------------- RobotApi's methods


class NoArgs(Strict):
    pass


class SpeedArgs(Strict):
    speed: float = 0.3


class PositionsArgs(Strict):
    positions: dict[str, float] | list[float]


class MoveArgs(Strict):
    positions: dict[str, float] | list[float]
    timeout: float = 15.0
    threshold: float = JOINT_ANGLE_TOLERANCE


class NeutralArgs(Strict):
    timeout: float = 15.0
    speed: float = 0.3


class IkArgs(Strict):
    pose: PoseModel
    end_point: str = "right_hand"
    joint_seed: dict[str, float] | None = None
    nullspace_goal: dict[str, float] | list[float] | None = None
    allow_collision: bool = False
    nullspace_gain: float = 0.4


class FkArgs(Strict):
    joint_angles: dict[str, float] | list[float]
    end_point: str = "right_hand"


class SendTrajectoryArgs(Strict):
    trajectory: TrajectoryModel
    wait_for_result: bool = True
    # judged by MotionTrajectory.send_trajectory, whose refusal is a failed result (errorId
    # INVALID_TRAJECTORY_MESSAGE), as a script using the SDK's class gets it
    timeout: Any = None


class SpongeArgs(Strict):
    position: list[float] | None = None


class VelocitiesArgs(Strict):
    velocities: dict[str, float]


class TorquesArgs(Strict):
    torques: dict[str, float]


class TimeoutArgs(Strict):
    timeout: float


class TipArgs(Strict):
    tip: str = "right_hand"


class HeadArgs(Strict):
    angle: float
    speed: float = 1.0


# ---------------------------------------------------------------- ValidationError -> refusal


def _name(loc: tuple[Any, ...]) -> str:
    """'waypoints[0].options.max_joint_speed_ratio' from a pydantic location (union tags dropped)."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        elif "[" in part or part in ("str", "float", "int", "bool", "none") or part[:1].isupper():
            continue  # a union member's tag, not a field
        else:
            out += f".{part}" if out else part
    return out


def _model_at(model: type[BaseModel], path: tuple[Any, ...]) -> type[BaseModel]:
    """The model class at `path` (field names and list indices; union tags are skipped)."""
    current = model
    for part in path:
        if isinstance(part, str) and part in current.model_fields:
            found = _model_in(current.model_fields[part].annotation)
            if found is not None:
                current = found
    return current


def _model_in(ann: Any) -> type[BaseModel] | None:
    """The BaseModel class inside an annotation (list[WaypointModel] | None -> WaypointModel)."""
    if isinstance(ann, type) and issubclass(ann, BaseModel):
        return ann
    for a in getattr(ann, "__args__", ()):
        found = _model_in(a)
        if found is not None:
            return found
    return None


def _prefix(loc: tuple[Any, ...]) -> str:
    """'waypoints[i]: ' for an error inside a waypoint, as MotionTrajectory.from_dict said it."""
    for k, part in enumerate(loc[:-1]):
        if part == "waypoints" and isinstance(loc[k + 1], int) and len(loc) > k + 2:
            return f"waypoints[{loc[k + 1]}]: "
    return ""


def refusal(model: type[BaseModel], exc: ValidationError, what: str = "the arguments") -> CommandRefused:
    """The project's refusal for pydantic's first (most specific) complaint, worded as before
    (`what` names the arguments a model without a name of its own holds)."""
    errors = exc.errors(include_url=False)
    extra = [e for e in errors if e["type"] == "extra_forbidden"]
    if extra:
        parent = min((e["loc"][:-1] for e in extra), key=len)
        keys = [e["loc"][-1] for e in extra if e["loc"][:-1] == parent]
        where = _model_at(model, parent)
        known = sorted(where.model_fields)
        listed = ", ".join(repr(k) for k in keys)
        plural = "s" if len(keys) > 1 else ""
        return CommandRefused(
            f"{_prefix(parent + ('',))}unknown key{plural} {listed} in {_WHAT.get(where, what)}; "
            f"known: {known}"
        )
    missing = [e for e in errors if e["type"] == "missing"]
    if missing:
        return CommandRefused(f"missing argument {_name(missing[0]['loc'])!r}")
    # the deepest error is the one inside the union member that matched the shape given
    err = max(errors, key=lambda e: len(e["loc"]))
    cause = (err.get("ctx") or {}).get("error")
    if isinstance(cause, CommandRefused):
        return cause
    loc, value, kind = err["loc"], err.get("input"), err["type"]
    name, prefix = _name(loc), _prefix(loc)
    if name.startswith("waypoints[") and prefix:
        name = name.split(".", 1)[1] if "." in name else name
    if kind in ("model_type", "dict_type", "model_attributes_type"):
        if len(loc) == 2 and loc[0] == "waypoints" and isinstance(loc[1], int):
            return CommandRefused(
                f"waypoints[{loc[1]}] must be a map like {{'joint_angles': [...]}}, got {type(value).__name__}"
            )
        what = name or _WHAT.get(model, what)
        return CommandRefused(f"{prefix}{what} must be a map, got {type(value).__name__}")
    if kind == "list_type":
        return CommandRefused(f"{prefix}{name} must be a list, got {type(value).__name__}")
    if kind == "finite_number":
        return InvalidValueError(f"{prefix}{name} must be finite, got {value}")
    if kind in ("float_type", "int_type", "float_parsing", "int_from_float", "int_parsing"):
        return InvalidValueError(f"{prefix}{name} must be a number, got {value!r}")
    if kind == "string_type":
        return CommandRefused(f"{prefix}{name} must be a str, got {value!r}")
    if kind == "bool_type":
        return CommandRefused(f"{prefix}{name} must be true or false, got {value!r}")
    return CommandRefused(f"{prefix}{name}: {err['msg']}")


def validate(model: type[M], data: Any, what: str = "the arguments") -> M:
    """`model` from `data`, or the refusal `refusal` words (nothing has moved when it is raised)."""
    if isinstance(data, Mapping) and not isinstance(data, dict):
        data = dict(data)
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise refusal(model, exc, what) from None


def api_dump(m: BaseModel) -> dict[str, Any]:
    """The validated arguments as keyword arguments: nested models as plain dicts."""
    return {k: (v.model_dump(exclude_unset=True) if isinstance(v, BaseModel) else v) for k, v in m}
