"""Each serial backend against its emulator over a real pseudo-terminal."""

import fcntl
import time
from dataclasses import replace
from typing import Any

import numpy as np
import pytest

from lbds.acquire import gx1, serial_port
from lbds.acquire.device import Device, Sample, ticks_to_ns
from lbds.acquire.fog import FogDevice
from lbds.acquire.gx1 import Gx1Device
from lbds.acquire.serial_emulators import FogEmulator, Gx1Emulator
from lbds.acquire.serial_port import SerialPort
from lbds.acquire.virtual_rig.clocks import Latency, draw_clock
from lbds.acquire.virtual_rig.motion import WalkingRobot
from lbds.acquire.virtual_rig.sensors import (
    Gx1Model,
    SensorSamples,
    simulate_fog,
    simulate_gx1,
)
from lbds.schemas import frame_spec, topics
from lbds.schemas.errors import DeviceError


@pytest.fixture(scope="module")
def rig() -> dict[str, SensorSamples]:
    """2 s of a walk: the FOG counter wraps after 1.2 s, the GX1 timer after 0.5 s."""
    rng = np.random.default_rng(11)
    motion = WalkingRobot(0.2, 2.0, seed=5)
    serial = Latency(min_s=0.002, jitter_s=0.0001)
    fog_clock = draw_clock(rng, device_time_at_origin_s=108.0, drift_ppm=20)  # counter 64800
    imu_clock = draw_clock(rng, device_time_at_origin_s=429.0, drift_ppm=50)  # ticks 65460
    return {
        "fog": simulate_fog(motion, fog_clock, serial, rng),
        "imu": simulate_gx1(motion, imu_clock, serial, rng),
    }


def first(samples: SensorSamples, n: int) -> SensorSamples:
    return SensorSamples(
        samples.host_s[:n],
        samples.device_s[:n],
        samples.clock,
        {key: value[:n] for key, value in samples.fields.items()},
    )


def read_until_done(device: Device, emulator: FogEmulator | Gx1Emulator) -> list[Sample]:
    """Everything the device delivers until the emulator has sent its last sample."""
    out: list[Sample] = []
    deadline = time.monotonic() + 5.0
    while not emulator.finished.is_set() and time.monotonic() < deadline:
        out += device.read(0.05)
    quiet = 0
    while quiet < 3:  # then drain what is still buffered
        more = device.read(0.05)
        out += more
        quiet = 0 if more else quiet + 1
    return out


def host_rate(samples: list[Sample], indices: np.ndarray) -> float:
    """Samples per second of host time: the slope of a line fitted to (host time, sample index).

    A fit, not (last − first) / span, so one late read at either end (a busy CI machine) does not
    move it.
    """
    host_s = np.array([s.host_ns for s in samples], dtype=float) / 1e9
    slope, _ = np.polyfit(host_s - host_s[0], np.asarray(indices, dtype=float), 1)
    return float(slope)


def test_the_fog_backend_counts_exactly_what_the_emulator_dropped(rig) -> None:
    fog = rig["fog"]
    emulator = FogEmulator(fog, loss=0.05, garbage_every=40, seed=3)
    device = FogDevice("fog", {"port": emulator.start()})
    try:
        device.open()
        got = read_until_done(device, emulator)
    finally:
        device.close()
        emulator.stop()
    assert len(got) == emulator.sent == len(fog) - emulator.dropped
    unwrapped = np.array([s.message["counter_unwrapped"] for s in got])
    index = unwrapped - fog.fields["counter_unwrapped"][0]
    inside = [i for i in emulator.dropped_indices if index[0] < i < index[-1]]
    c = device.counters
    assert c.device_lost == len(inside) > 30
    assert c.samples == len(got) and c.bad_checksums == 0
    assert c.garbage_bytes == emulator.garbage_bytes > 0
    assert unwrapped[-1] > 65536  # the u16 counter wrapped on the way
    assert np.array_equal(index, np.setdiff1d(np.arange(index[0], index[-1] + 1), inside))
    counts = np.array([s.message["angle_counts"] for s in got])
    assert np.array_equal(counts, fog.fields["angle_counts"][index])
    assert np.allclose([s.message["angle_rad"] for s in got], counts * 1e-7, rtol=0, atol=1e-15)
    assert [s.sequence for s in got] == [s.message["counter"] for s in got]
    assert [s.device_ns for s in got] == [ticks_to_ns(u, 600) for u in unwrapped]
    assert all(s.topic == topics.FOG for s in got)
    assert np.all(np.diff([s.host_ns for s in got]) >= 0)
    assert host_rate(got, index) == pytest.approx(600, rel=0.05)


def test_a_reader_too_slow_for_the_pty_loses_frames_visibly(rig) -> None:
    """6 kHz frames fill the pty's buffer while the reader sleeps: every loss is counted."""
    n = 4800  # 0.8 s
    k = np.arange(n)
    fast = SensorSamples(
        host_s=k / 6000.0,
        device_s=k / 6000.0,
        clock=rig["fog"].clock,
        fields={"counter": k & 0xFFFF, "angle_counts": np.stack([k, -k, 2 * k], axis=1)},
    )
    spec = {**frame_spec("fog_vg941_3md"), "rate_hz": 6000, "baud": 1_500_000}
    emulator = FogEmulator(fast, spec=spec)
    device = FogDevice("fog", {"port": emulator.start(), "spec": spec})
    try:
        device.open()
        time.sleep(0.4)  # 41 kB sent meanwhile, twice what the pty holds
        got = read_until_done(device, emulator)
    finally:
        device.close()
        emulator.stop()
    assert emulator.overflowed > 300 and emulator.sent + emulator.overflowed == n
    assert len(got) == emulator.sent
    c = device.counters
    # what the buffer could not take is missing from the counter sequence; a frame the pty
    # took in part reaches the reader cut short
    assert c.device_lost == emulator.overflowed
    assert c.incomplete_frames + c.bad_checksums <= emulator.overflowed
    # a pty has no driver overrun counters (TIOCGICOUNT: ENOTTY): said so, not faked as 0 lost
    assert (c.host_drops, c.driver_overruns) == ("not exposed", 0)


def test_the_gx1_backend_reads_the_units_identity_and_streams_333_hz(rig) -> None:
    imu = rig["imu"]
    unit = replace(
        Gx1Model(),
        gain_scale_gyro=10000,
        gain_scale_accel=6000,
        gain_scale_mag=2500,
        firmware="3.2.07",
        serial_number=4711,
    )
    emulator = Gx1Emulator(imu, model=unit)
    device = Gx1Device("imu", {"port": emulator.start()})
    try:
        device.open()
        described = device.describe()
        got = read_until_done(device, emulator)
    finally:
        device.close()
        time.sleep(0.02)
        sent_at_close = emulator.sent
        time.sleep(0.03)
        emulator.stop()
    assert described["gain_scales"] == {"gyro": 10000, "accel": 6000, "mag": 2500}
    assert (described["firmware"], described["serial_number"]) == ("3.2.07", 4711)
    assert emulator.commands[:2] == [gx1.STOP_CONTINUOUS, b"\xf0"]
    assert emulator.commands[-1] == gx1.STOP_CONTINUOUS and emulator.continuous == 0
    assert emulator.sent == sent_at_close  # quiet after the stop

    assert len(got) == emulator.sent > 550 and device.counters.samples == len(got)
    assert device.counters.bad_checksums == device.counters.garbage_bytes == 0
    m = [s.message for s in got]
    gyro = np.array([x["gyro_counts"] for x in m])
    start = int(np.flatnonzero((imu.fields["gyro_counts"] == gyro[0]).all(axis=1))[0])
    index = np.arange(start, start + len(got))
    assert np.array_equal(gyro, imu.fields["gyro_counts"][index])
    assert np.array_equal([x["mag_counts"] for x in m], imu.fields["mag_counts"][index])
    assert np.allclose([x["angular_velocity_rad_s"] for x in m], gyro / (32768000 / 10000))
    accel = np.array([x["accel_counts"] for x in m])
    assert np.allclose([x["acceleration_g"] for x in m], accel / (32768000 / 6000))
    ticks = np.array([x["timer_ticks"] for x in m])
    assert np.array_equal(ticks, imu.fields["timer_ticks"][index])
    unwrapped = np.array([x["timer_ticks_unwrapped"] for x in m])
    assert unwrapped[0] == ticks[0] and unwrapped[-1] > 65536  # the timer wrapped
    assert np.array_equal(np.diff(unwrapped), np.diff(imu.fields["timer_ticks_unwrapped"][index]))
    assert [s.device_ns for s in got] == list(unwrapped * 6_553_600)
    assert [s.sequence for s in got] == list(ticks)
    assert host_rate(got, np.arange(len(got))) == pytest.approx(1 / 0.003, rel=0.05)


def test_the_gx1_emulator_answers_single_commands_and_ignores_unknown_ones(rig) -> None:
    emulator = Gx1Emulator(first(rig["imu"], 100))
    port = SerialPort(emulator.start(), baud=115200)

    def ask(command: bytes, size: int) -> bytes:
        port.write(command)
        reply = b""
        deadline = time.monotonic() + 0.3
        while len(reply) < size and time.monotonic() < deadline:
            reply += port.read_available(0.05)[0]
        return reply

    try:
        assert ask(b"\xf1", 5) == gx1.encode_reply(0xF1, [2310])
        assert ask(b"\xf0", 5) == gx1.encode_reply(0xF0, [3103])
        eeprom = ask(gx1.read_eeprom_command(gx1.EEPROM_GAIN_GYRO), 7)
        assert gx1.reply_ok(eeprom) and gx1.decode_reply(eeprom).words == (8500,)
        assert ask(b"\x55\x0e", 1) == b""  # unknown and unimplemented commands: silence
        single = ask(b"\x01", 23)
        assert gx1.reply_ok(single) and single[0] == 0x01
        assert ask(gx1.continuous_command(0x0E), 1) == b""
        assert emulator.sent == 0 and emulator.replies == 4
    finally:
        port.close()
        emulator.stop()


def test_a_gx1_at_the_wrong_baud_rate_is_a_clear_error(rig) -> None:
    emulator = Gx1Emulator(first(rig["imu"], 100))  # the unit talks at 115200
    device = Gx1Device("imu", {"port": emulator.start(), "baud": 38400})
    try:
        with pytest.raises(
            DeviceError,
            match=r"no valid reply from the 3DM-GX1 on /dev/\S+ at 38400 baud: check the port and "
            "baud rate",
        ):
            device.open()
    finally:
        emulator.stop()
    assert emulator.replies == 0 and emulator.ignored_bytes > 0


def test_a_fog_at_the_wrong_baud_rate_is_a_clear_error(rig) -> None:
    emulator = FogEmulator(rig["fog"])
    device = FogDevice("fog", {"port": emulator.start(), "baud": 230400})
    try:
        with pytest.raises(DeviceError, match=r"no valid frame from the FOG on \S+ at 230400 baud"):
            device.open()
    finally:
        emulator.stop()
    assert emulator.sent == 0 and emulator.garbled > 100


def test_a_silent_fog_makes_read_fail_so_the_recorder_can_reopen_it(rig) -> None:
    emulator = FogEmulator(first(rig["fog"], 60))  # 0.1 s of frames, then silence
    path = emulator.start()
    device = FogDevice("fog", {"port": path})
    try:
        device.open()
        n = 0
        started = time.monotonic()
        with pytest.raises(DeviceError, match=f"fog on {path}: no frames for 1.0 s"):
            while time.monotonic() - started < 3:
                n += len(device.read(0.1))
        assert n == 60 and 1.0 < time.monotonic() - started < 1.5
    finally:
        device.close()
        emulator.stop()


def test_a_vanished_port_is_a_device_error_and_close_stays_safe(rig) -> None:
    emulator = FogEmulator(rig["fog"])
    path = emulator.start()
    device = FogDevice("fog", {"port": path})
    device.open()
    emulator.stop()
    with pytest.raises(DeviceError, match=f"{path}: serial port lost"):
        for _ in range(20):
            device.read(0.05)
    device.close()
    device.close()
    with pytest.raises(DeviceError, match="cannot open the serial port"):
        device.open()


def test_a_drivers_overrun_counters_are_the_recorders_loss(rig, monkeypatch) -> None:
    """A driver that exposes TIOCGICOUNT (here faked over the pty): overruns since open count."""
    emulator = FogEmulator(first(rig["fog"], 600))
    path = emulator.start()
    driver = {"overrun": 5, "buf_overrun": 1}  # what the driver counted before the open
    real_ioctl = fcntl.ioctl

    def ioctl(fd: int, request: int, arg: Any = 0, *rest: Any) -> Any:
        if request != serial_port.TIOCGICOUNT:
            return real_ioctl(fd, request, arg, *rest)
        counts = [0] * 20
        counts[4] = 1000  # rx bytes: not a loss
        counts[serial_port.ICOUNT_OVERRUN] = driver["overrun"]
        counts[serial_port.ICOUNT_BUF_OVERRUN] = driver["buf_overrun"]
        serial_port.ICOUNTER.pack_into(arg, 0, *counts)
        return 0

    monkeypatch.setattr(fcntl, "ioctl", ioctl)
    monkeypatch.setattr(serial_port, "OVERRUN_POLL_S", 0.0)  # poll on every read
    device = FogDevice("fog", {"port": path})
    try:
        device.open()
        assert device.counters.host_drops == "TIOCGICOUNT"
        assert device.counters.driver_overruns == 0
        driver.update(overrun=9, buf_overrun=3)
        device.read(0.05)  # the frames held from open()
        device.read(0.05)  # reads the port, polls the driver: 4 + 2 more
        assert device.counters.driver_overruns == 6
        driver.update(overrun=12)
        device.close()  # its last poll: 3 more
        assert device.counters.driver_overruns == 9
        device.open()  # a reopen starts from the driver's count then and keeps the total
        driver.update(overrun=20)
        device.read(0.05)
        device.read(0.05)
        assert device.counters.driver_overruns == 17
    finally:
        device.close()
        emulator.stop()
