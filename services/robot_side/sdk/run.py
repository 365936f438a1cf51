"""Run an Intera SDK script against the project's robot: the compatibility modules (rospy,
intera_interface, ... in services/robot_side/intera_compat/) first on the import path for the
script's run only, the script as `__main__`, the on_shutdown hooks at its end, and the robot's
final joint angles and endpoint pose written to `--state-json`.

    >>> from services.robot_side.sdk.run import run_script
    >>> run_script("/tmp/intera_scripts/go_to_joint_angles.py", ["-q", "0", "-0.9", "0", "1.8", "0", "-0.9", "0"], sim=True)
    0

The compat folder is not a package and is never on the path outside a run, so a real ROS
installation is never shadowed by it.
"""

from __future__ import annotations

import builtins
import contextlib
import json
import logging
import runpy
import signal
import sys
import threading
import time
import traceback
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from . import connection

log = logging.getLogger(__name__)

COMPAT_DIR = Path(__file__).resolve().parent.parent / "intera_compat"
#: The top-level names the compat folder provides (removed from sys.modules after a run).
COMPAT_MODULES = (
    "rospy",
    "intera_interface",
    "intera_motion_interface",
    "intera_core_msgs",
    "intera_motion_msgs",
    "motion_msgs",
    "geometry_msgs",
    "std_msgs",
    "sensor_msgs",
    "intera_examples",
    "dynamic_reconfigure",
    "PyKDL",
    "tf_conversions",
)


def parse_presses(specs: list[str]) -> list[tuple[str, float]]:
    """['right_button_ok@2', ...] -> [(name, seconds)]; ValueError naming a bad one."""
    out = []
    for spec in specs:
        name, _, at = spec.partition("@")
        try:
            t = float(at)
        except ValueError:
            raise ValueError(f"--press {spec!r}: expected NAME@SECONDS, e.g. right_button_ok@2") from None
        if not name or t < 0:
            raise ValueError(f"--press {spec!r}: expected NAME@SECONDS with SECONDS >= 0")
        out.append((name, t))
    return out


@contextlib.contextmanager
def compat_modules() -> Iterator[None]:
    """The compat folder first on sys.path, and Python 2 names the SDK's scripts still use
    (xrange, raw_input) as builtins, for the duration of the block only."""
    saved_path = list(sys.path)
    saved = {n: sys.modules[n] for n in list(sys.modules) if n.split(".")[0] in COMPAT_MODULES}
    for n in saved:
        del sys.modules[n]
    added = [n for n in ("xrange", "raw_input") if not hasattr(builtins, n)]
    builtins.xrange = range  # type: ignore[attr-defined]
    builtins.raw_input = input  # type: ignore[attr-defined]
    sys.path.insert(0, str(COMPAT_DIR))
    try:
        yield
    finally:
        sys.path[:] = saved_path
        for n in [n for n in sys.modules if n.split(".")[0] in COMPAT_MODULES]:
            del sys.modules[n]
        sys.modules.update(saved)
        for n in added:
            delattr(builtins, n)


def settle(robot: connection.Robot, limit_s: float = 5.0) -> None:
    """Let the arm and head come to rest (the last command still runs after a script returns:
    a playback's final set_joint_positions, a head turning back), up to `limit_s`."""
    end = robot.now() + limit_s
    last_pan = robot.call("head_pan")
    while robot.now() < end:
        robot.sleep(0.05)
        pan = robot.call("head_pan")
        moving = max(abs(v) for v in robot.call("joint_velocities").values()) > 2e-3
        if not moving and abs(pan - last_pan) < 1e-4:
            return
        last_pan = pan


def final_state(robot: connection.Robot) -> dict[str, Any]:
    """The joint angles, endpoint pose and head pan once the arm has come to rest."""
    settle(robot)
    angles = robot.call("joint_angles")
    pose = robot.call("endpoint_pose")
    return {
        "joint_angles": angles,
        "endpoint_pose": pose,
        "head_pan": robot.call("head_pan"),
        "clock": robot.now(),
    }


def run_script(
    script: str | Path,
    argv: list[str],
    *,
    sim: bool = True,
    realtime: bool = False,
    duration: float | None = None,
    state_json: str | Path | None = None,
    presses: list[tuple[str, float]] | None = None,
    session_id: str = "default",
    connect: list[str] | None = None,
) -> int:
    """Run `script` with `argv`; the exit status: 0, the script's sys.exit code, or 1 when it
    failed (its traceback printed) or does not exist."""
    path = Path(script)
    if not path.is_file():
        print(f"intera-run: no such script: {path}", file=sys.stderr)
        return 1
    robot: connection.Robot
    if sim:
        robot = connection.LocalRobot(realtime=realtime)
    else:
        robot = connection.RemoteRobot(session_id, connect or ["tcp/127.0.0.1:7447"])
    robot.presses = sorted(presses or [], key=lambda p: p[1])  # type: ignore[attr-defined]
    connection.set_current(robot)
    status = 0
    start = robot.now()
    old_argv = sys.argv
    interrupted = threading.Event()

    def on_sigint(signum: int, frame: Any) -> None:
        # Ctrl-C: shut the node down as rospy does (loops see is_shutdown(), sleeps raise)
        if interrupted.is_set():
            raise KeyboardInterrupt
        interrupted.set()
        robot.shutdown.set()

    old_handler = None
    if threading.current_thread() is threading.main_thread():
        old_handler = signal.signal(signal.SIGINT, on_sigint)
    try:
        with compat_modules():
            import rospy  # the compat module (services.robot_side.sdk.ros)

            rospy._reset(None if duration is None else start + duration)
            sys.argv = [str(path), *argv]
            wall = time.monotonic()
            try:
                runpy.run_path(str(path), run_name="__main__")
            except SystemExit as exc:
                code = exc.code
                status = code if isinstance(code, int) else (0 if code is None else 1)
                if code not in (None, 0) and not isinstance(code, int):
                    print(code, file=sys.stderr)
            except rospy.ROSInterruptException:
                print("[intera-run] the script was stopped (shutdown during a sleep)", flush=True)
            except KeyboardInterrupt:
                print("[intera-run] interrupted", flush=True)
                status = 130
            except BaseException:
                traceback.print_exc()
                status = 1
            finally:
                rospy.run_shutdown_hooks()
                print(
                    f"[intera-run] {path.name} ended with status {status} after {robot.now() - start:.2f} s of "
                    f"{'sim' if robot.is_sim else 'robot'} time ({time.monotonic() - wall:.2f} s wall)",
                    flush=True,
                )
            if state_json is not None:
                try:
                    state = final_state(robot)
                except Exception as exc:  # the script's status stands; say why there is no state
                    print(f"intera-run: could not read the robot's final state: {exc!r}", file=sys.stderr)
                    state = {"error": repr(exc)}
                    status = status or 1
                state["status"] = status
                Path(state_json).write_text(json.dumps(state, indent=2) + "\n")
    finally:
        sys.argv = old_argv
        if old_handler is not None:
            signal.signal(signal.SIGINT, old_handler)
        connection.set_current(None)
        robot.close()
    return status
