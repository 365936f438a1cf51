"""The Intera-style API on the sim: names, units, return shapes, fixed quirks, refusals."""

from __future__ import annotations

import math

import numpy as np
import pytest

from services.robot_side.intera import (
    CommandRefused,
    InvalidValueError,
    JointLimitError,
    Limb,
    MotionTrajectory,
    MotionWaypoint,
    MotionWaypointOptions,
    Point,
    Quaternion,
    TrajectoryOptions,
    UnknownJointError,
)
from services.robot_side.kinematics import MOTION_DEFAULT, NEUTRAL
from tests.helpers import snapshot, unchanged


def test_getters_have_intera_names_and_shapes(limb) -> None:
    assert limb.joint_names() == [f"right_j{i}" for i in range(7)]
    angles = limb.joint_angles()
    assert list(angles) == limb.joint_names()
    assert angles["right_j3"] == pytest.approx(NEUTRAL[3], abs=1e-4)
    assert limb.joint_angle("right_j6") == pytest.approx(NEUTRAL[6], abs=1e-4)
    assert set(limb.joint_velocities()) == set(angles) == set(limb.joint_efforts())
    pose = limb.endpoint_pose()
    assert isinstance(pose["position"], Point) and isinstance(pose["orientation"], Quaternion)
    assert np.allclose(pose["position"], (0.4496, 0.1603, 0.2158), atol=2e-3)
    vel = limb.endpoint_velocity()
    assert set(vel) == {"linear", "angular"} and np.linalg.norm(vel["linear"]) < 1e-2
    with pytest.raises(KeyError):
        limb.joint_angle("left_j0")
    names = limb.joint_names()
    names.append("x")
    assert "x" not in limb.joint_names()  # a copy, not the internal list


def test_move_to_joint_positions_tells_success_from_timeout(limb, sim) -> None:
    assert limb.move_to_joint_positions({"right_j0": 0.4, "right_j3": 2.0}, timeout=10) is True
    assert limb.joint_angle("right_j0") == pytest.approx(0.4, abs=0.009)
    assert limb.move_to_joint_positions({"right_j0": -0.6}, timeout=0.1) is False
    assert limb.move_to_neutral(timeout=15) is True


def test_integer_speed_ratio_works_and_scales_time(sim) -> None:
    limb = Limb(sim)
    limb.set_joint_position_speed(1)  # an int: the SDK's options reject these
    assert limb.speed_ratio == 1.0
    t0 = sim.sim_time
    assert limb.move_to_joint_positions({"right_j0": 0.8}, timeout=10)
    fast = sim.sim_time - t0
    limb.set_joint_position_speed(0.25)
    t0 = sim.sim_time
    assert limb.move_to_joint_positions({"right_j0": 0.0}, timeout=20)
    assert sim.sim_time - t0 > 2.5 * fast


def test_velocity_limit_times_speed_ratio_is_respected(limb, sim) -> None:
    limb.set_joint_position_speed(0.5)
    limb.set_joint_positions({"right_j0": 1.5, "right_j5": -0.5})
    peak = np.zeros(7)
    prev = sim.setpoint()[0]
    for _ in range(int(3 / sim.dt)):
        sim.step()
        q = sim.setpoint()[0]
        peak = np.maximum(peak, np.abs(q - prev) / sim.dt)
        prev = q
    assert np.all(peak <= sim.kin.velocity * 0.5 * 1.01)
    assert peak[0] > 0.4 * sim.kin.velocity[0]


@pytest.mark.parametrize(
    "bad,err",
    [
        ({"right_j9": 0.1}, UnknownJointError),
        ({"right_j0": math.nan}, InvalidValueError),
        ({"right_j0": math.inf}, InvalidValueError),
        ({"right_j0": "fast"}, InvalidValueError),
        ({"right_j6": 5.0}, JointLimitError),
        ({"right_j1": -4.0}, JointLimitError),
    ],
)
def test_refusals_leave_the_state_unchanged(limb, sim, bad, err) -> None:
    sim.run_for(0.1)
    snap = snapshot(sim)
    with pytest.raises(err):
        limb.set_joint_positions(bad)
    with pytest.raises(err):
        limb.move_to_joint_positions(bad, timeout=1)
    assert unchanged(sim, snap)
    traj = MotionTrajectory(limb=limb)
    wp = MotionWaypoint(joint_angles={**limb.joint_angles(), **bad}, limb=limb)
    traj.append_waypoint(wp)
    result = traj.send_trajectory(timeout=5)
    assert not result and result.errorId == "INVALID_TRAJECTORY_MESSAGE" and result.message
    assert unchanged(sim, snap)


def test_unreachable_cartesian_pose_is_refused_before_moving(limb, sim) -> None:
    snap = snapshot(sim)
    wp = MotionWaypoint(limb=limb)
    wp.set_cartesian_pose({"position": [1.6, 0.0, 0.2], "orientation": [1, 0, 0, 0]})
    traj = MotionTrajectory(limb=limb)
    traj.append_waypoint(wp)
    result = traj.send_trajectory()
    assert not result and result.errorId == "CARTESIAN_INTERPOLATION_FAILED"
    assert "unreachable" in result.message
    assert unchanged(sim, snap)
    assert limb.ik_request({"position": [1.6, 0.0, 0.2], "orientation": [1, 0, 0, 0]}) is False


def test_joint_trajectory_result_is_truthy_with_error_id(limb, sim) -> None:
    opts = MotionWaypointOptions(max_joint_speed_ratio=1, max_joint_accel=0.5, joint_tolerances=[0.02] * 7)
    assert opts.max_joint_speed_ratio == 1.0 and opts.joint_tolerances == [0.02] * 7
    assert opts.max_joint_accel == pytest.approx([5, 4, 5, 5, 6, 6, 6])  # all seven scaled
    traj = MotionTrajectory(limb=limb)
    for q in (MOTION_DEFAULT, NEUTRAL):
        assert traj.append_waypoint(MotionWaypoint(joint_angles=list(q), options=opts, limb=limb))
    result = traj.send_trajectory(wait_for_result=True, timeout=30)
    assert result and result.result is True and result.errorId == "" and result.last_successful_waypoint == 1
    assert np.allclose(limb.joint_ordered_angles(), NEUTRAL, atol=0.02)
    assert traj.get_state() == "done"
    assert not MotionTrajectory(limb=limb).send_trajectory()  # no waypoints: a failed result, not None


def test_wait_timeout_then_stop(limb, sim) -> None:
    traj = MotionTrajectory(limb=limb)
    traj.append_waypoint(MotionWaypoint(joint_angles=[1.0, -0.9, 0, 1.8, 0, -0.9, 0], limb=limb))
    partial = traj.send_trajectory(timeout=0.2)
    assert not partial and partial.errorId == "TIMEOUT"
    assert MotionTrajectory(limb=limb).stop_trajectory(timeout=5)
    final = traj.wait_for_result(1)
    assert not final and final.errorId == "STOPPED"
    assert np.linalg.norm(limb.joint_velocities()["right_j0"]) < 0.05


def test_cartesian_trajectory_follows_a_straight_line(limb, sim) -> None:
    start = limb.endpoint_pose()
    goal = np.array(start["position"]) + [0.15, -0.1, -0.12]
    wp = MotionWaypoint(limb=limb, options=MotionWaypointOptions(max_joint_speed_ratio=0.5))
    wp.set_cartesian_pose({"position": goal, "orientation": start["orientation"]})
    traj = MotionTrajectory(limb=limb, trajectory_options=TrajectoryOptions("CARTESIAN"))
    traj.append_waypoint(wp)
    assert traj.send_trajectory(wait_for_result=False) is True
    p0 = np.array(start["position"])
    worst = 0.0
    while sim.motion.done is False:
        sim.step()
        p = np.array(limb.endpoint_pose()["position"])
        d = goal - p0
        off = (p - p0) - np.dot(p - p0, d) / np.dot(d, d) * d
        worst = max(worst, float(np.linalg.norm(off)))
    assert traj.wait_for_result(5)
    assert np.linalg.norm(np.array(limb.endpoint_pose()["position"]) - goal) < 3e-3
    assert worst < 0.01


def test_fk_and_ik_requests(limb) -> None:
    resp = limb.fk_request(dict(zip(limb.joint_names(), [0.0] * 7, strict=True)))
    assert resp.isValid == [True]
    assert np.allclose(resp.pose_stamp[0].pose.position, (1.0155, 0.1603, 0.3170), atol=1e-3)
    sol = limb.ik_request(resp.pose_stamp[0].pose)
    assert sol and set(sol) == set(limb.joint_names())
    back = limb.joint_angles_to_cartesian_pose(sol)
    assert np.allclose(back.position, resp.pose_stamp[0].pose.position, atol=1e-3)
    tip = limb.fk_request(limb.joint_angles(), end_point="utensil_tip").pose_stamp[0].pose.position
    assert tip.z == pytest.approx(limb.endpoint_pose()["position"].z - 0.15, abs=2e-3)
    assert limb.fk_request(limb.joint_angles(), end_point="left_hand") is False


def test_bad_option_values_are_refused() -> None:
    with pytest.raises(CommandRefused):
        MotionWaypointOptions(joint_tolerances=[0.1, 0.1])
    with pytest.raises(CommandRefused):
        MotionWaypointOptions(max_joint_accel="ludicrous")
    with pytest.raises(InvalidValueError):
        MotionWaypointOptions(max_joint_speed_ratio=math.nan)
    assert MotionWaypointOptions(max_joint_speed_ratio=7).max_joint_speed_ratio == 1.0


def test_a_stopped_motion_reports_the_waypoint_it_had_reached_when_stopped(limb, sim) -> None:
    """last_successful_waypoint was worked out at the time of the query: asked 10 s after a
    stop short of the first waypoint, it said 2 (the path's end) instead of -1."""
    t = MotionTrajectory(limb=limb)
    o = MotionWaypointOptions(max_joint_speed_ratio=0.3)
    for j0 in (0.3, 0.6, 0.9):
        t.append_waypoint(
            MotionWaypoint(joint_angles=[j0, -1.18, 0, 2.18, 0, 0.57, 3.3161], options=o, limb=limb)
        )
    t.send_trajectory(wait_for_result=False)
    sim.run_for(0.3)
    assert limb.joint_angle("right_j0") < 0.3
    MotionTrajectory(limb=limb).stop_trajectory()
    sim.run_for(10.0)
    r = t.wait_for_result()
    assert r.errorId == "STOPPED" and r.last_successful_waypoint == -1


def test_a_cartesian_waypoints_joint_bias_may_be_a_mapping(limb, sim) -> None:
    """A {name: rad} null-space bias became its names (list() of a dict) and the request was
    refused; a numpy array of angles raised numpy's truth-value error."""
    names = limb.joint_names()
    wp = MotionWaypoint(limb=limb)
    wp.set_cartesian_pose(limb.endpoint_pose(), joint_angles=dict(zip(names, NEUTRAL, strict=True)))
    assert wp.joint_angles == dict(zip(names, NEUTRAL, strict=True))
    t = MotionTrajectory(limb=limb)
    t.append_waypoint(wp)
    assert t.send_trajectory(timeout=10)
    assert MotionWaypoint(joint_angles=np.array(NEUTRAL), limb=limb).joint_angles == list(NEUTRAL)


def test_an_all_zero_quaternion_is_refused_not_a_crash(limb, sim) -> None:
    """(0, 0, 0, 0), a default geometry_msgs Quaternion, made IK raise LinAlgError."""
    snap = snapshot(sim)
    pose = {"position": limb.endpoint_pose()["position"], "orientation": (0.0, 0.0, 0.0, 0.0)}
    assert limb.ik_request(pose) is False
    wp = MotionWaypoint(limb=limb)
    wp.set_cartesian_pose(pose)
    t = MotionTrajectory(limb=limb)
    t.append_waypoint(wp)
    r = t.send_trajectory(timeout=5)
    assert not r and "all zero" in r.message
    assert unchanged(sim, snap)


def test_the_clients_speed_and_accel_survive_a_waypoints_own_options() -> None:
    """A waypoint with options of its own (corner_distance) dropped the call's speed_ratio and
    accel: the robot ran at the defaults, 7x faster than asked."""
    from services.robot_side.client import RobotClient

    client = object.__new__(RobotClient)
    sent: dict = {}
    client.call = lambda method, wait_s=None, **args: sent.update(args) or {"result": True}  # type: ignore[method-assign]
    client.send_trajectory(
        [{"joint_angles": list(NEUTRAL), "options": {"corner_distance": 0.05}}], speed_ratio=0.1, accel="slow"
    )
    opts = sent["trajectory"]["waypoints"][0]["options"]
    assert opts["max_joint_speed_ratio"] == 0.1 and opts["max_joint_accel"] == "slow"
    assert opts["corner_distance"] == 0.05
    client.send_trajectory([{"joint_angles": list(NEUTRAL), "options": {"max_joint_speed_ratio": 0.5}}])
    assert sent["trajectory"]["waypoints"][0]["options"]["max_joint_speed_ratio"] == 0.5  # its own wins


def test_a_target_inside_the_table_is_refused_before_moving(limb, sim) -> None:
    """IK put the fork 5 cm into the table and move_to_joint_positions pressed it into the board
    at ~3 kN until its timeout, has_collided() never True (the fork was left out)."""
    from services.robot_side.intera.errors import PlannedCollisionError

    below = {"position": [0.60, 0.30, sim.scene.table_top_z - 0.05], "orientation": [0.7071, 0.7071, 0, 0]}
    assert limb.ik_request(below, end_point="utensil_tip") is False
    sol = limb.ik_request(below, end_point="utensil_tip", allow_collision=True)
    assert isinstance(sol, dict)
    assert limb.fk_request(sol).inCollision == [True]
    assert limb.fk_request(limb.joint_angles()).inCollision == [False]
    snap = snapshot(sim)
    with pytest.raises(PlannedCollisionError, match="into the table or board"):
        limb.move_to_joint_positions(sol, timeout=2.0)
    traj = MotionTrajectory(limb=limb)
    traj.append_waypoint(MotionWaypoint(joint_angles=[sol[n] for n in limb.joint_names()], limb=limb))
    result = traj.send_trajectory(timeout=2.0)
    assert not result and result.errorId == "PLANNED_MOTION_COLLISION"
    assert unchanged(sim, snap) and not limb.has_collided()
    # the presets themselves keep clear of the table and the board
    assert limb.move_to_joint_positions(
        dict(zip(limb.joint_names(), MOTION_DEFAULT, strict=True)), timeout=10.0
    )


def test_move_to_joint_positions_returns_when_its_motion_is_stopped(limb) -> None:
    """It waited out its whole timeout after a stop (the arm would never arrive), then said
    'timeout'."""
    import threading
    import time

    from services.robot_side.intera import SawyerSim

    sim = SawyerSim(realtime=True)
    limb = Limb(sim)
    running = threading.Event()
    running.set()

    def drive() -> None:
        with sim.driving():
            while running.is_set():
                sim.step()

    driver = threading.Thread(target=drive, daemon=True)
    driver.start()
    out = {}

    def mover() -> None:
        t0 = time.monotonic()
        out["ok"] = limb.move_to_joint_positions({"right_j0": 1.5}, timeout=8.0)
        out["s"] = time.monotonic() - t0

    th = threading.Thread(target=mover)
    try:
        th.start()
        time.sleep(0.5)
        assert MotionTrajectory(limb=limb).stop_trajectory(timeout=2.0)
        th.join(5)
        assert out["ok"] is False and out["s"] < 2.0
    finally:
        running.clear()
        driver.join(2)
        sim.close()


def test_an_arm_resting_on_a_limit_can_start_from_its_measured_angles(limb, sim) -> None:
    """Resting on j5's limit the measured angle is ~3e-8 rad beyond it: a trajectory starting at
    joint_ordered_angles(), fk_request and an IK seed from it were refused as out of limits."""
    target = dict(zip(limb.joint_names(), NEUTRAL, strict=True))
    target["right_j5"] = float(sim.kin.upper[5])
    assert limb.move_to_joint_positions(target, timeout=15.0)
    here = limb.joint_ordered_angles()
    assert limb.fk_request(here)
    traj = MotionTrajectory(limb=limb)
    traj.append_waypoint(MotionWaypoint(joint_angles=here, limb=limb))
    traj.append_waypoint(MotionWaypoint(joint_angles=list(NEUTRAL), limb=limb))
    assert traj.send_trajectory(timeout=20.0)
    with pytest.raises(JointLimitError, match=r"0\.0100 rad outside"):
        limb.target_vector({"right_j5": float(sim.kin.upper[5]) + 0.01})


def test_a_cartesian_turn_about_the_tip_keeps_the_tip_in_place(limb, sim) -> None:
    """Samples were spaced by position change only: a 40 degree turn about the fork tip got
    none, and the tip swung 40 mm off its point."""
    from services.robot_side.kinematics import matrix_to_quat
    from services.robot_side.sim import FORK_TOOL

    tip = sim.kin.fk_matrix(sim.setpoint()[0], FORK_TOOL)
    p, a = tip[:3, 3].copy(), math.radians(40)
    rx = np.array([[1, 0, 0], [0, math.cos(a), -math.sin(a)], [0, math.sin(a), math.cos(a)]])
    traj = MotionTrajectory(limb=limb, trajectory_options=TrajectoryOptions("CARTESIAN"))
    wp = MotionWaypoint(limb=limb, active_endpoint="utensil_tip")
    wp.set_cartesian_pose({"position": list(p), "orientation": list(matrix_to_quat(rx @ tip[:3, :3]))})
    traj.append_waypoint(wp)
    dev: list[float] = []
    sim.add_step_hook(lambda: dev.append(float(np.linalg.norm(sim.tip_position() - p))))
    assert traj.send_trajectory(timeout=30)
    assert max(dev) < 3e-3


def test_a_cartesian_line_keeps_to_its_max_linear_speed(limb, sim) -> None:
    """max_linear_speed was stored and ignored: a 20 cm line at 0.05 m/s took 1.8 s, 0.15 m/s peak."""
    start = limb.endpoint_pose()
    goal = np.array(start["position"]) + [0.2, 0.0, 0.0]
    wp = MotionWaypoint(limb=limb, options=MotionWaypointOptions(max_linear_speed=0.05))
    wp.set_cartesian_pose({"position": goal, "orientation": start["orientation"]})
    traj = MotionTrajectory(limb=limb, trajectory_options=TrajectoryOptions("CARTESIAN"))
    traj.append_waypoint(wp)
    speeds: list[float] = []
    sim.add_step_hook(lambda: speeds.append(float(np.linalg.norm(sim.hand_pose()[2]))))
    result = traj.send_trajectory(timeout=30)
    assert result and result.trajectory_duration >= 0.2 / 0.05
    assert max(speeds) <= 0.05 * 1.05


def test_api_errors_say_what_was_wrong(sim) -> None:
    """fk_request said only 'invalid joint angles', ik_request with an unknown end point replied
    ok with False, and a list for a waypoint escaped as AttributeError."""
    import asyncio

    from services.robot_side.service import RobotApi, RobotRuntime
    from services.robot_side.settings import RobotSettings
    from shared.schemas import Request

    api = RobotApi(RobotRuntime(RobotSettings(realtime=False, camera_hz=0), "t", sim=sim))

    def call(method: str, **args) -> str:
        reply = asyncio.run(api.handle(Request(session="t", method=method, args=args)))
        assert not reply.ok
        return reply.error

    assert "right_j1 = 99.0000 rad is" in call("fk_request", joint_angles={"right_j1": 99.0})
    assert "unknown end point 'tool0'" in call(
        "fk_request", joint_angles={"right_j1": 0.0}, end_point="tool0"
    )
    pose = {"position": [0.5, 0.1, 0.2], "orientation": None}
    assert "unknown end point 'tool0'" in call("ik_request", pose=pose, end_point="tool0")
    assert "waypoints[0] must be a map" in call("send_trajectory", trajectory={"waypoints": [[0] * 7]})
    assert api.refused == 4


def test_a_fork_resting_on_the_board_can_be_lifted_away(limb, sim) -> None:
    """move_to_joint_positions counted the fork already touching the board as a collision on its
    first check and returned False while the arm went on to arrive."""
    from services.robot_side import interp

    sim.reset_sponge([0.95, -0.35, -0.145])  # out of the way
    down = {"position": [0.6, 0.0, sim.scene.board_top_z - 0.005], "orientation": [0.7071, 0.7071, 0, 0]}
    sol = limb.ik_request(down, end_point="utensil_tip", allow_collision=True)
    k = sim.kin
    q = np.array([sol[n] for n in limb.joint_names()])
    m = sim.execute(
        interp.plan(sim.setpoint()[0], [q], k.velocity * 0.3, k.accel, lower=k.lower, upper=k.upper)
    )
    sim.wait_until(lambda: m.done, 20)
    sim.run_for(1.0)
    assert sim.fork_on_fixed_scene()
    assert limb.move_to_neutral(timeout=15) is True


def test_allow_collision_and_in_collision_reach_the_api(sim) -> None:
    import asyncio

    from services.robot_side.service import RobotApi, RobotRuntime
    from services.robot_side.settings import RobotSettings
    from shared.schemas import Request

    api = RobotApi(RobotRuntime(RobotSettings(realtime=False, camera_hz=0), "t", sim=sim))

    def call(method: str, **args):
        reply = asyncio.run(api.handle(Request(session="t", method=method, args=args)))
        assert reply.ok, reply.error
        return reply.result

    below = {"position": [0.60, 0.30, sim.scene.table_top_z - 0.05], "orientation": [0.7071, 0.7071, 0, 0]}
    assert call("ik_request", pose=below, end_point="utensil_tip") is False
    sol = call("ik_request", pose=below, end_point="utensil_tip", allow_collision=True)
    assert isinstance(sol, dict)
    assert call("fk_request", joint_angles=sol)["inCollision"] is True
    assert (
        call("fk_request", joint_angles=dict(zip(sim.joint_names, NEUTRAL, strict=True)))["inCollision"]
        is False
    )


def test_a_waiting_call_does_not_step_the_sim_after_its_driver_left(sim) -> None:
    """Once the service's loop stopped driving the sim, a blocked API call stepped the arm on by
    itself until close()."""
    import threading

    def drive() -> None:
        with sim.driving():
            sim.step(10)

    t = threading.Thread(target=drive)
    t.start()
    t.join()
    before = sim.sim_time
    assert sim.wait_until(lambda: False, timeout=2.0) is False
    assert sim.sim_time == before
