"""``lbds import`` of a GoPro clip with its own GPMF telemetry (no ``.gcsv``, no ``--exposure``).

The KLV codec (:mod:`lbds.dataset.importers.gpmf`) and the MP4 box reader
(:mod:`lbds.dataset.importers.mp4`) on hand-built bytes; the telemetry and the import on the
real GoPro MAX hero-mode clip in ``tests/data/fixtures/gopro-max-heromode`` (its README states
the figures asserted here, measured from the file without lbds).
"""

import shutil
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lbds.dataset.importers import import_recording
from lbds.dataset.importers.gopro import CAMERA_FROM_BODY, sample_line
from lbds.dataset.importers.gopro_video import gpmf_track, read_telemetry
from lbds.dataset.importers.gpmf import (
    NESTED,
    numbers,
    parse,
    payload_streams,
    struct_layout,
    structs,
    text,
)
from lbds.dataset.importers.mp4 import (
    MP4_EPOCH_TO_UNIX_S,
    parse_moov,
    read_moov,
    read_movie,
    read_samples,
)
from lbds.schemas.errors import InputError
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import (
    CAMERA_IMAGE,
    CAMERA_INFO,
    CAMERA_ORIENTATION,
    IMAGE_ORIENTATION,
    META_CALIBRATION,
    META_RUN,
)

LBDS = str(Path(sys.executable).with_name("lbds"))
FIXTURE = Path(__file__).resolve().parents[1] / "data" / "fixtures" / "gopro-max-heromode"
CLIP = FIXTURE / "max-heromode.mp4"
FRAMES = 315
FRAME_S = 1001 / 30000
_FIXTURE_MOOV = read_moov(CLIP)
_FIXTURE_PAYLOAD = read_samples(CLIP, read_movie(CLIP).tracks[3])[1]  # the gpmd track's second


# --- hand-built GPMF --------------------------------------------------------------------------


def klv(key: str, kind: str, size: int, repeat: int, value: bytes) -> bytes:
    """One KLV item: header, value, zero padding to 32 bits."""
    assert len(value) == size * repeat
    head = struct.pack(">4scBH", key.encode(), kind.encode("latin-1"), size, repeat)
    return head + value + b"\0" * (-len(value) % 4)


def nest(key: str, *items: bytes) -> bytes:
    body = b"".join(items)
    return klv(key, NESTED, 4, len(body) // 4, body)


def test_every_value_type() -> None:
    data = b"".join([
        klv("BYTE", "b", 1, 3, struct.pack(">3b", -1, 2, -128)),
        klv("UBYT", "B", 1, 2, bytes([200, 7])),
        klv("SHRT", "s", 6, 1, struct.pack(">3h", -300, 0, 32767)),
        klv("USHR", "S", 2, 1, struct.pack(">H", 65535)),
        klv("LONG", "l", 4, 1, struct.pack(">i", -70000)),
        klv("ULNG", "L", 4, 1, struct.pack(">I", 4_000_000_000)),
        klv("FLOT", "f", 8, 1, struct.pack(">2f", 1.5, -0.25)),
        klv("DOUB", "d", 8, 1, struct.pack(">d", np.pi)),
        klv("STMP", "J", 8, 1, struct.pack(">Q", 10_092_993)),
        klv("NAME", "c", 1, 5, b"XzY\0\0"),
        klv("STRS", "c", 4, 2, b"ab\0\0cdef"),
        klv("FOUR", "F", 4, 2, b"SNOWURBA"),
        klv("QNUM", "q", 4, 1, struct.pack(">i", -(3 << 16) - (1 << 15))),
    ])  # fmt: skip
    items = {item.key: item for item in parse(data)}
    assert numbers(items["BYTE"]).tolist() == [[-1.0], [2.0], [-128.0]]
    assert numbers(items["UBYT"]).reshape(-1).tolist() == [200.0, 7.0]
    assert numbers(items["SHRT"]).tolist() == [[-300.0, 0.0, 32767.0]]
    assert numbers(items["USHR"])[0, 0] == 65535
    assert numbers(items["LONG"])[0, 0] == -70000
    assert numbers(items["ULNG"])[0, 0] == 4_000_000_000
    assert numbers(items["FLOT"]).tolist() == [[1.5, -0.25]]
    assert numbers(items["DOUB"])[0, 0] == pytest.approx(np.pi, abs=0)
    assert numbers(items["STMP"])[0, 0] == 10_092_993
    assert text(items["NAME"]) == ["XzY"]
    assert text(items["STRS"]) == ["ab", "cdef"]
    assert text(items["FOUR"]) == ["SNOW", "URBA"]
    assert numbers(items["QNUM"])[0, 0] == -3.5


def test_nesting_padding_repeat_and_scale() -> None:
    gyro = struct.pack(">6h", 939, -939, 1878, 0, 9, -18)
    strm = nest(
        "STRM",
        klv("STMP", "J", 8, 1, struct.pack(">Q", 80_577)),
        klv("TSMP", "L", 4, 1, struct.pack(">I", 198)),
        klv("STNM", "c", 9, 1, b"Gyroscope"),  # 9 bytes: 3 of padding
        klv("ORIN", "c", 1, 3, b"XzY"),  # 3 bytes: 1 of padding
        klv("SCAL", "s", 2, 1, struct.pack(">h", 939)),
        klv("GYRO", "s", 6, 2, gyro),
    )
    scenes = nest(
        "STRM",
        klv("TYPE", "c", 1, 2, b"Ff"),
        klv("SCEN", "?", 8, 1, b"SNOW" + struct.pack(">f", 0.5)),
        klv("SCEN", "?", 8, 2, b"URBA" + struct.pack(">f", 0.25) + b"INDO" + struct.pack(">f", 1)),
    )
    payload = nest("DEVC", klv("DVNM", "c", 9, 1, b"GoPro Max"), strm, scenes)
    streams = payload_streams(payload + b"\0" * 8)  # a writer's zero padding at the end
    assert [s.key for s in streams] == ["GYRO", "SCEN"]
    gyro_stream, scene_stream = streams
    assert gyro_stream.device == "GoPro Max" and gyro_stream.name == "Gyroscope"
    assert gyro_stream.stamp_us == 80_577 and gyro_stream.total == 198
    assert gyro_stream.property_text("ORIN") == "XzY"
    np.testing.assert_allclose(gyro_stream.values, [[1, -1, 2], [0, 9 / 939, -18 / 939]])
    assert len(scene_stream.items) == 2  # one item per sample time
    samples = [s for item in scene_stream.items for s in structs(item, "Ff")]
    assert samples == [("SNOW", 0.5), ("URBA", 0.25), ("INDO", 1.0)]


def test_complex_types() -> None:
    value = struct.pack(">HH2fI", 7, 65535, 1.0, -2.0, 3) + struct.pack(">HH2fI", 1, 2, 0.5, 0.0, 9)
    item = parse(klv("myDD", "?", 16, 2, value))[0]
    assert struct_layout("SSf[2]L") == ["S", "S", "f", "f", "L"]
    assert structs(item, "SSf[2]L") == [(7, 65535, 1.0, -2.0, 3), (1, 2, 0.5, 0.0, 9)]
    with pytest.raises(InputError, match="lays out 12 bytes"):
        structs(item, "SSfL")
    with pytest.raises(InputError, match="'x' is not a GPMF value type"):
        struct_layout("Sx")


@pytest.mark.parametrize(
    ("data", "words"),
    [
        (klv("GYRO", "s", 6, 4, bytes(24))[:20], "GYRO at byte 0: its value of 6 × 4 bytes"),
        (nest("DEVC", klv("GYRO", "s", 6, 4, bytes(24)))[:-8], "DEVC at byte 0"),
        (b"\x01\x02\x03\x04s\x06\x00\x01" + bytes(8), "is not a FourCC"),
        (klv("ACCL", "s", 6, 1, bytes(6)) + b"GY", "truncated at byte 16"),
    ],
)
def test_truncated_or_garbage_gpmf_is_one_line(data: bytes, words: str) -> None:
    with pytest.raises(InputError) as caught:
        payload_streams(data)
    message = str(caught.value)
    assert words in message and "\n" not in message


def test_bad_values_are_named() -> None:
    odd = parse(klv("GYRO", "s", 5, 1, bytes(5)))[0]
    with pytest.raises(InputError, match="GPMF GYRO: a 5-byte sample"):
        numbers(odd)
    with pytest.raises(InputError, match="GPMF GYRO: SCAL of 2 values"):
        payload_streams(
            nest("DEVC", nest("STRM", klv("SCAL", "s", 2, 2, bytes(4)),
                              klv("GYRO", "s", 6, 1, bytes(6))))
        )  # fmt: skip


def test_sample_line() -> None:
    counts = np.array([198, 198, 197, 105])
    truth = 80_000.0 + 5064.45 * np.concatenate([[0], np.cumsum(counts)[:-1]])
    line = sample_line(counts, truth + np.array([0.0, 10.0, -10.0, 0.0]))
    assert line.rate_hz == pytest.approx(1e6 / 5064.45, abs=0.01)
    assert line.residual_max_us < 10.0
    with pytest.raises(InputError, match="do not increase"):
        sample_line(counts, truth[::-1].copy())


# --- hand-built MP4 ---------------------------------------------------------------------------


def box(kind: str, *payload: bytes) -> bytes:
    body = b"".join(payload)
    return struct.pack(">I4s", 8 + len(body), kind.encode()) + body


def full(kind: str, fmt: str, *rows: tuple[int, ...], head: bytes = b"") -> bytes:
    body = b"".join(struct.pack(">" + fmt, *row) for row in rows)
    return box(kind, bytes(4), head, struct.pack(">I", len(rows)), body)


def test_mp4_presentation_times_with_ctts_and_edit_list() -> None:
    """Four frames decoded I P B B, shown I B B P (ctts), the edit list starting the media at
    its time 1000 after an empty edit of 1 s (movie timescale 1000, media 30000)."""
    created = MP4_EPOCH_TO_UNIX_S + 1_600_000_000
    mvhd = box("mvhd", bytes(4), struct.pack(">IIII", created, created, 1000, 4000), bytes(80))
    elst = full("elst", "IiI", (1000, -1, 1 << 16), (4000, 1000, 1 << 16))
    mdhd = box("mdhd", bytes(4), struct.pack(">IIII", 0, 0, 30000, 4000), bytes(4))
    hdlr = box("hdlr", bytes(8), b"vide", bytes(12), b"\x09Test AVC\0")
    stsd = box("stsd", bytes(4), struct.pack(">I", 1), box("avc1", bytes(78)))
    stbl = box(
        "stbl", stsd, full("stts", "II", (4, 1000)),
        full("ctts", "Ii", (1, 1000), (1, 3000), (2, 0)),
        full("stsz", "I", (10,), (20,), (30,), (40,), head=struct.pack(">I", 0)),
        full("stsc", "III", (1, 2, 1)), full("stco", "I", (100,), (1000,)),
    )  # fmt: skip
    trak = box("trak", box("edts", elst), box("mdia", mdhd, hdlr, box("minf", stbl)))
    movie = parse_moov(mvhd + trak)
    assert movie.creation_unix_s == 1_600_000_000
    (track,) = movie.tracks
    assert (track.handler, track.sample_format, track.name) == ("vide", "avc1", "Test AVC")
    assert track.offsets.tolist() == [100, 110, 1000, 1030]
    # decode 0, 1000, 2000, 3000 + ctts 1000, 3000, 0, 0 − media start 1000 + delay 30000
    assert sorted(track.presentation_times.tolist()) == [30000, 31000, 32000, 33000]
    assert track.presentation_ns().tolist() == [10**9, 1_033_333_333, 1_066_666_667, 1_100_000_000]
    with pytest.raises(InputError, match="does not fit"):
        parse_moov(mvhd + trak[:-6])


# --- the real clip ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def clip_telemetry() -> Any:
    found = gpmf_track(CLIP)
    assert found is not None
    _, track = found
    return read_telemetry(CLIP, track)


def test_fixture_video_track() -> None:
    movie = read_movie(CLIP)
    video = movie.track(handler="vide")
    assert video is not None and video.sample_format == "avc1"
    ns = video.presentation_ns()
    assert len(ns) == FRAMES and ns[0] == 0
    assert ns[-1] / 1e9 == pytest.approx(10.4771, abs=1e-4)
    np.testing.assert_allclose(np.diff(ns), FRAME_S * 1e9, atol=1)
    gpmd = movie.track(handler="meta", sample_format="gpmd")
    assert gpmd is not None and len(gpmd.sizes) == 11 and gpmd.name == "GoPro MET"


def test_fixture_telemetry(clip_telemetry: Any) -> None:
    t = clip_telemetry
    assert t.device == "GoPro Max"
    assert len(t.gyro_ns) == 2082
    assert t.gyro_line.rate_hz == pytest.approx(197.455, abs=0.01)
    assert t.gyro_line.residual_max_us <= 22.0 and t.gyro_line.from_stamps
    assert t.gyro_scale == 939
    assert len(t.shutter_s) == 316
    assert np.median(t.shutter_s) * 1e3 == pytest.approx(0.786, abs=0.001)
    assert t.shutter_s.min() * 1e3 == pytest.approx(0.599, abs=0.001)
    assert t.shutter_s.max() * 1e3 == pytest.approx(1.008, abs=0.001)
    assert t.gyro_ns[0] / 1e6 == pytest.approx(-5.04, abs=0.02)  # before frame 0
    assert t.frame_period_us == pytest.approx(FRAME_S * 1e6, abs=0.1)
    assert 18.5 < t.iori_max_deg < 20.0 and t.stabilised
    assert t.cori_wxyz.shape == (316, 4) and t.iori_wxyz.shape == (316, 4)
    assert t.notes == []


def test_fixture_axes_from_orin(clip_telemetry: Any) -> None:
    """ORIN XzY and GoPro's body axes give the README's camera = (−ch0, +ch1, −ch2), and the
    accelerometer so mapped points up (−y) and back: the camera upright, pitched down."""
    t = clip_telemetry
    assert t.orin == "XzY"
    np.testing.assert_array_equal(t.axes, np.diag([-1.0, 1.0, -1.0]))
    assert np.linalg.det(CAMERA_FROM_BODY) == pytest.approx(1.0)
    mean = t.accel_m_s2.mean(axis=0)
    assert np.linalg.norm(mean) == pytest.approx(9.8, abs=0.5)
    assert mean[1] < -8.5 and mean[2] < 0.0


@pytest.fixture(scope="module")
def imported(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("gopro") / "max-heromode.mcap"
    done = subprocess.run(
        [LBDS, "import", str(CLIP), "--out", str(out)],
        capture_output=True, text=True, timeout=300, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "stabilised in the camera" in done.stderr
    return out


def _messages(path: Path) -> dict[str, list[Any]]:
    from rosbags.highlevel import AnyReader

    found: dict[str, list[Any]] = {}
    with AnyReader([path]) as reader:
        for connection, _, raw in reader.messages():
            found.setdefault(connection.topic, []).append(
                reader.deserialize(raw, connection.msgtype)
            )
    return found


def _ns(message: Any) -> int:
    return int(message.header.stamp.sec) * 10**9 + int(message.header.stamp.nanosec)


def test_import_writes_the_camera_telemetry(imported: Path, clip_telemetry: Any) -> None:
    t = clip_telemetry
    found = _messages(imported)  # rosbags opens it without lbds
    imu, frames, infos = found["/imu/data"], found[CAMERA_IMAGE.name], found[CAMERA_INFO.name]
    assert len(imu) == 2082 and len(frames) == FRAMES and len(infos) == FRAMES
    with Recording(imported) as recording:
        metadata = recording.metadata()
    run = metadata[META_RUN]
    base = int(run["time_origin_ns"])
    assert base == 1_574_091_932 * 10**9  # the movie's creation time
    assert run["source"] == "imported" and run["imported_kind"] == "video"
    assert run["in_camera_stabilisation"] is True
    assert 18.5 < run["in_camera_stabilisation_deg"] < 20.0
    telemetry = run["imported_telemetry"]
    assert telemetry["format"] == "GPMF" and telemetry["gyro_samples"] == 2082
    assert telemetry["camera_from_channels"] == np.diag([-1.0, 1.0, -1.0]).tolist()
    np.testing.assert_array_equal(metadata[META_CALIBRATION]["R_camera_imu"], np.eye(3))
    assert "line_delay_s" not in metadata[META_CALIBRATION]  # SROT is not the stabilised rows'
    assert telemetry["camera_settings"]["EISA"] == "HS HLevel"
    stamps = np.array([_ns(m) for m in infos]) - base
    np.testing.assert_allclose(stamps, np.arange(FRAMES) * FRAME_S * 1e9, atol=1)
    np.testing.assert_allclose([m.exposure_s for m in infos], t.shutter_s[:FRAMES], rtol=1e-12)
    imu_ns = np.array([_ns(m) for m in imu]) - base
    np.testing.assert_array_equal(imu_ns, t.gyro_ns)
    assert imu_ns[0] / 1e6 == pytest.approx(-5.04, abs=0.02)
    rates = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                      for m in imu])  # fmt: skip
    np.testing.assert_allclose(rates, t.gyro_rad_s)
    assert all(m.linear_acceleration_covariance[0] == 0.0 for m in imu[:3])
    for topic, records in ((CAMERA_ORIENTATION, t.cori_wxyz), (IMAGE_ORIENTATION, t.iori_wxyz)):
        messages = found[topic.name]
        assert len(messages) == FRAMES
        q = np.array([[m.quaternion.w, m.quaternion.x, m.quaternion.y, m.quaternion.z]
                      for m in messages])  # fmt: skip
        np.testing.assert_allclose(q, records[:FRAMES])
        np.testing.assert_array_equal([_ns(m) - base for m in messages], stamps)


def test_import_given_exposure_replaces_shut(tmp_path: Path) -> None:
    """An exposure the user gives replaces SHUT in every frame, with a note."""
    summary = import_recording(CLIP, out=tmp_path / "given.mcap", exposure_s=0.002)
    assert any("replaces the camera's own per-frame exposures" in n for n in summary.notes)
    infos = _messages(tmp_path / "given.mcap")[CAMERA_INFO.name]
    assert {m.exposure_s for m in infos} == {0.002}


def test_video_without_gpmd_or_gcsv_is_one_line(tmp_path: Path) -> None:
    video = tmp_path / "plain.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 10.0, (64, 48))
    assert writer.isOpened()
    for k in range(3):
        writer.write(np.full((48, 64, 3), 40 * k, np.uint8))
    writer.release()
    with pytest.raises(InputError) as caught:
        import_recording(video, out=tmp_path / "plain.mcap", exposure_s=None)
    assert caught.value.remedy == "gyro_log"
    assert "no GoPro telemetry track (gpmd)" in str(caught.value)
    done = subprocess.run(
        [LBDS, "import", str(video), "--out", str(tmp_path / "plain.mcap")],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1, done.stderr
    assert "gpmd" in lines[0] and "plain.gcsv" in lines[0] and "--gyro" in lines[0]
    assert not (tmp_path / "plain.mcap").exists()


def test_garbled_telemetry_is_one_line(tmp_path: Path) -> None:
    found = gpmf_track(CLIP)
    assert found is not None
    offset = int(found[1].offsets[0])
    garbled = tmp_path / "garbled.mp4"
    shutil.copyfile(CLIP, garbled)
    with garbled.open("r+b") as f:  # the first payload's DEVC header: not a FourCC, huge size
        f.seek(offset)
        f.write(b"\x01\x02\x03\x04\x00\x04\xff\xff")
    done = subprocess.run(
        [LBDS, "import", str(garbled), "--out", str(tmp_path / "garbled.mcap")],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 1
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr, done.stderr
    assert "telemetry payload 1" in lines[0] and "not a FourCC" in lines[0]


def _payload(p: int) -> list[Any]:
    """Payload ``p`` of a made-up clip: 4 gyro samples every 5 ms from 1 ms, 2 frames' SHUT
    every 10 ms from 2 ms (TSMP counting from the recording's start)."""
    gyro = nest(
        "STRM",
        klv("STMP", "J", 8, 1, struct.pack(">Q", 1000 + p * 4 * 5000)),
        klv("TSMP", "L", 4, 1, struct.pack(">I", 4 * (p + 1))),
        klv("ORIN", "c", 1, 3, b"XzY"),
        klv("SCAL", "s", 2, 1, struct.pack(">h", 100)),
        klv("GYRO", "s", 6, 4, struct.pack(">12h", *range(12 * p, 12 * p + 12))),
    )
    shut = nest(
        "STRM",
        klv("STMP", "J", 8, 1, struct.pack(">Q", 2000 + p * 2 * 10000)),
        klv("TSMP", "L", 4, 1, struct.pack(">I", 2 * (p + 1))),
        klv("SHUT", "f", 4, 2, struct.pack(">2f", 0.001 * (2 * p + 1), 0.001 * (2 * p + 2))),
    )
    return payload_streams(nest("DEVC", klv("DVNM", "c", 4, 1, b"Test"), gyro, shut))


def test_a_payload_missing_from_the_file_leaves_a_gap() -> None:
    from lbds.dataset.importers.gopro import telemetry

    payloads = [_payload(0), _payload(1), _payload(3)]  # payload 2 is not in the file
    t = telemetry(payloads, np.array([0.0, 20_000.0, 60_000.0]), 80_000.0)
    indices = np.r_[0:8, 12:16]
    np.testing.assert_array_equal(t.gyro_ns, (1000 + 5000 * indices - 2000) * 1000)
    assert t.gyro_line.residual_max_us < 1e-6 and t.gyro_line.rate_hz == pytest.approx(200.0)
    assert any("4 samples are missing" in note for note in t.notes)
    np.testing.assert_allclose(t.shutter_s, [0.001, 0.002, 0.003, 0.004, np.nan, np.nan,
                                             0.007, 0.008], rtol=1e-6)  # fmt: skip
    # stored channels (ch0, ch1, ch2) / SCAL → camera (−ch0, +ch1, −ch2)
    np.testing.assert_allclose(t.gyro_rad_s[0], [-0.0, 0.01, -0.02])


def test_fixture_global_settings() -> None:
    from lbds.dataset.importers.gopro import settings as global_settings

    found = global_settings(read_movie(CLIP).user_data["GPMF"])
    assert found["MINF"] == "GoPro Max" and found["FMWR"] == "H19.03.01.30.00"
    assert found["EISE"] == "Y" and found["EISA"] == "HS HLevel"
    assert found["SROT"] == pytest.approx(20.6008, abs=1e-4)
    assert found["ZFOV"] == pytest.approx(137.388, abs=1e-3)


@settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_damaged_bytes_raise_only_input_errors(data: st.DataObject) -> None:
    """A real payload and the clip's moov with bytes overwritten or cut: decoded, or refused with
    an InputError, never another exception."""
    source = data.draw(st.sampled_from(["payload", "moov"]))
    original = _FIXTURE_PAYLOAD if source == "payload" else _FIXTURE_MOOV
    damaged = bytearray(original[: data.draw(st.integers(0, len(original)))])
    for _ in range(data.draw(st.integers(0, 8))):
        if damaged:
            damaged[data.draw(st.integers(0, len(damaged) - 1))] = data.draw(st.integers(0, 255))
    try:
        if source == "payload":
            payload_streams(bytes(damaged))
        else:
            parse_moov(bytes(damaged))
    except InputError as err:
        assert "\n" not in str(err)


def test_sync_refuses_the_stabilised_clip_in_one_line_naming_iori(imported: Path) -> None:
    """The camera stabilised the frames (IORI up to 19.4°): ``lbds sync`` refuses in one line
    naming the stabilisation and its figure, not the missing lens calibration (which it also
    lacks), and writes no sync file."""
    out = imported.with_name("gopro.sync.json")
    done = subprocess.run(
        [LBDS, "sync", str(imported), "--out", str(out)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert done.returncode == 1
    lines = [line for line in done.stderr.splitlines() if line.startswith("lbds: error:")]
    assert len(lines) == 1, done.stderr
    assert "stabilised in the camera" in lines[0]
    assert "IORI turns the image up to 19.4°" in lines[0]
    assert "calibration" not in lines[0] and not out.exists()
