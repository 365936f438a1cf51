"""Kinematics of the Sawyer arm computed from its URDF with numpy: FK, Jacobian, IK.

    >>> from services.robot_side.kinematics import SawyerKinematics
    >>> kin = SawyerKinematics()
    >>> kin.fk([0, -1.18, 0, 2.18, 0, 0.57, 3.3161]).position.round(4)
    array([0.4496, 0.1603, 0.2158])

The URDF (`urdf/sawyer.urdf`) is the single source of the joint origins, axes and limits; this
module parses it once. Everything is in the robot's `base` frame (which the simulator puts at the
world origin). IK is damped least squares on the 6-D pose error with a null-space pull towards a
rest pose and the joint limits enforced at every step; it never touches the physics simulation,
so `Limb.ik_request` and the preset trajectories can solve poses while the arm moves.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

URDF_PATH = Path(__file__).with_name("urdf") / "sawyer.urdf"
JOINT_NAMES: tuple[str, ...] = tuple(f"right_j{i}" for i in range(7))
TIP = "right_hand"
NEUTRAL = (0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 3.3161)
SHIPPING = (0.0, -1.57, 0.0, 2.79, 0.0, -2.79, 3.3161)
MOTION_DEFAULT = (0.0, -0.9, 0.0, 1.8, 0.0, -0.9, 0.0)
# rad/s^2, j0..j6: the Gazebo sim's JointLimits (= the 'express' preset of the motion interface).
ACCEL_LIMITS = (10.0, 8.0, 10.0, 10.0, 12.0, 12.0, 12.0)


# --------------------------------------------------------------------------- rotations (x, y, z, w)


def rpy_matrix(roll: float, pitch: float, yaw: float) -> np.ndarray:
    """URDF fixed-axis rpy: R = Rz(yaw) Ry(pitch) Rx(roll)."""
    cr, sr, cp, sp, cy, sy = (
        math.cos(roll),
        math.sin(roll),
        math.cos(pitch),
        math.sin(pitch),
        math.cos(yaw),
        math.sin(yaw),
    )
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def quat_to_matrix(q) -> np.ndarray:
    x, y, z, w = np.asarray(q, dtype=float) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (x, y, z, w) with w >= 0."""
    t = m[0, 0] + m[1, 1] + m[2, 2]
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = [(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s]
    elif m[0, 0] > m[1, 1] and m[0, 0] > m[2, 2]:
        s = math.sqrt(1.0 + m[0, 0] - m[1, 1] - m[2, 2]) * 2
        q = [0.25 * s, (m[0, 1] + m[1, 0]) / s, (m[0, 2] + m[2, 0]) / s, (m[2, 1] - m[1, 2]) / s]
    elif m[1, 1] > m[2, 2]:
        s = math.sqrt(1.0 + m[1, 1] - m[0, 0] - m[2, 2]) * 2
        q = [(m[0, 1] + m[1, 0]) / s, 0.25 * s, (m[1, 2] + m[2, 1]) / s, (m[0, 2] - m[2, 0]) / s]
    else:
        s = math.sqrt(1.0 + m[2, 2] - m[0, 0] - m[1, 1]) * 2
        q = [(m[0, 2] + m[2, 0]) / s, (m[1, 2] + m[2, 1]) / s, 0.25 * s, (m[1, 0] - m[0, 1]) / s]
    q = np.array(q)
    q /= np.linalg.norm(q)
    return -q if q[3] < 0 else q


def rotation_vector(m: np.ndarray) -> np.ndarray:
    """Axis * angle of a rotation matrix (the log map)."""
    cos = max(-1.0, min(1.0, (np.trace(m) - 1) / 2))
    angle = math.acos(cos)
    v = np.array([m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1]])
    if angle < 1e-9:
        return 0.5 * v
    s = math.sin(angle)
    if s < 1e-6:  # angle ~ pi: the axis is the largest column of (R + I)
        cols = m + np.eye(3)
        axis = cols[:, int(np.argmax(np.linalg.norm(cols, axis=0)))]
        return axis / np.linalg.norm(axis) * angle
    return v * (angle / (2 * s))


def transform(position=(0.0, 0.0, 0.0), rotation: np.ndarray | None = None) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = position
    if rotation is not None:
        t[:3, :3] = rotation
    return t


def _rz(q: float) -> np.ndarray:
    c, s = math.cos(q), math.sin(q)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


# --------------------------------------------------------------------------- the chain


@dataclass(frozen=True)
class JointInfo:
    name: str
    lower: float
    upper: float
    velocity: float
    effort: float


@dataclass(frozen=True)
class PoseResult:
    """A frame's pose in the base frame: position (3,), quaternion x y z w (4,), rotation (3, 3)."""

    position: np.ndarray
    orientation: np.ndarray
    rotation: np.ndarray


class IKError(ValueError):
    """No joint solution within the limits reaches the pose."""


def _parse_chain(path: Path, tip: str) -> tuple[list[tuple[str, np.ndarray]], dict[str, JointInfo]]:
    root = ET.parse(path).getroot()
    by_child: dict[str, ET.Element] = {j.find("child").get("link"): j for j in root.findall("joint")}
    chain: list[ET.Element] = []
    link = tip
    while link in by_child:
        j = by_child[link]
        chain.append(j)
        link = j.find("parent").get("link")
    chain.reverse()
    steps: list[tuple[str, np.ndarray]] = []
    infos: dict[str, JointInfo] = {}
    for j in chain:
        o = j.find("origin")
        xyz = [float(v) for v in o.get("xyz", "0 0 0").split()]
        rpy = [float(v) for v in o.get("rpy", "0 0 0").split()]
        steps.append((j.get("name") if j.get("type") == "revolute" else "", transform(xyz, rpy_matrix(*rpy))))
        if j.get("type") == "revolute":
            lim = j.find("limit")
            infos[j.get("name")] = JointInfo(
                j.get("name"),
                float(lim.get("lower")),
                float(lim.get("upper")),
                float(lim.get("velocity")),
                float(lim.get("effort")),
            )
    return steps, infos


class SawyerKinematics:
    """FK / Jacobian / IK of base -> `right_hand` (optionally with a tool transform beyond it)."""

    def __init__(self, urdf: Path = URDF_PATH, tip: str = TIP) -> None:
        steps, infos = _parse_chain(urdf, tip)
        self.joint_names = JOINT_NAMES
        missing = [n for n in JOINT_NAMES if n not in infos]
        if missing:
            raise ValueError(f"{urdf} lacks joints {missing} on the chain to {tip}")
        self.joints = {n: infos[n] for n in JOINT_NAMES}
        self.lower = np.array([infos[n].lower for n in JOINT_NAMES])
        self.upper = np.array([infos[n].upper for n in JOINT_NAMES])
        self.velocity = np.array([infos[n].velocity for n in JOINT_NAMES])
        self.effort = np.array([infos[n].effort for n in JOINT_NAMES])
        self.accel = np.array(ACCEL_LIMITS)
        # Collapse the fixed transforms: pre[i] precedes joint i's rotation; post follows the last one.
        self._pre: list[np.ndarray] = []
        acc = np.eye(4)
        index = {n: i for i, n in enumerate(JOINT_NAMES)}
        order: list[int] = []
        for name, t in steps:
            acc = acc @ t
            if name:
                self._pre.append(acc)
                order.append(index[name])
                acc = np.eye(4)
        if order != list(range(7)):
            raise ValueError(f"joints on the chain are not right_j0..right_j6 in order: {order}")
        self._post = acc

    # ---------------------------------------------------------------- forward kinematics

    def frames(self, q, tool: np.ndarray | None = None) -> tuple[list[np.ndarray], np.ndarray]:
        """Each joint's frame (after its origin, before its rotation) and the tip's, as 4x4 matrices."""
        q = np.asarray(q, dtype=float)
        t = np.eye(4)
        joint_frames = []
        for i in range(7):
            t = t @ self._pre[i]
            joint_frames.append(t)
            t = t @ _rz(q[i])
        t = t @ self._post
        if tool is not None:
            t = t @ tool
        return joint_frames, t

    def fk_matrix(self, q, tool: np.ndarray | None = None) -> np.ndarray:
        return self.frames(q, tool)[1]

    def fk(self, q, tool: np.ndarray | None = None) -> PoseResult:
        t = self.fk_matrix(q, tool)
        return PoseResult(t[:3, 3].copy(), matrix_to_quat(t[:3, :3]), t[:3, :3].copy())

    def jacobian(self, q, tool: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Geometric Jacobian (6x7: linear over angular) of the tip and its 4x4 pose."""
        joint_frames, tip = self.frames(q, tool)
        p = tip[:3, 3]
        jac = np.empty((6, 7))
        for i, f in enumerate(joint_frames):
            z = f[:3, 2]
            jac[:3, i] = np.cross(z, p - f[:3, 3])
            jac[3:, i] = z
        return jac, tip

    def within_limits(self, q, margin: float = 0.0) -> bool:
        q = np.asarray(q, dtype=float)
        return bool(np.all(q >= self.lower + margin) and np.all(q <= self.upper - margin))

    # ---------------------------------------------------------------- inverse kinematics

    def ik(
        self,
        position,
        orientation=None,
        *,
        seed=None,
        rest=NEUTRAL,
        tool: np.ndarray | None = None,
        nullspace_gain: float = 0.2,
        rest_mask=None,
        pos_tol: float = 1e-4,
        rot_tol: float = 1e-3,
        max_iter: int = 200,
        restarts: int = 4,
        rng_seed: int = 0,
    ) -> np.ndarray:
        """Joint angles putting the tip (with `tool`) at `position` (and `orientation`, x y z w).

        Tries `seed` (default: `rest`), then `rest`, then a few seeded random starts; returns the
        first solution within tolerance, else raises IKError. Deterministic for the same inputs.
        `rest_mask` (7 weights in [0, 1], default all 1) says which joints the null-space pull
        towards `rest` acts on: a goal for some joints must not pull the others.
        """
        target_p = np.asarray(position, dtype=float)
        if not np.all(np.isfinite(target_p)) or (
            orientation is not None and not np.all(np.isfinite(np.asarray(orientation, dtype=float)))
        ):
            raise IKError("pose holds NaN or infinity")
        if orientation is not None and np.linalg.norm(np.asarray(orientation, dtype=float)) < 1e-9:
            # (0, 0, 0, 0) is a default-constructed geometry_msgs Quaternion, not a rotation: it
            # made the target NaN and the solver raise LinAlgError
            raise IKError("orientation quaternion is all zero (not a rotation)")
        target_r = None if orientation is None else quat_to_matrix(orientation)
        rest_q = np.clip(np.asarray(rest, dtype=float), self.lower, self.upper)
        starts = [np.asarray(seed, dtype=float)] if seed is not None else []
        starts.append(rest_q)
        gain = nullspace_gain if rest_mask is None else nullspace_gain * np.asarray(rest_mask, dtype=float)
        rng = np.random.default_rng(rng_seed)
        for _ in range(restarts):
            starts.append(np.clip(rest_q + rng.normal(0, 0.6, 7), self.lower, self.upper))
        best_err = math.inf
        for q0 in starts:
            q, err = self._dls(q0, target_p, target_r, rest_q, tool, gain, pos_tol, rot_tol, max_iter)
            if q is not None:
                return q
            best_err = min(best_err, err)
        raise IKError(
            f"no solution within joint limits for position {np.round(target_p, 4).tolist()} (best error {best_err:.4f})"
        )

    def _dls(self, q, target_p, target_r, rest_q, tool, ns_gain, pos_tol, rot_tol, max_iter):
        q = np.clip(np.array(q, dtype=float), self.lower, self.upper)
        damping = 0.02
        rows = 6 if target_r is not None else 3
        err_norm = math.inf
        for _ in range(max_iter):
            jac, tip = self.jacobian(q, tool)
            e = np.empty(rows)
            e[:3] = target_p - tip[:3, 3]
            if target_r is not None:
                e[3:] = rotation_vector(target_r @ tip[:3, :3].T)
            pos_err = float(np.linalg.norm(e[:3]))
            rot_err = float(np.linalg.norm(e[3:])) if rows == 6 else 0.0
            err_norm = pos_err + 0.1 * rot_err
            if pos_err < pos_tol and rot_err < rot_tol:
                return q, err_norm
            j = jac[:rows]
            # Clamp the step so a far target does not throw the arm around; damp less near the goal.
            e_step = e * min(1.0, 0.2 / max(pos_err, 1e-9))
            lam2 = (damping * min(1.0, 20 * err_norm)) ** 2 + 1e-10
            dq = j.T @ np.linalg.solve(j @ j.T + lam2 * np.eye(rows), e_step)
            # Null-space pull towards the rest pose, projected with the exact pseudo-inverse so it
            # does not leak into the task error.
            j_pinv = np.linalg.pinv(j, rcond=1e-4)
            dq += (np.eye(7) - j_pinv @ j) @ (ns_gain * (rest_q - q))
            q = np.clip(q + dq, self.lower, self.upper)
        return None, err_norm


@lru_cache(maxsize=1)
def default_kinematics() -> SawyerKinematics:
    """One shared instance (parsing the URDF once per process)."""
    return SawyerKinematics()
