"""`teleop record` and `teleop replay`: MCAP recordings of a session, and playing them back."""

from __future__ import annotations

import argparse
import sys

from services.recorder.settings import RecorderSettings, ReplaySettings
from shared.settings import NetworkSettings, add_settings_command, load_settings

RECORD_DESCRIPTION = """Record every message of a session into an MCAP file that Foxglove opens
(docs/recording.md): one channel per key, JSON with each message's JSON schema, the operator
frames and the robot camera as foxglove.CompressedImage. Runs until Ctrl-C or SIGTERM, which
close the file with its summary; killed with SIGKILL, the file stays readable up to its last
chunk (at most --flush-s old).

    teleop record --out runs/session.mcap
    teleop record --out lab.mcap --session-id lab --keys 'operator/*,recognizer/*'
    python -m services.recorder --out run.mcap"""

REPLAY_DESCRIPTION = """Replay a recording onto a session with its original timing (or --speed X),
so a recorded operator drives a new recognizer and robot; or write its observations as a
keypoint session for training. A file that is not MCAP, is cut before its first complete chunk,
or has no teleop channels is refused (exit 2) with a message naming it.

    teleop replay run.mcap --only operator --session-id fresh
    teleop replay run.mcap --speed 0.5 --loop
    teleop replay run.mcap --to-session runs/data/real/run.npz
    python -m services.recorder.replay run.mcap"""


def _record(args: argparse.Namespace) -> int:
    from services.recorder.service import open_recorder, run_recorder
    from shared.service import run_service

    net = load_settings(NetworkSettings, args)
    s = load_settings(RecorderSettings, args)
    try:  # the file is created before joining the network: a bad --out is reported at once
        rec = open_recorder(s, net.session_id)
    except ValueError as exc:
        print(f"teleop record: {exc}", file=sys.stderr)
        return 2
    try:
        return run_service("recorder", net, lambda ctx: run_recorder(ctx, s, rec))
    finally:
        rec.finish()  # also when the service stopped before its body ran, or was cut short


def _replay(args: argparse.Namespace) -> int:
    from services.recorder.reading import RecordingError, scan
    from services.recorder.replay import replay_streams, run_replay, to_session
    from shared.service import run_service

    s = load_settings(ReplaySettings, args)
    try:
        rec = scan(args.file)
        if rec.truncated:
            print(
                f"teleop replay: {rec.path} is cut short ({rec.truncated}): using its "
                f"{rec.messages} complete messages",
                file=sys.stderr,
            )
        if s.to_session:
            data = to_session(rec, s.to_session)
            labelled = int((data.labels >= 0).sum())
            print(
                f"wrote {s.to_session}: {data.n_frames} frames at {data.fps:g} fps "
                f"({data.duration_s:.1f} s), {labelled} labelled"
            )
            return 0
        replay_streams(rec, s.only)  # refuse a file with nothing to replay before joining the network
    except RecordingError as exc:
        print(f"teleop replay: {exc}", file=sys.stderr)
        return 2
    net = load_settings(NetworkSettings, args)
    return run_service("replay", net, lambda ctx: run_replay(ctx, s, rec))


def register(sub: argparse._SubParsersAction) -> None:
    add_settings_command(
        sub,
        "record",
        "record a session's messages into an MCAP file (Foxglove)",
        RECORD_DESCRIPTION,
        [(RecorderSettings, "recorder settings"), (NetworkSettings, "network settings")],
        _record,
    )
    p = add_settings_command(
        sub,
        "replay",
        "replay an MCAP recording onto a session, or convert it to a keypoint session",
        REPLAY_DESCRIPTION,
        [(ReplaySettings, "replay settings"), (NetworkSettings, "network settings")],
        _replay,
    )
    p.add_argument("file", metavar="FILE.mcap", help="the recording (made by teleop record)")
