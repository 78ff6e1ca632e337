"""Emulate + record end to end: every device over its real transport, nothing lost."""

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from lbds.acquire.emulate import Emulation, start_emulation
from lbds.acquire.recorder import Recorder
from lbds.acquire.rig import save_rig
from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.dataset.clock_fit import fit_clock
from lbds.schemas.errors import RecordingError
from lbds.schemas.recording.recover import recover

LBDS = str(Path(sys.executable).with_name("lbds"))


def _counts(path: Path) -> dict[str, list[int]]:
    times: dict[str, list[int]] = {}
    with AnyReader([path]) as reader:
        for connection, log_time, _ in reader.messages():
            times.setdefault(connection.topic, []).append(log_time)
    return times


@pytest.fixture
def emulation():
    running = start_emulation(scenario("sensorhex-08", duration_s=4.0), seed=5, natnet_ports=(0, 0))
    yield running
    running.stop()


def test_every_sample_an_emulator_sent_is_recorded(emulation: Emulation, tmp_path: Path) -> None:
    out = tmp_path / "run.mcap"
    recorder = Recorder(emulation.rig, out)

    def stop_when_streams_end() -> None:
        deadline = time.monotonic() + 60
        while not emulation.finished and time.monotonic() < deadline:
            time.sleep(0.1)
        time.sleep(0.5)
        recorder.stop()

    threading.Thread(target=stop_when_streams_end, daemon=True).start()
    final = {s.name: s for s in recorder.run()}
    sent = emulation.counts()
    times = _counts(out)
    assert len(times["/fog"]) == sent["fog"]["sent"]
    assert len(times["/imu/raw"]) == sent["imu"]["sent"]
    assert len(times["/mocap/frame"]) == sent["mocap"]["sent"]
    assert len(times["/camera/image_raw"]) == sent["camera"]["sent"] > 40
    assert all(s.recorder_dropped == 0 for s in final.values())
    # frames the NatNet server dropped on purpose show up as sequence gaps, nothing else does
    assert 0 < final["mocap"].device_lost <= sent["mocap"]["dropped"]
    assert final["fog"].device_lost == final["imu"].device_lost == 0
    # 600 frames a second as received: the lower envelope of the receive times (a loaded
    # machine delays reads, never hastens them), not a least-squares line through the delays
    fog_s = (np.asarray(times["/fog"]) - times["/fog"][0]) / 1e9
    envelope = fit_clock(np.arange(fog_s.size) / 600.0, fog_s)
    assert abs(envelope.rate - 1) < 0.005, envelope


STREAMS = ("/fog", "/imu/raw", "/mocap/frame", "/camera/image_raw")


def _on_disk(path: Path, scratch: Path) -> dict[str, tuple[int, float]]:
    """Messages and seconds covered per topic in the complete chunks of a growing recording."""
    if not path.exists():
        return {}
    snapshot = scratch / "snapshot.mcap"
    shutil.copyfile(path, snapshot)
    try:
        report = recover(snapshot, scratch / "snapshot-fixed.mcap")
    except RecordingError:  # the header is not written yet
        return {}
    return {
        topic: (count, report.covered_s(topic)) for topic, count in report.messages.items() if count
    }


def _start_recording(rig: Path, out: Path, scratch: Path) -> subprocess.Popen[str]:
    """``lbds record`` once every stream has data on disk (however long a loaded machine takes)."""
    process = subprocess.Popen(
        [LBDS, "record", "--rig", str(rig), "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    scratch.mkdir()
    deadline = time.monotonic() + 90
    while not set(STREAMS) <= set(_on_disk(out, scratch)):
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, f"not every stream on disk: {_on_disk(out, scratch)}"
        time.sleep(0.2)
    return process


@pytest.fixture
def long_emulation():
    """An emulation that outlasts a slow start of the recorder on a loaded machine."""
    running = start_emulation(
        scenario("sensorhex-08", duration_s=60.0), seed=6, natnet_ports=(0, 0)
    )
    yield running
    running.stop()


def test_sigkill_loses_nothing_that_was_on_disk(long_emulation: Emulation, tmp_path: Path) -> None:
    """SIGKILL the recorder 10 s into recording: every message of a complete chunk survives.

    What the kill may cost is the chunk being filled (and what the recorder had not yet
    written): a snapshot of the file taken just before the kill is a lower bound of what
    ``lbds recover`` keeps, stream by stream. Judged by messages, not by wall-clock seconds, so
    a loaded machine (a recorder that lags) does not fail it.
    """
    rig = tmp_path / "rig.yaml"
    save_rig(long_emulation.rig, rig)
    out = tmp_path / "killed.mcap"
    process = _start_recording(rig, out, tmp_path / "scratch")
    try:
        time.sleep(10.0)
        before = _on_disk(out, tmp_path / "scratch")
        os.kill(process.pid, signal.SIGKILL)
        process.communicate(timeout=10)
    finally:
        long_emulation.stop()
    fixed = tmp_path / "fixed.mcap"
    report = recover(out, fixed)
    for topic in STREAMS:
        count, covered_s = before[topic]
        assert report.messages[topic] >= count > 0, (topic, report.messages[topic], count)
        assert report.covered_s(topic) >= covered_s, topic
    times = _counts(fixed)
    assert np.all(np.diff(times["/fog"]) >= 0)
    assert json.dumps(report.messages)


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM], ids=["ctrl-c", "sigterm"])
def test_ctrl_c_and_sigterm_finalise_the_file(
    long_emulation: Emulation, tmp_path: Path, signum: int
) -> None:
    """The signal comes once every stream is recording; the file is complete and nothing lost."""
    rig = tmp_path / "rig.yaml"
    save_rig(long_emulation.rig, rig)
    out = tmp_path / "stopped.mcap"
    process = _start_recording(rig, out, tmp_path / "scratch")
    process.send_signal(signum)
    stdout, stderr = process.communicate(timeout=30)
    assert process.returncode == 0, stderr
    assert "recorder-side losses: 0" in stdout
    with AnyReader([out]) as reader:  # complete: summary and footer written, no recovery needed
        topics = {c.topic for c in reader.connections}
    assert {"/fog", "/imu/raw", "/mocap/frame", "/camera/image_raw", "/diagnostics"} <= topics


def test_a_vanished_device_is_reported_while_the_others_keep_recording(
    emulation: Emulation, tmp_path: Path
) -> None:
    out = tmp_path / "unplugged.mcap"
    recorder = Recorder(emulation.rig, out, duration_s=3.0)

    def unplug_the_fog() -> None:  # once it delivers (its reading process takes a while)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not any(
            r.device.name == "fog" and r.samples for r in recorder.readers
        ):
            time.sleep(0.05)
        time.sleep(0.5)
        emulation.fog.stop()  # the FOG's pty disappears

    threading.Thread(target=unplug_the_fog, daemon=True).start()
    final = {s.name: s for s in recorder.run()}
    assert final["fog"].state == "closed" and final["fog"].reopened >= 1
    assert emulation.rig.devices["fog"]["port"] in final["fog"].last_error
    times = _counts(out)
    fog_end = times["/fog"][-1]
    assert times["/imu/raw"][-1] - fog_end > 1.0e9  # the IMU went on for over a second more
    assert final["imu"].recorder_dropped == final["fog"].recorder_dropped == 0
    with AnyReader([out]) as reader:
        statuses = [
            reader.deserialize(raw, c.msgtype)
            for c, _, raw in reader.messages()
            if c.topic == "/diagnostics"
        ]
    fog_levels = [s.level for array in statuses for s in array.status if s.name == "lbds/fog"]
    assert 1 in fog_levels  # reported as WARN while it was gone
    # the recorder-side losses per device, and where the host's count comes from
    last = {s.name: {kv.key: kv.value for kv in s.values} for s in statuses[-1].status}
    assert last["lbds/mocap"]["host_drops"] == "SO_RXQ_OVFL"
    assert last["lbds/fog"]["host_drops"] == last["lbds/imu"]["host_drops"] == "not exposed"
    for device in ("fog", "imu", "mocap"):
        values = last[f"lbds/{device}"]
        parts = ("queue_dropped", "kernel_dropped", "driver_overruns")
        assert int(values["recorder_dropped"]) == sum(int(values[k]) for k in parts) == 0
