"""The operator side: streams the operator camera (or a keypoint source) and shows the robot's feedback.

    teleop operator --source synthetic --script demo
    teleop operator --source video --input kitchen.mp4
    teleop operator --source session --input runs/data/test/script_0000.npz
    python -m services.operator_side --source camera --input 0

Keypoint sources publish Observations (perception is skipped; everything after it is the same);
image sources publish JPEG Frames. Publishing is paced at the source's rate. The robot's state
and camera and the recognizer's output come back and are summarised in one log line a second.
"""

from __future__ import annotations

import asyncio
import logging
import time

import numpy as np

from services.operator_side.settings import OperatorSettings
from services.operator_side.sources import ImageItem, KeypointItem, Source, open_source
from shared import keys
from shared.pacing import Pacer
from shared.schemas import CameraFrame, Frame, Observation, Recognition, RobotState
from shared.service import ServiceContext

log = logging.getLogger("teleop.operator")


def recognition_text(rec: Recognition | None) -> str:
    """What the recognizer says now, for one-line status output (operator and demo)."""
    if rec is None:
        return "recognizer -"
    if rec.label is None and rec.window_fill >= 1.0:  # full, yet not classifiable: not filling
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
    """The latest of what comes back to the operator, for the status line (and the console)."""

    def __init__(self) -> None:
        self.recognition: Recognition | None = None
        self.state: RobotState | None = None
        self.camera: CameraFrame | None = None
        self.camera_frames = 0

    def line(self, sent: int) -> str:
        r, s = self.recognition, self.state
        if s is None:
            robot = "robot: -"
        else:
            robot = f"robot {s.mode}{' ' + s.executing if s.executing else ''} {s.progress * 100:3.0f}%"
            if r is not None:
                robot += f" lat {max(0.0, (time.time() - r.frame_time)) * 1e3:4.0f}ms"
        return f"sent {sent:5d} | {recognition_text(r)} | fsm {fsm_text(r)} | {robot} | camera {self.camera_frames}"


def _encode_jpeg(img: np.ndarray, quality: int, max_width: int) -> tuple[bytes, int, int]:
    import cv2

    h, w = img.shape[:2]
    if w > max_width:
        scale = max_width / w
        img = cv2.resize(img, (max_width, round(h * scale)), interpolation=cv2.INTER_AREA)
        h, w = img.shape[:2]
    ok, buf = cv2.imencode(".jpg", img, [cv2.IMWRITE_JPEG_QUALITY, quality])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return buf.tobytes(), w, h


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


async def stream(ctx: ServiceContext, source: Source, s: OperatorSettings, feedback: Feedback) -> int:
    t = ctx.transport
    obs_pub = t.publisher(keys.OBSERVATION)
    frame_pub = t.publisher(keys.FRAME)
    pacer = Pacer("operator", source.fps)
    sent = 0
    log.info("streaming %s source at %.1f fps", source.kind, source.fps)
    loop = asyncio.get_running_loop()
    it = source.items()
    while not ctx.stop.is_set():
        with pacer.section("read"):
            item = (
                await loop.run_in_executor(None, next, it, None)
                if source.kind == "images"
                else next(it, None)
            )
        if item is None:
            break
        now = time.time()
        if isinstance(item, KeypointItem):
            obs = Observation(
                session=t.session_id,
                seq=sent,
                frame_time=now,
                nodes=item.nodes,
                confidence=item.confidence,
                source=source.observation_source,  # type: ignore[arg-type]
                truth=item.label,
            )
            obs_pub.put(obs)
        else:
            assert isinstance(item, ImageItem)
            with pacer.section("encode"):
                data, w, h = _encode_jpeg(item.image, s.jpeg_quality, s.max_width)
            frame_pub.put(
                Frame(
                    session=t.session_id,
                    seq=sent,
                    capture_time=now,
                    width=w,
                    height=h,
                    encoding="jpeg",
                    data=data,
                    truth=item.label,
                )
            )
        sent += 1
        ctx.counters["sent"] = sent
        await pacer.wait()
    log.info("source ended after %d frames; %s", sent, pacer.summary())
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
            setattr(feedback, attr, msg)
            if attr == "camera":
                feedback.camera_frames += 1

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
