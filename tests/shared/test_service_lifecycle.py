"""A service's life at its edges: a Ctrl-C during the imports, a reader that closed stdout, and a
second instance of a service on one session."""

from __future__ import annotations

import asyncio
import logging
import os
import subprocess
import sys
import time

import pytest

from shared import keys
from shared.schemas import Heartbeat
from shared.service import AlreadyRunning, ServiceContext, _watch_duplicates, print_line
from shared.settings import NetworkSettings
from shared.transport import open_transport
from tests.helpers import (
    PY,
    ROOT,
    RouterProc,
    free_port,
    output_of,
    second_instance_refusal,
    spawn,
    stop_proc,
    wait_for_line,
)

PEER = "tests/shared/peer.py"

# Raise SIGINT the moment `pydantic` is first imported: a Ctrl-C at a deterministic point of
# the imports that every entry makes before any service installs its own signal handling.
_INTERRUPT_ON_IMPORT = """
import signal, sys
class Interrupt:
    def find_spec(self, name, path=None, target=None):
        if name == "pydantic":
            signal.raise_signal(signal.SIGINT)
        return None
sys.meta_path.insert(0, Interrupt())
"""

_ENTRIES = {
    # what the `teleop` console script does (pip's generated wrapper)
    "teleop": "from services.cli import main_exit\nmain_exit(sys.argv[1:])",
    "python -m services.cli": "import runpy\nrunpy.run_module('services.cli', run_name='__main__')",
    "python -m services.robot_side": "import runpy\nrunpy.run_module('services.robot_side', run_name='__main__')",
    "python -m services.recognizer": "import runpy\nrunpy.run_module('services.recognizer', run_name='__main__')",
    "python -m services.operator_side": (
        "import runpy\nrunpy.run_module('services.operator_side', run_name='__main__')"
    ),
}


@pytest.mark.parametrize("entry", list(_ENTRIES))
def test_a_ctrl_c_during_the_imports_exits_130_without_a_traceback(entry: str) -> None:
    """`teleop router` interrupted 0.3 s after start printed a KeyboardInterrupt traceback
    through pydantic's imports (services.cli imported shared.settings at its top, before
    main_exit could catch anything) and died of the signal; so did the demo's children on a
    group Ctrl-C just after they started."""
    args = ["router", "--listen", f"tcp/127.0.0.1:{free_port()}"] if entry.endswith(("teleop", "cli")) else []
    out = subprocess.run(
        [PY, "-c", _INTERRUPT_ON_IMPORT + _ENTRIES[entry], *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 130, out.stderr[-2000:]
    assert "Traceback" not in out.stderr and "KeyboardInterrupt" not in out.stderr, out.stderr[-2000:]


def test_importing_the_cli_imports_nothing_heavy() -> None:
    """The console script imports services.cli before main_exit runs: whatever that import
    pulls in is outside main_exit's reach."""
    code = "import sys, services.cli; print(sorted(m for m in sys.modules if m.split('.')[0] in ('shared', 'pydantic', 'numpy')))"
    out = subprocess.run([PY, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=30, check=True)
    assert out.stdout.strip() == "[]"


def test_print_line_survives_a_reader_that_went_away(monkeypatch) -> None:
    """`teleop robot | true`: the ready line's BrokenPipeError failed the service ("robot
    failed", rc 1). The line is dropped, stdout goes to /dev/null, and later writes and the
    final flush do not raise either."""
    r, w = os.pipe()
    os.close(r)
    stream = os.fdopen(w, "w")
    monkeypatch.setattr(sys, "stdout", stream)
    try:
        assert print_line("robot ready") is False
        assert print_line("again") is True  # now into /dev/null
        stream.flush()  # what the failed write left in the buffer: main_exit's flush at exit
    finally:
        monkeypatch.undo()
        stream.close()


@pytest.mark.slow
def test_a_second_instance_is_refused_with_exit_2_naming_the_session(router: RouterProc) -> None:
    """Two robots on one session both executed every command (both arms moved) and their
    states interleaved on robot/state, and neither said a word."""
    args = [PEER, "idle", "--connect", router.endpoint, "--session-id", "dup", "--name", "robot"]
    line, text = second_instance_refusal(
        [*args, "--duplicates", "refuse"],
        "READY",
        "another robot is already alive on session 'dup'",
        [*args[:4], "--session-id", "dup2", "--name", "robot", "--duplicates", "refuse"],
        refusal_timeout=20,
        exit_timeout=5,
    )
    assert "--session-id" in line
    assert "READY" not in text  # refused before its body ran


@pytest.mark.slow
def test_a_second_warned_instance_starts_and_both_say_so(router: RouterProc) -> None:
    """Two recognizers: the robot followed the newer one's epoch without a word in any log."""
    args = [PEER, "idle", "--connect", router.endpoint, "--session-id", "dupw", "--name", "recognizer"]
    args += ["--why", "the robot follows the newer one ({newer}) and ignores the other's commands"]
    first = spawn([*args, "--duplicates", "warn"])
    second = None
    try:
        wait_for_line(first, "READY", timeout=30)
        second = spawn([*args, "--duplicates", "warn"])
        wait_for_line(second, "READY", timeout=30)
        line = wait_for_line(second, "another recognizer is already alive on session 'dupw'", timeout=10)
        assert "the robot follows the newer one" in line
        # the older one hears of the newer one through its heartbeats
        wait_for_line(first, "started after this one", timeout=10)
        time.sleep(1.0)
        assert output_of(second).count("another recognizer") == 1  # said once, not per heartbeat
        assert first.poll() is None and second.poll() is None
    finally:
        stop_proc(first)
        if second is not None:
            stop_proc(second)


async def _heartbeats_from_another(
    router: RouterProc, session: str, started_time: float, stop: asyncio.Event
):
    net = NetworkSettings(connect=[router.endpoint], session_id=session)
    async with open_transport(net, "robot", alive=False) as t:
        pub = t.publisher(keys.HEARTBEAT.format(service="robot"))
        seq = 0
        while not stop.is_set():
            pub.put(
                Heartbeat(
                    session=session,
                    service="robot",
                    pid=1,
                    seq=seq,
                    time=time.time(),
                    started_time=started_time,
                )
            )
            seq += 1
            await asyncio.sleep(0.05)


@pytest.mark.slow
@pytest.mark.parametrize("other_is_older", [True, False])
async def test_two_instances_started_together_are_told_apart_by_their_heartbeats(
    router: RouterProc, other_is_older: bool, caplog
) -> None:
    """Started at the same moment, both robots look for the other's token before either has
    declared one: the heartbeat watch catches that; the newer one stops, the older one runs."""
    net = NetworkSettings(connect=[router.endpoint], session_id="race")
    stop_other = asyncio.Event()
    async with open_transport(net, "robot", alive=False) as t:
        ctx = ServiceContext(name="robot", transport=t, stop=asyncio.Event(), duplicates="refuse")
        watch = asyncio.create_task(_watch_duplicates(ctx))
        other = asyncio.create_task(
            _heartbeats_from_another(
                router, "race", ctx.started_time + (-0.01 if other_is_older else 0.01), stop_other
            )
        )
        try:
            with caplog.at_level(logging.WARNING, logger="shared.service"):
                if other_is_older:
                    with pytest.raises(AlreadyRunning, match="session 'race'.*--session-id"):
                        await asyncio.wait_for(watch, 10)
                else:
                    deadline = time.monotonic() + 10
                    while "it stops itself" not in caplog.text and time.monotonic() < deadline:
                        await asyncio.sleep(0.05)
                    assert "it stops itself" in caplog.text
                    assert not watch.done()
        finally:
            stop_other.set()
            watch.cancel()
            await asyncio.gather(watch, other, return_exceptions=True)
