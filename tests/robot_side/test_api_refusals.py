"""Mistyped or impossible API arguments are refused before anything moves (review of the robot's
command surface): each case here used to move the arm, wait for ever, or leave a setting changed."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest

from services.robot_side.intera import (
    CommandRefused,
    InvalidValueError,
    Limb,
    MotionTrajectory,
    MotionWaypoint,
    MotionWaypointOptions,
)
from services.robot_side.intera.errors import finite_number
from services.robot_side.kinematics import NEUTRAL
from tests.helpers import snapshot, unchanged


def _trajectory(limb: Limb, angles=None, **traj) -> MotionTrajectory:
    t = MotionTrajectory(limb=limb, **traj)
    t.append_waypoint(MotionWaypoint(joint_angles=angles or {"right_j0": 0.8}, limb=limb))
    return t


# ------------------------------------------------------------------ send_trajectory's timeout


@pytest.mark.parametrize("timeout", ["5", math.nan, math.inf, 0, -1, True])
def test_a_bad_trajectory_timeout_is_refused_before_the_arm_moves(limb, sim, timeout) -> None:
    """A str timeout raised TypeError in the wait, after the arm had started (j0 0 -> 0.8), and
    NaN was accepted and waited for ever."""
    snap = snapshot(sim)
    result = _trajectory(limb).send_trajectory(timeout=timeout)
    assert not result and result.errorId == "INVALID_TRAJECTORY_MESSAGE"
    assert "timeout" in result.message
    assert unchanged(sim, snap)


def test_a_good_trajectory_timeout_still_works(limb) -> None:
    assert _trajectory(limb).send_trajectory(timeout=20)
    assert _trajectory(limb, {"right_j0": 0.0}).send_trajectory(timeout=None)  # no limit


def test_wait_for_result_may_poll_but_refuses_a_bad_timeout(limb, sim) -> None:
    t = _trajectory(limb)
    assert t.send_trajectory(wait_for_result=False) is True
    assert t.wait_for_result(0).errorId == "TIMEOUT"  # asked at once: still moving
    with pytest.raises(InvalidValueError, match="None waits without a limit"):
        t.wait_for_result(math.nan)
    assert t.wait_for_result(20)


def test_a_str_timeout_over_the_api_replies_a_refusal_and_nothing_moves(sim) -> None:
    from services.robot_side.service import RobotApi, RobotRuntime
    from services.robot_side.settings import RobotSettings
    from shared.schemas import Request

    api = RobotApi(RobotRuntime(RobotSettings(realtime=False, camera_hz=0), "t", sim=sim))
    snap = snapshot(sim)
    traj = {"waypoints": [{"joint_angles": {"right_j0": 0.8}}]}
    req = Request(session="t", method="send_trajectory", args={"trajectory": traj, "timeout": "5"})
    reply = asyncio.run(api.handle(req))
    assert reply.ok and reply.result["result"] is False, reply
    assert reply.result["errorId"] == "INVALID_TRAJECTORY_MESSAGE" and "timeout" in reply.result["message"]
    assert unchanged(sim, snap)


# ------------------------------------------------------------------ unknown keys in a trajectory dict


@pytest.mark.parametrize(
    "trajectory,key",
    [
        (
            {"waypoints": [{"joint_angles": {"right_j0": 0.8}, "options": {"max_joint_speed": 0.1}}]},
            "max_joint_speed",
        ),
        (
            {"waypoints": [{"joint_angles": {"right_j0": 0.8}, "option": {"max_joint_speed_ratio": 0.1}}]},
            "option",
        ),
        ({"waypoints": [{"joint_angle": {"right_j0": 0.8}}]}, "joint_angle"),
        ({"waypoints": [{"joint_angles": [0.8] * 7}], "joint_name": ["right_j0"] * 7}, "joint_name"),
        ({"waypoints": [{"joint_angles": [0.8] * 7}], "trajectory_options": {"interp": "JOINT"}}, "interp"),
    ],
)
def test_an_unknown_key_in_a_trajectory_dict_is_refused_naming_it(limb, trajectory, key) -> None:
    """{"max_joint_speed": 0.1} (for max_joint_speed_ratio) ran at the default 0.7, 1.23 s instead
    of 8.62 s, with result True; a misspelt "option" on a waypoint was ignored the same way."""
    with pytest.raises(CommandRefused, match=f"unknown key '{key}'"):
        MotionTrajectory.from_dict(trajectory, limb)


def test_a_trajectory_dict_round_trips_through_to_dict(limb) -> None:
    """Every key to_dict writes is accepted back (what RobotClient and the API send)."""
    t = MotionTrajectory(limb=limb, label="rt")
    opts = MotionWaypointOptions(max_joint_speed_ratio=0.4, corner_distance=0.02, label="a")
    t.append_waypoint(MotionWaypoint(joint_angles=list(NEUTRAL), options=opts, limb=limb))
    wp = MotionWaypoint(limb=limb)
    wp.set_cartesian_pose(limb.endpoint_pose())
    t.append_waypoint(wp)
    again = MotionTrajectory.from_dict(t.to_dict(), limb)
    assert again.to_dict() == t.to_dict()
    options = {"n_dim": 7, "max_joint_speed_ratio": 0.5, "max_joint_accel": "slow", "label": "x"}
    assert MotionWaypointOptions.from_dict(options).max_joint_speed_ratio == 0.5


# ------------------------------------------------------------------ duplicate joint names


def test_repeated_joint_names_are_refused(limb, sim) -> None:
    """["right_j0"] * 7 with [0.5, 0, ...] collapsed into one name: j0 went to the last angle, 0.0."""
    snap = snapshot(sim)
    t = _trajectory(limb, [0.5, 0, 0, 0, 0, 0, 0.0], joint_names=["right_j0"] * 7)
    result = t.send_trajectory(timeout=5)
    assert not result and result.errorId == "INVALID_TRAJECTORY_MESSAGE"
    assert "repeats ['right_j0']" in result.message
    assert unchanged(sim, snap)


# ------------------------------------------------------------------ bools and strings as numbers


@pytest.mark.parametrize("value", [True, False, np.bool_(True), "0.25", b"1"])
def test_a_bool_or_a_str_is_not_a_number(value) -> None:
    with pytest.raises(InvalidValueError, match="must be a number"):
        finite_number(value, "x")


def test_numbers_of_every_kind_still_pass() -> None:
    assert finite_number(1, "x") == 1.0 and finite_number(np.float32(0.5), "x") == 0.5
    assert finite_number(np.int64(2), "x") == 2.0


@pytest.mark.parametrize("value", [True, "0.25"])
def test_a_bool_or_a_str_joint_angle_moves_nothing(limb, sim, value) -> None:
    """{"right_j0": True} moved j0 to 0.996 rad and "0.25" to 0.25 rad."""
    snap = snapshot(sim)
    with pytest.raises(InvalidValueError):
        limb.move_to_joint_positions({"right_j0": value}, timeout=2)
    with pytest.raises(InvalidValueError):
        limb.set_joint_positions({"right_j0": value})
    angles = [value] + list(NEUTRAL[1:])
    result = _trajectory(limb, angles).send_trajectory(timeout=5)
    assert not result and result.errorId == "INVALID_TRAJECTORY_MESSAGE"
    with pytest.raises(InvalidValueError):
        limb.set_joint_position_speed(value)
    with pytest.raises(InvalidValueError):
        MotionWaypointOptions(max_joint_speed_ratio=value)
    assert unchanged(sim, snap) and limb.speed_ratio == 0.3


# ------------------------------------------------------------------ move_to_joint_positions / neutral


@pytest.mark.parametrize(
    "kw",
    [
        {"threshold": -1, "timeout": 3},
        {"threshold": 0, "timeout": 3},
        {"timeout": -1},
        {"timeout": 0},
        {"timeout": math.inf},
        {"timeout": math.nan},
    ],
)
def test_move_to_joint_positions_refuses_a_timeout_or_threshold_that_cannot_work(limb, sim, kw) -> None:
    """threshold -1 waited out its whole timeout and said False; timeout -1 said False at once
    while the arm went on to its target."""
    snap = snapshot(sim)
    with pytest.raises(InvalidValueError, match="timeout|threshold"):
        limb.move_to_joint_positions({"right_j0": 0.4}, **kw)
    assert unchanged(sim, snap)


@pytest.mark.parametrize(
    "kw", [{"timeout": "soon", "speed": 1.0}, {"timeout": math.nan, "speed": 1.0}, {"speed": "x"}]
)
def test_a_refused_move_to_neutral_leaves_the_speed_ratio(limb, sim, kw) -> None:
    """move_to_neutral(timeout='soon', speed=1.0) was refused but had already set the persistent
    speed ratio to 1.0: the next plain move ran 4x faster than the 0.3 set before."""
    limb.set_joint_position_speed(0.3)
    snap = snapshot(sim)
    with pytest.raises(InvalidValueError):
        limb.move_to_neutral(**kw)
    assert limb.speed_ratio == 0.3 and unchanged(sim, snap)
