"""Impairment spec parsing, and its statistics measured on the real Zenoh path."""

from __future__ import annotations

import asyncio
import math
import time

import pytest

from shared.impairment import ImpairedSender, ImpairmentSpecError, parse_spec, rule_for
from shared.schemas import Heartbeat
from shared.settings import NetworkSettings
from shared.transport import open_transport

STREAM = "robot/state"


def test_parse_and_match() -> None:
    rules = parse_spec(
        "robot/command=latency:150ms,jitter:30ms,loss:0.05; operator/*=latency:0.02s; **=dup:0.1"
    )
    cmd = rule_for(rules, "robot/command")
    assert cmd is not None and (cmd.latency_s, cmd.jitter_s, cmd.loss) == (0.15, 0.03, 0.05)
    assert rule_for(rules, "operator/frame").latency_s == pytest.approx(0.02)
    assert rule_for(rules, "robot/state").dup == 0.1
    assert rule_for(parse_spec("robot/command=latency:5ms"), "robot/state") is None


@pytest.mark.parametrize(
    "pattern, stream, hit",
    [
        ("**/command", "command", True),  # ** is zero or more chunks, at either end
        ("**/command", "robot/command", True),
        ("robot/**", "robot", True),
        ("robot/**", "robot/command", True),
        ("robot/**", "robotic/arm", False),
        ("robot/*", "robot", False),  # * is exactly one chunk
        ("a/**/b", "a/b", True),
        ("a/**/b", "a/x/y/b", True),
    ],
)
def test_glob_levels(pattern: str, stream: str, hit: bool) -> None:
    rules = parse_spec(f"{pattern}=loss:0.5", known_streams=None)  # made-up streams
    assert (rule_for(rules, stream) is not None) is hit


@pytest.mark.parametrize(
    "spec, needle",
    [
        ("robot/command", "expected STREAM="),
        ("robot/command=latency:fast", "duration"),
        ("robot/command=loss:1.5", "outside"),
        ("robot/command=warp:1", "unknown parameter"),
        ("Robot Command=loss:0.1", "bad stream pattern"),
        ("robot/command=loss", "name:value"),
        ("robot/command=latency:150ms,latency:10ms", "latency: given twice"),
        ("robot/command=loss:0.5;robot/command=loss:0.0", "already given"),
        ("robot/comand=loss:0.5", r"matches no stream.*robot/command.*status/\*"),
        ("status/a/b=loss:0.5", "matches no stream"),
        ("robot/command=jitter:30ms", "needs a latency"),
    ],
)
def test_bad_specs_say_what_is_wrong(spec: str, needle: str) -> None:
    with pytest.raises(ImpairmentSpecError, match=needle):
        parse_spec(spec)


async def _measure(router_endpoint: str, spec: str, n: int, seed: int = 1):
    net_tx = NetworkSettings(connect=[router_endpoint], session_id="imp", impair=spec, impair_seed=seed)
    net_rx = NetworkSettings(connect=[router_endpoint], session_id="imp")
    async with open_transport(net_rx, "rx") as rx, open_transport(net_tx, "tx") as tx:
        # a real stream name (a spec naming no known stream is refused), in a session of its own
        sub = rx.subscribe(STREAM, Heartbeat, policy="fifo", maxsize=10 * n)
        pub = tx.publisher(STREAM, reliable=True)
        await asyncio.sleep(0.3)
        arrivals: list[tuple[int, float, float]] = []

        async def collect():
            while True:
                m = await sub.get()
                arrivals.append((m.seq, m.time, time.time()))

        task = asyncio.create_task(collect())
        for i in range(n):
            pub.put(Heartbeat(session="imp", service="tx", pid=0, seq=i, time=time.time(), started_time=0))
            await asyncio.sleep(0.002)
        await asyncio.sleep(0.6)
        task.cancel()
        return arrivals, pub.impaired


async def test_latency_and_loss_statistics(router) -> None:
    n, p = 500, 0.1
    arrivals, impaired = await _measure(router.endpoint, f"{STREAM}=latency:80ms,jitter:15ms,loss:0.1", n)
    delays = [(rx - tx) for _, tx, rx in arrivals]
    mean = sum(delays) / len(delays)
    # the added delay is never early; a loaded machine only makes it later, so the upper bound is looser
    assert 0.9 * 0.080 <= mean <= 1.25 * 0.080, mean
    lost = n - len({s for s, _, _ in arrivals})
    tolerance = 4 * math.sqrt(n * p * (1 - p))
    assert abs(lost - n * p) <= tolerance, (lost, tolerance)
    assert impaired.lost == lost
    std = (sum((d - mean) ** 2 for d in delays) / len(delays)) ** 0.5
    assert 0.010 < std < 0.030, std
    seqs = [s for s, _, _ in arrivals]
    assert seqs != sorted(seqs), "15 ms jitter at 2 ms spacing must reorder some messages"


async def test_duplication_statistics(router) -> None:
    n, p = 400, 0.2
    arrivals, impaired = await _measure(router.endpoint, "robot/*=dup:0.2", n)
    dups = len(arrivals) - len({s for s, _, _ in arrivals})
    assert abs(dups - n * p) <= 4 * math.sqrt(n * p * (1 - p))
    assert impaired.duplicated == dups


async def test_no_rule_means_no_impairment(router) -> None:
    arrivals, impaired = await _measure(router.endpoint, "robot/command=loss:1.0", 100)
    assert impaired is None
    assert [s for s, _, _ in arrivals] == list(range(100))


def test_a_bad_spec_is_a_settings_error_naming_the_field() -> None:
    from pydantic import ValidationError

    with pytest.raises(ValidationError, match="impair"):
        NetworkSettings(impair="robot/command=latency:soon")
    assert NetworkSettings(impair="robot/command=latency:150ms").impair


def test_the_stream_seed_is_the_same_in_every_process() -> None:
    """Reproducible impaired runs: the per-stream seed must not depend on str hash salting."""
    import subprocess
    import sys

    code = "from shared.impairment import stream_seed; print(stream_seed(0, 'robot/command'))"
    runs = {
        subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
        for _ in range(3)
    }
    assert len(runs) == 1


@pytest.mark.parametrize(
    "spec", ["status/*=loss:0.1", "status/my-tool=loss:0.1", "**=dup:0.1", "*/api=loss:0.1"]
)
def test_heartbeats_and_wildcards_name_known_streams(spec: str) -> None:
    assert parse_spec(spec)


@pytest.mark.parametrize("latency_ms, jitter_ms", [(150, 30), (20, 30), (10, 10)])
def test_delay_has_the_configured_mean_and_standard_deviation(latency_ms: float, jitter_ms: float) -> None:
    # a normal clipped at 0 drew a mean of 24.6 ms for 20+-30 ms; the delay must stay non-negative
    imp = rule_for(parse_spec(f"robot/command=latency:{latency_ms}ms,jitter:{jitter_ms}ms"), "robot/command")
    sender = ImpairedSender(lambda p: None, imp, seed=3)
    n = 40_000
    d = [sender._delay() for _ in range(n)]
    mean = sum(d) / n
    std = (sum((x - mean) ** 2 for x in d) / n) ** 0.5
    assert min(d) >= 0.0
    assert mean == pytest.approx(latency_ms / 1e3, rel=0.03), mean
    assert std == pytest.approx(jitter_ms / 1e3, rel=0.06), std


def test_no_jitter_is_a_constant_delay() -> None:
    sender = ImpairedSender(
        lambda p: None, rule_for(parse_spec("robot/command=latency:20ms"), "robot/command"), 0
    )
    assert {sender._delay() for _ in range(100)} == {0.02}
