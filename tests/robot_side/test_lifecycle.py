"""The robot service at the edges of its life: a motion cut short by the service stopping, a
reader that closed stdout, a second robot on the same session."""

from __future__ import annotations

import signal
import subprocess
import threading
import time

import pytest

from services.robot_side.intera import Limb, MotionTrajectory, MotionWaypoint, MotionWaypointOptions
from tests.helpers import PY, ROOT, RouterProc, output_of, spawn, stop_proc, wait_for_line


def test_a_motion_cut_short_by_the_service_stopping_says_so(sim) -> None:
    """A 30 s send_trajectory(timeout=30) when the robot service stopped after 1 s answered the
    API client TIMEOUT "still moving": its timeout had not passed, and nothing moves any more."""
    limb = Limb(sim)
    traj = MotionTrajectory(limb=limb)
    slow = MotionWaypointOptions(max_joint_speed_ratio=0.05)
    traj.append_waypoint(
        MotionWaypoint(joint_angles=[1.5, -0.9, 0, 1.8, 0, -0.9, 0], options=slow, limb=limb)
    )
    assert traj.send_trajectory(wait_for_result=False) is True
    assert traj._motion.trajectory.duration > 20

    def service_loop() -> None:  # what RobotRuntime.run does, stopped after 0.2 s of sim time
        with sim.driving():
            sim.run_for(0.2)

    loop = threading.Thread(target=service_loop)
    loop.start()
    t0 = time.monotonic()
    result = traj.wait_for_result(timeout=30)
    loop.join(5)
    assert time.monotonic() - t0 < 5
    assert not result and result.errorId == "STOPPED", result
    assert "robot service is stopping" in result.message
    assert result.last_successful_waypoint == -1


def _robot(router: RouterProc, session: str, **kw) -> subprocess.Popen:
    args = ["-m", "services.robot_side", "--connect", router.endpoint, "--session-id", session]
    return spawn(args, env={"TELEOP_ROBOT_CAMERA_HZ": "0"}, **kw)


@pytest.mark.slow
def test_a_closed_stdout_neither_fails_the_robot_nor_skips_its_clean_up(router: RouterProc) -> None:
    """`teleop robot | true`: the ready line raised BrokenPipeError before the try/finally, so
    the robot exited "robot failed" (rc 1) while its sim thread kept publishing into the
    closing transport ("publishing state/camera failed ... Undeclared publisher")."""
    proc = subprocess.Popen(
        [PY, "-m", "services.robot_side", "--connect", router.endpoint, "--session-id", "pipe"],
        cwd=ROOT,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None and proc.stderr is not None
    proc.stdout.close()  # the reader went away before the robot said it was ready
    log: list[str] = []
    reader = threading.Thread(target=lambda: log.extend(proc.stderr), daemon=True)  # type: ignore[union-attr]
    reader.start()
    try:
        deadline = time.monotonic() + 60
        while not any("robot ready:" in line for line in log) and proc.poll() is None:
            assert time.monotonic() < deadline, log[-20:]
            time.sleep(0.1)
        time.sleep(1.0)
        assert proc.poll() is None, "".join(log[-20:])  # still serving
        proc.send_signal(signal.SIGINT)
        assert proc.wait(5) == 0
        reader.join(5)
        text = "".join(log)
        assert "robot failed" not in text and "Traceback" not in text, text[-3000:]
        assert "publishing state/camera failed" not in text
    finally:
        stop_proc(proc)


@pytest.mark.slow
def test_a_second_robot_on_the_session_is_refused(router: RouterProc) -> None:
    """Two robots on one session both executed every command and both arms moved."""
    first = _robot(router, "two")
    second = None
    try:
        wait_for_line(first, "robot ready", timeout=60)
        second = _robot(router, "two")
        line = wait_for_line(second, "another robot is already alive on session 'two'", timeout=60)
        assert "--session-id" in line
        assert second.wait(10) == 2
        assert "robot ready" not in output_of(second)
        assert first.poll() is None
    finally:
        stop_proc(first)
        if second is not None:
            stop_proc(second)


def test_an_api_stop_cut_short_by_the_service_stopping_says_so() -> None:
    """stop_trajectory over the API during a commanded action, and the robot service stops
    before the arm is at rest: the reply said TIMEOUT 'not at rest after 5 s' at once."""
    import asyncio
    import functools

    import numpy as np

    from services.robot_side.service import RobotApi, RobotRuntime
    from services.robot_side.settings import RobotSettings
    from services.robot_side.sim import SawyerSim
    from shared.schemas import ActionCommand, Request

    sim = SawyerSim(realtime=True)
    t0 = time.time()
    rt = RobotRuntime(
        RobotSettings(realtime=True, camera_hz=0), "t", clock=lambda: t0 + sim.sim_time, sim=sim
    )
    api = RobotApi(rt)
    loop = threading.Thread(target=rt.run, daemon=True)
    loop.start()
    try:
        for i in range(40):  # the recognizer commands cut until the arm is well under way
            c = ActionCommand(
                session="t", command_id=i, action="cut", issued_time=rt.executor.clock(), epoch=1
            )
            rt.post(functools.partial(rt.executor.on_command, c))
            time.sleep(0.05)
            if rt.executor.busy() and float(np.max(np.abs(sim.joint_state().velocities))) > 0.2:
                break
        assert rt.executor.busy()

        def stop_the_service_once_latched() -> None:
            deadline = time.monotonic() + 5
            while not rt.executor.operator_stopped and time.monotonic() < deadline:
                time.sleep(0.001)
            rt.stop()

        stopper = threading.Thread(target=stop_the_service_once_latched)
        stopper.start()
        reply = asyncio.run(api.handle(Request(session="t", method="stop_trajectory")))
        stopper.join(5)
        assert reply.ok and reply.result["errorId"] == "STOPPED", reply.result
        assert "robot service is stopping" in reply.result["message"]
    finally:
        rt.stop()
        loop.join(3)
        rt.close()
