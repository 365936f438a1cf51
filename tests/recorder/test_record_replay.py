"""Recording a real run and replaying it, all as real processes on loopback.

One module fixture runs router, robot, recognizer, a short scripted operator and two recorders
on session `reca` (one stopped with SIGTERM, one killed with SIGKILL mid-run), then replays the
clean file's operator (`--only operator`) into a fresh recognizer on session `recb`, recorded
by a third recorder. The fresh recognizer is started at the beginning so that its model loads
while the first run plays.

Counts: the recorder's own counters must be exact (it dropped, refused and failed nothing, and
wrote all it received), and against each publisher's published counter (its heartbeat) the
recording may only miss what zenoh dropped on the way: every stream but the commands is
best-effort (CongestionControl.DROP), and a router or publisher whose send queue for a link
(2 batches, an express message each) stays full for over 1 ms drops the message for that link.
The recorder takes each stream over a link of its own (`--links stream`, tests/recorder/
test_links.py), so the router's queue towards it holds one stream, as towards the recognizer:
with one link for everything it lost 2 of 280 observations that the recognizer got at load
10-18, and bench/record.py at load ~5 shows 4-7 of 1180 messages lost on that link and none with
a link per stream. What a publisher drops before the router is lost for every subscriber and is
the services' QoS, not the recorder's; on this shared 2-core machine under load it happens
(bench/record.py: 0-3 of 2360 at load 5). So the bound here is that loss, at most 5 % (and never
more recorded than published); more would be the recorder falling behind, whose own counters
must be 0. The operator and
the recognizer stop publishing before the recorders stop, so their totals are compared with
their last heartbeat; the robot's state and camera and the recognizer's commands never stop,
so for those it is the count between the service's first and last recorded heartbeat (a
counter is read on the event loop while the state comes from the sim thread: one may cross a
heartbeat in flight).
"""

from __future__ import annotations

import collections
import json
import os
import signal
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from services.recorder import format as fmt
from services.recorder.reading import Recording, messages, scan
from shared import keys
from shared.schemas import ACTION_CLASSES, CameraFrame, Heartbeat, Observation, Recognition
from shared.sessions import load_session
from tests.helpers import RouterProc, free_port, output_of, spawn, stop_proc, wait_for_line

# The fixture starts two recognizers (a model load each): 80 s at load 10, minutes at load 40
pytestmark = [pytest.mark.slow, pytest.mark.timeout(1800)]

SCRIPT = "idle:2,stab:4,idle:2,cut:4,idle:2"
EXPECTED = ["stab", "cut"]


@dataclass
class Run:
    clean: Path  # recorder stopped with SIGTERM
    killed: Path  # recorder killed with SIGKILL after the operator ended
    killed_at: float
    replayed: Path  # the fresh recognizer's session while the clean file's operator was replayed
    outputs: dict[str, str]


def _net(router: RouterProc, session: str) -> dict[str, str]:
    return {"TELEOP_NET_CONNECT": router.endpoint, "TELEOP_NET_SESSION_ID": session}


@pytest.fixture(scope="module")
def run(tmp_path_factory) -> Run:
    tmp = tmp_path_factory.mktemp("recording")
    router = RouterProc(f"tcp/127.0.0.1:{free_port()}")
    router.start(timeout=140)  # the default 20 s are not enough on a machine at load 40
    a, b = _net(router, "reca"), _net(router, "recb")
    paths = {"clean": tmp / "clean.mcap", "killed": tmp / "killed.mcap", "replayed": tmp / "replayed.mcap"}
    procs: dict[str, subprocess.Popen] = {}
    try:
        procs["rec"] = spawn(["-m", "services.recorder", "--out", str(paths["clean"])], env=a)
        procs["killed"] = spawn(
            ["-m", "services.recorder", "--out", str(paths["killed"]), "--flush-s", "0.5"], env=a
        )
        procs["rec_b"] = spawn(["-m", "services.recorder", "--out", str(paths["replayed"])], env=b)
        procs["recognizer_b"] = spawn(["-m", "services.recognizer"], env=b)
        procs["robot"] = spawn(["-m", "services.robot_side"], env=a)
        procs["recognizer"] = spawn(["-m", "services.recognizer"], env=a)
        for name in ("rec", "killed", "rec_b"):
            wait_for_line(procs[name], "recorder ready", timeout=300)
        procs["operator"] = spawn(
            ["-m", "services.operator_side", "--source", "synthetic", "--script", SCRIPT]
            + ["--wait-for", "recognizer,robot", "--wait-timeout-s", "600"],
            env=a,
        )
        output_of(procs["operator"])  # read as it runs, so a full pipe never blocks it
        assert procs["operator"].wait(900) == 0, output_of(procs["operator"])[-3000:]
        procs["killed"].send_signal(signal.SIGKILL)
        killed_at = time.time()
        time.sleep(1.2)  # a heartbeat of each service after its last message
        for name in ("recognizer", "robot", "rec"):
            assert stop_proc(procs[name], timeout=60) == 0, output_of(procs[name])[-3000:]
        wait_for_line(procs["recognizer_b"], "recognizer ready", timeout=600)
        replay = spawn(["-m", "services.cli", "replay", str(paths["clean"]), "--only", "operator"], env=b)
        procs["replay"] = replay
        output_of(replay)  # start reading its output now: a reader started after it exits finds nothing yet
        assert replay.wait(400) == 0, output_of(replay)[-3000:]
        wait_for_line(replay, "replay done", timeout=30)
        time.sleep(1.2)
        for name in ("recognizer_b", "rec_b"):
            assert stop_proc(procs[name], timeout=60) == 0, output_of(procs[name])[-3000:]
        yield Run(
            paths["clean"],
            paths["killed"],
            killed_at,
            paths["replayed"],
            {n: output_of(p) for n, p in procs.items()},
        )
    finally:
        for p in procs.values():
            stop_proc(p)
        router.stop()


def _decoded(rec: Recording) -> dict[str, list[tuple[int, int, object]]]:
    """stream -> [(log_ns, publish_ns, message)] in file order."""
    out: dict[str, list[tuple[int, int, object]]] = collections.defaultdict(list)
    for info, m in messages(rec):
        out[info.stream].append((m.log_time, m.publish_time, info.decode(m.data)))
    return out


def _heartbeats(streams: dict, service: str) -> list[tuple[int, Heartbeat]]:
    return [(t, hb) for t, _, hb in streams[keys.HEARTBEAT.format(service=service)]]


def test_every_channel_has_its_schema_and_the_summary(run: Run) -> None:
    with run.clean.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None  # closed cleanly by SIGTERM
    topics = {c.topic: c for c in summary.channels.values()}
    for stream in (keys.OBSERVATION, keys.RECOGNITION, keys.COMMAND, keys.STATE, keys.CAMERA, "status/robot"):
        assert f"teleop/reca/{stream}" in topics, sorted(topics)
    for channel in summary.channels.values():
        schema = summary.schemas[channel.schema_id]
        assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
        assert json.loads(schema.data)["type"] == "object"
        assert channel.metadata["teleop_schema"]
    camera = topics["teleop/reca/robot/camera"]
    assert summary.schemas[camera.schema_id].name == "foxglove.CompressedImage"
    assert summary.statistics.message_count == scan(run.clean).messages


def test_counts_equal_what_the_services_published(run: Run) -> None:
    rec = scan(run.clean)
    counts = rec.metadata["teleop_counts"]
    assert counts["dropped"] == "0" and counts["bad"] == "0" and counts["failed"] == "0", counts
    assert int(counts["written"]) == int(counts["received"]) == rec.messages
    s = _decoded(rec)
    # publishers that stopped before the recorder: their totals
    op = _heartbeats(s, "operator")[-1][1].counters
    _nothing_but_transport_loss(
        len(s[keys.OBSERVATION]), op["operator_observation_published"], "observations"
    )
    assert op["operator_observation_published"] > 200
    rg = _heartbeats(s, "recognizer")[-1][1].counters
    _nothing_but_transport_loss(
        len(s[keys.RECOGNITION]), rg["recognizer_recognition_published"], "recognitions"
    )
    # publishers that never stop: between two heartbeats of theirs
    for service, stream in (("robot", keys.STATE), ("robot", keys.CAMERA), ("recognizer", keys.COMMAND)):
        name = stream.replace("/", "_") + "_published"
        # a counter appears with the stream's first message: heartbeats from before it lack it
        beats = [(t, hb) for t, hb in _heartbeats(s, service) if name in hb.counters]
        (t1, h1), (t2, h2) = beats[0], beats[-1]
        got = sum(1 for t, _, _ in s[stream] if t1 < t <= t2)
        _nothing_but_transport_loss(got, h2.counters[name] - h1.counters[name], stream, crossing=1)
        assert got > 50, (stream, got)
    cams = [m.seq for _, _, m in s[keys.CAMERA]]
    assert cams == sorted(set(cams))  # in order, no duplicate
    ids = [m.command_id for _, _, m in s[keys.COMMAND]]
    # commands are reliable (CongestionControl.BLOCK): not one missing between the first and the last
    assert ids == list(range(ids[0], ids[0] + len(ids)))


def _nothing_but_transport_loss(recorded: int, published: int, what: str, crossing: int = 0) -> None:
    """See the module docstring: never more than published, at most max(3, 5 %) fewer."""
    assert recorded <= published + crossing, (what, recorded, published)
    assert published - recorded <= max(3, 0.05 * published), (what, recorded, published)


def test_timestamps_increase_on_each_channel_and_the_camera_is_jpeg(run: Run) -> None:
    s = _decoded(scan(run.clean))
    for stream, items in s.items():
        logs = [t for t, _, _ in items]
        assert all(b > a for a, b in zip(logs, logs[1:], strict=False)), stream
        # each publisher's own times increase (two recorders share status/recorder here)
        by_sender: dict[object, list[int]] = collections.defaultdict(list)
        for _, p, m in items:
            by_sender[getattr(m, "pid", None)].append(p)
        for pubs in by_sender.values():
            assert all(b >= a for a, b in zip(pubs, pubs[1:], strict=False)), stream
        # publish time = the message's own time (capture, issue, state time), received after it
        assert all(p == int(fmt.own_time(m) * 1e9) for _, p, m in items), stream
        assert all(-1.0 < (t - p) / 1e9 < 60.0 for t, p, _ in items), stream
    frames = [m for _, _, m in s[keys.CAMERA]]
    assert len(frames) > 50 and all(isinstance(f, CameraFrame) for f in frames)
    for f in frames[:: max(1, len(frames) // 10)]:
        img = cv2.imdecode(np.frombuffer(f.data, np.uint8), cv2.IMREAD_COLOR)
        assert img is not None and img.shape == (f.height, f.width, 3)


def test_a_recorder_killed_with_sigkill_leaves_a_readable_file(run: Run) -> None:
    killed = scan(run.killed)
    assert killed.truncated is not None and "without its summary" in killed.truncated
    assert killed.messages > 500
    # from the start to its last chunk, in order (the cut-file test in test_format.py shows a
    # cut loses nothing before the last complete chunk; zenoh's drops are as in the clean file)
    seqs = [m.seq for _, _, m in _decoded(killed)[keys.OBSERVATION]]
    clean = [m.seq for _, _, m in _decoded(scan(run.clean))[keys.OBSERVATION]]
    assert seqs == sorted(set(seqs)) and abs(seqs[0] - clean[0]) <= 3
    assert len(seqs) >= 0.95 * (seqs[-1] - seqs[0] + 1) and seqs[-1] > 0.8 * clean[-1]
    # and what it lost is at most the last --flush-s (0.5 s) and the queue (a loaded machine: 3 s)
    assert run.killed_at - killed.end_ns / 1e9 < 3.0


def _executed(items) -> list[str]:
    out: list[str] = []
    for _, _, r in items:
        if isinstance(r, Recognition) and r.fsm_state == "executing" and r.fsm_action:
            if not out or out[-1] != r.fsm_action:
                out.append(r.fsm_action)
    return out


def test_a_replayed_operator_gives_a_fresh_recognizer_the_same_actions(run: Run) -> None:
    original = _decoded(scan(run.clean))
    replayed = _decoded(scan(run.replayed))
    assert len(replayed[keys.OBSERVATION]) == len(original[keys.OBSERVATION])
    assert all(isinstance(m, Observation) and m.session == "recb" for _, _, m in replayed[keys.OBSERVATION])
    assert _executed(original[keys.RECOGNITION]) == EXPECTED
    assert _executed(replayed[keys.RECOGNITION]) == EXPECTED
    labels_a = {r.seq: r.label for _, _, r in original[keys.RECOGNITION]}
    labels_b = {r.seq: r.label for _, _, r in replayed[keys.RECOGNITION]}
    common = set(labels_a) & set(labels_b)
    assert len(common) > 0.9 * len(labels_a)
    agree = sum(labels_a[q] == labels_b[q] for q in common) / len(common)
    assert agree > 0.95, agree
    assert "replay done" in run.outputs["replay"]


def test_to_session_from_a_real_recording(run: Run, tmp_path: Path) -> None:
    out = tmp_path / "real.npz"
    p = spawn(["-m", "services.cli", "replay", str(run.clean), "--to-session", str(out)])
    said, _ = p.communicate(timeout=300)
    assert p.returncode == 0 and f"wrote {out}" in said, said
    data = load_session(out)
    n = len(_decoded(scan(run.clean))[keys.OBSERVATION])
    assert data.n_frames == n and data.fps == pytest.approx(20.0, rel=0.1)
    assert set(np.unique(data.labels)) <= {-1, *range(len(ACTION_CLASSES))}
    assert (data.labels == ACTION_CLASSES.index("stab")).sum() > 40  # the synthetic operator's truth


def test_bad_files_and_an_existing_out_are_refused_by_the_commands(run: Run, tmp_path: Path) -> None:
    text = tmp_path / "notes.mcap"
    text.write_text("not a recording\n" * 20)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(run.clean.read_bytes()[:60])
    other = tmp_path / "other.mcap"
    with other.open("wb") as fh:
        w = Writer(fh)
        w.start()
        cid = w.register_channel("/tf", "json", w.register_schema("x", "jsonschema", b"{}"))
        w.add_message(cid, log_time=1, data=b"{}", publish_time=1)
        w.finish()
    cases = [
        (["replay", str(text)], "not an MCAP file"),
        (["replay", str(cut)], "truncated beyond repair"),
        (["replay", str(other)], "has no teleop channels"),
        (["record", "--out", str(run.clean)], "exists"),
    ]
    procs = [(spawn(["-m", "services.cli", *argv]), argv, why) for argv, why in cases]
    for p, argv, why in procs:
        out, _ = p.communicate(timeout=300)
        assert p.returncode == 2, (argv, out)
        assert why in out and (argv[-1] in out), (argv, out)
    assert os.path.getsize(run.clean) > 10000  # the refused record left the existing file alone
