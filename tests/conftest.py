"""Fixtures shared by the whole suite: free loopback ports and an embedded router process."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _reader(proc: subprocess.Popen) -> list[str]:
    """Lines of proc's stdout, collected by a background thread (started on first use)."""
    lines = getattr(proc, "_lines", None)
    if lines is None:
        lines = []
        proc._lines = lines  # type: ignore[attr-defined]

        def pump() -> None:
            assert proc.stdout is not None
            for line in proc.stdout:
                lines.append(line.rstrip("\n"))

        threading.Thread(target=pump, daemon=True).start()
    return lines


def output_of(proc: subprocess.Popen) -> str:
    return "\n".join(_reader(proc))


def wait_for_line(proc: subprocess.Popen, needle: str, timeout: float = 20.0, start: int = 0) -> str:
    """Wait until a line of proc's stdout (from index `start`) contains `needle`."""
    lines = _reader(proc)
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        for line in lines[start:]:
            if needle in line:
                return line
        if proc.poll() is not None and not any(needle in ln for ln in lines[start:]):
            time.sleep(0.2)
            if not any(needle in ln for ln in lines[start:]):
                raise RuntimeError(f"process exited ({proc.returncode}) before {needle!r}: {lines[-30:]}")
        time.sleep(0.05)
    raise TimeoutError(f"no {needle!r} within {timeout}s: {lines[-30:]}")


class RouterProc:
    def __init__(self, endpoint: str) -> None:
        self.endpoint = endpoint
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        self.proc = subprocess.Popen(
            [PY, "-m", "services.router", "--listen", self.endpoint],
            cwd=ROOT,
            stdout=subprocess.PIPE,
            stderr=subprocess.DEVNULL,
            text=True,
        )
        wait_for_line(self.proc, "router ready")

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        self.proc = None


@pytest.fixture
def router() -> Iterator[RouterProc]:
    r = RouterProc(f"tcp/127.0.0.1:{free_port()}")
    r.start()
    yield r
    r.stop()


def spawn(args: list[str], env: dict[str, str] | None = None, **kw) -> subprocess.Popen:
    """Start a project process (python -m ...) with its output captured as text."""
    full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
    return subprocess.Popen(
        [PY, *args], cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env=full_env, **kw
    )


def stop_proc(proc: subprocess.Popen, timeout: float = 5.0) -> int:
    if proc.poll() is None:
        proc.terminate()
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


def second_instance_refusal(
    cmd: list[str],
    ready: str,
    refusal: str,
    other_cmd: list[str],
    refusal_timeout: float = 30.0,
    exit_timeout: float = 10.0,
) -> tuple[str, str]:
    """Start `cmd` until `ready`, the same command again until its `refusal` line, and check what
    every "refuse" policy promises: the second exits 2, the first runs on, and `other_cmd` (the
    same on another session) starts. Returns the refusal line and the second's output."""
    first = spawn(cmd)
    second = None
    try:
        wait_for_line(first, ready, timeout=30)
        second = spawn(cmd)
        line = wait_for_line(second, refusal, timeout=refusal_timeout)
        assert second.wait(exit_timeout) == 2
        assert first.poll() is None  # the one running goes on
        other = spawn(other_cmd)
        try:
            wait_for_line(other, ready, timeout=30)  # another session is no duplicate
        finally:
            stop_proc(other)
        return line, output_of(second)
    finally:
        stop_proc(first)
        if second is not None:
            stop_proc(second)
