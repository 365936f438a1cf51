"""`teleop robot`: the simulated Sawyer executor service."""

from __future__ import annotations

import argparse

from services.robot_side.settings import RobotSettings
from shared.settings import NetworkSettings, add_settings_command, load_settings


def _cmd(args: argparse.Namespace) -> int:
    from services.robot_side.service import run_robot
    from shared.service import run_service

    net = load_settings(NetworkSettings, args)
    s = load_settings(RobotSettings, args)
    # Two robots on one session would both execute every command, and their states would
    # interleave on robot/state: the second one is refused (exit 2).
    return run_service(
        "robot",
        net,
        lambda ctx: run_robot(ctx, s),
        duplicates="refuse",
        duplicates_why="two would both act on every command",
    )


DESCRIPTION = """The robot side: a simulated Sawyer (PyBullet, no display) that executes the recognizer's
ActionCommands as preset trajectories, publishes RobotState (50 Hz) and its camera (10 Hz JPEG),
and serves an Intera-style request/reply API on robot/api.

    teleop robot
    teleop robot --no-realtime --camera-hz 0     # as fast as possible, no camera
    python -m services.robot_side --watchdog-s 2"""


def register(sub: argparse._SubParsersAction) -> None:
    from services.robot_side import intera_run

    add_settings_command(
        sub,
        "robot",
        "run the simulated Sawyer executor service",
        DESCRIPTION,
        [(RobotSettings, "robot settings"), (NetworkSettings, "network settings")],
        _cmd,
    )
    intera_run.register(sub)
