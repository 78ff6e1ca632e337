"""``lbds recover`` keeps every complete chunk of a truncated recording."""

import subprocess
import sys
from pathlib import Path

import pytest
from rosbags.highlevel import AnyReader

from lbds.acquire.recover import recover
from lbds.dataset.recording import Recording
from lbds.schemas.errors import RecordingError

LBDS = str(Path(sys.executable).with_name("lbds"))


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
    with pytest.raises(RecordingError, match="somewhere else"):
        recover(cut, cut)
