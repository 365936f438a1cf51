"""The operator service's loop without a network: the status line, reading sources off the event
loop, frames the wire contract accepts, the rate warning and the end-of-stream wording."""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import Iterator

import numpy as np
import pytest

from services.operator_side import service
from services.operator_side.service import (
    Feedback,
    RateWatch,
    _encode_jpeg,
    run_operator,
    stream,
)
from services.operator_side.settings import FEEDBACK_STALE_S, FRAME_MAX_SIDE, OperatorSettings
from services.operator_side.sources import KeypointItem, Source, SourceError
from shared import keys
from shared.schemas import ACTION_CLASSES, CameraFrame, Frame, Recognition, RobotState
from shared.service import ServiceContext

# ------------------------------------------------------------------------------ fakes


class _Silent:
    """A subscription on which nothing ever arrives."""

    def __aiter__(self) -> _Silent:
        return self

    async def __anext__(self) -> object:
        await asyncio.Event().wait()


class _Publisher:
    def __init__(self) -> None:
        self.sent: list[object] = []

    def put(self, msg: object) -> None:
        self.sent.append(msg)


class FakeTransport:
    session_id = "t"

    def __init__(self) -> None:
        self.peers: set[str] = set()
        self.pubs: dict[str, _Publisher] = {}

    def publisher(self, key: str, **_: object) -> _Publisher:
        return self.pubs.setdefault(key, _Publisher())

    def subscribe(self, *_: object, **__: object) -> _Silent:
        return _Silent()


def fake_ctx() -> ServiceContext:
    return ServiceContext(name="operator", transport=FakeTransport(), stop=asyncio.Event())  # type: ignore[arg-type]


class KeypointSource(Source):
    """Keypoints at `fps`; the first item takes `first_delay_s` (a long synthetic script is
    synthesised whole at its first item); `n` items, or for ever."""

    def __init__(self, first_delay_s: float = 0.0, n: int | None = None, fps: float = 50.0) -> None:
        self.fps = fps
        self.name = "test source"
        self.first_delay_s = first_delay_s
        self.n = n
        self.closed = threading.Event()

    def items(self) -> Iterator[KeypointItem]:
        time.sleep(self.first_delay_s)
        i = 0
        while self.n is None or i < self.n:
            yield KeypointItem(np.zeros((8, 2), np.float32), -1)
            i += 1

    def close(self) -> None:
        self.closed.set()


SETTINGS = OperatorSettings(wait_for=[], linger_s=0.0, status_period_s=10.0)

# ------------------------------------------------------------------------------ status line


class Clock:
    def __init__(self) -> None:
        self.t = 100.0

    def __call__(self) -> float:
        return self.t


def test_the_status_line_says_when_the_recognizer_and_robot_fall_silent() -> None:
    """Killed, they went on being reported as "recognised push 0.83 | fsm executing push |
    robot executing push 7% lat 7870ms", the latency growing by a second a line."""
    clock = Clock()
    fb = Feedback(clock=clock)
    now = time.time()
    fb.take(
        "recognition",
        Recognition(
            session="s", seq=1, frame_time=now, time=now, classes=list(ACTION_CLASSES), window_fill=1.0,
            window_size=40, fps=20.0, label="push", confidence=0.83, fsm_state="executing", fsm_action="push",
        ),
    )  # fmt: skip
    fb.take(
        "state",
        RobotState(
            session="s", time=now, joint_names=["j0"], positions=np.zeros(1), velocities=np.zeros(1),
            endpoint_position=np.zeros(3), endpoint_orientation=np.array([0.0, 0.0, 0.0, 1.0]),
            mode="executing", executing="push", progress=0.07,
        ),
    )  # fmt: skip
    fb.take("camera", CameraFrame(session="s", seq=0, time=now, width=2, height=2, data=b"x"))
    clock.t += FEEDBACK_STALE_S / 2
    fresh = fb.line(10)
    assert "recognised push  0.83" in fresh and "fsm executing push" in fresh
    assert "robot executing push" in fresh and " lat " in fresh and "silent" not in fresh
    clock.t += 8.0
    old = fb.line(11)
    assert "recognizer silent 8 s" in old and "robot silent 8 s" in old and "camera 1 (silent 8 s)" in old
    assert "push" not in old and " lat " not in old, old
    assert "recognizer -" in Feedback().line(0)  # nothing yet: not "silent"


# ------------------------------------------------------------------------------ reading off the loop


def test_a_slow_first_item_does_not_hold_up_the_stop(caplog: pytest.LogCaptureFixture) -> None:
    """idle:36000 synthesised for a minute inline, and Ctrl-C waited for it (62.7 s). The item is
    now fetched in a daemon thread: the stop acts at once, the event loop exits without waiting
    for the fetch (asyncio.run would join an executor's thread), and the source is closed."""
    src = KeypointSource(first_delay_s=5.0)

    async def main() -> tuple[float, ServiceContext]:
        ctx = fake_ctx()
        body = asyncio.create_task(run_operator(ctx, SETTINGS, False, src))
        await asyncio.sleep(0.3)  # the loop is free meanwhile (inline, this sleep took 5 s)
        t0 = time.monotonic()
        ctx.stop.set()
        await asyncio.wait_for(body, 2.0)
        return time.monotonic() - t0, ctx

    t0 = time.monotonic()
    with caplog.at_level(logging.INFO, logger="teleop.operator"):
        took, ctx = asyncio.run(main())
    total = time.monotonic() - t0
    assert took < 0.5, f"the stop took {took:.2f} s to act"
    assert total < 2.0, f"the event loop took {total:.2f} s to end (it waited for the fetch)"
    assert src.closed.is_set()
    assert any("stopped after 0 frames" in r.getMessage() for r in caplog.records), caplog.text


def test_a_source_that_ends_says_so_and_one_that_is_stopped_says_stopped(
    caplog: pytest.LogCaptureFixture,
) -> None:
    async def run(src: Source, stop_after_s: float | None) -> tuple[int, ServiceContext]:
        ctx = fake_ctx()
        if stop_after_s is not None:
            asyncio.get_running_loop().call_later(stop_after_s, ctx.stop.set)
        return await stream(ctx, src, SETTINGS, Feedback()), ctx

    with caplog.at_level(logging.INFO, logger="teleop.operator"):
        sent, ctx = asyncio.run(run(KeypointSource(n=3), None))
    assert sent == 3 and len(ctx.transport.pubs[keys.OBSERVATION].sent) == 3  # type: ignore[attr-defined]
    assert any("source ended after 3 frames" in r.getMessage() for r in caplog.records), caplog.text
    caplog.clear()
    with caplog.at_level(logging.INFO, logger="teleop.operator"):
        sent, _ = asyncio.run(run(KeypointSource(), 0.2))
    assert sent > 0
    messages = [r.getMessage() for r in caplog.records]
    assert any(f"stopped after {sent} frames" in m for m in messages), messages
    assert not any("source ended" in m for m in messages), messages


def test_an_error_from_the_source_reaches_the_stream() -> None:
    """A SourceError raised in the reader thread (an unreadable image) ends the stream with it."""

    class Broken(KeypointSource):
        def items(self) -> Iterator[KeypointItem]:
            yield KeypointItem(np.zeros((8, 2), np.float32), -1)
            raise SourceError("image x.png cannot be read")

    async def run() -> None:
        await stream(fake_ctx(), Broken(), SETTINGS, Feedback())

    with pytest.raises(SourceError, match="x.png"):
        asyncio.run(run())


# ------------------------------------------------------------------------------ frames on the wire


def test_frames_are_scaled_to_fit_both_sides_of_the_wire_limit() -> None:
    """Only the width was limited: a 200x9000 video failed on a raw validation error on height."""
    tall = np.full((9000, 200, 3), 100, np.uint8)
    data, w, h, q = _encode_jpeg(tall, 80, 640)
    assert h <= FRAME_MAX_SIDE and w <= 640 and q == 80
    Frame(session="s", seq=0, capture_time=0.0, width=w, height=h, data=data)  # accepted
    with pytest.raises(ValueError):
        Frame(session="s", seq=0, capture_time=0.0, width=FRAME_MAX_SIDE + 1, height=1, data=b"")
    with pytest.raises(ValueError, match="max_width"):
        OperatorSettings(max_width=FRAME_MAX_SIDE + 1)


def test_a_jpeg_over_the_frame_limit_is_sent_at_a_lower_quality_or_refused(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """2000x1500 noise at quality 100 made 5.9 MB JPEGs that every receiver dropped as too_large,
    while the operator counted them as sent."""
    noise = np.random.default_rng(0).integers(0, 256, (1500, 2000, 3), dtype=np.uint8)
    data, w, h, q = _encode_jpeg(noise, 100, 2000)
    assert (w, h) == (2000, 1500)
    assert q < 100 and len(data) <= Frame.MAX_BYTES - service.FRAME_ENVELOPE_BYTES
    monkeypatch.setattr(Frame, "MAX_BYTES", service.FRAME_ENVELOPE_BYTES + 1000)
    with pytest.raises(SourceError, match=r"video file n\.avi.*--max-width \(now 2000\).*--jpeg-quality"):
        _encode_jpeg(noise, 100, 2000, "video file n.avi")


# ------------------------------------------------------------------------------ rate


def test_the_rate_watch_reports_a_stream_well_below_its_set_rate() -> None:
    """Falling behind was only in the pacer's summary at exit."""
    on_time = RateWatch(20.0)
    assert [r for k in range(301) if (r := on_time.tick(k / 20.0)) is not None] == []
    slow = RateWatch(20.0)  # 14 fps: below 80 % of 20
    reports = [r for k in range(141) if (r := slow.tick(k / 14.0)) is not None]
    assert len(reports) == 2 and reports[0] == pytest.approx(14.0, rel=0.05)  # one per 5 s window
    slight = RateWatch(20.0)  # 17 fps: within 80 %
    assert [r for k in range(171) if (r := slight.tick(k / 17.0)) is not None] == []
