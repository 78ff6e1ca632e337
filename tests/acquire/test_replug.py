"""Replugged devices: a serial adapter that vanishes and comes back at the same path mid-recording
is reopened within a second, its gap booked in ``/diagnostics``, and no other stream stops."""

import contextlib
import os
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from lbds.acquire.emulate import Emulation, start_emulation
from lbds.acquire.recorder import DeviceStatus, Recorder
from lbds.acquire.serial_emulators import FogEmulator
from lbds.acquire.virtual_rig.clocks import Latency, draw_clock
from lbds.acquire.virtual_rig.motion import WalkingRobot
from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.sensors import simulate_fog

DOWN_S = 0.3


@pytest.fixture
def emulation(tmp_path: Path) -> Iterator[Emulation]:
    running = start_emulation(
        scenario("sensorhex-08", duration_s=5.0), seed=7, natnet_ports=(0, 0), links=tmp_path
    )
    yield running
    running.stop()


def _when_recording(recorder: Recorder, device: str, action: Callable[[], None]) -> None:
    """Run ``action`` in a thread once ``device`` has recorded for half a second."""

    def wait_then_act() -> None:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline:
            statuses = {s.name: s for s in recorder.status(since_start=True)}
            if device in statuses and statuses[device].samples > 0:
                break
            time.sleep(0.01)
        time.sleep(0.5)
        action()

    threading.Thread(target=wait_then_act, daemon=True).start()


def _log_times(path: Path) -> dict[str, np.ndarray]:
    times: dict[str, list[int]] = {}
    with AnyReader([path]) as reader:
        for connection, log_time, _ in reader.messages():
            times.setdefault(connection.topic, []).append(log_time)
    return {topic: np.asarray(t, dtype=np.int64) for topic, t in times.items()}


TOPIC = {"fog": "/fog", "imu": "/imu/raw", "mocap": "/mocap/frame"}


def _recorded_on(
    final: dict[str, DeviceStatus],
    times: dict[str, np.ndarray],
    outage: tuple[int, int],
    *devices: str,
    mocap_dropped: int,
) -> None:
    """``devices`` were never reopened, lost nothing but what was dropped on purpose, and
    recorded before and after the outage (host ns)."""
    for name in devices:
        status = final[name]
        assert status.reopened == 0 and status.recorder_dropped == 0, status
        assert status.device_lost <= (mocap_dropped if name == "mocap" else 0), status
        t = times[TOPIC[name]]
        assert t[0] < outage[0] and t[-1] > outage[1] + 0.5e9, name


def _field(path: Path, topic: str, name: str) -> np.ndarray:
    """One field of every message on ``topic``, in log-time order."""
    with AnyReader([path]) as reader:
        return np.array(
            [
                getattr(reader.deserialize(raw, c.msgtype), name)
                for c, _, raw in reader.messages()
                if c.topic == topic
            ]
        )


def _fog_diagnostics(path: Path) -> list[dict[str, str]]:
    with AnyReader([path]) as reader:
        arrays: list[Any] = [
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
    latency = Latency(min_s=0.002, jitter_s=1e-4)
    samples = simulate_fog(WalkingRobot(0.2, 1.0, seed=5), clock, latency, rng)
    link = tmp_path / "fog"
    with FogEmulator(samples, link=str(link), start_on_open=False) as fog:
        assert os.readlink(link) == fog.path
        port = open(link, "rb", buffering=0)  # noqa: SIM115 (held across the replug)
        fog.replug(down_s=0.05)
        with contextlib.suppress(OSError):  # the old port hung up (its number may be reused)
            assert port.read(1) == b""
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
    _when_recording(recorder, "fog", lambda: emulation.fog.replug(down_s=DOWN_S))
    final = {s.name: s for s in recorder.run()}
    assert emulation.fog.replugs == 1 and emulation.fog.unplugged > 0.9 * DOWN_S * 600

    times = _log_times(out)
    counters = _field(out, "/fog", "counter")
    unwrapped = np.unwrap(counters.astype(float), period=65536)
    (hole,) = np.flatnonzero(np.diff(unwrapped) > 1)  # one outage (the emulator loses nothing)
    outage = times["/fog"][hole], times["/fog"][hole + 1]
    gap = (outage[1] - outage[0]) / 1e9
    # the FOG came back within a second of its port reappearing
    assert DOWN_S <= gap <= DOWN_S + 1.0, gap
    assert final["fog"].reopened == 1 and final["fog"].state == "closed"
    # its missing frames are counted as sequence gaps: none unaccounted for
    assert final["fog"].device_lost >= emulation.fog.unplugged
    assert unwrapped[-1] - unwrapped[0] + 1 == len(counters) + final["fog"].device_lost
    diagnostics = _fog_diagnostics(out)
    assert int(diagnostics[-1]["reopened"]) == 1
    assert int(diagnostics[-1]["device_lost"]) == final["fog"].device_lost

    # the IMU and the mocap recorded on through the FOG's outage, every sample (their timing on
    # a loaded machine is the scheduler's: no count of samples inside the outage is asserted)
    _recorded_on(final, times, outage, "imu", "mocap", mocap_dropped=emulation.mocap.dropped)


def test_a_restarted_natnet_server_streams_to_the_recorder_again_within_a_second(
    emulation: Emulation, tmp_path: Path
) -> None:
    out = tmp_path / "motive-restarted.mcap"
    recorder = Recorder(emulation.rig, out, duration_s=4.0)
    _when_recording(recorder, "mocap", lambda: emulation.mocap.restart(down_s=DOWN_S))
    final = {s.name: s for s in recorder.run()}
    assert emulation.mocap.restarts == 1 and emulation.mocap.unheard > 0

    times = _log_times(out)["/mocap/frame"]
    numbers = _field(out, "/mocap/frame", "frame_number")
    hole = int(np.argmax(np.diff(numbers)))  # the outage (the others: bursts lost on purpose)
    gap = (times[hole + 1] - times[hole]) / 1e9
    assert DOWN_S <= gap <= DOWN_S + 1.0, gap  # back within a second of the server
    assert final["mocap"].recorder_dropped == 0
    # the frames Motive streamed to nobody while it was away are a gap in its frame numbers,
    # counted in the device's losses (with the bursts it dropped on purpose)
    rate_hz = (len(numbers) - 1) / ((times[-1] - times[0]) / 1e9)
    missed = int(numbers[hole + 1] - numbers[hole]) - 1
    assert missed >= 0.8 * DOWN_S * rate_hz, (missed, rate_hz)
    lost = final["mocap"].device_lost
    assert lost == numbers[-1] - numbers[0] + 1 - len(numbers) >= missed
    assert lost <= emulation.mocap.unheard + emulation.mocap.dropped
    outage = times[hole], times[hole + 1]
    _recorded_on(final, _log_times(out), outage, "fog", "imu", mocap_dropped=0)
