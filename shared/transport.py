"""A small asyncio layer over zenoh-python (which has no asyncio API).

    async with open_transport(NetworkSettings(), service="robot") as t:
        state_pub = t.publisher(keys.STATE)
        state_pub.put(RobotState(...))
        async for cmd in t.subscribe(keys.COMMAND, ActionCommand, policy="fifo"):
            ...

Zenoh calls our callbacks on its own threads; they only copy the payload, decode and validate
it (microseconds), and hand the message to the event loop with `call_soon_threadsafe`. Each
subscription gets its own zenoh-python callback thread (`indirect=True`, fed through a 256-slot
channel) rather than running Python on zenoh's network receive thread: the round trip in
bench/transport.py measured 10-25% faster that way, on both the asyncio and the callback side. A
consumer that need not run on the event loop (a relay, or a hand-off to another thread) can
skip the wake-up and take messages on that zenoh thread with `Transport.on_message`. Each
asyncio subscription has a bounded queue and an explicit overflow policy: `latest` keeps the newest
`maxsize` messages and counts what it drops (frames, observations, state, camera); `fifo` keeps
everything up to a large bound and logs every overflow loudly (commands). A payload that fails
to decode, or whose `session` is not the one in its key, is counted, logged (rate-limited) and
dropped; the subscriber keeps running. A Request naming another session is answered ok=false.

Sessions are always closed (`async with`), since a zenoh session left open with a callback
subscriber hangs the interpreter at exit. Clients retry reaching the router with a log line
until it is up, and zenoh reconnects them by itself when the router restarts.
"""

from __future__ import annotations

import asyncio
import collections
import contextlib
import json
import logging
import threading
import time
from collections.abc import AsyncIterator, Awaitable, Callable
from typing import Generic, Literal, TypeVar

import zenoh

from shared import keys
from shared.codec import CodecError, decode, encode
from shared.impairment import ImpairedSender, parse_spec, rule_for, stream_seed
from shared.logs import RateLimitedLog
from shared.schemas import Message, Reply, Request
from shared.settings import NetworkSettings, SettingsError

log = logging.getLogger(__name__)

M = TypeVar("M", bound=Message)
Policy = Literal["latest", "fifo"]
MSGPACK = zenoh.Encoding("application/msgpack")
RECONNECT = {"period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 1.5}
# Keep-alives per lease (zenoh: 4, i.e. one every 2.5 s of a 10 s lease). zenoh also bounds the
# flush of a closing link's queue by that interval: after a link drop longer than the lease
# the queue is stuck behind a dead TCP connection, and the session is only reported closed (and
# reopened) once that flush gives up. 20 makes it 0.5 s (bench/netns.py, a 10 s robot link
# drop: back 2.5 s after the link returned with 4). An idle session sends a few bytes every 0.5 s.
KEEP_ALIVES_PER_LEASE = 20


class TransportError(RuntimeError):
    """A request that got no usable answer, or a transport used after close."""


def zenoh_config(
    mode: str,
    connect: list[str] = (),  # type: ignore[assignment]
    listen: list[str] = (),  # type: ignore[assignment]
    multicast: bool = False,
    tls: dict[str, object] | None = None,
    access_control: dict[str, object] | None = None,
) -> zenoh.Config:
    """`tls`: zenoh's transport/link/tls block (shared/tls.py), which also limits the links to
    tls/; `access_control`: the router's ACL (shared/acl.py)."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(mode))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(multicast))
    cfg.insert_json5("scouting/gossip/enabled", json.dumps(mode == "peer"))
    cfg.insert_json5("listen/endpoints", json.dumps(list(listen)))
    cfg.insert_json5("connect/endpoints", json.dumps(list(connect)))
    # Reconnect quickly after a router restart (defaults start at 1 s and back off to 4 s).
    cfg.insert_json5("connect/retry", json.dumps(RECONNECT))
    cfg.insert_json5("transport/link/tx/keep_alive", json.dumps(KEEP_ALIVES_PER_LEASE))
    if tls is not None:
        cfg.insert_json5("transport/link/protocols", json.dumps(["tls"]))
        cfg.insert_json5("transport/link/tls", json.dumps(tls))
    if access_control is not None:
        cfg.insert_json5("access_control", json.dumps(access_control))
    return cfg


def secure_block(settings: NetworkSettings, service: str) -> dict[str, object] | None:
    """The TLS block for a service's session, or None outside secure mode. The certificate is
    `--tls-identity`, else the service's name (TlsError when the folder lacks it)."""
    if settings.tls_dir is None:
        return None
    from shared.tls import tls_config

    return tls_config(settings.tls_dir, settings.tls_identity or service, listen=False)


def open_session(
    settings: NetworkSettings, stop: threading.Event | None = None, service: str = "client"
) -> zenoh.Session | None:
    """Open a session, retrying while the router is unreachable; None if `stop` is set first.

    The config is built once, before the loop: zenoh refuses a malformed endpoint with the same
    ZError as an unreachable router, which the loop would retry forever. Raises SettingsError then.
    In secure mode (`settings.tls_dir`) the session presents the certificate of `service` (or of
    `settings.tls_identity`); a router that refuses it looks unreachable, so the retry log says
    which certificate was presented.
    """
    from shared.tls import TlsError

    try:
        cfg = zenoh_config(
            settings.mode,
            connect=settings.connect,
            listen=settings.listen,
            multicast=settings.multicast_scouting,
            tls=secure_block(settings, service),
        )
    except TlsError as exc:
        raise SettingsError(str(exc)) from None
    except zenoh.ZError as exc:
        raise SettingsError(
            f"zenoh refused the network settings (connect {settings.connect}, listen {settings.listen}): {exc}"
        ) from None
    attempt = 0
    while True:
        try:
            session = zenoh.open(cfg)  # a failed open leaves the config usable for the next try
            if attempt:
                log.info("reached zenoh router at %s after %d retries", ",".join(settings.connect), attempt)
            return session
        except zenoh.ZError as exc:
            if attempt == 0 or attempt % 20 == 0:
                log.warning(
                    "zenoh router at %s not reachable (%s); retrying every %.1f s%s",
                    ",".join(settings.connect),
                    str(exc).splitlines()[0][:120],
                    settings.connect_retry_s,
                    ""
                    if settings.tls_dir is None
                    else f" (TLS identity {settings.tls_identity or service!r} from {settings.tls_dir};"
                    " a router with another CA, or an expired certificate, refuses the session)",
                )
            attempt += 1
            if stop is not None:
                if stop.wait(settings.connect_retry_s):
                    return None
            else:
                time.sleep(settings.connect_retry_s)


class Publisher(Generic[M]):
    """Typed publisher on one stream; applies that stream's impairment, if any."""

    def __init__(self, transport: Transport, stream: str, reliable_block: bool, express: bool) -> None:
        self.stream = stream
        self.key = transport.key(stream)
        congestion = zenoh.CongestionControl.BLOCK if reliable_block else zenoh.CongestionControl.DROP
        priority = zenoh.Priority.INTERACTIVE_HIGH if reliable_block else zenoh.Priority.DATA
        self._pub = transport.session.declare_publisher(
            self.key, encoding=MSGPACK, congestion_control=congestion, priority=priority, express=express
        )
        self.published = 0
        imp = rule_for(transport.impair_rules, stream)
        self.impaired: ImpairedSender | None = None
        if imp is not None:
            seed = stream_seed(transport.settings.impair_seed, stream)
            self.impaired = ImpairedSender(self._raw_put, imp, seed)
            log.info("impairment on %s: %s", stream, imp)

    def _raw_put(self, payload: bytes) -> None:
        self._pub.put(payload)

    def put(self, msg: M) -> None:
        payload = encode(msg)
        self.published += 1
        if self.impaired is not None:
            self.impaired(payload)
        else:
            self._pub.put(payload)

    def undeclare(self) -> None:
        with contextlib.suppress(zenoh.ZError):
            self._pub.undeclare()


class _Receiver(Generic[M]):
    """A zenoh subscriber that decodes and validates each sample, counting and dropping bad ones.

    Subclasses say where a good message goes (`_deliver`, called on the zenoh callback thread).
    """

    def __init__(
        self,
        transport: Transport,
        stream: str,
        msg_type: type[M] | None,
        any_session: bool = False,
        remote_only: bool = False,
    ) -> None:
        self.stream = stream
        self.msg_type = msg_type
        self.received = 0
        self.bad = 0
        self.last_error = ""
        self._closed = False
        self._badlog = RateLimitedLog(log, 5.0)
        self.key = transport.key(stream) if not any_session else f"{keys.ROOT}/*/{stream}"
        #: The session a message must name; None (any_session): the one in the sample's key.
        self._session: str | None = None if any_session else transport.session_id
        origin = zenoh.Locality.REMOTE if remote_only else zenoh.Locality.ANY
        self._sub = transport.session.declare_subscriber(
            self.key, zenoh.handlers.Callback(self._on_sample, indirect=True), allowed_origin=origin
        )

    # zenoh thread -------------------------------------------------------------------------
    def _on_sample(self, sample: zenoh.Sample) -> None:
        if self._closed or sample.kind != zenoh.SampleKind.PUT:
            return
        try:
            msg = decode(sample.payload.to_bytes(), self.msg_type)
        except CodecError as exc:
            self._drop(str(exc))
            return
        expected = self._session if self._session is not None else _session_of(str(sample.key_expr))
        if msg.session != expected:
            # A message naming another session was executed (an ActionCommand saying "other" on
            # teleop/rev/robot/command): the key and the body must agree on whose it is.
            self._drop(
                f"wrong_session: message says session {msg.session!r}, its key is session {expected!r}"
            )
            return
        self._deliver(msg)

    def _drop(self, reason: str) -> None:
        self.bad += 1
        self.last_error = reason
        self._badlog.warning("dropped bad payload on %s (%d so far): %s", self.key, self.bad, reason)

    def _deliver(self, msg: M) -> None:
        raise NotImplementedError

    def close(self) -> None:
        self._closed = True
        with contextlib.suppress(zenoh.ZError):
            self._sub.undeclare()


class Subscription(_Receiver[M], AsyncIterator[M]):
    """Messages of one type from one stream, delivered into asyncio with an overflow policy."""

    def __init__(
        self,
        transport: Transport,
        stream: str,
        msg_type: type[M] | None,
        policy: Policy,
        maxsize: int,
        any_session: bool = False,
        remote_only: bool = False,
    ) -> None:
        self.policy = policy
        self.maxsize = maxsize
        self.dropped = 0
        self._loop = transport.loop
        self._buf: collections.deque[M] = collections.deque()
        self._waiter: asyncio.Future[None] | None = None
        super().__init__(transport, stream, msg_type, any_session, remote_only)

    # zenoh thread -------------------------------------------------------------------------
    def _deliver(self, msg: M) -> None:
        try:
            self._loop.call_soon_threadsafe(self._push, msg)
        except RuntimeError:
            pass  # loop closed during shutdown

    # event-loop thread --------------------------------------------------------------------
    def _push(self, msg: M) -> None:
        if self._closed:
            return
        self.received += 1
        if len(self._buf) >= self.maxsize:
            self._buf.popleft()
            self.dropped += 1
            if self.policy == "fifo":
                log.error("queue of %s overflowed (%d): dropped the oldest message", self.key, self.maxsize)
        self._buf.append(msg)
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)

    def get_nowait(self) -> M | None:
        return self._buf.popleft() if self._buf else None

    def drain(self) -> list[M]:
        items = list(self._buf)
        self._buf.clear()
        return items

    async def get(self, timeout: float | None = None) -> M:
        """Next message; raises TimeoutError after `timeout`, StopAsyncIteration once closed."""
        if self._buf:
            return self._buf.popleft()
        # One future and (with a timeout) one timer: asyncio.wait_for would add a second future,
        # a done-callback and an extra loop iteration to every message's hand-off.
        deadline = None if timeout is None else self._loop.time() + timeout
        while not self._buf:
            if self._closed:
                raise StopAsyncIteration
            waiter = self._waiter = self._loop.create_future()
            timer = None if deadline is None else self._loop.call_at(deadline, _expire, waiter)
            try:
                await waiter
            finally:
                self._waiter = None
                if timer is not None:
                    timer.cancel()
        return self._buf.popleft()

    def __aiter__(self) -> Subscription[M]:
        return self

    async def __anext__(self) -> M:
        return await self.get()

    def stats(self) -> dict[str, int]:
        return {"received": self.received, "dropped": self.dropped, "bad": self.bad}

    def close(self) -> None:
        """Safe from any thread (Transport.close runs off the loop): a waiting get() wakes up."""
        super().close()
        try:
            on_loop = asyncio.get_running_loop() is self._loop
        except RuntimeError:
            on_loop = False
        if on_loop:
            self._wake()
        else:
            with contextlib.suppress(RuntimeError):  # the loop is closed: nobody can be waiting
                self._loop.call_soon_threadsafe(self._wake)

    def _wake(self) -> None:
        if self._waiter is not None and not self._waiter.done():
            self._waiter.set_result(None)


def _session_of(key_expr: str) -> str:
    """The session chunk of `teleop/<session>/<stream>`."""
    parts = key_expr.split("/", 2)
    return parts[1] if len(parts) > 2 and parts[0] == keys.ROOT else ""


def _expire(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_exception(TimeoutError())


class CallbackSubscription(_Receiver[M]):
    """Messages of one type from one stream, passed to `handler(msg)` on a zenoh thread.

    No asyncio queue and no event-loop wake-up: decode, validate and the handler run on the
    subscription's own zenoh-python callback thread (see the module docstring), one message at
    a time, holding the GIL. The handler must be short and must not block or touch asyncio
    objects directly (use `loop.call_soon_threadsafe`); putting the message on a thread-safe
    queue or publishing it (a relay) is what it is for. A handler that raises is counted and logged (rate-limited);
    delivery carries on.
    """

    policy = "callback"
    maxsize = 0
    dropped = 0  # nothing is queued, so nothing is dropped

    def __init__(
        self,
        transport: Transport,
        stream: str,
        msg_type: type[M] | None,
        handler: Callable[[M], object],
        any_session: bool = False,
        remote_only: bool = False,
    ) -> None:
        self.handler = handler
        self.failed = 0
        self._faillog = RateLimitedLog(log, 5.0)
        super().__init__(transport, stream, msg_type, any_session, remote_only)

    def _deliver(self, msg: M) -> None:
        self.received += 1
        try:
            self.handler(msg)
        except Exception as exc:
            self.failed += 1
            self._faillog.warning("handler for %s failed (%d so far): %r", self.key, self.failed, exc)

    def stats(self) -> dict[str, int]:
        return {"received": self.received, "dropped": 0, "bad": self.bad, "failed": self.failed}


RequestHandler = Callable[[Request], Reply | Awaitable[Reply]]


class Transport:
    """One zenoh session, namespaced by the network settings' session id."""

    def __init__(
        self, session: zenoh.Session, settings: NetworkSettings, service: str, loop: asyncio.AbstractEventLoop
    ) -> None:
        self.session = session
        self.settings = settings
        self.service = service
        self.session_id = settings.session_id
        self.loop = loop
        self.impair_rules = parse_spec(settings.impair) if settings.impair else []
        self._subs: list[Subscription | CallbackSubscription] = []
        self._pubs: list[Publisher] = []
        self._others: list[object] = []
        self._token: zenoh.LivelinessToken | None = None
        self.peers: set[str] = set()
        self._peer_listeners: list[Callable[[str, bool], None]] = []
        self.bad_requests = 0
        self._badrequest = RateLimitedLog(log, 5.0)
        self._closed = False

    def key(self, stream: str) -> str:
        return keys.key(self.session_id, stream)

    # publish / subscribe --------------------------------------------------------------------
    def publisher(self, stream: str, *, reliable: bool = False, express: bool = True) -> Publisher:
        """`reliable=True`: block rather than drop under congestion (commands); else drop (media)."""
        pub: Publisher = Publisher(self, stream, reliable, express)
        self._pubs.append(pub)
        return pub

    def subscribe(
        self,
        stream: str,
        msg_type: type[M] | None = None,
        *,
        policy: Policy = "latest",
        maxsize: int | None = None,
        any_session: bool = False,
        remote_only: bool = False,
    ) -> Subscription[M]:
        size = maxsize if maxsize is not None else (1 if policy == "latest" else 4096)
        sub: Subscription[M] = Subscription(self, stream, msg_type, policy, size, any_session, remote_only)
        self._subs.append(sub)
        return sub

    def on_message(
        self,
        stream: str,
        msg_type: type[M] | None,
        handler: Callable[[M], object],
        *,
        any_session: bool = False,
        remote_only: bool = False,
    ) -> CallbackSubscription[M]:
        """Call `handler(msg)` on zenoh's thread for each valid message (see CallbackSubscription).

        For latency-critical consumers that do not need the event loop: it saves the
        cross-thread wake-up that `subscribe` pays per message (bench/transport.py's relay)."""
        sub: CallbackSubscription[M] = CallbackSubscription(
            self, stream, msg_type, handler, any_session, remote_only
        )
        self._subs.append(sub)
        return sub

    # request / reply ------------------------------------------------------------------------
    def queryable(self, stream: str, handler: RequestHandler) -> None:
        """Answer `Request`s on `stream`; the handler runs on the event loop (sync or async)."""
        key = self.key(stream)

        def on_query(query: zenoh.Query) -> None:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                req = decode(payload, Request)
                if req.session != self.session_id:  # was answered as if it were ours
                    raise CodecError(
                        "wrong_session",
                        f"request says session {req.session!r}, this is session {self.session_id!r}",
                    )
            except CodecError as exc:
                self.bad_requests += 1
                self._badrequest.warning(
                    "refused a request on %s (%d so far): %s", key, self.bad_requests, exc
                )
                reply = Reply(session=self.session_id, ok=False, error=f"bad request: {exc}")
                query.reply(key, encode(reply), encoding=MSGPACK)
                query.drop()
                return
            try:
                asyncio.run_coroutine_threadsafe(self._answer(query, key, req, handler), self.loop)
            except RuntimeError:
                query.drop()

        self._others.append(self.session.declare_queryable(key, on_query))

    async def _answer(self, query: zenoh.Query, key: str, req: Request, handler: RequestHandler) -> None:
        try:
            result = handler(req)
            if asyncio.iscoroutine(result) or isinstance(result, asyncio.Future):
                result = await result
            reply = result
            if not isinstance(reply, Reply):  # a handler bug, answered as one (see below)
                log.error("handler for %s returned %s, not a Reply", req.method, type(reply).__name__)
                reply = Reply(
                    session=self.session_id,
                    ok=False,
                    error=f"handler returned {type(reply).__name__}, not a Reply",
                )
        except Exception as exc:  # a handler bug must reach the caller, not kill the service
            log.exception("request %s failed", req.method)
            reply = Reply(session=self.session_id, ok=False, error=f"{type(exc).__name__}: {exc}")
        try:
            try:
                payload = encode(reply)
            except CodecError as exc:
                # Never leave a query unanswered: the caller reads no answer as "no queryable
                # yet" and asks again, so a request whose reply fails would run over and over.
                log.warning("reply to %s not encodable: %s", req.method, exc)
                payload = encode(Reply(session=self.session_id, ok=False, error=f"unencodable reply: {exc}"))
            query.reply(key, payload, encoding=MSGPACK)
        except Exception as exc:
            log.warning("could not answer %s: %s", req.method, exc)
        finally:
            query.drop()

    async def request(self, stream: str, req: Request, timeout: float = 5.0) -> Reply:
        """Send a Request to the queryable on `stream` and wait for its Reply."""
        key = self.key(stream)
        payload = encode(req)

        def call() -> list[zenoh.Reply]:
            # No matching queryable answers with nothing at once; a queryable declared a moment ago
            # may not have reached us through the router yet, so ask again until the timeout.
            deadline = time.monotonic() + timeout
            while True:
                left = max(0.05, deadline - time.monotonic())
                replies = list(self.session.get(key, payload=payload, encoding=MSGPACK, timeout=left))
                if replies or time.monotonic() >= deadline:
                    return replies
                time.sleep(0.05)

        replies = await asyncio.to_thread(call)
        if not replies:
            raise TransportError(f"no queryable answers on {key}")
        first = replies[0]
        if first.ok is None:
            err = first.err.payload.to_bytes().decode(errors="replace") if first.err else "?"
            raise TransportError(f"request {req.method} on {key} failed: {err}")
        try:
            return decode(first.ok.payload.to_bytes(), Reply)
        except CodecError as exc:
            raise TransportError(f"bad reply on {key}: {exc}") from None

    # liveliness ------------------------------------------------------------------------------
    def declare_alive(self) -> None:
        self._token = self.session.liveliness().declare_token(keys.alive_key(self.session_id, self.service))

    def alive_elsewhere(self, service: str | None = None, timeout: float = 1.0) -> bool:
        """Whether `service` (default: ours) holds a liveliness token on this session now.

        Blocks until the router has answered (about a millisecond; at most `timeout`), so call
        it off the event loop, and before `declare_alive`: zenoh merges tokens on one key into
        one reply, so after declaring ours this cannot tell another instance from ourselves.
        Nor just after `watch_peers`: a get within a millisecond of declaring that liveliness
        subscriber (history=True) answered nothing (zenoh 1.x); `peers` has it by then."""
        key = keys.alive_key(self.session_id, service or self.service)
        replies = self.session.liveliness().get(key, timeout=timeout)
        return any(reply.ok is not None for reply in replies)

    def watch_peers(self, listener: Callable[[str, bool], None] | None = None) -> None:
        """Track which services are alive; `listener(service, alive)` runs on the event loop."""
        if listener is not None:
            self._peer_listeners.append(listener)
        if any(isinstance(o, _PeerWatch) for o in self._others):
            return

        def on_sample(sample: zenoh.Sample) -> None:
            service = str(sample.key_expr).rsplit("/", 1)[-1]
            alive = sample.kind == zenoh.SampleKind.PUT
            with contextlib.suppress(RuntimeError):
                self.loop.call_soon_threadsafe(self._peer_changed, service, alive)

        sub = self.session.liveliness().declare_subscriber(
            keys.alive_pattern(self.session_id),
            zenoh.handlers.Callback(on_sample, indirect=False),
            history=True,
        )
        self._others.append(_PeerWatch(sub))

    def _peer_changed(self, service: str, alive: bool) -> None:
        was = service in self.peers
        if alive:
            self.peers.add(service)
        else:
            self.peers.discard(service)
        if was != alive:
            log.info("peer %s %s", service, "appeared" if alive else "vanished")
        for listener in self._peer_listeners:
            listener(service, alive)

    def counters(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for sub in self._subs:
            name = sub.stream.replace("/", "_")
            out[f"{name}_received"] = sub.received
            out[f"{name}_dropped"] = sub.dropped
            out[f"{name}_bad"] = sub.bad
            if isinstance(sub, CallbackSubscription):
                out[f"{name}_failed"] = sub.failed
        for pub in self._pubs:
            name = pub.stream.replace("/", "_")
            out[f"{name}_published"] = pub.published
            if pub.impaired is not None:
                out[f"{name}_impair_lost"] = pub.impaired.lost
        if self.bad_requests:
            out["bad_requests"] = self.bad_requests
        return out

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        for sub in self._subs:
            sub.close()
        for pub in self._pubs:
            pub.undeclare()
        if self._token is not None:
            with contextlib.suppress(zenoh.ZError):
                self._token.undeclare()
        for other in self._others:
            with contextlib.suppress(Exception):
                other.undeclare()  # type: ignore[attr-defined]
        with contextlib.suppress(zenoh.ZError):
            self.session.close()


class _PeerWatch:
    def __init__(self, sub: object) -> None:
        self.sub = sub

    def undeclare(self) -> None:
        self.sub.undeclare()  # type: ignore[attr-defined]


@contextlib.asynccontextmanager
async def open_transport(
    settings: NetworkSettings, service: str, stop: threading.Event | None = None, alive: bool = True
) -> AsyncIterator[Transport]:
    """Open (retrying), declare the liveliness token, and always close."""
    loop = asyncio.get_running_loop()
    session = await asyncio.to_thread(open_session, settings, stop, service)
    if session is None:
        raise asyncio.CancelledError("stopped before the router was reached")
    try:
        transport = Transport(session, settings, service, loop)
    except BaseException:
        await asyncio.to_thread(session.close)  # a session left open hangs the process at exit
        raise
    try:
        if alive:
            transport.declare_alive()
        yield transport
    finally:
        await asyncio.to_thread(transport.close)
