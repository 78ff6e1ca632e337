"""The FOG codec: driven by the frame spec, exact on known bytes, robust on damaged streams."""

import copy
import itertools

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbds.acquire.fog import (
    FogDevice,
    FogStream,
    FrameCodec,
    FrameSpec,
    encode_fog_frame,
    ticks_to_ns,
)
from lbds.schemas import frame_spec
from lbds.schemas.errors import ConfigError

SPEC = FrameSpec.load("fog_vg941_3md")
CODEC = FrameCodec(SPEC)
# counter 0x1234, angles 1, -1, 123456789 (0x075BCD15); sum8 of the 15 field bytes = 0x87
KNOWN = bytes.fromhex("AA55 3412 01000000 FFFFFFFF 15CD5B07 87")


def frame(counter: int, angles: tuple[int, int, int] = (10, -20, 30)) -> bytes:
    return encode_fog_frame(CODEC, counter=counter, angle_counts=angles)


def declared(**changes: object) -> dict:
    spec = copy.deepcopy(frame_spec("fog_vg941_3md"))
    spec.update(changes)
    return spec


def test_the_declared_spec_is_17_bytes_and_fits_115200_baud() -> None:
    assert SPEC.length == 17
    assert SPEC.sync == b"\xaa\x55"
    assert [f.name for f in SPEC.fields] == ["counter", "angle_x", "angle_y", "angle_z"]
    assert SPEC.bits_per_second() == 102_000


def test_a_known_frame_encodes_and_decodes_exactly() -> None:
    assert frame(0x1234, (1, -1, 123456789)) == KNOWN
    assert CODEC.checksum_ok(KNOWN)
    assert CODEC.decode(KNOWN) == {
        "counter": 0x1234,
        "angle_x": 1,
        "angle_y": -1,
        "angle_z": 123456789,
    }
    (out,) = FogStream().feed(KNOWN)
    assert out.counter == 0x1234 and out.counter_unwrapped == 0x1234
    assert out.angle_counts == (1, -1, 123456789)
    assert out.angle_rad == pytest.approx((1e-7, -1e-7, 12.3456789), rel=1e-12)


def test_the_codec_follows_byte_order_and_checksum_algorithm_of_the_spec() -> None:
    big = FrameCodec(FrameSpec.from_dict(declared(byte_order="big")))
    assert big.encode({"counter": 0x1234, "angle_x": 1, "angle_y": -1, "angle_z": 123456789}) == (
        bytes.fromhex("AA55 1234 00000001 FFFFFFFF 075BCD15 87")
    )
    xor = declared(checksum={"type": "u8", "algorithm": "xor8", "covers": "fields"})
    assert (
        FrameCodec(FrameSpec.from_dict(xor)).encode(
            {"counter": 0x1234, "angle_x": 1, "angle_y": -1, "angle_z": 123456789}
        )[-1]
        == 0xA3
    )
    whole = declared(checksum={"type": "u8", "algorithm": "sum8", "covers": "frame"})
    assert FrameCodec(FrameSpec.from_dict(whole)).encode({"counter": 0x1234, "angle_x": 1,
        "angle_y": -1, "angle_z": 123456789})[-1] == (0x87 + 0xAA + 0x55) & 0xFF  # fmt: skip


def test_an_edited_spec_changes_the_frame_without_code_changes() -> None:
    """An owner adds a status byte, a 3-byte sync and a 16-bit sum: the stream follows."""
    spec = declared(
        sync=[0x7E, 0x81, 0x42],
        fields=[
            {"name": "status", "type": "u8"},
            {"name": "counter", "type": "u16"},
            {"name": "angle_x", "type": "i32", "scale": 2.0e-7},
            {"name": "angle_y", "type": "i32", "scale": 2.0e-7},
            {"name": "angle_z", "type": "i32", "scale": 2.0e-7},
        ],
        checksum={"type": "u16", "algorithm": "sum16", "covers": "fields"},
        length=20,
        baud=230400,  # 20 bytes at 600 Hz no longer fit 115200
    )
    stream = FogStream(spec)
    data = encode_fog_frame(stream.codec, counter=7, angle_counts=(5, 6, 7), status=3)
    assert len(data) == 20 and data[:3] == b"\x7e\x81\x42"
    assert int.from_bytes(data[-2:], "little") == sum(data[3:-2])
    (out,) = stream.feed(b"\x00\x7e" + data)
    assert out.counter == 7 and out.angle_rad == pytest.approx((1e-6, 1.2e-6, 1.4e-6))
    assert stream.counters.garbage_bytes == 2


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"rate_hz": 1000}, "does not fit 115200 baud"),
        ({"length": 18}, "declares length 18"),
        ({"byte_order": "middle"}, "byte_order"),
        ({"sync": []}, "sync byte"),
        ({"checksum": {"type": "u8", "algorithm": "crc32"}}, "crc32"),
        ({"checksum": {"type": "u16", "algorithm": "sum8"}}, "sum8 is a u8"),
        ({"fields": [{"name": "counter", "type": "u12"}]}, "u12"),
        ({"fields": None}, "malformed"),
    ],
)
def test_a_wrong_spec_is_a_clear_config_error(changes: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        FrameSpec.from_dict(declared(**changes))


def test_the_backend_rejects_a_baud_rate_the_spec_does_not_fit() -> None:
    with pytest.raises(ConfigError, match="does not fit 57600 baud"):
        FogDevice("fog", {"port": "/dev/null", "baud": 57600})
    with pytest.raises(ConfigError, match="no field 'angle_x'"):
        FogStream(declared(fields=[{"name": "counter", "type": "u16"}], length=5))


def test_garbage_flipped_checksums_and_truncation_are_counted_exactly() -> None:
    frames = [frame(c) for c in range(100, 110)]
    stream_bytes = (
        b"\x01\x02\xaa"  # garbage before the first frame (ends like a sync byte)
        + frames[0]
        + frames[1]
        + b"\x00\x55\xaa\x00"  # garbage between frames
        + frames[2]
        + frames[3][:-1]
        + bytes([frames[3][-1] ^ 0x01])  # flipped checksum byte: frame 103 lost
        + frames[4]
        + frames[5][:9]  # truncated: frame 105 lost
        + frames[6]
        + frames[7]
        + frames[9]  # frame 108 never sent
    )
    stream = FogStream()
    out = stream.feed(stream_bytes)
    assert [f.counter for f in out] == [100, 101, 102, 104, 106, 107, 109]
    c = stream.counters
    assert c.bad_checksums == 1
    assert c.incomplete_frames == 1
    assert c.garbage_bytes == 3 + 4 + 17 + 9
    assert c.device_lost == 3
    assert len(stream_bytes) == 7 * 17 + c.garbage_bytes + stream.scanner.pending


def test_byte_by_byte_feeding_gives_the_same_frames() -> None:
    data = b"\xaa" + frame(1) + frame(2)[:5] + frame(3) + b"\x55\x55" + frame(4)
    whole = FogStream()
    expected = whole.feed(data)
    bytewise = FogStream()
    got = [f for i in range(len(data)) for f in bytewise.feed(data[i : i + 1])]
    assert got == expected and [f.counter for f in got] == [1, 3, 4]
    assert bytewise.counters == whole.counters


def test_frames_that_pass_the_checksum_by_chance_do_not_replace_real_ones() -> None:
    """The two ways an 8-bit sum is fooled (1 in 256), built on purpose."""
    # (a) a real frame whose angle_x bytes (00 00 AA 55) hold the sync; the 17 bytes from there
    # on (the rest of it and the next frame's head) are made to pass the checksum
    inner = frame(1, (0x55AA0000, 0, 0))
    forged = next(
        nxt
        for n in range(100_000)
        if CODEC.checksum_ok((inner + (nxt := frame(2, (n, 0, 0))))[6:23])
    )
    out = FogStream().feed(inner + forged + frame(3))
    assert [f.counter for f in out] == [1, 2, 3]
    # (b) a frame cut after 7 bytes that passes together with the next frame's head
    stub = frame(10, (7, 0, 0))[:7]
    after = next(
        nxt
        for n in range(100_000)
        if CODEC.checksum_ok((stub + (nxt := frame(11, (n, 0, 0))))[:17])
    )
    stream = FogStream()
    out = stream.feed(frame(9) + stub + after + frame(12))
    assert [f.counter for f in out] == [9, 11, 12]
    assert stream.counters.incomplete_frames == 1 and stream.counters.garbage_bytes == 7


def test_counter_gaps_are_counted_across_the_u16_wrap() -> None:
    stream = FogStream()
    out = stream.feed(b"".join(frame(c) for c in (65533, 65534, 65535, 1, 2, 5)))
    assert [f.counter_unwrapped for f in out] == [65533, 65534, 65535, 65537, 65538, 65541]
    assert [f.lost_before for f in out] == [0, 0, 0, 1, 0, 2]
    assert stream.counters.device_lost == 3


def test_device_time_is_the_unwrapped_counter_over_the_rate_in_exact_ns() -> None:
    assert ticks_to_ns(600, 600) == 1_000_000_000
    assert ticks_to_ns(1, 600) == 1_666_667
    assert ticks_to_ns(10**12 + 1, 600) == 1_666_666_666_668_333_333


# --- fuzzing ---------------------------------------------------------------------------------

counters = st.integers(0, 0xFFFF)
angles = st.tuples(*[st.integers(-(2**31), 2**31 - 1)] * 3)
# Streams end with this frame: a frame holding sync-like bytes (e.g. an angle 0x55AA) is only
# taken once the bytes after it show that no frame starts inside it.
END = (0xFFFF, (0, 0, 0))
no_sync_start = st.binary(max_size=40).map(lambda b: b.replace(b"\xaa", b"\x00"))


@settings(max_examples=300, deadline=None)
@given(data=st.binary(max_size=400), cuts=st.lists(st.integers(0, 400), max_size=8))
def test_random_bytes_never_raise_and_every_byte_is_accounted_for(data: bytes, cuts: list) -> None:
    stream = FogStream()
    bounds = sorted({0, len(data), *(min(c, len(data)) for c in cuts)})
    out = [f for a, b in itertools.pairwise(bounds) for f in stream.feed(data[a:b])]
    assert len(data) == 17 * len(out) + stream.counters.garbage_bytes + stream.scanner.pending


@settings(max_examples=200, deadline=None)
@given(
    items=st.lists(st.tuples(counters, angles, no_sync_start), max_size=12),
    chunk=st.integers(1, 64),
)
def test_frames_in_garbage_without_sync_bytes_are_all_recovered(items: list, chunk: int) -> None:
    data = b"".join(garbage + frame(c, a) for c, a, garbage in items) + frame(*END)
    stream = FogStream()
    out = [f for i in range(0, len(data), chunk) for f in stream.feed(data[i : i + chunk])]
    assert [(f.counter, f.angle_counts) for f in out] == [*((c, a) for c, a, _ in items), END]
    assert stream.counters.garbage_bytes == sum(len(g) for _, _, g in items)
    assert stream.counters.bad_checksums == 0


@settings(max_examples=200, deadline=None)
@given(items=st.lists(st.tuples(counters, angles, st.binary(max_size=40)), max_size=12))
def test_no_frame_is_lost_to_arbitrary_garbage_unless_it_forges_one(items: list) -> None:
    data = b"".join(garbage + frame(c, a) for c, a, garbage in items) + frame(*END)
    got = [(f.counter, f.angle_counts) for f in FogStream().feed(data)]
    expected = [*((c, a) for c, a, _ in items), END]
    remaining = iter(got)
    if not all(any(e == g for g in remaining) for e in expected):  # not a subsequence
        assert set(got) - set(expected), "a frame was lost without a forged frame in its place"


@settings(max_examples=200, deadline=None)
@given(
    items=st.lists(st.tuples(counters, angles, st.integers(0, 17)), min_size=1, max_size=12),
    last=st.tuples(counters, angles),
)
def test_truncated_frames_never_hide_the_next_frame(items: list, last: tuple) -> None:
    """Frame k keeps only its first ``keep`` bytes (17 = whole); an intact frame follows each."""
    data = b""
    expected = []
    for c, a, keep in items:
        data += frame(c, a)[:keep] + frame(c ^ 1, a)
        expected += [(c, a)] if keep == 17 else []
        expected.append((c ^ 1, a))
    data += frame(*last) + frame(*END)
    stream = FogStream()
    got = [(f.counter, f.angle_counts) for f in stream.feed(data)]
    assert got == [*expected, last, END]
    cut = [keep for _, _, keep in items if keep < 17]
    assert stream.counters.garbage_bytes == sum(cut)
    # a stub shorter than the two sync bytes is plain garbage, not a frame
    assert stream.counters.incomplete_frames == sum(1 for keep in cut if keep >= 2)
