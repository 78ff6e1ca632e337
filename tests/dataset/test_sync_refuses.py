"""Sync on damaged recordings: frames matched by id and counted, or a one-line refusal.

The recordings are copies of the session's ``robot_run`` (6 s of sensorhex-08) with messages
dropped or changed, written with mcap's own reader and writer so that every other byte stays.
"""

import json
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap.records import Message
from mcap.writer import CompressionType, Writer
from mcap_ros2.decoder import DecoderFactory

from lbds.dataset.camera_sync import SyncResult, synchronise
from lbds.dataset.frame_match import consecutive, match_frames
from lbds.dataset.gyro_alignment import AngleTrack, align_shift
from lbds.dataset.image_rotations import RotationTracker
from lbds.dataset.sync_checks import EDGE_MARGIN_S, MIN_PAIRS, MIN_PEAK_RATIO, check_shift
from lbds.dataset.timeline import read_timeline
from lbds.schemas.errors import RecordingError
from lbds.schemas.recording.recover import recover
from lbds.schemas.recording.writer import DEFAULT_CHUNK_BYTES
from lbds.schemas.topics import CAMERA_IMAGE, CAMERA_INFO, META_CALIBRATION

#: ``edit(topic, message)``: the message's new data, or None to drop it.
Edit = Callable[[str, Message], bytes | None]


def copy_recording(
    source: Path,
    out: Path,
    edit: Edit,
    metadata: Callable[[str, dict[str, str]], dict[str, str]] = lambda _name, record: record,
) -> Path:
    """Copy a recording message by message (raw CDR bytes), through ``edit`` and ``metadata``."""
    with source.open("rb") as f_in, out.open("wb") as f_out:
        reader = make_reader(f_in)
        writer = Writer(f_out, chunk_size=DEFAULT_CHUNK_BYTES, compression=CompressionType.NONE)
        writer.start(profile="ros2", library="test copy")
        summary = reader.get_summary()
        assert summary is not None
        schemas = {
            sid: writer.register_schema(s.name, s.encoding, s.data)
            for sid, s in summary.schemas.items()
        }
        channels = {
            cid: writer.register_channel(c.topic, c.message_encoding, schemas[c.schema_id])
            for cid, c in summary.channels.items()
        }
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, metadata(record.name, dict(record.metadata)))
        for _schema, channel, message in reader.iter_messages(log_time_order=True):
            data = edit(channel.topic, message)
            if data is not None:
                writer.add_message(
                    channels[channel.id], message.log_time, data, message.publish_time,
                    message.sequence,
                )  # fmt: skip
        writer.finish()
    return out


def _image_ids(path: Path, keep: Callable[[str, Message], bool] | None = None) -> list[int]:
    """The frame ids of a recording's images (those ``keep`` keeps)."""
    with path.open("rb") as f:
        messages = make_reader(f).iter_messages(topics=[CAMERA_IMAGE.name])
        return [m.sequence for _, c, m in messages if keep is None or keep(c.topic, m)]


def _first_seconds(seconds: float, robot_run: Any) -> Callable[[str, Message], bool]:
    origin = robot_run.truth["time_origin_ns"]
    return lambda _topic, m: m.log_time - origin < seconds * 1e9


def _start_error_s(result: SyncResult, truth: dict[str, Any], frame_ids: set[int]) -> float:
    """Largest error of the exposure starts the camera map gives, over the frames named."""
    true = truth["clocks"]["camera"]
    delay = truth["camera"]["exposure_start_offset_s"]
    starts = np.array([f["t_exposure_s"][0] for f in truth["frames"] if f["frame_id"] in frame_ids])
    device = (starts - delay - true["offset_s"]) / true["rate"]
    fitted = result.clocks["camera"].host_time(device) + result.exposure_start_offset_s
    return float(np.max(np.abs(fitted - starts)))


# --- frames matched by id ----------------------------------------------------------------------


def test_match_frames_pairs_by_id_and_counts_what_is_left_out() -> None:
    match = match_frames([1, 2, 3, 5, 6, 7, 7], [2, 1, 3, 4, 5, 6, 8])
    assert match.frame_ids.tolist() == [1, 2, 3, 5, 6]
    assert match.info_index.tolist() == [0, 1, 2, 3, 4]
    assert match.info_without_image.size == 0
    assert match.image_without_info.tolist() == [4, 8]
    assert match.repeated.tolist() == [7]
    assert match.left_out == 3
    assert consecutive(match.frame_ids).tolist() == [True, True, False, True]
    assert match.notes() == [
        "left out 2 frames with an image but no frame info (frame ids 4, 8)",
        "left out 1 frame with an id that repeats (frame ids 7)",
    ]


def test_tracker_forms_no_pair_across_a_missing_frame() -> None:
    rng = np.random.default_rng(0)
    texture = (rng.uniform(0, 255, (240, 320)) > 128).astype(np.uint8) * 200 + 20
    k = np.array([[400.0, 0, 159.5], [0, 400.0, 119.5], [0, 0, 1]])
    tracker = RotationTracker(k, scale=1.0)
    for frame_id in (1, 2, 4, 5):
        tracker.add(np.roll(texture, frame_id, axis=1), frame_id)
    assert sorted(tracker.pairs) == [2, 5]  # 2 → 4 spans two frame periods: not tracked
    rotations = tracker.rotations_between(np.array([1, 2, 4, 5]))
    assert rotations.shape == (3, 3)
    assert np.isnan(rotations[1]).all()
    assert np.isfinite(rotations[[0, 2]]).all()
    np.testing.assert_allclose(rotations[0], tracker.pairs[2])


def test_missing_middle_image_leaves_one_frame_out_and_no_pair_across_it(
    robot_run: Any, tmp_path: Path
) -> None:
    early = _first_seconds(3.5, robot_run)  # 52 frames are plenty (and twice as fast as 6 s)
    ids = _image_ids(robot_run.recording, early)
    gone = ids[len(ids) // 2]
    path = copy_recording(
        robot_run.recording,
        tmp_path / "gap.mcap",
        lambda topic, m: (
            None
            if not early(topic, m) or (topic == CAMERA_IMAGE.name and m.sequence == gone)
            else m.data
        ),
    )
    result = synchronise(path)
    assert result.frames_left_out == 1
    assert result.frames["info_without_image"] == 1 and result.frames["matched"] == len(ids) - 1
    # the frames either side of the gap are not a pair: one pair fewer than matched − 1
    assert result.frames["pairs"] == len(ids) - 3 == result.frames["pairs_tracked"]
    gap_row = ids.index(gone) - 1  # the pair (gone − 1, gone + 1) among the matched frames
    assert np.isnan(result.curves["image"][gap_row]).all()
    assert np.isfinite(result.curves["image"][[gap_row - 1, gap_row + 1]]).all()
    assert any(f"frame ids {gone}" in note for note in result.notes)
    document = json.loads(json.dumps(result.to_json()))
    assert document["frames_left_out"] == 1
    assert _start_error_s(result, robot_run.truth, set(ids)) < 0.0005
    timeline = read_timeline(path, document)
    assert timeline.frames.left_out == 1 and gone not in timeline.frames.frame_id
    assert timeline.frames.frame_id.size == len(ids) - 1


def test_recovered_recording_synchronises_and_counts_the_cut_frames(
    robot_run: Any, tmp_path: Path
) -> None:
    data = robot_run.recording.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.45)])
    fixed = tmp_path / "fixed.mcap"
    recover(cut, fixed)
    images = set(_image_ids(fixed))
    with fixed.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        infos = {m.frame_id for _, _, _, m in reader.iter_decoded_messages([CAMERA_INFO.name])}
    expected = len(images ^ infos)
    assert expected >= 1  # the cut separated a frame from its info
    result = synchronise(fixed)
    assert result.frames_left_out == expected
    assert result.frames["matched"] == len(images & infos)
    assert _start_error_s(result, robot_run.truth, images | infos) < 0.0005


# --- refusals ----------------------------------------------------------------------------------


def test_flat_grey_images_refuse_with_the_figures(robot_run: Any, tmp_path: Path) -> None:
    early = _first_seconds(3.0, robot_run)

    def grey(topic: str, m: Message) -> bytes | None:
        if not early(topic, m):
            return None
        if topic != CAMERA_IMAGE.name:
            return m.data
        width, height = robot_run.truth["calibration"]["image_size"]
        n = width * height  # mono8, unpadded: the pixels are the CDR message's last bytes
        return m.data[:-n] + bytes([128]) * n

    path = copy_recording(robot_run.recording, tmp_path / "grey.mcap", grey)
    images = len(_image_ids(path))
    with pytest.raises(RecordingError) as caught:
        synchronise(path)
    message = str(caught.value)
    assert "\n" not in message
    assert f"only 0 of {images - 1} consecutive frame pairs could be tracked" in message
    assert f"at least {MIN_PAIRS} are needed" in message
    assert f"the {images} images' median grey-level spread is 0.0 of 255, flat" in message
    assert "cannot be measured without textured images" in message


def test_no_images_refuse(robot_run: Any, tmp_path: Path) -> None:
    path = copy_recording(
        robot_run.recording,
        tmp_path / "blind.mcap",
        lambda topic, m: None if topic == CAMERA_IMAGE.name else m.data,
    )
    frames = len(robot_run.truth["frames"])
    with pytest.raises(RecordingError, match=f"FOG samples and {frames} camera frame infos but no "
                       f"{CAMERA_IMAGE.name} messages; the camera's exposure timing cannot be "
                       "measured without textured images"):  # fmt: skip
        synchronise(path)


def test_a_still_camera_gives_no_distinct_minimum_and_is_refused() -> None:
    # A robot that stands still: the gyro sees only noise, every shift explains the images alike.
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 12.0, 1 / 600)
    gyro = AngleTrack.from_fog(t, rng.normal(0.0, 1e-6, (t.size, 3)), np.eye(3))
    starts = 1.0 + np.arange(140) / 15.0
    measured = rng.normal(0.0, 1e-4, (139, 3))
    fit = align_shift(gyro, measured, starts, exposure_s=0.03)
    assert fit.peak_ratio < MIN_PEAK_RATIO
    with pytest.raises(RecordingError, match=r"no distinct minimum \(peak ratio below 5\)"):
        check_shift(
            "still.mcap", shift_s=fit.start_offset_s, search_s=0.5, peak_ratio=fit.peak_ratio,
            correlation=fit.correlation, n_pairs=fit.n_pairs,
        )  # fmt: skip


def test_an_optimum_at_the_edge_of_the_search_is_refused() -> None:
    with pytest.raises(RecordingError) as caught:
        check_shift(
            "r.mcap", shift_s=-0.5, search_s=0.5, peak_ratio=50.0, correlation=0.99, n_pairs=80
        )
    message = str(caught.value)
    assert f"optimum within {EDGE_MARGIN_S * 1e3:g} ms of the search's edge" in message
    assert "shift -500.0 ms of ±500 ms, peak ratio 50.00, correlation 0.99, 80 inlier pairs" in (
        message
    )
    check_shift(  # an interior, distinct minimum passes
        "r.mcap", shift_s=-0.028, search_s=0.5, peak_ratio=50.0, correlation=0.99, n_pairs=80
    )


def test_fog_and_images_without_a_calibration_refuse(robot_run: Any, tmp_path: Path) -> None:
    early = _first_seconds(1.0, robot_run)

    def uncalibrated(name: str, record: dict[str, str]) -> dict[str, str]:
        return {k: v for k, v in record.items() if k != "R_camera_fog"}

    path = copy_recording(
        robot_run.recording,
        tmp_path / "uncalibrated.mcap",
        lambda topic, m: m.data if early(topic, m) else None,
        metadata=lambda name, record: uncalibrated(name, record) if name == META_CALIBRATION
        else record,
    )  # fmt: skip
    with pytest.raises(RecordingError, match=r"lbds\.calibration record has no R_camera_fog"):
        synchronise(path)


def test_no_gyro_refuses_and_the_envelope_fallback_is_named(robot_run: Any, tmp_path: Path) -> None:
    """Its channels kept, their messages gone: no gyro (tests/dataset/test_sync_timing.py has
    the rest of the timing models)."""
    early = _first_seconds(2.0, robot_run)
    path = copy_recording(
        robot_run.recording,
        tmp_path / "nofog.mcap",
        lambda topic, m: m.data if topic not in ("/fog", "/imu/raw") and early(topic, m) else None,
    )
    with pytest.raises(RecordingError, match=r"no gyro .* choose a timing model: envelope"):
        synchronise(path)
    result = synchronise(path, timing="envelope")
    assert result.shift is None and "fog" not in result.clocks
    assert result.timing_model == "envelope"
    assert any("timing model envelope: each exposure ends as its frame arrives" in n
               for n in result.notes)  # fmt: skip


# --- the command line -----------------------------------------------------------------------

LBDS = str(Path(sys.executable).with_name("lbds"))


def _lbds(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [LBDS, *map(str, args)], capture_output=True, text=True, timeout=600, check=False
    )


def test_lbds_sync_on_flat_grey_images_exits_1_with_one_line_of_figures(
    robot_run: Any, tmp_path: Path
) -> None:
    early = _first_seconds(3.0, robot_run)
    width, height = robot_run.truth["calibration"]["image_size"]
    n = width * height  # mono8, unpadded: the pixels are the CDR message's last bytes

    def grey(topic: str, m: Message) -> bytes | None:
        if not early(topic, m):
            return None
        return m.data[:-n] + bytes([128]) * n if topic == CAMERA_IMAGE.name else m.data

    path = copy_recording(robot_run.recording, tmp_path / "grey.mcap", grey)
    out = tmp_path / "grey.sync.json"
    result = _lbds("sync", path, "--out", out)
    assert result.returncode == 1
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1, result.stderr
    images = len(_image_ids(path))
    assert lines[0].startswith("lbds: error: ")
    assert f"only 0 of {images - 1} consecutive frame pairs could be tracked" in lines[0]
    assert "median grey-level spread is 0.0 of 255, flat" in lines[0]
    assert not out.exists()


def test_lbds_sync_calibration_file_supplies_a_missing_rotation(
    robot_run: Any, tmp_path: Path
) -> None:
    early = _first_seconds(3.0, robot_run)

    def without_rotation(name: str, record: dict[str, str]) -> dict[str, str]:
        if name != META_CALIBRATION:
            return record
        return {k: v for k, v in record.items() if k != "R_camera_fog"}

    path = copy_recording(
        robot_run.recording, tmp_path / "uncalibrated.mcap",
        lambda topic, m: m.data if early(topic, m) else None, metadata=without_rotation,
    )  # fmt: skip
    refused = _lbds("sync", path, "--out", tmp_path / "a.json")
    assert refused.returncode == 1 and "has no R_camera_fog" in refused.stderr
    assert "give a calibration file that has it with --calibration FILE" in refused.stderr
    fix = tmp_path / "rig-calibration.yaml"
    fix.write_text(yaml.safe_dump({"R_camera_fog": robot_run.truth["calibration"]["R_camera_fog"]}))
    out = tmp_path / "b.json"
    result = _lbds("sync", path, "--out", out, "--calibration", fix)
    assert result.returncode == 0, result.stderr
    document = json.loads(out.read_text())
    assert document["quality"]["rotation_source"] == "/fog"
    assert "95 % interval" in result.stdout
    lo, hi = document["camera"]["exposure_start_ci_s"]
    offset = (
        document["clocks"]["camera"]["offset_s"] + document["camera"]["exposure_start_offset_s"]
    )
    assert lo < offset < hi
    # a file whose rotation is wrong is laid over the record, and the images refuse it
    wrong = tmp_path / "wrong.yaml"
    wrong.write_text(yaml.safe_dump({"R_camera_fog": np.eye(3).tolist()}))
    refused = _lbds("sync", path, "--out", tmp_path / "c.json", "--calibration", wrong)
    assert refused.returncode == 1 and "is R_camera_fog right?" in refused.stderr


def test_without_a_fog_the_imu_times_the_camera(robot_run: Any, tmp_path: Path) -> None:
    path = copy_recording(
        robot_run.recording, tmp_path / "nofog.mcap",
        lambda topic, m: None if topic == "/fog" else m.data,
    )  # fmt: skip
    result = synchronise(path)
    assert result.rotation_source == "/imu/raw" and "fog" not in result.clocks
    assert any("angular velocity of /imu/raw" in note for note in result.notes)
    ids = set(_image_ids(path))
    # Measured: 0.17 ms (the FOG: 0.14 ms); the GX1's stamps are its timer's last tick, half a
    # tick (3.3 ms) early on average, which this error would show without the correction.
    assert _start_error_s(result, robot_run.truth, ids) < 0.001
    ci = result.camera_exposure_start_ci_s
    assert ci is not None and ci[1] - ci[0] < 0.004


def test_lbds_sync_gyro_names_a_topic_or_refuses(robot_run: Any, tmp_path: Path) -> None:
    result = _lbds("sync", robot_run.recording, "--out", tmp_path / "a.json", "--gyro", "/nope")
    assert result.returncode == 1
    assert "--gyro /nope: no such topic" in result.stderr
    result = _lbds(
        "sync", robot_run.recording, "--out", tmp_path / "a.json", "--gyro", "/camera/frame_info"
    )
    assert result.returncode == 1
    assert "give /fog, /imu/raw or a sensor_msgs/msg/Imu topic" in result.stderr


def test_an_interval_wider_than_a_quarter_frame_is_refused_with_the_figures() -> None:
    with pytest.raises(RecordingError) as caught:
        check_shift(
            "r.mcap", shift_s=-0.028, search_s=0.5, peak_ratio=50.0, correlation=0.99,
            n_pairs=80, ci_s=(-0.080, -0.020), frame_period_s=1 / 15, gyro="IMU",
            rotation_key="R_camera_imu",
        )  # fmt: skip
    message = str(caught.value)
    assert "the confidence interval is wider than 0.25 frame period" in message
    assert "95 % interval -80.0 … -20.0 ms" in message
    assert message.endswith("is the camera moving with the IMU, and is R_camera_imu right?")
    check_shift(  # 1 ms wide passes
        "r.mcap", shift_s=-0.028, search_s=0.5, peak_ratio=50.0, correlation=0.99, n_pairs=80,
        ci_s=(-0.0285, -0.0275), frame_period_s=1 / 15,
    )  # fmt: skip
