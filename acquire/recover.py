"""``lbds recover``: rewrite a truncated recording (a crash, a kill, a full disk) into a valid one.

The recorder writes zstd chunks of a few MiB, so a crash loses at most the chunk being filled.
Recovery reads the file front to back, keeps every record up to the first one that is cut off or
fails its CRC, and writes them into a new file with a proper summary section.
"""

import logging
from dataclasses import dataclass, field
from pathlib import Path

from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import MCAP0_MAGIC, CompressionType, Writer

from lbds.acquire.writer import DEFAULT_CHUNK_BYTES
from lbds.schemas import lbds_version
from lbds.schemas.errors import RecordingError

log = logging.getLogger(__name__)


@dataclass
class RecoveryReport:
    """What was kept of a broken recording."""

    messages: dict[str, int] = field(default_factory=dict)
    first_ns: dict[str, int] = field(default_factory=dict)
    last_ns: dict[str, int] = field(default_factory=dict)
    metadata: int = 0
    stopped_at: str = "end of file"

    def span_s(self, topic: str) -> float:
        """Seconds between the topic's first and last kept message."""
        return (self.last_ns[topic] - self.first_ns[topic]) / 1e9

    def covered_s(self, topic: str) -> float:
        """Seconds of stream kept: N messages at the mean rate stand for N sample periods."""
        count = self.messages[topic]
        return self.span_s(topic) * count / (count - 1) if count > 1 else 0.0


def recover(broken: Path, out: Path) -> RecoveryReport:
    """Copy every complete record of ``broken`` into a new, valid recording ``out``.

    Raises:
        RecordingError: ``broken`` is not an MCAP file at all, or ``out`` is ``broken``.
    """
    if broken.resolve() == out.resolve():
        raise RecordingError(f"{out}: write the recovered file somewhere else than the input")
    try:
        source = broken.open("rb")
    except OSError as err:
        raise RecordingError(f"{broken}: cannot open ({err.strerror})") from err
    with source:
        if source.read(len(MCAP0_MAGIC)) != MCAP0_MAGIC:
            raise RecordingError(
                f"{broken}: not an MCAP file (wrong magic bytes); nothing to recover"
            )
    report = RecoveryReport()
    with broken.open("rb") as source, out.open("wb") as sink:
        writer = Writer(sink, chunk_size=DEFAULT_CHUNK_BYTES, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library=f"lbds {lbds_version()} (recovered)")
        schemas: dict[int, int] = {}
        channels: dict[int, int] = {}
        topics: dict[int, str] = {}
        records = StreamReader(source, validate_crcs=True).records
        try:
            for record in records:
                if isinstance(record, Schema):
                    if record.id not in schemas:
                        schemas[record.id] = writer.register_schema(
                            record.name, record.encoding, record.data
                        )
                elif isinstance(record, Channel):
                    if record.id not in channels:
                        channels[record.id] = writer.register_channel(
                            record.topic,
                            record.message_encoding,
                            schemas.get(record.schema_id, 0),
                            record.metadata,
                        )
                        topics[record.id] = record.topic
                elif isinstance(record, Message) and record.channel_id in channels:
                    writer.add_message(
                        channels[record.channel_id],
                        record.log_time,
                        record.data,
                        record.publish_time,
                        record.sequence,
                    )
                    topic = topics[record.channel_id]
                    report.messages[topic] = report.messages.get(topic, 0) + 1
                    report.first_ns.setdefault(topic, record.log_time)
                    report.last_ns[topic] = max(report.last_ns.get(topic, 0), record.log_time)
                elif isinstance(record, Metadata):
                    writer.add_metadata(record.name, record.metadata)
                    report.metadata += 1
        except Exception as err:
            if not schemas and not channels and not report.messages:
                out.unlink(missing_ok=True)
                raise RecordingError(
                    f"{broken}: nothing recoverable (not an MCAP recording: {err})"
                ) from err
            detail = str(err) or "a record cut off"
            report.stopped_at = f"byte {source.tell()} of {broken.stat().st_size} ({detail})"
            log.info("%s: readable part ends here: %s", broken, report.stopped_at)
        writer.finish()
    return report
