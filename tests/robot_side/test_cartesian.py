"""Straight-line Cartesian motions (intera/cartesian.py): timed by the Cartesian and the joint
limits together, never past a joint's velocity limit, measured on the executed motion."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robot_side.intera import MotionTrajectory, MotionWaypoint, MotionWaypointOptions
from services.robot_side.intera.cartesian import cartesian_bound
from services.robot_side.intera.motion import TrajectoryOptions
from services.robot_side.kinematics import MOTION_DEFAULT, NEUTRAL

TURN_GOAL = (np.array([0.45, 0.35, 0.4]), np.array([0.5, 0.5, 0.5, 0.5]))  # bench/cartesian.py's case


def _line(limb, goal, quat, opts) -> MotionTrajectory:
    wp = MotionWaypoint(limb=limb, options=opts)
    wp.set_cartesian_pose({"position": list(goal), "orientation": list(quat)}, "right_hand", list(NEUTRAL))
    traj = MotionTrajectory(limb=limb, trajectory_options=TrajectoryOptions("CARTESIAN"))
    traj.append_waypoint(wp)
    return traj


def _run(sim, traj):
    """Send and wait; the measured joint velocities, hand positions and hand speeds of every
    physics step, and the executed setpoint trajectory."""
    measured, hand, speed = [], [], []

    def hook() -> None:
        measured.append(sim.joint_state().velocities.copy())
        p, _, v, _ = sim.hand_pose()
        hand.append(p.copy())
        speed.append(float(np.linalg.norm(v)))

    sim.add_step_hook(hook)
    result = traj.send_trajectory(timeout=60)
    return result, np.array(measured), np.array(hand), np.array(speed), sim.motion.trajectory


def _setpoint_peaks(trajectory, dt: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
    """Peak |velocity| and |acceleration| per joint of the executed setpoints, sampled every dt."""
    ts = np.arange(0.0, trajectory.duration + dt, dt)
    v = np.array([trajectory.sample(t)[1] for t in ts])
    a = np.diff(v, axis=0) / dt
    return np.abs(v).max(axis=0), np.abs(a).max(axis=0)


def _deviation(hand, p0, goal) -> float:
    line = (goal - p0) / np.linalg.norm(goal - p0)
    return max(float(np.linalg.norm(np.cross(p - p0, line))) for p in hand)


def _turn(sim) -> float:
    q0 = sim.kin.fk(NEUTRAL).orientation
    return 2 * math.acos(min(1.0, abs(float(np.dot(q0, TURN_GOAL[1])))))


def test_a_90_degree_turn_runs_near_the_cartesian_bound_within_every_joint_velocity_limit(limb, sim) -> None:
    """The 90 degree re-orientation took 14.1 s for a 2.0 s Cartesian bound (24 % of the allowed
    peak speed): the joint planner stretched segments to follow IK samples whose null-space drift
    kinked the path. Now the fastest joint runs near its limit and none goes past it, in the
    planned setpoints or in the measured physics."""
    opts = MotionWaypointOptions(max_joint_speed_ratio=1.0)
    p0 = sim.hand_pose()[0].copy()
    result, measured, hand, speed, trajectory = _run(sim, _line(limb, *TURN_GOAL, opts))
    assert result, result.errorId
    limit = sim.kin.velocity * opts.max_joint_speed_ratio
    accel = np.minimum(np.array(opts.max_joint_accel), sim.kin.accel)
    v_peak, a_peak = _setpoint_peaks(trajectory)
    assert np.all(v_peak <= limit * 1.001), (v_peak / limit).round(3)
    assert np.all(a_peak <= accel * 1.01), (a_peak / accel).round(3)
    assert np.all(np.abs(measured).max(axis=0) <= limit), (np.abs(measured).max(axis=0) / limit).round(3)
    assert (v_peak / limit).max() > 0.9  # a joint limit is what binds
    duration, allowed = cartesian_bound(float(np.linalg.norm(TURN_GOAL[0] - p0)), _turn(sim), opts)
    assert 0.999 * duration <= result.trajectory_duration < 1.1 * duration
    assert speed.max() >= 0.8 * allowed
    assert _deviation(hand, p0, TURN_GOAL[0]) < 0.005
    assert np.linalg.norm(sim.hand_pose()[0] - TURN_GOAL[0]) < 0.001


def test_a_lower_joint_speed_ratio_slows_the_line_and_no_joint_exceeds_it(limb, sim) -> None:
    """At max_joint_speed_ratio 0.4 the joints, not the Cartesian limits, time the turn: it takes
    longer than the Cartesian bound, the fastest joint runs at its scaled limit and none past it."""
    opts = MotionWaypointOptions(max_joint_speed_ratio=0.4)
    p0 = sim.hand_pose()[0].copy()
    result, measured, hand, _, trajectory = _run(sim, _line(limb, *TURN_GOAL, opts))
    assert result, result.errorId
    limit = sim.kin.velocity * 0.4
    v_peak, _ = _setpoint_peaks(trajectory)
    assert np.all(v_peak <= limit * 1.001), (v_peak / limit).round(3)
    assert np.all(np.abs(measured).max(axis=0) <= limit * 1.02), (np.abs(measured).max(axis=0) / limit).round(
        3
    )
    assert (v_peak / limit).max() > 0.9
    duration, _ = cartesian_bound(float(np.linalg.norm(TURN_GOAL[0] - p0)), _turn(sim), opts)
    assert result.trajectory_duration > 1.2 * duration  # 2.70 s for 2.00 (1.0: 2.03 s)
    assert _deviation(hand, p0, TURN_GOAL[0]) < 0.005


def test_lines_and_a_joint_waypoint_in_one_cartesian_trajectory(limb, sim) -> None:
    """A line, a joint-angle waypoint, a line: each line is timed as its own piece and the joint
    waypoint planned between them; every waypoint is counted and the last one reached."""
    opts = MotionWaypointOptions(max_joint_speed_ratio=0.8)
    traj = MotionTrajectory(limb=limb, trajectory_options=TrajectoryOptions("CARTESIAN"))
    down = MotionWaypoint(limb=limb, options=opts)
    down.set_cartesian_pose({"position": [0.6, 0.1, 0.25], "orientation": [0, 1, 0, 0]})
    joint = MotionWaypoint(joint_angles=[0.2, -0.9, 0.0, 1.8, 0.0, -0.9, 0.0], limb=limb, options=opts)
    back = MotionWaypoint(limb=limb, options=opts)
    back.set_cartesian_pose({"position": [0.55, -0.1, 0.3], "orientation": [0, 1, 0, 0]})
    for wp in (down, joint, back):
        traj.append_waypoint(wp)
    result = traj.send_trajectory(timeout=60)
    assert result, result.errorId
    assert result.last_successful_waypoint == 2
    assert np.linalg.norm(sim.hand_pose()[0] - [0.55, -0.1, 0.3]) < 0.001
    v_peak, _ = _setpoint_peaks(sim.motion.trajectory)
    assert np.all(v_peak <= sim.kin.velocity * 0.8 * 1.001)


@pytest.mark.parametrize("quat", [None, (0.9239, 0.3827, 0.0, 0.0)])
def test_a_line_sent_while_the_arm_moves_still_runs_straight_to_its_goal(limb, sim, quat) -> None:
    """From a moving start the line is planned by interp.plan (it stops first if it must) and
    still reaches its goal."""
    first = MotionTrajectory(limb=limb)
    first.append_waypoint(MotionWaypoint(joint_angles=[0.3, -0.9, 0.0, 1.7, 0.0, -0.8, 0.0], limb=limb))
    assert first.send_trajectory(wait_for_result=False)
    sim.step(150)
    assert np.any(np.abs(sim.setpoint()[1]) > 1e-3)
    goal = [0.6, 0.0, 0.3]
    wp = MotionWaypoint(limb=limb)
    q = quat if quat is not None else limb.endpoint_pose()["orientation"]
    wp.set_cartesian_pose({"position": goal, "orientation": list(q)})
    traj = MotionTrajectory(limb=limb, trajectory_options=TrajectoryOptions("CARTESIAN"))
    traj.append_waypoint(wp)
    result = traj.send_trajectory(timeout=60)
    assert result, result.errorId
    assert np.linalg.norm(sim.hand_pose()[0] - goal) < 0.001


def _line_to_default_pose(limb, goal, opts: MotionWaypointOptions | None = None) -> MotionTrajectory:
    """go_to_cartesian_pose's no-argument request: a Cartesian line to the pose of the SDK's
    default joint angles (`goal`), with those angles as the null-space bias."""
    wp = MotionWaypoint(limb=limb, options=opts) if opts is not None else MotionWaypoint(limb=limb)
    wp.set_cartesian_pose(
        {"position": list(goal.position), "orientation": list(goal.orientation)},
        "right_hand",
        list(MOTION_DEFAULT),
    )
    traj = MotionTrajectory(limb=limb, trajectory_options=TrajectoryOptions("CARTESIAN"))
    traj.append_waypoint(wp)
    return traj


def test_the_no_argument_go_to_cartesian_pose_turns_173_degrees_on_the_line(limb, sim) -> None:
    """go_to_cartesian_pose with no arguments: the pose of the SDK's default joint angles, those
    angles as the bias. The short way round ran j4 into its limit and the wrist flipped between
    two samples (78 mm off the line, 16.8 s). Every joint path to those angles turns the hand the
    long way round (187 degrees), so the line does: on the line, near the Cartesian speed, within
    every joint limit, ending at the pose and near the default angles."""
    kin = sim.kin
    goal = kin.fk(MOTION_DEFAULT)
    opts = MotionWaypointOptions(max_joint_speed_ratio=1.0)
    traj = _line_to_default_pose(limb, goal, opts)
    p0, q0 = sim.hand_pose()[0].copy(), sim.hand_pose()[1].copy()
    result, measured, hand, speed, trajectory = _run(sim, traj)
    assert result, result.errorId
    assert _deviation(hand, p0, goal.position) < 0.005  # 0.03 mm
    turn = 2 * math.acos(min(1.0, abs(float(np.dot(q0, goal.orientation)))))
    assert math.degrees(turn) == pytest.approx(172.9, abs=0.1)
    _, allowed = cartesian_bound(float(np.linalg.norm(goal.position - p0)), turn, opts)
    assert speed.max() >= 0.8 * allowed  # 93 % of the short way's allowance
    assert speed.max() <= 1.01 * allowed  # (the flip spiked to 136 %)
    limit = kin.velocity * opts.max_joint_speed_ratio
    v_peak, _ = _setpoint_peaks(trajectory)
    assert np.all(v_peak <= limit * 1.001), (v_peak / limit).round(3)
    assert np.all(np.abs(measured).max(axis=0) <= limit), (np.abs(measured).max(axis=0) / limit).round(3)
    ts = np.arange(0.0, trajectory.duration, 0.01)
    qs = np.array([trajectory.sample(t)[0] for t in ts])
    assert np.all(qs >= kin.lower) and np.all(qs <= kin.upper)
    assert result.trajectory_duration < 4.0  # 3.41 s for a 2.92 s bound (16.8 s before)
    end = sim.hand_pose()
    assert np.linalg.norm(end[0] - goal.position) < 0.001
    assert abs(float(np.dot(end[1], goal.orientation))) > math.cos(0.005)
    assert np.max(np.abs(limb.joint_ordered_angles() - np.array(MOTION_DEFAULT))) < 0.01  # was 0.04 rad


def test_a_line_no_joint_path_can_follow_is_refused_naming_the_joint_and_limit(
    limb, sim, monkeypatch
) -> None:
    """With j4 narrowed to +-0.5 rad neither the continuation nor the line planned ahead stays
    within the limits: the line is refused before anything moves, naming the joint and its limit
    (the wrist flip, a jump off the line, is never run)."""
    kin = sim.kin
    lower, upper = kin.lower.copy(), kin.upper.copy()
    lower[4], upper[4] = -0.5, 0.5
    monkeypatch.setattr(kin, "lower", lower)
    monkeypatch.setattr(kin, "upper", upper)
    traj = _line_to_default_pose(limb, kin.fk(MOTION_DEFAULT))
    before = sim.joint_state().positions.copy()
    result = traj.send_trajectory(timeout=10)
    assert not result
    assert result.errorId == "CARTESIAN_INTERPOLATION_FAILED"
    assert "right_j4 would pass its upper limit 0.5000 rad" in result.message
    sim.step(60)
    assert np.allclose(sim.joint_state().positions, before, atol=1e-3)


def test_a_cartesian_waypoint_given_as_joint_angles_ends_on_them(limb, sim) -> None:
    """A waypoint set by joint angles (their FK as its pose) under CARTESIAN interpolation: the
    straight line ends on those angles (0.046 rad off before: the continuation's weak pull towards
    them), on the line and within every joint velocity limit."""
    target = [0.3, -1.0, 0.1, 1.9, -0.1, 0.4, 3.0]
    opts = MotionWaypointOptions(max_joint_speed_ratio=1.0)
    wp = MotionWaypoint(limb=limb, options=opts)
    wp.set_joint_angles(target, perform_fk=True)
    traj = MotionTrajectory(limb=limb, trajectory_options=TrajectoryOptions("CARTESIAN"))
    traj.append_waypoint(wp)
    p0 = sim.hand_pose()[0].copy()
    result, measured, hand, _, trajectory = _run(sim, traj)
    assert result, result.errorId
    assert _deviation(hand, p0, sim.kin.fk(target).position) < 0.005
    limit = sim.kin.velocity * opts.max_joint_speed_ratio
    v_peak, _ = _setpoint_peaks(trajectory)
    assert np.all(v_peak <= limit * 1.001), (v_peak / limit).round(3)
    assert np.all(np.abs(measured).max(axis=0) <= limit), (np.abs(measured).max(axis=0) / limit).round(3)
    assert np.max(np.abs(limb.joint_ordered_angles() - np.array(target))) < 0.01
