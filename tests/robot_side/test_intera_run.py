"""`teleop intera-run`: SDK-style scripts (our own, calling what the Intera SDK's examples call)
run against the simulated Sawyer in-process (--sim) and over Zenoh against the robot service."""

from __future__ import annotations

import json
import math
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from services.robot_side.kinematics import NEUTRAL, default_kinematics
from services.robot_side.sdk.run import COMPAT_DIR, parse_presses, run_script

HEADER = "import json, sys, rospy, intera_interface\n"


def _script(tmp_path: Path, body: str, name: str = "script.py") -> Path:
    p = tmp_path / name
    p.write_text(HEADER + textwrap.dedent(body))
    return p


def _run(tmp_path: Path, body: str, *argv: str, **kw) -> tuple[int, dict]:
    state = tmp_path / "state.json"
    status = run_script(_script(tmp_path, body), list(argv), sim=True, state_json=state, **kw)
    return status, json.loads(state.read_text())


def _angles(state: dict) -> np.ndarray:
    return np.array([state["joint_angles"][f"right_j{i}"] for i in range(7)])


def test_a_joint_trajectory_built_from_messages_ends_at_its_target(tmp_path) -> None:
    body = """
    from intera_motion_interface import MotionTrajectory, MotionWaypoint, MotionWaypointOptions
    rospy.init_node("t")
    limb = intera_interface.Limb()
    traj = MotionTrajectory(limb=limb)
    opts = MotionWaypointOptions(max_joint_speed_ratio=0.8, max_joint_accel=0.5)
    wpt = MotionWaypoint(options=opts.to_msg(), limb=limb)
    wpt.set_joint_angles(joint_angles=limb.joint_ordered_angles())
    traj.append_waypoint(wpt.to_msg())
    wpt.set_joint_angles(joint_angles=[float(a) for a in sys.argv[1:]])
    traj.append_waypoint(wpt.to_msg())
    traj.to_yaml_file(sys.argv[0] + ".yaml")
    again = MotionTrajectory(limb=limb)
    assert again.load_yaml_file(sys.argv[0] + ".yaml")
    result = again.send_trajectory(timeout=30)
    assert result.result, result.errorId
    """
    target = [0.3, -0.8, 0.1, 1.7, -0.2, -0.7, 0.4]
    status, state = _run(tmp_path, body, *map(str, target))
    assert status == 0
    assert np.abs(_angles(state) - target).max() < 0.01


def test_a_yaml_trajectory_with_a_field_the_message_lacks_is_not_loaded(tmp_path) -> None:
    (tmp_path / "bad.yaml").write_text("label: x\nwaypoints: []\nspeed: 3\n")
    body = """
    from intera_motion_interface import MotionTrajectory
    ok = MotionTrajectory().load_yaml_file(sys.argv[1])
    json.dump({"ok": ok}, open(sys.argv[2], "w"))
    """
    out = tmp_path / "out.json"
    status, _ = _run(tmp_path, body, str(tmp_path / "bad.yaml"), str(out))
    assert status == 0 and json.loads(out.read_text()) == {"ok": False}


def test_a_cartesian_pose_from_a_mutable_tip_state_is_reached(tmp_path) -> None:
    body = """
    from geometry_msgs.msg import PoseStamped
    from intera_motion_interface import MotionTrajectory, MotionWaypoint, MotionWaypointOptions
    from intera_motion_msgs.msg import TrajectoryOptions
    limb = intera_interface.Limb()
    topts = TrajectoryOptions()
    topts.interpolation_type = TrajectoryOptions.CARTESIAN
    traj = MotionTrajectory(trajectory_options=topts, limb=limb)
    wpt = MotionWaypoint(options=MotionWaypointOptions(max_joint_speed_ratio=1.0).to_msg(), limb=limb)
    pose = limb.tip_state("right_hand").pose
    pose.position.x, pose.position.y, pose.position.z = 0.5, -0.2, 0.25
    pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = 0.0, 1.0, 0.0, 0.0
    ps = PoseStamped()
    ps.pose = pose
    wpt.set_cartesian_pose(ps, "right_hand", limb.joint_ordered_angles())
    assert "position" in wpt.to_string()
    traj.append_waypoint(wpt.to_msg())
    assert traj.send_trajectory().result
    """
    status, state = _run(tmp_path, body)
    assert status == 0
    p, q = np.array(state["endpoint_pose"]["position"]), np.array(state["endpoint_pose"]["orientation"])
    assert np.linalg.norm(p - [0.5, -0.2, 0.25]) < 0.005
    assert abs(abs(q[1]) - 1.0) < 1e-3


def test_a_cartesian_line_stays_straight_and_fast_under_reorientation(limb, sim) -> None:
    """The tip strayed 89-102 mm from the line with a large re-orientation and ran at 0.06-0.26
    m/s; it stays within 5 mm and reaches the peak speed the Cartesian limits allow."""
    from services.robot_side.intera import MotionTrajectory, MotionWaypoint, MotionWaypointOptions
    from services.robot_side.intera.cartesian import cartesian_bound
    from services.robot_side.intera.motion import TrajectoryOptions

    p0 = sim.hand_pose()[0].copy()
    goal = np.array([0.5, -0.2, 0.25])
    opts = MotionWaypointOptions(max_linear_speed=0.6, max_joint_speed_ratio=1.0)
    wp = MotionWaypoint(limb=limb, options=opts)
    wp.set_cartesian_pose({"position": list(goal), "orientation": [0, 1, 0, 0]}, "right_hand", list(NEUTRAL))
    traj = MotionTrajectory(limb=limb, trajectory_options=TrajectoryOptions("CARTESIAN"))
    traj.append_waypoint(wp)
    path, speed = [], []
    sim.add_step_hook(
        lambda: (path.append(sim.hand_pose()[0].copy()), speed.append(np.linalg.norm(sim.hand_pose()[2])))
    )
    result = traj.send_trajectory(timeout=30)
    assert result
    line = (goal - p0) / np.linalg.norm(goal - p0)
    deviation = max(float(np.linalg.norm(np.cross(p - p0, line))) for p in path)
    assert deviation < 0.005
    q0 = sim.kin.fk(NEUTRAL).orientation
    angle = 2 * math.acos(min(1.0, abs(float(np.dot(q0, [0, 1, 0, 0])))))
    duration, allowed = cartesian_bound(float(np.linalg.norm(goal - p0)), angle, opts)
    assert 0.8 * allowed <= max(speed) <= 0.6 * 1.05
    assert 0.999 * duration <= result.trajectory_duration < 1.3 * duration


def test_the_ik_null_space_goal_pulls_only_the_joints_it_names() -> None:
    """A goal for j1 alone pulled all seven towards the neutral pose; masked, the joints it does
    not name get no pull: a mask of zeros is the same as no pull at all."""
    kin = default_kinematics()
    target = kin.fk(np.array([0.4, -0.6, 0.2, 1.6, 0.1, -0.8, 0.3]))
    seed = np.array([0.7, 0.4, -1.7, 1.4, -1.1, -1.6, -0.4])
    far = np.array([-1.0, 0.5, 1.0, 0.5, 1.0, 1.0, -2.0])
    masked = kin.ik(
        target.position, target.orientation, seed=seed, rest=far, rest_mask=np.zeros(7), nullspace_gain=0.2
    )
    none = kin.ik(target.position, target.orientation, seed=seed, rest=far, nullspace_gain=0.0)
    pulled = kin.ik(target.position, target.orientation, seed=seed, rest=far, nullspace_gain=0.2)
    assert np.allclose(masked, none, atol=1e-6)
    assert not np.allclose(pulled, none, atol=1e-3)


def test_ik_and_fk_services_answer_as_the_sdk_messages_say(tmp_path) -> None:
    body = """
    from geometry_msgs.msg import Point, Pose, PoseStamped, Quaternion
    from std_msgs.msg import Header
    from sensor_msgs.msg import JointState
    from intera_core_msgs.srv import SolvePositionIK, SolvePositionIKRequest, SolvePositionFK, SolvePositionFKRequest
    ns = "ExternalTools/right/PositionKinematicsNode/"
    rospy.wait_for_service(ns + "IKService", 5.0)
    ik = rospy.ServiceProxy(ns + "IKService", SolvePositionIK)
    req = SolvePositionIKRequest()
    req.pose_stamp.append(PoseStamped(header=Header(stamp=rospy.Time.now(), frame_id="base"),
        pose=Pose(position=Point(x=0.45, y=0.16, z=0.22), orientation=Quaternion(x=0.704, y=0.710, z=0.0024, w=0.0019))))
    req.tip_names.append("right_hand")
    req.seed_mode = req.SEED_USER
    req.seed_angles.append(JointState(name=["right_j%d" % i for i in range(7)], position=[0.7, 0.4, -1.7, 1.4, -1.1, -1.6, -0.4]))
    resp = ik(req)
    fk = rospy.ServiceProxy(ns + "FKService", SolvePositionFK)
    freq = SolvePositionFKRequest()
    freq.configuration.append(resp.joints[0])
    freq.tip_names.append("right_hand")
    fresp = fk(freq)
    p = fresp.pose_stamp[0].pose.position
    try:
        rospy.ServiceProxy("no/such/service", SolvePositionIK)(req)
        other = "answered"
    except rospy.ServiceException as exc:
        other = str(exc)
    json.dump({"type": resp.result_type[0], "p": [p.x, p.y, p.z], "valid": fresp.isValid[0],
               "text": str(fresp), "other": other}, open(sys.argv[1], "w"))
    """
    out = tmp_path / "out.json"
    status, _ = _run(tmp_path, body, str(out))
    r = json.loads(out.read_text())
    assert status == 0 and r["type"] == 1 and r["valid"]
    assert np.linalg.norm(np.array(r["p"]) - [0.45, 0.16, 0.22]) < 2e-3
    assert "pose_stamp:" in r["text"] and "isValid: [True]" in r["text"]
    assert "has only" in r["other"]


def test_velocity_then_torque_mode_and_back_to_position(tmp_path) -> None:
    body = """
    limb = intera_interface.Limb("right")
    rate = rospy.Rate(200)
    start = rospy.get_time()
    while rospy.get_time() - start < 1.0:
        limb.set_joint_velocities({"right_j0": 0.3, "right_j6": -0.5})
        rate.sleep()
    moved = limb.joint_angle("right_j0")
    limb.exit_control_mode()
    rospy.sleep(1.0)
    limb.set_command_timeout(0.05)
    hold = limb.joint_angles()
    for _ in range(100):
        limb.set_joint_torques({n: 5.0 * (hold[n] - a) for n, a in limb.joint_angles().items()})
        rate.sleep()
    drift = max(abs(hold[n] - a) for n, a in limb.joint_angles().items())
    limb.exit_control_mode()
    json.dump({"moved": moved, "drift": drift}, open(sys.argv[1], "w"))
    limb.move_to_neutral()
    """
    out = tmp_path / "out.json"
    status, state = _run(tmp_path, body, str(out))
    r = json.loads(out.read_text())
    assert status == 0
    assert r["moved"] == pytest.approx(0.3, abs=0.03)  # 1 s at 0.3 rad/s
    assert r["drift"] < 0.02
    assert np.abs(_angles(state) - NEUTRAL).max() < 0.01


def test_stand_ins_say_once_what_the_sim_lacks_and_the_head_turns(tmp_path, capsys) -> None:
    body = """
    for _ in range(2):
        intera_interface.Lights().set_light_state("head_green_light", True)
        intera_interface.Cuff().upper_button()
    try:
        intera_interface.Gripper("right_gripper")
    except Exception as exc:
        print("gripper:", exc)
    nav = intera_interface.Navigator()
    presses = []
    nav.register_callback(lambda v: presses.append(v), "right_button_ok")
    intera_interface.Head().set_pan(-1.0, speed=0.5, timeout=10)
    rospy.sleep(1.5)
    print("presses", presses)
    """
    status, state = _run(tmp_path, body, presses=parse_presses(["right_button_ok@0.5"]))
    out = capsys.readouterr().out
    assert status == 0
    assert out.count("has no lights") == 1 and out.count("has no cuff") == 1
    assert "gripper: the simulated Sawyer has no gripper" in out
    assert "presses [1, 0]" in out
    assert state["head_pan"] == pytest.approx(-1.0, abs=0.14)


def test_an_unsafe_request_is_refused_before_the_arm_moves(tmp_path) -> None:
    body = """
    from intera_motion_interface import MotionTrajectory, MotionWaypoint
    limb = intera_interface.Limb()
    traj = MotionTrajectory(limb=limb)
    wpt = MotionWaypoint(limb=limb)
    wpt.set_joint_angles([0.0, -1.18, 0.0, 2.18, 0.0, 0.57, 9.0])
    traj.append_waypoint(wpt)
    r = traj.send_trajectory()
    json.dump({"result": r.result, "errorId": r.errorId}, open(sys.argv[1], "w"))
    """
    out = tmp_path / "out.json"
    status, state = _run(tmp_path, body, str(out))
    assert status == 0
    assert json.loads(out.read_text()) == {"result": False, "errorId": "INVALID_TRAJECTORY_MESSAGE"}
    assert np.abs(_angles(state) - NEUTRAL).max() < 1e-3


def test_duration_ends_a_loop_and_hooks_run(tmp_path, capsys) -> None:
    body = """
    rospy.on_shutdown(lambda: print("hook ran at", round(rospy.get_time(), 2)))
    while not rospy.is_shutdown():
        rospy.sleep(0.1)
    """
    status, state = _run(tmp_path, body, duration=1.0)
    assert status == 0 and state["clock"] == pytest.approx(1.0, abs=0.1)  # + the settle check
    assert "hook ran at 1.0" in capsys.readouterr().out


def test_a_failing_or_missing_script_exits_1_and_the_compat_modules_leave_no_trace(tmp_path, capsys) -> None:
    assert run_script(tmp_path / "nope.py", [], sim=True) == 1
    assert "no such script" in capsys.readouterr().err
    assert run_script(_script(tmp_path, "raise RuntimeError('boom here')\n"), [], sim=True) == 1
    err = capsys.readouterr().err
    assert "Traceback" in err and "boom here" in err
    assert run_script(_script(tmp_path, "sys.exit(3)\n"), [], sim=True) == 3
    assert str(COMPAT_DIR) not in sys.path and "rospy" not in sys.modules
    with pytest.raises(ModuleNotFoundError):
        import rospy  # noqa: F401


@pytest.mark.parametrize(
    "kw,kind",
    [
        ({}, "position"),
        ({"max_impedance": [True, True, False, True, True, True], "K_impedance": [0.0] * 6}, "hold"),
        ({"max_impedance": [True, True, False, True, True, True], "K_impedance": [500.0] * 6}, "refuse"),
        ({"interaction_control_mode": [1, 1, 2, 1, 1, 1]}, "refuse"),
    ],
)
def test_interaction_options_are_judged_for_what_the_sim_can_do(kw, kind) -> None:
    from services.robot_side.sdk.interaction import judge
    from services.robot_side.sdk.messages import InteractionControlCommand

    cmd = InteractionControlCommand(
        K_impedance=[1300.0] * 3 + [30.0] * 3, max_impedance=[True] * 6, interaction_control_mode=[1] * 6
    )
    for k, v in kw.items():
        setattr(cmd, k, v)
    assert judge(cmd)[0] == kind


def test_messages_are_mutable_with_defaults_and_round_trip_as_dicts() -> None:
    from services.robot_side.sdk import messages as m

    t = m.Trajectory(label="x")
    t.waypoints.append(m.Waypoint(joint_positions=[0.1] * 7))
    t.waypoints[0].pose.pose.position.x = 0.5
    again = m.dict_to_message(m.Trajectory, m.message_to_dict(t))
    assert again == t and again.waypoints[0].pose.pose.position.x == 0.5
    assert m.Pose() == m.Pose() and m.Pose().position is not m.Pose().position
    with pytest.raises(AttributeError, match="no field"):
        m.Point(q=1)


def test_intera_run_is_a_teleop_subcommand() -> None:
    from services.cli import build_parser

    args = build_parser().parse_args(["intera-run", "--sim", "--duration", "2", "s.py", "-q", "0", "--x"])
    assert args.script == "s.py" and args.script_args == ["-q", "0", "--x"]


@pytest.mark.slow
def test_the_same_script_over_zenoh_ends_where_it_does_in_the_sim(router, tmp_path) -> None:
    from tests.helpers import spawn, stop_proc, wait_for_line

    body = """
    from intera_motion_interface import MotionTrajectory, MotionWaypoint, MotionWaypointOptions
    limb = intera_interface.Limb()
    traj = MotionTrajectory(limb=limb)
    wpt = MotionWaypoint(options=MotionWaypointOptions(max_joint_speed_ratio=1.0).to_msg(), limb=limb)
    wpt.set_joint_angles([0.3, -1.0, 0.1, 1.9, -0.1, 0.4, 3.0])
    traj.append_waypoint(wpt.to_msg())
    assert traj.send_trajectory(timeout=30).result
    limb.set_joint_velocities({"right_j6": 0.3})
    rospy.sleep(0.3)
    limb.exit_control_mode()
    limb.move_to_joint_positions({"right_j6": 3.0})
    """
    status_sim, sim_state = _run(tmp_path, body)
    proc = spawn(
        ["-m", "services.robot_side", "--connect", router.endpoint, "--session-id", "ir", "--camera-hz", "0"]
    )
    try:
        wait_for_line(proc, "robot ready", timeout=60)
        state = tmp_path / "remote.json"
        status = run_script(
            _script(tmp_path, body, "remote.py"),
            [],
            sim=False,
            state_json=state,
            session_id="ir",
            connect=[router.endpoint],
        )
    finally:
        stop_proc(proc)
    remote = json.loads(state.read_text())
    assert status == status_sim == 0
    assert np.abs(_angles(remote) - _angles(sim_state)).max() < 0.01
    assert np.abs(_angles(remote) - [0.3, -1.0, 0.1, 1.9, -0.1, 0.4, 3.0]).max() < 0.01
