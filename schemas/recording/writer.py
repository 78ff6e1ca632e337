"""The one writer of lbds recordings, shared by the recorder and the virtual rig.

It owns the MCAP file: ROS 2 CDR messages with embedded ``ros2msg`` schemas, compressed chunks
(zstd at level 1 unless told otherwise, see :mod:`~lbds.schemas.recording.compression`; a crash
loses at most the unfinished chunk), and metadata records whose values are JSON.
"""

import json
import logging
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Protocol, Self, cast

from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import Writer

from lbds.schemas import lbds_version, msg_definition
from lbds.schemas.cdr import encode
from lbds.schemas.outputs import os_error
from lbds.schemas.recording.compression import DEFAULT_COMPRESSION, ChunkCompression, ZstdLevel
from lbds.schemas.topics import Topic

log = logging.getLogger(__name__)

DEFAULT_CHUNK_BYTES = 2 * 1024 * 1024


def stamp(ns: int) -> dict[str, int]:
    """A ``builtin_interfaces/Time`` from integer nanoseconds."""
    sec, nanosec = divmod(int(ns), 1_000_000_000)
    return {"sec": sec, "nanosec": nanosec}


def header(ns: int, frame_id: str) -> dict[str, Any]:
    """A ``std_msgs/Header`` stamped with host time ``ns``."""
    return {"stamp": stamp(ns), "frame_id": frame_id}


class _WriteThrough:
    """A file whose every write goes straight to the OS (no user-space buffer).

    The MCAP writer builds each chunk in memory and writes it in one piece, so with this sink a
    crash (even SIGKILL) loses at most the chunk being filled, never a finished one.
    """

    def __init__(self, path: Path) -> None:
        self._raw = path.open("wb", buffering=0)

    def write(self, data: bytes | bytearray | memoryview) -> int:
        view = memoryview(data)
        while view:
            written = self._raw.write(view) or 0
            view = view[written:]
        return len(data)

    def tell(self) -> int:
        return self._raw.tell()

    def flush(self) -> None:
        """Nothing is buffered here."""

    def close(self) -> None:
        self._raw.close()


class RecordingWriter:
    """Writes one MCAP recording.

    Args:
        path: the file to create (overwritten: callers check first, see
            :mod:`lbds.schemas.outputs`).
        chunk_bytes: uncompressed chunk size; smaller chunks lose less in a crash.
        compression: how each chunk is compressed.

    Raises:
        OutputError: the file cannot be created.
    """

    def __init__(
        self,
        path: str | Path,
        *,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        compression: ChunkCompression = DEFAULT_COMPRESSION,
    ) -> None:
        self.path = Path(path)
        self.compression = compression
        self._level = ZstdLevel(compression)
        try:
            self._file = _WriteThrough(self.path)
        except OSError as err:
            raise os_error(err, self.path) from err
        self._closed = False
        self._writer = Writer(
            cast(IO[Any], self._file), chunk_size=chunk_bytes, compression=compression.mcap_type
        )
        self._writer.start(profile="ros2", library=f"lbds {lbds_version()}")
        self._channels: dict[str, int] = {}
        self._schemas: dict[str, int] = {}
        self.message_counts: dict[str, int] = {}

    def _channel(self, topic: Topic) -> int:
        if topic.name not in self._channels:
            if topic.type_name not in self._schemas:
                self._schemas[topic.type_name] = self._writer.register_schema(
                    topic.type_name, SchemaEncoding.ROS2, msg_definition(topic.type_name).encode()
                )
            self._channels[topic.name] = self._writer.register_channel(
                topic.name, MessageEncoding.CDR, self._schemas[topic.type_name]
            )
        return self._channels[topic.name]

    def write(
        self,
        topic: Topic,
        message: dict[str, Any],
        *,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one message; ``publish_time_ns`` defaults to ``log_time_ns``."""
        self.write_cdr(
            topic,
            encode(topic.type_name, message),
            log_time_ns=log_time_ns,
            publish_time_ns=publish_time_ns,
            sequence=sequence,
        )

    def write_cdr(
        self,
        topic: Topic,
        data: bytes,
        *,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one message already encoded as CDR (a copy of another recording's message)."""
        channel = self._channel(topic)
        with self._level:  # a full chunk is compressed within this call
            self._writer.add_message(
                channel_id=channel,
                log_time=int(log_time_ns),
                data=data,
                publish_time=int(log_time_ns if publish_time_ns is None else publish_time_ns),
                sequence=int(sequence) & 0xFFFFFFFF,
            )
        self.message_counts[topic.name] = self.message_counts.get(topic.name, 0) + 1

    def add_metadata(self, name: str, record: dict[str, Any]) -> None:
        """A metadata record; each value is stored as JSON text."""
        self._writer.add_metadata(name, {key: json.dumps(value) for key, value in record.items()})

    def flush(self) -> None:
        """Close the chunk being filled and hand it to the OS (bounds what a crash can lose)."""
        with self._level:
            self._writer.flush()

    @property
    def bytes_written(self) -> int:
        """Bytes in the file so far (complete chunks and records)."""
        return int(self._file.tell())

    def close(self) -> None:
        """Write the summary and close the file (once; a second call does nothing)."""
        if self._closed:
            return
        self._closed = True
        try:
            with self._level:
                self._writer.finish()
        finally:
            self._file.close()
        log.info("wrote %s (%d messages)", self.path, sum(self.message_counts.values()))

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        if exc is None:
            self.close()
            return
        try:  # finish what can be finished, without hiding the error that ended the block
            self.close()
        except OSError as err:
            log.debug("%s: could not write the summary (%s)", self.path, err)


class RecordingSink(Protocol):
    """What writes a recording: :class:`RecordingWriter`, or
    :class:`~lbds.schemas.recording.parts_writer.PartsWriter` for a recording in parts."""

    path: Path
    message_counts: dict[str, int]

    def write(
        self,
        topic: Topic,
        message: dict[str, Any],
        *,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None: ...

    def write_cdr(
        self,
        topic: Topic,
        data: bytes,
        *,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None: ...

    def add_metadata(self, name: str, record: dict[str, Any]) -> None: ...

    def flush(self) -> None: ...

    @property
    def bytes_written(self) -> int: ...

    def close(self) -> None: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...
