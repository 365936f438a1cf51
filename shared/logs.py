"""Logging set-up shared by every process, and a rate limiter for repeated warnings."""

from __future__ import annotations

import logging
import os
import sys
import time


class _CurrentStderr(logging.StreamHandler):  # type: ignore[type-arg]
    """Writes to whatever `sys.stderr` is at emit time, not the one at set-up.

    A CLI entry point run in-process (tests, `teleop demo`'s helpers) may outlive the stderr it
    started with (pytest swaps and closes its capture per test); binding late keeps a later log
    line from failing with "I/O operation on closed file".
    """

    def __init__(self) -> None:
        super().__init__(sys.stderr)

    @property  # type: ignore[override]
    def stream(self):  # noqa: ANN201
        return sys.stderr

    @stream.setter
    def stream(self, _value: object) -> None:
        pass


def setup_logging(level: int = logging.INFO) -> None:
    name = os.environ.get("TELEOP_LOG_NAME", "")
    fmt = (
        "%(asctime)s.%(msecs)03d %(levelname).1s " + (f"[{name}] " if name else "") + "%(name)s: %(message)s"
    )
    logging.basicConfig(level=level, format=fmt, datefmt="%H:%M:%S", handlers=[_CurrentStderr()], force=True)
    for noisy in ("zenoh", "matplotlib", "PIL", "ultralytics", "absl"):
        logging.getLogger(noisy).setLevel(max(level, logging.WARNING))


class RateLimitedLog:
    """Logs at most once per `interval_s`, reporting how many calls were suppressed in between."""

    def __init__(self, logger: logging.Logger, interval_s: float = 5.0) -> None:
        self.logger = logger
        self.interval_s = interval_s
        self._last = -float("inf")
        self._suppressed = 0

    def warning(self, msg: str, *args: object) -> None:
        now = time.monotonic()
        if now - self._last < self.interval_s:
            self._suppressed += 1
            return
        if self._suppressed:
            msg = msg + f" (+{self._suppressed} similar suppressed)"
        self._suppressed = 0
        self._last = now
        self.logger.warning(msg, *args)


def silence_stream(stream) -> None:
    """Point a stream whose reader went away (`| head`, a closed pipe) at /dev/null: what is
    still in its buffer would raise again at the next write, the final flush
    (services.cli.main_exit) or interpreter exit. A stream without a file descriptor (a test's
    capture, None) is left alone."""
    import contextlib

    with contextlib.suppress(OSError, ValueError, AttributeError):
        devnull = os.open(os.devnull, os.O_WRONLY)
        try:
            os.dup2(devnull, stream.fileno())
        finally:
            os.close(devnull)
