"""`teleop intera-run SCRIPT.py [ARGS...]`: run an Intera SDK script (rospy, intera_interface,
intera_motion_interface ...) unmodified against the project's robot.

    teleop intera-run go_to_joint_angles.py -q 0 -0.9 0 1.8 0 -0.9 0        # the running robot service
    teleop intera-run --sim --state-json end.json go_to_cartesian_pose.py -p 0.6 0.1 0.3
    teleop intera-run --sim --duration 10 joint_velocity_wobbler.py

Settings: defaults < TOML [intera_run] < TELEOP_INTERA_RUN_* env < flags (the network ones as
every service has them). docs/robot.md lists every SDK example and whether it runs.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import ClassVar

from pydantic import Field, field_validator
from pydantic_settings import SettingsConfigDict

from shared.settings import NetworkSettings, TeleopSettings, add_settings_command, load_settings


class InteraRunSettings(TeleopSettings):
    model_config = SettingsConfigDict(env_prefix="TELEOP_INTERA_RUN_")
    toml_table: ClassVar[str] = "intera_run"

    sim: bool = Field(False, description="run on a simulation in this process instead of the robot service")
    realtime: bool = Field(False, description="with --sim: pace the simulation to the wall clock")
    duration: float | None = Field(
        None, gt=0, description="rospy.is_shutdown() turns true after this many s of the robot's clock"
    )
    state_json: Path | None = Field(None, description="write the final joint angles and endpoint pose here")
    press: list[str] = Field(
        default_factory=list,
        description="navigator presses NAME@SECONDS (e.g. right_button_ok@2,right_button_show@5)",
    )

    @field_validator("duration")
    @classmethod
    def _finite(cls, v: float | None) -> float | None:
        if v is not None and not math.isfinite(v):
            raise ValueError("duration must be a finite number of seconds")
        return v


DESCRIPTION = """Run an Intera SDK script unmodified: rospy, intera_interface, intera_motion_interface,
intera_core_msgs, intera_motion_msgs, geometry_msgs, std_msgs, sensor_msgs and intera_examples are
the project's compatibility modules, first on the script's import path only. By default the
script drives the running robot service over Zenoh (the console shows the motion); --sim runs
it on a simulation in this process. Options go before SCRIPT; everything after it is the
script's own arguments.

    teleop intera-run go_to_joint_angles.py -q 0 -0.9 0 1.8 0 -0.9 0
    teleop intera-run --sim --state-json end.json go_to_cartesian_pose.py -p 0.6 0.1 0.3
    teleop intera-run --sim --duration 10 joint_velocity_wobbler.py
    teleop intera-run --sim --duration 8 --press right_button_ok@1,right_button_show@2 joint_position_waypoints.py

Exit status: the script's (0 when it returned), 1 when it failed (its traceback printed) or does
not exist, 130 on a second Ctrl-C (the first shuts the node down as rospy does)."""


def _cmd(args: argparse.Namespace) -> int:
    from services.robot_side.sdk.run import parse_presses, run_script

    s = load_settings(InteraRunSettings, args)
    net = load_settings(NetworkSettings, args)
    try:
        presses = parse_presses(s.press)
    except ValueError as exc:
        raise SystemExit(f"intera-run: {exc}") from None
    return run_script(
        args.script,
        list(args.script_args),
        sim=s.sim,
        realtime=s.realtime,
        duration=s.duration,
        state_json=s.state_json,
        presses=presses,
        session_id=net.session_id,
        connect=list(net.connect),
    )


def register(sub: argparse._SubParsersAction) -> None:
    p = add_settings_command(
        sub,
        "intera-run",
        "run an Intera SDK script unmodified on the (simulated) Sawyer",
        DESCRIPTION,
        [(InteraRunSettings, "intera-run settings"), (NetworkSettings, "network settings")],
        _cmd,
    )
    p.add_argument("script", metavar="SCRIPT.py", help="the SDK script to run as __main__")
    p.add_argument("script_args", nargs=argparse.REMAINDER, metavar="ARGS", help="the script's own arguments")
