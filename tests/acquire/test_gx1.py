"""The 3DM-GX1 codec: the checksum rule, replies on known bytes, gain scales, timer unwrapping."""

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbds.acquire import gx1
from lbds.acquire.gx1 import GainScales, Gx1Device, Gx1Stream
from lbds.schemas.errors import ConfigError

# mag (1, 2, 3), accel (-1, 0, 100), gyro (32767, -32768, 0), timer 0xFFFF:
# 0x01 + 1 + 2 + 3 + 0xFFFF + 0 + 100 + 0x7FFF + 0x8000 + 0 + 0xFFFF = 0x30068 → 0x0068
RAW = bytes.fromhex("01 0001 0002 0003 FFFF 0000 0064 7FFF 8000 0000 FFFF 0068")


def raw(ticks: int, gyro: tuple[int, int, int] = (10, -20, 30)) -> bytes:
    return gx1.encode_vectors(mag=(1, 2, 3), accel=(4, 5, 6), gyro=gyro, timer_ticks=ticks)


def test_the_checksum_is_the_header_plus_the_big_endian_words_mod_65536() -> None:
    assert gx1.encode_reply(0xF0, [3103]) == bytes.fromhex("F0 0C1F 0D0F")  # 0xF0 + 0x0C1F
    assert gx1.checksum(bytes.fromhex("28 FFFF FFFF")) == (0x28 + 0xFFFF + 0xFFFF) & 0xFFFF
    assert gx1.reply_ok(RAW)
    assert not gx1.reply_ok(RAW[:-1] + b"\x69")
    assert not gx1.reply_ok(RAW[:5] + bytes([RAW[5] ^ 0x80]) + RAW[6:])


def test_a_known_raw_sensor_reply_encodes_and_decodes_exactly() -> None:
    assert len(RAW) == gx1.REPLY_LENGTH[gx1.CMD_RAW_SENSOR] == 23
    encoded = gx1.encode_vectors(
        mag=(1, 2, 3), accel=(-1, 0, 100), gyro=(32767, -32768, 0), timer_ticks=0xFFFF
    )
    assert encoded == RAW
    v = gx1.decode_vectors(RAW)
    assert (v.command, v.mag, v.accel, v.gyro, v.timer_ticks) == (
        1,
        (1, 2, 3),
        (-1, 0, 100),
        (32767, -32768, 0),
        0xFFFF,
    )


def test_replies_with_and_without_timer_words() -> None:
    eeprom = gx1.decode_reply(gx1.encode_reply(gx1.CMD_READ_EEPROM, [8500, 1234]))
    assert (eeprom.words, eeprom.timer_ticks) == ((8500,), 1234)
    serial = gx1.decode_reply(gx1.encode_reply(gx1.CMD_SERIAL_NUMBER, [2310]))
    assert (serial.words, serial.timer_ticks) == ((2310,), None)
    assert gx1.REPLY_LENGTH[gx1.CMD_GYRO_EULER] == 11 == len(gx1.encode_reply(0x0E, [1, 2, 3, 4]))


def test_commands_on_the_wire() -> None:
    assert gx1.continuous_command(gx1.CMD_RAW_SENSOR) == b"\x10\x00\x01"
    assert gx1.STOP_CONTINUOUS == b"\x10\x00\x00"
    assert gx1.read_eeprom_command(gx1.EEPROM_GAIN_ACCEL) == b"\x28\x00\xe6"
    assert gx1.read_eeprom_command(0x1234) == b"\x28\x12\x34"


def test_firmware_numbers_read_as_major_minor_build() -> None:
    assert gx1.firmware_string(3103) == "3.1.03"
    assert gx1.firmware_number("3.1.03") == 3103
    assert gx1.firmware_string(gx1.firmware_number("4.0.12")) == "4.0.12"


def test_eeprom_gain_scales_convert_counts_to_physical_units() -> None:
    assert gx1.gx1_counts_per_unit(8500) == pytest.approx(3855.0588235, rel=1e-9)
    scales = GainScales(gyro=8500, accel=7000, mag=2000)
    v = gx1.decode_vectors(
        gx1.encode_vectors(mag=(16384, 0, 0), accel=(4681, 0, 0), gyro=(3855, 0, 0), timer_ticks=0)
    )
    mag, accel, gyro = scales.physical(v)
    assert mag[0] == pytest.approx(1.0)  # 16384 / (32768000 / 2000)
    assert accel[0] == pytest.approx(4681 * 7000 / 32768000)
    assert gyro[0] == pytest.approx(0.99998474, rel=1e-7)


def test_the_timer_unwraps_from_its_first_value_across_65535_to_0() -> None:
    stream = Gx1Stream()
    out = stream.feed(b"".join(raw(t) for t in (65534, 65535, 65535, 0, 1, 3)))
    assert [f.vectors.timer_ticks for f in out] == [65534, 65535, 65535, 0, 1, 3]
    assert [f.timer_ticks_unwrapped for f in out] == [65534, 65535, 65535, 65536, 65537, 65539]
    assert out[3].timer_ticks_unwrapped * gx1.TICK_NS == 429_496_729_600  # 65536 × 6.5536 ms


def test_resynchronisation_after_garbage_bad_checksums_and_truncation() -> None:
    replies = [raw(t) for t in range(100, 108)]
    corrupted = replies[2][:7] + bytes([replies[2][7] ^ 0x04]) + replies[2][8:]
    data = (
        b"\x00\x01\x01\xff"  # garbage with header-like bytes
        + replies[0]
        + replies[1]
        + corrupted
        + replies[3]
        + replies[4][:12]
        + replies[5]
        + b"\x33"
        + replies[6]  # after garbage: taken once the bytes ruling out a reply inside it came
        + replies[7]
    )
    stream = Gx1Stream()
    out = stream.feed(data)
    assert [f.vectors.timer_ticks for f in out] == [100, 101, 103, 105, 106, 107]
    c = stream.counters
    # a header byte in the garbage cannot be told from a reply cut after a few bytes
    assert (c.bad_checksums, c.incomplete_frames) == (1, 2)
    assert c.garbage_bytes == 4 + 23 + 12 + 1
    assert stream.scanner.pending == 0 and len(data) == 6 * 23 + c.garbage_bytes


def test_the_backend_checks_its_config() -> None:
    with pytest.raises(ConfigError, match="needs a 'port'"):
        Gx1Device("imu", {})
    with pytest.raises(ConfigError, match="0x0E"):
        Gx1Device("imu", {"port": "/dev/null", "command": "0x0E"})
    assert Gx1Device("imu", {"port": "/dev/null", "command": "0x03"}).command == 3
    described = Gx1Device("imu", {"port": "/dev/ttyUSB1"}).describe()
    assert described["baud"] == 115200 and described["command"] == 1


# --- fuzzing ---------------------------------------------------------------------------------

words = st.integers(-32768, 32767)
vectors = st.tuples(*[words] * 9, st.integers(0, 0xFFFF))
no_header = st.binary(max_size=50).map(lambda b: b.replace(b"\x01", b"\x00"))


def encode(v: tuple) -> bytes:
    return gx1.encode_vectors(mag=v[0:3], accel=v[3:6], gyro=v[6:9], timer_ticks=v[9])


def decoded(f: gx1.Gx1Frame) -> tuple:
    v = f.vectors
    return (*v.mag, *v.accel, *v.gyro, v.timer_ticks)


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=500), chunk=st.integers(1, 100))
def test_random_bytes_never_raise_and_every_byte_is_accounted_for(data: bytes, chunk: int) -> None:
    stream = Gx1Stream()
    out = [f for i in range(0, len(data), chunk) for f in stream.feed(data[i : i + chunk])]
    assert len(data) == 23 * len(out) + stream.counters.garbage_bytes + stream.scanner.pending


@settings(max_examples=200, deadline=None)
@given(items=st.lists(st.tuples(vectors, no_header), max_size=10), chunk=st.integers(1, 64))
def test_replies_in_garbage_without_header_bytes_are_all_recovered(items: list, chunk: int) -> None:
    data = b"".join(garbage + encode(v) for v, garbage in items)
    stream = Gx1Stream()
    out = [f for i in range(0, len(data), chunk) for f in stream.feed(data[i : i + chunk])]
    # the last reply may wait for the bytes that rule out a reply starting inside it
    assert [decoded(f) for f in out + stream.feed(b"\x00" * 23)] == [v for v, _ in items]
    assert stream.counters.bad_checksums == 0


@settings(max_examples=200, deadline=None)
@given(items=st.lists(st.tuples(vectors, st.integers(0, 23)), min_size=1, max_size=10))
def test_truncated_replies_never_hide_the_next_reply(items: list) -> None:
    data = b""
    expected = []
    for v, keep in items:
        data += encode(v)[:keep] + encode(v)
        expected += [v, v] if keep == 23 else [v]
    stream = Gx1Stream()
    got = [decoded(f) for f in stream.feed(data + b"\x00" * 23)]
    assert got == expected
    assert stream.counters.garbage_bytes == sum(keep for _, keep in items if keep < 23) + 23
