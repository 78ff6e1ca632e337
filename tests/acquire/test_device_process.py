"""A backend read in a process of its own (the recorder's choice for NatNet, FOG and GX1)."""

import os
import subprocess
import sys
import time
from typing import Any

import numpy as np
import pytest
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from lbds.acquire.device import create
from lbds.acquire.device_process import ProcessDevice
from lbds.acquire.fog import FogDevice
from lbds.acquire.natnet_client import NatNetClient
from lbds.acquire.serial_emulators import FogEmulator
from lbds.acquire.virtual_rig.clocks import Latency, draw_clock
from lbds.acquire.virtual_rig.motion import WalkingRobot
from lbds.acquire.virtual_rig.sensors import SensorSamples, simulate_fog
from lbds.schemas import msg_definition, topics
from lbds.schemas.cdr import encode
from lbds.schemas.errors import DeviceError


@pytest.fixture(scope="module")
def fog() -> SensorSamples:
    """1 s of FOG frames (600)."""
    rng = np.random.default_rng(3)
    clock = draw_clock(rng, device_time_at_origin_s=20.0, drift_ppm=10)
    return simulate_fog(WalkingRobot(0.2, 1.0, seed=2), clock, Latency(0.002, 0.0001), rng)


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_the_recorder_reads_natnet_fog_and_gx1_in_processes_of_their_own() -> None:
    mocap = create("mocap", {"backend": "natnet", "server": "127.0.0.1"}, own_process=True)
    fog = create("fog", {"backend": "fog_vg941", "port": "/dev/null"}, own_process=True)
    gx1 = create("imu", {"backend": "gx1", "port": "/dev/null"}, own_process=True)
    try:
        assert isinstance(mocap, ProcessDevice) and isinstance(mocap.inner, NatNetClient)
        assert mocap.backend == "natnet" and mocap.name == "mocap"
        assert mocap.describe()["data_port"] == 1511  # before opening: the backend's settings
        assert isinstance(fog, ProcessDevice) and fog.backend == "fog_vg941"
        assert isinstance(gx1, ProcessDevice) and gx1.backend == "gx1"
        assert isinstance(create("fog", {"backend": "fog_vg941", "port": "/dev/null"}), FogDevice)
    finally:
        for device in (mocap, fog, gx1):
            device.shutdown()


def test_a_fog_read_in_its_own_process_delivers_every_frame_and_its_counters(
    fog: SensorSamples,
) -> None:
    emulator = FogEmulator(fog)
    device = ProcessDevice(FogDevice("fog", {"port": emulator.start()}))
    try:
        device.open()
        described = device.describe()
        assert described["model"] == "Fizoptika VG941-3MD" and described["own_process"] is True
        got = []
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not emulator.finished.is_set():
            got += device.read(0.05)
        quiet = 0
        while quiet < 4:
            more = device.read(0.05)
            got += more
            quiet = 0 if more else quiet + 1
        pid = device._process.pid
    finally:
        device.shutdown()
        emulator.stop()
    assert emulator.sent == len(fog) and len(got) == emulator.sent
    assert {s.topic for s in got} == {topics.FOG}
    assert [s.sequence for s in got] == [int(c) for c in fog.fields["counter"]]
    assert device.counters.samples == len(got) and device.counters.device_lost == 0
    assert device.counters.host_drops == "not exposed"  # a pty, as counted in the child
    assert not alive(pid)  # shutdown ended the child
    # encoded in the child: only the CDR bytes travel, and they decode to the frame
    assert all(s.message is None and s.cdr for s in got)
    decoded = [fog_decoder()(s.cdr) for s in (got[0], got[-1])]
    assert [d.counter for d in decoded] == [got[0].sequence, got[-1].sequence]


def fog_decoder() -> Any:
    schema = Schema(id=1, name=topics.FOG.type_name, encoding="ros2msg",
                    data=msg_definition(topics.FOG.type_name).encode())  # fmt: skip
    return DecoderFactory().decoder_for("cdr", schema)


def test_a_tapped_device_keeps_its_messages_beside_their_bytes(fog: SensorSamples) -> None:
    """The adaptive exposure reads the gyros' messages: the recorder asks their child for them."""
    emulator = FogEmulator(fog)
    device = ProcessDevice(FogDevice("fog", {"port": emulator.start()}))
    device.keep_messages = True
    try:
        device.open()
        got = []
        deadline = time.monotonic() + 10.0
        while len(got) < 50 and time.monotonic() < deadline:
            got += device.read(0.05)
    finally:
        device.shutdown()
        emulator.stop()
    assert len(got) >= 50
    for sample in got:
        assert sample.message is not None and sample.cdr is not None
        assert encode(topics.FOG.type_name, sample.message) == sample.cdr


def test_a_device_vanishing_in_its_process_is_a_device_error_then_a_failed_reopen(
    fog: SensorSamples,
) -> None:
    emulator = FogEmulator(fog)
    device = ProcessDevice(FogDevice("fog", {"port": emulator.start()}))
    try:
        device.open()
        assert device.read(0.5)
        emulator.stop()  # the pty closes: the backend in the child raises DeviceError
        with pytest.raises(DeviceError, match=r"serial port lost|no frames"):
            deadline = time.monotonic() + 5.0
            while time.monotonic() < deadline:
                device.read(0.1)
        with pytest.raises(DeviceError, match="cannot open the serial port"):
            device.open()  # the child is still there to try again
    finally:
        device.shutdown()


def test_the_reading_process_ends_with_the_recorder(tmp_path, fog: SensorSamples) -> None:
    """A recorder killed outright leaves no process holding the device."""
    emulator = FogEmulator(fog)
    port = emulator.start()
    script = (
        "import os, sys\n"
        "from lbds.acquire.device_process import ProcessDevice\n"
        "from lbds.acquire.fog import FogDevice\n"
        "if __name__ == '__main__':\n"
        f"    d = ProcessDevice(FogDevice('fog', {{'port': {port!r}}}))\n"
        "    d.open()\n"
        "    print(d._process.pid, flush=True)\n"
        "    os._exit(9)  # no clean-up at all, as after SIGKILL\n"
    )
    path = tmp_path / "recorder.py"
    path.write_text(script)
    try:
        done = subprocess.run(
            [sys.executable, str(path)], capture_output=True, text=True, timeout=60, check=False
        )
        assert done.returncode == 9, done.stderr
        pid = int(done.stdout.split()[0])
        deadline = time.monotonic() + 5.0
        while alive(pid) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not alive(pid)
    finally:
        emulator.stop()
