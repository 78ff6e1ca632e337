"""The recording writer, read back by lbds's reader and by an independent one (rosbags)."""

import json
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from lbds.acquire import messages
from lbds.schemas import topics
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.writer import RecordingWriter


def _write(path: Path, n: int = 50, *, chunk_bytes: int = 4096) -> None:
    with RecordingWriter(path, chunk_bytes=chunk_bytes) as writer:
        writer.add_metadata(topics.META_RUN, {"time_origin_ns": 10**18, "note": ["a", 1.5]})
        for i in range(n):
            host = 10**18 + i * 1_666_667
            writer.write(
                topics.FOG,
                messages.fog_sample(host_ns=host, counter=i % 65536, counter_unwrapped=i,
                                    angle_counts=[i, -i, 2 * i], angle_rad=[i * 1e-7, 0.0, 0.0]),
                log_time_ns=host, publish_time_ns=host - 2_000_000, sequence=i,
            )  # fmt: skip


def test_what_is_written_reads_back_with_both_stamps(tmp_path: Path) -> None:
    path = tmp_path / "w.mcap"
    _write(path)
    with Recording(path) as rec:
        assert rec.topics[topics.FOG.name].message_count == 50
        assert rec.metadata()[topics.META_RUN] == {"time_origin_ns": 10**18, "note": ["a", 1.5]}
        items = list(rec.messages([topics.FOG]))
        assert rec.summary.statistics is not None and rec.summary.statistics.chunk_count > 1
    assert [m.sequence for m in items] == list(range(50))
    assert all(m.log_time_ns - m.publish_time_ns == 2_000_000 for m in items)
    np.testing.assert_array_equal([m.message.angle_counts[2] for m in items], 2 * np.arange(50))
    with AnyReader([path]) as reader:  # the schema embedded is enough for an independent reader
        (connection,) = reader.connections
        assert connection.msgtype == "lbds_msgs/msg/FogSample" and connection.msgcount == 50
        first = next(reader.messages())
        assert reader.deserialize(first[2], connection.msgtype).counter_unwrapped == 0


def test_an_error_inside_the_block_is_not_hidden_and_close_is_idempotent(tmp_path: Path) -> None:
    path = tmp_path / "e.mcap"
    with pytest.raises(KeyError, match="boom"), RecordingWriter(path) as writer:
        writer.add_metadata("m", {"k": json.loads("[1, 2]")})
        raise KeyError("boom")
    writer.close()  # a second close does nothing
    with Recording(path) as rec:
        assert rec.metadata() == {"m": {"k": [1, 2]}}
