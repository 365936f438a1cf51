"""Script the remote (simulated) Sawyer from another process over Zenoh request/reply.

    >>> from services.robot_side.client import RobotClient
    >>> with RobotClient(session_id="default") as robot:       # connects to tcp/127.0.0.1:7447
    ...     robot.joint_angles()["right_j1"]
    ...     robot.move_to_joint_positions({"right_j0": 0.3})    # True when it arrived
    ...     robot.send_trajectory([{"joint_angles": [0, -0.9, 0, 1.8, 0, -0.9, 0]}], speed_ratio=0.5)

Method names, arguments and return shapes follow `intera.Limb` / `MotionTrajectory` (poses come
back as {'position': Point, 'orientation': Quaternion}); a refusal on the robot raises
`RemoteError` with the robot's message. Synchronous on purpose, for a Python prompt.
"""

from __future__ import annotations

import json
import time
from typing import Any

import zenoh

from shared import keys
from shared.codec import decode, encode
from shared.schemas import Reply, Request
from shared.settings import DEFAULT_ROUTER_ENDPOINT, NetworkSettings
from shared.transport import MSGPACK, secure_block, zenoh_config

from .intera.msgs import MotionCommandResult, Point, Quaternion


class RemoteError(RuntimeError):
    """The robot answered with an error (a refusal, a busy robot, a bad argument)."""


class RobotLostError(RuntimeError):
    """The robot went away while it held a motion request: it may have moved; not re-sent."""


#: Requests that move the arm: sent once. A getter is asked again when no robot answered (a new
#: session may not have learned the robot's queryable yet); a motion re-sent that way ran again on
#: a robot restarted meanwhile and reported that robot's result as the original call's.
ONE_SHOT = frozenset(
    ("set_joint_positions", "move_to_joint_positions", "move_to_neutral", "send_trajectory", "reset_sponge")
)


class RobotClient:
    """A blocking client of the robot's `robot/api` queryable."""

    def __init__(
        self,
        session_id: str = "default",
        connect: list[str] | str = DEFAULT_ROUTER_ENDPOINT,
        mode: str = "client",
        timeout_s: float = 10.0,
        settings: NetworkSettings | None = None,
    ) -> None:
        if settings is not None:
            session_id, connect, mode = settings.session_id, settings.connect, settings.mode
        self.session_id = keys.check_session(session_id)
        endpoints = [connect] if isinstance(connect, str) else list(connect)
        # secure mode (settings.tls_dir): the `client` certificate, which the router's ACL lets query robot/api
        tls = secure_block(settings, "client") if settings is not None else None
        cfg = zenoh_config(mode, connect=endpoints, tls=tls)
        if mode == "client":
            cfg.insert_json5("connect/timeout_ms", json.dumps(int(timeout_s * 1000)))
        self._session = zenoh.open(cfg)
        self.timeout_s = timeout_s
        self.key = keys.key(self.session_id, keys.ROBOT_API)

    # ---------------------------------------------------------------- plumbing

    def call(self, method: str, wait_s: float | None = None, **args: Any) -> Any:
        """One request (waiting up to `wait_s`); returns the result or raises RemoteError / TimeoutError."""
        req = Request(session=self.session_id, method=method, args=args)
        wait = self.timeout_s if wait_s is None else wait_s
        deadline = time.monotonic() + wait
        if method in ONE_SHOT:
            self._wait_for_robot(deadline)
            left = max(0.05, deadline - time.monotonic())
            replies = list(self._session.get(self.key, payload=encode(req), encoding=MSGPACK, timeout=left))
            if not replies:
                raise RobotLostError(
                    f"{method}: the robot went away during the call (it may have moved); not re-sent"
                )
            return self._result(method, replies[0])
        while True:
            # An empty answer means no queryable matched (yet): a freshly opened session may not
            # have learned the robot's declaration from the router. Ask again until the deadline.
            left = max(0.05, deadline - time.monotonic())
            replies = list(self._session.get(self.key, payload=encode(req), encoding=MSGPACK, timeout=left))
            if replies or time.monotonic() >= deadline:
                break
            time.sleep(0.05)
        if not replies:
            raise TimeoutError(f"no robot answers on {self.key}")
        return self._result(method, replies[0])

    def _wait_for_robot(self, deadline: float) -> None:
        """Until the robot's liveliness token is seen (TimeoutError at the deadline)."""
        token = keys.alive_key(self.session_id, "robot")
        while True:
            left = max(0.05, min(1.0, deadline - time.monotonic()))
            if list(self._session.liveliness().get(token, timeout=left)):
                return
            if time.monotonic() >= deadline:
                raise TimeoutError(f"no robot is alive on {token}")
            time.sleep(0.05)

    def _result(self, method: str, r: Any) -> Any:
        if r.ok is None:
            raise TimeoutError(
                f"{method}: {r.err.payload.to_bytes().decode(errors='replace') if r.err else 'no reply'}"
            )
        reply = decode(r.ok.payload.to_bytes(), Reply)
        if not reply.ok:
            raise RemoteError(f"{method}: {reply.error}")
        return reply.result

    def close(self) -> None:
        self._session.close()

    def __enter__(self) -> RobotClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- Limb-style calls

    def joint_names(self) -> list[str]:
        return self.call("joint_names")

    def joint_angles(self) -> dict[str, float]:
        return self.call("joint_angles")

    def joint_angle(self, joint: str) -> float:
        angles = self.joint_angles()
        if joint not in angles:
            raise KeyError(joint)
        return angles[joint]

    def joint_velocities(self) -> dict[str, float]:
        return self.call("joint_velocities")

    def joint_efforts(self) -> dict[str, float]:
        return self.call("joint_efforts")

    def endpoint_pose(self) -> dict[str, Any]:
        p = self.call("endpoint_pose")
        return {"position": Point(*p["position"]), "orientation": Quaternion(*p["orientation"])}

    def endpoint_velocity(self) -> dict[str, Any]:
        v = self.call("endpoint_velocity")
        return {"linear": Point(*v["linear"]), "angular": Point(*v["angular"])}

    def state(self) -> dict[str, Any] | None:
        return self.call("state")

    def set_joint_position_speed(self, speed: float = 0.3) -> float:
        return self.call("set_joint_position_speed", speed=speed)

    def set_joint_positions(self, positions: dict[str, float]) -> bool:
        return self.call("set_joint_positions", positions=positions)

    def move_to_joint_positions(
        self, positions: dict[str, float], timeout: float = 15.0, threshold: float = 0.008726646
    ) -> bool:
        return self.call(
            "move_to_joint_positions",
            wait_s=timeout + 5.0,
            positions=positions,
            timeout=timeout,
            threshold=threshold,
        )

    def move_to_neutral(self, timeout: float = 15.0, speed: float = 0.3) -> bool:
        return self.call("move_to_neutral", wait_s=timeout + 5.0, timeout=timeout, speed=speed)

    def ik_request(
        self,
        pose: Any,
        end_point: str = "right_hand",
        joint_seed: dict[str, float] | None = None,
        allow_collision: bool = False,
    ) -> dict[str, float] | bool:
        return self.call(
            "ik_request",
            pose=_pose_arg(pose),
            end_point=end_point,
            joint_seed=joint_seed,
            allow_collision=allow_collision,
        )

    def fk_request(
        self, joint_angles: dict[str, float] | list[float], end_point: str = "right_hand"
    ) -> dict[str, Any]:
        """{'position', 'orientation', 'inCollision'} of `end_point` for these angles."""
        p = self.call("fk_request", joint_angles=joint_angles, end_point=end_point)
        return {
            "position": Point(*p["position"]),
            "orientation": Quaternion(*p["orientation"]),
            "inCollision": bool(p.get("inCollision", False)),
        }

    def send_trajectory(
        self,
        waypoints: list[dict[str, Any]] | dict[str, Any],
        speed_ratio: float = 0.7,
        accel: float | str = "fast",
        interpolation: str = "JOINT",
        wait_for_result: bool = True,
        timeout: float | None = None,
        label: str = "client",
    ) -> MotionCommandResult:
        """Waypoints as dicts: {"joint_angles": [7] or {name: rad}} or {"pose": {"position", "orientation"}},
        optionally "options" (MotionWaypointOptions fields) and "active_endpoint"; or a whole
        MotionTrajectory.to_dict()."""
        if isinstance(waypoints, dict):
            traj = waypoints
        else:
            wps = []
            for w in waypoints:
                wd = dict(w)
                if "pose" in wd:
                    wd["pose"] = _pose_arg(wd["pose"])
                # the call's speed and accel unless the waypoint sets them itself: a waypoint with
                # other options only (corner_distance) used to drop them, moving at the defaults
                wd["options"] = {
                    "max_joint_speed_ratio": speed_ratio,
                    "max_joint_accel": accel,
                    "label": label,
                    **dict(wd.get("options") or {}),
                }
                wps.append(wd)
            traj = {
                "label": label,
                "trajectory_options": {"interpolation_type": interpolation},
                "waypoints": wps,
            }
        wait = (timeout if timeout is not None else 120.0) + 5.0
        r = self.call(
            "send_trajectory", wait_s=wait, trajectory=traj, wait_for_result=wait_for_result, timeout=timeout
        )
        return _result(r)

    def stop_trajectory(self) -> MotionCommandResult:
        return _result(self.call("stop_trajectory"))

    def reset_sponge(self, position: list[float] | None = None) -> bool:
        return self.call("reset_sponge", position=position)


def _result(r: dict[str, Any]) -> MotionCommandResult:
    return MotionCommandResult(
        **{
            k: r[k]
            for k in ("result", "errorId", "last_successful_waypoint", "message", "trajectory_duration")
            if k in r
        }
    )


def _pose_arg(pose: Any) -> dict[str, Any]:
    from .intera.msgs import pose_arrays

    p, q = pose_arrays(pose)
    return {"position": [float(v) for v in p], "orientation": None if q is None else [float(v) for v in q]}
