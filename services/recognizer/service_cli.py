"""`teleop recognizer`: the recognizer service command."""

from __future__ import annotations

import argparse

from services.recognizer.perception.settings import PerceptionSettings
from services.recognizer.settings import RecognizerSettings
from shared.settings import NetworkSettings, add_settings_command, load_settings


def _cmd(args: argparse.Namespace) -> int:
    from services.recognizer.service import run_recognizer
    from shared.service import run_service

    net = load_settings(NetworkSettings, args)
    s = load_settings(RecognizerSettings, args)
    perception = load_settings(PerceptionSettings, args)
    # A second recognizer on the session is allowed (a restart may overlap the old run) but
    # warned about: the robot follows the newer epoch and ignores the other one.
    return run_service(
        "recognizer",
        net,
        lambda ctx: run_recognizer(ctx, s, perception),
        announce="ready",
        duplicates="warn",
        duplicates_why="the robot follows the newer one ({newer}) and ignores the other's commands",
    )


DESCRIPTION = """The recognizer: Frame -> perception -> Observation -> moving window -> S-ST-GCN -> FSM -> ActionCommand.

    teleop recognizer                          # shipped N_w=40 checkpoint, K=5
    teleop recognizer --k 7 --confidence-floor 0.7
    python -m services.recognizer"""


def register(sub: argparse._SubParsersAction) -> None:
    add_settings_command(
        sub,
        "recognizer",
        "run the recognizer service (perception, S-ST-GCN, FSM)",
        DESCRIPTION,
        [
            (RecognizerSettings, "recognizer settings"),
            (PerceptionSettings, "perception settings"),
            (NetworkSettings, "network settings"),
        ],
        _cmd,
    )
