"""`Limb` and `JointLimits` of intera_interface, on the simulated Sawyer.

    >>> from services.robot_side.intera import Limb, SawyerSim
    >>> sim = SawyerSim(realtime=False); limb = Limb(sim)
    >>> limb.move_to_joint_positions({"right_j0": 0.3})   # True when reached, False on timeout
    True

Names, units (rad, rad/s, Nm, m) and return shapes follow the SDK. Known SDK quirks are fixed
(each noted where it is): `move_to_joint_positions` returns whether it arrived; integer speed
ratios work; `joint_names()` returns a copy; bad input raises a `CommandRefused` before anything
moves instead of logging and publishing anyway. Blocking calls step the simulation from the
calling thread, or wait on its clock when a service loop drives it; timeouts are sim seconds.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from .. import interp
from ..backend import RobotBackend
from ..kinematics import NEUTRAL, SHIPPING, IKError
from ..sim import FORK_TOOL, SawyerSim
from .errors import (
    CommandRefused,
    JointLimitError,
    PlannedCollisionError,
    UnknownEndpointError,
    UnknownJointError,
    finite_number,
    positive_number,
)
from .msgs import FKResponse, Header, Point, Pose, PoseStamped, Quaternion, pose_arrays

log = logging.getLogger(__name__)

JOINT_ANGLE_TOLERANCE = 0.008726646  # rad (intera_interface settings.py)
ENDPOINTS = {"right_hand": None, "utensil_tip": FORK_TOOL}
NAMED_POSES = {"neutral": NEUTRAL, "shipping": SHIPPING}
API_TAG = "api"  # sim motion tag of motions started through this API
LIMIT_SLACK = 1e-3  # rad a joint target may lie beyond its limit (clipped), as a measured angle can


class JointLimits:
    """The limb's joint limits (intera_interface.JointLimits), read from the URDF."""

    def __init__(self, sim: RobotBackend) -> None:
        self._kin = sim.kin
        self._names = list(sim.joint_names)

    def _dict(self, arr) -> dict[str, float]:
        return {n: float(v) for n, v in zip(self._names, arr, strict=True)}

    def _one(self, arr, joint: str) -> float:
        if joint not in self._names:
            raise UnknownJointError(f"unknown joint {joint!r}; joints are {self._names}")
        return float(arr[self._names.index(joint)])

    def joint_position_lower_limits(self) -> dict[str, float]:
        return self._dict(self._kin.lower)

    def joint_position_upper_limits(self) -> dict[str, float]:
        return self._dict(self._kin.upper)

    def joint_velocity_limits(self) -> dict[str, float]:
        return self._dict(self._kin.velocity)

    def joint_acceleration_limits(self) -> dict[str, float]:
        return self._dict(self._kin.accel)

    def joint_effort_limits(self) -> dict[str, float]:
        return self._dict(self._kin.effort)

    def joint_lower_limit(self, joint: str) -> float:
        return self._one(self._kin.lower, joint)

    def joint_upper_limit(self, joint: str) -> float:
        return self._one(self._kin.upper, joint)

    def joint_velocity_limit(self, joint: str) -> float:
        return self._one(self._kin.velocity, joint)

    def joint_acceleration_limit(self, joint: str) -> float:
        return self._one(self._kin.accel, joint)

    def joint_effort_limit(self, joint: str) -> float:
        return self._one(self._kin.effort, joint)

    def get_joint_lower_limits(self, names) -> list[float]:
        return [self.joint_lower_limit(n) for n in names]

    def get_joint_upper_limits(self, names) -> list[float]:
        return [self.joint_upper_limit(n) for n in names]

    def get_joint_velocity_limits(self, names) -> list[float]:
        return [self.joint_velocity_limit(n) for n in names]

    def get_joint_acceleration_limits(self, names) -> list[float]:
        return [self.joint_acceleration_limit(n) for n in names]

    def get_joint_effort_limits(self, names) -> list[float]:
        return [self.joint_effort_limit(n) for n in names]


class Limb:
    """intera_interface.Limb for the right arm of a `RobotBackend` (the simulated Sawyer).

    `Limb(backend)`; `Limb()` makes its own sim."""

    Point = Point
    Quaternion = Quaternion

    def __init__(
        self, sim: RobotBackend | str | None = None, limb: str = "right", synchronous_pub: bool = False
    ) -> None:
        if isinstance(sim, str):  # Intera spelling: Limb("right")
            sim, limb = None, sim
        if limb != "right":
            raise ValueError(f"the simulated Sawyer has one limb, 'right' (got {limb!r})")
        self.sim = sim if sim is not None else SawyerSim()
        self.name = limb
        self._joint_names = list(self.sim.joint_names)
        self._speed_ratio = 0.3
        self.limits = JointLimits(self.sim)

    # ---------------------------------------------------------------- validation

    def _index(self, joint: str) -> int:
        try:
            return self._joint_names.index(joint)
        except ValueError:
            raise UnknownJointError(f"unknown joint {joint!r}; joints are {self._joint_names}") from None

    def target_vector(self, positions: Mapping[str, float] | Any, base=None) -> np.ndarray:
        """Full 7-vector for a (partial) name -> angle dict or a 7-list; refuses bad input.

        Joints a dict leaves out keep `base` (default: the controller's current setpoint).
        """
        q = np.array(self.sim.setpoint()[0] if base is None else base, dtype=float)
        if isinstance(positions, Mapping):
            unknown = [n for n in positions if n not in self._joint_names]
            if unknown:
                raise UnknownJointError(f"unknown joint names {unknown}; joints are {self._joint_names}")
            items = [(self._joint_names.index(n), n, v) for n, v in positions.items()]
        else:
            values = list(positions)
            if len(values) != len(self._joint_names):
                raise CommandRefused(f"expected {len(self._joint_names)} joint angles, got {len(values)}")
            items = [(i, n, v) for i, (n, v) in enumerate(zip(self._joint_names, values, strict=True))]
        for i, n, v in items:
            q[i] = finite_number(v, f"angle of {n}")
        lo, hi = self.sim.kin.lower, self.sim.kin.upper
        for i, n, _ in items:
            # LIMIT_SLACK: an arm resting on a limit reads a hair beyond it, and the Intera idiom of
            # starting a trajectory at joint_ordered_angles() must still work (then clipped).
            if not lo[i] - LIMIT_SLACK <= q[i] <= hi[i] + LIMIT_SLACK:
                over = q[i] - hi[i] if q[i] > hi[i] else lo[i] - q[i]
                raise JointLimitError(
                    f"{n} = {q[i]:.4f} rad is {over:.4f} rad outside its limits [{lo[i]:.4f}, {hi[i]:.4f}]"
                )
        return np.clip(q, lo, hi)

    # ---------------------------------------------------------------- state

    def joint_names(self) -> list[str]:
        return list(self._joint_names)  # a copy (the SDK hands out its internal list)

    def joint_angle(self, joint: str) -> float:
        return float(self.sim.joint_state().positions[self._index(joint)])

    def joint_angles(self) -> dict[str, float]:
        return dict(zip(self._joint_names, map(float, self.sim.joint_state().positions), strict=True))

    def joint_ordered_angles(self) -> list[float]:
        return [float(v) for v in self.sim.joint_state().positions]

    def joint_velocity(self, joint: str) -> float:
        return float(self.sim.joint_state().velocities[self._index(joint)])

    def joint_velocities(self) -> dict[str, float]:
        return dict(zip(self._joint_names, map(float, self.sim.joint_state().velocities), strict=True))

    def joint_effort(self, joint: str) -> float:
        return float(self.sim.joint_state().efforts[self._index(joint)])

    def joint_efforts(self) -> dict[str, float]:
        return dict(zip(self._joint_names, map(float, self.sim.joint_state().efforts), strict=True))

    def endpoint_pose(self) -> dict[str, Any]:
        """{'position': Point(x, y, z), 'orientation': Quaternion(x, y, z, w)} of right_hand in base."""
        p, q, _, _ = self.sim.hand_pose()
        return {"position": Point(*map(float, p)), "orientation": Quaternion(*map(float, q))}

    def endpoint_velocity(self) -> dict[str, Any]:
        """{'linear': Point (m/s), 'angular': Point (rad/s)} of right_hand in base."""
        _, _, v, w = self.sim.hand_pose()
        return {"linear": Point(*map(float, v)), "angular": Point(*map(float, w))}

    def has_collided(self) -> bool:
        """True while a link of the arm touches something, or the fork the table or the board
        (the fork touching the sponge is its work, not a collision)."""
        return self.sim.arm_in_contact() or self.sim.fork_on_fixed_scene()

    # ---------------------------------------------------------------- commands

    def set_joint_position_speed(self, speed: float = 0.3) -> None:
        """Ratio of each joint's maximum speed for position moves, clipped to [0.01, 1] (ints work)."""
        s = finite_number(speed, "speed ratio")
        self._speed_ratio = min(1.0, max(0.01, s))

    @property
    def speed_ratio(self) -> float:
        return self._speed_ratio

    def set_joint_positions(self, positions: Mapping[str, float]) -> None:
        """Move towards `positions` (name -> rad) at the current speed ratio; returns at once."""
        target = self.target_vector(positions)
        self.execute_path([target], [self._speed_ratio], tag=(API_TAG, "set_joint_positions"))

    def execute_path(
        self,
        waypoints: list[np.ndarray],
        speed_ratios: list[float],
        accel: list[np.ndarray] | None = None,
        labels: list[str] | None = None,
        blend: list[bool] | None = None,
        on_done: Callable[[], None] | None = None,
        tag: object = (API_TAG, "path"),
        min_durations: list[float] | None = None,
        tight_blends: bool = False,
        prebuilt: Callable[[np.ndarray, np.ndarray], interp.JointTrajectory | None] | None = None,
    ):
        """Plan from the current setpoint through `waypoints` and hand it to the controller
        (`tight_blends`: see interp.plan). `prebuilt(q0, v0)`, if given, may return the
        trajectory itself for that setpoint (a timed Cartesian line); None plans as without it."""
        kin = self.sim.kin
        with self.sim.lock:
            q0, v0 = self.sim.setpoint()
            traj = prebuilt(q0, v0) if prebuilt is not None else None
            if traj is None:
                traj = interp.plan(
                    q0,
                    waypoints,
                    [kin.velocity * r for r in speed_ratios],
                    accel if accel is not None else kin.accel,
                    v_start=v0,
                    labels=labels,
                    blend=blend,
                    lower=kin.lower,
                    upper=kin.upper,
                    min_durations=min_durations,
                    tight_blends=tight_blends,
                )
            # Refused before anything moves if the path dips into the table or the board (or,
            # from a start already that low, any lower than it starts).
            collision = self.sim.path_collision(traj, q0)
            if collision is not None:
                raise PlannedCollisionError(collision)
            return self.sim.execute(traj, on_done=on_done, tag=tag)

    def stop(self, tag: object = (API_TAG, "stop")):
        """Decelerate smoothly within the acceleration limits and hold."""
        kin = self.sim.kin
        with self.sim.lock:
            q0, v0 = self.sim.setpoint()
            return self.sim.execute(interp.plan_stop(q0, v0, kin.accel, kin.lower, kin.upper), tag=tag)

    def move_to_joint_positions(
        self,
        positions: Mapping[str, float],
        timeout: float = 15.0,
        threshold: float = JOINT_ANGLE_TOLERANCE,
        test: Callable[[], bool] | None = None,
    ) -> bool:
        """Move and block until every commanded joint is within `threshold` rad of its target.

        Returns True when it arrived and False on timeout (sim seconds), collision, `test()`
        returning True, or its motion being stopped or replaced — the SDK returns None in every case.
        A timeout or threshold that is not a finite number > 0 is refused before anything moves.
        """
        timeout, threshold = self._wait_limits(timeout, threshold)
        target = self.target_vector(positions)
        names = list(positions) if isinstance(positions, Mapping) else self._joint_names
        idx = [self._index(n) for n in names]
        fork_resting = self.sim.fork_on_fixed_scene()  # a fork already on the board is no new collision
        motion = self.execute_path([target], [self._speed_ratio], tag=(API_TAG, "move_to_joint_positions"))
        outcome = {"why": "timeout"}

        def finished() -> bool:
            q = self.sim.joint_state().positions  # under the sim lock (wait_until holds it)
            if np.all(np.abs(q[idx] - target[idx]) < threshold):
                outcome["why"] = "arrived"
                return True
            if motion.interrupted or self.sim.motion is not motion:
                # stopped or replaced: it will not arrive, so don't wait out the timeout
                outcome["why"] = motion.interrupted or "preempted"
                return True
            if test is not None and test():
                outcome["why"] = "test"
                return True
            if self.sim.arm_in_contact() or (not fork_resting and self.sim.fork_on_fixed_scene()):
                outcome["why"] = "collision"
                return True
            return False

        self.sim.wait_until(finished, timeout)
        if outcome["why"] != "arrived":
            log.warning("move_to_joint_positions ended without arriving: %s", outcome["why"])
        return outcome["why"] == "arrived"

    @staticmethod
    def _wait_limits(timeout: Any, threshold: Any) -> tuple[float, float]:
        """move_to_joint_positions' timeout and threshold, both finite and > 0, or a refusal.

        A threshold <= 0 can never be met (the call waited out its whole timeout and said False)
        and a timeout <= 0 returned False at once while the arm moved on. The SDK reads a
        negative or infinite timeout as "no limit"; here it is refused, as a wait that may never
        end (an unreachable threshold) would hold the caller for good: give a long timeout.
        """
        return positive_number(timeout, "timeout"), positive_number(threshold, "threshold")

    def move_to_neutral(self, timeout: float = 15.0, speed: float = 0.3) -> bool:
        # every argument checked first: a refused call set the (persistent) speed ratio anyway
        finite_number(speed, "speed ratio")
        self._wait_limits(timeout, JOINT_ANGLE_TOLERANCE)
        self.set_joint_position_speed(speed)
        return self.move_to_joint_positions(dict(zip(self._joint_names, NEUTRAL, strict=True)), timeout)

    # ---------------------------------------------------------------- kinematics

    def _tool(self, end_point: str):
        if end_point not in ENDPOINTS:
            raise UnknownEndpointError(f"unknown end point {end_point!r}; known: {list(ENDPOINTS)}")
        return ENDPOINTS[end_point]

    def ik_request(
        self,
        pose,
        end_point: str = "right_hand",
        joint_seed: Mapping[str, float] | None = None,
        nullspace_goal: Mapping[str, float] | list[float] | None = None,
        nullspace_gain: float = 0.4,
        allow_collision: bool = False,
    ) -> dict[str, float] | bool:
        """Joint angles (name -> rad) putting `end_point` at `pose` (base frame), or False.

        `pose`: a Pose / PoseStamped, a dict like endpoint_pose() returns, or (position,
        quaternion). The nullspace goal biases the redundant DOF (by name or as a 7-list).
        """
        try:
            p, q = pose_arrays(pose)
            tool = self._tool(end_point)
        except (TypeError, ValueError, CommandRefused) as exc:
            log.error("ik_request: %s", exc)
            return False
        seed = None
        if joint_seed:
            seed = self.target_vector(joint_seed, base=self.sim.joint_state().positions)
        rest, mask = NEUTRAL, None
        if nullspace_goal is not None:
            rest = self.target_vector(nullspace_goal, base=NEUTRAL)
            if isinstance(nullspace_goal, Mapping):  # bias only the joints named (as Intera does)
                mask = np.array([1.0 if n in nullspace_goal else 0.0 for n in self._joint_names])
        try:
            sol = self.sim.kin.ik(
                p,
                q,
                seed=seed if seed is not None else self.sim.joint_state().positions,
                rest=rest,
                tool=tool,
                nullspace_gain=min(1.0, max(0.0, float(nullspace_gain))) * 0.5,
                rest_mask=mask,
            )
        except IKError as exc:
            log.info("ik_request: INVALID POSE (%s)", exc)
            return False
        if not allow_collision and self.sim.clearance(sol) < 0:
            log.info("ik_request: IK_IN_COLLISION (the solution puts the arm into the table or board)")
            return False
        return dict(zip(self._joint_names, map(float, sol), strict=True))

    def forward_kinematics(
        self, joint_angles: Mapping[str, float] | list[float], end_point: str = "right_hand"
    ) -> tuple[Pose, bool]:
        """(pose of `end_point`, in collision) for one configuration; raises CommandRefused naming
        what was wrong (fk_request, like the SDK, only says False)."""
        q = self.target_vector(joint_angles, base=self.sim.joint_state().positions)
        r = self.sim.kin.fk(q, self._tool(end_point))
        return Pose.from_arrays(r.position, r.orientation), self.sim.clearance(q) < 0

    def fk_request(
        self, joint_angles: Mapping[str, float] | list[float], end_point: str = "right_hand"
    ) -> FKResponse | bool:
        """SolvePositionFK-style response for one configuration (False on bad input)."""
        try:
            pose, collision = self.forward_kinematics(joint_angles, end_point)
        except CommandRefused as exc:
            log.error("fk_request: %s", exc)
            return False
        return FKResponse([PoseStamped(Header("base", self.sim.sim_time), pose)], [True], [collision])

    def joint_angles_to_cartesian_pose(self, joint_angles, end_point: str = "right_hand") -> Pose | None:
        resp = self.fk_request(joint_angles, end_point)
        return resp.pose_stamp[0].pose if resp and resp.isValid[0] else None

    def __repr__(self) -> str:
        return f"Limb({self.sim!r}, speed_ratio={self._speed_ratio})"
