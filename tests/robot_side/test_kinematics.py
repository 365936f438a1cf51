"""The authored URDF against the published Sawyer numbers (docs/robot.md): FK check values, masses, limits; numpy IK."""

from __future__ import annotations

import numpy as np
import pybullet as pb
import pytest

from services.robot_side.kinematics import (
    MOTION_DEFAULT,
    NEUTRAL,
    URDF_PATH,
    IKError,
    SawyerKinematics,
    transform,
)

# (q, right_hand xyz, quaternion xyzw): forward-kinematics check values of sawyer_description
CHECKS = [
    ([0.0] * 7, (1.0155, 0.1603, 0.3170), (-0.5417, 0.4545, -0.5417, 0.4545)),
    (list(NEUTRAL), (0.4496, 0.1603, 0.2158), (0.7071, 0.7071, 0.0003, 0.0003)),
    (list(MOTION_DEFAULT), (0.7128, 0.1603, 0.3170), (-0.5417, 0.4545, -0.5417, 0.4545)),
]
MASSES = {
    "pedestal": 60.86397744,
    "right_arm_base_link": 2.0687,
    "right_l0": 5.3213,
    "head": 1.5795,
    "right_l1": 4.505,
    "right_l2": 1.745,
    "right_l3": 2.5097,
    "right_l4": 1.1136,
    "right_l5": 1.5625,
    "right_l6": 0.3292,
}


def _same_rotation(q1, q2, tol=2e-3) -> bool:
    return abs(abs(float(np.dot(q1, q2))) - 1.0) < tol


@pytest.mark.parametrize("q,xyz,quat", CHECKS)
def test_numpy_fk_matches_check_values(q, xyz, quat) -> None:
    r = SawyerKinematics().fk(q)
    assert np.linalg.norm(r.position - xyz) < 1e-3
    assert _same_rotation(r.orientation, np.array(quat) / np.linalg.norm(quat))


@pytest.fixture(scope="module")
def bullet():
    c = pb.connect(pb.DIRECT)
    body = pb.loadURDF(
        str(URDF_PATH), useFixedBase=True, flags=pb.URDF_USE_INERTIA_FROM_FILE, physicsClientId=c
    )
    yield c, body
    pb.disconnect(c)


def _index(c, body) -> tuple[dict[str, int], dict[str, int]]:
    n = pb.getNumJoints(body, physicsClientId=c)
    infos = [pb.getJointInfo(body, i, physicsClientId=c) for i in range(n)]
    return {i[1].decode(): i[0] for i in infos}, {i[12].decode(): i[0] for i in infos}


@pytest.mark.parametrize("q,xyz,quat", CHECKS)
def test_pybullet_fk_of_right_hand_matches_check_values(bullet, q, xyz, quat) -> None:
    c, body = bullet
    joints, links = _index(c, body)
    for i, v in enumerate(q):
        pb.resetJointState(body, joints[f"right_j{i}"], v, physicsClientId=c)
    s = pb.getLinkState(body, links["right_hand"], computeForwardKinematics=True, physicsClientId=c)
    assert np.linalg.norm(np.array(s[4]) - xyz) < 1e-3
    assert _same_rotation(np.array(s[5]), np.array(quat) / np.linalg.norm(quat))


def test_names_limits_and_masses_as_in_the_facts(bullet) -> None:
    c, body = bullet
    joints, links = _index(c, body)
    assert {f"right_j{i}" for i in range(7)} <= set(joints) and "right_hand" in links
    info = pb.getJointInfo(body, joints["right_j6"], physicsClientId=c)
    assert info[8:12] == pytest.approx((-4.7124, 4.7124, 9.0, 4.545))
    info = pb.getJointInfo(body, joints["right_j1"], physicsClientId=c)
    assert info[8:12] == pytest.approx((-3.8095, 2.2736, 80.0, 1.328))
    for link, mass in MASSES.items():
        assert pb.getDynamicsInfo(body, links[link], physicsClientId=c)[0] == pytest.approx(mass)
    # No link fell back to PyBullet's default 1 kg (every link has an inertial).
    for link, idx in links.items():
        if link not in MASSES:
            assert pb.getDynamicsInfo(body, idx, physicsClientId=c)[0] < 1e-3, link


def test_ik_round_trip_with_the_fork_tool() -> None:
    kin = SawyerKinematics()
    tool = transform((0, 0, 0.15))
    target = kin.fk(NEUTRAL, tool)
    for dx, dy, dz in [(0.2, 0.0, -0.2), (0.1, -0.2, -0.1), (0.3, 0.2, -0.25)]:
        p = target.position + [dx, dy, dz]
        q = kin.ik(p, target.orientation, tool=tool)
        assert kin.within_limits(q)
        r = kin.fk(q, tool)
        assert np.linalg.norm(r.position - p) < 1e-3
        assert _same_rotation(r.orientation, target.orientation)


def test_ik_refuses_unreachable_and_nan() -> None:
    kin = SawyerKinematics()
    with pytest.raises(IKError):
        kin.ik([2.0, 0.0, 0.0], restarts=1)
    with pytest.raises(IKError):
        kin.ik([np.nan, 0.0, 0.0])
