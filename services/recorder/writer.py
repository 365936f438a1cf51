"""The MCAP file of one recording: a channel per key, chunks on disk as soon as they close.

    sink = McapSink("run.mcap", session="default")
    sink.write("operator/observation", msg, log_ns)
    sink.close({"received": 123})

The file is written through an unbuffered descriptor, so each chunk reaches the kernel the moment
the mcap writer closes it: a process killed with SIGKILL leaves every closed chunk readable (the
page cache outlives the process), and `teleop replay` reads such a file up to its last complete
chunk. A chunk closes when it holds `chunk_size` bytes or has been open `flush_s` seconds,
whichever comes first, so at most `flush_s` of messages are lost to a kill. A clean close
writes the summary (statistics, chunk and message indexes) that makes the file seekable.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any, Literal

from mcap.writer import CompressionType, Writer

from services.recorder import format as fmt
from shared import keys
from shared.schemas import Message

log = logging.getLogger("teleop.recorder")

PROFILE = ""  # no ROS profile: plain JSON channels
LIBRARY = "teleop record"
COMPRESSION = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}
Compression = Literal["zstd", "lz4", "none"]


class _RawFile:
    """A write-through file for the mcap writer: every write is a write(2) (no user-space buffer
    to lose), `tell` is the byte count so far. The mcap writer wraps a RawIOBase in a
    BufferedWriter, so this is deliberately not one."""

    def __init__(self, path: Path, overwrite: bool) -> None:
        flags = os.O_WRONLY | os.O_CREAT | (os.O_TRUNC if overwrite else os.O_EXCL)
        self.fd = os.open(path, flags, 0o644)
        self.pos = 0

    def write(self, data: bytes | memoryview) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self.fd, view)
            view = view[n:]
        self.pos += len(data)
        return len(data)

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass  # nothing buffered here

    def close(self) -> None:
        if self.fd >= 0:
            os.close(self.fd)
            self.fd = -1


class McapSink:
    """One MCAP file: schemas and channels registered on first sight, messages as JSON."""

    def __init__(
        self,
        path: str | Path,
        session: str,
        chunk_size: int = 1024 * 1024,
        compression: Compression = "zstd",
        flush_s: float = 1.0,
        overwrite: bool = False,
        metadata: dict[str, str] | None = None,
    ) -> None:
        self.path = Path(path)
        self.session = session
        self.flush_s = flush_s
        try:
            self._file = _RawFile(self.path, overwrite)
        except FileExistsError:
            raise ValueError(
                f"{self.path} exists: give another --out, or --overwrite to replace it"
            ) from None
        except OSError as exc:
            raise ValueError(f"{self.path}: cannot create the recording ({exc.strerror})") from None
        self._writer = Writer(self._file, chunk_size=chunk_size, compression=COMPRESSION[compression])
        self._writer.start(profile=PROFILE, library=LIBRARY)
        self._writer.add_metadata("teleop", {"session": session, **(metadata or {})})
        self._schemas: dict[type[Message], int] = {}
        self._channels: dict[str, int] = {}
        self._sequence: dict[int, int] = {}
        self.counts: dict[str, int] = {}
        self.messages = 0
        self.bytes_in = 0
        self._chunk_opened: float | None = None
        self.closed = False

    @property
    def size(self) -> int:
        """Bytes on disk so far (closed chunks and records)."""
        return self._file.tell()

    def _channel(self, stream: str, msg: Message) -> int:
        cid = self._channels.get(stream)
        if cid is not None:
            return cid
        cls = type(msg)
        sid = self._schemas.get(cls)
        if sid is None:
            name, data = fmt.json_schema(cls)
            sid = self._schemas[cls] = self._writer.register_schema(name, fmt.SCHEMA_ENCODING, data)
        cid = self._writer.register_channel(
            topic=keys.key(self.session, stream),
            message_encoding=fmt.MESSAGE_ENCODING,
            schema_id=sid,
            metadata={"teleop_schema": cls.SCHEMA, "stream": stream, "session": self.session},
        )
        self._channels[stream] = cid
        self._sequence[cid] = 0
        return cid

    def write(self, stream: str, msg: Message, log_ns: int, payload_bytes: int = 0) -> None:
        """Append one message received at `log_ns` (unix ns); its own time is the publish time."""
        cid = self._channel(stream, msg)
        own = fmt.own_time(msg)
        publish_ns = int(own * 1e9) if own is not None else log_ns
        seq = self._sequence[cid]
        self._sequence[cid] = seq + 1
        self._writer.add_message(
            cid, log_time=log_ns, data=fmt.to_json(msg, stream), publish_time=publish_ns, sequence=seq
        )
        self.counts[stream] = self.counts.get(stream, 0) + 1
        self.messages += 1
        self.bytes_in += payload_bytes
        if self._chunk_opened is None:
            self._chunk_opened = time.monotonic()

    def tick(self, now: float | None = None) -> None:
        """Close the open chunk once it has been open `flush_s` (called often by the writer thread)."""
        now = time.monotonic() if now is None else now
        if self._chunk_opened is not None and now - self._chunk_opened >= self.flush_s:
            self._writer.flush()
            self._chunk_opened = None

    def close(self, counters: dict[str, Any] | None = None) -> None:
        """Write the counters as metadata, then the summary; the file is then complete."""
        if self.closed:
            return
        self.closed = True
        try:
            if counters:
                self._writer.add_metadata("teleop_counts", {k: str(v) for k, v in counters.items()})
            self._writer.finish()
        finally:
            self._file.close()
