"""Chunk compression: each codec written, read back by rosbags; zstd at the level asked."""

from pathlib import Path

import mcap.writer
import pytest
import zstandard
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader

from lbds.acquire import messages
from lbds.schemas import topics
from lbds.schemas.errors import ConfigError
from lbds.schemas.recording.compression import ChunkCompression
from lbds.schemas.recording.writer import RecordingWriter

N = 3000


def write(path: Path, compression: ChunkCompression) -> None:
    with RecordingWriter(path, chunk_bytes=64 * 1024, compression=compression) as writer:
        for i in range(N):
            host = 10**18 + i * 1_666_667
            sample = messages.fog_sample(
                host_ns=host,
                counter=i % 65536,
                counter_unwrapped=i,
                angle_counts=[i, -i, 7],
                angle_rad=[i * 1e-7, 0.0, 1.0],
            )
            writer.write(topics.FOG, sample, log_time_ns=host, sequence=i)


def chunk_codecs(path: Path) -> set[str]:
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return {index.compression for index in summary.chunk_indexes}


@pytest.mark.parametrize(
    ("text", "codec"), [("zstd", "zstd"), ("zstd:19", "zstd"), ("lz4", "lz4"), ("none", "")]
)
def test_each_compression_is_in_the_chunks_and_reads_back(
    tmp_path: Path, text: str, codec: str
) -> None:
    path = tmp_path / "c.mcap"
    write(path, ChunkCompression.parse(text))
    assert chunk_codecs(path) == {codec}
    with AnyReader([path]) as reader:
        counters = [reader.deserialize(raw, c.msgtype).counter_unwrapped
                    for c, _, raw in reader.messages()]  # fmt: skip
    assert counters == list(range(N))


def test_the_zstd_level_is_the_one_asked(tmp_path: Path) -> None:
    sizes = {}
    for level in (1, 19):
        write(tmp_path / f"{level}.mcap", ChunkCompression("zstd", level))
        sizes[level] = (tmp_path / f"{level}.mcap").stat().st_size
    assert sizes[19] < sizes[1]


def test_other_mcap_writers_keep_mcap_s_own_level() -> None:
    """Only lbds's writer changes the level: outside it, mcap's writer compresses at level 3."""
    data = bytes(range(256)) * 4000 + b"lbds" * 1000
    assert mcap.writer.zstandard.compress(data) == zstandard.compress(data, level=3)  # type: ignore[attr-defined]


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("gzip", "give zstd, zstd:LEVEL"),
        ("zstd:0", "the zstd level is 1"),
        ("zstd:23", "the zstd level is 1"),
        ("lz4:3", "only zstd takes a level"),
        ("zstd:x", "give zstd, zstd:LEVEL"),
    ],
)
def test_a_wrong_compression_is_one_line_naming_it(text: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        ChunkCompression.parse(text)
