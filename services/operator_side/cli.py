"""`teleop operator`: the operator-side service."""

from __future__ import annotations

import argparse
import sys

from services.operator_side.settings import OperatorSettings
from shared.settings import NetworkSettings, add_settings_command, load_settings


def _cmd(args: argparse.Namespace) -> int:
    from services.operator_side.service import run_operator
    from services.operator_side.sources import open_source
    from shared.service import run_service

    net = load_settings(NetworkSettings, args)
    s = load_settings(OperatorSettings, args)
    fps_explicit = "fps" in s.model_fields_set  # set by a flag, TELEOP_OPERATOR_FPS or the TOML file
    # The source is opened before joining the network: a missing --input or a bad --script is
    # reported at once, not after a router was found (or never, while none is reachable).
    try:
        source = open_source(s, fps_explicit)
    except ValueError as exc:  # SourceError, SessionFileError: the message names the file or setting
        print(f"teleop operator: {exc}", file=sys.stderr)
        return 2
    try:
        return run_service(
            "operator", net, lambda ctx: run_operator(ctx, s, fps_explicit, source), duplicates="refuse"
        )
    finally:
        source.close()  # also when the service stopped before its body ran


def register(sub: argparse._SubParsersAction) -> None:
    from services.operator_side import service

    add_settings_command(
        sub,
        "operator",
        "stream the operator camera / keypoints, show robot feedback",
        service.__doc__,
        [(OperatorSettings, "operator settings"), (NetworkSettings, "network settings")],
        _cmd,
    )
