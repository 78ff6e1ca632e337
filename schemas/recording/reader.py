"""Reading lbds recordings (MCAP), the way every pipeline stage does.

:class:`Recording` checks that a file is a complete MCAP recording before anything else reads it,
so a truncated or foreign file fails with one clear line instead of a stack trace deep in a stage.
A chunk found damaged while reading (it does not decompress, fails its CRC, or its records do not
parse) fails the same way (:func:`damage_as_error`), naming its byte offset and ``lbds recover``.
"""

import contextlib
import json
import logging
import mmap
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.summary import Summary
from mcap_ros2.decoder import DecoderFactory
from numpy.typing import NDArray

from lbds.schemas.calibration import check_calibration
from lbds.schemas.errors import LbdsError, RecordingError
from lbds.schemas.recording.records import chunk_problem
from lbds.schemas.topics import META_CALIBRATION, Topic

log = logging.getLogger(__name__)

MCAP_MAGIC = b"\x89MCAP0\r\n"
READ_ERRORS: tuple[type[Exception], ...] = (
    McapError,
    zstandard.ZstdError,
    struct.error,
    EOFError,
    ValueError,  # also mcap's CRCValidationError and UnicodeDecodeError
    KeyError,
    IndexError,
    RuntimeError,  # lz4's errors
)
"""What the mcap reader and the CDR decoder raise on damaged bytes."""


def damaged_chunk(path: Path, summary: Summary | None) -> tuple[int, str] | None:
    """The first chunk the summary indexes (in file order) that cannot be read, and why.

    Returns:
        ``(byte offset, reason)``, or None when every indexed chunk reads (or there is no index).
    """
    if summary is None:
        return None
    indexes = sorted(summary.chunk_indexes, key=lambda index: index.chunk_start_offset)
    try:
        with path.open("rb") as file, mmap.mmap(file.fileno(), 0, access=mmap.ACCESS_READ) as data:
            for index in indexes:
                problem = chunk_problem(data, index.chunk_start_offset)
                if problem is not None:
                    return index.chunk_start_offset, problem
    except (OSError, ValueError) as err:
        log.info("%s: chunks not checked (%s)", path, err)
    return None


def read_error(path: Path, summary: Summary | None, err: BaseException) -> RecordingError:
    """The one-line error for ``err``, met while reading messages of ``path``."""
    fix = f"`lbds recover {path} --out fixed.mcap` keeps every intact chunk"
    found = damaged_chunk(path, summary)
    if found is not None:
        offset, reason = found
        return RecordingError(f"{path}: damaged chunk at byte {offset} ({reason}); {fix}")
    detail = " ".join(str(err).split()) or type(err).__name__
    return RecordingError(f"{path}: unreadable message data ({detail}); {fix}")


@contextlib.contextmanager
def damage_as_error(path: Path, summary: Summary | None) -> Iterator[None]:
    """Turn what a damaged chunk raises inside the block into one :class:`RecordingError`.

    Args:
        path: the recording being read.
        summary: its summary, whose chunk indexes locate the damaged chunk.

    Raises:
        RecordingError: "<path>: damaged chunk at byte N (<reason>); `lbds recover …`".
    """
    try:
        yield
    except LbdsError:
        raise
    except READ_ERRORS as err:
        raise read_error(path, summary, err) from err


@dataclass(frozen=True)
class TopicSummary:
    """What the summary section says of one topic."""

    name: str
    type_name: str
    message_count: int


@dataclass(frozen=True)
class RecordedMessage:
    """One decoded message with both of its MCAP stamps (integer nanoseconds)."""

    topic: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    message: Any


class Recording:
    """An open, complete MCAP recording.

    Args:
        path: the ``.mcap`` file.

    Raises:
        RecordingError: the file is missing, not MCAP, or truncated (no summary section).
    """

    def __init__(self, path: str | Path) -> None:
        self.path = Path(path)
        try:
            self._file = self.path.open("rb")
        except OSError as err:
            raise RecordingError(f"{self.path}: cannot open ({err.strerror})") from err
        try:
            if self._file.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
                raise RecordingError(f"{self.path}: not an MCAP file (wrong magic bytes)")
            self._file.seek(0)
            self._reader = SeekingReader(
                self._file, validate_crcs=True, decoder_factories=[DecoderFactory()]
            )
            summary = self._reader.get_summary()
        except RecordingError:
            self._file.close()
            raise
        except (McapError, OSError, ValueError, EOFError) as err:
            self._file.close()
            raise RecordingError(
                f"{self.path}: truncated or damaged MCAP (no valid footer and summary); "
                f"`lbds recover {self.path} --out fixed.mcap` rewrites its complete chunks"
            ) from err
        if summary is None or summary.statistics is None:
            self._file.close()
            raise RecordingError(f"{self.path}: MCAP without a summary section; run `lbds recover`")
        self.summary: Summary = summary

    @property
    def topics(self) -> dict[str, TopicSummary]:
        """Every topic with its message type and count, by name."""
        stats = self.summary.statistics
        assert stats is not None
        out: dict[str, TopicSummary] = {}
        for channel_id, channel in sorted(self.summary.channels.items()):
            schema = self.summary.schemas.get(channel.schema_id)
            out[channel.topic] = TopicSummary(
                channel.topic,
                schema.name if schema else "",
                stats.channel_message_counts.get(channel_id, 0),
            )
        return out

    @property
    def start_ns(self) -> int:
        """Host time of the first message."""
        assert self.summary.statistics is not None
        return int(self.summary.statistics.message_start_time)

    @property
    def end_ns(self) -> int:
        """Host time of the last message."""
        assert self.summary.statistics is not None
        return int(self.summary.statistics.message_end_time)

    def metadata(self, *, checked: bool = True) -> dict[str, dict[str, Any]]:
        """The metadata records, by name, with their JSON values decoded.

        Args:
            checked: raise on a value that is not JSON and on an unsound calibration record
                (:func:`~lbds.schemas.calibration.check_calibration`); when False, a value that
                is not JSON is returned as its text (what ``lbds info`` shows).

        Raises:
            RecordingError: naming the record and key at fault (``checked`` only).
        """
        records: dict[str, dict[str, Any]] = {}
        for record in self._reader.iter_metadata():
            values: dict[str, Any] = {}
            for key, value in record.metadata.items():
                try:
                    values[key] = json.loads(value)
                except ValueError as err:
                    if checked:
                        raise RecordingError(
                            f"{self.path}: metadata {record.name}.{key} is not JSON ({err}); "
                            "rewrite that record"
                        ) from err
                    values[key] = value
            records[record.name] = values
        if checked and META_CALIBRATION in records:
            check_calibration(records[META_CALIBRATION], source=str(self.path))
        return records

    def messages(
        self, topics: Iterable[Topic | str] | None = None, *, in_log_time_order: bool = True
    ) -> Iterator[RecordedMessage]:
        """Decoded messages of the given topics (all when None).

        Raises:
            RecordingError: a chunk is damaged (naming its byte offset and ``lbds recover``).
        """
        names = None if topics is None else [t.name if isinstance(t, Topic) else t for t in topics]
        with damage_as_error(self.path, self.summary):
            for _schema, channel, message, decoded in self._reader.iter_decoded_messages(
                topics=names, log_time_order=in_log_time_order
            ):
                yield RecordedMessage(
                    channel.topic, message.log_time, message.publish_time, message.sequence, decoded
                )

    def log_times(self) -> dict[str, NDArray[np.int64]]:
        """Host receive times (ns) of every topic's messages, sorted, without decoding them.

        Returns:
            (N,) int64 arrays by topic.

        Raises:
            RecordingError: a chunk is damaged (naming its byte offset and ``lbds recover``).
        """
        times: dict[str, list[int]] = {name: [] for name in self.topics}
        channels = self.summary.channels
        with damage_as_error(self.path, self.summary):
            for _schema, channel, message in self._reader.iter_messages(log_time_order=False):
                times[channels[channel.id].topic].append(message.log_time)
        return {name: np.sort(np.asarray(t, dtype=np.int64)) for name, t in times.items()}

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def _field(message: Any, path: str) -> Any:
    for part in path.split("."):
        message = getattr(message, part)
    return message


def stream_arrays(
    recording: Recording, topic: Topic | str, fields: Iterable[str]
) -> dict[str, NDArray[Any]]:
    """One topic's messages as columns: ``log_time_ns``, ``publish_time_ns`` and each field.

    Args:
        fields: dotted paths into the message, e.g. ``"angle_rad"`` or ``"header.stamp.sec"``.

    Returns:
        (N,) or (N, ...) arrays by name, in log-time order.
    """
    names = list(fields)
    columns: dict[str, list[Any]] = {"log_time_ns": [], "publish_time_ns": []}
    columns |= {name: [] for name in names}
    for item in recording.messages([topic]):
        columns["log_time_ns"].append(item.log_time_ns)
        columns["publish_time_ns"].append(item.publish_time_ns)
        for name in names:
            columns[name].append(_field(item.message, name))
    return {name: np.asarray(values) for name, values in columns.items()}


def describe(recording: Recording) -> dict[str, Any]:
    """What ``lbds info`` shows of a recording: topics, counts, rates, duration, metadata."""
    log_times = recording.log_times()
    topics_out = []
    for name, summary in recording.topics.items():
        t = log_times[name]
        span = (t[-1] - t[0]) / 1e9 if t.size > 1 else 0.0
        topics_out.append(
            {
                "topic": name,
                "type": summary.type_name,
                "messages": summary.message_count,
                "rate_hz": round((t.size - 1) / span, 3) if span > 0 else 0.0,
            }
        )
    return {
        "file": str(recording.path),
        "size_bytes": recording.path.stat().st_size,
        "start_ns": recording.start_ns,
        "end_ns": recording.end_ns,
        "duration_s": round((recording.end_ns - recording.start_ns) / 1e9, 6),
        "messages": sum(t["messages"] for t in topics_out),
        "chunks": recording.summary.statistics.chunk_count if recording.summary.statistics else 0,
        "topics": topics_out,
        "metadata": recording.metadata(checked=False),
    }
