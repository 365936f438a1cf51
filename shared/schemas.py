"""Every message on the wire, as a pydantic v2 model.

Each model has a class-level `SCHEMA` ("teleop.<Name>/<version>") that the codec writes into
the payload's `schema` field and checks on decode; bump the version when a change breaks old
readers. Every message also carries the sender's `session` id. Arrays (node coordinates, joint
vectors) are numpy arrays in Python and travel as raw little-endian buffers with dtype and shape
(see `shared.codec`). Scalar floats reject NaN and infinity; node coordinates allow NaN, which
means "not detected" (docs/actions.md).
"""

from __future__ import annotations

import math
import re
from typing import Annotated, Any, ClassVar, Literal, get_args

import numpy as np
from pydantic import BaseModel, BeforeValidator, ConfigDict, Field, PlainSerializer

from shared.keys import SESSION_PATTERN

NODE_NAMES: tuple[str, ...] = (
    "left_shoulder",
    "right_shoulder",
    "right_elbow",
    "right_wrist",
    "right_pinky",
    "right_index",
    "right_thumb",
    "object",
)
N_NODES = len(NODE_NAMES)
ACTION_CLASSES: tuple[str, ...] = ("cut", "stab", "flip", "push")
IDLE = "idle"
ActionName = Literal["cut", "stab", "flip", "push"]
CommandAction = Literal["cut", "stab", "flip", "push", "hold", "stop", "resume"]
#: Who issues ActionCommands, a closed set: the robot keeps one id/epoch track per origin (an
#: open string let any publisher grow that table by one entry per fresh origin, without bound).
#: The recognizer and third-party clients send on robot/command, the operator's console on
#: operator/control; the robot refuses an origin on the other's key (counted as bad_origin).
CommandOrigin = Literal["recognizer", "operator", "client"]
COMMAND_ORIGINS: tuple[str, ...] = get_args(CommandOrigin)


# --------------------------------------------------------------------------- arrays


def encode_array(a: np.ndarray) -> dict[str, Any]:
    a = np.ascontiguousarray(a)
    le = a.astype(a.dtype.newbyteorder("<"), copy=False)
    return {"dtype": le.dtype.str, "shape": list(le.shape), "data": le.tobytes()}


#: The dtype strings an array map may name: a byte order, a kind (float, signed, unsigned, bool)
#: and an item size ("<f4", "|u1"). Anything richer ("f4,f4", "(2,)f4") makes numpy parse the
#: string as a Python expression, which raises SyntaxError on garbage: refuse it before numpy.
_DTYPE_RE = re.compile(r"[<>|=]?[fiub][0-9]{1,2}")
_ARRAY_KEYS = frozenset(("dtype", "shape", "data"))
MAX_ARRAY_DIMS = 8
#: Payload limits (bytes) by kind of message; see `Message.MAX_BYTES`.
MAX_IMAGE_MESSAGE_BYTES = 4 * 1024 * 1024  # a 1280x960 JPEG is ~200 KB; a raw 640x480 BGR frame ~0.9 MB
MAX_API_MESSAGE_BYTES = 1024 * 1024  # a Request/Reply of the robot API: thousands of waypoints
MAX_SMALL_MESSAGE_BYTES = 64 * 1024  # every other message is under 2 KB


def _array_from_map(value: dict[Any, Any]) -> np.ndarray:
    """The wire form `{dtype, shape, data}`, checked key by key: no coercion of a mistyped part."""
    if value.keys() != _ARRAY_KEYS:
        raise ValueError(
            f"array map needs exactly dtype, shape and data, got keys {sorted(map(repr, value))}"
        )
    dtype, dims, buf = value["dtype"], value["shape"], value["data"]
    if not isinstance(dtype, str) or not _DTYPE_RE.fullmatch(dtype):
        raise ValueError(f"array dtype {dtype!r:.40} is not a plain numeric dtype like '<f4'")
    try:
        src = np.dtype(dtype)
    except TypeError:  # "u16", "f3": the right form but no such type
        raise ValueError(f"array dtype {dtype!r} is not a numpy dtype") from None
    if (
        not isinstance(dims, list | tuple)
        or len(dims) > MAX_ARRAY_DIMS
        or not all(type(d) is int and d >= 0 for d in dims)  # type(): bool is an int
    ):
        raise ValueError(
            f"array shape must be a list of at most {MAX_ARRAY_DIMS} non-negative ints, got {dims!r:.60}"
        )
    if not isinstance(buf, bytes | bytearray | memoryview):
        raise ValueError("array data must be bytes")
    need = math.prod(dims) * src.itemsize  # exact: np.prod would wrap around on a huge shape
    if need != len(buf):
        raise ValueError(f"array data is {len(buf)} bytes, shape {tuple(dims)} of {src} needs {need}")
    try:
        return np.frombuffer(buf, dtype=src).reshape(dims)
    except (ValueError, OverflowError) as exc:  # a zero-size array with an absurd other dimension
        raise ValueError(f"array shape {tuple(dims)!r:.60}: {exc}") from None


def _array_validator(dtype: str, shape: tuple[int | None, ...] | None, allow_nan: bool):
    want = np.dtype(dtype)

    def validate(value: Any) -> np.ndarray:
        if isinstance(value, dict):
            arr = _array_from_map(value)
        elif isinstance(value, np.ndarray):
            arr = value
        elif isinstance(value, list | tuple):
            arr = np.asarray(value)  # no dtype: None or "x" inside must not turn into NaN
            if arr.dtype.kind not in "fiu":
                raise ValueError(f"array list must hold numbers only, got {arr.dtype}")
        else:
            raise ValueError(f"expected an array, got {type(value).__name__}")
        if arr.dtype.kind not in "fiub":
            raise ValueError(f"array dtype {arr.dtype} not allowed")
        with np.errstate(over="ignore", invalid="ignore"):  # 1e300 as <f4 becomes inf, refused below
            arr = arr.astype(want, copy=False)
        if shape is not None:
            if arr.ndim != len(shape) or any(
                s is not None and s != d for s, d in zip(shape, arr.shape, strict=True)
            ):
                raise ValueError(f"array shape {arr.shape} does not match {shape}")
        if want.kind == "f":
            bad = np.isinf(arr) if allow_nan else ~np.isfinite(arr)
            if bad.any():
                raise ValueError("array holds " + ("infinity" if allow_nan else "NaN or infinity"))
        return arr

    return validate


def Array(dtype: str, shape: tuple[int | None, ...] | None = None, allow_nan: bool = False) -> Any:
    """An ndarray field of fixed dtype (and optionally shape) serialised as a raw buffer."""
    return Annotated[
        np.ndarray,
        BeforeValidator(_array_validator(dtype, shape, allow_nan)),
        PlainSerializer(encode_array, return_type=dict),
    ]


class Message(BaseModel):
    """Base of every wire message.

    Strict: a mistyped field ("7" for an int, 1 for a bool, a str for bytes) is an error, never
    coerced; an int is still accepted for a float (msgpack senders may write 1.0 as 1). Container
    fields are `Field(strict=False)` so Python callers may pass a tuple for a list (msgpack always
    gives lists), while their items stay strict.
    """

    model_config = ConfigDict(
        extra="forbid", arbitrary_types_allowed=True, allow_inf_nan=False, frozen=False, strict=True
    )
    SCHEMA: ClassVar[str] = ""
    #: Largest payload a reader decodes for this schema, checked before unpacking: msgpack turns
    #: each 1-byte empty map into a Python dict, so 4 MB of them on the command key cost a
    #: subscriber ~270 MB. Small messages get a small limit.
    MAX_BYTES: ClassVar[int] = MAX_SMALL_MESSAGE_BYTES
    session: str = Field(pattern=SESSION_PATTERN, description="sender's session id")


class Frame(Message):
    """One operator camera image."""

    SCHEMA: ClassVar[str] = "teleop.Frame/1"
    MAX_BYTES: ClassVar[int] = MAX_IMAGE_MESSAGE_BYTES
    seq: int = Field(ge=0)
    capture_time: float = Field(description="unix time the image was captured, s")
    width: int = Field(gt=0, le=8192)
    height: int = Field(gt=0, le=8192)
    encoding: Literal["jpeg", "png", "bgr8"] = "jpeg"
    data: bytes
    truth: int | None = Field(
        None, description="ground-truth action index when the source knows it (-1 idle)"
    )


class Observation(Message):
    """The 8 graph nodes of one frame (docs/actions.md order), normalised image x,y; NaN = not detected."""

    SCHEMA: ClassVar[str] = "teleop.Observation/1"
    seq: int = Field(ge=0)
    frame_time: float = Field(description="capture time of the frame it came from, unix s")
    nodes: Array("<f4", (N_NODES, 2), allow_nan=True)  # type: ignore[valid-type]
    confidence: Array("<f4", (N_NODES,), allow_nan=True) | None = None  # type: ignore[valid-type]
    object_box: tuple[float, float, float, float] | None = Field(
        None, strict=False, description="detector box x1,y1,x2,y2 normalised"
    )
    source: Literal["perception", "replay", "synthetic"]
    timings_ms: dict[str, float] = Field(default_factory=dict, description="time spent per stage, ms")
    truth: int | None = Field(None, description="ground-truth action index when known (-1 idle)")
    dropped_frames: int = Field(0, ge=0, description="frames skipped by latest-frame-wins so far")


class Recognition(Message):
    """The classifier's output for one frame, and the FSM's state after it."""

    SCHEMA: ClassVar[str] = "teleop.Recognition/1"
    seq: int = Field(ge=0)
    frame_time: float
    time: float = Field(description="unix time the recognition was made")
    classes: list[str] = Field(strict=False)
    probabilities: Array("<f4", (None,)) | None = None  # type: ignore[valid-type]
    label: str | None = Field(None, description="argmax class, 'idle', or None while the window fills")
    confidence: float = Field(0.0, ge=0.0, le=1.0)
    window_fill: float = Field(ge=0.0, le=1.0)
    window_size: int = Field(gt=0)
    ready_fill: float = Field(
        1.0,
        ge=0.0,
        le=1.0,
        description="window fill from which windows are classified (1.0: full windows only)",
    )
    fps: float = Field(20.0, gt=0)
    fsm_state: str = Field("idle", description="idle | confirming | executing | hold")
    fsm_action: str | None = None
    fsm_count: int = 0
    fsm_needed: int = 0
    fsm_reason: str = ""
    timings_ms: dict[str, float] = Field(default_factory=dict)
    truth: int | None = None
    unsure: bool = Field(False, description="the unfamiliar-motion gate kept this window from counting")
    familiarity: float | None = Field(None, description="the gate's score (higher = more familiar)")


class ActionCommand(Message):
    """The action the robot should be doing now; re-sent at a fixed rate (level-triggered)."""

    SCHEMA: ClassVar[str] = "teleop.ActionCommand/1"
    command_id: int = Field(ge=0, description="monotonic per recognizer run")
    action: CommandAction
    issued_time: float
    ttl_s: float = Field(0.5, gt=0, le=60)
    recognition_seq: int | None = None
    reason: str = ""
    origin: CommandOrigin = Field(
        "recognizer",
        description="who issued it: recognizer or client (robot/command), operator (operator/control)",
    )
    epoch: int = Field(0, ge=0, description="issuer's start time in ms; a new epoch resets id ordering")


class RobotState(Message):
    """The simulated arm's state, published at the control rate."""

    SCHEMA: ClassVar[str] = "teleop.RobotState/1"
    time: float
    sim_time: float = 0.0
    joint_names: list[str] = Field(strict=False)
    positions: Array("<f8", (None,))  # type: ignore[valid-type]
    velocities: Array("<f8", (None,))  # type: ignore[valid-type]
    efforts: Array("<f8", (None,)) | None = None  # type: ignore[valid-type]
    endpoint_position: Array("<f8", (3,))  # type: ignore[valid-type]
    endpoint_orientation: Array("<f8", (4,))  # type: ignore[valid-type]
    executing: str | None = Field(None, description="action whose trajectory is running")
    progress: float = Field(0.0, ge=0.0, le=1.0)
    started_time: float | None = Field(None, description="unix time the current trajectory started")
    last_command_id: int = -1
    last_command_origin: str = ""
    mode: Literal["idle", "executing", "hold", "stopped", "watchdog"] = "idle"
    sponge_position: Array("<f8", (3,)) | None = None  # type: ignore[valid-type]
    counters: dict[str, int] = Field(default_factory=dict)


class CameraFrame(Message):
    """The robot-side camera image, for the operator's visual feedback."""

    SCHEMA: ClassVar[str] = "teleop.CameraFrame/1"
    MAX_BYTES: ClassVar[int] = MAX_IMAGE_MESSAGE_BYTES
    seq: int = Field(ge=0)
    time: float
    width: int = Field(gt=0, le=8192)
    height: int = Field(gt=0, le=8192)
    encoding: Literal["jpeg", "png"] = "jpeg"
    data: bytes


class Heartbeat(Message):
    """Periodic status of a service: alive, and its counters."""

    SCHEMA: ClassVar[str] = "teleop.Heartbeat/1"
    service: str
    pid: int
    seq: int = Field(ge=0)
    time: float
    started_time: float
    counters: dict[str, int] = Field(default_factory=dict)
    status: str = "ok"


class Request(Message):
    """A request to a queryable (the robot's Intera-style API): a method name and its arguments."""

    SCHEMA: ClassVar[str] = "teleop.Request/1"
    MAX_BYTES: ClassVar[int] = MAX_API_MESSAGE_BYTES
    method: str
    args: dict[str, Any] = Field(
        default_factory=dict, description="free-form: any msgpack data; the method checks its own arguments"
    )


class Reply(Message):
    """The answer to a Request: `ok` with a result, or an error text."""

    SCHEMA: ClassVar[str] = "teleop.Reply/1"
    MAX_BYTES: ClassVar[int] = MAX_API_MESSAGE_BYTES
    ok: bool
    result: Any = Field(None, description="free-form: any msgpack data")
    error: str = ""


ALL_MESSAGES: tuple[type[Message], ...] = (
    Frame,
    Observation,
    Recognition,
    ActionCommand,
    RobotState,
    CameraFrame,
    Heartbeat,
    Request,
    Reply,
)
BY_SCHEMA: dict[str, type[Message]] = {m.SCHEMA: m for m in ALL_MESSAGES}
