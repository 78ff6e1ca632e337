"""Writing a long recording as numbered parts, and the free-space guard of the recorder.

:class:`PartsWriter` has the interface of :class:`~lbds.schemas.recording.writer.RecordingWriter`
and rolls over to ``RUN_0001.mcap``, ``RUN_0002.mcap``, … when its caller says a part may end
(:meth:`PartsWriter.rotate_if_due`, called by the recorder between two samples) and a part has
lasted the split duration or reached the split size, as rosbag2's maximum bag duration and size
do. Every part is a complete recording: the metadata records given so far are
written again at its start, with ``lbds.part`` naming the recording and the part. The manifest
(:mod:`lbds.schemas.recording.parts`) is rewritten atomically whenever a part opens or closes.

**No sample is cut at a seam.** A device sample can be several messages with the same stamps
(a camera's image and its frame info; a NatNet frame and its poses), and other devices' messages
may come between them. After a rollover the previous part stays open for a while (until the new
one holds :data:`HOLD_MESSAGES` messages): a message whose stamps and sequence equal those of one
of the previous part's last :data:`HOLD_KEYS` messages goes there, beside its companions. Every
message is written to exactly one part; readers merge the parts by log time
(:class:`lbds.schemas.recording.reader.Recording`), so parts whose time ranges overlap by a few
milliseconds (messages arrive slightly out of order) read as one stream without duplicates.
"""

import collections
import logging
import shutil
import uuid
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from lbds.schemas.cdr import encode
from lbds.schemas.errors import InputError
from lbds.schemas.recording.compression import DEFAULT_COMPRESSION, ChunkCompression
from lbds.schemas.recording.parts import (
    Manifest,
    PartEntry,
    manifest_path,
    part_path,
    recording_stem,
    write_manifest,
)
from lbds.schemas.recording.writer import DEFAULT_CHUNK_BYTES, RecordingWriter
from lbds.schemas.topics import META_PART, Topic

log = logging.getLogger(__name__)

#: Keys (stamps and sequence) of a part's last messages that may still get companions.
HOLD_KEYS = 512
#: The previous part is closed once the new one holds this many messages.
HOLD_MESSAGES = 4096
#: The free-space guard's floor: room for the summary, the last chunk, the manifest, and others.
DEFAULT_MIN_FREE_BYTES = 100_000_000

_Key = tuple[int, int, int]


class _Part:
    """One open part: its writer, its manifest entry, and the keys of its last messages."""

    def __init__(self, writer: RecordingWriter, entry: PartEntry) -> None:
        self.writer = writer
        self.entry = entry
        self.recent: collections.deque[_Key] = collections.deque(maxlen=HOLD_KEYS)
        self.held: set[_Key] = set()

    def note(self, topic: str, log_time_ns: int) -> None:
        entry = self.entry
        entry.messages += 1
        entry.topics[topic] = entry.topics.get(topic, 0) + 1
        entry.start_ns = log_time_ns if entry.start_ns is None else min(entry.start_ns, log_time_ns)
        entry.end_ns = log_time_ns if entry.end_ns is None else max(entry.end_ns, log_time_ns)


class PartsWriter:
    """Writes one recording as ``RUN_0000.mcap``, ``RUN_0001.mcap``, … and ``RUN.parts.json``.

    Args:
        out: the recording's name, ``RUN.mcap`` (not itself written).
        split_duration_ns: a part ends at the first sample boundary after this long (counted on
            the caller's clock, :meth:`rotate_if_due`), at multiples of it from the start.
        split_bytes: a part ends at the first sample boundary after it holds this many bytes.
        chunk_bytes, compression: as :class:`RecordingWriter`.

    Raises:
        InputError: neither limit is given, or one is not positive.
        OutputError: the first part or the manifest cannot be written.
    """

    def __init__(
        self,
        out: str | Path,
        *,
        split_duration_ns: int | None = None,
        split_bytes: int | None = None,
        chunk_bytes: int = DEFAULT_CHUNK_BYTES,
        compression: ChunkCompression = DEFAULT_COMPRESSION,
    ) -> None:
        if split_duration_ns is None and split_bytes is None:
            raise InputError("a recording in parts needs a split duration or a split size")
        if (split_duration_ns is not None and split_duration_ns <= 0) or (
            split_bytes is not None and split_bytes <= 0
        ):
            raise InputError("the split duration and size must be positive")
        self.out = Path(out)
        self.path = manifest_path(self.out)
        self.manifest = Manifest(
            id=uuid.uuid4().hex,
            recording=recording_stem(self.out),
            split_duration_ns=split_duration_ns,
            split_bytes=split_bytes,
        )
        self._chunk_bytes = chunk_bytes
        self.compression = compression
        self._metadata: list[tuple[str, dict[str, Any]]] = []
        self._closed_bytes = 0
        self._next_boundary_ns = split_duration_ns
        self._since_rotation = 0
        self._held: _Part | None = None
        self._closed = False
        self.message_counts: dict[str, int] = {}
        self._current = self._open(0)

    @property
    def parts(self) -> list[Path]:
        """Every part written so far, in order."""
        return [self.path.with_name(entry.file) for entry in self.manifest.parts]

    def files(self) -> list[Path]:
        """Every file this writer made: the parts and the manifest."""
        return [*self.parts, self.path]

    def _open(self, index: int) -> _Part:
        path = part_path(self.out, index)
        writer = RecordingWriter(path, chunk_bytes=self._chunk_bytes, compression=self.compression)
        part = _Part(writer, PartEntry(file=path.name))
        self.manifest.parts.append(part.entry)
        try:
            writer.add_metadata(META_PART, self.manifest.part_record(index))
            for name, record in self._metadata:
                writer.add_metadata(name, record)
            writer.flush()  # the part's metadata on disk now: a crash keeps them
            write_manifest(self.path, self.manifest)
        except BaseException:
            writer.close()
            raise
        log.info("%s: part %d started", path, index)
        return part

    def _close(self, part: _Part) -> None:
        part.writer.close()
        part.entry.complete = True
        part.entry.size_bytes = part.writer.path.stat().st_size
        self._closed_bytes += part.entry.size_bytes
        write_manifest(self.path, self.manifest)

    def write(
        self,
        topic: Topic,
        message: dict[str, Any],
        *,
        log_time_ns: int,
        publish_time_ns: int | None = None,
        sequence: int = 0,
    ) -> None:
        """Append one message to the part it belongs to (:class:`RecordingWriter.write`)."""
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
        """Append one message already encoded as CDR."""
        publish = log_time_ns if publish_time_ns is None else publish_time_ns
        key = (int(log_time_ns), int(publish), int(sequence))
        held = self._held
        part = held if held is not None and key in held.held else self._current
        part.writer.write_cdr(
            topic, data, log_time_ns=log_time_ns, publish_time_ns=publish, sequence=sequence
        )
        part.note(topic.name, int(log_time_ns))
        self.message_counts[topic.name] = self.message_counts.get(topic.name, 0) + 1
        if part is self._current:
            part.recent.append(key)
            self._since_rotation += 1
            if held is not None and self._since_rotation >= HOLD_MESSAGES:
                self._release_held()

    def _release_held(self) -> None:
        held, self._held = self._held, None
        if held is not None:
            self._close(held)

    def rotate_if_due(self, *, elapsed_ns: int) -> bool:
        """Start the next part if this one has lasted or grown enough; call between samples.

        Args:
            elapsed_ns: time since the recording started, on the caller's clock (the recorder's
                monotonic clock): parts end at multiples of the split duration of it.

        Returns:
            True when a new part was started.
        """
        current = self._current
        if self._closed or current.entry.messages == 0:
            return False
        duration = self.manifest.split_duration_ns
        limit = self.manifest.split_bytes
        by_time = (
            duration is not None
            and self._next_boundary_ns is not None
            and elapsed_ns >= self._next_boundary_ns
        )
        by_size = limit is not None and current.writer.bytes_written >= limit
        if not (by_time or by_size):
            return False
        if duration is not None:
            self._next_boundary_ns = (elapsed_ns // duration + 1) * duration
        self._release_held()
        current.held = set(current.recent)
        current.writer.flush()
        self._held = current
        self._since_rotation = 0
        self._current = self._open(len(self.manifest.parts))
        return True

    def add_metadata(self, name: str, record: dict[str, Any]) -> None:
        """A metadata record, in this part and in every later one."""
        self._metadata.append((name, record))
        self._current.writer.add_metadata(name, record)

    def flush(self) -> None:
        """Hand every open part's filled chunk to the OS."""
        self._current.writer.flush()
        if self._held is not None:
            self._held.writer.flush()

    @property
    def bytes_written(self) -> int:
        """Bytes in every part so far."""
        open_parts = [self._current, *([self._held] if self._held is not None else [])]
        return self._closed_bytes + sum(p.writer.bytes_written for p in open_parts)

    def close(self) -> None:
        """Finish every part and mark the manifest complete (once)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._release_held()
        finally:
            self._close(self._current)
        self.manifest.complete = True
        write_manifest(self.path, self.manifest)
        log.info(
            "wrote %s: %d parts, %d messages",
            self.path,
            len(self.manifest.parts),
            sum(self.message_counts.values()),
        )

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
            log.debug("%s: could not finish the parts (%s)", self.path, err)


class FreeSpaceGuard:
    """Says when the disk of a recording is about to fill up, so that it can end cleanly.

    The margin is the larger of ``min_free_bytes`` and twice what was written since the previous
    check (the recorder checks once a second): room for one more second, the summary section and
    the last chunk. Below it the recorder ends the recording as if stopped, with a finalised file.

    Args:
        folder: where the recording is written.
        min_free_bytes: the floor of the margin (0 turns the guard off).
    """

    def __init__(self, folder: Path, *, min_free_bytes: int = DEFAULT_MIN_FREE_BYTES) -> None:
        self.folder = folder
        self.min_free_bytes = int(min_free_bytes)
        self._last_bytes = 0

    def check(self, bytes_written: int) -> str | None:
        """None while there is room; else what is short, in words (for the one-line message)."""
        written, self._last_bytes = bytes_written - self._last_bytes, bytes_written
        if self.min_free_bytes <= 0:
            return None
        margin = max(self.min_free_bytes, 2 * max(written, 0))
        try:
            free = shutil.disk_usage(self.folder).free
        except OSError as err:
            log.info("%s: free space unknown (%s)", self.folder, err)
            return None
        if free >= margin:
            return None
        return f"{free / 1e6:.0f} MB free on {self.folder}, under the {margin / 1e6:.0f} MB guard"
