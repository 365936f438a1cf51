"""msgpack encoding of the wire messages, with validation on decode.

A payload is one msgpack map: the model's fields plus `schema` ("teleop.Frame/1"). Bytes stay
bytes; numpy arrays are maps `{dtype: "<f4", shape: [8, 2], data: <raw little-endian bytes>}`.
Decoding never trusts the sender: anything wrong (not msgpack, not a map, unknown schema or
version, a missing or mistyped field, NaN where not allowed, a payload over the size limit)
raises `CodecError`, whose message says what was wrong. Subscribers count and drop those.
"""

from __future__ import annotations

from typing import TypeVar, overload

import msgpack
from pydantic import ValidationError

from shared.schemas import BY_SCHEMA, Message

M = TypeVar("M", bound=Message)

#: Largest payload a decoder accepts (a 1280x960 JPEG is ~200 KB; a raw 640x480 BGR frame ~0.9 MB).
MAX_PAYLOAD_BYTES = 4 * 1024 * 1024


class CodecError(ValueError):
    """A payload that is not a valid message; `kind` is a short machine-readable class of problem."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


def encode(msg: Message) -> bytes:
    """Serialise a message (validated at construction) to msgpack bytes."""
    body = msg.model_dump(mode="python")
    body["schema"] = msg.SCHEMA
    try:
        return msgpack.packb(body, use_bin_type=True)
    except (OverflowError, TypeError, ValueError) as exc:  # e.g. an int beyond 64 bits in a free-form dict
        raise CodecError("unencodable", f"{msg.SCHEMA}: {exc}") from None


def _describe(exc: ValidationError) -> str:
    parts = []
    for err in exc.errors()[:5]:
        loc = ".".join(str(p) for p in err["loc"]) or "<message>"
        parts.append(f"{loc}: {err['msg']}")
    more = len(exc.errors()) - 5
    return "; ".join(parts) + (f"; +{more} more" if more > 0 else "")


@overload
def decode(payload: bytes | bytearray | memoryview, expected: type[M]) -> M: ...
@overload
def decode(payload: bytes | bytearray | memoryview, expected: None = None) -> Message: ...


def decode(
    payload: bytes | bytearray | memoryview,
    expected: type[M] | None = None,
    max_bytes: int = MAX_PAYLOAD_BYTES,
) -> Message:
    """Parse and validate one payload; `expected` restricts the schema accepted."""
    if len(payload) > max_bytes:
        raise CodecError("too_large", f"payload is {len(payload)} bytes, limit {max_bytes}")
    try:
        body = msgpack.unpackb(payload, raw=False, strict_map_key=True, use_list=True)
    except (msgpack.ExtraData, msgpack.FormatError, msgpack.StackError, ValueError, TypeError) as exc:
        raise CodecError("not_msgpack", str(exc) or type(exc).__name__) from None
    if not isinstance(body, dict):
        raise CodecError("not_a_map", f"top level is {type(body).__name__}, expected a map")
    schema = body.pop("schema", None)
    if not isinstance(schema, str):
        raise CodecError("no_schema", "missing 'schema' field")
    cls = BY_SCHEMA.get(schema)
    if cls is None:
        name = schema.split("/", 1)[0]
        known = [s for s in BY_SCHEMA if s.split("/", 1)[0] == name]
        if known:
            raise CodecError(
                "bad_version", f"{schema} is not supported (this build reads {', '.join(known)})"
            )
        raise CodecError("unknown_schema", f"unknown schema {schema!r}")
    if expected is not None and cls is not expected:
        raise CodecError("wrong_schema", f"got {schema}, expected {expected.SCHEMA}")
    try:
        return cls.model_validate(body)
    except ValidationError as exc:
        raise CodecError("invalid", f"{schema}: {_describe(exc)}") from None
