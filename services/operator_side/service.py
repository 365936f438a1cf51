"""The operator side: streams the operator camera (or a keypoint source) and shows the robot's feedback.

    teleop operator --source synthetic --script demo
    teleop operator --source video --input kitchen.mp4
    teleop operator --source session --input runs/data/test/script_0000.npz
    python -m services.operator_side --source camera --input 0

Keypoint sources publish Observations (perception is skipped; everything after it is the same);
image sources publish JPEG Frames. Publishing is paced at the source's rate (a warning says when
it stays well below it); items are read in a thread of their own, so a slow source never holds
up the heartbeats or a stop. The robot's state and camera and the recognizer's output come back
and are summarised in one log line a second ("recognizer silent 8 s" once one stops).
"""

from __future__ import annotations

import asyncio
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from services.operator_side.settings import FEEDBACK_STALE_S, FRAME_MAX_SIDE, OperatorSettings
from services.operator_side.sources import ImageItem, KeypointItem, Source, SourceError, open_source
from shared import keys
from shared.logs import RateLimitedLog
from shared.pacing import Pacer
from shared.schemas import CameraFrame, Frame, Observation, Recognition, RobotState
from shared.service import ServiceContext

log = logging.getLogger("teleop.operator")

#: Room left in Frame.MAX_BYTES for the fields around the JPEG (session, times, sizes: ~100 B).
FRAME_ENVELOPE_BYTES = 64 * 1024
#: Qualities tried, below --jpeg-quality, when a frame's JPEG is over the Frame limit.
FALLBACK_JPEG_QUALITIES = (70, 50, 30, 10)
#: Streaming below this share of the set rate over RATE_WINDOW_S is warned about (at most every
#: RATE_WARNING_PERIOD_S): the pacer only counted it, in the summary at exit.
RATE_FLOOR = 0.8
RATE_WINDOW_S = 5.0
RATE_WARNING_PERIOD_S = 30.0


def recognition_text(rec: Recognition | None) -> str:
    """What the recognizer says now, for one-line status output (operator and demo)."""
    if rec is None:
        return "recognizer -"
    if rec.label is None and rec.window_fill >= rec.ready_fill:  # classified yet no label: not filling
        return f"not recognising (window not classifiable: {rec.fsm_reason or 'operator out of view?'})"
    if rec.label is None:
        return f"window {rec.window_fill * 100:3.0f}% ({rec.fsm_reason or 'filling'})"
    return f"recognised {rec.label:5s} {rec.confidence:.2f}"


def fsm_text(rec: Recognition | None) -> str:
    """The FSM's state as carried by a Recognition: idle, confirming X (n/K), executing X, hold."""
    if rec is None:
        return "-"
    if rec.fsm_state == "confirming":
        return f"confirming {rec.fsm_action} ({rec.fsm_count}/{rec.fsm_needed})"
    return f"{rec.fsm_state} {rec.fsm_action}" if rec.fsm_action else rec.fsm_state


class Feedback:
    """The latest of what comes back to the operator, for the status line (and the console).

    Each stream's arrival time is kept: a recognizer or robot that died must not go on being
    reported as "executing push" with a latency that grows by a second a line."""

    STREAMS = ("recognition", "state", "camera")

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self.clock = clock
        self.recognition: Recognition | None = None
        self.state: RobotState | None = None
        self.camera: CameraFrame | None = None
        self.camera_frames = 0
        self.received: dict[str, float] = {}  # attribute -> clock() at arrival
        self._listeners: dict[str, list[Callable[[Any], None]]] = {a: [] for a in self.STREAMS}

    def listen(self, attr: str, handle: Callable[[Any], None]) -> None:
        """Also hand each message of `attr` to `handle` (the console): one subscription and one
        decode per stream in the operator process, however many readers it has."""
        self._listeners[attr].append(handle)

    def take(self, attr: str, msg: Any) -> None:
        """A message arrived: attr is "recognition", "state" or "camera"."""
        setattr(self, attr, msg)
        self.received[attr] = self.clock()
        if attr == "camera":
            self.camera_frames += 1
        for handle in self._listeners[attr]:
            try:
                handle(msg)
            except Exception:  # one odd message must not stop the status line or the other readers
                log.exception("a reader of the %s stream could not take a message", attr)

    def silent_s(self, attr: str) -> float | None:
        """How long the stream has been silent, when longer than FEEDBACK_STALE_S (else None)."""
        t = self.received.get(attr)
        if t is None:
            return None
        age = self.clock() - t
        return age if age > FEEDBACK_STALE_S else None

    def line(self, sent: int) -> str:
        r, s = self.recognition, self.state
        rec_silent = self.silent_s("recognition")
        if rec_silent is not None:
            recognition = f"recognizer silent {rec_silent:.0f} s"
        else:
            recognition = f"{recognition_text(r)} | fsm {fsm_text(r)}"
        robot_silent = self.silent_s("state")
        if robot_silent is not None:
            robot = f"robot silent {robot_silent:.0f} s"
        elif s is None:
            robot = "robot: -"
        else:
            robot = f"robot {s.mode}{' ' + s.executing if s.executing else ''} {s.progress * 100:3.0f}%"
            if r is not None and rec_silent is None:
                robot += f" lat {max(0.0, (time.time() - r.frame_time)) * 1e3:4.0f}ms"
        camera = f"camera {self.camera_frames}"
        camera_silent = self.silent_s("camera")
        if camera_silent is not None:
            camera += f" (silent {camera_silent:.0f} s)"
        return f"sent {sent:5d} | {recognition} | {robot} | {camera}"


def _fit(img: np.ndarray, max_width: int) -> np.ndarray:
    """Scaled down (aspect kept) to at most max_width wide and FRAME_MAX_SIDE on either side:
    Frame refuses larger, and a 200x9000 video failed with a raw validation error on height."""
    import cv2

    h, w = img.shape[:2]
    scale = min(1.0, max_width / w, FRAME_MAX_SIDE / w, FRAME_MAX_SIDE / h)
    if scale >= 1.0:
        return img
    size = (max(1, min(round(w * scale), max_width)), max(1, min(round(h * scale), FRAME_MAX_SIDE)))
    return cv2.resize(img, size, interpolation=cv2.INTER_AREA)


def _jpeg(img: np.ndarray, quality: int) -> bytes:
    import cv2

    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes()


def _encode_jpeg(
    img: np.ndarray, quality: int, max_width: int, source: str = "the source"
) -> tuple[bytes, int, int, int]:
    """(JPEG, width, height, quality used). Over the Frame limit, lower qualities are tried
    (every receiver drops a larger Frame as too_large, while this side counted it as sent);
    SourceError when even the lowest does not fit."""
    img = _fit(img, max_width)
    h, w = img.shape[:2]
    limit = Frame.MAX_BYTES - FRAME_ENVELOPE_BYTES
    for q in (quality, *(q for q in FALLBACK_JPEG_QUALITIES if q < quality)):
        data = _jpeg(img, q)
        if len(data) <= limit:
            return data, w, h, q
    raise SourceError(
        f"{source}: a {w}x{h} frame is {len(data)} bytes as JPEG even at quality {q}, over the "
        f"{limit}-byte frame limit: lower --max-width (now {max_width}) or --jpeg-quality"
    )


class RateWatch:
    """Notices a stream that stays well below its set rate (a slow read or encode): the pacer
    only counted the overruns, in the summary at exit.

    tick(now) once per item sent; it returns the achieved rate at the end of each RATE_WINDOW_S
    window in which it was below RATE_FLOOR of the set rate, else None."""

    def __init__(self, fps: float, window_s: float = RATE_WINDOW_S, floor: float = RATE_FLOOR) -> None:
        self.fps = fps
        self.window_s = window_s
        self.floor = floor
        self._start: float | None = None
        self._count = 0

    def tick(self, now: float) -> float | None:
        if self._start is None:
            self._start = now
            return None
        self._count += 1  # items since the window began (the first one opened it)
        elapsed = now - self._start
        if elapsed < self.window_s:
            return None
        rate = self._count / elapsed
        self._start, self._count = now, 0
        return rate if rate < self.floor * self.fps else None


class SourceReader:
    """Fetches a source's items in a daemon thread, one per request, so that a slow one (a
    synthetic script synthesised whole at its first item and at each --loop: idle:36000 took a
    minute, during which Ctrl-C and heartbeats waited) never blocks the event loop.

    Not the loop's default executor: asyncio.run waits for its threads at exit, and so would
    the service's stop. A daemon thread is left behind; the stream stops asking for items."""

    def __init__(self, items: Iterator[Any], stop: asyncio.Event) -> None:
        self._items = items
        self._loop = asyncio.get_running_loop()
        self._stopping = asyncio.ensure_future(stop.wait())
        self._requests: queue.SimpleQueue[asyncio.Future | None] = queue.SimpleQueue()
        self._thread = threading.Thread(target=self._run, name="operator-source", daemon=True)
        self._thread.start()

    async def next(self) -> Any:
        """The next item; None when the source ended or the service is stopping (the fetch
        under way, if any, finishes in the thread and is dropped)."""
        if self._stopping.done():
            return None
        fut = self._loop.create_future()
        self._requests.put(fut)
        await asyncio.wait({fut, self._stopping}, return_when=asyncio.FIRST_COMPLETED)
        if not fut.done():
            fut.cancel()
            return None
        return fut.result()

    def close(self) -> None:
        self._stopping.cancel()
        self._requests.put(None)

    def _run(self) -> None:
        while (fut := self._requests.get()) is not None:
            try:
                item, exc = next(self._items, None), None
            except Exception as e:  # a SourceError from the source: the stream raises it
                item, exc = None, e
            try:
                self._loop.call_soon_threadsafe(_settle, fut, item, exc)
            except RuntimeError:  # the loop is closed: the service is gone
                return
            if item is None:
                return


def _settle(fut: asyncio.Future, item: Any, exc: BaseException | None) -> None:
    if fut.done():  # cancelled: the stream stopped waiting
        return
    if exc is not None:
        fut.set_exception(exc)
    else:
        fut.set_result(item)


async def _wait_for_peers(ctx: ServiceContext, wanted: list[str], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    missing = set(wanted) - ctx.transport.peers
    if missing:
        log.info("waiting for %s", ", ".join(sorted(missing)))
    while missing and time.monotonic() < deadline:
        if await ctx.sleep(0.05):
            return False
        missing = set(wanted) - ctx.transport.peers
    if missing:
        log.warning("%s not seen after %.0f s; streaming anyway", ", ".join(sorted(missing)), timeout)
    return True


class _Sender:
    """Publishes the items of one source: keypoints as Observations, images as JPEG Frames."""

    def __init__(self, ctx: ServiceContext, source: Source, s: OperatorSettings, pacer: Pacer) -> None:
        self.t = ctx.transport
        self.source = source
        self.settings = s
        self.pacer = pacer
        self.obs_pub = self.t.publisher(keys.OBSERVATION)
        self.frame_pub = self.t.publisher(keys.FRAME)
        self.quality_log = RateLimitedLog(log, RATE_WARNING_PERIOD_S)

    def send(self, item: KeypointItem | ImageItem, seq: int) -> None:
        now = time.time()
        if isinstance(item, KeypointItem):
            self.obs_pub.put(
                Observation(
                    session=self.t.session_id,
                    seq=seq,
                    frame_time=now,
                    nodes=item.nodes,
                    confidence=item.confidence,
                    source=self.source.observation_source,  # type: ignore[arg-type]
                    truth=item.label,
                )
            )
            return
        s = self.settings
        with self.pacer.section("encode"):
            data, w, h, q = _encode_jpeg(item.image, s.jpeg_quality, s.max_width, self.source.name)
        if q != s.jpeg_quality:
            self.quality_log.warning(
                "%s: %dx%d frames are over the frame limit at --jpeg-quality %d: sent at quality %d "
                "(lower --jpeg-quality or --max-width)",
                self.source.name,
                w,
                h,
                s.jpeg_quality,
                q,
            )
        self.frame_pub.put(
            Frame(
                session=self.t.session_id,
                seq=seq,
                capture_time=now,
                width=w,
                height=h,
                encoding="jpeg",
                data=data,
                truth=item.label,
            )
        )


async def stream(ctx: ServiceContext, source: Source, s: OperatorSettings, feedback: Feedback) -> int:
    pacer = Pacer("operator", source.fps)
    sender = _Sender(ctx, source, s, pacer)
    rate = RateWatch(source.fps)
    rate_log = RateLimitedLog(log, RATE_WARNING_PERIOD_S)
    sent = 0
    log.info("streaming %s source at %.1f fps", source.kind, source.fps)
    reader = SourceReader(source.items(), ctx.stop)
    try:
        while not ctx.stop.is_set():
            with pacer.section("read"):
                item = await reader.next()
            if item is None:
                break
            sender.send(item, sent)
            sent += 1
            ctx.counters["sent"] = sent
            achieved = rate.tick(time.monotonic())
            if achieved is not None:
                rate_log.warning(
                    "streaming at %.1f fps over the last %.0f s, below the set %.1f fps: reading or "
                    "encoding the source is too slow (%s)",
                    achieved,
                    RATE_WINDOW_S,
                    source.fps,
                    pacer.summary(),
                )
            await pacer.wait()
    finally:
        reader.close()
    ended = "stopped" if ctx.stop.is_set() else "source ended"
    log.info("%s after %d frames; %s", ended, sent, pacer.summary())
    return sent


async def run_operator(
    ctx: ServiceContext, s: OperatorSettings, fps_explicit: bool, source: Source | None = None
) -> None:
    """The service body; `source` is the one the CLI opened before joining the network (opened
    here when None). It is closed when the body ends."""
    t = ctx.transport
    if source is None:
        source = open_source(s, fps_explicit)
    feedback = Feedback()
    sent_box = [0]

    async def follow(stream_name: str, msg_type, attr: str) -> None:
        sub = t.subscribe(stream_name, msg_type, policy="latest")
        async for msg in sub:
            feedback.take(attr, msg)

    async def status() -> None:
        while not await ctx.sleep(s.status_period_s):
            sent_box[0] = ctx.counters.get("sent", 0)
            log.info("%s", feedback.line(sent_box[0]))

    tasks = [
        asyncio.create_task(follow(keys.RECOGNITION, Recognition, "recognition")),
        asyncio.create_task(follow(keys.STATE, RobotState, "state")),
        asyncio.create_task(follow(keys.CAMERA, CameraFrame, "camera")),
        asyncio.create_task(status()),
    ]
    console = None
    if s.console:
        from services.operator_side.console import Console

        console = Console(ctx, s, feedback)
    try:
        if console is not None:
            await console.start()  # inside the try: a failed start still stops what it started
        if await _wait_for_peers(ctx, s.wait_for, s.wait_timeout_s):
            await stream(ctx, source, s, feedback)
            ctx.status = "done"  # heartbeats now tell the demo (and anyone watching) the source ended
            if s.linger_s and not ctx.stop.is_set():
                await ctx.sleep(s.linger_s)
            if console is not None and not ctx.stop.is_set():
                await ctx.stop.wait()  # the console keeps serving until stopped
    finally:
        source.close()
        for task in tasks:
            task.cancel()
        if console is not None:
            await console.stop()
