"""Reading a recording back: checked first, then streamed in the order it was written.

    rec = scan("run.mcap")            # RecordingError naming the file if it is unusable
    for channel, message in messages(rec):
        msg = channel.decode(message.data)

`scan` reads the whole file once: a file that is not MCAP, holds no complete chunk, or has no
teleop channel is refused with a `RecordingError` naming the file and what is wrong. A file
whose tail is cut (a recorder killed with SIGKILL never wrote its summary) is read up to its
last complete record, and `truncated` says where it stopped; the summary is not needed. The
writer appends in receive order, so the stream order is the log-time order.
"""

from __future__ import annotations

import struct
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.exceptions import EndOfFile, InvalidMagic
from mcap.records import Channel, Message, Metadata
from mcap.stream_reader import StreamReader

from services.recorder import format as fmt
from shared.schemas import BY_SCHEMA
from shared.schemas import Message as WireMessage

#: A record longer than this is a corrupt length field, not data (a chunk is ~1 MiB).
MAX_RECORD_BYTES = 256 * 1024 * 1024


class RecordingError(ValueError):
    """A recording that cannot be replayed or converted; the message names the file."""

    def __init__(self, path: str | Path, problem: str) -> None:
        super().__init__(f"{path}: {problem}")
        self.path = str(path)


@dataclass
class ChannelInfo:
    id: int
    topic: str
    stream: str
    session: str
    teleop_schema: str
    count: int = 0

    def decode(self, data: bytes | memoryview) -> WireMessage:
        return fmt.from_json(self.teleop_schema, data)


@dataclass
class Recording:
    path: Path
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    other_topics: list[str] = field(default_factory=list)
    messages: int = 0
    start_ns: int = 0
    end_ns: int = 0
    truncated: str | None = None  # why reading stopped before the end, None when the file is complete
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def duration_s(self) -> float:
        return max(0.0, (self.end_ns - self.start_ns) / 1e9)

    def by_stream(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for ch in self.channels.values():
            out[ch.stream] = out.get(ch.stream, 0) + ch.count
        return out


def _teleop_channel(ch: Channel) -> ChannelInfo | None:
    meta = ch.metadata or {}
    schema = meta.get("teleop_schema", "")
    if schema not in BY_SCHEMA or ch.message_encoding != fmt.MESSAGE_ENCODING:
        return None
    return ChannelInfo(ch.id, ch.topic, meta.get("stream", ""), meta.get("session", ""), schema)


def _records(path: Path, rec: Recording) -> Iterator[object]:
    """The file's records; a cut or corrupt tail ends the iteration and sets rec.truncated."""
    try:
        fh = path.open("rb")
    except OSError as exc:
        raise RecordingError(path, f"cannot be read ({exc.strerror})") from None
    with fh:
        # StreamReader, not a reader's iter_messages: that sorts the whole file in memory, and
        # needs the summary a killed recorder never wrote to seek
        it = iter(StreamReader(fh, validate_crcs=True, record_size_limit=MAX_RECORD_BYTES).records)
        while True:
            try:
                record = next(it)
            except StopIteration:
                return
            except InvalidMagic:
                raise RecordingError(path, "not an MCAP file (bad magic bytes)") from None
            except (EndOfFile, struct.error):
                rec.truncated = (
                    f"it ends at byte {fh.tell()} without its summary (an unfinished recording: "
                    "the recorder was killed?); read up to its last complete record"
                )
                return
            except Exception as exc:  # a CRC, decompression or length error: a corrupt record
                rec.truncated = f"a corrupt record near byte {fh.tell()} ({type(exc).__name__}: {exc})"
                return
            yield record


def scan(path: str | Path) -> Recording:
    """Check a recording and count what it holds (see the module docstring)."""
    path = Path(path)
    if not path.is_file():
        raise RecordingError(path, "file not found")
    if path.stat().st_size == 0:
        raise RecordingError(path, "empty file, not an MCAP recording")
    rec = Recording(path)
    others: dict[int, str] = {}
    for record in _records(path, rec):
        if isinstance(record, Channel):
            if record.id in rec.channels or record.id in others:
                continue  # the summary repeats every channel
            info = _teleop_channel(record)
            if info is None:
                others[record.id] = record.topic
            else:
                rec.channels[record.id] = info
        elif isinstance(record, Message):
            info = rec.channels.get(record.channel_id)
            if info is None:
                continue
            if rec.messages == 0:
                rec.start_ns = record.log_time
            rec.end_ns = max(rec.end_ns, record.log_time)
            rec.messages += 1
            info.count += 1
        elif isinstance(record, Metadata):
            rec.metadata[record.name] = dict(record.metadata)
    rec.other_topics = sorted(set(others.values()))
    if rec.truncated is not None and rec.messages == 0:
        raise RecordingError(
            path, f"truncated beyond repair: no complete chunk of messages before the cut ({rec.truncated})"
        )
    if not rec.channels:
        topics = ", ".join(rec.other_topics[:5]) or "none"
        raise RecordingError(
            path, f"has no teleop channels (JSON channels with teleop_schema metadata; topics: {topics})"
        )
    return rec


def messages(rec: Recording, streams: set[str] | None = None) -> Iterator[tuple[ChannelInfo, Message]]:
    """The teleop messages of a scanned recording, in the order written (log time)."""
    probe = Recording(rec.path)  # its own truncation note: the file was checked by scan
    for record in _records(rec.path, probe):
        if isinstance(record, Message):
            info = rec.channels.get(record.channel_id)
            if info is not None and (streams is None or info.stream in streams):
                yield info, record
