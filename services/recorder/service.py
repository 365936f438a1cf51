"""The recorder: every message on `teleop/<session>/**` into one MCAP file.

    teleop record --out runs/session.mcap
    teleop record --out cam.mcap --keys 'robot/camera,robot/state' --session-id lab
    python -m services.recorder --out run.mcap

A service like the others (heartbeat, liveliness token `alive/recorder`, clean stop on Ctrl-C
or SIGTERM, which closes the file with its summary). One zenoh subscriber takes every sample on
its callback thread, stamps its receive time and queues the raw payload; a writer thread decodes
and validates it (a malformed one is counted and dropped, as every subscriber does), turns it
into JSON and appends it to the file: one channel per key, log time = receive time, publish
time = the message's own timestamp. A full queue drops and counts (`dropped` in the status line
and the heartbeat). Killed with SIGKILL, the file is still readable up to its last closed chunk
(services/recorder/writer.py), at most --flush-s old.
"""

from __future__ import annotations

import asyncio
import fnmatch
import logging
import queue
import threading
import time
from typing import Any

import zenoh

from services.recorder.settings import RecorderSettings
from services.recorder.writer import McapSink
from shared import keys
from shared.codec import CodecError, decode
from shared.logs import RateLimitedLog
from shared.service import ServiceContext, print_line

log = logging.getLogger("teleop.recorder")


class WallClock:
    """Unix time in ns that never goes back: a wall-clock anchor plus the monotonic clock, so
    each channel's log times increase even across an NTP step during the recording."""

    def __init__(self) -> None:
        self._wall = time.time_ns()
        self._mono = time.monotonic_ns()

    def __call__(self) -> int:
        return self._wall + (time.monotonic_ns() - self._mono)


class Recorder:
    """Zenoh samples -> bounded queue -> writer thread -> McapSink. Thread-safe counters."""

    def __init__(self, sink: McapSink, session: str, globs: list[str], queue_size: int) -> None:
        self.sink = sink
        self.session = session
        self.globs = list(globs)
        self.clock = WallClock()
        self.received = 0
        self.dropped = 0
        self.bad = 0
        self.failed = 0
        self.started = time.monotonic()
        self._queue: queue.Queue[tuple[str, bytes, int] | None] = queue.Queue(maxsize=queue_size)
        self._badlog = RateLimitedLog(log, 5.0)
        self._sub: Any = None
        self._thread = threading.Thread(target=self._run, name="recorder-writer")
        self._thread.start()
        self._finished = False
        self._lock = threading.Lock()

    def wanted(self, stream: str) -> bool:
        return any(fnmatch.fnmatchcase(stream, g) for g in self.globs)

    # zenoh thread ---------------------------------------------------------------------------
    def on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind != zenoh.SampleKind.PUT:
            return
        t = self.clock()
        stream = keys.stream_of(self.session, str(sample.key_expr))
        if not self.wanted(stream):
            return
        self.received += 1
        try:
            self._queue.put_nowait((stream, sample.payload.to_bytes(), t))
        except queue.Full:
            self.dropped += 1
            self._badlog.warning("recorder queue full (%d): dropped a message on %s", self.dropped, stream)

    def attach(self, session: zenoh.Session) -> str:
        """Subscribe to the session's keys; returns the key expression."""
        expr = keys.key(self.session, "**")
        self._sub = session.declare_subscriber(expr, zenoh.handlers.Callback(self.on_sample, indirect=True))
        return expr

    def detach(self) -> None:
        if self._sub is not None:
            try:
                self._sub.undeclare()
            except zenoh.ZError:
                pass
            self._sub = None

    # writer thread --------------------------------------------------------------------------
    def _run(self) -> None:
        sink = self.sink
        while True:
            try:
                item = self._queue.get(timeout=0.1)
            except queue.Empty:
                sink.tick()
                continue
            if item is None:
                return
            stream, payload, t = item
            try:
                msg = decode(payload)
            except CodecError as exc:
                self._drop(stream, str(exc))
                continue
            if msg.session != self.session:
                self._drop(stream, f"wrong_session: message says {msg.session!r}, its key {self.session!r}")
                continue
            try:
                sink.write(stream, msg, t, len(payload))
            except Exception as exc:  # a message JSON cannot hold: counted, the recording goes on
                self.failed += 1
                self._badlog.warning("could not record a message on %s: %r", stream, exc)
            sink.tick()

    def _drop(self, stream: str, reason: str) -> None:
        self.bad += 1
        self._badlog.warning("dropped bad payload on %s (%d so far): %s", stream, self.bad, reason)

    # any thread ------------------------------------------------------------------------------
    def counters(self) -> dict[str, int]:
        return {
            "received": self.received,
            "written": self.sink.messages,
            "dropped": self.dropped,
            "bad": self.bad,
            "failed": self.failed,
            "queued": self._queue.qsize(),
            "file_bytes": self.sink.size,
        }

    def status_line(self) -> str:
        dur = time.monotonic() - self.started
        return (
            f"recording {self.sink.path}: {self.sink.messages} messages on {len(self.sink.counts)} "
            f"channels, {self.sink.size / 1e6:.1f} MB, {dur:.0f} s, dropped {self.dropped}, bad {self.bad}"
        )

    def finish(self) -> None:
        """Stop receiving, write what is queued, close the file with its summary (idempotent)."""
        with self._lock:
            if self._finished:
                return
            self._finished = True
            self.detach()
            self._queue.put(None)
            self._thread.join()
            counters = self.counters()
            self.sink.close(counters)
            log.info(
                "recording closed: %s, %d messages, %.1f MB, %.0f s, dropped %d, bad %d",
                self.sink.path,
                self.sink.messages,
                self.sink.size / 1e6,
                time.monotonic() - self.started,
                self.dropped,
                self.bad,
            )


def open_recorder(s: RecorderSettings, session: str) -> Recorder:
    """Create the file (ValueError naming it when it cannot be) and start the writer thread."""
    if not s.out:
        raise ValueError("--out FILE.mcap is required (the recording to write)")
    sink = McapSink(
        s.out,
        session,
        chunk_size=s.chunk_kib * 1024,
        compression=s.compression,
        flush_s=s.flush_s,
        overwrite=s.overwrite,
        metadata={"keys": ",".join(s.keys), "started": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())},
    )
    return Recorder(sink, session, s.keys, s.queue_size)


async def run_recorder(ctx: ServiceContext, s: RecorderSettings, rec: Recorder) -> None:
    """The service body: record until stopped, then close the file."""
    expr = rec.attach(ctx.transport.session)
    log.info("recording %s (streams %s) into %s", expr, ",".join(s.keys), rec.sink.path)
    print_line(f"recorder ready: {rec.sink.path}")
    try:
        while True:
            ctx.counters.update(rec.counters())
            if await ctx.sleep(s.status_period_s):
                break
            log.info("%s", rec.status_line())
    finally:
        await asyncio.to_thread(rec.finish)
        ctx.counters.update(rec.counters())
