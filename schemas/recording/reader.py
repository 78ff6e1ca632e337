"""Reading lbds recordings (MCAP), the way every pipeline stage does.

:class:`Recording` checks that a file is a complete MCAP recording before anything else reads it,
so a truncated or foreign file fails with one clear line instead of a stack trace deep in a stage.
A chunk found damaged while reading (it does not decompress, fails its CRC, or its records do not
parse) fails the same way (:func:`damage_as_error`), naming its byte offset and ``lbds recover``.
"""

import contextlib
import hashlib
import heapq
import itertools
import json
import logging
import mmap
import struct
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, BinaryIO, Self

import numpy as np
import zstandard
from mcap.exceptions import McapError
from mcap.reader import SeekingReader
from mcap.summary import Summary
from mcap_ros2.decoder import DecoderFactory
from numpy.typing import NDArray

from lbds.schemas.calibration import check_calibration
from lbds.schemas.errors import LbdsError, RecordingError
from lbds.schemas.recording.parts import resolve_parts
from lbds.schemas.recording.records import chunk_problem
from lbds.schemas.topics import META_CALIBRATION, META_PART, META_RUN, Topic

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
    fix = f"`lbds recover {path}` into a new file keeps every intact chunk"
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


@dataclass
class _Part:
    """One open MCAP file of a recording."""

    path: Path
    file: BinaryIO
    reader: SeekingReader
    summary: Summary


def _open_part(path: Path, *, fix: str) -> _Part:
    """Open one complete MCAP file.

    Args:
        fix: what to run when it is truncated (``lbds recover …``).

    Raises:
        RecordingError: the file is missing, not MCAP, or truncated (no summary section).
    """
    try:
        file = path.open("rb")
    except OSError as err:
        raise RecordingError(f"{path}: cannot open ({err.strerror})") from err
    try:
        if file.read(len(MCAP_MAGIC)) != MCAP_MAGIC:
            raise RecordingError(f"{path}: not an MCAP file (wrong magic bytes)")
        file.seek(0)
        reader = SeekingReader(file, validate_crcs=True, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
    except RecordingError:
        file.close()
        raise
    except (McapError, OSError, ValueError, EOFError) as err:
        file.close()
        raise RecordingError(
            f"{path}: truncated or damaged MCAP (no valid footer and summary); {fix}"
        ) from err
    if summary is None or summary.statistics is None:
        file.close()
        raise RecordingError(f"{path}: MCAP without a summary section; {fix}")
    return _Part(path, file, reader, summary)


def _part_record(part: _Part) -> dict[str, Any] | None:
    """The part's ``lbds.part`` record (None when it is not a part of a recording in parts)."""
    for record in part.reader.iter_metadata():
        if record.name == META_PART:
            try:
                return {key: json.loads(value) for key, value in record.metadata.items()}
            except ValueError:
                return None
    return None


class Recording:
    """An open, complete recording: one MCAP file, or the parts of one read as one.

    Args:
        source: a ``.mcap`` file; the manifest of a recording in parts ``RUN.parts.json``
            (:mod:`lbds.schemas.recording.parts`); or several ``.mcap`` parts of one split
            recording (in any order: they are put in part order). The parts read as one stream:
            messages in log-time order across them, every message once.

    Raises:
        RecordingError: a file is missing, not MCAP, or truncated (no summary section); a bad
            manifest; parts that do not belong to one recording.
    """

    def __init__(self, source: str | Path | Sequence[str | Path]) -> None:
        found = resolve_parts(source)
        self.path = found.label
        self.manifest = found.manifest
        self._parts: list[_Part] = []
        try:
            for file in found.files:
                target = self.path if found.manifest is not None else file
                fix = f"`lbds recover {target}` into a new file rewrites its complete chunks"
                self._parts.append(_open_part(file, fix=fix))
            if found.manifest is not None or len(self._parts) > 1:
                self._check_parts()
        except BaseException:
            self.close()
            raise
        self.summary: Summary = self._parts[0].summary
        """The (first) file's summary."""

    def _check_parts(self) -> None:
        """Every part belongs to the same recording, once; put them in part order."""
        records = [_part_record(part) for part in self._parts]
        for part, record in zip(self._parts, records, strict=True):
            if record is None or "id" not in record or "part" not in record:
                raise RecordingError(
                    f"{part.path}: not a part of a recording in parts (no {META_PART} record); "
                    "give the parts of one recording, or its manifest"
                )
        ids = {str(record["id"]) for record in records if record is not None}
        want = self.manifest.id if self.manifest is not None else None
        if len(ids) > 1 or (want is not None and ids != {want}):
            raise RecordingError(
                f"{self.path}: its parts belong to different recordings "
                f"({', '.join(p.path.name for p in self._parts)}); give the parts of one"
            )
        numbers = [int(record["part"]) for record in records if record is not None]
        if len(set(numbers)) != len(numbers):
            names = ", ".join(p.path.name for p in self._parts)
            raise RecordingError(f"{self.path}: a part is given twice ({names})")
        order = sorted(range(len(numbers)), key=numbers.__getitem__)
        self._parts = [self._parts[i] for i in order]
        self.part_numbers = sorted(numbers)
        if self.manifest is None and self.part_numbers != list(
            range(self.part_numbers[0], self.part_numbers[0] + len(numbers))
        ):
            log.warning("%s: parts %s only; the others are not read", self.path, self.part_numbers)

    @property
    def parts(self) -> list[Path]:
        """The files read, in order (one for a plain recording)."""
        return [part.path for part in self._parts]

    @property
    def topics(self) -> dict[str, TopicSummary]:
        """Every topic with its message type and count (over every part), by name."""
        out: dict[str, TopicSummary] = {}
        for part in self._parts:
            stats = part.summary.statistics
            assert stats is not None
            for channel_id, channel in sorted(part.summary.channels.items()):
                schema = part.summary.schemas.get(channel.schema_id)
                count = stats.channel_message_counts.get(channel_id, 0)
                known = out.get(channel.topic)
                out[channel.topic] = TopicSummary(
                    channel.topic,
                    known.type_name if known else schema.name if schema else "",
                    count + (known.message_count if known else 0),
                )
        return out

    def _with_messages(self) -> list[Any]:
        stats = [part.summary.statistics for part in self._parts]
        kept = [s for s in stats if s is not None and s.message_count > 0]
        return kept or [s for s in stats if s is not None]

    @property
    def start_ns(self) -> int:
        """Host time of the first message."""
        return min(int(s.message_start_time) for s in self._with_messages())

    @property
    def end_ns(self) -> int:
        """Host time of the last message."""
        return max(int(s.message_end_time) for s in self._with_messages())

    @property
    def chunk_count(self) -> int:
        """Chunks over every part."""
        return sum(p.summary.statistics.chunk_count for p in self._parts if p.summary.statistics)

    @property
    def size_bytes(self) -> int:
        """Bytes over every part."""
        return sum(part.path.stat().st_size for part in self._parts)

    def metadata(self, *, checked: bool = True) -> dict[str, dict[str, Any]]:
        """The metadata records, by name, with their JSON values decoded.

        The parts of a recording carry the same records; the first part's are returned, with
        ``lbds.part`` describing the whole (its ``id``, ``parts`` and split settings).

        Args:
            checked: raise on a value that is not JSON and on an unsound calibration record
                (:func:`~lbds.schemas.calibration.check_calibration`); when False, a value that
                is not JSON is returned as its text (what ``lbds info`` shows).

        Raises:
            RecordingError: naming the record and key at fault (``checked`` only).
        """
        first = self._parts[0]
        records: dict[str, dict[str, Any]] = {}
        for record in first.reader.iter_metadata():
            values: dict[str, Any] = {}
            for key, value in record.metadata.items():
                try:
                    values[key] = json.loads(value)
                except ValueError as err:
                    if checked:
                        raise RecordingError(
                            f"{first.path}: metadata {record.name}.{key} is not JSON ({err}); "
                            "rewrite that record"
                        ) from err
                    values[key] = value
            records[record.name] = values
        if len(self._parts) > 1 or self.manifest is not None:
            split = dict(records.get(META_PART, {}))
            split.pop("part", None)
            records[META_PART] = {**split, "parts": [p.name for p in self.parts]}
        if checked and META_CALIBRATION in records:
            check_calibration(records[META_CALIBRATION], source=str(first.path))
        return records

    def _merged(self, streams: list[Iterator[RecordedMessage]], ordered: bool) -> Iterator[Any]:
        if len(streams) == 1:
            return streams[0]
        if ordered:
            return heapq.merge(*streams, key=lambda item: item.log_time_ns)
        return itertools.chain(*streams)

    def messages(
        self,
        topics: Iterable[Topic | str] | None = None,
        *,
        in_log_time_order: bool = True,
        start_ns: int | None = None,
        end_ns: int | None = None,
    ) -> Iterator[RecordedMessage]:
        """Decoded messages of the given topics (all when None), over every part.

        Args:
            start_ns, end_ns: only messages logged at or after ``start_ns`` and before ``end_ns``.

        Raises:
            RecordingError: a chunk is damaged (naming its file, byte offset and ``lbds recover``).
        """
        names = None if topics is None else [t.name if isinstance(t, Topic) else t for t in topics]

        def part_messages(part: _Part) -> Iterator[RecordedMessage]:
            with damage_as_error(part.path, part.summary):
                for _schema, channel, message, decoded in part.reader.iter_decoded_messages(
                    topics=names,
                    log_time_order=in_log_time_order,
                    starting_at=start_ns,
                    ending_before=end_ns,
                ):
                    yield RecordedMessage(
                        channel.topic,
                        message.log_time,
                        message.publish_time,
                        message.sequence,
                        decoded,
                    )

        streams = [part_messages(part) for part in self._parts]
        yield from self._merged(streams, in_log_time_order)

    def stamps(self, topics: Iterable[str]) -> Iterator[RecordedMessage]:
        """The given topics' messages in log-time order, without decoding (``message`` None)."""
        names = list(topics)

        def part_stamps(part: _Part) -> Iterator[RecordedMessage]:
            with damage_as_error(part.path, part.summary):
                for _schema, channel, message in part.reader.iter_messages(topics=names):
                    yield RecordedMessage(
                        channel.topic,
                        message.log_time,
                        message.publish_time,
                        message.sequence,
                        None,
                    )

        yield from self._merged([part_stamps(part) for part in self._parts], True)

    def log_times(self) -> dict[str, NDArray[np.int64]]:
        """Host receive times (ns) of every topic's messages, sorted, without decoding them.

        Returns:
            (N,) int64 arrays by topic.

        Raises:
            RecordingError: a chunk is damaged (naming its byte offset and ``lbds recover``).
        """
        times: dict[str, list[int]] = {name: [] for name in self.topics}
        for part in self._parts:
            channels = part.summary.channels
            with damage_as_error(part.path, part.summary):
                for _schema, channel, message in part.reader.iter_messages(log_time_order=False):
                    times[channels[channel.id].topic].append(message.log_time)
        return {name: np.sort(np.asarray(t, dtype=np.int64)) for name, t in times.items()}

    def close(self) -> None:
        for part in self._parts:
            part.file.close()

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()


def recording_identity(recording: Recording) -> str:
    """What names a recording in the results made of it (a sync file): ``run:<id>`` of its
    ``lbds.run`` record's ``id`` when it has one, else ``summary:<sha256>`` of that record, its
    topics (name, type, message count) and its first and last log times.

    The parts of a recording and its manifest have the identity of the whole; a recovered or
    cut copy has another.
    """
    run = recording.metadata(checked=False).get(META_RUN, {})
    if isinstance(run, dict) and run.get("id"):
        return f"run:{run['id']}"
    content = {
        "run": run,
        "topics": sorted((t.name, t.type_name, t.message_count) for t in recording.topics.values()),
        "start_ns": recording.start_ns,
        "end_ns": recording.end_ns,
    }
    text = json.dumps(content, sort_keys=True, separators=(",", ":"), default=str)
    return "summary:" + hashlib.sha256(text.encode()).hexdigest()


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
    described: dict[str, Any] = {
        "file": str(recording.path),
        "size_bytes": recording.size_bytes,
        "start_ns": recording.start_ns,
        "end_ns": recording.end_ns,
        "duration_s": round((recording.end_ns - recording.start_ns) / 1e9, 6),
        "messages": sum(t["messages"] for t in topics_out),
        "chunks": recording.chunk_count,
        "topics": topics_out,
        "metadata": recording.metadata(checked=False),
    }
    if len(recording.parts) > 1 or recording.manifest is not None:
        described["parts"] = [_describe_part(path) for path in recording.parts]
    return described


def _describe_part(path: Path) -> dict[str, Any]:
    """One part of a recording in parts: its file, time range, messages and size."""
    with Recording(path) as part:
        return {
            "file": str(path),
            "start_ns": part.start_ns,
            "end_ns": part.end_ns,
            "messages": sum(t.message_count for t in part.topics.values()),
            "size_bytes": part.size_bytes,
        }
