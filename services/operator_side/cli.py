"""`teleop operator`: the operator-side service; `teleop synth`: its synthetic operator's sessions.

teleop synth --out runs/data/train --idle-sessions 70 --scripted-sessions 32
"""

from __future__ import annotations

import argparse
import sys

from services.operator_side.settings import OperatorSettings, SynthSettings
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
    recorder = None
    if s.record:  # `teleop record` beside this run, recording from before the first frame
        from shared.record_beside import RecorderBeside, RecorderError

        try:
            recorder = RecorderBeside(s.record, net).start()
        except RecorderError as exc:
            source.close()
            print(f"teleop operator: {exc}", file=sys.stderr)
            return 2
    try:
        return run_service(
            "operator",
            net,
            lambda ctx: run_operator(ctx, s, fps_explicit, source),
            duplicates="refuse",
            duplicates_why="the recognizer would read two operators' frames as one stream and "
            "command the robot from a mix of both",
        )
    finally:
        source.close()  # also when the service stopped before its body ran
        if recorder is not None:
            recorder.stop()  # SIGTERM: the recording is closed with its summary


def _synth(args: argparse.Namespace) -> int:
    s = load_settings(SynthSettings, args)
    from services.operator_side.styles import STYLES, parse_styles
    from services.operator_side.synthetic import generate_dataset

    styles = None if s.styles == "first" else dict(STYLES) if s.styles == "all" else parse_styles(s.styles)
    try:
        # every other field is generate_dataset's keyword of the same name
        paths = generate_dataset(s.out, styles=styles, **s.model_dump(exclude={"out", "styles", "plot"}))
        print(f"wrote {len(paths)} {s.generator} sessions to {s.out}")
        if s.plot:
            from services.operator_side.plots import plot_sessions

            plot_sessions(paths, s.plot)
            print(f"plot: {s.plot}")
    except (FileNotFoundError, ValueError) as exc:  # bad input: the message names the file or value
        print(f"teleop {args.command}: {exc}", file=sys.stderr)
        return 2
    return 0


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

    add_settings_command(
        sub,
        "synth",
        "write synthetic operator keypoint sessions",
        "Synthetic operator: single-action clips (the paper's dataset shape by default), "
        "idle clips and scripted sessions, as .npz keypoint sessions.",
        [(SynthSettings, "synth")],
        _synth,
    )
