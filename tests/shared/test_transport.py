"""In-process transport checks through the embedded router: callback subscriptions
(`Transport.on_message`), `Subscription.get` timeouts and close, and the codec's flat fast path."""

from __future__ import annotations

import asyncio
import contextlib
import os
import threading
import time
from collections.abc import AsyncIterator

import msgpack
import pytest

from shared import keys
from shared.codec import _is_flat, decode, encode
from shared.schemas import ALL_MESSAGES, ActionCommand, Frame, Heartbeat, Observation, Request
from shared.settings import NetworkSettings
from shared.transport import CallbackSubscription, Transport, open_transport
from tests.helpers import RouterProc

STREAM = "test/cb"


def _cmd(i: int) -> ActionCommand:
    return ActionCommand(session="t", command_id=i, action="cut", issued_time=time.time())


async def _until(cond, timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        await asyncio.sleep(0.01)
    return cond()


async def _routed(pub, probe, seen, timeout: float = 10.0) -> None:
    """Publish `probe` until the subscriber sees something (routes take a moment to exist)."""
    deadline = time.monotonic() + timeout
    while not seen() and time.monotonic() < deadline:
        pub.put(probe)
        await asyncio.sleep(0.05)
    assert seen(), "subscription never saw the probe"


async def test_on_message_runs_handler_off_the_loop_in_order(router: RouterProc) -> None:
    net = NetworkSettings(connect=[router.endpoint], session_id="t")
    async with open_transport(net, "rx", alive=False) as rx, open_transport(net, "tx", alive=False) as tx:
        got: list[ActionCommand] = []
        threads: set[int] = set()

        def handler(msg: ActionCommand) -> None:
            threads.add(threading.get_ident())
            got.append(msg)

        sub = rx.on_message(STREAM, ActionCommand, handler)
        assert isinstance(sub, CallbackSubscription)
        pub = tx.publisher(STREAM, reliable=True)
        await _routed(pub, _cmd(10_000), lambda: bool(got))
        got.clear()
        for i in range(200):
            pub.put(_cmd(i))
        assert await _until(lambda: len(got) >= 200)
        assert [m.command_id for m in got if m.command_id < 10_000] == list(range(200))
        assert all(isinstance(m, ActionCommand) for m in got)
        assert threading.get_ident() not in threads  # zenoh's thread, not the event loop's
        assert sub.stats()["received"] >= 200 and sub.bad == 0 and sub.failed == 0
        counters = rx.counters()
        assert counters["test_cb_received"] == sub.received and counters["test_cb_failed"] == 0


async def test_on_message_counts_bad_payloads_and_handler_errors(router: RouterProc) -> None:
    net = NetworkSettings(connect=[router.endpoint], session_id="t")
    async with open_transport(net, "rx", alive=False) as rx, open_transport(net, "tx", alive=False) as tx:
        got: list[int] = []

        def handler(msg: ActionCommand) -> None:
            if msg.command_id % 2:
                raise RuntimeError("odd ids fail")
            got.append(msg.command_id)

        sub = rx.on_message(STREAM, ActionCommand, handler)
        pub = tx.publisher(STREAM, reliable=True)
        await _routed(pub, _cmd(10_000), lambda: bool(got))
        key = keys.key("t", STREAM)
        for junk in (
            b"\xc1garbage",
            b"\x93\x01\x02\x03",
            encode(Heartbeat(session="t", service="x", pid=1, seq=0, time=0.0, started_time=0.0)),
        ):
            tx.session.put(key, junk)
        for i in range(10):
            pub.put(_cmd(i))
        assert await _until(lambda: 8 in got and sub.failed >= 5)
        assert [i for i in got if i < 10_000] == [0, 2, 4, 6, 8]
        assert sub.bad == 3  # not msgpack, not a map, wrong schema
        assert sub.failed == 5
        sub.close()
        n = len(got)
        pub.put(_cmd(20))
        await asyncio.sleep(0.3)
        assert len(got) == n  # closed: no more deliveries


async def test_on_message_relay_publishes_from_the_callback(router: RouterProc) -> None:
    """The bench's relay shape: decode on zenoh's thread, publish the message straight back."""
    net = NetworkSettings(connect=[router.endpoint], session_id="t")
    async with (
        open_transport(net, "pong", alive=False) as pong,
        open_transport(net, "ping", alive=False) as ping,
    ):
        back_pub = pong.publisher("test/back", reliable=True)
        pong.on_message(STREAM, None, back_pub.put)
        back = ping.subscribe("test/back", Frame, policy="fifo")
        pub = ping.publisher(STREAM, reliable=True)
        data = os.urandom(40_000)
        frame = Frame(session="t", seq=0, capture_time=1.0, width=640, height=480, data=data)
        await _routed(pub, frame, lambda: back.received > 0)
        back.drain()
        for i in range(1, 21):
            pub.put(frame.model_copy(update={"seq": i}))
            msg = await back.get(timeout=5.0)
            while msg.seq == 0:  # an echo of a routing probe still in flight when drain() ran
                msg = await back.get(timeout=5.0)
            assert msg.seq == i and msg.data == data


async def test_get_times_out_and_close_wakes_a_waiting_get(router: RouterProc) -> None:
    net = NetworkSettings(connect=[router.endpoint], session_id="t")
    async with open_transport(net, "rx", alive=False) as rx:
        sub = rx.subscribe(STREAM, ActionCommand, policy="fifo")
        t0 = time.monotonic()
        with pytest.raises(TimeoutError):
            await sub.get(timeout=0.2)
        assert 0.15 < time.monotonic() - t0 < 2.0
        assert sub._waiter is None
        waiting = asyncio.create_task(sub.get(timeout=5.0))
        await asyncio.sleep(0.05)
        sub._push(_cmd(7))  # what the zenoh callback schedules on the loop
        assert (await waiting).command_id == 7
        waiting = asyncio.create_task(sub.get())
        await asyncio.sleep(0.05)
        sub.close()
        with pytest.raises(StopAsyncIteration):
            await waiting
        cancelled = asyncio.create_task(rx.subscribe("test/other", ActionCommand).get(timeout=5.0))
        await asyncio.sleep(0.05)
        cancelled.cancel()
        with pytest.raises(asyncio.CancelledError):
            await cancelled


def test_flat_messages_encode_exactly_like_model_dump() -> None:
    assert _is_flat(ActionCommand) and _is_flat(Frame)
    assert not _is_flat(Observation)  # ndarray fields need their serializer
    assert not _is_flat(Heartbeat)  # dict field
    msgs = [
        _cmd(3),
        ActionCommand(session="s", command_id=1, action="stop", issued_time=2, recognition_seq=None, epoch=5),
        Frame(session="s", seq=1, capture_time=3.5, width=2, height=2, data=b"\x00\x01", truth=-1),
    ]
    for msg in msgs:
        body = msg.model_dump(mode="python")
        body["schema"] = msg.SCHEMA
        assert encode(msg) == msgpack.packb(body, use_bin_type=True)
        assert decode(encode(msg), type(msg)) == msg
    for cls in ALL_MESSAGES:  # a flat class has no field whose dump differs from its value
        if _is_flat(cls):
            for name, field in cls.model_fields.items():
                assert "ndarray" not in str(field.annotation) and "dict" not in str(field.annotation), name


@contextlib.asynccontextmanager
async def _served_api(
    router: RouterProc, answer: object
) -> AsyncIterator[tuple[Transport, Transport, list[str]]]:
    """A server whose handler returns `answer` for every request on test/api (it may be what a
    buggy handler returns: no Reply, or one that cannot be encoded), a client on the same session
    "t", and the methods the handler ran, in order."""
    net = NetworkSettings(connect=[router.endpoint], session_id="t")
    async with open_transport(net, "srv", alive=False) as srv, open_transport(net, "cli", alive=False) as cli:
        calls: list[str] = []

        def handler(req: Request) -> object:
            calls.append(req.method)
            return answer

        srv.queryable("test/api", handler)
        yield srv, cli, calls


async def test_a_reply_that_cannot_be_encoded_is_answered_once_as_an_error(router: RouterProc) -> None:
    """Unanswered, the caller would take silence for 'no queryable yet' and run the request again."""
    import numpy as np

    from shared.schemas import Reply

    unencodable = Reply(session="t", ok=True, result={"n": np.int64(1)})  # msgpack cannot pack it
    async with _served_api(router, unencodable) as (_, cli, calls):
        reply = await cli.request("test/api", Request(session="t", method="count"), timeout=3.0)
        assert not reply.ok and "unencodable" in reply.error
        await asyncio.sleep(0.3)
        assert calls == ["count"]


async def test_a_handler_that_returns_no_reply_is_answered_once_as_an_error(router: RouterProc) -> None:
    """A handler bug (a dict, None) used to raise in encode outside the codec's error and leave
    the query unanswered: the caller asked again every ~50 ms, running the handler 21 times."""
    async with _served_api(router, {"moved": True}) as (_, cli, calls):
        reply = await cli.request("test/api", Request(session="t", method="move"), timeout=3.0)
        assert not reply.ok and "returned dict, not a Reply" in reply.error
        await asyncio.sleep(0.3)
        assert calls == ["move"]


def test_a_session_id_with_a_trailing_newline_is_refused() -> None:
    from shared import keys

    assert keys.check_session("abc") == "abc"
    for bad in ("abc\n", "ABC", "a/b", "", "a b"):
        with pytest.raises(ValueError, match="session id"):
            keys.check_session(bad)


def test_open_session_refuses_a_config_zenoh_rejects_instead_of_retrying() -> None:
    # model_construct skips the settings check, as a caller building settings by hand might
    from shared.settings import SettingsError
    from shared.transport import open_session

    net = NetworkSettings.model_construct(connect=["foo"], connect_retry_s=0.05)
    stop = threading.Event()
    timer = threading.Timer(3.0, stop.set)  # the old loop retried "not reachable" until stopped
    timer.start()
    try:
        with pytest.raises(SettingsError, match="foo"):
            open_session(net, stop)
    finally:
        timer.cancel()


def test_router_reports_a_listen_endpoint_zenoh_rejects_without_a_traceback(caplog) -> None:
    import signal

    from services.router import run_router
    from shared.settings import RouterSettings

    saved = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        rc = run_router(RouterSettings.model_construct(listen=["foo"]), threading.Event())
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)
    assert rc == 2
    assert "foo" in caplog.text


async def test_a_message_naming_another_session_is_dropped_as_bad(router: RouterProc) -> None:
    """An ActionCommand saying session "other" on teleop/t/... was delivered (and executed)."""
    net = NetworkSettings(connect=[router.endpoint], session_id="t")
    async with open_transport(net, "rx", alive=False) as rx, open_transport(net, "tx", alive=False) as tx:
        sub = rx.subscribe(STREAM, ActionCommand, policy="fifo")
        pub = tx.publisher(STREAM, reliable=True)
        await _routed(pub, _cmd(10_000), lambda: sub.received > 0)
        sub.drain()
        other = ActionCommand(session="other", command_id=1, action="cut", issued_time=time.time())
        tx.session.put(keys.key("t", STREAM), encode(other))
        pub.put(_cmd(2))
        got = await sub.get(timeout=5.0)
        while got.command_id == 10_000:  # a routing probe still in flight when drain() ran
            got = await sub.get(timeout=5.0)
        assert got.command_id == 2 and got.session == "t"
        assert await _until(lambda: sub.bad == 1)
        assert "wrong_session" in sub.last_error and "'other'" in sub.last_error and "'t'" in sub.last_error
        assert all(m.command_id == 10_000 for m in sub.drain())  # nothing but late probes


async def test_any_session_checks_the_message_against_its_keys_session(router: RouterProc) -> None:
    net = NetworkSettings(connect=[router.endpoint], session_id="t")
    net_u = NetworkSettings(connect=[router.endpoint], session_id="u")
    async with open_transport(net, "rx", alive=False) as rx, open_transport(net_u, "tx", alive=False) as tx:
        got: list[ActionCommand] = []
        sub = rx.on_message(STREAM, ActionCommand, got.append, any_session=True)
        pub = tx.publisher(STREAM, reliable=True)
        probe = ActionCommand(session="u", command_id=10_000, action="cut", issued_time=time.time())
        await _routed(pub, probe, lambda: bool(got))  # session u's own message on u's key: delivered
        liar = ActionCommand(session="v", command_id=1, action="cut", issued_time=time.time())
        tx.session.put(keys.key("u", STREAM), encode(liar))
        assert await _until(lambda: sub.bad == 1)
        assert "'v'" in sub.last_error and "'u'" in sub.last_error
        assert all(m.session == "u" for m in got)


async def test_a_request_naming_another_session_is_refused_naming_both(router: RouterProc) -> None:
    """A Request saying session "someone-else" on teleop/t/... was answered ok."""
    from shared.schemas import Reply

    async with _served_api(router, Reply(session="t", ok=True, result=1)) as (srv, cli, calls):
        assert (await cli.request("test/api", Request(session="t", method="own"), timeout=3.0)).ok
        reply = await cli.request("test/api", Request(session="someone-else", method="theirs"), timeout=3.0)
        assert not reply.ok and "'someone-else'" in reply.error and "'t'" in reply.error
        assert calls == ["own"] and srv.bad_requests == 1
