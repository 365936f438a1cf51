"""`intera_interface` for `teleop intera-run`: the arm (`Limb`, `JointLimits`), the robot's state
(`RobotEnable`, `RobotParams`), the head, and stand-ins for the parts the simulated Sawyer lacks
(navigator, cuff, lights, head display, digital I/O, cameras, gripper), each saying once what it
lacks. Names, defaults and return shapes follow intera_interface 5.x; every call goes to the
run's robot (`connection.current()`), in-process or over Zenoh, through the robot's API.
"""

from __future__ import annotations

import collections
from collections.abc import Callable, Mapping
from typing import Any

from ..client import RemoteError
from . import messages as m
from .connection import QUICK_S, current

CHECK_VERSION = True
SDK_VERSION = "5.3.0"
JOINT_ANGLE_TOLERANCE = 0.008726646  # rad
HEAD_PAN_ANGLE_TOLERANCE = 0.1396263401  # rad
HEAD_MAX_SPEED = 1.8  # rad/s, the head_pan joint's velocity limit (a set_pan speed of 1.0)
JOINT_NAMES = [f"right_j{i}" for i in range(7)]


def _call(method: str, wait_s: float | None = None, **args: Any) -> Any:
    return current().call(method, wait_s=wait_s, **args)


def _pose_args(pose: Any) -> dict[str, Any]:
    """{'position': [x, y, z], 'orientation': [x, y, z, w] or None} from a Pose / PoseStamped /
    dict / namedtuple pose (what the API takes)."""
    if hasattr(pose, "pose") and not isinstance(pose, Mapping):
        pose = pose.pose
    if isinstance(pose, Mapping):
        pos, ori = pose.get("position"), pose.get("orientation")
    else:
        pos, ori = pose.position, getattr(pose, "orientation", None)

    def vec(v: Any, keys: str) -> list[float] | None:
        if v is None:
            return None
        if hasattr(v, "x"):
            return [float(getattr(v, k)) for k in keys]
        return [float(x) for x in v]

    return {"position": vec(pos, "xyz"), "orientation": vec(ori, "xyzw")}


def _pose_msg(position: list[float], orientation: list[float]) -> m.Pose:
    return m.Pose(m.Point(*position), m.Quaternion(*orientation))


class Limb:
    """intera_interface.Limb: the simulated Sawyer's right arm."""

    Point = collections.namedtuple("Point", ["x", "y", "z"])
    Quaternion = collections.namedtuple("Quaternion", ["x", "y", "z", "w"])

    def __init__(self, limb: str = "right", synchronous_pub: bool = False) -> None:
        if limb != "right":
            raise ValueError(f"the simulated Sawyer has one limb, 'right' (got {limb!r})")
        self.name = limb
        self._joint_names = _call("joint_names")
        self._speed = 0.3

    # -- state
    def joint_names(self) -> list[str]:
        return list(self._joint_names)

    def joint_angle(self, joint: str) -> float:
        return self.joint_angles()[joint]

    def joint_angles(self) -> dict[str, float]:
        return dict(_call("joint_angles"))

    def joint_ordered_angles(self) -> list[float]:
        a = self.joint_angles()
        return [a[n] for n in self._joint_names]

    def joint_velocity(self, joint: str) -> float:
        return self.joint_velocities()[joint]

    def joint_velocities(self) -> dict[str, float]:
        return dict(_call("joint_velocities"))

    def joint_effort(self, joint: str) -> float:
        return self.joint_efforts()[joint]

    def joint_efforts(self) -> dict[str, float]:
        return dict(_call("joint_efforts"))

    def endpoint_pose(self) -> dict[str, Any]:
        p = _call("endpoint_pose")
        return {"position": Limb.Point(*p["position"]), "orientation": Limb.Quaternion(*p["orientation"])}

    def endpoint_velocity(self) -> dict[str, Any]:
        v = _call("endpoint_velocity")
        return {"linear": Limb.Point(*v["linear"]), "angular": Limb.Point(*v["angular"])}

    def endpoint_effort(self) -> dict[str, Any]:
        w = _call("endpoint_effort")
        return {"force": Limb.Point(*w["force"]), "torque": Limb.Point(*w["torque"])}

    def tip_state(self, tip_name: str = "right_hand") -> m.EndpointState | None:
        """The EndpointState of `tip_name` (right_hand or utensil_tip), or None for another tip."""
        try:
            s = _call("tip_state", tip=tip_name)
        except RemoteError as exc:
            current().note_once(f"tip:{tip_name}", f"tip_state: {exc}")
            return None
        return m.EndpointState(
            header=m.Header(stamp=m.Time.now(), frame_id="base"),
            pose=_pose_msg(s["position"], s["orientation"]),
            twist=m.Twist(m.Vector3(*s["linear"]), m.Vector3(*s["angular"])),
        )

    def has_collided(self) -> bool:
        return False

    # -- position control
    def set_joint_position_speed(self, speed: float = 0.3) -> None:
        self._speed = float(_call("set_joint_position_speed", speed=speed))

    def set_joint_positions(self, positions: Mapping[str, float]) -> None:
        _call("set_joint_positions", positions=dict(positions))

    def set_joint_trajectory(self, names, positions, velocities, accelerations) -> None:
        """Position-mode approximation: the positions, reached at the speed ratio (no
        feed-forward velocity/acceleration: the controller plans its own)."""
        current().note_once(
            "set_joint_trajectory", "set_joint_trajectory: velocities and accelerations are re-planned"
        )
        self.set_joint_positions(dict(zip(names, positions, strict=True)))

    def move_to_neutral(self, timeout: float = 15.0, speed: float = 0.3) -> bool:
        return _call("move_to_neutral", wait_s=timeout + QUICK_S, timeout=timeout, speed=speed)

    def move_to_joint_positions(
        self,
        positions: Mapping[str, float],
        timeout: float = 15.0,
        threshold: float = JOINT_ANGLE_TOLERANCE,
        test: Callable[[], bool] | None = None,
    ) -> bool:
        if test is None:
            return _call(
                "move_to_joint_positions",
                wait_s=timeout + QUICK_S,
                positions=dict(positions),
                timeout=timeout,
                threshold=threshold,
            )
        # a client-side test: command, then poll at 100 Hz as the SDK does
        robot = current()
        self.set_joint_positions(positions)
        end = robot.now() + timeout
        while robot.now() < end:
            a = self.joint_angles()
            if all(abs(a[n] - v) < threshold for n, v in positions.items()) or test():
                return True
            robot.sleep(0.01)
        return False

    # -- velocity and torque control
    def set_joint_velocities(self, velocities: Mapping[str, float]) -> None:
        _call("set_joint_velocities", velocities={k: float(v) for k, v in velocities.items()})

    def set_joint_torques(self, torques: Mapping[str, float]) -> None:
        _call("set_joint_torques", torques={k: float(v) for k, v in torques.items()})

    def set_command_timeout(self, timeout: float) -> None:
        _call("set_command_timeout", timeout=float(timeout))

    def exit_control_mode(self, timeout: float = 0.2) -> None:
        _call("exit_control_mode")

    # -- kinematics
    def ik_request(
        self,
        pose: Any,
        end_point: str = "right_hand",
        joint_seed: Mapping[str, float] | None = None,
        nullspace_goal: Any = None,
        nullspace_gain: float = 0.4,
        allow_collision: bool = False,
    ) -> dict[str, float] | bool:
        return _call(
            "ik_request",
            pose=_pose_args(pose),
            end_point=end_point,
            joint_seed=None if joint_seed is None else dict(joint_seed),
            nullspace_goal=nullspace_goal,
            nullspace_gain=float(nullspace_gain),
            allow_collision=bool(allow_collision),
        )

    def fk_request(self, joint_angles: Mapping[str, float], end_point: str = "right_hand") -> Any:
        try:
            r = _call("fk_request", joint_angles=dict(joint_angles), end_point=end_point)
        except RemoteError as exc:
            current().note_once("fk", f"fk_request: {exc}")
            return False
        ps = m.PoseStamped(m.Header(frame_id="base"), _pose_msg(r["position"], r["orientation"]))
        return m.SolvePositionFKResponse(pose_stamp=[ps], isValid=[True], inCollision=[r["inCollision"]])

    def joint_angles_to_cartesian_pose(
        self, joint_angles: Mapping[str, float], end_point: str = "right_hand"
    ):
        r = self.fk_request(joint_angles, end_point)
        return r.pose_stamp[0].pose if r else None


class JointLimits:
    """intera_interface.JointLimits, from the robot's model."""

    def __init__(self) -> None:
        self._lim = _call("joint_limits")

    def _get(self, key: str, names: list[str]) -> list[float]:
        return [self._lim[key][n] for n in names]

    def joint_position_lower_limits(self) -> dict[str, float]:
        return dict(self._lim["lower"])

    def joint_position_upper_limits(self) -> dict[str, float]:
        return dict(self._lim["upper"])

    def joint_velocity_limits(self) -> dict[str, float]:
        return dict(self._lim["velocity"])

    def joint_acceleration_limits(self) -> dict[str, float]:
        return dict(self._lim["accel"])

    def joint_effort_limits(self) -> dict[str, float]:
        return dict(self._lim["effort"])

    def get_joint_lower_limits(self, joint_names: list[str]) -> list[float]:
        return self._get("lower", joint_names)

    def get_joint_upper_limits(self, joint_names: list[str]) -> list[float]:
        return self._get("upper", joint_names)

    def get_joint_velocity_limits(self, joint_names: list[str]) -> list[float]:
        return self._get("velocity", joint_names)

    def get_joint_acceleration_limits(self, joint_names: list[str]) -> list[float]:
        return self._get("accel", joint_names)

    def get_joint_effort_limits(self, joint_names: list[str]) -> list[float]:
        return self._get("effort", joint_names)


# ---------------------------------------------------------------- the robot's state


class _State:
    def __init__(self) -> None:
        self.enabled, self.stopped, self.error, self.estop_button, self.estop_source = (
            True,
            False,
            False,
            0,
            0,
        )

    def __repr__(self) -> str:
        return f"enabled: {self.enabled}\nstopped: {self.stopped}\nerror: {self.error}"


class RobotEnable:
    """The simulated arm is always enabled: disable() is declined with a note."""

    def __init__(self, versioncheck: bool = False) -> None:
        self._state = _State()

    def state(self) -> _State:
        return self._state

    def enable(self) -> None:
        pass

    def disable(self) -> None:
        current().note_once(
            "disable", "RobotEnable.disable: the simulated arm stays enabled (it holds its pose)"
        )

    def reset(self) -> None:
        pass

    def stop(self) -> None:
        _call("stop_trajectory", wait_s=QUICK_S)

    def version_check(self) -> bool:
        return True


class RobotParams:
    def get_limb_names(self) -> list[str]:
        return ["right"]

    def get_joint_names(self, limb_name: str = "right") -> list[str]:
        return list(JOINT_NAMES) if limb_name == "right" else []

    def get_robot_name(self) -> str:
        return "sawyer"

    def get_camera_names(self) -> list[str]:
        return []

    def get_camera_details(self) -> dict[str, Any]:
        return {}

    @staticmethod
    def log_message(msg: str, log_level: str = "INFO") -> None:
        print(f"[{log_level}] {msg}", flush=True)


# ---------------------------------------------------------------- the head (the sim has one)


class Head:
    """The head's pan joint (the URDF's head_pan)."""

    def pan(self) -> float:
        return float(_call("head_pan"))

    def panning(self) -> bool:
        return False

    def set_pan(
        self, angle: float, speed: float = 1.0, timeout: float = 10.0, active_cancellation: bool = False
    ):
        """Turn towards `angle` at `speed` x the head's top speed; wait up to `timeout` s (0: no wait)."""
        speed = min(1.0, max(0.01, float(speed)))
        _call("set_head_pan", angle=float(angle), speed=speed * HEAD_MAX_SPEED)
        if timeout and timeout > 0:
            robot = current()
            end = robot.now() + float(timeout)
            while robot.now() < end and abs(self.pan() - angle) > HEAD_PAN_ANGLE_TOLERANCE:
                robot.sleep(0.01)

    def blocked(self) -> bool:
        return False


# ---------------------------------------------------------------- stand-ins for parts the sim lacks


def _lacks(part: str) -> None:
    current().note_once(part, f"the simulated Sawyer has no {part}: the call is accepted and does nothing")


class _Signal:
    def connect(self, fn: Callable[..., Any]) -> None:
        pass

    def disconnect(self, fn: Callable[..., Any]) -> None:
        pass


class Navigator:
    """No navigator buttons on the sim; intera-run's --press NAME@T presses one at run time T."""

    def __init__(self) -> None:
        self._callbacks: dict[int, tuple[Callable[[Any], None], str]] = {}
        robot = current()
        if not getattr(robot, "presses", None):
            _lacks("navigator (press its buttons with intera-run --press NAME@SECONDS)")
        hooks = robot.__dict__.setdefault("on_tick", [])
        hooks.append(self._fire)

    def _fire(self, now: float) -> None:
        robot = current()
        due = [p for p in getattr(robot, "presses", []) if p[1] <= now]
        for p in due:
            robot.presses.remove(p)
            print(f"[intera-run] navigator: {p[0]} pressed (--press) at {now:.2f} s", flush=True)
            for fn, name in list(self._callbacks.values()):
                if name == p[0]:
                    fn(1)
                    fn(0)

    def register_callback(
        self, callback_function: Callable[[Any], None], signal_name: str, poll_rate: int = 10
    ) -> int:
        i = len(self._callbacks) + 1
        self._callbacks[i] = (callback_function, signal_name)
        return i

    def deregister_callback(self, callback_id: int) -> bool:
        return self._callbacks.pop(callback_id, None) is not None

    def get_wheel_state(self, wheel_name: str) -> int:
        return 0

    def get_button_state(self, button_name: str) -> int:
        return 0

    def list_all_items(self) -> list[str]:
        return [
            "right_button_ok",
            "right_button_back",
            "right_button_show",
            "right_button_triangle",
            "right_button_square",
            "right_button_circle",
        ]


class Cuff:
    def __init__(self, limb: str = "right") -> None:
        _lacks("cuff")

    def lower_button(self) -> bool:
        return False

    def upper_button(self) -> bool:
        return False

    def cuff_button(self) -> bool:
        return False

    def register_callback(self, *args: Any, **kwargs: Any) -> int:
        return 0

    def deregister_callback(self, *args: Any) -> bool:
        return True


class Lights:
    def __init__(self) -> None:
        _lacks("lights")

    def list_all_lights(self) -> list[str]:
        return []

    def set_light_state(self, name: str, on: bool = True) -> bool:
        return False

    def get_light_state(self, name: str) -> bool:
        return False


class HeadDisplay:
    def __init__(self) -> None:
        _lacks("head display")

    def display_image(self, *args: Any, **kwargs: Any) -> None:
        pass


class DigitalIO:
    def __init__(self, component_id: str) -> None:
        self.name = component_id
        _lacks(f"digital I/O {component_id!r}")
        self.state_changed = _Signal()

    @property
    def state(self) -> bool:
        return False

    @property
    def is_output(self) -> bool:
        return False

    def set_output(self, value: bool, timeout: float = 2.0) -> None:
        pass


class AnalogIO(DigitalIO):
    pass


class Cameras:
    def __init__(self) -> None:
        _lacks("head or hand camera topics (the robot service streams its scene camera as robot/camera)")

    def list_cameras(self) -> list[str]:
        return []

    def verify_camera_exists(self, camera_name: str) -> bool:
        return False

    def start_streaming(self, *args: Any) -> bool:
        return False

    def stop_streaming(self, *args: Any) -> bool:
        return False

    def set_callback(self, *args: Any, **kwargs: Any) -> None:
        pass


class Gripper:
    """The simulated Sawyer holds a fixed fork, not a gripper: constructing one raises, as the SDK
    does when no gripper is attached (the examples catch it and go on without)."""

    def __init__(self, side: str = "right", calibrate: bool = True) -> None:
        current().note_once("gripper", "the simulated Sawyer has no gripper (a fork is fixed in its hand)")
        raise RuntimeError("the simulated Sawyer has no gripper (a fork is fixed in its hand)")


SimpleClickSmartGripper = Gripper


def get_current_gripper_interface() -> None:
    current().note_once("gripper", "the simulated Sawyer has no gripper (a fork is fixed in its hand)")
    return None


# ---------------------------------------------------------------- the IK / FK services


def solve_ik(req: m.SolvePositionIKRequest) -> m.SolvePositionIKResponse:
    """SolvePositionIK: one solution per pose; result_type > 0 names the seed used, 0 = invalid."""
    resp = m.SolvePositionIKResponse()
    limb = Limb()
    for i, ps in enumerate(req.pose_stamp):
        tip = req.tip_names[i] if i < len(req.tip_names) else "right_hand"
        seed = None
        seed_type = req.SEED_CURRENT
        if req.seed_mode in (req.SEED_USER, req.SEED_AUTO) and i < len(req.seed_angles):
            js = req.seed_angles[i]
            if js.name:
                seed, seed_type = dict(zip(js.name, js.position, strict=True)), req.SEED_USER
        goal = None
        if i < len(req.use_nullspace_goal) and req.use_nullspace_goal[i] and i < len(req.nullspace_goal):
            g = req.nullspace_goal[i]
            goal = dict(zip(g.name, g.position, strict=True))
        gain = req.nullspace_gain[i] if i < len(req.nullspace_gain) else 0.4
        try:
            sol = limb.ik_request(ps, tip, seed, goal, gain, bool(req.allow_collision))
        except RemoteError as exc:
            print(f"[intera-run] IK request refused: {exc}", flush=True)
            sol = False
        js = m.JointState(header=m.Header(stamp=m.Time.now(), frame_id="base"))
        if sol:
            js.name = list(sol)
            js.position = [sol[n] for n in js.name]
            resp.result_type.append(seed_type)
        else:
            resp.result_type.append(resp.RESULT_INVALID)
        resp.joints.append(js)
    return resp


def solve_fk(req: m.SolvePositionFKRequest) -> m.SolvePositionFKResponse:
    resp = m.SolvePositionFKResponse()
    for i, js in enumerate(req.configuration):
        tip = req.tip_names[i] if i < len(req.tip_names) else "right_hand"
        try:
            r = _call("fk_request", joint_angles=dict(zip(js.name, js.position, strict=True)), end_point=tip)
        except (RemoteError, ValueError) as exc:
            print(f"[intera-run] FK request refused: {exc}", flush=True)
            resp.pose_stamp.append(m.PoseStamped())
            resp.isValid.append(False)
            resp.inCollision.append(False)
            continue
        ps = m.PoseStamped(
            m.Header(stamp=m.Time.now(), frame_id="base"), _pose_msg(r["position"], r["orientation"])
        )
        resp.pose_stamp.append(ps)
        resp.isValid.append(True)
        resp.inCollision.append(bool(r["inCollision"]))
    return resp
