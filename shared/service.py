"""The lifecycle every service process shares: start, join the network, announce itself,
heartbeat, and shut down cleanly on SIGINT/SIGTERM within 2 s.

    async def body(ctx: ServiceContext) -> None:
        pub = ctx.transport.publisher(keys.STATE)
        while not ctx.stop.is_set():
            ...
            await ctx.sleep(0.02)

    sys.exit(run_service("robot", net_settings, body))

The body gets an open `Transport` (liveliness token declared, peers watched), an asyncio stop
event, and a `counters` dict whose values go out in every Heartbeat. When the body returns or
raises, or a signal arrives, the transport is closed and the process exits.

With `duplicates="refuse"` (the robot, the operator) or `"warn"` (the recognizer) a service looks for another
instance of itself on its session before declaring its token, and watches the heartbeats for
one started at the same moment: "refuse" exits 2, "warn" logs a warning and runs on. The
service says why in `duplicates_why` (this module names no service).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import sys
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Literal, TypeVar

from shared import keys
from shared.logs import silence_stream
from shared.schemas import Heartbeat
from shared.settings import NetworkSettings
from shared.transport import Transport, open_transport

log = logging.getLogger(__name__)

SHUTDOWN_GRACE_S = 1.5
#: How long the check for another instance waits for the router's answer (it takes ~1 ms).
ALIVE_CHECK_S = 1.0
T = TypeVar("T")

#: What a service does when another instance of it is alive on its session as it is about to
#: declare its own liveliness token: "refuse" to start (two robots both executed every command),
#: "warn" and start (a second recognizer: the robot follows the newer epoch), or "allow".
Duplicates = Literal["allow", "warn", "refuse"]
#: What the messages say when the service gives no `duplicates_why` of its own.
REFUSE_REASON = "two would both serve it"
DUPLICATE_EFFECT = "both act (the newer is {newer})"


def _refuse_reason(ctx: ServiceContext) -> str:
    return ctx.duplicates_why or REFUSE_REASON


def _effect(ctx: ServiceContext, newer: str) -> str:
    return (ctx.duplicates_why or DUPLICATE_EFFECT).format(newer=newer)


class AlreadyRunning(ValueError):
    """Another instance of this service is alive on the session: a setting (--session-id) to
    change, so a ValueError, which the service reports as bad input (exit 2)."""


def print_line(text: str) -> bool:
    """Print one line on stdout for whoever watches it ("robot ready", which scripts and tests
    wait for); False if stdout is gone.

    A reader that went away (`teleop robot | true`, a closed pipe) must not fail the service:
    the line is a courtesy and the log on stderr is the record. A BrokenPipeError here ended the
    robot with "robot failed", and before its clean-up ran. After a failure stdout points at
    /dev/null, so later lines and the flush at exit do not raise again."""
    try:
        print(text, flush=True)
        return True
    except (OSError, ValueError):  # ValueError: stdout was closed
        silence_stream(sys.stdout)
        return False


@dataclass
class ServiceContext:
    name: str
    transport: Transport
    stop: asyncio.Event
    counters: dict[str, int] = field(default_factory=dict)
    status: str = "ok"
    started_time: float = field(default_factory=time.time)
    announced: bool = False
    duplicates: Duplicates = "allow"
    #: The service's words for why two cannot run ("refuse"), or for what happens when both run
    #: ("warn"; {newer} becomes "this one" or "that one").
    duplicates_why: str = ""
    warned_older: bool = False  # an older instance was found and warned about (said once)

    async def ready(self) -> None:
        """Declare the liveliness token now (services started with announce="ready" call this once
        they can do their job, so peers waiting for them don't talk to a half-started process).

        First looks for another instance on the session (see `Duplicates`); raises
        AlreadyRunning when it finds one and the policy is "refuse"."""
        if self.announced:
            return
        await self._check_alone()
        self.transport.declare_alive()
        self.announced = True
        log.info("%s ready; liveliness %s", self.name, keys.alive_key(self.transport.session_id, self.name))

    async def _check_alone(self) -> None:
        if self.duplicates == "allow" or self.warned_older:  # (the heartbeat watch found it first)
            return
        t = self.transport
        # Our token is not declared yet, so our own name among the peers is another instance's.
        # Else ask the router: a blocking zenoh get (bounded by ALIVE_CHECK_S), so off the loop,
        # which keeps handling signals meanwhile.
        if self.name not in t.peers and not await asyncio.to_thread(
            t.alive_elsewhere, self.name, ALIVE_CHECK_S
        ):
            return
        key = keys.alive_key(t.session_id, self.name)
        if self.duplicates == "refuse":
            raise AlreadyRunning(
                f"another {self.name} is already alive on session {t.session_id!r} ({key}): "
                f"{_refuse_reason(self)}. Stop that one, or give this one a session of its own: "
                f"--session-id NAME (and the same --session-id to its peers). One that died or lost "
                f"the network in the last ~10 s (zenoh's lease) still counts: retry after that"
            )
        self.warned_older = True
        log.warning(
            "another %s is already alive on session %r (%s): both run, and %s. Stop one, or give "
            "each its own --session-id",
            self.name,
            t.session_id,
            key,
            _effect(self, "this one"),
        )

    async def sleep(self, seconds: float) -> bool:
        """Sleep, waking early on stop; returns True when the service should stop."""
        with contextlib.suppress(TimeoutError):
            await asyncio.wait_for(self.stop.wait(), seconds)
        return self.stop.is_set()


Body = Callable[[ServiceContext], Awaitable[None]]


async def _heartbeat(ctx: ServiceContext, hz: float) -> None:
    pub = ctx.transport.publisher(keys.HEARTBEAT.format(service=ctx.name))
    seq = 0
    while not ctx.stop.is_set():
        counters = {**ctx.transport.counters(), **ctx.counters}
        pub.put(
            Heartbeat(
                session=ctx.transport.session_id,
                service=ctx.name,
                pid=os.getpid(),
                seq=seq,
                time=time.time(),
                started_time=ctx.started_time,
                counters=counters,
                status=ctx.status,
            )
        )
        seq += 1
        if await ctx.sleep(1.0 / hz):
            break


async def _watch_duplicates(ctx: ServiceContext) -> None:
    """Catch what the liveliness check in `ready()` misses: two instances started at the same
    moment both look before either has declared its token (two robots started together both
    ran). Their heartbeats (pid, started_time) tell them apart: under "refuse" the newer one
    raises AlreadyRunning and stops; under "warn" each warns once per other instance, the older
    one included (it was silent while the robot turned to the newer one). Ends only by raising
    AlreadyRunning or being cancelled: serve stops the service when it ends."""
    sub = ctx.transport.subscribe(
        keys.HEARTBEAT.format(service=ctx.name), Heartbeat, policy="latest", maxsize=8, remote_only=True
    )
    me = (ctx.started_time, os.getpid())
    seen: set[tuple[float, int]] = set()
    async for hb in sub:
        other = (hb.started_time, hb.pid)
        if other not in seen and other != me:
            seen.add(other)
            _other_instance(ctx, hb, newer=other > me)
    await ctx.stop.wait()  # the subscription closed: that happens only at shutdown


def _other_instance(ctx: ServiceContext, hb: Heartbeat, newer: bool) -> None:
    """React to a heartbeat from another instance of this service (see _watch_duplicates)."""
    sid = ctx.transport.session_id
    if ctx.duplicates == "refuse" and not newer:
        raise AlreadyRunning(
            f"another {ctx.name} (pid {hb.pid}, started before this one) is serving session {sid!r} "
            f"too: this one stops ({_refuse_reason(ctx)}). "
            f"Give each a session of its own: --session-id NAME"
        )
    if ctx.duplicates == "refuse":
        log.warning(
            "another %s (pid %d) started on session %r just after this one: it stops itself",
            ctx.name,
            hb.pid,
            sid,
        )
    elif newer or not ctx.warned_older:
        ctx.warned_older = ctx.warned_older or not newer
        log.warning(
            "another %s (pid %d) is running on session %r, started %s this one: both run, and %s. "
            "Stop one, or give each its own --session-id",
            ctx.name,
            hb.pid,
            sid,
            "after" if newer else "before",
            _effect(ctx, "that one" if newer else "this one"),
        )


def _exit_code(name: str, body: asyncio.Task[None], asked_to_stop: bool) -> int:
    """0 done or stopped, 2 bad input (a ValueError says what), 1 any other failure: a body that
    raised during its clean-up, or was cancelled by something other than our stop, is a failure."""
    if body.cancelled():
        if asked_to_stop:
            return 0  # cut short at the end of the grace period
        log.error("%s: its main task was cancelled", name)
        return 1
    exc = body.exception()
    if isinstance(exc, ValueError):  # bad input (a file, a setting): its message says what
        log.error("%s: %s", name, exc)
        return 2
    if exc is not None:
        log.error("%s failed", name, exc_info=exc)
        return 1
    return 0


def _refusal(watchers: list[asyncio.Task[None]]) -> AlreadyRunning | None:
    """The AlreadyRunning a finished duplicate watcher raised, if it did."""
    for task in watchers:
        if task.done() and not task.cancelled() and isinstance(task.exception(), AlreadyRunning):
            return task.exception()  # type: ignore[return-value]
    return None


async def serve(
    name: str, net: NetworkSettings, body: Body, announce: str, policy: tuple[Duplicates, str]
) -> int:
    """run_service's body, in the event loop; `policy` is (duplicates, duplicates_why)."""
    duplicates, duplicates_why = policy
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    thread_stop = threading.Event()  # wakes the connect-retry loop, which runs off the event loop

    def request_stop(signame: str) -> None:
        if not stop.is_set():
            log.info("%s received: stopping %s", signame, name)
        stop.set()
        thread_stop.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError):
            loop.add_signal_handler(sig, request_stop, sig.name)

    log.info(
        "%s starting (pid %d, session %s, %s -> %s)",
        name,
        os.getpid(),
        net.session_id,
        net.mode,
        ",".join(net.connect) or "-",
    )
    try:
        async with open_transport(net, service=name, stop=thread_stop, alive=False) as transport:
            ctx = ServiceContext(
                name=name,
                transport=transport,
                stop=stop,
                duplicates=duplicates,
                duplicates_why=duplicates_why,
            )
            log.info("%s joined the network", name)
            if announce == "start":
                # Before watch_peers: a liveliness get made within a millisecond of declaring
                # the watch's subscriber (history=True) answers nothing (zenoh 1.x), and the
                # second robot did not see the first.
                try:
                    await ctx.ready()
                except AlreadyRunning as exc:
                    log.error("%s: %s", name, exc)
                    return 2
            transport.watch_peers()
            tasks = [
                asyncio.create_task(body(ctx), name=f"{name}-body"),
                asyncio.create_task(_heartbeat(ctx, net.heartbeat_hz), name=f"{name}-heartbeat"),
            ]
            watched = [tasks[0]]
            if duplicates != "allow":
                tasks.append(asyncio.create_task(_watch_duplicates(ctx), name=f"{name}-duplicates"))
                watched.append(tasks[-1])
            stopper = asyncio.create_task(stop.wait())
            await asyncio.wait([*watched, stopper], return_when=asyncio.FIRST_COMPLETED)
            refused = _refusal(watched[1:])
            if refused is not None:
                log.error("%s: %s", name, refused)
            asked_to_stop = stop.is_set() or refused is not None  # not the body ending by itself
            stop.set()
            for watcher in watched[1:]:
                watcher.cancel()  # nothing to clean up: it must not hold the grace period
            # Give the body a moment to finish its own clean-up, then cancel what is left.
            pending = [t for t in tasks if not t.done()]
            if pending:
                _, still = await asyncio.wait(pending, timeout=SHUTDOWN_GRACE_S)
                for t in still:
                    t.cancel()
                await asyncio.gather(*still, return_exceptions=True)
            stopper.cancel()
            rc = 2 if refused is not None else _exit_code(name, tasks[0], asked_to_stop)
    except asyncio.CancelledError:
        log.info("%s stopped before joining the network", name)
        return 0
    log.info("%s stopped", name)
    return rc


def run_loop(coro: Awaitable[T]) -> T:
    """asyncio.run on uvloop when it is installed: its cross-thread wake-up (zenoh callback ->
    event loop) is several times cheaper than the default loop's, which is most of the
    transport's overhead over raw zenoh (bench/transport.py)."""
    try:
        import uvloop
    except ImportError:
        return asyncio.run(coro)  # type: ignore[arg-type]
    return uvloop.run(coro)  # type: ignore[arg-type]


def run_service(
    name: str,
    net: NetworkSettings,
    body: Body,
    announce: str = "start",
    duplicates: Duplicates = "allow",
    duplicates_why: str = "",
) -> int:
    """Run a service to completion in a fresh event loop; returns the exit code.

    announce="start" declares the liveliness token as soon as the network is joined; "ready"
    leaves it to the body (`await ctx.ready()`), for services with a slow start (model loading).
    `duplicates` says what to do about another instance alive on the session (`Duplicates`),
    `duplicates_why` why, in the service's words; a refused start exits 2."""
    if announce not in ("start", "ready"):
        raise ValueError(f"announce must be 'start' or 'ready', got {announce!r}")
    return run_loop(serve(name, net, body, announce, (duplicates, duplicates_why)))
