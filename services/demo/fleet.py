"""The demo's process supervision: the service processes of one run, the router's start-up,
a service's last error line, and `run_json` (a whole demo in a child process, for tests and
benches)."""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from services.cli import DIE_WITH_PARENT_ENV

log = logging.getLogger("teleop.demo")

ROOT = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Fleet:
    """The service processes of one run, started with `python -m services.cli`, logs to files."""

    def __init__(self, log_dir: Path, env: dict[str, str]) -> None:
        self.log_dir = log_dir
        self.env = env
        self.procs: dict[str, subprocess.Popen] = {}
        self._files: list = []

    def start(self, name: str, args: list[str]) -> subprocess.Popen:
        out = open(self.log_dir / f"{name}.log", "w")  # noqa: SIM115 - closed in stop_all
        self._files.append(out)
        env = {
            **os.environ,
            **self.env,
            "TELEOP_LOG_NAME": name,
            "PYTHONUNBUFFERED": "1",
            # the child asks the kernel for SIGTERM when the demo dies, even by SIGKILL (which no
            # `finally` survives: the services were orphaned): services/cli.py, die_with_parent
            DIE_WITH_PARENT_ENV: str(os.getpid()),
        }
        proc = subprocess.Popen(
            [sys.executable, "-m", "services.cli", *args],
            cwd=ROOT,
            stdout=out,
            stderr=subprocess.STDOUT,
            env=env,
        )
        self.procs[name] = proc
        log.info("started %s (pid %d): teleop %s", name, proc.pid, " ".join(args))
        return proc

    def stop(self, name: str, timeout: float = 5.0) -> int | None:
        proc = self.procs.get(name)
        if proc is None:
            return None
        if proc.poll() is None:
            proc.terminate()
            try:
                proc.wait(timeout)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop within %.0f s: killing it", name, timeout)
                proc.kill()
                proc.wait()
        return proc.returncode

    def stop_all(self) -> None:
        # A second Ctrl-C while stopping must not leave the remaining children running.
        ignored = {}
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                ignored[sig] = signal.signal(sig, signal.SIG_IGN)
            except ValueError:  # not the main thread: nothing to guard
                pass
        try:
            for name in reversed(list(self.procs)):
                self.stop(name)
            for f in self._files:
                f.close()
        finally:
            for sig, handler in ignored.items():
                signal.signal(sig, handler)


def last_line(path: Path) -> str:
    """A service's last error line from its log ('' if none), to quote in the demo's error."""
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    errors = [ln.split("] ", 1)[-1].strip() for ln in lines if re.match(r"\S+ E \[", ln)]
    return errors[-1][:200] if errors else ""


async def router_up(
    proc: subprocess.Popen, log_file: Path, endpoint: str, timeout: float, port_given: bool
) -> tuple[str, int] | None:
    """Wait for the router child's 'router ready on' line (or its exit): None, or (why not, exit
    code). Connecting at once reached whatever already listened on the port: a foreign router
    took the robot and recognizer while the demo's own one died of 'Address already in use'."""
    deadline = time.monotonic() + timeout
    while True:
        with contextlib.suppress(OSError):
            if "router ready on" in log_file.read_text(errors="replace"):
                return None
        if proc.poll() is not None:
            try:
                text = log_file.read_text(errors="replace")
            except OSError:
                text = ""
            if "Address already in use" in text:
                port = endpoint.rsplit(":", 1)[-1]
                return (
                    f"demo: port {port} is already in use: the router could not listen on {endpoint};"
                    " choose another --port, or none for a free one",
                    2 if port_given else 1,  # a free port taken in the meantime is no bad input
                )
            return f"demo: the router exited with {proc.returncode} during start-up; see {log_file}", 1
        if time.monotonic() > deadline:
            return f"demo: the router was not ready within {timeout:.0f} s; see {log_file}", 1
        await asyncio.sleep(0.05)


def run_json(args: list[str], timeout: float = 900.0) -> tuple[dict | None, subprocess.CompletedProcess]:
    """`teleop demo --json ARGS` in a child process: its summary (None if it printed none) and the run.

    On `timeout` the demo gets SIGTERM first, so it stops its router and services (a SIGKILL, as
    `subprocess.run` sends, left the whole fleet running), then TimeoutExpired is raised."""
    cmd = [sys.executable, "-m", "services.cli", "-q", "demo", "--json", *args]
    with subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True) as proc:
        try:
            stdout, stderr = proc.communicate(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.terminate()
            try:
                proc.communicate(timeout=20.0)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.communicate()
            raise
    out = subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)
    lines = out.stdout.strip().splitlines()
    try:
        return json.loads(lines[-1]), out
    except (IndexError, json.JSONDecodeError):
        return None, out
