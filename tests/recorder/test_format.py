"""The MCAP format of a recording, without processes: every wire message survives JSON and back,
its JSON schema describes what is written, a file cut anywhere reads up to its last complete
chunk, bad files are refused naming the file, and observations become a keypoint session."""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer

from services.recorder import format as fmt
from services.recorder.reading import RecordingError, messages, scan
from services.recorder.replay import Replayer, replay_streams, to_session
from services.recorder.writer import McapSink
from shared import keys
from shared.codec import decode, encode
from shared.schemas import (
    ActionCommand,
    CameraFrame,
    Frame,
    Heartbeat,
    Observation,
    Recognition,
    Reply,
    Request,
    RobotState,
)
from shared.sessions import load_session

S = "rec"


def _obs(seq: int, t: float, truth: int | None = None) -> Observation:
    nodes = np.random.default_rng(seq).random((8, 2)).astype(np.float32)
    nodes[3] = np.nan  # a landmark not detected
    return Observation(
        session=S,
        seq=seq,
        frame_time=t,
        nodes=nodes,
        confidence=np.linspace(0, 1, 8, dtype=np.float32),
        object_box=(0.1, 0.2, 0.3, 0.4),
        source="synthetic",
        truth=truth,
    )


def _samples() -> list[tuple[str, object]]:
    t = time.time()
    return [
        (
            keys.FRAME,
            Frame(session=S, seq=3, capture_time=t, width=4, height=2, data=b"\xff\xd8\x00jpg", truth=1),
        ),
        (keys.OBSERVATION, _obs(4, t, truth=2)),
        (
            keys.RECOGNITION,
            Recognition(
                session=S,
                seq=4,
                frame_time=t,
                time=t + 0.01,
                classes=["cut", "stab", "flip", "push", "idle"],
                probabilities=np.array([0.1, 0.2, 0.3, 0.2, 0.2], np.float32),
                label="flip",
                confidence=0.3,
                window_fill=1.0,
                window_size=40,
                timings_ms={"model": 1.5},
            ),
        ),
        (keys.COMMAND, ActionCommand(session=S, command_id=7, action="stab", issued_time=t, epoch=12)),
        (
            keys.STATE,
            RobotState(
                session=S,
                time=t,
                joint_names=["right_j0", "right_j1"],
                positions=np.array([0.1, -0.2]),
                velocities=np.zeros(2),
                endpoint_position=np.array([0.6, 0.0, 0.1]),
                endpoint_orientation=np.array([0.0, 1.0, 0.0, 0.0]),
                mode="executing",
                executing="stab",
                sponge_position=np.array([0.6, 0.1, 0.0]),
                counters={"commands": 3},
            ),
        ),
        (keys.CAMERA, CameraFrame(session=S, seq=9, time=t, width=2, height=2, data=b"\xff\xd8\xff\x00")),
        (
            keys.HEARTBEAT.format(service="robot"),
            Heartbeat(
                session=S, service="robot", pid=1, seq=0, time=t, started_time=t - 1, counters={"a": 1}
            ),
        ),
        ("robot/api", Request(session=S, method="joint_angles", args={"x": [1, 2]})),
        ("robot/api", Reply(session=S, ok=True, result={"right_j0": 0.5})),
    ]


@pytest.mark.parametrize("stream,msg", _samples(), ids=lambda v: getattr(v, "SCHEMA", v))
def test_every_message_round_trips_through_json(stream: str, msg) -> None:
    data = fmt.to_json(msg, stream)
    body = json.loads(data)
    _validate(json.loads(fmt.json_schema(type(msg))[1]), body)
    back = fmt.from_json(msg.SCHEMA, data)
    assert encode(back) == encode(msg)  # the same wire bytes: nothing lost, NaN included
    if isinstance(msg, Frame | CameraFrame):  # what Foxglove's image panel reads
        assert body["format"] == "jpeg" and body["frame_id"] == stream
        assert abs(body["timestamp"]["sec"] + body["timestamp"]["nsec"] / 1e9 - fmt.own_time(msg)) < 1e-6
        assert fmt.json_schema(type(msg))[0] == "foxglove.CompressedImage"


def test_nan_is_null_in_json_and_nan_again() -> None:
    obs = _obs(0, time.time())
    body = json.loads(fmt.to_json(obs, keys.OBSERVATION))
    assert body["nodes"][3] == [None, None]
    assert np.isnan(fmt.from_json(obs.SCHEMA, json.dumps(body).encode()).nodes[3]).all()


def test_a_message_that_does_not_validate_is_refused() -> None:
    body = json.loads(fmt.to_json(_obs(0, time.time()), keys.OBSERVATION))
    body["nodes"] = [[1.0, 2.0]]  # not 8 nodes
    with pytest.raises(fmt.FormatError, match="teleop.Observation/1"):
        fmt.from_json(Observation.SCHEMA, json.dumps(body).encode())


def _record(path: Path, n: int = 400, chunk_size: int = 4096, close: bool = True) -> bytes:
    """n observations then a command, 50 ms apart in log time; returns the bytes before close."""
    sink = McapSink(path, S, chunk_size=chunk_size)
    t0 = time.time()
    for i in range(n):
        sink.write(keys.OBSERVATION, _obs(i, t0 + i * 0.05, truth=i % 3 - 1), int((t0 + i * 0.05) * 1e9))
    sink.write(
        keys.COMMAND,
        ActionCommand(session=S, command_id=0, action="cut", issued_time=t0),
        int((t0 + n * 0.05) * 1e9),
    )
    before = path.read_bytes()
    if close:
        sink.close({"received": n + 1})
    return before


def test_a_clean_file_has_its_summary_and_a_channel_per_key(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    _record(path)
    with path.open("rb") as fh:
        summary = make_reader(fh).get_summary()
    assert summary is not None and summary.statistics.message_count == 401
    assert {c.topic for c in summary.channels.values()} == {
        f"teleop/{S}/operator/observation",
        f"teleop/{S}/robot/command",
    }
    assert {s.encoding for s in summary.schemas.values()} == {"jsonschema"}
    assert all(c.message_encoding == "json" for c in summary.channels.values())
    assert all(ch.compression == "zstd" for ch in summary.chunk_indexes)
    rec = scan(path)
    assert rec.truncated is None and rec.by_stream() == {"operator/observation": 400, "robot/command": 1}
    assert rec.metadata["teleop_counts"] == {"received": "401"}


def test_a_file_cut_anywhere_reads_up_to_its_last_complete_chunk(tmp_path: Path) -> None:
    """What a SIGKILL leaves: the writer's bytes so far, cut at any point after the first chunk."""
    path = tmp_path / "a.mcap"
    unfinished = _record(path, close=False)  # as on disk while recording (no summary yet)
    full = scan(path)  # still open: reads what is on disk
    assert full.truncated is not None and 300 < full.messages <= 401  # all but the chunk being filled
    cut_path = tmp_path / "cut.mcap"
    previous = -1
    for cut in [*range(len(unfinished) // 4, len(unfinished), len(unfinished) // 7), len(unfinished)]:
        cut_path.write_bytes(unfinished[:cut])
        rec = scan(cut_path)
        got = [i.decode(m.data) for i, m in messages(rec)]
        seqs = [m.seq for m in got if isinstance(m, Observation)]
        assert seqs == list(range(len(seqs))), "a complete chunk lost a message"
        assert len(got) == rec.messages >= previous
        previous = len(got)
    assert previous == full.messages


@pytest.mark.parametrize(
    "content,problem",
    [
        (b"", "empty file"),
        (b"PK\x03\x04 not an mcap file at all" * 10, "not an MCAP file"),
        (None, "truncated beyond repair"),
        ("other", "has no teleop channels"),
    ],
)
def test_bad_files_are_refused_naming_the_file(tmp_path: Path, content, problem: str) -> None:
    path = tmp_path / "bad.mcap"
    if content is None:
        path.write_bytes(_record(tmp_path / "good.mcap")[:60])  # the header and not one chunk
    elif content == "other":
        with path.open("wb") as fh:  # a valid MCAP file from something else
            w = Writer(fh)
            w.start()
            sid = w.register_schema("x", "jsonschema", b"{}")
            cid = w.register_channel("/tf", "json", sid)
            w.add_message(cid, log_time=1, data=b"{}", publish_time=1)
            w.finish()
    else:
        path.write_bytes(content)
    with pytest.raises(RecordingError, match=problem) as err:
        scan(path)
    assert str(path) in str(err.value)


def test_missing_file_and_an_existing_out_are_refused(tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="file not found"):
        scan(tmp_path / "none.mcap")
    (tmp_path / "x.mcap").write_bytes(b"keep me")
    with pytest.raises(ValueError, match="exists"):
        McapSink(tmp_path / "x.mcap", S)
    assert (tmp_path / "x.mcap").read_bytes() == b"keep me"


def test_to_session_writes_observations_with_their_labels(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    _record(path, n=100)
    data = to_session(scan(path), tmp_path / "s.npz")
    back = load_session(tmp_path / "s.npz")
    assert back.n_frames == 100 and back.fps == pytest.approx(20.0)
    assert back.labels.tolist() == [i % 3 - 1 for i in range(100)]
    assert np.isnan(back.nodes[:, 3]).all() and not np.isnan(back.nodes[:, 0]).any()
    assert back.meta["source"] == str(path) and back.confidence is not None
    assert data.n_frames == back.n_frames


def test_to_session_refuses_a_file_without_observations(tmp_path: Path) -> None:
    path = tmp_path / "cmd.mcap"
    sink = McapSink(path, S)
    sink.write(keys.COMMAND, ActionCommand(session=S, command_id=0, action="cut", issued_time=1.0), 1)
    sink.close()
    with pytest.raises(RecordingError, match="no operator/observation"):
        to_session(scan(path), tmp_path / "s.npz")
    with pytest.raises(RecordingError, match="no operator messages"):
        replay_streams(scan(path), "operator")


def test_replayer_keeps_the_timing_shifts_times_and_continues_seqs_on_loop(tmp_path: Path) -> None:
    path = tmp_path / "a.mcap"
    _record(path, n=20)
    rec = scan(path)
    sent: list[tuple[float, str, object]] = []
    t0 = time.monotonic()

    def publish(stream: str, msg) -> None:
        sent.append((time.monotonic() - t0, stream, decode(encode(msg))))  # what a subscriber gets
        if len(sent) == 42:  # 21 messages a pass
            rp.stop.set()

    rp = Replayer(rec, publish, "other", speed=4.0, loop=True)
    rp.run()
    obs = [(t, m) for t, s, m in sent if s == keys.OBSERVATION]
    assert [m.seq for _, m in obs] == list(range(40))  # the second pass goes on from 20
    assert all(m.session == "other" for _, _, m in sent)
    times = [m.frame_time for _, m in obs]
    assert all(b > a for a, b in zip(times, times[1:], strict=False))  # frame times keep increasing
    # 50 ms apart, at 4x: never before its time (how soon after is bench/record.py's figure)
    assert all(t >= i * 0.05 / 4.0 for i, (t, _) in enumerate(obs[:20]))
    assert len(rp.stats.lateness_s) == rp.stats.published == 42
    assert min(rp.stats.lateness_s) >= 0.0
    assert abs(obs[0][1].frame_time - time.time()) < 5.0  # re-stamped to now, not the recording's date


def _validate(schema: dict, value, where: str = "$") -> None:
    """The subset of JSON Schema the recorder writes: type, properties, required, items, anyOf."""
    if "anyOf" in schema:
        errors = []
        for option in schema["anyOf"]:
            try:
                _validate(option, value, where)
                return
            except AssertionError as exc:
                errors.append(str(exc))
        raise AssertionError(f"{where}: matches no anyOf option: {errors}")
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        kinds = {
            "object": dict,
            "array": list,
            "string": str,
            "integer": int,
            "number": (int, float),
            "boolean": bool,
            "null": type(None),
        }
        ok = any(
            isinstance(value, kinds[t]) and not (t in ("integer", "number") and isinstance(value, bool))
            for t in types
        )
        assert ok, f"{where}: {value!r:.60} is not {types}"
    if isinstance(value, dict):
        for name in schema.get("required", []):
            assert name in value, f"{where}: missing {name}"
        props = schema.get("properties", {})
        if schema.get("additionalProperties") is False:
            assert set(value) <= set(props), f"{where}: extra {set(value) - set(props)}"
        for name, sub in props.items():
            if name in value:
                _validate(sub, value[name], f"{where}.{name}")
    if isinstance(value, list) and isinstance(schema.get("items"), dict):
        for i, item in enumerate(value):
            _validate(schema["items"], item, f"{where}[{i}]")


def test_the_foxglove_layout_names_recorded_topics_and_fields() -> None:
    """Every message path in docs/foxglove_layout.json is a field the recording has."""
    import re

    from shared.schemas import BY_SCHEMA

    by_stream = {
        keys.OBSERVATION: Observation,
        keys.RECOGNITION: Recognition,
        keys.STATE: RobotState,
        keys.CAMERA: CameraFrame,
    }
    layout = json.loads((Path(__file__).resolve().parents[2] / "docs" / "foxglove_layout.json").read_text())
    found = 0
    for text in re.findall(r'"(?:value|topicPath|imageTopic)": "((?:[^"\\]|\\.)*)"', json.dumps(layout)):
        text = text.replace('\\"', '"')
        m = re.fullmatch(r'"?teleop/default/([a-z/]+?)"?(?:\.(\w+)((?:\[[0-9:]+\])*))?', text)
        assert m, text
        stream, name, index = m.groups()
        cls = by_stream[stream]
        assert cls.SCHEMA in BY_SCHEMA
        if name:
            schema = json.loads(fmt.json_schema(cls)[1])
            assert name in schema["properties"], text
            if index:
                ndim, _ = fmt.array_fields(cls)[name]
                assert index.count("[") == ndim, text
        found += 1
    assert found >= 15
