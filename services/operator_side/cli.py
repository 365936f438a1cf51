"""`teleop operator`: the operator-side service; `teleop synth`: its synthetic operator's sessions.

teleop synth --out runs/data/train --idle-sessions 70 --scripted-sessions 32
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from services.operator_side.settings import OperatorSettings
from shared.argtypes import positive_float, positive_int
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
    from services.operator_side.styles import STYLES, check_generator, parse_styles
    from services.operator_side.synthetic import generate_dataset

    try:
        check_generator(args.generator)
        if not 0.0 <= args.non_action_share <= 1.0:
            raise ValueError(f"--non-action-share must be in [0, 1], got {args.non_action_share}")
        styles = (
            None
            if args.styles == "first"
            else dict(STYLES)
            if args.styles == "all"
            else parse_styles(args.styles)
        )
        paths = generate_dataset(
            args.out,
            sessions=args.sessions,
            frames=args.frames,
            fps=args.fps,
            idle_sessions=args.idle_sessions,
            scripted_sessions=args.scripted_sessions,
            seed=args.seed,
            generator=args.generator,
            styles=styles,
            non_action_sessions=args.non_action_sessions,
            non_action_share=args.non_action_share,
        )
        print(f"wrote {len(paths)} {args.generator} sessions to {args.out}")
        if args.plot:
            from services.operator_side.plots import plot_sessions

            plot_sessions(paths, args.plot)
            print(f"plot: {args.plot}")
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

    p = sub.add_parser(
        "synth",
        help="write synthetic operator keypoint sessions",
        description="Synthetic operator: single-action clips (the paper's dataset shape by default), "
        "idle clips and scripted sessions, as .npz keypoint sessions.",
    )
    p.add_argument("--out", type=Path, required=True, help="output directory")
    p.add_argument(
        "--sessions", type=int, default=280, help="single-action clips, classes balanced (default 280)"
    )
    p.add_argument(
        "--frames", type=positive_int, default=150, help="frames per clip (default 150 = 7.5 s at 20 fps)"
    )
    p.add_argument("--fps", type=positive_float, default=20.0, help="frame rate (default 20)")
    p.add_argument(
        "--idle-sessions", type=int, default=0, help="idle-only clips of the same length (default 0)"
    )
    p.add_argument(
        "--scripted-sessions",
        type=int,
        default=0,
        help="scripted sessions: several actions with idle stretches and transitions (default 0)",
    )
    p.add_argument(
        "--generator",
        default="planar",
        help="planar (body drawn in the image plane) or 3d (a 3D body seen by a per-session "
        "pinhole camera); default planar",
    )
    p.add_argument(
        "--styles",
        default="all",
        help="which ways of doing each action: all (default), first (each action's first style: "
        "the planar data written before styles existed) or a list such as push:edge,cut:depth "
        "(actions not named keep all their styles)",
    )
    p.add_argument(
        "--non-action-sessions",
        type=int,
        default=0,
        help="clips of motions that are none of the four actions (waving, drinking, ...), "
        "labelled -1 (default 0)",
    )
    p.add_argument(
        "--non-action-share",
        type=float,
        default=0.0,
        help="share of the rests between a script's actions made non-actions (default 0)",
    )
    p.add_argument("--seed", type=int, default=0, help="seed (default 0)")
    p.add_argument("--plot", type=Path, default=None, help="also write a PNG of a few generated sessions")
    p.set_defaults(func=_synth)
