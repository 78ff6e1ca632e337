"""``lbds recover`` keeps every intact chunk of a truncated or damaged recording.

Expected counts come from mcap's own reader (chunk by chunk, CRC checked), never from the code
under test; results are read back with rosbags and with :class:`Recording`.
"""

import errno
import hashlib
import os
import random
import subprocess
import sys
import tempfile
from collections import Counter
from dataclasses import dataclass
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk
from mcap.writer import Writer
from rosbags.highlevel import AnyReader

from lbds.acquire import messages as msgs
from lbds.schemas.errors import OutputError, RecordingError
from lbds.schemas.recording import recover as recover_module
from lbds.schemas.recording import scan as mcap_scan
from lbds.schemas.recording.reader import Recording, describe
from lbds.schemas.recording.records import ChunkRecords, read_summary
from lbds.schemas.recording.recover import recover
from lbds.schemas.recording.writer import RecordingWriter
from lbds.schemas.topics import FOG, IMU

LBDS = str(Path(sys.executable).with_name("lbds"))

MessageKey = tuple[str, int, int, int, bytes]  # topic, log time, publish time, sequence, data


@dataclass(frozen=True)
class ChunkFacts:
    """One chunk of an intact recording, as mcap's own reader sees it."""

    start: int
    end: int
    messages: list[MessageKey]

    @property
    def counts(self) -> dict[str, int]:
        return dict(Counter(key[0] for key in self.messages))


def _chunks(path: Path) -> list[ChunkFacts]:
    with path.open("rb") as file:
        summary = make_reader(file).get_summary()
        assert summary is not None
        out = []
        for index in sorted(summary.chunk_indexes, key=lambda i: i.chunk_start_offset):
            file.seek(index.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(file))
            keys = [
                (
                    summary.channels[r.channel_id].topic,
                    r.log_time,
                    r.publish_time,
                    r.sequence,
                    r.data,
                )
                for r in breakup_chunk(chunk, validate_crc=True)
                if isinstance(r, Message)
            ]
            start = index.chunk_start_offset
            out.append(ChunkFacts(start, start + index.chunk_length, keys))
    return out


def _summary_start(data: bytes) -> int:
    return int.from_bytes(data[-8 - 20 : -8 - 12], "little")  # the footer's summary_start


def _messages(path: Path) -> list[MessageKey]:
    with path.open("rb") as file:
        return [
            (channel.topic, m.log_time, m.publish_time, m.sequence, m.data)
            for _schema, channel, m in make_reader(file).iter_messages(log_time_order=False)
        ]


def _overwrite(data: bytes, start: int, size: int, *, seed: int, fill: str = "random") -> bytes:
    garbage = {
        "random": random.Random(seed).randbytes(size),
        "zeros": bytes(size),
        "ones": b"\xff" * size,
    }[fill]
    out = bytearray(data)
    out[start : start + size] = garbage[: len(out) - start]
    return bytes(out)


def _sum(chunks: list[ChunkFacts]) -> dict[str, int]:
    total: Counter[str] = Counter()
    for chunk in chunks:
        total.update(chunk.counts)
    return dict(total)


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _check_readable(fixed: Path, expected: dict[str, int], original: Path) -> None:
    """rosbags and Recording both open ``fixed`` and count ``expected`` messages per topic."""
    with AnyReader([fixed]) as reader:
        counts: Counter[str] = Counter()
        for connection, _t, _raw in reader.messages():
            counts[connection.topic] += 1
    wanted = {t: n for t, n in expected.items() if n}
    assert {t: n for t, n in counts.items() if n} == wanted
    with Recording(fixed) as recovered, Recording(original) as whole:
        assert {
            n: t.message_count for n, t in recovered.topics.items() if t.message_count
        } == wanted
        assert {n: t.size for n, t in recovered.log_times().items() if t.size} == wanted
        assert recovered.metadata() == whole.metadata()


# --- a file cut off at the end ---------------------------------------------------------------


def test_recover_keeps_the_complete_chunks_of_a_cut_file(robot_run, tmp_path: Path) -> None:
    data = robot_run.recording.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    fixed = tmp_path / "fixed.mcap"
    report = recover(cut, fixed)
    with Recording(robot_run.recording) as whole, Recording(fixed) as recovered:
        original = {name: t.message_count for name, t in whole.topics.items()}
        kept = {name: t.message_count for name, t in recovered.topics.items()}
        assert recovered.metadata() == whole.metadata()
    assert kept == report.messages
    for topic, count in original.items():
        if topic != "/diagnostics":
            assert 0.4 * count < kept[topic] < 0.75 * count, topic
    complete = [c for c in _chunks(robot_run.recording) if c.end <= len(data) * 0.6]
    assert kept == _sum(complete)  # every complete chunk, nothing of the cut one
    assert report.stopped_at.startswith(f"byte {report.damaged[-1].start} of {len(data) * 6 // 10}")
    assert report.damaged[-1].end == int(len(data) * 0.6) and report.summary == "missing"
    with AnyReader([fixed]) as reader:  # an independent reader accepts the result
        assert sum(c.msgcount for c in reader.connections) == sum(kept.values())


def test_recover_cli_and_its_errors(robot_run, tmp_path: Path) -> None:
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(robot_run.recording.read_bytes()[:9_000_000])
    result = subprocess.run(
        [LBDS, "recover", str(cut), "--out", str(tmp_path / "ok.mcap")],
        capture_output=True,
        text=True,
    )
    assert result.returncode == 0 and "recovered" in result.stdout
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"hello world" * 10)
    with pytest.raises(RecordingError, match="not an MCAP file"):
        recover(junk, tmp_path / "x.mcap")
    with pytest.raises(OutputError, match="that is the input"):
        recover(cut, cut)
    assert not (tmp_path / "x.mcap").exists()


# --- damage in the middle ----------------------------------------------------------------------


@pytest.mark.parametrize("which", ["middle", "first"])
def test_random_bytes_in_one_chunk_lose_that_chunk_only(
    robot_run, tmp_path: Path, which: str
) -> None:
    data = robot_run.recording.read_bytes()
    chunks = _chunks(robot_run.recording)
    k = len(chunks) // 2 if which == "middle" else 0  # the first chunk defines the channels
    hit = chunks[k]
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(_overwrite(data, (hit.start + hit.end) // 2, 5000, seed=k))
    fixed = tmp_path / "fixed.mcap"

    report = recover(broken, fixed)

    expected = _sum(chunks[:k] + chunks[k + 1 :])
    assert {t: n for t, n in report.messages.items() if n} == expected
    assert _messages(fixed) == [key for c in chunks if c is not hit for key in c.messages]
    [damage] = report.damaged
    assert (damage.start, damage.end) == (hit.start, hit.end)
    assert damage.lost == hit.counts and damage.exact
    assert "does not decompress" in damage.reason or "CRC" in damage.reason
    assert f"bytes {hit.start}-{hit.end}" in report.text()
    assert report.stopped_at == "end of file" and report.summary == "intact"
    assert report.chunks == len(chunks) - 1 and not report.unnamed
    _check_readable(fixed, expected, robot_run.recording)


@pytest.mark.parametrize("summary", ["intact", "destroyed"])
def test_damage_over_a_chunk_header_resynchronises(robot_run, tmp_path: Path, summary: str) -> None:
    data = robot_run.recording.read_bytes()
    chunks = _chunks(robot_run.recording)
    k = len(chunks) // 3
    hit = chunks[k]
    # from inside the previous chunk's message indexes over the opcode and length of this chunk
    broken_bytes = _overwrite(data, hit.start - 50, 5000, seed=7)
    if summary == "destroyed":  # summary section, footer and end magic
        start = _summary_start(data)
        broken_bytes = _overwrite(broken_bytes, start, len(data) - start, seed=8)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(broken_bytes)
    fixed = tmp_path / "fixed.mcap"

    report = recover(broken, fixed)

    expected = _sum(chunks[:k] + chunks[k + 1 :])
    assert {t: n for t, n in report.messages.items() if n} == expected
    assert _messages(fixed) == [key for c in chunks if c is not hit for key in c.messages]
    [damage] = report.damaged
    # (message index entries are free numbers: garbage there shows only where a header is hit)
    assert chunks[k - 1].end <= damage.start <= hit.start
    assert damage.end == hit.end  # resumed at this chunk's message indexes
    assert "record length" in damage.reason
    assert damage.lost == hit.counts
    if summary == "intact":
        assert damage.exact and report.summary == "intact"
    else:  # counted from the message indexes found after the range: a lower bound
        assert not damage.exact and "(at least)" in damage.line()
        assert report.summary == "missing"
    assert report.stopped_at == "end of file"
    _check_readable(fixed, expected, robot_run.recording)


def test_scan_on_bytes_alone_zeroed_chunk_and_cut_file() -> None:
    """The scan needs no file: a chunk of zeros is one damaged range, a cut is another."""
    data = _small_recording_bytes()
    chunks = _chunks_of_bytes(data)
    a, b = chunks[5]
    broken = data[:a] + bytes(b - a) + data[b:]
    cut = broken[: chunks[-3][0] + 100]
    items = list(mcap_scan.scan(cut, None))
    damages = [i for i in items if isinstance(i, mcap_scan.Damage)]
    assert [(d.start, d.end) for d in damages] == [(a, b), (chunks[-3][0], len(cut))]
    assert damages[1].reason.startswith("record cut off at the end of the file")
    kept = [i for i in items if isinstance(i, ChunkRecords)]
    assert len(kept) == len(chunks) - 1 - 3


@pytest.mark.parametrize("opcode", [0x00, 0x05, 0x07, 0x0C, 0x0F, 0xD7])
@pytest.mark.parametrize("with_summary", [True, False])
def test_chunk_with_a_damaged_opcode_byte_is_kept(opcode: int, with_summary: bool) -> None:
    data = _small_recording_bytes()
    chunks = _chunks_of_bytes(data)
    a, _ = chunks[5]
    broken = data[:a] + bytes([opcode]) + data[a + 1 :]
    items = list(mcap_scan.scan(broken, read_summary(broken) if with_summary else None))
    assert sum(isinstance(i, ChunkRecords) for i in items) == len(chunks)
    [damage] = [i for i in items if isinstance(i, mcap_scan.Damage)]
    assert (damage.start, damage.end, damage.lost, damage.exact) == (a, a + 1, {}, True)


def test_unchunked_file_keeps_the_messages_after_the_damage(tmp_path: Path) -> None:
    """Messages outside chunks (not how lbds writes, but valid MCAP) resynchronise too."""
    path = tmp_path / "loose.mcap"
    with path.open("wb") as file:
        writer = Writer(file, use_chunking=False)
        writer.start(profile="ros2", library="test")
        schema = writer.register_schema("a/B", "ros2msg", b"")
        channel = writer.register_channel("/x", "cdr", schema)
        for i in range(300):
            writer.add_message(channel, 1000 + i, bytes(40) + i.to_bytes(4, "little"), 1000 + i, i)
            if i == 150:
                writer.add_attachment(5, 6, "calib.yaml", "text/yaml", b"k: v\n" * 50)
        writer.finish()
    data = path.read_bytes()
    where = data.index(b"calib.yaml") + 100  # inside the attachment and the messages after it
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(_overwrite(data, where, 300, seed=4))
    report = recover(broken, tmp_path / "fixed.mcap")
    kept = _messages(tmp_path / "fixed.mcap")
    assert [k[3] for k in kept] == [i for i in range(300) if i not in (151, 152)]
    [damage] = report.damaged
    assert "attachment 'calib.yaml' CRC mismatch" in damage.reason
    assert damage.lost == {"/x": 2} and damage.exact  # from the summary's statistics
    assert report.attachments == 0 and report.messages == {"/x": 298}


# --- hypothesis: any overwritten range keeps every untouched chunk -----------------------------


def _write_small(path: Path) -> None:
    with RecordingWriter(path, chunk_bytes=5000) as writer:
        writer.add_metadata("lbds.run", {"scenario": "test", "seed": 1})
        for i in range(1000):
            ns = 1_000_000_000 + i * 1_666_667
            angle = [i * 1e-7, -i * 1e-7, 2e-7 * i]
            sample = msgs.fog_sample(
                host_ns=ns,
                counter=i & 0xFFFF,
                counter_unwrapped=i,
                angle_counts=[i, -i, 2 * i],
                angle_rad=angle,
            )
            writer.write(FOG, sample, log_time_ns=ns, sequence=i)
            if i % 3 == 0:
                imu = msgs.gx1_raw_sample(
                    host_ns=ns + 5,
                    timer_ticks=i,
                    timer_ticks_unwrapped=i,
                    mag_counts=[1, 2, 3],
                    accel_counts=[4, 5, 6],
                    gyro_counts=[7, 8, i],
                    magnetic_field_gauss=[0.1, 0.2, 0.3],
                    acceleration_g=[0.0, 0.0, 1.0],
                    angular_velocity_rad_s=[0.01, 0.02, 0.03],
                )
                writer.write(IMU, imu, log_time_ns=ns + 5, sequence=i // 3)


_SMALL: dict[str, bytes] = {}


def _small_recording_bytes() -> bytes:
    if "data" not in _SMALL:
        with tempfile.TemporaryDirectory() as folder:
            path = Path(folder) / "small.mcap"
            _write_small(path)
            _SMALL["data"] = path.read_bytes()
    return _SMALL["data"]


def _chunks_of_bytes(data: bytes) -> list[tuple[int, int]]:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "small.mcap"
        path.write_bytes(data)
        return [(c.start, c.end) for c in _chunks(path)]


@pytest.fixture(scope="module")
def small_recording(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[ChunkFacts]]:
    path = tmp_path_factory.mktemp("small") / "small.mcap"
    path.write_bytes(_small_recording_bytes())
    chunks = _chunks(path)
    assert 30 <= len(chunks) <= 50
    return path, chunks


@settings(max_examples=40, deadline=None)
@given(
    where=st.floats(0.0, 1.0),
    size=st.integers(1, 12_000),
    seed=st.integers(0, 2**32 - 1),
    fill=st.sampled_from(["random", "random", "zeros", "ones"]),
)
def test_any_overwritten_range_keeps_every_untouched_chunk(
    small_recording: tuple[Path, list[ChunkFacts]], where: float, size: int, seed: int, fill: str
) -> None:
    path, chunks = small_recording
    data = path.read_bytes()
    start = min(int(where * len(data)), len(data) - 1)
    end = min(start + size, len(data))
    untouched = [c for c in chunks if c.end <= start or c.start >= end]
    with tempfile.TemporaryDirectory() as folder:
        broken, fixed = Path(folder) / "broken.mcap", Path(folder) / "fixed.mcap"
        broken.write_bytes(_overwrite(data, start, end - start, seed=seed, fill=fill))
        try:
            report = recover(broken, fixed)
        except RecordingError:  # "nothing recoverable", "not an MCAP file"
            assert not untouched
            return
        kept = Counter(_messages(fixed))
    wanted = Counter(key for c in untouched for key in c.messages)
    assert not wanted - kept, "an untouched chunk lost messages"
    assert not kept - Counter(key for c in chunks for key in c.messages), "a message is wrong"
    assert sum(kept.values()) == sum(report.messages.values())
    for damage in report.damaged:  # every range is reported where the bytes were overwritten
        assert damage.start < end and start < damage.end
    missing = Counter(key[0] for c in chunks for key in c.messages)
    missing.subtract(key[0] for key in kept.elements())
    lost = Counter(report.lost())
    if not report.unnamed and all(d.exact for d in report.damaged):
        assert +missing == lost  # exact counts add up to what the file lost
    else:
        assert not lost - missing  # lower bounds never exceed it


# --- readers name `lbds recover` -----------------------------------------------------------------


def _damaged_copy(robot_run, tmp_path: Path) -> tuple[Path, ChunkFacts]:
    data = robot_run.recording.read_bytes()
    chunks = _chunks(robot_run.recording)
    hit = chunks[len(chunks) // 2]
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(_overwrite(data, (hit.start + hit.end) // 2, 5000, seed=3))
    return damaged, hit


def test_readers_report_a_damaged_chunk_in_one_line(robot_run, tmp_path: Path) -> None:
    damaged, hit = _damaged_copy(robot_run, tmp_path)
    with Recording(damaged) as recording:
        with pytest.raises(RecordingError, match="lbds recover") as caught:
            for _ in recording.messages(["/fog"]):
                pass
        assert f"damaged chunk at byte {hit.start}" in str(caught.value)
        with pytest.raises(RecordingError, match=f"damaged chunk at byte {hit.start}"):
            describe(recording)
    result = subprocess.run([LBDS, "info", str(damaged)], capture_output=True, text=True)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("lbds: error:"), result.stderr
    assert "lbds recover" in lines[0] and str(hit.start) in lines[0]


def test_viewer_frames_report_a_damaged_chunk(robot_run, tmp_path: Path) -> None:
    from lbds.tools.viewer.recording_source import RecordingSource

    data = robot_run.recording.read_bytes()
    chunks = _chunks(robot_run.recording)
    hit = chunks[len(chunks) // 2]
    path = tmp_path / "run.mcap"
    path.write_bytes(data)
    source = RecordingSource(path)
    try:
        times = [key[1] for key in hit.messages if key[0] == "/camera/image_raw"]
        index = int(list(source._image_times).index(times[0]))
        with path.open("r+b") as file:  # damaged after indexing, before the frame is decoded
            file.seek((hit.start + hit.end) // 2)
            file.write(random.Random(5).randbytes(5000))
        with pytest.raises(
            RecordingError, match=f"damaged chunk at byte {hit.start}.*lbds recover"
        ):
            source.image("", index, "blurred")
    finally:
        source.close()


# --- the output never harms the input ------------------------------------------------------------


@pytest.mark.parametrize("link", ["hard", "symbolic"])
def test_an_output_that_is_the_input_is_refused(
    small_recording: tuple[Path, list[ChunkFacts]], tmp_path: Path, link: str
) -> None:
    source, _ = small_recording
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(source.read_bytes()[:-5000])
    alias = tmp_path / "alias.mcap"
    if link == "hard":
        os.link(broken, alias)
    else:
        alias.symlink_to(broken)
    before = _sha256(broken)
    with pytest.raises(OutputError, match="that is the input"):
        recover(broken, alias)
    result = subprocess.run(
        [LBDS, "recover", str(broken), "--out", str(alias)], capture_output=True, text=True
    )
    assert result.returncode == 1
    assert result.stderr.startswith("lbds: error:") and "input" in result.stderr
    assert _sha256(broken) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["alias.mcap", "broken.mcap"]


def test_a_full_disk_leaves_no_half_file(
    small_recording: tuple[Path, list[ChunkFacts]], tmp_path: Path, monkeypatch
) -> None:
    source, _ = small_recording
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(source.read_bytes()[:-5000])
    out = tmp_path / "fixed.mcap"
    out.write_bytes(b"an older output")
    before = _sha256(broken)
    written = {"bytes": 0}
    write = recover_module.SyncedSink.write

    def full_after_a_while(self: object, data: bytes) -> int:
        if written["bytes"] + len(data) > 20_000:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        written["bytes"] += len(data)
        return write(self, data)  # type: ignore[arg-type]

    monkeypatch.setattr(recover_module.SyncedSink, "write", full_after_a_while)
    with pytest.raises(OutputError, match="no space left on"):
        recover(broken, out)
    assert written["bytes"] > 0  # the temporary file had been written to
    assert sorted(p.name for p in tmp_path.iterdir()) == ["broken.mcap", "fixed.mcap"]
    assert out.read_bytes() == b"an older output"
    assert _sha256(broken) == before
