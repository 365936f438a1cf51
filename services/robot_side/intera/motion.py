"""The motion interface of intera_motion_interface: MotionTrajectory, MotionWaypoint, MotionWaypointOptions.

    >>> from services.robot_side.intera import Limb, MotionTrajectory, MotionWaypoint, MotionWaypointOptions, SawyerSim
    >>> sim = SawyerSim(realtime=False); limb = Limb(sim)
    >>> traj = MotionTrajectory(limb=limb)
    >>> opts = MotionWaypointOptions(max_joint_speed_ratio=0.5, max_joint_accel=0.5)
    >>> traj.append_waypoint(MotionWaypoint(joint_angles=[0, -0.9, 0, 1.8, 0, -0.9, 0], options=opts, limb=limb))
    True
    >>> result = traj.send_trajectory(timeout=20)
    >>> bool(result), result.errorId
    (True, '')

Each waypoint's options govern the segment that ends at it (as in Intera). Segments are quintic
(minimum-jerk) profiles timed so no joint exceeds max_joint_speed_ratio x its velocity limit or its
acceleration limit; the arm stops at each waypoint unless its corner_distance is > 0, in which
case it passes through. With interpolation_type 'CARTESIAN' the tip follows straight lines,
sampled, solved by IK and timed within the Cartesian and the joint limits together
(intera/cartesian.py); a line starts and ends at rest. Quirks of the SDK fixed here: integer speed
ratios and per-joint tolerance lists work, an acceleration ratio scales all seven joints, and
`send_trajectory` returns a result that is truthy on success (never None); refusals (unknown
joints, NaN, targets beyond limits, unreachable poses) come back as a failed result with an
errorId and a message before anything moves.
"""

from __future__ import annotations

import copy
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .. import interp
from ..kinematics import MOTION_DEFAULT, NEUTRAL, IKError
from .cartesian import LinePiece, line_geometry, line_path, time_line
from .errors import (
    CommandRefused,
    InvalidValueError,
    UnknownEndpointError,
    UnreachablePoseError,
    finite_number,
    wait_timeout,
)
from .limb import API_TAG, Limb
from .msgs import (
    FINAL_POSE_NOT_WITHIN_TOLERANCE,
    INVALID_TRAJECTORY_MESSAGE,
    PREEMPTED,
    STOPPED,
    TIMEOUT,
    MotionCommandResult,
    pose_arrays,
)

log = logging.getLogger(__name__)

ACCEL_PRESETS: dict[str, tuple[float, ...]] = {
    "slow": (1.5, 1.5, 3, 3, 3, 3, 3),
    "medium": (3.5, 2.5, 5, 5, 5, 5, 5),
    "fast": (7, 5, 8, 8, 8, 8, 8),
    "express": (10, 8, 10, 10, 12, 12, 12),
}
SPEED_PRESETS = {"slow": 0.25, "medium": 0.6, "fast": 0.9, "express": 1.0}
N_JOINTS = 7
SAMPLE_LABEL = "(line sample)"  # label object of the IK samples between two Cartesian waypoints
SETTLE_S = 1.0  # how long the goal check waits for the arm to settle within its tolerances


def get_speed_ratio_preset(name: str) -> float:
    return SPEED_PRESETS[name]


def _angles(joint_angles) -> list[float] | dict[str, float]:
    """Joint angles as given: a {name: rad} mapping stays one (list() made it its names), any
    other sequence (list, tuple, numpy array) becomes a list; None is none. A bool is left as it
    is (float() made True 1.0 rad) for the limb to refuse."""
    if joint_angles is None:
        return []
    if isinstance(joint_angles, Mapping):
        return dict(joint_angles)
    return [
        float(a) if isinstance(a, int | float | np.number) and not isinstance(a, bool) else a
        for a in joint_angles
    ]


class MotionWaypointOptions:
    """Limits for the segment that ends at a waypoint."""

    def __init__(
        self,
        n_dim: int = 0,
        label: str = "default",
        max_joint_speed_ratio: float | None = None,
        joint_tolerances: float | list[float] | None = None,
        max_joint_accel: str | float | list[float] | None = None,
        max_linear_speed: float | None = None,
        max_linear_accel: float | None = None,
        max_rotational_speed: float | None = None,
        max_rotational_accel: float | None = None,
        corner_distance: float | None = None,
    ) -> None:
        self.n_dim = int(n_dim)
        self.set_label(label)
        self.set_max_joint_speed_ratio(0.7 if max_joint_speed_ratio is None else max_joint_speed_ratio)
        self.set_joint_tolerances(0.05 if joint_tolerances is None else joint_tolerances)
        self.set_max_joint_accel("fast" if max_joint_accel is None else max_joint_accel)
        self.max_linear_speed = max(
            0.001, finite_number(0.6 if max_linear_speed is None else max_linear_speed, "max_linear_speed")
        )
        self.max_linear_accel = max(
            0.001, finite_number(0.6 if max_linear_accel is None else max_linear_accel, "max_linear_accel")
        )
        self.max_rotational_speed = max(
            0.001,
            finite_number(
                1.57 if max_rotational_speed is None else max_rotational_speed, "max_rotational_speed"
            ),
        )
        self.max_rotational_accel = max(
            0.001,
            finite_number(
                1.57 if max_rotational_accel is None else max_rotational_accel, "max_rotational_accel"
            ),
        )
        self.set_corner_distance(0.0 if corner_distance is None else corner_distance)

    def set_label(self, label: str) -> None:
        if not isinstance(label, str):
            raise CommandRefused(f"label must be a str, got {label!r}")
        self.label = label

    def set_max_joint_speed_ratio(self, ratio: float) -> None:
        self.max_joint_speed_ratio = min(
            1.0, max(0.05, finite_number(ratio, "max_joint_speed_ratio"))
        )  # ints welcome

    def set_joint_tolerances(self, tol: float | list[float]) -> None:
        if isinstance(tol, list | tuple | np.ndarray):
            vals = [finite_number(t, "joint tolerance") for t in tol]
            if len(vals) != N_JOINTS:
                raise CommandRefused(f"joint_tolerances needs {N_JOINTS} values, got {len(vals)}")
        else:
            vals = [finite_number(tol, "joint tolerance")] * N_JOINTS
        if any(v <= 0 for v in vals):
            raise CommandRefused("joint tolerances must be > 0")
        self.joint_tolerances = vals

    def set_max_joint_accel(self, accel: str | float | list[float]) -> None:
        if isinstance(accel, str):
            if accel not in ACCEL_PRESETS:
                raise CommandRefused(f"unknown accel preset {accel!r}; presets: {list(ACCEL_PRESETS)}")
            vals = list(ACCEL_PRESETS[accel])
        elif isinstance(accel, list | tuple | np.ndarray):
            vals = [finite_number(a, "max_joint_accel") for a in accel]
            if len(vals) != N_JOINTS:
                raise CommandRefused(f"max_joint_accel needs {N_JOINTS} values, got {len(vals)}")
        else:
            ratio = min(1.0, max(0.001, finite_number(accel, "max_joint_accel ratio")))
            vals = [ratio * a for a in ACCEL_PRESETS["express"]]  # all seven scaled
        express = ACCEL_PRESETS["express"]
        self.max_joint_accel = [min(max(v, 1e-3), e) for v, e in zip(vals, express, strict=True)]

    def set_corner_distance(self, d: float) -> None:
        self.corner_distance = min(0.5, max(0.0, finite_number(d, "corner_distance")))

    def to_dict(self) -> dict[str, Any]:
        return {
            "label": self.label,
            "max_joint_speed_ratio": self.max_joint_speed_ratio,
            "joint_tolerances": list(self.joint_tolerances),
            "max_joint_accel": list(self.max_joint_accel),
            "max_linear_speed": self.max_linear_speed,
            "max_linear_accel": self.max_linear_accel,
            "max_rotational_speed": self.max_rotational_speed,
            "max_rotational_accel": self.max_rotational_accel,
            "corner_distance": self.corner_distance,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> MotionWaypointOptions:
        """From `to_dict`'s keys (and n_dim), checked by the strict `api_models.OptionsModel`: an
        unknown key is refused (a misspelt max_joint_speed for max_joint_speed_ratio was dropped
        and the segment ran at the default), and so is a str or a bool for a number."""
        from ..api_models import OptionsModel, validate

        return cls(**validate(OptionsModel, d).model_dump(exclude_unset=True))


class MotionWaypoint:
    """A joint-space or Cartesian target; Cartesian ones are solved by IK when the trajectory is sent."""

    def __init__(
        self,
        joint_angles: list[float] | Mapping[str, float] | None = None,
        active_endpoint: str | None = None,
        options: MotionWaypointOptions | None = None,
        limb: Limb | None = None,
    ) -> None:
        self.limb = limb
        self.active_endpoint = active_endpoint or self.get_default_active_endpoint()
        self.joint_angles: list[float] | Mapping[str, float] = _angles(joint_angles)
        self.pose: tuple[np.ndarray, np.ndarray | None] | None = None
        self.options = options if options is not None else MotionWaypointOptions(n_dim=N_JOINTS)

    @staticmethod
    def get_default_joint_angles() -> list[float]:
        return list(MOTION_DEFAULT)

    @staticmethod
    def get_default_active_endpoint() -> str:
        return "right_hand"

    def set_joint_angles(
        self, joint_angles=None, active_endpoint: str | None = None, perform_fk: bool = False
    ) -> None:
        self.joint_angles = (
            self.get_default_joint_angles()
            if joint_angles is None
            else (dict(joint_angles) if isinstance(joint_angles, Mapping) else list(joint_angles))
        )
        if active_endpoint:
            self.active_endpoint = active_endpoint
        self.pose = None
        if perform_fk and self.limb is not None:
            p = self.limb.joint_angles_to_cartesian_pose(self.joint_angles, self.active_endpoint)
            if p is not None:
                self.pose = (np.array(p.position), np.array(p.orientation))

    def set_cartesian_pose(self, pose=None, active_endpoint: str | None = None, joint_angles=None) -> None:
        """Target `pose` (base frame; Pose, PoseStamped, dict or (position, quaternion)).

        `joint_angles` bias the redundant joint (the IK's null-space goal), as in Intera.
        """
        if pose is None:
            raise CommandRefused("set_cartesian_pose needs a pose")
        self.pose = pose_arrays(pose)
        if active_endpoint:
            self.active_endpoint = active_endpoint
        self.joint_angles = _angles(joint_angles)  # a {name: rad} bias stays a mapping

    def set_waypoint_options(self, options: MotionWaypointOptions) -> None:
        self.options = options

    def get_joint_angles(self) -> list[float]:
        return (
            list(self.joint_angles.values())
            if isinstance(self.joint_angles, Mapping)
            else list(self.joint_angles)
        )

    def is_cartesian(self) -> bool:
        return self.pose is not None

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"active_endpoint": self.active_endpoint, "options": self.options.to_dict()}
        if isinstance(self.joint_angles, Mapping):
            d["joint_angles"] = {k: float(v) for k, v in self.joint_angles.items()}
        else:
            d["joint_angles"] = [float(v) for v in self.joint_angles]
        if self.pose is not None:
            p, q = self.pose
            d["pose"] = {
                "position": [float(v) for v in p],
                "orientation": None if q is None else [float(v) for v in q],
            }
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], limb: Limb | None = None) -> MotionWaypoint:
        """From the dict `to_dict` makes, checked by the strict `api_models.WaypointModel` (an
        unknown key, a misspelt "option", is refused)."""
        from ..api_models import WaypointModel, validate

        return cls._from_model(validate(WaypointModel, d), limb)

    @classmethod
    def _from_model(cls, m: Any, limb: Limb | None) -> MotionWaypoint:
        options = m.options.model_dump(exclude_unset=True) if m.options is not None else {}
        wp = cls(
            joint_angles=m.joint_angles or [],
            active_endpoint=m.active_endpoint,
            options=MotionWaypointOptions(**options),
            limb=limb,
        )
        if m.pose is not None:
            wp.set_cartesian_pose(m.pose.model_dump(), m.active_endpoint, m.joint_angles or None)
        return wp


@dataclass
class TrajectoryOptions:
    interpolation_type: str = "JOINT"  # or "CARTESIAN"
    end_time: float = 0.0
    goal_joint_tolerance: list[float] = field(default_factory=list)


class MotionTrajectory:
    """An ordered list of waypoints sent to the (simulated) motion controller as one motion."""

    def __init__(
        self,
        label: str | None = None,
        joint_names: list[str] | None = None,
        trajectory_options=None,
        limb: Limb | None = None,
    ) -> None:
        if limb is None:
            raise CommandRefused("MotionTrajectory needs limb=Limb(sim): there is no ROS master to find one")
        self.limb = limb
        self.label = label or "default"
        self.joint_names = list(joint_names) if joint_names else limb.joint_names()
        self.trajectory_options = trajectory_options or TrajectoryOptions()
        self.waypoints: list[MotionWaypoint] = []
        self._motion = None
        self._final: np.ndarray | None = None
        self._tolerances: np.ndarray | None = None
        self._result: MotionCommandResult | None = None

    # ---------------------------------------------------------------- building

    def append_waypoint(self, waypoint: MotionWaypoint) -> bool:
        if not isinstance(waypoint, MotionWaypoint):
            log.error("append_waypoint: expected a MotionWaypoint, got %r", type(waypoint).__name__)
            return False
        wp = copy.copy(waypoint)  # copied at call time, as in the SDK
        wp.options = copy.deepcopy(waypoint.options)
        wp.joint_angles = copy.deepcopy(waypoint.joint_angles)
        self.waypoints.append(wp)
        return True

    def clear_waypoints(self) -> None:
        self.waypoints = []

    def set_label(self, label: str) -> None:
        self.label = label

    def get_label(self) -> str:
        return self.label

    def set_joint_names(self, joint_names: list[str]) -> None:
        self.joint_names = list(joint_names)

    def set_trajectory_options(self, options: TrajectoryOptions) -> None:
        self.trajectory_options = options

    def get_waypoint_joint_angles_as_list(self) -> list[list[Any]]:
        return [list(self.joint_names)] + [w.get_joint_angles() for w in self.waypoints]

    def to_dict(self) -> dict[str, Any]:
        return {
            "label": self.label,
            "joint_names": list(self.joint_names),
            "trajectory_options": {"interpolation_type": self.trajectory_options.interpolation_type},
            "waypoints": [w.to_dict() for w in self.waypoints],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], limb: Limb) -> MotionTrajectory:
        """From the dict `to_dict` makes (what crosses the request/reply API), checked by the
        strict `api_models.TrajectoryModel`: a wrong shape or an unknown key is refused naming
        the field, before anything moves."""
        from ..api_models import TrajectoryModel, validate

        m = validate(TrajectoryModel, d)
        topts = m.trajectory_options.model_dump(exclude_unset=True) if m.trajectory_options else {}
        t = cls(
            label=m.label,
            joint_names=m.joint_names,
            limb=limb,
            trajectory_options=TrajectoryOptions(**topts),
        )
        for i, w in enumerate(m.waypoints):
            try:
                wp = MotionWaypoint._from_model(w, limb)
            except CommandRefused as exc:
                raise type(exc)(f"waypoints[{i}]: {exc}") from None
            t.append_waypoint(wp)
        return t

    # ---------------------------------------------------------------- solving

    def _joint_target(self, wp: MotionWaypoint, base: np.ndarray) -> np.ndarray:
        angles = wp.joint_angles
        if not isinstance(angles, Mapping):
            angles = list(angles)
            if len(angles) != len(self.joint_names):
                raise CommandRefused(
                    f"waypoint has {len(angles)} angles for {len(self.joint_names)} joint names"
                )
            angles = dict(zip(self.joint_names, angles, strict=True))
        return self.limb.target_vector(angles, base=base)

    def _ik(self, p, q, endpoint: str, seed: np.ndarray, rest, tight: bool = False) -> np.ndarray:
        tool = self.limb._tool(endpoint)
        # line samples a fraction of a mm apart (where the profile speeds up) need a solution much
        # closer than that: within 0.1 mm the solver returned its seed, and the noisy joint steps
        # made the planner stop and stretch at every sample (0.08 m/s of the 0.33 allowed)
        tol = {"pos_tol": 1e-6, "rot_tol": 1e-5} if tight else {}
        try:
            return self.limb.sim.kin.ik(p, q, seed=seed, rest=rest, tool=tool, **tol)
        except IKError as exc:
            raise UnreachablePoseError(
                f"pose {np.round(p, 4).tolist()} for {endpoint} is unreachable: {exc}"
            ) from None

    def _line(self, wp: MotionWaypoint, q_start: np.ndarray, rest, tool) -> LinePiece | None:
        """The straight line from q_start's pose to the waypoint's, sampled and timed; None for a
        line of no length and no turn (solved as one IK target)."""
        kin = self.limb.sim.kin
        p, q = wp.pose
        *_, dist, angle = line_geometry(kin, q_start, p, q, tool)
        if dist < 1e-6 and angle < 1e-6:
            return None

        def solve(p_, q_, seed):
            return self._ik(p_, q_, wp.active_endpoint, seed, rest, tight=True)

        # a waypoint given as joint angles (their pose as its pose) ends on them
        goal = rest if wp.get_joint_angles() else None
        path, dist, angle = line_path(kin, q_start, p, q, tool, rest, solve, goal)
        o = wp.options
        return time_line(
            path,
            dist,
            angle,
            o,
            kin.velocity * o.max_joint_speed_ratio,
            np.minimum(np.array(o.max_joint_accel), kin.accel),
        )

    def _compose(self, q0, v0, targets, opts, blend, labels, mins) -> interp.JointTrajectory | None:
        """The whole motion with each straight line as its own timed piece and the joint-space
        waypoints between them planned by interp.plan (from rest: a line starts and ends at rest),
        for a start at rest where resolve() started; None otherwise (interp.plan does it all)."""
        if not self._pieces or np.any(np.abs(v0) > 1e-9) or np.any(np.abs(q0 - self._start) > 1e-9):
            return None
        kin = self.limb.sim.kin
        segments: list[interp.Segment] = []
        t, i, n, q = 0.0, 0, len(targets), np.asarray(q0, dtype=float)
        while i < n:
            piece = self._pieces.get(i)
            if piece is not None:
                m = len(piece.q) - 1
                segments += piece.segments(t, labels[i : i + m])
                t += float(piece.times[-1])
            else:
                m = 1
                while i + m < n and (i + m) not in self._pieces:
                    m += 1
                part = interp.plan(
                    q,
                    targets[i : i + m],
                    [kin.velocity * o.max_joint_speed_ratio for o in opts[i : i + m]],
                    [np.minimum(np.array(o.max_joint_accel), kin.accel) for o in opts[i : i + m]],
                    labels=labels[i : i + m],
                    blend=blend[i : i + m],
                    lower=kin.lower,
                    upper=kin.upper,
                    min_durations=mins[i : i + m],
                )
                segments += [interp.Segment(g.coeffs, g.t0 + t, g.duration, g.label) for g in part.segments]
                t += part.duration
            i += m
            q = np.asarray(targets[i - 1], dtype=float)
        return interp.JointTrajectory(segments, q.copy(), list(labels))

    def resolve(
        self,
    ) -> tuple[list[np.ndarray], list[MotionWaypointOptions], list[bool], list[str], list[float]]:
        """Joint targets for every waypoint (and the straight-line samples), their options, blend
        flags, labels and shortest segment times (a Cartesian segment's max_linear_speed and
        max_rotational_speed); raises CommandRefused."""
        unknown = [n for n in self.joint_names if n not in self.limb.joint_names()]
        if unknown:
            raise CommandRefused(f"unknown joint names {unknown}")
        repeated = sorted({n for n in self.joint_names if self.joint_names.count(n) > 1})
        if repeated:  # zipped into a dict, the last angle given for a name silently won
            raise CommandRefused(f"joint_names repeats {repeated}")
        if not self.waypoints:
            raise CommandRefused("trajectory has no waypoints")
        cartesian = self.trajectory_options.interpolation_type.upper() == "CARTESIAN"
        if self.trajectory_options.interpolation_type.upper() not in ("JOINT", "CARTESIAN"):
            raise CommandRefused(f"unknown interpolation_type {self.trajectory_options.interpolation_type!r}")
        q_prev = self.limb.sim.setpoint()[0]
        self._start = q_prev.copy()
        self._pieces: dict[int, LinePiece] = {}  # first target index -> the timed line from there
        targets, opts, blend, labels, min_times = [], [], [], [], []
        for i, wp in enumerate(self.waypoints):
            step_time = 0.0  # shortest time per segment (only straight-line segments have one)
            if wp.is_cartesian():
                tool = self.limb._tool(wp.active_endpoint)
                p, q = wp.pose
                if not np.all(np.isfinite(p)) or (q is not None and not np.all(np.isfinite(q))):
                    raise InvalidValueError(f"waypoint {i}: pose holds NaN or infinity")
                rest = self._joint_target(wp, base=q_prev) if wp.get_joint_angles() else NEUTRAL
                line = None
                if cartesian:
                    line = self._line(wp, q_prev, rest, tool)
                if line is not None:
                    # the line's samples (its last one is the goal), timed as one piece
                    self._pieces[len(targets)] = line
                    durations = line.durations
                    for k in range(1, len(line.q) - 1):
                        targets.append(line.q[k])
                        opts.append(wp.options)
                        blend.append(True)
                        labels.append(SAMPLE_LABEL)
                        min_times.append(durations[k - 1])
                    step_time = durations[-1]
                    qt = line.q[-1]
                else:
                    qt = self._ik(p, q, wp.active_endpoint, q_prev, rest)
            else:
                qt = self._joint_target(wp, base=q_prev)
            targets.append(qt)
            opts.append(wp.options)
            blend.append(wp.options.corner_distance > 0)
            labels.append(wp.options.label)
            min_times.append(step_time)
            q_prev = qt
        return targets, opts, blend, labels, min_times

    # ---------------------------------------------------------------- running

    def send_trajectory(
        self, wait_for_result: bool = True, timeout: float | None = None
    ) -> MotionCommandResult | bool:
        """Validate, plan and start the motion; with wait, block (sim seconds) and return its result.

        Without wait it returns True once started. A refusal returns a failed result (falsy)
        whose errorId and message say why; the arm has not moved. `timeout` is None (no limit)
        or a finite number > 0, checked before anything moves (a str failed only in the wait,
        after the arm had moved, and NaN waited for ever).
        """
        try:
            timeout = wait_timeout(timeout)
            targets, opts, blend, labels, min_times = self.resolve()
        except UnknownEndpointError as exc:
            return self._refuse(exc.error_id, str(exc))
        except CommandRefused as exc:
            return self._refuse(getattr(exc, "error_id", INVALID_TRAJECTORY_MESSAGE), str(exc))
        kin = self.limb.sim.kin
        self._final = targets[-1]
        self._tolerances = np.array(opts[-1].joint_tolerances)
        self._n_user = len(self.waypoints)
        self._user_index = [i for i, lab in enumerate(labels) if lab is not SAMPLE_LABEL]
        self._result = None
        try:
            self._motion = self.limb.execute_path(
                targets,
                [o.max_joint_speed_ratio for o in opts],
                accel=[np.minimum(np.array(o.max_joint_accel), kin.accel) for o in opts],
                labels=labels,
                blend=blend,
                tag=(API_TAG, self.label),
                min_durations=min_times,
                tight_blends=any(lab is SAMPLE_LABEL for lab in labels),
                prebuilt=lambda q0, v0: self._compose(q0, v0, targets, opts, blend, labels, min_times),
            )
        except CommandRefused as exc:  # e.g. a path through the table: refused before it moves
            self._motion = None
            return self._refuse(exc.error_id, str(exc))
        if not wait_for_result:
            return True
        return self.wait_for_result(timeout)

    def _refuse(self, error_id: str, message: str) -> MotionCommandResult:
        log.warning("trajectory %r refused: %s", self.label, message)
        self._result = MotionCommandResult(False, error_id, -1, message)
        return self._result

    def _last_waypoint(self, t: float) -> int:
        seg = self._motion.trajectory.segment_index(t)
        return max(-1, sum(1 for i in self._user_index if i < seg) - 1)

    def wait_for_result(self, timeout: float | None = None) -> MotionCommandResult:
        """The motion's result, waiting up to `timeout` sim seconds (None: no limit; 0: asks at
        once) for it to end."""
        timeout = wait_timeout(timeout, allow_zero=True)
        if self._motion is None:
            return self._result or MotionCommandResult(
                False, INVALID_TRAJECTORY_MESSAGE, -1, "nothing was sent"
            )
        if self._result is not None:
            return self._result
        sim, m = self.limb.sim, self._motion
        finished = sim.wait_until(lambda: m.done or bool(m.interrupted), timeout)
        duration = m.trajectory.duration
        if not finished and _released(sim):
            return self._service_stopping(sim.sim_time - m.start, duration)
        if not finished:
            return MotionCommandResult(
                False, TIMEOUT, self._last_waypoint(sim.sim_time - m.start), "still moving", duration
            )
        if m.interrupted:
            err = STOPPED if m.interrupted == "stopped" else PREEMPTED
            at = m.interrupted_at if m.interrupted_at is not None else sim.sim_time  # not now: then
            self._result = MotionCommandResult(
                False, err, self._last_waypoint(at - m.start), f"motion {m.interrupted}", duration
            )
            return self._result
        final, tol = self._final, self._tolerances
        settled = sim.wait_until(
            lambda: bool(np.all(np.abs(sim.joint_state().positions - final) <= tol)) or sim.motion is not m,
            SETTLE_S,
        )
        if settled and sim.motion is m:
            self._result = MotionCommandResult(True, "", self._n_user - 1, "", duration)
        elif not settled and _released(sim):
            return self._service_stopping(sim.sim_time - m.start, duration)
        else:
            err = np.abs(sim.joint_state().positions - final)
            self._result = MotionCommandResult(
                False,
                FINAL_POSE_NOT_WITHIN_TOLERANCE,
                self._n_user - 2,
                f"final joint errors {np.round(err, 4).tolist()}",
                duration,
            )
        return self._result

    def _service_stopping(self, elapsed: float, duration: float) -> MotionCommandResult:
        """The robot service stopped stepping the sim while this motion ran: a client waiting
        for it must hear that, not TIMEOUT "still moving" (its timeout had not passed, and the
        motion will not go on)."""
        return MotionCommandResult(
            False,
            STOPPED,
            self._last_waypoint(elapsed),
            "the robot service is stopping: the motion was cut short",
            duration,
        )

    def stop_trajectory(
        self, wait_for_result: bool = True, timeout: float | None = None
    ) -> MotionCommandResult | bool:
        """Decelerate the arm to a smooth stop; the stopped motion's result says STOPPED."""
        sim = self.limb.sim
        with sim.lock:
            sim.motion.interrupt("stopped", sim.sim_time)
            stop = self.limb.stop()
        if not wait_for_result:
            return True
        ok = sim.wait_until(lambda: stop.done or bool(stop.interrupted), timeout)
        if ok and not stop.interrupted:
            return MotionCommandResult(True, "", 0, "", stop.trajectory.duration)
        if stop.interrupted:
            why = f"the stop was {stop.interrupted} by another motion before the arm came to rest"
            return MotionCommandResult(False, PREEMPTED, 0, why, stop.trajectory.duration)
        if _released(sim):
            why = "the robot service is stopping: the arm was not at rest yet"
            return MotionCommandResult(False, STOPPED, 0, why, stop.trajectory.duration)
        return MotionCommandResult(
            False, TIMEOUT, 0, f"not at rest after {timeout} s", stop.trajectory.duration
        )

    def get_state(self) -> str:
        """'idle', 'running', 'done', 'preempted' or 'stopped' (MotionStatus words)."""
        if self._motion is None:
            return "idle"
        m = self._motion
        return m.interrupted or ("done" if m.done else "running")


def _released(sim) -> bool:
    """SawyerSim.released, for any sim-like object (one without it is never released)."""
    return bool(getattr(sim, "released", False))


__all__ = [
    "MotionTrajectory",
    "MotionWaypoint",
    "MotionWaypointOptions",
    "TrajectoryOptions",
    "get_speed_ratio_preset",
]
