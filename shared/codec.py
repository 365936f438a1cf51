"""msgpack encoding of the wire messages, with validation on decode.

A payload is one msgpack map: the model's fields plus `schema` ("teleop.Frame/1"). Bytes stay
bytes; numpy arrays are maps `{dtype: "<f4", shape: [8, 2], data: <raw little-endian bytes>}`.
Decoding never trusts the sender: anything wrong (not msgpack, not a map, unknown schema or
version, a missing or mistyped field, NaN where not allowed, a payload over its schema's size
limit: `Message.MAX_BYTES`, 64 KiB for most, 4 MiB for images)
raises `CodecError`, whose message says what was wrong. Subscribers count and drop those.
"""

from __future__ import annotations

import threading
import types
import typing
from typing import Literal, TypeVar, Union, overload

import msgpack
from pydantic import PlainSerializer, ValidationError, WrapSerializer

from shared.schemas import BY_SCHEMA, MAX_IMAGE_MESSAGE_BYTES, Message

M = TypeVar("M", bound=Message)

#: Largest payload a decoder accepts whatever its schema; each schema's own limit is `MAX_BYTES`.
MAX_PAYLOAD_BYTES = MAX_IMAGE_MESSAGE_BYTES


class CodecError(ValueError):
    """A payload that is not a valid message; `kind` is a short machine-readable class of problem."""

    def __init__(self, kind: str, detail: str) -> None:
        super().__init__(f"{kind}: {detail}")
        self.kind = kind
        self.detail = detail


_SCALARS = (str, int, float, bool, bytes, type(None))
_flat: dict[type, bool] = {}
_tls = threading.local()


def _is_flat(cls: type[Message]) -> bool:
    """True when every field is a plain scalar (str/int/float/bool/bytes/None, a Literal of
    those, or a union of them) with no custom serializer: `model_dump` of such a model is its
    `__dict__`, so `encode` can skip pydantic's serializer (ActionCommand, Frame, ...)."""
    for field in cls.model_fields.values():
        ann = field.annotation
        args = typing.get_args(ann) if typing.get_origin(ann) in (Union, types.UnionType) else (ann,)
        for a in args:
            if a in _SCALARS:
                continue
            if typing.get_origin(a) is Literal and all(type(v) in _SCALARS for v in typing.get_args(a)):
                continue
            return False
        if any(isinstance(m, PlainSerializer | WrapSerializer) for m in field.metadata):
            return False
    return True


def _packer() -> msgpack.Packer:
    # One Packer per thread (encode runs on the event loop and, for callback subscribers that
    # publish, on zenoh's threads): packb would build one, and grow its buffer, on every call.
    p = getattr(_tls, "packer", None)
    if p is None:
        p = _tls.packer = msgpack.Packer(use_bin_type=True)
    return p


def encode(msg: Message) -> bytes:
    """Serialise a message (validated at construction) to msgpack bytes."""
    cls = type(msg)
    flat = _flat.get(cls)
    if flat is None:
        flat = _flat[cls] = _is_flat(cls)
    body = dict(msg.__dict__) if flat else msg.model_dump(mode="python")
    body["schema"] = msg.SCHEMA
    try:
        return _packer().pack(body)
    except (OverflowError, TypeError, ValueError) as exc:  # e.g. an int beyond 64 bits in a free-form dict
        _tls.packer = None  # a failed pack may leave a partial buffer behind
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
    """Parse and validate one payload; `expected` restricts the schema accepted.

    With `expected`, its `MAX_BYTES` is enforced before unpacking (what bounds the memory a
    hostile payload can make a subscriber allocate); without, the largest limit first and the
    schema's own once the schema is known."""
    size = len(payload)
    limit = max_bytes if expected is None else min(max_bytes, expected.MAX_BYTES)
    if size > limit:
        what = f"{expected.SCHEMA} limit" if expected is not None and limit < max_bytes else "limit"
        raise CodecError("too_large", f"payload is {size} bytes, {what} {limit}")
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
    if size > cls.MAX_BYTES:
        raise CodecError("too_large", f"payload is {size} bytes, {schema} limit {cls.MAX_BYTES}")
    try:
        return cls.__pydantic_validator__.validate_python(body)  # model_validate minus its Python wrapper
    except ValidationError as exc:
        raise CodecError("invalid", f"{schema}: {_describe(exc)}") from None
    except Exception as exc:  # a validator pydantic did not wrap (numpy, say): still the typed error
        raise CodecError("invalid", f"{schema}: {type(exc).__name__}: {exc}") from None
