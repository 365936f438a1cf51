"""`teleop record` started beside a run: `teleop operator --record FILE`, `teleop demo --record FILE`.

    with RecorderBeside("run.mcap", net) as rec:   # waits for "recorder ready"
        ...                                        # the run
    # stopped with SIGTERM: the file is closed with its summary

The recorder is its own process (as `teleop record`), on the same network settings as the run
that starts it, so recording never slows the operator's or the demo's event loop, and a crash of
one leaves the other's data whole. It is told to die with its parent (SIGTERM, which closes the
file) should the parent be killed. Its log lines go to the parent's stderr, named [recorder].
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path

from shared.settings import NetworkSettings

#: services/cli.py's DIE_WITH_PARENT_ENV (not imported: shared must not import services).
_DIE_WITH_PARENT_ENV = "TELEOP_DIE_WITH_PARENT"
READY = "recorder ready"


def network_env(net: NetworkSettings) -> dict[str, str]:
    """TELEOP_NET_* variables that give a child these network settings. Not `listen` (the child
    must not bind the parent's endpoint) nor `tls_identity` (it presents its own certificate)."""
    env: dict[str, str] = {}
    for name, value in net.model_dump().items():
        if name in ("listen", "tls_identity") or value is None:
            continue
        if isinstance(value, list):
            value = ",".join(map(str, value))
        elif isinstance(value, bool):
            value = "true" if value else "false"
        env[f"TELEOP_NET_{name.upper()}"] = str(value)
    return env


class RecorderError(RuntimeError):
    """The recorder did not start (its last words say why)."""


class RecorderBeside:
    def __init__(self, out: str | Path, net: NetworkSettings, overwrite: bool = False) -> None:
        self.out = Path(out).resolve()
        self.net = net
        self.overwrite = overwrite
        self.proc: subprocess.Popen[str] | None = None
        self.lines: list[str] = []
        self._ready = threading.Event()

    def start(self, timeout: float = 300.0) -> RecorderBeside:
        env = {k: v for k, v in os.environ.items() if not k.startswith("TELEOP_NET_")}
        env.update(network_env(self.net))
        env.update({_DIE_WITH_PARENT_ENV: str(os.getpid()), "TELEOP_LOG_NAME": "recorder"})
        cmd = [sys.executable, "-m", "services.recorder", "--out", str(self.out)]
        if self.overwrite:
            cmd.append("--overwrite")
        self.proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, text=True)
        threading.Thread(target=self._read, daemon=True).start()
        deadline = time.monotonic() + timeout
        while not self._ready.wait(0.1):
            rc = self.proc.poll()
            if rc is not None:  # it refused (an existing file: exit 2) or failed
                raise RecorderError(
                    f"the recorder for {self.out} did not start (exit {rc}; its log is above)"
                )
            if time.monotonic() > deadline:
                self.stop()
                raise RecorderError(f"the recorder for {self.out} was not ready within {timeout:.0f} s")
        return self

    def _read(self) -> None:
        assert self.proc is not None and self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.append(line.rstrip("\n"))
            if line.startswith(READY):
                self._ready.set()

    def stop(self, timeout: float = 15.0) -> int | None:
        """SIGTERM (the file is closed with its summary) and wait; SIGKILL after `timeout`."""
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        return self.proc.returncode

    def __enter__(self) -> RecorderBeside:
        return self.start() if self.proc is None else self

    def __exit__(self, *exc: object) -> None:
        self.stop()
