"""Codec round trips for every message, and every class of bad payload giving CodecError."""

from __future__ import annotations

import math

import msgpack
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from shared.codec import MAX_PAYLOAD_BYTES, CodecError, decode, encode
from shared.schemas import (
    ALL_MESSAGES,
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

finite = st.floats(allow_nan=False, allow_infinity=False, width=32, min_value=-1e6, max_value=1e6)
times = st.floats(min_value=0, max_value=2e9, allow_nan=False)
sessions = st.from_regex(r"[a-z0-9_-]{1,12}", fullmatch=True)
small_int = st.integers(min_value=0, max_value=2**40)
counters = st.dictionaries(st.from_regex(r"[a-z_]{1,10}", fullmatch=True), st.integers(0, 2**31), max_size=4)


def arrays(shape, dtype, nan_ok=False):
    elems = st.floats(
        allow_nan=False,
        allow_infinity=False,
        width=32 if dtype == np.float32 else 64,
        min_value=-10,
        max_value=10,
    )
    if nan_ok:
        elems = elems | st.just(float("nan"))
    return st.lists(elems, min_size=int(np.prod(shape)), max_size=int(np.prod(shape))).map(
        lambda v: np.asarray(v, dtype=dtype).reshape(shape)
    )


STRATEGIES = {
    Frame: st.builds(
        Frame,
        session=sessions,
        seq=small_int,
        capture_time=times,
        width=st.integers(1, 4096),
        height=st.integers(1, 4096),
        encoding=st.sampled_from(["jpeg", "png", "bgr8"]),
        data=st.binary(max_size=2048),
        truth=st.none() | st.integers(-1, 3),
    ),
    Observation: st.builds(
        Observation,
        session=sessions,
        seq=small_int,
        frame_time=times,
        nodes=arrays((8, 2), np.float32, nan_ok=True),
        confidence=st.none() | arrays((8,), np.float32),
        object_box=st.none() | st.tuples(finite, finite, finite, finite),
        source=st.sampled_from(["perception", "replay", "synthetic"]),
        timings_ms=st.dictionaries(st.sampled_from(["pose", "detect"]), finite),
    ),
    Recognition: st.builds(
        Recognition,
        session=sessions,
        seq=small_int,
        frame_time=times,
        time=times,
        classes=st.just(["cut", "stab", "flip", "push", "idle"]),
        probabilities=st.none() | arrays((5,), np.float32),
        label=st.none() | st.sampled_from(["cut", "idle"]),
        confidence=st.floats(0, 1),
        window_fill=st.floats(0, 1),
        window_size=st.integers(1, 200),
        fsm_state=st.sampled_from(["idle", "executing"]),
    ),
    ActionCommand: st.builds(
        ActionCommand,
        session=sessions,
        command_id=small_int,
        action=st.sampled_from(["cut", "stab", "flip", "push", "hold", "stop"]),
        issued_time=times,
        ttl_s=st.floats(0.01, 60),
        recognition_seq=st.none() | small_int,
        reason=st.text(max_size=30),
    ),
    RobotState: st.builds(
        RobotState,
        session=sessions,
        time=times,
        joint_names=st.just([f"right_j{i}" for i in range(7)]),
        positions=arrays((7,), np.float64),
        velocities=arrays((7,), np.float64),
        endpoint_position=arrays((3,), np.float64),
        endpoint_orientation=arrays((4,), np.float64),
        executing=st.none() | st.just("cut"),
        progress=st.floats(0, 1),
        last_command_id=st.integers(-1, 2**31),
        counters=counters,
    ),
    CameraFrame: st.builds(
        CameraFrame,
        session=sessions,
        seq=small_int,
        time=times,
        width=st.integers(1, 640),
        height=st.integers(1, 480),
        data=st.binary(max_size=1024),
    ),
    Heartbeat: st.builds(
        Heartbeat,
        session=sessions,
        service=st.sampled_from(["robot", "recognizer"]),
        pid=st.integers(1, 2**22),
        seq=small_int,
        time=times,
        started_time=times,
        counters=counters,
    ),
    Request: st.builds(
        Request,
        session=sessions,
        method=st.sampled_from(["joint_angles", "send_trajectory"]),
        args=st.dictionaries(
            st.text(max_size=5), st.integers(-(2**63), 2**63 - 1) | st.text(max_size=5), max_size=3
        ),
    ),
    Reply: st.builds(
        Reply,
        session=sessions,
        ok=st.booleans(),
        result=st.none() | st.integers(-(2**63), 2**63 - 1) | st.text(max_size=8),
        error=st.text(max_size=20),
    ),
}


def test_every_message_has_a_strategy() -> None:
    assert set(STRATEGIES) == set(ALL_MESSAGES)


def _equal(a, b) -> bool:
    if isinstance(a, np.ndarray):
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, float) and math.isnan(a):
        return math.isnan(b)
    return a == b


@pytest.mark.parametrize("cls", ALL_MESSAGES, ids=lambda c: c.__name__)
@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_round_trip(cls, data) -> None:
    msg = data.draw(STRATEGIES[cls])
    back = decode(encode(msg), cls)
    assert type(back) is cls
    for name in cls.model_fields:
        assert _equal(getattr(msg, name), getattr(back, name)), name


def test_arrays_travel_as_raw_little_endian_buffers() -> None:
    nodes = np.arange(16, dtype=np.float32).reshape(8, 2)
    raw = msgpack.unpackb(
        encode(Observation(session="s", seq=1, frame_time=1.0, nodes=nodes, source="replay"))
    )
    assert raw["schema"] == "teleop.Observation/1"
    assert raw["nodes"]["dtype"] == "<f4" and raw["nodes"]["shape"] == [8, 2]
    assert raw["nodes"]["data"] == nodes.astype("<f4").tobytes()


def _obs_body(**changes):
    body = msgpack.unpackb(
        encode(
            Observation(
                session="s", seq=1, frame_time=1.0, nodes=np.zeros((8, 2), np.float32), source="replay"
            )
        )
    )
    body.update(changes)
    return msgpack.packb(body, use_bin_type=True)


def _cmd_body(**changes):
    body = msgpack.unpackb(encode(ActionCommand(session="s", command_id=3, action="cut", issued_time=1.0)))
    body.update(changes)
    for k, v in list(body.items()):
        if v is _DROP:
            del body[k]
    return msgpack.packb(body, use_bin_type=True)


_DROP = object()


@pytest.mark.parametrize(
    "payload, kind",
    [
        (b"\xc1\xc1\xc1", "not_msgpack"),
        (b"", "not_msgpack"),
        (msgpack.packb([1, 2, 3]), "not_a_map"),
        (msgpack.packb({"a": 1}), "no_schema"),
        (_cmd_body(schema="teleop.Nope/1"), "unknown_schema"),
        (_cmd_body(schema="teleop.ActionCommand/9"), "bad_version"),
        (_cmd_body(command_id=_DROP), "invalid"),
        (_cmd_body(command_id="three"), "invalid"),
        (_cmd_body(action="dance"), "invalid"),
        (_cmd_body(issued_time=float("nan")), "invalid"),
        (_cmd_body(ttl_s=float("inf")), "invalid"),
        (_cmd_body(surprise=1), "invalid"),
        (_obs_body(nodes={"dtype": "<f4", "shape": [8, 2], "data": b"\x00" * 10}), "invalid"),
        (_obs_body(nodes={"dtype": "<f4", "shape": [7, 2], "data": b"\x00" * 56}), "invalid"),
        (
            _obs_body(nodes={"dtype": "<f4", "shape": [8, 2], "data": np.full(16, np.inf, "<f4").tobytes()}),
            "invalid",
        ),
        (_obs_body(nodes={"dtype": "<f4", "shape": [float("inf"), 2], "data": b""}), "invalid"),
        (_obs_body(nodes={"dtype": "bogus", "shape": [8, 2], "data": b""}), "invalid"),
    ],
)
def test_bad_payloads_raise_codec_error(payload: bytes, kind: str) -> None:
    with pytest.raises(CodecError) as info:
        decode(payload)
    assert info.value.kind == kind, str(info.value)


def test_error_names_the_field() -> None:
    with pytest.raises(CodecError, match="command_id"):
        decode(_cmd_body(command_id="three"))


def test_payload_size_limit() -> None:
    big = encode(
        Frame(session="s", seq=0, capture_time=0, width=1, height=1, data=b"x" * (MAX_PAYLOAD_BYTES + 1))
    )
    with pytest.raises(CodecError) as info:
        decode(big)
    assert info.value.kind == "too_large"


def _bloated_command(n_maps: int) -> bytes:
    """An ActionCommand map with a stray field holding `n_maps` empty maps: 1 byte each on the
    wire, a Python dict each once unpacked."""
    body = msgpack.unpackb(encode(ActionCommand(session="s", command_id=1, action="cut", issued_time=0)))
    body["junk"] = [{}] * n_maps
    return msgpack.packb(body)


def test_small_schemas_have_a_small_limit_checked_before_unpacking() -> None:
    hostile = _bloated_command(2_000_000)  # ~2 MB: ~300 MB of dicts if it were unpacked
    assert ActionCommand.MAX_BYTES < len(hostile) < MAX_PAYLOAD_BYTES
    with pytest.raises(CodecError) as info:
        decode(hostile, ActionCommand)
    assert info.value.kind == "too_large"
    assert "teleop.ActionCommand/1 limit 65536" in str(info.value)
    # Not even msgpack, but too large for the expected schema: refused by size, never parsed.
    with pytest.raises(CodecError) as info:
        decode(b"\xc1" * (ActionCommand.MAX_BYTES + 1), ActionCommand)
    assert info.value.kind == "too_large"
    # Untyped readers learn the schema first, then apply its limit.
    with pytest.raises(CodecError) as info:
        decode(_bloated_command(100_000))
    assert info.value.kind == "too_large"
    assert "teleop.ActionCommand/1 limit" in str(info.value)


def test_image_and_api_messages_keep_their_larger_limits() -> None:
    assert Frame.MAX_BYTES == CameraFrame.MAX_BYTES == MAX_PAYLOAD_BYTES
    assert Request.MAX_BYTES == Reply.MAX_BYTES == 1024 * 1024
    frame = Frame(session="s", seq=0, capture_time=0, width=1, height=1, data=b"x" * 1_000_000)
    assert decode(encode(frame), Frame).data == frame.data
    waypoints = [{"joint_angles": [0.1] * 7, "speed": 0.5}] * 2000  # ~150 KB
    req = Request(session="s", method="run_trajectory", args={"waypoints": waypoints})
    assert len(encode(req)) > Heartbeat.MAX_BYTES
    assert decode(encode(req), Request).args["waypoints"][1999]["speed"] == 0.5


def test_expected_type_is_enforced() -> None:
    payload = encode(Heartbeat(session="s", service="x", pid=1, seq=0, time=0, started_time=0))
    with pytest.raises(CodecError) as info:
        decode(payload, ActionCommand)
    assert info.value.kind == "wrong_schema"


def test_nan_nodes_are_allowed_but_scalar_nan_is_not() -> None:
    nodes = np.full((8, 2), np.nan, np.float32)
    back = decode(encode(Observation(session="s", seq=0, frame_time=0, nodes=nodes, source="perception")))
    assert np.isnan(back.nodes).all()
    with pytest.raises(ValueError):
        RobotState(
            session="s",
            time=0,
            joint_names=["a"],
            positions=[float("nan")],
            velocities=[0.0],
            endpoint_position=[0, 0, 0],
            endpoint_orientation=[0, 0, 0, 1],
        )


def test_unencodable_values_raise_codec_error() -> None:
    with pytest.raises(CodecError) as info:
        encode(Request(session="s", method="m", args={"x": 2**70}))
    assert info.value.kind == "unencodable"


@pytest.mark.parametrize(
    "dtype", ["<,4", "f4,", "f4,(", ",", "i4,)", "(2,)f4", "f4,f4", "U", "O", "V4", "u16", 5]
)
def test_dtype_must_be_a_plain_numeric_dtype(dtype) -> None:
    # numpy parses "<,4" and friends as a Python expression and raised SyntaxError, not CodecError
    with pytest.raises(CodecError) as info:
        decode(_obs_body(nodes={"dtype": dtype, "shape": [8, 2], "data": b"\x00" * 64}))
    assert info.value.kind == "invalid" and "nodes" in str(info.value)


def test_an_unexpected_validator_exception_is_still_a_codec_error(monkeypatch) -> None:
    import shared.schemas

    def boom(value):
        raise SyntaxError("a library raising something nobody expected")

    monkeypatch.setattr(shared.schemas, "_array_from_map", boom)
    with pytest.raises(CodecError) as info:
        decode(_obs_body())
    assert info.value.kind == "invalid" and "SyntaxError" in str(info.value)


def _arr(**changes):
    base = {"dtype": "<f4", "shape": [8, 2], "data": b"\x00" * 64}
    base.update(changes)
    return base


@pytest.mark.parametrize(
    "payload, field",
    [
        (_cmd_body(command_id="7"), "command_id"),
        (_cmd_body(command_id=True), "command_id"),
        (_cmd_body(epoch=3.0), "epoch"),
        (_cmd_body(ttl_s="0.4"), "ttl_s"),
        (_cmd_body(reason=b"abc"), "reason"),
        (_cmd_body(session=""), "session"),
        (_cmd_body(session="a/b*"), "session"),
        (_cmd_body(session="abc\n"), "session"),
        (msgpack.packb({"schema": "teleop.Reply/1", "session": "s", "ok": "false"}), "ok"),
        (msgpack.packb({"schema": "teleop.Reply/1", "session": "s", "ok": 0}), "ok"),
        (
            msgpack.packb(
                {
                    "schema": "teleop.Frame/1",
                    "session": "s",
                    "seq": 0,
                    "capture_time": 0.0,
                    "width": 1,
                    "height": 1,
                    "data": "not bytes",
                }
            ),
            "data",
        ),
        (_obs_body(nodes=_arr(shape="82")), "nodes"),
        (_obs_body(nodes=_arr(shape=[8.0, 2.0])), "nodes"),
        (_obs_body(nodes=_arr(shape=[8, True, 2])), "nodes"),
        (_obs_body(nodes=_arr(shape=[-8, -2])), "nodes"),
        (_obs_body(nodes=_arr(junk=1)), "nodes"),
        (_obs_body(nodes={"dtype": "<f4", "shape": [8, 2]}), "nodes"),
        (_obs_body(nodes=[[None, 0.5]] * 8), "nodes"),
        (_obs_body(nodes=[["x", 0.5]] * 8), "nodes"),
        (_obs_body(seq=1.0), "seq"),
        (_obs_body(object_box=["0", 0.0, 1.0, 1.0]), "object_box"),
        (_obs_body(timings_ms={"pose": "1.5"}), "timings_ms"),
    ],
)
def test_mistyped_fields_are_refused_not_coerced(payload: bytes, field: str) -> None:
    with pytest.raises(CodecError) as info:
        decode(payload)
    assert info.value.kind == "invalid" and field in str(info.value), str(info.value)


def test_an_int_is_still_a_float_and_containers_come_as_lists() -> None:
    # a msgpack writer may send 1.0 as 1; msgpack gives a list for a tuple field
    cmd = decode(_cmd_body(issued_time=1, ttl_s=2))
    assert type(cmd.issued_time) is float and cmd.issued_time == 1.0 and cmd.ttl_s == 2.0
    obs = decode(_obs_body(object_box=[0, 0.25, 1, 1.0]))
    assert obs.object_box == (0.0, 0.25, 1.0, 1.0)
    # Python callers may still pass a tuple for a list field
    rec = Recognition(
        session="s", seq=0, frame_time=0.0, time=0.0, classes=("cut", "stab"), window_fill=1.0, window_size=8
    )
    assert decode(encode(rec)).classes == ["cut", "stab"]


def test_free_form_request_args_may_hold_nan() -> None:
    # documented exemption (docs/protocol.md): the method checks its own arguments
    back = decode(encode(Request(session="s", method="m", args={"p": [float("nan")]})))
    assert math.isnan(back.args["p"][0])
