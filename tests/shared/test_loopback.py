"""Real processes on loopback through the embedded router: delivery, liveliness, restarts."""

from __future__ import annotations

import asyncio
import signal
import time

import pytest
import zenoh

from shared import keys
from shared.settings import NetworkSettings
from shared.transport import open_transport
from tests.helpers import RouterProc, output_of, spawn, stop_proc, wait_for_line

pytestmark = pytest.mark.slow
PEER = "tests/shared/peer.py"


def _peer(role: str, endpoint: str, *extra: str, session: str = "t"):
    return spawn([PEER, role, "--connect", endpoint, "--session-id", session, *extra])


def _seqs(proc) -> list[int]:
    return [int(line.split()[1]) for line in output_of(proc).splitlines() if line.startswith("GOT ")]


def test_messages_arrive_in_order_none_lost(router: RouterProc) -> None:
    sink = _peer("sink", router.endpoint)
    wait_for_line(sink, "READY")
    source = _peer("source", router.endpoint, "--count", "300", "--rate", "300")
    try:
        wait_for_line(source, "SENT 300", timeout=30)
        deadline = time.monotonic() + 5
        while len(_seqs(sink)) < 300 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert _seqs(sink) == list(range(300))
    finally:
        stop_proc(source)
        stop_proc(sink)


def test_sigterm_shuts_down_cleanly_within_2s(router: RouterProc) -> None:
    idle = _peer("idle", router.endpoint)
    wait_for_line(idle, "READY")
    t0 = time.monotonic()
    idle.send_signal(signal.SIGTERM)
    rc = idle.wait(5)
    assert time.monotonic() - t0 < 2.0
    assert rc == 0
    assert "SIGTERM received" in output_of(idle)


async def test_killed_service_is_seen_gone_within_2s(router: RouterProc) -> None:
    net = NetworkSettings(connect=[router.endpoint], session_id="t")
    async with open_transport(net, "watcher") as t:
        events: list[tuple[str, bool, float]] = []
        t.watch_peers(lambda s, alive: events.append((s, alive, time.monotonic())))
        victim = _peer("idle", router.endpoint, "--name", "recognizer")
        try:
            for _ in range(200):
                if "recognizer" in t.peers:
                    break
                await asyncio.sleep(0.05)
            assert "recognizer" in t.peers
            t_kill = time.monotonic()
            victim.kill()
            for _ in range(60):
                if "recognizer" not in t.peers:
                    break
                await asyncio.sleep(0.05)
            gone = [e for e in events if e[0] == "recognizer" and not e[1]]
            assert gone and gone[0][2] - t_kill < 2.0
        finally:
            stop_proc(victim)


def test_router_restart_needs_no_service_restart(router: RouterProc) -> None:
    sink = _peer("sink", router.endpoint)
    wait_for_line(sink, "READY")
    source = _peer("source", router.endpoint, "--count", "1000", "--rate", "20")
    try:
        wait_for_line(source, "START")
        wait_for_line(sink, "GOT 5")
        router.stop()
        time.sleep(1.0)
        before = max(_seqs(sink))
        router.start()
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and max(_seqs(sink)) < before + 20:
            time.sleep(0.1)
        assert max(_seqs(sink)) >= before + 20, "delivery did not resume after the router restarted"
        assert sink.poll() is None and source.poll() is None
    finally:
        stop_proc(source)
        stop_proc(sink)


def test_client_started_before_router_retries(router: RouterProc) -> None:
    router.stop()
    idle = _peer("idle", router.endpoint)
    try:
        wait_for_line(idle, "not reachable", timeout=10)
        assert idle.poll() is None
        router.start()
        wait_for_line(idle, "READY", timeout=10)
    finally:
        stop_proc(idle)


def test_bad_payloads_are_counted_and_dropped(router: RouterProc) -> None:
    sink = _peer("sink", router.endpoint)
    wait_for_line(sink, "READY")
    from shared.transport import zenoh_config

    with zenoh.open(zenoh_config("client", connect=[router.endpoint])) as raw:
        time.sleep(0.3)
        key = keys.key("t", "test/data")
        for junk in (b"\xc1garbage", b"", b"\x93\x01\x02\x03"):
            raw.put(key, junk)
        time.sleep(0.2)
        source = _peer("source", router.endpoint, "--count", "5", "--rate", "50")
        try:
            wait_for_line(source, "SENT 5")
            line = wait_for_line(sink, "GOT 4")
            assert "bad=3" in line
            assert sink.poll() is None
            assert "dropped bad payload" in output_of(sink)
        finally:
            stop_proc(source)
            stop_proc(sink)
