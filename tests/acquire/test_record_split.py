"""A long session in parts (issue 14, item 3): rollover, seams, the free-space guard."""

import json
import shutil
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from lbds.acquire.emulate import Emulation, start_emulation
from lbds.acquire.recorder import Recorder
from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.schemas.errors import OutputError
from lbds.schemas.recording.reader import Recording


@pytest.fixture
def emulation():
    running = start_emulation(scenario("sensorhex-08", duration_s=7.0), seed=7, natnet_ports=(0, 0))
    yield running
    running.stop()


def _stop_when_streams_end(emulation: Emulation, recorder: Recorder) -> None:
    def watch() -> None:
        deadline = time.monotonic() + 60
        while not emulation.finished and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.5)
        recorder.stop()

    threading.Thread(target=watch, daemon=True).start()


def test_a_part_recording_loses_nothing_at_its_seams(emulation: Emulation, tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    recorder = Recorder(emulation.rig, out, split_duration_s=1.0)
    _stop_when_streams_end(emulation, recorder)
    final = {s.name: s for s in recorder.run()}
    manifest = tmp_path / "run.parts.json"
    assert recorder.written == manifest and not out.exists()
    document = json.loads(manifest.read_text())
    parts = [tmp_path / p["file"] for p in document["parts"]]
    assert document["complete"] and len(parts) >= 2  # 4 to 6 unless devices open late
    assert [p.name for p in parts] == [f"run_{i:04d}.mcap" for i in range(len(parts))]
    sent = emulation.counts()
    whole: dict[str, list[tuple[int, int]]] = {}
    for part, entry in zip(parts, document["parts"], strict=True):
        with Recording(part) as alone:  # every part is a recording of its own
            meta = alone.metadata()
            assert {"lbds.run", "lbds.rig", "lbds.part"} <= set(meta)
            assert entry["messages"] == sum(t.message_count for t in alone.topics.values())
            assert (entry["start_ns"], entry["end_ns"]) == (alone.start_ns, alone.end_ns)
            for item in alone.messages(["/fog", "/imu/raw", "/camera/image_raw"]):
                whole.setdefault(item.topic, []).append((item.log_time_ns, item.sequence))
    # What the FOG sent is recorded or booked lost by its counter (an emulator starved for a
    # second on a loaded machine goes silent, and is reopened); the recorder itself loses nothing
    fog_lost = final["fog"].device_lost
    with Recording(manifest) as joined:
        assert joined.parts == parts
        assert joined.topics["/fog"].message_count + fog_lost == sent["fog"]["sent"]
        assert joined.topics["/camera/image_raw"].message_count == sent["camera"]["sent"]
        t = [item.log_time_ns for item in joined.messages()]
        assert t == sorted(t)
        images = [m.sequence for m in joined.messages(["/camera/image_raw"])]
        infos = [m.sequence for m in joined.messages(["/camera/frame_info"])]
    assert images == infos  # no frame's image and info split apart, none lost
    lost = {"/fog": fog_lost, "/imu/raw": final["imu"].device_lost, "/camera/image_raw": 0}
    for topic, device in (("/fog", "fog"), ("/imu/raw", "imu"), ("/camera/image_raw", "camera")):
        assert len(whole[topic]) + lost[topic] == sent[device]["sent"], topic  # none twice
    # The FOG's sample counter in the files: every hole in it is one its reader saw on the line
    # (device_lost, 0 on a quiet machine); a sample the writer lost at a seam would be a hole
    # the reader did not see
    counter = np.sort([sequence for _, sequence in whole["/fog"]])
    assert len(set(counter)) == len(counter) and np.sum(np.diff(counter) - 1) == fog_lost
    assert all(s.recorder_dropped == 0 for s in final.values())
    # an image and its frame info in the same part, every time
    for part in parts:
        with Recording(part) as alone:
            img = {m.sequence for m in alone.messages(["/camera/image_raw"])}
            info = {m.sequence for m in alone.messages(["/camera/frame_info"])}
            assert img == info


def test_existing_parts_are_never_replaced(emulation: Emulation, tmp_path: Path) -> None:
    (tmp_path / "run_0000.mcap").write_bytes(b"old")
    with pytest.raises(OutputError, match=r"run_0000\.mcap exists"):
        Recorder(emulation.rig, tmp_path / "run.mcap", split_duration_s=1.0, overwrite=True)


@pytest.mark.parametrize("split", [False, True], ids=["one-file", "parts"])
def test_the_free_space_guard_ends_the_recording_cleanly(
    emulation: Emulation, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, split: bool
) -> None:
    real = shutil.disk_usage
    began = time.monotonic()

    def shrinking(path: str) -> object:  # the disk "fills up" 2.5 s into the recording
        usage = real(path)
        free = usage.free if time.monotonic() - began < 2.5 else 50_000_000
        return type(usage)(usage.total, usage.used, free)

    monkeypatch.setattr(shutil, "disk_usage", shrinking)
    out = tmp_path / "run.mcap"
    recorder = Recorder(emulation.rig, out, split_duration_s=1.0 if split else None)
    _stop_when_streams_end(emulation, recorder)
    with pytest.raises(OutputError, match=r"50 MB free on .*under the 100 MB guard.*finalised"):
        recorder.run()
    handle = tmp_path / "run.parts.json" if split else out
    with Recording(handle) as kept:  # finalised: opens without recover
        assert 0 < kept.topics["/fog"].message_count < emulation.counts()["fog"]["sent"]
