"""The robot service as a real process on loopback: the request/reply API from another process,
commands in, RobotState (50 Hz) and camera frames out, watchdog on silence."""

from __future__ import annotations

import asyncio
import time

import cv2
import numpy as np
import pytest

from services.robot_side.client import RemoteError, RobotClient
from shared import keys
from shared.schemas import ActionCommand, CameraFrame, RobotState
from shared.settings import NetworkSettings
from shared.transport import open_transport
from tests.helpers import RouterProc, spawn, stop_proc, wait_for_line

pytestmark = pytest.mark.slow
SESSION = "rt"


@pytest.fixture
def robot(router: RouterProc):
    proc = spawn(["-m", "services.robot_side", "--connect", router.endpoint, "--session-id", SESSION])
    try:
        wait_for_line(proc, "robot ready", timeout=60)
        yield proc
    finally:
        stop_proc(proc)


def test_request_reply_api_from_another_process(router: RouterProc, robot) -> None:
    with RobotClient(SESSION, router.endpoint) as c:
        assert c.joint_names() == [f"right_j{i}" for i in range(7)]
        assert np.allclose(c.endpoint_pose()["position"], (0.4496, 0.1603, 0.2158), atol=2e-3)
        assert c.set_joint_position_speed(1) == 1.0
        assert c.move_to_joint_positions({"right_j0": 0.3}, timeout=10) is True
        assert c.joint_angle("right_j0") == pytest.approx(0.3, abs=0.01)
        result = c.send_trajectory(
            [{"joint_angles": [0, -0.9, 0, 1.8, 0, -0.9, 0]}], speed_ratio=1.0, timeout=20
        )
        assert result and result.errorId == ""
        refused = c.send_trajectory([{"joint_angles": [0, -0.9, 0, 1.8, 0, -0.9, 9.0]}])
        assert not refused and refused.errorId == "INVALID_TRAJECTORY_MESSAGE"
        with pytest.raises(RemoteError, match="unknown joint"):
            c.move_to_joint_positions({"right_j9": 0.1})
        sol = c.ik_request(c.endpoint_pose())
        assert sol and set(sol) == set(c.joint_names())
        assert np.allclose(c.fk_request(sol)["position"], c.endpoint_pose()["position"], atol=2e-3)
        st = c.state()
        assert st["mode"] in ("idle", "executing") and st["joint_names"][0] == "right_j0"
        # a bad sponge position is refused before the sim sees it (a NaN one used to make every
        # later RobotState invalid); the service keeps answering and publishing
        for bad, why in (
            ([float("nan")] * 3, "finite"),
            ([0.6, 0.1], "3 numbers"),
            ([9, 0, 0], "from the robot"),
        ):
            with pytest.raises(RemoteError, match=why):
                c.reset_sponge(bad)
        assert c.reset_sponge([0.62, 0.12, -0.14]) is True
        t1 = c.state()["time"]
        time.sleep(0.2)
        assert c.state()["time"] > t1  # states still being published


async def test_commands_state_camera_and_watchdog(router: RouterProc, robot) -> None:
    net = NetworkSettings(connect=[router.endpoint], session_id=SESSION)
    async with open_transport(net, "recognizer") as t:
        states = t.subscribe(keys.STATE, RobotState, policy="latest", maxsize=1000)
        frames = t.subscribe(keys.CAMERA, CameraFrame, policy="latest", maxsize=100)
        pub = t.publisher(keys.COMMAND, reliable=True)
        await states.get(timeout=10)  # the robot is reachable: our declarations have propagated
        await asyncio.sleep(0.3)
        states.drain()
        epoch = int(time.time() * 1000)
        t_start = time.monotonic()
        for i in range(20):  # 2 s of "stab" at 10 Hz
            pub.put(
                ActionCommand(
                    session=SESSION, command_id=i, action="stab", issued_time=time.time(), epoch=epoch
                )
            )
            await asyncio.sleep(0.1)
        got = states.drain()
        elapsed = time.monotonic() - t_start
        assert got[-1].executing == "stab" and got[-1].mode == "executing"
        c = got[-1].counters
        assert got[-1].last_command_id == 19
        # every command is applied, except one the loaded machine delivered past its 0.5 s TTL
        assert c["applied"] + c.get("stale", 0) == 20 and c["applied"] >= 18, c
        assert 20 <= len(got) / elapsed <= 70  # ~50 Hz; the lower bound leaves room for a loaded CI machine
        cams = frames.drain()
        assert len(cams) >= 10
        img = cv2.imdecode(np.frombuffer(cams[-1].data, np.uint8), cv2.IMREAD_COLOR)
        assert img.shape == (240, 320, 3) and img.std() > 5
        await asyncio.sleep(1.6)  # silence > watchdog_s
        last = states.drain()[-1]
        assert last.mode == "watchdog" and last.counters["watchdog"] == 1


def test_a_motion_is_not_resent_to_a_restarted_robot(router: RouterProc) -> None:
    """The robot died during move_to_joint_positions: the client took the empty reply for "not
    discovered yet", asked again, and a robot started meanwhile moved and answered True."""
    import threading

    from services.robot_side.client import RobotLostError

    args = ["-m", "services.robot_side", "--connect", router.endpoint, "--session-id", "lost"]
    env = {"TELEOP_ROBOT_CAMERA_HZ": "0"}
    first = spawn(args, env=env)
    second = None
    try:
        wait_for_line(first, "robot ready", timeout=60)
        with RobotClient("lost", router.endpoint) as c:
            assert c.joint_names()  # discovered
            out: dict[str, object] = {}

            def move() -> None:
                try:
                    out["result"] = c.move_to_joint_positions({"right_j0": 1.0}, timeout=12, threshold=0.02)
                except Exception as exc:  # noqa: BLE001 - the outcome under test
                    out["error"] = exc

            mover = threading.Thread(target=move)
            mover.start()
            time.sleep(1.5)
            first.kill()
            first.wait(5)
            second = spawn(args, env=env)
            wait_for_line(second, "robot ready", timeout=60)
            mover.join(30)
            assert isinstance(out.get("error"), RobotLostError), out
            assert abs(c.joint_angle("right_j0")) < 0.05  # the new robot never moved
    finally:
        stop_proc(first)
        if second is not None:
            stop_proc(second)
