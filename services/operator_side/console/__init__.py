"""The operator console: a local web page with the live skeleton, the recognition cue, the FSM,
the robot's camera and state, latencies, and stop/resume buttons (see server.py)."""

from services.operator_side.console.server import Console

__all__ = ["Console"]
