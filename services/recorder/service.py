"""The recorder: every message on `teleop/<session>/**` into one MCAP file.

    teleop record --out runs/session.mcap
    teleop record --out cam.mcap --keys 'robot/camera,robot/state' --session-id lab
    python -m services.recorder --out run.mcap

A service like the others (heartbeat, liveliness token `alive/recorder`, clean stop on Ctrl-C
or SIGTERM, which closes the file with its summary). It subscribes over a zenoh session of its
own for each stream of the wire contract, for each known service's heartbeats and for other
services' heartbeats (`--links stream`): every
stream but the commands is best-effort, and the router drops a best-effort message for a link
whose send queue (two batches; each express message is a batch) stays full for over 1 ms, which
a single link carrying every stream hit whenever several streams arrived at once (bench/
record.py). `--links one` is the single `teleop/<session>/**` subscription, which also records
streams this version does not know. Each subscriber takes a sample on its callback thread,
stamps its receive time and queues the raw payload (under one lock, so the queue, and so the
file, is in receive-time order); a writer thread decodes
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
from shared.transport import open_session

log = logging.getLogger("teleop.recorder")

#: Services whose heartbeats get a link of their own with --links stream (others share one).
BEATING = (*keys.SERVICES, "recorder", "replay")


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
        self._subs: list[Any] = []
        self._sessions: list[zenoh.Session] = []  # the links opened for this recorder (--links stream)
        self._in = threading.Lock()  # several callback threads: stamp, count and queue in one step
        self._own_link: frozenset[str] = frozenset()
        self._thread = threading.Thread(target=self._run, name="recorder-writer")
        self._thread.start()
        self._finished = False
        self._lock = threading.Lock()

    def wanted(self, stream: str) -> bool:
        return any(fnmatch.fnmatchcase(stream, g) for g in self.globs)

    # zenoh thread ---------------------------------------------------------------------------
    def on_sample(self, sample: zenoh.Sample) -> None:
        if sample.kind == zenoh.SampleKind.PUT:
            stream = keys.stream_of(self.session, str(sample.key_expr))
            if self.wanted(stream):
                self._take(stream, sample)

    def _on_other_heartbeat(self, sample: zenoh.Sample) -> None:
        """The `status/*` link: heartbeats of services without a link of their own."""
        if sample.kind == zenoh.SampleKind.PUT:
            stream = keys.stream_of(self.session, str(sample.key_expr))
            if stream not in self._own_link and self.wanted(stream):
                self._take(stream, sample)

    def _take(self, stream: str, sample: zenoh.Sample) -> None:
        payload = sample.payload.to_bytes()
        with self._in:
            t = self.clock()
            self.received += 1
            try:
                self._queue.put_nowait((stream, payload, t))
                return
            except queue.Full:
                self.dropped += 1
        self._badlog.warning("recorder queue full (%d): dropped a message on %s", self.dropped, stream)

    def link_streams(self, links: str) -> list[str]:
        """The stream expressions to subscribe to, one link each (see the module docstring)."""
        if links == "one":
            return ["**"]
        data = [st for st in keys.STREAMS if st != keys.ROBOT_API and self.wanted(st)]
        beats = [keys.HEARTBEAT.format(service=name) for name in BEATING]
        # the heartbeats of other services on one more link (it skips those above)
        return data + [st for st in beats if self.wanted(st)] + [keys.HEARTBEAT.format(service="*")]

    def attach(self, session: zenoh.Session, streams: list[str], open_link=None) -> list[str]:
        """Subscribe to `streams` (from link_streams): the first on `session`, each other on a
        session from `open_link()` (which the recorder closes when it finishes); returns the
        key expressions."""
        exprs = []
        self._own_link = frozenset(streams)
        for i, stream in enumerate(streams):
            link = session
            if i and open_link is not None:
                link = open_link()
                self._sessions.append(link)
            expr = keys.key(self.session, stream)
            other_beats = stream == keys.HEARTBEAT.format(service="*") and len(streams) > 1
            callback = self._on_other_heartbeat if other_beats else self.on_sample
            handler = zenoh.handlers.Callback(callback, indirect=True)
            self._subs.append(link.declare_subscriber(expr, handler))
            exprs.append(expr)
        return exprs

    def detach(self) -> None:
        for sub in self._subs:
            try:
                sub.undeclare()
            except zenoh.ZError:
                pass
        self._subs = []
        for link in self._sessions:
            try:
                link.close()
            except zenoh.ZError:
                pass
        self._sessions = []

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


def _open_link(t) -> zenoh.Session:
    """Another session to the router on the recorder's network settings (its TLS identity too),
    listening nowhere (the service's own session holds any --listen endpoint)."""
    link = open_session(t.settings.model_copy(update={"listen": []}), service=t.service)
    assert link is not None  # without a stop event it retries until it connects
    return link


async def run_recorder(ctx: ServiceContext, s: RecorderSettings, rec: Recorder) -> None:
    """The service body: record until stopped, then close the file."""
    t = ctx.transport
    streams = rec.link_streams(s.links)
    # the first stream on the service's own session, each other on a link of its own
    exprs = await asyncio.to_thread(rec.attach, t.session, streams, lambda: _open_link(t))
    log.info(
        "recording %s over %d link(s) (streams %s) into %s",
        ",".join(exprs),
        len(exprs),
        ",".join(s.keys),
        rec.sink.path,
    )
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
