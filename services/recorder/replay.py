"""Replaying a recording onto a session, and turning one into a keypoint session.

    teleop replay run.mcap --only operator --session-id fresh   # a recorded operator drives a new recognizer
    teleop replay run.mcap --speed 2 --loop
    teleop replay run.mcap --to-session runs/data/real/run.npz  # training data (teleop train / adapt)

Each message is republished at its recorded offset from the first (log time, divided by
--speed), on the same stream of the target session. Its own times (capture, frame, issue times)
are moved by the same shift, so to a recognizer or robot it is a live stream: the recognizer
drops an observation whose frame time is older than the last one's, and the robot a command
older than its time-to-live. With --loop each pass continues the sequence numbers and ids, for
the same reason. Heartbeats are never republished (a replayed recognizer heartbeat would keep a
robot's watchdog quiet), nor the robot API's requests (the recorder sees none). `--only
operator` keeps what the operator side published: frames, its keypoint observations (not the
recognizer's perception output) and the console's stop/resume.

Timing (the target: each message within 5 ms of its recorded offset, p99): one thread publishes
on a monotonic schedule fixed when a pass starts; it reads and decodes the file ahead, only in
the time between messages, sleeps to each message's time and spins the last SPIN_S, so a
wake-up is followed by the publish alone. While it runs, Python's GIL switch interval is
SWITCH_INTERVAL_S instead of 5 ms (how long another thread may keep a waking thread waiting),
and the objects that exist when it starts are frozen out of the garbage collector's scans. Each
stream goes out over a zenoh session of its own (see run_replay). The lateness it reports is
the wake-up's, against the schedule, just before each publish.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import gc
import logging
import math
import sys
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from services.recorder.reading import Recording, RecordingError, messages
from services.recorder.settings import ReplaySettings
from shared import keys
from shared.schemas import ACTION_CLASSES, N_NODES, Message, Observation
from shared.service import ServiceContext, print_line
from shared.sessions import SessionData, save_session
from shared.transport import Publisher, open_transport

log = logging.getLogger("teleop.replay")

OPERATOR_STREAMS = frozenset((keys.FRAME, keys.OBSERVATION, keys.OPERATOR_CONTROL))
#: What replay may publish: every data stream (heartbeats and the request/reply API are not).
DATA_STREAMS = frozenset(keys.STREAMS) - {keys.ROBOT_API}
#: Times (unix s) moved to the replay's clock; sequence numbers continued on each --loop pass.
TIME_FIELDS = ("capture_time", "frame_time", "time", "issued_time", "started_time")
SEQ_FIELDS = ("seq", "command_id", "recognition_seq")
#: The last stretch before a message's time is spun rather than slept: a sleep overshoots by
#: up to a millisecond or two on a loaded machine (the target is 5 ms at p99).
SPIN_S = 0.0005
#: A pass's first message is due this long after the pass starts (the first messages are
#: decoded meanwhile); with --loop, also the gap between one pass's last message and the next's first.
LEAD_S = 0.05
#: Messages decoded ahead of their time at most, and the least time to the next due message in
#: which one more is decoded (one takes ~0.1 ms; a new chunk's decompression a little more).
AHEAD = 512
DECODE_SLACK_S = 0.003
#: sys.setswitchinterval while replaying (Python's default is 5 ms).
SWITCH_INTERVAL_S = 0.0005


def from_operator(stream: str, msg: Message) -> bool:
    """Whether the operator side published it (the recognizer publishes perception's observations)."""
    if stream not in OPERATOR_STREAMS:
        return False
    return not (isinstance(msg, Observation) and msg.source == "perception")


def replay_streams(rec: Recording, only: str) -> set[str]:
    """The recorded streams to republish; RecordingError if there are none."""
    recorded = {ch.stream for ch in rec.channels.values() if ch.count}
    wanted = OPERATOR_STREAMS if only == "operator" else DATA_STREAMS
    streams = recorded & wanted
    if not streams:
        what = "operator messages" if only == "operator" else "data streams to replay"
        raise RecordingError(rec.path, f"has no {what} (it holds {', '.join(sorted(recorded)) or 'nothing'})")
    return streams


@dataclass
class ReplayStats:
    published: int = 0
    skipped: int = 0
    passes: int = 0
    lateness_s: list[float] = field(default_factory=list)

    def percentile_ms(self, q: float) -> float:
        return float(np.percentile(self.lateness_s, q) * 1e3) if self.lateness_s else 0.0

    def summary(self) -> str:
        if not self.lateness_s:
            return "nothing published"
        return (
            f"lateness vs the recorded timing p50 {self.percentile_ms(50):.2f} ms, "
            f"p99 {self.percentile_ms(99):.2f} ms, max {max(self.lateness_s) * 1e3:.2f} ms"
        )


@dataclass
class Upcoming:
    due: float  # time.monotonic() at which to publish it
    offset: float  # its recorded offset from the first message, s
    stream: str
    msg: Message


class Replayer:
    """Publishes a scanned recording with its timing; `run` blocks (call it off the event loop)."""

    def __init__(
        self,
        rec: Recording,
        publish: Callable[[str, Message], None],
        session: str,
        speed: float = 1.0,
        loop: bool = False,
        only: str = "all",
        stop: threading.Event | None = None,
    ) -> None:
        self.rec = rec
        self.publish = publish
        self.session = session
        self.speed = speed
        self.loop = loop
        self.only = only
        self.streams = replay_streams(rec, only)
        self.stop = stop or threading.Event()
        self.stats = ReplayStats()
        self.position_s = 0.0  # recording time of the last message published
        self._seq_span: dict[str, tuple[int, int]] = {}

    def _shift(self, msg: Message, wall0: float, rec0: float, k: int) -> None:
        msg.session = self.session
        for name in TIME_FIELDS:
            value = getattr(msg, name, None)
            if isinstance(value, float) and math.isfinite(value) and value > 0:
                setattr(msg, name, wall0 + (value - rec0) / self.speed)
        for name in SEQ_FIELDS:
            value = getattr(msg, name, None)
            if type(value) is not int:
                continue
            if k == 0:
                lo, hi = self._seq_span.get(name, (value, value))
                self._seq_span[name] = (min(lo, value), max(hi, value))
            else:
                lo, hi = self._seq_span.get(name, (0, 0))
                setattr(msg, name, value + k * (hi - lo + 1))

    def run(self) -> ReplayStats:
        """Replay (every pass with --loop) until the end or `stop`; see _pass for the timing."""
        rec0_ns = self.rec.start_ns
        k = 0
        switch = sys.getswitchinterval()
        # a thread that wants the GIL gets it after at most this long (5 ms by default): another
        # thread's work (the event loop's heartbeat) must not hold a wake-up for that long
        sys.setswitchinterval(SWITCH_INTERVAL_S)
        gc.freeze()  # what exists now (modules, the scan) is never scanned again by a collection
        try:
            while not self.stop.is_set():
                self._pass(k, rec0_ns)
                self.stats.passes += 1
                if not self.loop or self.stats.published == 0:
                    break
                k += 1
        finally:
            gc.unfreeze()
            sys.setswitchinterval(switch)
        return self.stats

    def _upcoming(self, k: int, mono0: float, wall0: float, rec0_ns: int) -> Iterator[Upcoming]:
        """The pass's messages, read, decoded, filtered and shifted, with their due times."""
        rec0 = rec0_ns / 1e9
        for info, record in messages(self.rec, self.streams):
            try:
                msg = info.decode(record.data)
            except ValueError as exc:
                self.stats.skipped += 1
                log.warning("skipped an unreadable message on %s: %s", info.topic, exc)
                continue
            if self.only == "operator" and not from_operator(info.stream, msg):
                continue
            self._shift(msg, wall0, rec0, k)
            offset = (record.log_time - rec0_ns) / 1e9
            yield Upcoming(mono0 + offset / self.speed, offset, info.stream, msg)

    def _pass(self, k: int, rec0_ns: int) -> None:
        """One pass on a monotonic schedule fixed at its start (a late message never moves the
        next one). Reading and decoding happen ahead, in the time between messages: the next
        message is decoded only while the first one waiting is at least DECODE_SLACK_S away, so
        the only work between a wake-up and its publish is the publish itself."""
        mono0 = time.monotonic() + LEAD_S
        wall0 = time.time() + LEAD_S
        upcoming = self._upcoming(k, mono0, wall0, rec0_ns)
        try:
            ahead: collections.deque[Upcoming] = collections.deque()
            more = True
            while more or ahead:
                if self.stop.is_set():
                    return
                if more and (
                    not ahead or (len(ahead) < AHEAD and ahead[0].due - time.monotonic() > DECODE_SLACK_S)
                ):
                    item = next(upcoming, None)
                    if item is None:
                        more = False
                    else:
                        ahead.append(item)
                    continue
                item = ahead.popleft()
                if self._wait_until(item.due):
                    return
                self.stats.lateness_s.append(time.monotonic() - item.due)
                self.publish(item.stream, item.msg)
                self.stats.published += 1
                self.position_s = item.offset
        finally:
            upcoming.close()  # the file, when stopped before the end

    def _wait_until(self, target: float) -> bool:
        """Sleep (then spin the last SPIN_S) until `target`; True when stopped meanwhile."""
        left = target - time.monotonic()
        if left > SPIN_S and self.stop.wait(left - SPIN_S):
            return True
        while time.monotonic() < target:
            pass
        return False


async def run_replay(ctx: ServiceContext, s: ReplaySettings, rec: Recording) -> None:
    """The service body: wait for the services named, replay, linger a moment for delivery.

    Each stream is published over a zenoh session (link) of its own, as the services it stands
    for each have theirs: on one link, messages of several streams due at once would fill its
    send queue (two batches; every express message is one) and wait for it, or be dropped."""
    t = ctx.transport
    streams = sorted(replay_streams(rec, s.only))
    links = t.settings.model_copy(update={"listen": []})
    async with contextlib.AsyncExitStack() as stack:
        pubs = {}
        for i, stream in enumerate(streams):
            link = t
            if i:
                link = await stack.enter_async_context(open_transport(links, t.service, alive=False))
            pubs[stream] = link.publisher(stream, reliable=stream == keys.COMMAND)
        await _replay(ctx, s, rec, pubs)


async def _replay(ctx: ServiceContext, s: ReplaySettings, rec: Recording, pubs: dict[str, Publisher]) -> None:
    t = ctx.transport
    stop = threading.Event()
    replayer = Replayer(
        rec, lambda stream, msg: pubs[stream].put(msg), t.session_id, s.speed, s.loop, s.only, stop
    )
    wanted = s.wait_for or (["recognizer"] if s.only == "operator" else [])
    if wanted and s.wait_timeout_s > 0:
        deadline = time.monotonic() + s.wait_timeout_s
        missing = set(wanted) - t.peers
        if missing:
            log.info("waiting for %s before replaying", ", ".join(sorted(missing)))
        while missing and time.monotonic() < deadline:
            if await ctx.sleep(0.05):
                return
            missing = set(wanted) - t.peers
        if missing:
            log.warning(
                "%s not seen after %.0f s; replaying anyway", ", ".join(sorted(missing)), s.wait_timeout_s
            )

    log.info(
        "replaying %s (%d messages, %.1f s%s) onto session %s at speed %g: %s",
        rec.path,
        rec.messages,
        rec.duration_s,
        ", truncated" if rec.truncated else "",
        t.session_id,
        s.speed,
        ",".join(sorted(replayer.streams)),
    )
    print_line(f"replay started: {rec.path}")
    job = asyncio.ensure_future(asyncio.to_thread(replayer.run))
    try:
        while not job.done():
            done, _ = await asyncio.wait({job}, timeout=s.status_period_s)
            ctx.counters["published"] = replayer.stats.published
            ctx.counters["late_p99_us"] = int(replayer.stats.percentile_ms(99) * 1e3)
            if not done:
                if ctx.stop.is_set():
                    stop.set()
                    continue
                log.info(
                    "replayed %d messages, %.1f / %.1f s (pass %d), %s",
                    replayer.stats.published,
                    replayer.position_s,
                    rec.duration_s,
                    replayer.stats.passes + 1,
                    replayer.stats.summary(),
                )
    finally:
        stop.set()
        await asyncio.wait({job})
    stats = job.result()
    ctx.status = "done"
    if not ctx.stop.is_set():
        await ctx.sleep(0.5)  # let the last puts reach the router before the session closes
    log.info("replay done: %d messages in %d pass(es), %s", stats.published, stats.passes, stats.summary())
    print_line(f"replay done: {stats.published} messages, lateness p99 {stats.percentile_ms(99):.2f} ms")


def to_session(rec: Recording, out: str | Path) -> SessionData:
    """The recording's observations as a keypoint session (labels from their `truth`, -1 where
    a message has none), saved to `out`. RecordingError when the file holds no observations."""
    obs: list[Observation] = []
    seen: set[tuple[str, int, float]] = set()
    for info, record in messages(rec, {keys.OBSERVATION}):
        msg = info.decode(record.data)
        if not isinstance(msg, Observation):
            continue
        ident = (msg.source, msg.seq, msg.frame_time)
        if ident not in seen:
            seen.add(ident)
            obs.append(msg)
    if not obs:
        raise RecordingError(
            rec.path,
            f"has no {keys.OBSERVATION} messages to make a keypoint session from (it holds "
            f"{', '.join(sorted(rec.by_stream())) or 'nothing'})",
        )
    obs.sort(key=lambda o: o.frame_time)
    nodes = np.stack([o.nodes.astype(np.float32) for o in obs])
    labels = np.array([o.truth if o.truth is not None else -1 for o in obs], dtype=np.int16)
    labels[(labels < -1) | (labels >= len(ACTION_CLASSES))] = -1
    confidence = None
    if all(o.confidence is not None for o in obs):
        confidence = np.stack([o.confidence for o in obs]).astype(np.float32).reshape(len(obs), N_NODES)
    gaps = np.diff([o.frame_time for o in obs])
    gaps = gaps[gaps > 0]
    fps = float(round(1.0 / float(np.median(gaps)), 2)) if gaps.size else 20.0
    data = SessionData(
        nodes=nodes,
        labels=labels,
        fps=fps,
        confidence=confidence,
        meta={
            "source": str(rec.path),
            "made_by": "teleop replay --to-session",
            "recorded_session": next(iter(rec.channels.values())).session,
            "sources": sorted({o.source for o in obs}),
            "labelled": bool((labels >= 0).any() or any(o.truth is not None for o in obs)),
            "truncated": rec.truncated or "",
        },
    )
    save_session(out, data)
    return data


if __name__ == "__main__":  # python -m services.recorder.replay == teleop replay
    import sys

    from services.cli import main_exit

    main_exit(["replay", *sys.argv[1:]])
