"""Replugged devices: a serial adapter that vanishes and comes back at the same path mid-recording
is reopened within a second, its gap booked in ``/diagnostics``, and no other stream stops."""

import os
import threading
from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from lbds.acquire.emulate import Emulation, start_emulation
from lbds.acquire.recorder import Recorder
from lbds.acquire.serial_emulators import FogEmulator
from lbds.acquire.virtual_rig.clocks import Latency, draw_clock
from lbds.acquire.virtual_rig.motion import WalkingRobot
from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.sensors import simulate_fog

DOWN_S = 0.3


@pytest.fixture
def emulation(tmp_path: Path):
    running = start_emulation(
        scenario("sensorhex-08", duration_s=5.0), seed=7, natnet_ports=(0, 0), links=tmp_path
    )
    yield running
    running.stop()


def _log_times(path: Path) -> dict[str, np.ndarray]:
    times: dict[str, list[int]] = {}
    with AnyReader([path]) as reader:
        for connection, log_time, _ in reader.messages():
            times.setdefault(connection.topic, []).append(log_time)
    return {topic: np.asarray(t, dtype=np.int64) for topic, t in times.items()}


def _fog_diagnostics(path: Path) -> list[dict[str, str]]:
    with AnyReader([path]) as reader:
        arrays = [
            reader.deserialize(raw, c.msgtype)
            for c, _, raw in reader.messages()
            if c.topic == "/diagnostics"
        ]
    return [
        {v.key: v.value for v in s.values}
        for array in arrays
        for s in array.status
        if s.name == "lbds/fog"
    ]


def test_the_emulator_replugs_behind_its_link(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    clock = draw_clock(rng, device_time_at_origin_s=1.0, drift_ppm=0)
    samples = simulate_fog(WalkingRobot(0.2, 1.0, seed=5), clock, Latency(min_s=0.002, jitter_s=1e-4), rng)
    link = tmp_path / "fog"
    with FogEmulator(samples, link=str(link), start_on_open=False) as fog:
        assert os.readlink(link) == fog.path
        port = open(link, "rb", buffering=0)  # noqa: SIM115 (held across the replug)
        fog.replug(down_s=0.05)
        try:  # the old port is gone: hung up (the kernel may reuse its number for the new one)
            assert port.read(1) == b""
        except OSError:
            pass
        port.close()
        assert os.readlink(link) == fog.path and os.path.exists(fog.path) and fog.replugs == 1
    assert not link.exists()
    assert fog.unplugged > 0  # its clock ran on while it was out


def test_a_replugged_fog_is_back_within_a_second_and_the_others_never_stop(
    emulation: Emulation, tmp_path: Path
) -> None:
    out = tmp_path / "replugged.mcap"
    recorder = Recorder(emulation.rig, out, duration_s=4.0)
    assert emulation.rig.devices["fog"]["port"] == str(tmp_path / "fog")
    threading.Timer(1.5, emulation.fog.replug, kwargs={"down_s": DOWN_S}).start()
    final = {s.name: s for s in recorder.run()}
    assert emulation.fog.replugs == 1 and emulation.fog.unplugged > 0.9 * DOWN_S * 600

    times = _log_times(out)
    fog_gaps = np.diff(times["/fog"]) / 1e9
    gap = float(fog_gaps.max())
    outage = times["/fog"][np.argmax(fog_gaps)], times["/fog"][np.argmax(fog_gaps) + 1]
    # the FOG came back within a second of its port reappearing
    assert DOWN_S <= gap <= DOWN_S + 1.0, gap
    assert np.sum(fog_gaps > DOWN_S / 2) == 1  # one outage
    assert final["fog"].reopened == 1 and final["fog"].state == "closed"
    # its missing frames are counted as sequence gaps: none unaccounted for
    assert final["fog"].device_lost >= emulation.fog.unplugged
    with AnyReader([out]) as reader:
        counters = [
            reader.deserialize(raw, c.msgtype).counter
            for c, _, raw in reader.messages()
            if c.topic == "/fog"
        ]
    unwrapped = np.unwrap(np.asarray(counters, dtype=float), period=65536)
    assert unwrapped[-1] - unwrapped[0] + 1 == len(counters) + final["fog"].device_lost
    diagnostics = _fog_diagnostics(out)
    assert int(diagnostics[-1]["reopened"]) == 1
    assert int(diagnostics[-1]["device_lost"]) == final["fog"].device_lost

    # the IMU and the mocap recorded on through the FOG's outage, every sample
    for topic in ("/imu/raw", "/mocap/frame"):
        rate_hz = (len(times[topic]) - 1) / ((times[topic][-1] - times[topic][0]) / 1e9)
        during = np.count_nonzero((times[topic] > outage[0]) & (times[topic] < outage[1]))
        assert during > 0.8 * rate_hz * gap, (topic, during, rate_hz)
    assert final["imu"].device_lost == 0 and final["imu"].reopened == 0
    assert final["mocap"].reopened == 0
    assert final["mocap"].device_lost <= emulation.mocap.dropped
    assert all(s.recorder_dropped == 0 for s in final.values())
