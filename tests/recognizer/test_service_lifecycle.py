"""The recognizer service stopped while perception loads, and with a closed stdout: run
in-process on a real transport, with the S-ST-GCN pipeline and the perceiver stubbed (what is
under test is the service's lifecycle, not the models)."""

from __future__ import annotations

import asyncio
import os
import sys
import threading
import time

import pytest

from services.recognizer import service
from services.recognizer.fsm import ActionFSM, FSMConfig
from services.recognizer.perception.settings import PerceptionSettings
from services.recognizer.settings import RecognizerSettings
from shared import keys
from shared.schemas import Frame
from shared.service import ServiceContext
from shared.settings import NetworkSettings
from shared.transport import open_transport
from tests.helpers import RouterProc

pytestmark = pytest.mark.slow  # a router process


class _StubPipeline:
    """What run_recognizer uses of RecognitionPipeline when no observation comes: the FSM."""

    def __init__(self, settings: RecognizerSettings, session: str) -> None:
        self.fsm = ActionFSM(FSMConfig())
        self.decision = self.fsm.decision()


class _SlowPerceiver:
    """Loads until released, as MediaPipe + YOLO take seconds; records where and whether closed."""

    started = threading.Event()
    release = threading.Event()
    closed = threading.Event()
    in_daemon_thread: bool | None = None

    def __init__(self, settings: PerceptionSettings) -> None:
        type(self).in_daemon_thread = threading.current_thread().daemon
        self.started.set()
        self.release.wait(10)

    def close(self) -> None:
        self.closed.set()


@pytest.fixture
def stubs(monkeypatch):
    from services.recognizer.perception import perceiver

    monkeypatch.setattr(service, "RecognitionPipeline", _StubPipeline)
    monkeypatch.setattr(perceiver, "Perceiver", _SlowPerceiver)
    for event in (_SlowPerceiver.started, _SlowPerceiver.release, _SlowPerceiver.closed):
        event.clear()
    yield
    _SlowPerceiver.release.set()  # never leave a loader thread waiting


async def _until(predicate, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        await asyncio.sleep(0.02)


def _frame(seq: int) -> Frame:
    return Frame(
        session="pl", seq=seq, capture_time=time.time(), width=4, height=4, encoding="bgr8", data=bytes(48)
    )


async def test_a_stop_while_perception_loads_neither_waits_for_it_nor_leaks_it(
    router: RouterProc, stubs
) -> None:
    """The perceiver was loaded with asyncio.to_thread: "recognizer stopped" was logged at once,
    but asyncio.run waited for that worker at exit (the process lingered 1.4-2.8 s past the 2 s
    promise), and the perceiver it loaded was never closed."""
    net = NetworkSettings(connect=[router.endpoint], session_id="pl")
    async with open_transport(net, "recognizer", alive=False) as t:
        ctx = ServiceContext(name="recognizer", transport=t, stop=asyncio.Event())
        task = asyncio.create_task(service.run_recognizer(ctx, RecognizerSettings(), PerceptionSettings()))
        try:
            await _until(lambda: ctx.announced)
            frames = t.publisher(keys.FRAME)
            seq = 0
            while not _SlowPerceiver.started.is_set():  # the first frame starts the load
                frames.put(_frame(seq))
                seq += 1
                await asyncio.sleep(0.05)
                assert seq < 200, "perception never started loading"
            ctx.stop.set()
            await asyncio.wait_for(task, 2.0)
            # asyncio.to_thread's workers are not daemon threads: asyncio.run joins them at exit
            assert _SlowPerceiver.in_daemon_thread is True
            assert not _SlowPerceiver.closed.is_set()
            _SlowPerceiver.release.set()  # the load finishes after the service stopped ...
            assert _SlowPerceiver.closed.wait(2.0)  # ... and what it loaded is closed
        finally:
            ctx.stop.set()
            _SlowPerceiver.release.set()
            await asyncio.gather(task, return_exceptions=True)


async def test_a_closed_stdout_does_not_fail_the_recognizer(router: RouterProc, stubs, monkeypatch) -> None:
    """`teleop recognizer | true`: the ready line raised BrokenPipeError and the service ended
    "recognizer failed" (rc 1)."""
    r, w = os.pipe()
    os.close(r)
    stream = os.fdopen(w, "w")
    monkeypatch.setattr(sys, "stdout", stream)
    net = NetworkSettings(connect=[router.endpoint], session_id="pl")
    try:
        async with open_transport(net, "recognizer", alive=False) as t:
            ctx = ServiceContext(name="recognizer", transport=t, stop=asyncio.Event())
            task = asyncio.create_task(
                service.run_recognizer(ctx, RecognizerSettings(perception=False), PerceptionSettings())
            )
            await _until(lambda: ctx.announced)
            await asyncio.sleep(0.3)
            assert not task.done(), task.exception() if task.done() else None
            ctx.stop.set()
            await asyncio.wait_for(task, 2.0)  # raises if the body failed
    finally:
        monkeypatch.undo()
        stream.close()


def test_the_recognizer_warns_about_another_recognizer_and_the_robot_refuses_another_robot(
    monkeypatch,
) -> None:
    """Two recognizers on a session: the robot followed the newer epoch without a word."""
    import shared.service
    from services.cli import main

    seen: dict[str, object] = {}
    whys: dict[str, str] = {}

    def fake_run_service(name, net, body, announce="start", duplicates="allow", duplicates_why="") -> int:
        seen[name] = duplicates
        whys[name] = duplicates_why
        return 0

    monkeypatch.setattr(shared.service, "run_service", fake_run_service)
    for command in ("recognizer", "robot"):
        assert main([command, "--session-id", "x"]) == 0
    assert seen == {"recognizer": "warn", "robot": "refuse"}
    assert "the robot follows the newer one ({newer})" in whys["recognizer"]
    assert "act on every command" in whys["robot"]
