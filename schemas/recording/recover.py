"""``lbds recover``: rewrite a damaged recording into a valid one, keeping every intact chunk.

A crash, a kill or a full disk cut a recording off (the recorder writes zstd chunks of a few MiB, so
at most the chunk being filled is lost); a bad sector or a faulty copy damages bytes in the middle.
Recovery reads the file record by record (:mod:`lbds.schemas.recording.scan`), keeps every chunk
that decompresses and passes its CRC, every metadata record and attachment, skips the damaged ranges
around them (resynchronising on the summary's indexes or on the next valid record), and writes a new
file with a proper summary section. The :class:`RecoveryReport` says what was kept and, per damaged
byte range, why it was skipped and how many messages per topic it held.

The output is written beside ``out`` under a temporary name and renamed only when complete
(:func:`lbds.schemas.outputs.atomic_output`); an output that is the input is refused first.
"""

import contextlib
import json
import logging
import mmap
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import TracebackType
from typing import IO, Any, Self, cast

from mcap.records import Attachment, Channel, Message, Metadata, Schema
from mcap.writer import CompressionType, Writer

from lbds.schemas import lbds_version
from lbds.schemas.errors import OutputError, RecordingError
from lbds.schemas.outputs import (
    atomic_output,
    new_temporary,
    os_error,
    refuse_inputs,
    remove_all,
)
from lbds.schemas.recording import parts, records, scan
from lbds.schemas.recording.writer import DEFAULT_CHUNK_BYTES
from lbds.schemas.topics import META_PART

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class DamagedRange:
    """Bytes ``[start, end)`` of the broken file that were skipped.

    Attributes:
        reason: what was wrong where the range starts.
        lost: messages the range held per topic (``"channel N"`` when its definition is lost
            too); None when no index survived to tell.
        exact: ``lost`` is the whole count; False: a lower bound (counted from message indexes
            found after the range, without a summary to confirm them).
    """

    start: int
    end: int
    reason: str
    lost: dict[str, int] | None
    exact: bool = True

    def line(self) -> str:
        """One line for people: the range, its size, the reason and the messages lost."""
        if self.lost is None:
            lost = "messages lost: unknown (no index survived)"
        elif not self.lost:
            lost = "no messages lost"
        else:
            counts = ", ".join(f"{topic} {count}" for topic, count in sorted(self.lost.items()))
            lost = f"messages lost{'' if self.exact else ' (at least)'}: {counts}"
        size = self.end - self.start
        return (
            f"bytes {self.start}-{self.end} ({size} byte{'' if size == 1 else 's'}) skipped: "
            f"{self.reason}; {lost}"
        )


@dataclass
class RecoveryReport:
    """What was kept of a broken recording, and what was not.

    Attributes:
        messages: messages kept per topic (0 for a topic whose every message was lost).
        first_ns, last_ns: log times of each topic's first and last kept message.
        metadata, attachments, chunks: records kept.
        damaged: every skipped byte range, in file order.
        unnamed: messages dropped, by channel id, because no intact record defines their
            channel (the chunk with its definition is lost and no summary survived).
        size_bytes: size of the broken file.
        summary: the state of its summary section: "intact", "damaged" (its CRC does not
            match; used only as hints) or "missing" (the new file gets a new one either way).
        stopped_at: where the readable part ended: "end of file", or the byte at which the file
            is cut off and why.
        part: the kept ``lbds.part`` record (the recording's ``id`` and the ``part`` number of a
            part of a recording in parts), None when there is no intact one.
    """

    messages: dict[str, int] = field(default_factory=dict)
    first_ns: dict[str, int] = field(default_factory=dict)
    last_ns: dict[str, int] = field(default_factory=dict)
    metadata: int = 0
    attachments: int = 0
    chunks: int = 0
    damaged: list[DamagedRange] = field(default_factory=list)
    unnamed: dict[int, int] = field(default_factory=dict)
    size_bytes: int = 0
    summary: str = "intact"
    stopped_at: str = "end of file"
    part: dict[str, Any] | None = None

    def span_s(self, topic: str) -> float:
        """Seconds between the topic's first and last kept message."""
        return (self.last_ns[topic] - self.first_ns[topic]) / 1e9

    def covered_s(self, topic: str) -> float:
        """Seconds of stream kept: N messages at the mean rate stand for N sample periods."""
        count = self.messages[topic]
        return self.span_s(topic) * count / (count - 1) if count > 1 else 0.0

    @property
    def intact(self) -> bool:
        """Nothing was skipped."""
        return not self.damaged and not self.unnamed

    def lost(self) -> dict[str, int]:
        """Messages lost per topic over every damaged range whose losses are known."""
        total: dict[str, int] = {}
        for damage in self.damaged:
            for topic, count in (damage.lost or {}).items():
                total[topic] = total.get(topic, 0) + count
        return total

    def lines(self) -> list[str]:
        """What ``lbds recover`` prints after its table: one line per fact, damage first."""
        out = [damage.line() for damage in self.damaged]
        out += [
            f"channel {channel_id}: {count} messages dropped (its definition is lost)"
            for channel_id, count in sorted(self.unnamed.items())
        ]
        kept = sum(self.messages.values())
        out.append(
            f"kept {kept} messages in {self.chunks} chunks, {self.metadata} metadata records, "
            f"{self.attachments} attachments; {len(self.damaged)} damaged ranges "
            f"({sum(d.end - d.start for d in self.damaged)} of {self.size_bytes} bytes)"
        )
        if self.summary != "intact":
            out.append(f"summary section {self.summary}; the new file has a new one")
        out.append(f"the readable part ended at: {self.stopped_at}")
        return out

    def text(self) -> str:
        """:meth:`lines` as one text."""
        return "\n".join(self.lines())


class SyncedSink:
    """The file being written: buffered, flushed and fsynced when closed (before the rename)."""

    def __init__(self, path: Path) -> None:
        self._file = path.open("wb")

    def write(self, data: bytes | bytearray | memoryview) -> int:
        return self._file.write(data)

    def tell(self) -> int:
        return self._file.tell()

    def flush(self) -> None:
        self._file.flush()

    def close(self) -> None:
        try:
            self._file.flush()
            os.fsync(self._file.fileno())
        finally:
            self._file.close()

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
        else:  # the temporary file is removed anyway; keep the first error
            with contextlib.suppress(OSError):
                self._file.close()


class _Copy:
    """Copies scanned records into a new recording, renumbering schemas and channels."""

    def __init__(self, writer: Writer, summary: records.SummaryIndex | None) -> None:
        self.writer = writer
        self.report = RecoveryReport()
        self.schemas: dict[int, Schema] = dict(summary.schemas) if summary else {}
        self.channels: dict[int, Channel] = dict(summary.channels) if summary else {}
        self.schema_ids: dict[int, int] = {}
        self.channel_ids: dict[int, int] = {}
        self.topics: dict[int, str] = {}
        self.kept: dict[int, int] = {}  # messages written, by source channel id
        self.damaged: list[scan.Damage] = []
        if summary is not None and summary.verified:
            for channel_id in sorted(self.channels):
                self.register(channel_id)

    def register(self, channel_id: int) -> bool:
        """Write the channel (and its schema) once; False when it is not defined anywhere."""
        if channel_id in self.channel_ids:
            return True
        channel = self.channels.get(channel_id)
        if channel is None:
            return False
        schema_id = 0
        schema = self.schemas.get(channel.schema_id)
        if schema is not None:
            if schema.id not in self.schema_ids:
                self.schema_ids[schema.id] = self.writer.register_schema(
                    schema.name, schema.encoding, schema.data
                )
            schema_id = self.schema_ids[schema.id]
        self.channel_ids[channel_id] = self.writer.register_channel(
            channel.topic, channel.message_encoding, schema_id, channel.metadata
        )
        self.topics[channel_id] = channel.topic
        self.report.messages.setdefault(channel.topic, 0)
        return True

    def add(self, item: scan.Item) -> None:
        """Write one scanned item (a damaged range is only noted)."""
        report = self.report
        if isinstance(item, records.ChunkRecords):
            for record in item.records:
                self.add(record)
            report.chunks += 1
        elif isinstance(item, Schema):
            self.schemas.setdefault(item.id, item)
        elif isinstance(item, Channel):
            self.channels.setdefault(item.id, item)
            self.register(item.id)
        elif isinstance(item, Message):
            self.message(item)
        elif isinstance(item, Metadata):
            self.writer.add_metadata(item.name, item.metadata)
            report.metadata += 1
            if item.name == META_PART:
                report.part = _decoded(item.metadata)
        elif isinstance(item, Attachment):
            self.writer.add_attachment(
                item.create_time, item.log_time, item.name, item.media_type, item.data
            )
            report.attachments += 1
        elif isinstance(item, scan.Damage):
            self.damaged.append(item)

    def message(self, message: Message) -> None:
        """Write a message on its renumbered channel, or count it as unnamed."""
        if not self.register(message.channel_id):
            unnamed = self.report.unnamed
            unnamed[message.channel_id] = unnamed.get(message.channel_id, 0) + 1
            return
        self.writer.add_message(
            self.channel_ids[message.channel_id],
            message.log_time,
            message.data,
            message.publish_time,
            message.sequence,
        )
        self.kept[message.channel_id] = self.kept.get(message.channel_id, 0) + 1
        topic = self.topics[message.channel_id]
        report = self.report
        report.messages[topic] += 1
        report.first_ns[topic] = min(report.first_ns.get(topic, message.log_time), message.log_time)
        report.last_ns[topic] = max(report.last_ns.get(topic, message.log_time), message.log_time)

    def topic(self, channel_id: int) -> str:
        """The topic of a source channel, or ``"channel N"`` when its definition is lost."""
        channel = self.channels.get(channel_id)
        return channel.topic if channel is not None else f"channel {channel_id}"


def _damage_report(copy: _Copy, summary: records.SummaryIndex | None) -> list[DamagedRange]:
    """The scan's damaged ranges with topics; one unknown range's losses from the statistics."""
    ranges = copy.damaged
    stats = summary.statistics if summary is not None and summary.verified else None
    unknown = [d for d in ranges if d.lost is None]
    if stats is not None and len(unknown) == 1:
        # The summary counts every message: what is neither kept nor in another range is here.
        remainder = dict(stats.channel_message_counts)
        for channel_id, count in copy.kept.items():
            remainder[channel_id] = remainder.get(channel_id, 0) - count
        for damage in ranges:
            for channel_id, count in (damage.lost or {}).items():
                remainder[channel_id] = remainder.get(channel_id, 0) - count
        if all(count >= 0 for count in remainder.values()):
            unknown[0].lost = {cid: n for cid, n in remainder.items() if n > 0}
            unknown[0].exact = True
    out = []
    for damage in ranges:
        lost: dict[str, int] | None = None
        if damage.lost is not None:
            lost = {}
            for channel_id, count in damage.lost.items():
                topic = copy.topic(channel_id)
                lost[topic] = lost.get(topic, 0) + count
        out.append(DamagedRange(damage.start, damage.end, damage.reason, lost, damage.exact))
    return out


def _decoded(record: dict[str, str]) -> dict[str, Any] | None:
    """A metadata record's JSON values, None when one is not JSON."""
    try:
        return {key: json.loads(value) for key, value in record.items()}
    except (ValueError, RecursionError):
        return None


@contextlib.contextmanager
def _mapped(broken: Path) -> Iterator[mmap.mmap]:
    """The broken file's bytes, once it is known to start as an MCAP file.

    Raises:
        RecordingError: it cannot be opened, or is not an MCAP file.
    """
    try:
        source = broken.open("rb")
    except OSError as err:
        raise RecordingError(f"{broken}: cannot open ({err.strerror})") from err
    with source:
        if os.fstat(source.fileno()).st_size < len(records.MAGIC):
            raise RecordingError(f"{broken}: not an MCAP file (too short); nothing to recover")
        with mmap.mmap(source.fileno(), 0, access=mmap.ACCESS_READ) as data:
            if not scan.looks_like_mcap(data):
                raise RecordingError(
                    f"{broken}: not an MCAP file (wrong magic bytes); nothing to recover"
                )
            yield data


def recover(broken: Path, out: Path) -> RecoveryReport:
    """Copy every intact record of ``broken`` into a new, valid recording ``out``.

    Args:
        broken: the damaged or truncated recording (only read).
        out: the recording to write; replaced only when the new one is complete.

    Returns:
        What was kept, and every damaged range with its reason and losses.

    Raises:
        RecordingError: ``broken`` cannot be read, is not an MCAP file, or holds nothing
            recoverable.
        OutputError: ``out`` is ``broken`` (by path, symlink or hard link), or it cannot be
            written (no space left, no permission); no partial output is left behind.
    """
    with _mapped(broken) as data, atomic_output(out, inputs=[broken]) as temporary:
        report = _rewrite(data, temporary, broken)
    log.info("%s: recovered into %s (%d damaged ranges)", broken, out, len(report.damaged))
    return report


def _rewrite(data: mmap.mmap, temporary: Path, broken: Path) -> RecoveryReport:
    summary = records.read_summary(data)
    if summary is None:
        log.info("%s: no summary section; resynchronising on the records themselves", broken)
    with SyncedSink(temporary) as sink:
        writer = Writer(
            cast(IO[Any], sink), chunk_size=DEFAULT_CHUNK_BYTES, compression=CompressionType.ZSTD
        )
        writer.start(profile="ros2", library=f"lbds {lbds_version()} (recovered)")
        copy = _Copy(writer, summary)
        for item in scan.scan(data, summary):
            copy.add(item)
        report = copy.report
        if not report.chunks and not report.metadata and not any(report.messages.values()):
            reason = copy.damaged[0].reason if copy.damaged else "no records"
            raise RecordingError(f"{broken}: nothing recoverable ({reason})")
        writer.finish()
    report.size_bytes = len(data)
    report.summary = "missing" if summary is None else "intact" if summary.verified else "damaged"
    report.damaged = _damage_report(copy, summary)
    last = report.damaged[-1] if report.damaged else None
    if last is not None and last.end == len(data):
        report.stopped_at = f"byte {last.start} of {len(data)} ({last.reason})"
    for damage in report.damaged:
        log.info("%s: %s", broken, damage.line())
    return report


def recover_parts(
    manifest: Path, out: Path, *, overwrite: bool = False
) -> list[tuple[Path, RecoveryReport]]:
    """Recover every part of a recording in parts into ``OUT_0000.mcap``, … and ``out``.

    Each part is rewritten as :func:`recover` does (an intact part is copied whole) into a
    temporary file beside its new name, and must hold the ``lbds.part`` record of the manifest's
    recording (its ``id``, each part number once), as every reader requires. Only when every part
    is recovered are they renamed, and the new manifest ``out`` (``FIXED.parts.json``, listing
    them with their time ranges and counts under the same recording id) written last; on any
    failure or signal before that the temporary files are removed and nothing existing is
    touched.

    Args:
        overwrite: replace an existing ``out`` and its numbered parts (and remove its numbered
            parts beyond the new ones) once the new set is complete; without it an existing
            manifest or part of ``out`` is refused before anything is written.

    Returns:
        Per new part, its path and its :class:`RecoveryReport`.

    Raises:
        RecordingError: the manifest is bad, or a part it lists is missing, holds nothing, or is
            not a part of the manifest's recording (another recording's, a part given twice).
        OutputError: an output would be an input, exists (without ``overwrite``), or cannot be
            written.
    """
    source = parts.load_manifest(manifest)
    if not out.name.endswith(parts.MANIFEST_SUFFIX):
        raise OutputError(
            f"{out}: give a manifest name ending in {parts.MANIFEST_SUFFIX}", parameter="out"
        )
    broken = [manifest.with_name(entry.file) for entry in source.parts]
    for index, path in enumerate(broken):
        if not path.exists():
            raise RecordingError(
                f"{manifest}: part {index} ({path.name}) is missing; put it back beside the "
                "manifest to recover it"
            )
    targets = [parts.part_path(out, index) for index in range(len(broken))]
    for target in [*targets, out]:
        refuse_inputs(target, [manifest, *broken])
    existing = sorted({*parts.existing_outputs(out), *(t for t in targets if t.exists())})
    if existing and not overwrite:
        names = ", ".join(p.name for p in existing[:3]) + (", …" if len(existing) > 3 else "")
        raise OutputError(
            f"{out}: {names} exist already; give a new name, or overwrite them",
            parameter="out",
            remedy="overwrite",
        )
    fixed = parts.Manifest(
        id=source.id,
        recording=parts.recording_stem(out),
        split_duration_ns=source.split_duration_ns,
        split_bytes=source.split_bytes,
        complete=True,
    )
    done: list[tuple[Path, RecoveryReport]] = []
    temporaries: list[Path] = []
    numbers: dict[int, str] = {}
    writing = out
    try:
        for index, (path, target) in enumerate(zip(broken, targets, strict=True)):
            writing = target
            temporary = new_temporary(target, made=temporaries)
            with _mapped(path) as data:
                report = _rewrite(data, temporary, path)
            _check_part(manifest, index, path, report, source.id, numbers)
            done.append((target, report))
            fixed.parts.append(
                parts.PartEntry(
                    file=target.name,
                    complete=True,
                    messages=sum(report.messages.values()),
                    start_ns=min(report.first_ns.values(), default=None),
                    end_ns=max(report.last_ns.values(), default=None),
                    size_bytes=temporary.stat().st_size,
                    topics=dict(report.messages),
                )
            )
        for temporary, target in zip(temporaries, targets, strict=True):
            writing = target
            os.replace(temporary, target)
    except OSError as err:
        remove_all(temporaries)
        raise os_error(err, writing) from err
    except BaseException:
        remove_all(temporaries)
        raise
    for stale in sorted(set(existing) - {*targets, out}):  # the old set's parts beyond the new
        stale.unlink(missing_ok=True)
        log.info("%s: removed (a part of the recording %s replaced)", stale, out)
    parts.write_manifest(out, fixed)
    return done


def _check_part(
    manifest: Path,
    index: int,
    path: Path,
    report: RecoveryReport,
    recording_id: str,
    numbers: dict[int, str],
) -> None:
    """Refuse a recovered part that every reader of the new manifest would refuse: one without
    an ``lbds.part`` record, another recording's, or a part number already seen."""
    where = f"{manifest}: part {index} ({path.name})"
    record = report.part
    if record is None or "id" not in record or "part" not in record:
        raise RecordingError(
            f"{where} holds no intact {META_PART} record, so nothing ties it to this recording; "
            "recover it on its own into a .mcap"
        )
    if str(record["id"]) != recording_id:
        raise RecordingError(
            f"{where} is a part of another recording (id {record['id']!r}, the manifest's "
            f"{recording_id!r}); list the parts of one recording"
        )
    number = record["part"]
    if not isinstance(number, int) or isinstance(number, bool):
        raise RecordingError(f"{where}: its {META_PART} record's part is {number!r}, not a number")
    if number in numbers:
        raise RecordingError(
            f"{where} is part {number} of the recording again ({numbers[number]} is too); list "
            "each part once"
        )
    numbers[number] = path.name
