"""`intera_motion_interface` for `teleop intera-run`: MotionTrajectory, MotionWaypoint,
MotionWaypointOptions, InteractionOptions / InteractionPublisher, RandomWalk and the utility
functions, wrapping the intera_motion_msgs messages as the SDK does (`to_msg`, `to_dict`,
`to_string`, YAML files in rospy_message_converter's dictionary form, CSV of joint angles).

`send_trajectory` turns the Trajectory message into the robot API's trajectory dict
(`MotionTrajectory.to_dict` of services/robot_side/intera) and sends it to the run's robot: the
project's planner runs it (quintic joint segments; CARTESIAN: straight tip lines sampled and
solved by IK) and its refusals come back as the result's errorId, before the arm moves.
"""

from __future__ import annotations

import copy
import csv
import os
import random
from typing import Any

import yaml

from ..client import RemoteError
from . import messages as m
from .connection import QUICK_S, current
from .interface import Limb

# ---------------------------------------------------------------- utility_functions


def int2bool(var: Any) -> Any:
    if isinstance(var, int):
        return bool(var)
    return [bool(v) for v in var]


def bool2int(var: Any) -> Any:
    if isinstance(var, bool):
        return int(var)
    return [int(v) for v in var]


def boolToggle(var: Any) -> Any:  # noqa: N802 (the SDK's name)
    if isinstance(var, bool | int):
        return not var
    return [not v for v in var]


def clamp_float_warn(low: float, val: float, upp: float, name: str = "") -> float | None:
    from . import ros

    if not isinstance(val, int | float) or isinstance(val, bool):
        ros.logerr("%s: %r is not a number", name, val)
        return None
    if val < low or val > upp:
        ros.logwarn("%s: %s clamped to [%s, %s]", name, val, low, upp)
        return min(upp, max(low, float(val)))
    return float(val)


def ensure_path_to_file_exists(file_name: str) -> str:
    path = os.path.expanduser(file_name)
    folder = os.path.dirname(path)
    if folder:
        os.makedirs(folder, exist_ok=True)
    return path


class _MessageForm:
    """to_msg / to_dict / to_string / to_yaml_file of the SDK's message wrappers, over the one
    message each holds (named by `_message`)."""

    _message: str

    def to_msg(self) -> Any:
        return copy.deepcopy(getattr(self, self._message))

    def to_dict(self) -> dict[str, Any]:
        return m.message_to_dict(getattr(self, self._message))

    def to_string(self) -> str:
        return yaml.dump(self.to_dict(), default_flow_style=False)

    def to_yaml_file(self, file_name: str) -> None:
        with open(ensure_path_to_file_exists(file_name), "w") as f:
            yaml.dump(self.to_dict(), f, default_flow_style=False)


# ---------------------------------------------------------------- MotionWaypointOptions

ACCEL_PRESETS = {
    "slow": [1.5, 1.5, 3.0, 3.0, 3.0, 3.0, 3.0],
    "medium": [3.5, 2.5, 5.0, 5.0, 5.0, 5.0, 5.0],
    "fast": [7.0, 5.0, 8.0, 8.0, 8.0, 8.0, 8.0],
    "express": [10.0, 8.0, 10.0, 10.0, 12.0, 12.0, 12.0],
}


class MotionWaypointOptions(_MessageForm):
    """A WaypointOptions message with the SDK's defaults and input checks."""

    _message = "_data"

    default_speed_ratio = 0.7
    default_joint_tolerance = 0.05
    default_max_linear_speed = 0.6
    default_max_linear_accel = 0.6
    default_max_rot_speed = 1.57
    default_max_rot_accel = 1.57

    @staticmethod
    def get_accel_preset(accel_name: str) -> list[float] | None:
        preset = ACCEL_PRESETS.get(accel_name)
        if preset is None:
            from . import ros

            ros.logwarn("Did not recognize accel preset. Skipping.")
        return None if preset is None else list(preset)

    def __init__(
        self,
        n_dim: int = 7,
        max_joint_speed_ratio: float | None = None,
        joint_tolerances: Any = None,
        max_linear_speed: float | None = None,
        max_linear_accel: float | None = None,
        max_rotational_speed: float | None = None,
        max_rotational_accel: float | None = None,
        max_joint_accel: Any = None,
        label: str = "default",
        corner_distance: float = 0.0,
    ) -> None:
        # n_dim 0 (the SDK's default) left the per-joint vectors empty; the arm has 7 joints
        self._n_dim = n_dim or 7
        self._data = m.WaypointOptions()
        self.set_max_joint_speed_ratio(max_joint_speed_ratio)
        self.set_joint_tolerances(joint_tolerances)
        self.set_max_linear_speed(max_linear_speed)
        self.set_max_linear_accel(max_linear_accel)
        self.set_max_rotational_speed(max_rotational_speed)
        self.set_max_rotational_accel(max_rotational_accel)
        self.set_max_joint_accel(max_joint_accel)
        self.set_label(label)
        self.set_corner_distance(corner_distance)

    def set_max_joint_speed_ratio(self, speed_ratio: float | None = None) -> None:
        v = clamp_float_warn(
            0.05, self.default_speed_ratio if speed_ratio is None else speed_ratio, 1.0, "speed_ratio"
        )
        if v is not None:
            self._data.max_joint_speed_ratio = v

    def set_joint_tolerances(self, tol: Any = None) -> None:
        if tol is None:
            tol = self.default_joint_tolerance
        if isinstance(tol, int | float):
            v = clamp_float_warn(1e-6, tol, float("inf"), "joint tolerance")
            if v is not None:
                self._data.joint_tolerances = [v] * self._n_dim
        elif len(tol) == self._n_dim:
            self._data.joint_tolerances = [float(t) for t in tol]
        elif not tol:
            self._data.joint_tolerances = []
        else:
            from . import ros

            ros.logerr("Invalid input to set_joint_tolerances!")

    def _set(self, field: str, value: float | None, default: float, name: str) -> None:
        v = clamp_float_warn(0.001, default if value is None else value, float("inf"), name)
        if v is not None:
            setattr(self._data, field, v)

    def set_max_linear_speed(self, speed: float | None = None) -> None:
        self._set("max_linear_speed", speed, self.default_max_linear_speed, "max linear speed")

    def set_max_linear_accel(self, accel: float | None = None) -> None:
        self._set("max_linear_accel", accel, self.default_max_linear_accel, "max linear accel")

    def set_max_rotational_speed(self, speed: float | None = None) -> None:
        self._set("max_rotational_speed", speed, self.default_max_rot_speed, "max rotational speed")

    def set_max_rotational_accel(self, accel: float | None = None) -> None:
        self._set("max_rotational_accel", accel, self.default_max_rot_accel, "max rotational accel")

    def set_max_joint_accel(self, max_joint_accel: Any = None) -> None:
        if max_joint_accel is None:
            max_joint_accel = "fast"
        if isinstance(max_joint_accel, str):
            preset = self.get_accel_preset(max_joint_accel)
            if preset is not None:
                self._data.max_joint_accel = preset[: self._n_dim]
        elif isinstance(max_joint_accel, int | float):
            ratio = clamp_float_warn(0.001, max_joint_accel, 1.0, "joint accel")
            if ratio is not None:  # every joint scaled (the SDK scaled only n_dim of them, 0 by default)
                self._data.max_joint_accel = [a * ratio for a in ACCEL_PRESETS["express"][: self._n_dim]]
        elif not max_joint_accel:
            self._data.max_joint_accel = []
        else:
            self._data.max_joint_accel = [float(a) for a in max_joint_accel]

    def set_label(self, label: str = "default") -> None:
        if isinstance(label, str):
            self._data.label = label

    def set_corner_distance(self, corner_distance: float | None = None) -> None:
        v = clamp_float_warn(0.0, 0.0 if corner_distance is None else corner_distance, 0.5, "corner_distance")
        if v is not None:
            self._data.corner_distance = v


# ---------------------------------------------------------------- MotionWaypoint

DEFAULT_JOINT_ANGLES = [0.0, -0.9, 0.0, 1.8, 0.0, -0.9, 0.0]


class MotionWaypoint(_MessageForm):
    """A Waypoint message: joint angles and/or a Cartesian pose, an end point and options."""

    _message = "_data"

    @staticmethod
    def get_default_joint_angles() -> list[float]:
        return list(DEFAULT_JOINT_ANGLES)

    @staticmethod
    def get_default_active_endpoint() -> str:
        return "right_hand"

    def __init__(
        self,
        joint_angles: Any = (),
        active_endpoint: str | None = None,
        options: Any = None,
        limb: Any = None,
    ):
        self._data = m.Waypoint()
        self._limb = limb if limb is not None else Limb()
        self.set_joint_angles(list(joint_angles) if joint_angles is not None else None, active_endpoint)
        self.set_waypoint_options(options)

    def set_from_message(self, wpt_msg: m.Waypoint) -> None:
        if isinstance(wpt_msg, m.Waypoint):
            self._data = copy.deepcopy(wpt_msg)

    def set_waypoint_options(self, options: Any = None) -> None:
        if options is None:
            self._data.options = MotionWaypointOptions(len(self._data.joint_positions) or 7).to_msg()
        elif isinstance(options, m.WaypointOptions):
            self._data.options = copy.deepcopy(options)
        elif isinstance(options, MotionWaypointOptions):
            self._data.options = options.to_msg()
        else:
            from . import ros

            ros.logerr("Cannot set waypoint options: invalid instance type!")

    def set_angles_from_joint_state(self, joint_state: m.JointState) -> None:
        self.set_joint_angles(joint_angles=list(joint_state.position))

    def get_joint_angles(self) -> list[float]:
        return list(self._data.joint_positions)

    def set_joint_angles(
        self, joint_angles: Any = (), active_endpoint: str | None = None, perform_fk: Any = False
    ):
        if joint_angles is None:
            joint_angles = self.get_default_joint_angles()
        joint_angles = [float(a) for a in joint_angles]
        if active_endpoint is None:
            active_endpoint = self.get_default_active_endpoint()
        pose = m.PoseStamped()
        if perform_fk and joint_angles:
            p = self._limb.joint_angles_to_cartesian_pose(
                dict(zip(self._limb.joint_names(), joint_angles, strict=False)), active_endpoint
            )
            if p is None:
                from . import ros

                ros.logerr("Failed to compute end effector pose!")
            else:
                pose.pose = p
        self._data.pose = pose
        self._data.joint_positions = joint_angles
        self._data.active_endpoint = active_endpoint

    def set_cartesian_pose(
        self, pose: Any = None, active_endpoint: str | None = None, joint_angles: Any = ()
    ):
        if pose is None:
            pose = m.PoseStamped()
        elif isinstance(pose, m.Pose):
            pose = m.PoseStamped(pose=pose)
        self._data.pose = copy.deepcopy(pose)
        self._data.joint_positions = [float(a) for a in (joint_angles or [])]
        self._data.active_endpoint = active_endpoint or self.get_default_active_endpoint()


# ---------------------------------------------------------------- the result


class MotionCommandResult:
    """intera_motion_msgs/MotionCommandResult: result, errorId, last_successful_waypoint."""

    def __init__(self, d: dict[str, Any]) -> None:
        self.result = bool(d.get("result"))
        self.errorId = d.get("errorId", "")  # noqa: N815 (the message's field)
        self.last_successful_waypoint = int(d.get("last_successful_waypoint", -1))
        self.message = d.get("message", "")

    def __bool__(self) -> bool:
        return self.result

    def __repr__(self) -> str:
        return (
            f'result: {self.result}\nerrorId: "{self.errorId}"\n'
            f"last_successful_waypoint: {self.last_successful_waypoint}"
        )


class InteractionRefused(Exception):
    """Interaction options the simulated arm cannot honour (a finite stiffness, force control)."""


def _has_pose(wpt: m.Waypoint) -> bool:
    """The SDK's test of a set pose: position and orientation not all zero."""
    p, q = wpt.pose.pose.position, wpt.pose.pose.orientation
    return bool(p.x + p.y + p.z) and bool(q.w + q.x + q.y + q.z)


def _options_dict(o: m.WaypointOptions) -> dict[str, Any]:
    d: dict[str, Any] = {
        "label": o.label or "default",
        "max_joint_speed_ratio": float(o.max_joint_speed_ratio) or None,
        "max_linear_speed": float(o.max_linear_speed) or None,
        "max_linear_accel": float(o.max_linear_accel) or None,
        "max_rotational_speed": float(o.max_rotational_speed) or None,
        "max_rotational_accel": float(o.max_rotational_accel) or None,
        "corner_distance": float(o.corner_distance),
    }
    if len(o.joint_tolerances) == 7:
        d["joint_tolerances"] = [float(t) for t in o.joint_tolerances]
    if len(o.max_joint_accel) == 7:
        d["max_joint_accel"] = [float(a) for a in o.max_joint_accel]
    return {k: v for k, v in d.items() if v is not None}


# ---------------------------------------------------------------- MotionTrajectory


class MotionTrajectory(_MessageForm):
    """A Trajectory message, sent to the robot's motion controller (the project's planner)."""

    _message = "_traj"

    def __init__(
        self,
        label: str | None = None,
        joint_names: Any = None,
        trajectory_options: Any = None,
        limb: Any = None,
    ):
        self._traj = m.Trajectory()
        self._limb = limb if limb is not None else Limb()
        self._result: MotionCommandResult | None = None
        self._state = "idle"
        self.set_label(label)
        self.set_joint_names(joint_names)
        self.set_trajectory_options(trajectory_options)

    # -- building
    def set_data(self, traj_msg: m.Trajectory) -> None:
        if isinstance(traj_msg, m.Trajectory):
            self._traj = copy.deepcopy(traj_msg)

    def set_label(self, label: str | None = None) -> None:
        self._traj.label = "default" if label is None else label

    def get_label(self) -> str:
        return self._traj.label

    def set_joint_names(self, joint_names: Any = None) -> None:
        self._traj.joint_names = list(joint_names) if joint_names is not None else self._limb.joint_names()

    def set_trajectory_options(self, trajectory_options: Any = None) -> None:
        if trajectory_options is None:
            trajectory_options = m.TrajectoryOptions(interpolation_type=m.TrajectoryOptions.JOINT)
        if not isinstance(trajectory_options, m.TrajectoryOptions):
            from . import ros

            ros.logerr("Cannot append options: invalid instance type!")
            return
        self._traj.trajectory_options = copy.deepcopy(trajectory_options)

    def get_dimension(self) -> int:
        return len(self._traj.joint_names)

    def clear_waypoints(self) -> None:
        self._traj.waypoints = []

    def append_waypoint(self, waypoint: Any) -> bool:
        if isinstance(waypoint, m.Waypoint):
            self._traj.waypoints.append(copy.deepcopy(waypoint))
        elif isinstance(waypoint, MotionWaypoint):
            self._traj.waypoints.append(waypoint.to_msg())
        else:
            from . import ros

            ros.logerr("Invalid waypoint - cannot append to trajectory!")
            return False
        return True

    def get_waypoint_joint_angles_as_list(self) -> list[list[Any]]:
        return [list(self._traj.joint_names)] + [list(w.joint_positions) for w in self._traj.waypoints]

    def set_log_file_name(self, name: str) -> None:
        current().note_once(
            "logfile", "set_log_file_name: the simulated motion controller writes no log file"
        )

    # -- messages and files
    def from_dict(self, dictionary: Any) -> bool:
        from . import ros

        try:
            self._traj = m.dict_to_message(m.Trajectory, dictionary)
        except (ValueError, TypeError) as exc:
            ros.logerr("Could not convert string to trajectory message: %s", exc)
            return False
        return True

    def load_yaml_file(self, file_name: str) -> bool:
        from . import ros

        try:
            with open(os.path.expanduser(file_name)) as f:
                data = yaml.safe_load(f)
        except (OSError, yaml.YAMLError) as exc:
            ros.logerr("Could not open file traj yaml file: %s", exc)
            return False
        return self.from_dict(data)

    def to_csv_file(self, file_name: str) -> None:
        # text mode: the SDK's "wb" fails under Python 3
        with open(ensure_path_to_file_exists(file_name), "w", newline="") as f:
            csv.writer(f).writerows(self.get_waypoint_joint_angles_as_list())

    # -- sending
    def _api_dict(self) -> dict[str, Any]:
        """The robot API's trajectory dict for this message (see the module docstring)."""
        opts = self._traj.trajectory_options
        itype = (opts.interpolation_type or "JOINT").upper()
        if opts.interaction_control:
            from .interaction import judge

            kind, why = judge(opts.interaction_params)
            current().note_once("interaction", f"trajectory interaction options: {why}")
            if kind == "refuse":
                raise InteractionRefused(why)
        names = list(self._traj.joint_names)
        waypoints = []
        for w in self._traj.waypoints:
            d: dict[str, Any] = {"options": _options_dict(w.options)}
            if w.active_endpoint:
                d["active_endpoint"] = w.active_endpoint
            angles = [float(a) for a in w.joint_positions]
            pose = w.pose.pose if _has_pose(w) else None
            if itype == "CARTESIAN" and pose is None and angles:
                # as the SDK's _check_cartesian_options does: the pose from FK of the angles
                pose = self._limb.joint_angles_to_cartesian_pose(
                    dict(zip(names, angles, strict=False)), w.active_endpoint or "right_hand"
                )
            if pose is not None and (itype == "CARTESIAN" or not angles):
                p, q = pose.position, pose.orientation
                d["pose"] = {"position": [p.x, p.y, p.z], "orientation": [q.x, q.y, q.z, q.w]}
            if angles:
                d["joint_angles"] = angles
            waypoints.append(d)
        return {
            "label": self._traj.label or "default",
            "joint_names": names,
            "trajectory_options": {"interpolation_type": itype},
            "waypoints": waypoints,
        }

    def send_trajectory(self, wait_for_result: bool = True, timeout: float | None = None) -> Any:
        """Send to the motion controller; with wait, the MotionCommandResult (None on timeout, as
        the SDK's), else True once sent. None for an empty trajectory."""
        from . import ros

        if not self._traj.waypoints:
            ros.logerr("Trajectory is empty! Cannot send.")
            return None
        try:
            traj = self._api_dict()
        except InteractionRefused as exc:
            ros.logerr("Trajectory refused before the arm moved: %s", exc)
            self._result = MotionCommandResult(
                {"result": False, "errorId": "INTERACTION_CONTROL_NOT_SIMULATED", "message": str(exc)}
            )
            return self._result
        except RemoteError as exc:
            ros.logerr("Trajectory refused: %s", exc)
            self._result = MotionCommandResult({"result": False, "errorId": "INVALID_TRAJECTORY_MESSAGE"})
            return self._result
        wait = None if timeout is None else float(timeout)
        self._state = "running"
        try:
            r = current().call(
                "send_trajectory",
                wait_s=(wait if wait is not None else 3600.0) + QUICK_S,
                trajectory=traj,
                wait_for_result=bool(wait_for_result),
                timeout=wait,
            )
        except RemoteError as exc:
            ros.logerr("Trajectory refused: %s", exc)
            self._state = "done"
            self._result = MotionCommandResult(
                {"result": False, "errorId": "INVALID_TRAJECTORY_MESSAGE", "message": str(exc)}
            )
            return self._result
        if not wait_for_result:
            return True
        self._state = "done"
        if r.get("errorId") == "TIMEOUT":
            ros.logwarn(
                "send_trajectory: no result within %s s (%s); the motion goes on", timeout, r.get("message")
            )
            return None
        if not r.get("result"):
            ros.logerr("motion %s: %s", r.get("errorId"), r.get("message"))
        self._result = MotionCommandResult(r)
        return self._result

    def wait_for_result(self, timeout: float | None = None) -> Any:
        return self._result

    def get_state(self) -> str:
        return self._state

    def stop_trajectory(self) -> MotionCommandResult:
        r = current().call("stop_trajectory", wait_s=QUICK_S)
        return MotionCommandResult(r)


# ---------------------------------------------------------------- RandomWalk


class RandomWalk:
    """A random walk within padded joint limits, each step at most a fraction of each range."""

    def __init__(self, seed: int = 0) -> None:
        self._low: list[float] | None = None
        self._upp: list[float] | None = None
        self._last: list[float] | None = None
        self._dim: int | None = None
        self._pad = 0.0
        self._dist = 1.0
        if seed > 0:
            random.seed(seed)

    def _dim_ok(self, v: list[float]) -> bool:
        if self._dim is None:
            self._dim = len(v)
        return self._dim == len(v)

    def set_lower_limits(self, low: list[float]) -> bool:
        ok = self._dim_ok(low)
        if ok:
            self._low = list(low)
        return ok

    def set_upper_limits(self, upp: list[float]) -> bool:
        ok = self._dim_ok(upp)
        if ok:
            self._upp = list(upp)
        return ok

    def set_last_point(self, val: list[float]) -> bool:
        ok = self._dim_ok(val)
        if ok:
            self._last = list(val)
        return ok

    def set_boundary_padding(self, pad: float) -> None:
        self._pad = min(0.499999, max(0.0, pad))

    def set_maximum_distance(self, dist: float) -> None:
        self._dist = min(1.0, max(0.00001, dist))

    def get_last_point(self) -> list[float] | None:
        return None if self._last is None else list(self._last)

    def get_next_point(self) -> list[float] | None:
        if self._low is None or self._upp is None or self._last is None:
            return None
        point = []
        for low, upp, val in zip(self._low, self._upp, self._last, strict=True):
            r = upp - low
            lo, hi = (
                max(low + self._pad * r, val - self._dist * r),
                min(upp - self._pad * r, val + self._dist * r),
            )
            if lo > hi:
                lo, hi = low + self._pad * r, upp - self._pad * r
            point.append(lo + (hi - lo) * random.random())
        self._last = point
        return list(point)
