"""MCAP records parsed from bytes, strictly: the record layer of ``lbds recover`` and its checks.

Every function reads one record's content from ``data[pos:end]`` (a :class:`Cursor`) and raises
:class:`MalformedRecordError`, naming what is wrong, instead of reading past the record or
accepting a field that does not add up. :func:`chunk_at` decompresses a chunk and checks its CRC;
:func:`read_summary` finds the summary section through the footer (checking its CRC) or, when the
footer is gone, after the last DataEnd record. The MCAP layout: ``opcode (u8) | length (u64 LE) |
content`` records between two magics (https://mcap.dev/spec).
"""

import logging
import mmap
import struct
import zlib
from dataclasses import dataclass, field

import zstandard
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    Channel,
    ChunkIndex,
    Message,
    Metadata,
    Schema,
    Statistics,
)

from lbds.schemas.errors import RecordingError

try:
    import lz4.frame as lz4_frame
except ImportError:  # pragma: no cover - lz4 comes with the mcap extras
    lz4_frame = None

log = logging.getLogger(__name__)

Data = bytes | bytearray | mmap.mmap
"""A whole MCAP file in memory (or mapped)."""

MAGIC = b"\x89MCAP0\r\n"
RECORD_HEADER = 9  # opcode u8 + length u64
MAX_RECORD = 4 * 2**30  # the reader's default limit in the mcap library
FOOTER_RECORD = RECORD_HEADER + 20
DATA_END_HEADER = b"\x0f" + (4).to_bytes(8, "little")
SUMMARY_SEARCH_BYTES = 16 * 2**20  # where to look for a DataEnd when the footer is gone

DATA_OPCODES = frozenset(
    {
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.MESSAGE,
        Opcode.ATTACHMENT,
        Opcode.CHUNK,
        Opcode.MESSAGE_INDEX,
        Opcode.METADATA,
        Opcode.DATA_END,
    }
)
SUMMARY_OPCODES = frozenset(
    {
        Opcode.SCHEMA,
        Opcode.CHANNEL,
        Opcode.STATISTICS,
        Opcode.CHUNK_INDEX,
        Opcode.ATTACHMENT_INDEX,
        Opcode.METADATA_INDEX,
        Opcode.SUMMARY_OFFSET,
        Opcode.FOOTER,
    }
)
_MESSAGE = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time
_MESSAGE_FIELDS = _MESSAGE.size


class MalformedRecordError(RecordingError):
    """Bytes that do not parse as the record they should be (its text is the reason)."""


@dataclass(frozen=True)
class ChunkRecords:
    """An intact chunk: its byte range in the file and the records it holds, in order."""

    start: int
    end: int
    records: list[Schema | Channel | Message]


@dataclass
class SummaryIndex:
    """What a file's summary section says.

    Attributes:
        start: byte where the summary section starts (the data section ends there).
        verified: found through the footer and its CRC matched; only then are its indexes
            trusted for resynchronisation and loss counts.
        chunks: chunk indexes sorted by offset.
        offsets: sorted offsets of every data-section record the indexes name.
    """

    start: int
    verified: bool
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkIndex] = field(default_factory=list)
    statistics: Statistics | None = None
    offsets: list[int] = field(default_factory=list)


class Cursor:
    """Little-endian fields of ``data[pos:end]``; :class:`MalformedRecordError` past ``end``."""

    __slots__ = ("data", "end", "pos")

    def __init__(self, data: Data, pos: int, end: int) -> None:
        self.data, self.pos, self.end = data, pos, end

    def _take(self, size: int, what: str) -> int:
        start = self.pos
        if size < 0 or start + size > self.end:
            raise MalformedRecordError(f"{what} runs past the end of its record")
        self.pos = start + size
        return start

    def u16(self) -> int:
        return int(struct.unpack_from("<H", self.data, self._take(2, "a field"))[0])

    def u32(self) -> int:
        return int(struct.unpack_from("<I", self.data, self._take(4, "a field"))[0])

    def u64(self) -> int:
        return int(struct.unpack_from("<Q", self.data, self._take(8, "a field"))[0])

    def raw(self, size: int, what: str = "a byte field") -> bytes:
        start = self._take(size, what)
        return bytes(self.data[start : start + size])

    def string(self) -> str:
        try:
            return self.raw(self.u32(), "a string").decode()
        except UnicodeDecodeError as err:
            raise MalformedRecordError(f"a string that is not UTF-8 ({err.reason})") from err

    def string_map(self) -> dict[str, str]:
        size = self.u32()
        end = self.pos + size
        if end > self.end:
            raise MalformedRecordError("a string map runs past the end of its record")
        out: dict[str, str] = {}
        while self.pos < end:
            key = self.string()
            out[key] = self.string()
        if self.pos != end:
            raise MalformedRecordError("a string map that overruns its length")
        return out

    def done(self, what: str) -> None:
        if self.pos != self.end:
            raise MalformedRecordError(f"{what} record has {self.end - self.pos} bytes too many")


def read_schema(c: Cursor) -> Schema:
    schema_id = c.u16()
    name = c.string()
    encoding = c.string()
    return Schema(id=schema_id, name=name, encoding=encoding, data=c.raw(c.u32(), "schema data"))


def read_channel(c: Cursor) -> Channel:
    channel_id, schema_id = c.u16(), c.u16()
    topic, encoding = c.string(), c.string()
    return Channel(
        id=channel_id,
        topic=topic,
        message_encoding=encoding,
        metadata=c.string_map(),
        schema_id=schema_id,
    )


def read_message(c: Cursor) -> Message:
    channel_id, sequence = c.u16(), c.u32()
    log_time, publish_time = c.u64(), c.u64()
    return Message(
        channel_id=channel_id,
        log_time=log_time,
        data=c.raw(c.end - c.pos),
        publish_time=publish_time,
        sequence=sequence,
    )


def read_metadata(c: Cursor) -> Metadata:
    name = c.string()
    values = c.string_map()
    c.done("a metadata")
    return Metadata(name=name, metadata=values)


def read_attachment(c: Cursor) -> tuple[Attachment, int, int]:
    """The attachment, its stored CRC and the CRC computed over its bytes (0 when none stored)."""
    start = c.pos
    log_time, create_time = c.u64(), c.u64()
    name, media_type = c.string(), c.string()
    data = c.raw(c.u64(), "attachment data")
    crc_end = c.pos
    stored = c.u32()
    c.done("an attachment")
    computed = zlib.crc32(c.data[start:crc_end]) if stored else 0
    attachment = Attachment(
        create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data
    )
    return attachment, stored, computed


def read_message_index(c: Cursor) -> tuple[int, int]:
    """Channel id and number of entries of a MessageIndex record."""
    channel_id = c.u16()
    size = c.u32()
    if size % 16:
        raise MalformedRecordError("a message index whose entries are not 16 bytes each")
    c.raw(size, "message index entries")
    c.done("a message index")
    return channel_id, size // 16


@dataclass(frozen=True)
class ChunkHeader:
    uncompressed_size: int
    uncompressed_crc: int
    compression: str
    data_start: int
    data_end: int


def read_chunk_header(c: Cursor) -> ChunkHeader:
    c.u64()  # message start time
    c.u64()  # message end time
    size, crc = c.u64(), c.u32()
    compression = c.string()
    length = c.u64()
    start = c._take(length, "chunk data")
    c.done("a chunk")
    return ChunkHeader(size, crc, compression, start, start + length)


def decompress(data: Data, header: ChunkHeader) -> bytes:
    payload = data[header.data_start : header.data_end]
    size = header.uncompressed_size
    if size > MAX_RECORD:
        raise MalformedRecordError(f"chunk claims {size} uncompressed bytes")
    try:
        if header.compression == "zstd":
            declared = zstandard.frame_content_size(payload)
            if declared >= 0 and declared != size:
                raise MalformedRecordError(
                    f"zstd frame holds {declared} bytes, the chunk says {size}"
                )
            raw = zstandard.decompress(payload, max_output_size=size)
        elif header.compression == "lz4":
            if lz4_frame is None:
                raise MalformedRecordError("lz4 chunk, and the lz4 package is not installed")
            raw = lz4_frame.decompress(payload)
        elif header.compression == "":
            raw = bytes(payload)
        else:
            raise MalformedRecordError(f"unknown compression {header.compression!r}")
    except zstandard.ZstdError as err:
        raise MalformedRecordError(f"zstd data does not decompress ({err})") from err
    except RuntimeError as err:  # lz4's error type
        raise MalformedRecordError(f"lz4 data does not decompress ({err})") from err
    if len(raw) != size:
        raise MalformedRecordError(
            f"chunk decompresses to {len(raw)} bytes, its header says {size}"
        )
    if header.uncompressed_crc and zlib.crc32(raw) != header.uncompressed_crc:
        raise MalformedRecordError(
            f"chunk CRC mismatch (stored {header.uncompressed_crc:#010x}, "
            f"computed {zlib.crc32(raw):#010x})"
        )
    return raw


def chunk_content(raw: bytes) -> list[Schema | Channel | Message]:
    """The Schema, Channel and Message records of a decompressed chunk (others skipped)."""
    out: list[Schema | Channel | Message] = []
    pos, size = 0, len(raw)
    while pos < size:
        if pos + RECORD_HEADER > size:
            raise MalformedRecordError(f"a record inside the chunk is cut off at byte {pos}")
        opcode, length = struct.unpack_from("<BQ", raw, pos)
        end = pos + RECORD_HEADER + length
        if end > size:
            raise MalformedRecordError(f"a record inside the chunk is cut off at byte {pos}")
        if opcode == Opcode.MESSAGE:
            if length < _MESSAGE_FIELDS:
                raise MalformedRecordError(f"a message inside the chunk is {length} bytes long")
            channel_id, sequence, log_time, publish_time = _MESSAGE.unpack_from(
                raw, pos + RECORD_HEADER
            )
            data = raw[pos + RECORD_HEADER + _MESSAGE_FIELDS : end]
            out.append(
                Message(
                    channel_id=channel_id,
                    log_time=log_time,
                    data=data,
                    publish_time=publish_time,
                    sequence=sequence,
                )
            )
            pos = end
            continue
        c = Cursor(raw, pos + RECORD_HEADER, end)
        if opcode == Opcode.SCHEMA:
            out.append(read_schema(c))
        elif opcode == Opcode.CHANNEL:
            out.append(read_channel(c))
        pos = end
    return out


def chunk_at(data: Data, start: int) -> ChunkRecords:
    """The chunk record at byte ``start``: decompressed, CRC-checked and parsed.

    Raises:
        MalformedRecordError: it is not a consistent chunk record, or its data is damaged.
    """
    opcode, end = frame(data, start, len(data))
    if opcode != Opcode.CHUNK:
        raise MalformedRecordError(f"no chunk record at byte {start} (opcode {opcode:#04x})")
    header = read_chunk_header(Cursor(data, start + RECORD_HEADER, end))
    return ChunkRecords(start, end, chunk_content(decompress(data, header)))


def chunk_problem(data: Data, start: int) -> str | None:
    """Why the chunk at byte ``start`` cannot be read, or None when it is intact."""
    try:
        chunk_at(data, start)
    except MalformedRecordError as err:
        return str(err)
    return None


def frame(data: Data, pos: int, limit: int) -> tuple[int, int]:
    """Opcode and end of the record at ``pos``, which must fit before ``limit``."""
    if pos + RECORD_HEADER > limit:
        raise MalformedRecordError(f"record header cut off ({limit - pos} of 9 bytes present)")
    opcode, length = struct.unpack_from("<BQ", data, pos)
    end = pos + RECORD_HEADER + length
    if end > limit:
        if length <= MAX_RECORD and limit == len(data):
            raise MalformedRecordError(
                f"record cut off at the end of the file ({limit - pos} of "
                f"{RECORD_HEADER + length} bytes present)"
            )
        raise MalformedRecordError(
            f"record length {length} runs past the data section (a damaged record header)"
        )
    return int(opcode), int(end)


def indexed_counts(data: Data, index: ChunkIndex) -> dict[int, int] | None:
    """Messages per channel of an indexed chunk, from its MessageIndex records; None if damaged."""
    counts: dict[int, int] = {}
    for channel_id, offset in index.message_index_offsets.items():
        try:
            opcode, end = frame(data, offset, len(data))
            if opcode != Opcode.MESSAGE_INDEX:
                return None
            found, count = read_message_index(Cursor(data, offset + RECORD_HEADER, end))
        except MalformedRecordError:
            return None
        if found != channel_id:
            return None
        counts[channel_id] = counts.get(channel_id, 0) + count
    return counts


def _summary_records(data: Data, start: int, end: int, *, verified: bool) -> SummaryIndex | None:
    summary = SummaryIndex(start=start, verified=verified)
    pos, parsed = start, 0
    offsets: set[int] = set()
    while pos < end:
        try:
            opcode, stop = frame(data, pos, end)
            c = Cursor(data, pos + RECORD_HEADER, stop)
            if opcode == Opcode.SCHEMA:
                schema = read_schema(c)
                summary.schemas[schema.id] = schema
            elif opcode == Opcode.CHANNEL:
                channel = read_channel(c)
                summary.channels[channel.id] = channel
            elif opcode == Opcode.CHUNK_INDEX:
                index = _read_chunk_index(c)
                summary.chunks.append(index)
                offsets.add(index.chunk_start_offset)
                offsets.update(index.message_index_offsets.values())
            elif opcode == Opcode.STATISTICS:
                summary.statistics = _read_statistics(c)
            elif opcode in (Opcode.METADATA_INDEX, Opcode.ATTACHMENT_INDEX):
                offsets.add(c.u64())
            elif opcode == Opcode.FOOTER:
                break
            elif opcode not in SUMMARY_OPCODES:
                raise MalformedRecordError(f"opcode {opcode:#04x} in the summary section")
        except MalformedRecordError as err:
            if verified:
                log.info("summary record at byte %d does not parse: %s", pos, err)
                return None
            log.info("summary read up to byte %d (%s)", pos, err)
            break
        parsed += 1
        pos = stop
    if parsed == 0:
        return None
    summary.chunks.sort(key=lambda index: index.chunk_start_offset)
    summary.offsets = sorted(o for o in offsets if 0 < o < start)
    return summary


def _read_chunk_index(c: Cursor) -> ChunkIndex:
    start_time, end_time = c.u64(), c.u64()
    offset, length = c.u64(), c.u64()
    entries = c.u32()
    if entries % 10:
        raise MalformedRecordError("a chunk index whose offsets are not 10 bytes each")
    offsets: dict[int, int] = {}
    for _ in range(entries // 10):
        channel_id = c.u16()
        offsets[channel_id] = c.u64()
    index_length = c.u64()
    compression = c.string()
    compressed, uncompressed = c.u64(), c.u64()
    return ChunkIndex(
        message_start_time=start_time,
        message_end_time=end_time,
        chunk_start_offset=offset,
        chunk_length=length,
        message_index_offsets=offsets,
        message_index_length=index_length,
        compression=compression,
        compressed_size=compressed,
        uncompressed_size=uncompressed,
    )


def _read_statistics(c: Cursor) -> Statistics:
    message_count, schema_count = c.u64(), c.u16()
    channel_count, attachment_count = c.u32(), c.u32()
    metadata_count, chunk_count = c.u32(), c.u32()
    start_time, end_time = c.u64(), c.u64()
    entries = c.u32()
    if entries % 10:
        raise MalformedRecordError("statistics whose channel counts are not 10 bytes each")
    counts: dict[int, int] = {}
    for _ in range(entries // 10):
        channel_id = c.u16()
        counts[channel_id] = c.u64()
    return Statistics(
        attachment_count=attachment_count,
        channel_count=channel_count,
        channel_message_counts=counts,
        chunk_count=chunk_count,
        message_count=message_count,
        message_end_time=end_time,
        message_start_time=start_time,
        metadata_count=metadata_count,
        schema_count=schema_count,
    )


def read_summary(data: Data) -> SummaryIndex | None:
    """The summary section, through the footer (CRC checked), else after the last DataEnd.

    A summary found without a footer, or whose CRC does not match, is returned unverified: its
    Schemas and Channels may name channels whose defining chunk is lost, and its offsets are
    only candidates for resynchronisation.
    """
    size = len(data)
    footer = size - len(MAGIC) - FOOTER_RECORD
    if footer > len(MAGIC) and data[size - len(MAGIC) :] == MAGIC:
        opcode, length = struct.unpack_from("<BQ", data, footer)
        if opcode == Opcode.FOOTER and length == 20:
            start, _offsets, crc = struct.unpack_from("<QQI", data, footer + RECORD_HEADER)
            if start == 0:
                return None  # a complete file written without a summary
            if len(MAGIC) < start <= footer:
                computed = zlib.crc32(data[start : footer + RECORD_HEADER + 16])
                verified = crc != 0 and computed == crc
                if crc and not verified:
                    log.info("summary CRC mismatch: its indexes are not trusted")
                found = _summary_records(data, start, footer, verified=verified)
                if found is not None:
                    return found
    window = max(len(MAGIC), size - SUMMARY_SEARCH_BYTES)
    data_end = data.rfind(DATA_END_HEADER, window)
    if data_end < 0:
        return None
    return _summary_records(data, data_end + RECORD_HEADER + 4, size, verified=False)
