"""How a wire message becomes an MCAP message and back: JSON with the model's JSON schema.

Every channel uses the `json` message encoding with a `jsonschema` schema, so Foxglove (and any
MCAP reader) shows every field without this project's code. The schema is generated from the
pydantic model; numpy arrays are nested JSON lists (NaN, "not detected", is `null`, since JSON
has no NaN), bytes are base64 strings. The operator's frames and the robot camera are written as
`foxglove.CompressedImage` (`timestamp`, `frame_id`, `format`, `data`), which Foxglove plays as
video, with the teleop fields beside those four, so `teleop replay` rebuilds the exact message.

Each channel's metadata names the wire schema (`teleop_schema`, e.g. "teleop.Frame/1"), the
stream and the session: that, not the JSON schema's name, is what the reader decodes by.
"""

from __future__ import annotations

import base64
import inspect
import json
import math
import typing
from typing import Any

import numpy as np
from pydantic.json_schema import GenerateJsonSchema

from shared.json_ready import json_ready
from shared.schemas import BY_SCHEMA, CameraFrame, Frame, Message

MESSAGE_ENCODING = "json"
SCHEMA_ENCODING = "jsonschema"
FOXGLOVE_IMAGE = "foxglove.CompressedImage"
#: Wire schemas written as foxglove.CompressedImage.
IMAGE_TYPES: tuple[type[Message], ...] = (Frame, CameraFrame)
#: Fields that hold a message's own time (unix s), in the order looked for: the publish time.
TIME_FIELDS = ("capture_time", "issued_time", "time", "frame_time")
#: The keys Foxglove's CompressedImage adds to the teleop fields (dropped again on decode).
_IMAGE_EXTRA = ("timestamp", "frame_id", "format")

#: foxglove.CompressedImage as Foxglove's own JSON schema describes it (foxglove/schemas).
COMPRESSED_IMAGE_PROPERTIES: dict[str, Any] = {
    "timestamp": {
        "type": "object",
        "title": "time",
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999999999},
        },
        "description": "Timestamp of image",
    },
    "frame_id": {"type": "string", "description": "Frame of reference for the image"},
    "data": {"type": "string", "contentEncoding": "base64", "description": "Compressed image data"},
    "format": {"type": "string", "description": "Image format: jpeg or png"},
}


class FormatError(ValueError):
    """An MCAP message that does not rebuild into its wire message."""


class _Schema(GenerateJsonSchema):
    """Pydantic's JSON schema, with numpy arrays as arrays and bytes as base64 strings."""

    def is_instance_schema(self, schema: Any) -> dict[str, Any]:
        return {"type": "array"}

    def bytes_schema(self, schema: Any) -> dict[str, Any]:
        return {"type": "string", "contentEncoding": "base64"}


def array_fields(cls: type[Message]) -> dict[str, tuple[int | None, str]]:
    """{field: (ndim or None when free, numpy kind)} of the model's numpy-array fields."""
    out: dict[str, tuple[int | None, str]] = {}
    for name, info in cls.model_fields.items():
        if info.annotation is not np.ndarray and "ndarray" not in str(info.annotation):
            continue
        # an optional array (`Array(...) | None`) keeps its validator inside the union's arm
        metadata = [*info.metadata]
        for arm in typing.get_args(info.annotation):
            metadata.extend(getattr(arm, "__metadata__", ()))
        for meta in metadata:
            func = getattr(meta, "func", None)
            if func is None or func.__name__ != "validate":
                continue
            free = inspect.getclosurevars(func).nonlocals
            shape, want = free.get("shape"), free.get("want")
            out[name] = (len(shape) if shape is not None else None, np.dtype(want).kind if want else "f")
    return out


def _array_schema(ndim: int | None, kind: str) -> dict[str, Any]:
    item: dict[str, Any] = {"type": ["number", "null"] if kind == "f" else "integer"}
    if ndim is None:
        return {"type": "array", "description": "numpy array as nested lists (null = NaN)"}
    for _ in range(ndim):
        item = {"type": "array", "items": item}
    item["description"] = "numpy array as nested lists (null = NaN: not detected)"
    return item


def json_schema(cls: type[Message]) -> tuple[str, bytes]:
    """(schema name, JSON schema bytes) of the channel that carries `cls`."""
    schema = cls.model_json_schema(schema_generator=_Schema)
    props = schema.setdefault("properties", {})
    for name, (ndim, kind) in array_fields(cls).items():
        desc = props.get(name, {}).get("description")
        props[name] = _array_schema(ndim, kind)
        if cls.model_fields[name].default is None and not cls.model_fields[name].is_required():
            props[name]["type"] = ["array", "null"]
        if desc:
            props[name]["description"] = desc
    schema["$comment"] = f"teleop wire schema {cls.SCHEMA}, written as JSON by teleop record"
    name = cls.SCHEMA
    if cls in IMAGE_TYPES:
        props.update(COMPRESSED_IMAGE_PROPERTIES)
        schema.pop("additionalProperties", None)
        schema["title"] = name = FOXGLOVE_IMAGE
    return name, json.dumps(schema, sort_keys=True).encode()


def own_time(msg: Message) -> float | None:
    """The message's own timestamp (unix s): its publish time in the recording."""
    for name in TIME_FIELDS:
        value = getattr(msg, name, None)
        if isinstance(value, float | int) and math.isfinite(value) and value > 0:
            return float(value)
    return None


def to_json(msg: Message, stream: str) -> bytes:
    """The MCAP message body of `msg` (published on `stream`)."""
    body = {name: json_ready(getattr(msg, name)) for name in type(msg).model_fields}
    if isinstance(msg, IMAGE_TYPES):
        t = own_time(msg) or 0.0
        sec = int(t)
        body["timestamp"] = {"sec": sec, "nsec": min(999_999_999, int(round((t - sec) * 1e9)))}
        body["frame_id"] = stream
        body["format"] = msg.encoding
    return json.dumps(body, separators=(",", ":"), allow_nan=False).encode()


def from_json(teleop_schema: str, data: bytes | memoryview) -> Message:
    """Rebuild the wire message of a channel whose metadata says `teleop_schema`."""
    cls = BY_SCHEMA.get(teleop_schema)
    if cls is None:
        raise FormatError(f"unknown teleop schema {teleop_schema!r}")
    try:
        body = json.loads(bytes(data))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise FormatError(f"{teleop_schema}: message is not JSON ({exc})") from None
    if not isinstance(body, dict):
        raise FormatError(f"{teleop_schema}: message is not a JSON object")
    if cls in IMAGE_TYPES:
        for extra in _IMAGE_EXTRA:
            body.pop(extra, None)
    try:
        for name, (_, kind) in array_fields(cls).items():
            if body.get(name) is not None:
                body[name] = np.array(body[name], dtype=np.float64 if kind == "f" else np.int64)
        for name, info in cls.model_fields.items():
            if info.annotation is bytes and isinstance(body.get(name), str):
                body[name] = base64.b64decode(body[name], validate=True)
        return cls.model_validate(body)
    except (ValueError, TypeError) as exc:  # pydantic's ValidationError is a ValueError
        raise FormatError(f"{teleop_schema}: {exc}") from None
