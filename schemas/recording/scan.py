"""Walking an MCAP file's data section around damage: the byte-level half of ``lbds recover``.

:func:`scan` walks the data section record by record (:mod:`lbds.schemas.recording.records`). It
yields what is intact (a chunk's Schemas, Channels and Messages once it decompresses and its CRC
matches; Metadata; Attachments whose CRC matches) and, for every stretch of bytes that is not, one
:class:`Damage` with its byte range, its reason and, where indexes say so, the messages it held per
channel. A chunk whose header is consistent but whose data is damaged is skipped by its own length;
a chunk whose opcode byte alone is damaged is kept (its header, data and CRC check out). When the
framing itself is lost (a garbage length, a destroyed header), the walk resynchronises: with a
summary section whose CRC matches it goes to the next record its indexes name; otherwise it scans
forward for the next position that frames as a valid chunk, message index, metadata, attachment or
DataEnd record (the chunk is then decompressed and CRC-checked like any other).

Everything here works on bytes (or an ``mmap``) alone, so it is tested without files.
"""

import bisect
import logging
import re
from collections.abc import Generator, Iterator
from dataclasses import dataclass
from typing import TypeAlias

from mcap.opcode import Opcode
from mcap.records import Attachment, Channel, Message, Metadata, Schema

from lbds.schemas.recording import records as rec
from lbds.schemas.recording.records import (
    MAGIC,
    RECORD_HEADER,
    ChunkRecords,
    Cursor,
    Data,
    MalformedRecordError,
    SummaryIndex,
    frame,
)

__all__ = ["Damage", "Item", "looks_like_mcap", "scan"]

log = logging.getLogger(__name__)

# A record a resynchronisation may land on: opcode, 4 low length bytes, 4 zero high bytes
# (every record is under 4 GiB).
_RESYNC = re.compile(rb"[\x06\x07\x09\x0c\x0f][\x00-\xff]{4}\x00\x00\x00\x00", re.DOTALL)
_RESYNC_LOOSE = re.compile(rb"[\x05\x06\x07\x09\x0c\x0f][\x00-\xff]{4}\x00\x00\x00\x00", re.DOTALL)
_PRIVATE = 0x80


@dataclass
class Damage:
    """Bytes ``[start, end)`` of the file that are not kept.

    Attributes:
        reason: what was wrong where the damage starts.
        lost: messages the range held, by channel id, as its indexes tell; None when unknown.
        exact: ``lost`` is the whole count (from the summary's indexes, or from the complete
            message indexes after a chunk); False: a lower bound (indexes found after a
            resynchronisation, or cut off by more damage).
    """

    start: int
    end: int
    reason: str
    lost: dict[int, int] | None = None
    exact: bool = False


Item: TypeAlias = ChunkRecords | Damage | Schema | Channel | Message | Metadata | Attachment


class _Walk:
    """The state of one :func:`scan` (see the module docstring)."""

    def __init__(self, data: Data, summary: SummaryIndex | None) -> None:
        self.data = data
        self.summary = summary
        self.trusted = summary is not None and summary.verified
        self.limit = summary.start if summary is not None and summary.verified else len(data)
        self.channels: set[int] = set(summary.channels) if summary else set()
        self.pending: Damage | None = None  # the range being built; message indexes count for it
        # messages outside chunks (an unchunked file): no index counts them, but they are
        # resynchronisation points
        self.loose_messages = summary is not None and not summary.chunks
        self.kept_chunks: set[int] = set()

    # --- damage ----------------------------------------------------------------------------

    def damage(
        self, start: int, end: int, reason: str, *, framed: bool, lost: dict[int, int] | None = None
    ) -> Damage | None:
        """Add a damaged range (joined to the pending one when adjacent).

        Returns:
            The previous range when this one starts a new range, now complete; else None.
        """
        pending = self.pending
        if pending is not None and pending.end == start:
            pending.end = end
            if reason not in pending.reason:
                pending.reason = f"{pending.reason}; then {reason}"
            pending.exact = False
            return None
        done = self.finish_damage()
        self.pending = Damage(start, end, reason, lost, framed)
        return done

    def finish_damage(self) -> Damage | None:
        """The pending range with its losses counted (None when there is none)."""
        pending, self.pending = self.pending, None
        if pending is None:
            return None
        if self.trusted and not self.loose_messages:
            assert self.summary is not None
            lost: dict[int, int] | None = {}
            for index in self.summary.chunks:
                offset = index.chunk_start_offset
                if offset in self.kept_chunks:
                    continue
                if lost is not None and pending.start <= offset < pending.end:
                    counts = rec.indexed_counts(self.data, index)
                    if counts is None:
                        lost = None
                    else:
                        for channel_id, count in counts.items():
                            lost[channel_id] = lost.get(channel_id, 0) + count
            pending.lost, pending.exact = lost, lost is not None
        elif pending.lost is None:
            pending.exact = False
        return pending

    def count_index(self, channel_id: int, count: int) -> None:
        """A MessageIndex record: after damage (and without a trusted summary) it counts losses."""
        pending = self.pending
        if pending is not None and not self.trusted:
            pending.lost = {} if pending.lost is None else pending.lost
            pending.lost[channel_id] = pending.lost.get(channel_id, 0) + count

    # --- resynchronisation -----------------------------------------------------------------

    def frames_at(self, pos: int) -> bool:
        """Whether a record that a resynchronisation may land on starts at ``pos``."""
        try:
            opcode, end = frame(self.data, pos, self.limit)
            c = Cursor(self.data, pos + RECORD_HEADER, end)
            if opcode == Opcode.CHUNK:
                rec.read_chunk_header(c)
            elif opcode == Opcode.MESSAGE_INDEX:
                rec.read_message_index(c)
            elif opcode == Opcode.METADATA:
                rec.read_metadata(c)
            elif opcode == Opcode.ATTACHMENT:
                rec.read_attachment(c)
            elif opcode == Opcode.MESSAGE and self.loose_messages:
                return rec.read_message(c).channel_id in self.channels
            elif opcode == Opcode.DATA_END:
                c.u32()
                c.done("a data end")
                return end == len(self.data) or self.data[end] in rec.SUMMARY_OPCODES
            else:
                return False
        except MalformedRecordError:
            return False
        return True

    def resync(self, pos: int) -> int:
        """The next position after ``pos`` where a valid record starts, or the data end.

        With a trusted summary only the offsets its indexes name are tried; otherwise every
        position that could start a record (opcode, then a length under 4 GiB), and those
        offsets too.
        """
        offsets = self.summary.offsets if self.summary is not None else []
        at = pos
        while True:
            k = bisect.bisect_right(offsets, at)
            known = offsets[k] if k < len(offsets) and offsets[k] < self.limit else None
            candidate = known
            if not self.trusted or self.loose_messages:
                pattern = _RESYNC_LOOSE if self.loose_messages else _RESYNC
                found = pattern.search(self.data, at + 1, self.limit)
                if found is not None and (known is None or found.start() < known):
                    candidate = found.start()
            if candidate is None:
                return self.limit
            if self.frames_at(candidate):
                return candidate
            at = candidate

    # --- the walk --------------------------------------------------------------------------

    def items(self) -> Iterator[Item]:
        pos = len(MAGIC)
        if bytes(self.data[:pos]) != MAGIC:
            self.damage(0, pos, "the MCAP magic at the start is damaged", framed=True, lost={})
        while pos < self.limit:
            try:
                opcode, end = frame(self.data, pos, self.limit)
                if opcode == Opcode.DATA_END and end == pos + RECORD_HEADER + 4:
                    break
                items = list(self.record(opcode, pos, end))
            except MalformedRecordError as err:
                salvaged = self.salvage(pos)
                if salvaged is not None:
                    note = (
                        f"the opcode byte of a chunk is damaged ({self.data[pos]:#04x}, not "
                        f"{Opcode.CHUNK:#04x}); the chunk itself is intact and kept"
                    )
                    items, end = [Damage(pos, pos + 1, note, {}, True), salvaged], salvaged.end
                    log.info("byte %d: %s", pos, note)
                else:
                    pos = yield from self.skip(pos, err)
                    continue
            for item in items:
                if isinstance(item, Damage):
                    done = self.damage(
                        item.start, item.end, item.reason, framed=True, lost=item.lost
                    )
                else:
                    done = self.finish_damage()
                if done is not None:
                    yield done
                if not isinstance(item, Damage):
                    yield item
            pos = end
        done = self.finish_damage()
        if done is not None:
            yield done

    def skip(self, pos: int, err: MalformedRecordError) -> Generator[Damage, None, int]:
        """Resynchronise after the record at ``pos`` failed; yields a completed range, if any.

        Returns:
            Where the walk goes on.
        """
        resumed = self.resync(pos)
        if self.pending is not None and self.pending.end < pos:
            self.pending.exact = False  # its message indexes are cut off
        log.info("bytes %d-%d skipped: %s", pos, resumed, err)
        done = self.damage(pos, resumed, str(err), framed=False)
        if done is not None:
            yield done
        return resumed

    def salvage(self, pos: int) -> ChunkRecords | None:
        """The chunk at ``pos`` when only its opcode byte is damaged (all else checks out)."""
        try:
            _, end = frame(self.data, pos, self.limit)
            header = rec.read_chunk_header(Cursor(self.data, pos + RECORD_HEADER, end))
            records = rec.chunk_content(rec.decompress(self.data, header))
        except MalformedRecordError:
            return None
        return self.kept(ChunkRecords(pos, end, records))

    def kept(self, chunk: ChunkRecords) -> ChunkRecords:
        """Note an intact chunk (its start, the channels it defines) and return it."""
        self.kept_chunks.add(chunk.start)
        self.channels.update(r.id for r in chunk.records if isinstance(r, Channel))
        return chunk

    def record(self, opcode: int, pos: int, end: int) -> Iterator[Item]:
        """The items of the record at ``pos``; MessageIndex records only count losses.

        Raises:
            MalformedRecordError: the record does not frame: the walk must resynchronise.
        """
        c = Cursor(self.data, pos + RECORD_HEADER, end)
        if opcode == Opcode.CHUNK:
            header = rec.read_chunk_header(c)
            try:
                records = rec.chunk_content(rec.decompress(self.data, header))
            except MalformedRecordError as err:
                yield Damage(pos, end, str(err))
                return
            yield self.kept(ChunkRecords(pos, end, records))
        elif opcode == Opcode.MESSAGE_INDEX:
            self.count_index(*rec.read_message_index(c))
        elif opcode == Opcode.METADATA:
            yield rec.read_metadata(c)
        elif opcode == Opcode.ATTACHMENT:
            attachment, stored, computed = rec.read_attachment(c)
            if stored != computed:
                yield Damage(pos, end, f"attachment {attachment.name!r} CRC mismatch")
            else:
                yield attachment
        elif opcode == Opcode.SCHEMA:
            yield rec.read_schema(c)
        elif opcode == Opcode.CHANNEL:
            channel = rec.read_channel(c)
            self.channels.add(channel.id)
            yield channel
        elif opcode == Opcode.MESSAGE:
            message = rec.read_message(c)
            if message.channel_id not in self.channels:
                raise MalformedRecordError(
                    f"a message of channel {message.channel_id}, which no record defines"
                )
            self.loose_messages = True
            yield message
        elif opcode == Opcode.HEADER:
            if pos != len(MAGIC):
                raise MalformedRecordError("a header record in the middle of the file")
            c.string()
            c.string()
        elif opcode >= _PRIVATE and self.salvage(pos) is None and self._next_frames(end):
            reason = f"a record of unknown opcode {opcode:#04x} (private, or a damaged opcode)"
            yield Damage(pos, end, reason)
        else:
            raise MalformedRecordError(f"unknown record opcode {opcode:#04x}")

    def _next_frames(self, pos: int) -> bool:
        if pos == self.limit:
            return True
        try:
            opcode, _ = frame(self.data, pos, self.limit)
        except MalformedRecordError:
            return False
        return opcode in rec.DATA_OPCODES


def scan(data: Data, summary: SummaryIndex | None = None) -> Iterator[Item]:
    """Every intact record of an MCAP file's data section, and every damaged range, in order.

    Args:
        data: the whole file (its first 8 bytes must be the MCAP magic).
        summary: its summary (:func:`~lbds.schemas.recording.records.read_summary`), or None.

    Yields:
        :class:`ChunkRecords` for each intact chunk; Schema, Channel, Message (outside chunks),
        Metadata and Attachment records; a :class:`Damage` for each maximal stretch of bytes
        not kept, once its losses are counted.

    Raises:
        MalformedRecordError: ``data`` neither starts nor ends with the MCAP magic.
    """
    if not looks_like_mcap(data):
        raise MalformedRecordError("not an MCAP file (wrong magic bytes)")
    yield from _Walk(data, summary).items()


def looks_like_mcap(data: Data) -> bool:
    """Whether ``data`` starts with the MCAP magic, or at least ends with it (damaged start)."""
    size = len(MAGIC)
    return len(data) >= size and MAGIC in (bytes(data[:size]), bytes(data[len(data) - size :]))
