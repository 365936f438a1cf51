"""The recorder's subscriptions over a real router: with `--links stream` each stream of the wire
contract and each known service's heartbeats come over a zenoh session of their own, another
service's heartbeats over the shared `status/*` link, and every message is recorded once; with
`--links one` the single `**` subscription also takes a stream this version does not know."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest
import zenoh

from services.recorder.reading import scan
from services.recorder.service import Recorder
from services.recorder.writer import McapSink
from shared import keys
from shared.codec import encode
from shared.schemas import Heartbeat, Observation
from shared.settings import NetworkSettings
from shared.transport import open_session
from tests.helpers import RouterProc, free_port

pytestmark = [pytest.mark.slow, pytest.mark.timeout(300)]

S = "links"


@pytest.fixture(scope="module")
def router():
    r = RouterProc(f"tcp/127.0.0.1:{free_port()}")
    r.start(timeout=140)  # the default 20 s are not enough on a machine at load 40
    yield r
    r.stop()


def _beat(service: str, seq: int) -> Heartbeat:
    t = time.time()
    return Heartbeat(session=S, service=service, pid=1, seq=seq, time=t, started_time=t - 1, counters={})


def _traffic() -> list[tuple[str, object]]:
    nodes = np.zeros((8, 2), np.float32)
    obs = [
        (
            keys.OBSERVATION,
            Observation(session=S, seq=i, frame_time=time.time(), nodes=nodes, source="synthetic"),
        )
        for i in range(3)
    ]
    beats = [(f"status/{name}", _beat(name, i)) for name in ("robot", "lab") for i in range(2)]
    return [*obs, *beats, ("lab/thing", _beat("lab", 9))]  # lab: a service the recorder does not know


def _record(router: RouterProc, tmp_path: Path, links: str, globs: list[str]) -> dict[str, int]:
    net = NetworkSettings(connect=[router.endpoint], session_id=S)
    sink = McapSink(tmp_path / f"{links}.mcap", S)
    rec = Recorder(sink, S, globs, queue_size=1000)
    sessions = [open_session(net), open_session(net)]  # the recorder's own, the publisher's
    try:
        rec.attach(sessions[0], rec.link_streams(links), lambda: open_session(net))
        traffic = [(s, m) for s, m in _traffic() if rec.wanted(s)]
        pubs = {}
        for stream, _ in traffic:  # reliable, so that nothing is lost on the way
            if stream not in pubs:
                pubs[stream] = sessions[1].declare_publisher(
                    keys.key(S, stream), congestion_control=zenoh.CongestionControl.BLOCK
                )
        deadline = time.monotonic() + 60
        # lab/thing has a subscriber only with --links one (whose `**` the others' matching shows)
        while not all(p.matching_status.matching for s, p in pubs.items() if s != "lab/thing"):
            assert time.monotonic() < deadline, "the recorder's subscriptions never reached the router"
            time.sleep(0.02)
        for stream, msg in traffic:
            pubs[stream].put(encode(msg))
        expected = sum(1 for s, _ in traffic if links == "one" or s != "lab/thing")
        while rec.received < expected and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.3)  # a message delivered twice would arrive by now
    finally:
        rec.finish()
        for s in sessions:
            s.close()
    assert rec.counters()["dropped"] == rec.counters()["bad"] == 0
    return scan(sink.path).by_stream()


def test_a_link_per_stream_records_each_message_once(router, tmp_path: Path) -> None:
    got = _record(router, tmp_path, "stream", ["*"])
    # the robot's heartbeats come over their own link and are skipped on the shared one
    assert got == {keys.OBSERVATION: 3, "status/robot": 2, "status/lab": 2}


def test_one_link_records_a_stream_this_version_does_not_know(router, tmp_path: Path) -> None:
    got = _record(router, tmp_path, "one", ["*"])
    assert got == {keys.OBSERVATION: 3, "status/robot": 2, "status/lab": 2, "lab/thing": 1}


def test_links_follow_the_keys_globs(router, tmp_path: Path) -> None:
    rec = Recorder(McapSink(tmp_path / "k.mcap", S), S, ["status/*"], queue_size=100)
    try:
        links = rec.link_streams("stream")
        assert links[-1] == "status/*" and "status/robot" in links
        assert all(s.startswith("status/") for s in links)  # no data stream's link
        assert rec.link_streams("one") == ["**"]
    finally:
        rec.finish()
    assert _record(router, tmp_path, "stream", ["status/*"]) == {"status/robot": 2, "status/lab": 2}
