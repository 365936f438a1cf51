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
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import signal
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import TypeVar

from shared import keys
from shared.schemas import Heartbeat
from shared.settings import NetworkSettings
from shared.transport import Transport, open_transport

log = logging.getLogger(__name__)

SHUTDOWN_GRACE_S = 1.5
T = TypeVar("T")


@dataclass
class ServiceContext:
    name: str
    transport: Transport
    stop: asyncio.Event
    counters: dict[str, int] = field(default_factory=dict)
    status: str = "ok"
    started_time: float = field(default_factory=time.time)
    announced: bool = False

    def ready(self) -> None:
        """Declare the liveliness token now (services started with announce="ready" call this once
        they can do their job, so peers waiting for them don't talk to a half-started process)."""
        if not self.announced:
            self.transport.declare_alive()
            self.announced = True
            log.info(
                "%s ready; liveliness %s", self.name, keys.alive_key(self.transport.session_id, self.name)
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


async def serve(name: str, net: NetworkSettings, body: Body, announce: str = "start") -> int:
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
            transport.watch_peers()
            ctx = ServiceContext(name=name, transport=transport, stop=stop)
            log.info("%s joined the network", name)
            if announce == "start":
                ctx.ready()
            tasks = [
                asyncio.create_task(body(ctx), name=f"{name}-body"),
                asyncio.create_task(_heartbeat(ctx, net.heartbeat_hz), name=f"{name}-heartbeat"),
            ]
            stopper = asyncio.create_task(stop.wait())
            await asyncio.wait([tasks[0], stopper], return_when=asyncio.FIRST_COMPLETED)
            asked_to_stop = stop.is_set()  # a signal, not the body ending by itself
            stop.set()
            # Give the body a moment to finish its own clean-up, then cancel what is left.
            pending = [t for t in tasks if not t.done()]
            if pending:
                _, still = await asyncio.wait(pending, timeout=SHUTDOWN_GRACE_S)
                for t in still:
                    t.cancel()
                await asyncio.gather(*still, return_exceptions=True)
            stopper.cancel()
            rc = _exit_code(name, tasks[0], asked_to_stop)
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


def run_service(name: str, net: NetworkSettings, body: Body, announce: str = "start") -> int:
    """Run a service to completion in a fresh event loop; returns the exit code.

    announce="start" declares the liveliness token as soon as the network is joined; "ready"
    leaves it to the body (`ctx.ready()`), for services with a slow start (model loading)."""
    if announce not in ("start", "ready"):
        raise ValueError(f"announce must be 'start' or 'ready', got {announce!r}")
    return run_loop(serve(name, net, body, announce))
