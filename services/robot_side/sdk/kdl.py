"""The corner of PyKDL and tf_conversions.posemath the go_to_cartesian_pose example uses for its
relative jogs (-R): rotations from roll-pitch-yaw, vectors, frames and their product, and the
conversion from and to geometry_msgs Pose."""

from __future__ import annotations

import numpy as np

from ..kinematics import matrix_to_quat, quat_to_matrix, rpy_matrix
from . import messages as m


class Vector:
    def __init__(self, x: float = 0.0, y: float = 0.0, z: float = 0.0) -> None:
        self.v = np.array([x, y, z], dtype=float)

    def x(self) -> float:
        return float(self.v[0])

    def y(self) -> float:
        return float(self.v[1])

    def z(self) -> float:
        return float(self.v[2])

    def __getitem__(self, i: int) -> float:
        return float(self.v[i])


class Rotation:
    def __init__(self, matrix: np.ndarray | None = None) -> None:
        self.m = np.eye(3) if matrix is None else np.asarray(matrix, dtype=float)

    @classmethod
    def RPY(cls, roll: float, pitch: float, yaw: float) -> Rotation:  # noqa: N802 (PyKDL's name)
        return cls(rpy_matrix(roll, pitch, yaw))

    @classmethod
    def Quaternion(cls, x: float, y: float, z: float, w: float) -> Rotation:  # noqa: N802
        return cls(quat_to_matrix([x, y, z, w]))

    def GetQuaternion(self) -> tuple[float, float, float, float]:  # noqa: N802
        return tuple(float(v) for v in matrix_to_quat(self.m))


class Frame:
    def __init__(self, rot: Rotation | None = None, pos: Vector | None = None) -> None:
        self.M = rot or Rotation()
        self.p = pos or Vector()

    def __mul__(self, other: Frame) -> Frame:
        return Frame(Rotation(self.M.m @ other.M.m), Vector(*(self.M.m @ other.p.v + self.p.v)))


def fromMsg(pose: m.Pose) -> Frame:  # noqa: N802 (posemath's name)
    q = pose.orientation
    return Frame(
        Rotation.Quaternion(q.x, q.y, q.z, q.w), Vector(pose.position.x, pose.position.y, pose.position.z)
    )


def toMsg(frame: Frame) -> m.Pose:  # noqa: N802
    x, y, z, w = frame.M.GetQuaternion()
    return m.Pose(m.Point(*frame.p.v.tolist()), m.Quaternion(x, y, z, w))
