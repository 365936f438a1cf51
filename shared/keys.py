"""Zenoh key expressions, all under `teleop/<session>/` so several operator-robot pairs share a network.

A *stream* is the part after the session (e.g. "robot/command"); impairment rules and
docs/protocol.md name streams. Keys stay within [a-z0-9_-] chunks.
"""

from __future__ import annotations

import re

ROOT = "teleop"

FRAME = "operator/frame"
OBSERVATION = "operator/observation"
OPERATOR_CONTROL = "operator/control"
RECOGNITION = "recognizer/recognition"
COMMAND = "robot/command"
STATE = "robot/state"
CAMERA = "robot/camera"
ROBOT_API = "robot/api"
HEARTBEAT = "status/{service}"
ALIVE = "alive/{service}"

STREAMS: tuple[str, ...] = (
    FRAME,
    OBSERVATION,
    OPERATOR_CONTROL,
    RECOGNITION,
    COMMAND,
    STATE,
    CAMERA,
    ROBOT_API,
)
SERVICES: tuple[str, ...] = ("router", "operator", "recognizer", "robot")

#: A session id: one key chunk, so it can never add a level or a wildcard to a key expression.
SESSION_PATTERN = r"^[a-z0-9_-]+$"
_CHUNK = re.compile(r"[a-z0-9_-]+")


def check_session(session: str) -> str:
    if not isinstance(session, str) or not _CHUNK.fullmatch(session):  # fullmatch: "$" allows a final newline
        raise ValueError(f"session id {session!r} must match [a-z0-9_-]+")
    return session


def key(session: str, stream: str) -> str:
    """`teleop/<session>/<stream>`."""
    check_session(session)
    return f"{ROOT}/{session}/{stream}"


def heartbeat_key(session: str, service: str) -> str:
    return key(session, HEARTBEAT.format(service=service))


def alive_key(session: str, service: str) -> str:
    return key(session, ALIVE.format(service=service))


def alive_pattern(session: str) -> str:
    return key(session, "alive/*")


def stream_of(session: str, key_expr: str) -> str:
    """Inverse of `key`: the stream part of a full key."""
    prefix = f"{ROOT}/{session}/"
    return key_expr[len(prefix) :] if key_expr.startswith(prefix) else key_expr
