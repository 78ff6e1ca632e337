"""``lbds import`` of a video with its Gyroflow ``.gcsv`` gyro log.

The clip is the conftest's 3.5 s sensorhex-22 run (seed 4) as others would have it: its frames
written by OpenCV's ``cv2.VideoWriter`` (MPEG-4 part 2 in Matroska: lossy, frame times in whole
milliseconds) at the run's mean frame rate, and its IMU samples written as a ``.gcsv`` beside it
(microsecond ``t`` on the video's clock, 16-bit-style integer counts with ``gscale``/``ascale``,
the axes permuted so that ``orientation,YxZ`` maps them back). The video's clock is the camera's
device clock from its first frame (the frames are regular on it), so the truth's exposure starts
can be put on the video's time axis and ``lbds sync --gyro /imu/data`` judged against them:
measured +0.42 ms off the truth at the frames' mean (0.455 ms from the same run's bags).
"""

import json
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
import yaml

from lbds.dataset.importers import IMU_TOPIC, import_recording
from lbds.dataset.importers.gcsv import orientation_axes, parse_header
from lbds.schemas.errors import InputError
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import CAMERA_IMAGE, CAMERA_INFO, META_CALIBRATION, META_RUN

LBDS = str(Path(sys.executable).with_name("lbds"))
TSCALE, GSCALE, ASCALE = (
    1e-6,
    float(np.deg2rad(1000.0)) / 32768,
    8.0 / 32768,
)  # s, rad/s, g per count
UNIX_START_S = 1_766_390_400  # the log's `timestamp` field
G = 9.80665


@dataclass(frozen=True)
class Clip:
    video: Path
    log: Path
    calibration: Path
    recording: Path
    fps: float
    frames: list[np.ndarray]  # the run's frames, (H, W) uint8
    d0_s: float  # the first frame's camera device time
    t_counts: np.ndarray  # (N,) the log's t column
    w_rad_s: np.ndarray  # (N, 3) the IMU's rates (its own axes)
    a_m_s2: np.ndarray  # (N, 3)


def _gcsv(path: Path, t: np.ndarray, w: np.ndarray, a: np.ndarray, *, timestamp: bool) -> None:
    """A .gcsv of rates ``w`` and accelerations ``a`` (IMU axes) logged in axes that
    ``orientation,YxZ`` maps back: raw = (-w_y, w_x, w_z)."""
    raw_w = np.round(np.column_stack([-w[:, 1], w[:, 0], w[:, 2]]) / GSCALE).astype(int)
    a_g = a / G
    raw_a = np.round(np.column_stack([-a_g[:, 1], a_g[:, 0], a_g[:, 2]]) / ASCALE).astype(int)
    head = ["GYROFLOW IMU LOG", "version,1.3", "id,lbds_test_logger", "orientation,YxZ",
            "note,sensorhex-22 seed 4", "vendor,lbds"]  # fmt: skip
    if timestamp:
        head.append(f"timestamp,{UNIX_START_S}")
    head += [
        f"tscale,{TSCALE!r}",
        f"gscale,{GSCALE!r}",
        f"ascale,{ASCALE!r}",
        "t,gx,gy,gz,ax,ay,az",
    ]
    rows = (",".join(map(str, [ti, *rw, *ra])) for ti, rw, ra in zip(t, raw_w, raw_a, strict=True))
    path.write_text("\n".join([*head, *rows]) + "\n")


def _write_video(path: Path, frames: list[np.ndarray], fps: float) -> None:
    height, width = frames[0].shape
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height),
                             isColor=False)  # fmt: skip
    assert writer.isOpened()
    for frame in frames:
        writer.write(frame)
    writer.release()


def _lbds(*args: str | Path) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        [LBDS, *map(str, args)], capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, done.stderr
    return done


@pytest.fixture(scope="module")
def clip(import_sources: Any, tmp_path_factory: pytest.TempPathFactory) -> Clip:
    from rosbags.highlevel import AnyReader

    folder = tmp_path_factory.mktemp("video")
    truth = import_sources.truth
    camera = truth["clocks"]["camera"]
    frames, device_ns, imu_ns, w, a = [], [], [], [], []
    with AnyReader([import_sources.ros2_mcap]) as reader:  # the run as a driver stamped it
        for connection, _, raw in reader.messages():
            msg = reader.deserialize(raw, connection.msgtype)
            ns = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
            if connection.msgtype == "sensor_msgs/msg/Image":
                frames.append(np.asarray(msg.data, np.uint8).reshape(msg.height, msg.width))
                device_ns.append(ns)  # the camera's device time
            elif connection.msgtype == "sensor_msgs/msg/Imu":
                imu_ns.append(ns)  # the true host time of the sample
                v, f = msg.angular_velocity, msg.linear_acceleration
                w.append((v.x, v.y, v.z))
                a.append((f.x, f.y, f.z))
    d = np.asarray(device_ns) / 1e9
    fps = (d.size - 1) / (d[-1] - d[0])
    host_s = (np.asarray(imu_ns) - int(truth["time_origin_ns"])) / 1e9
    video_s = (host_s - camera["offset_s"]) / camera["rate"] - d[0]  # on the video's clock
    t_counts = np.round(video_s / TSCALE).astype(np.int64)
    video = folder / "clip.mkv"
    _write_video(video, frames, fps)
    log = video.with_suffix(".gcsv")  # found beside the video
    _gcsv(log, t_counts, np.asarray(w), np.asarray(a), timestamp=True)
    recorded = truth["recorded_calibration"]
    keys = ("camera_matrix", "distortion", "lens_model", "line_delay_s", "image_size",
            "R_camera_imu")  # fmt: skip
    calibration = folder / "camera-imu.yaml"
    calibration.write_text(yaml.safe_dump({key: recorded[key] for key in keys}))
    recording = folder / "clip.mcap"
    _lbds("import", video, "--out", recording, "--exposure", "0.03", "--calibration", calibration)
    return Clip(video, log, calibration, recording, fps, frames, float(d[0]), t_counts,
                np.asarray(w), np.asarray(a))  # fmt: skip


def _container_ms(video: Path) -> list[float]:
    capture = cv2.VideoCapture(str(video), cv2.CAP_FFMPEG)
    times = []
    while capture.grab():
        times.append(capture.get(cv2.CAP_PROP_POS_MSEC))
    capture.release()
    return times


def test_a_video_imports_with_its_container_times_and_the_logs_gyro(clip: Clip) -> None:
    with Recording(clip.recording) as rec:
        meta = rec.metadata()
        counts = {name: topic.message_count for name, topic in rec.topics.items()}
        infos = [i.message for i in rec.messages([CAMERA_INFO.name])]
        images = [i.message for i in rec.messages([CAMERA_IMAGE.name])]
        imu = [i.message for i in rec.messages([IMU_TOPIC.name])]
    run = meta[META_RUN]
    assert (run["source"], run["imported_kind"]) == ("imported", "video")
    assert run["imported_gyro_log"] == str(clip.log.resolve())
    assert run["time_origin_ns"] == UNIX_START_S * 10**9
    assert counts[CAMERA_IMAGE.name] == len(clip.frames) == 51
    assert counts[IMU_TOPIC.name] == clip.t_counts.size == 1167
    # frame times: the container's, on the log's clock (origin: its timestamp field)
    stamps = np.array([m.device_timestamp for m in infos]) - UNIX_START_S * 10**9
    container_ns = np.round(np.array(_container_ms(clip.video)) * 1e6).astype(np.int64)
    np.testing.assert_array_equal(stamps, container_ns)
    assert container_ns[0] == 0 and np.all(np.diff(container_ns) % 1_000_000 == 0)  # whole ms
    # lossy frames, mono8 (measured: 1.4 to 2.9 grey levels off on average, frames 0 to 50)
    assert {m.encoding for m in images} == {"mono8"}
    decoded = np.frombuffer(images[10].data, np.uint8).reshape(clip.frames[10].shape)
    assert np.mean(np.abs(decoded.astype(float) - clip.frames[10])) < 3.0
    # gyro: t × tscale, counts × gscale (× 9.80665 m/s² per g), orientation YxZ undone
    imu_stamps = np.array([m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for m in imu])
    np.testing.assert_array_equal(imu_stamps - UNIX_START_S * 10**9, clip.t_counts * 1000)
    assert clip.t_counts[0] < 0  # logged before the first frame, kept (the log has a timestamp)
    rates = np.array([[m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z]
                      for m in imu])  # fmt: skip
    np.testing.assert_allclose(rates, clip.w_rad_s, rtol=0, atol=GSCALE / 2 + 1e-12)
    accel = np.array([[m.linear_acceleration.x, m.linear_acceleration.y,
                       m.linear_acceleration.z] for m in imu])  # fmt: skip
    np.testing.assert_allclose(accel, clip.a_m_s2, rtol=0, atol=ASCALE * G / 2 + 1e-9)
    assert imu[0].linear_acceleration_covariance[0] == 0.0  # accelerometer present
    calibration = meta[META_CALIBRATION]
    assert calibration["image_size"] == [clip.frames[0].shape[1], clip.frames[0].shape[0]]


def test_an_imported_video_syncs_on_its_gyro_log(clip: Clip, import_sources: Any) -> None:
    sync_path = clip.recording.with_name("clip.sync.json")
    _lbds("sync", clip.recording, "--gyro", IMU_TOPIC.name, "--out", sync_path)
    sync = json.loads(sync_path.read_text())
    assert sync["quality"]["rotation_source"] == IMU_TOPIC.name
    with Recording(clip.recording) as rec:
        device_ns = np.array(
            [i.message.device_timestamp for i in rec.messages([CAMERA_INFO.name])], np.int64
        )
    camera = sync["clocks"]["camera"]
    # the synced exposure starts on the video's time axis (host = timestamp base + video time)
    fitted = (
        camera["rate"] * device_ns / 1e9 + camera["offset_s"]
        + sync["camera"]["exposure_start_offset_s"]
        + (int(sync["time_origin_ns"]) - UNIX_START_S * 10**9) / 1e9
    )  # fmt: skip
    truth = import_sources.truth
    true_camera = truth["clocks"]["camera"]
    starts = np.array([f["t_exposure_s"][0] for f in truth["frames"]])
    true_video_s = (starts - true_camera["offset_s"]) / true_camera["rate"] - clip.d0_s
    error = float(np.mean(fitted - true_video_s))
    # measured: +0.42 ms, the largest over the frames 0.91 ms (frame times in whole ms, lossy
    # frames, the IMU's noise; the same run's bags: 0.455 ms)
    assert abs(error) < 0.001, f"{error * 1e3:+.3f} ms"


# --- the log's header, and bad inputs --------------------------------------------------------


def test_the_orientation_string_is_a_signed_permutation() -> None:
    axes = orientation_axes("YxZ")
    np.testing.assert_array_equal(axes @ np.array([1.0, 2.0, 3.0]), [2.0, -1.0, 3.0])
    with pytest.raises(InputError, match="orientation 'XXZ' is not three of X, Y, Z"):
        orientation_axes("XXZ")


def test_a_header_without_a_scale_or_with_other_columns_is_refused() -> None:
    head = ["CAMERA IMU LOG", "version,1.3", "id,x", "orientation,XYZ", "tscale,0.001"]
    with pytest.raises(InputError, match="its header has no gscale line"):
        parse_header([*head, "t,gx,gy,gz"])
    with pytest.raises(InputError, match="columns t,gx,gy are not"):
        parse_header([*head, "gscale,0.001", "t,gx,gy"])
    header = parse_header([*head, "gscale,0.002", "frame_readout_time,15.5", "t,gx,gy,gz"])
    assert (header.tscale, header.gscale, header.ascale, header.lines) == (0.001, 0.002, None, 8)
    assert header.readout_s == pytest.approx(0.0155)


def _small_clip(folder: Path) -> Path:
    video = folder / "small.mp4"
    frames = [np.full((48, 64), 40 * k, np.uint8) for k in range(1, 5)]
    _write_video(video, frames, 10.0)
    return video


def test_a_gcsv_whose_header_is_not_gyroflows_is_one_line(
    tmp_path: Path,
    import_refused: Callable[..., str],
) -> None:
    video = _small_clip(tmp_path)
    bad = tmp_path / "blackbox.gcsv"
    bad.write_text("loopIteration,time,gyroADC[0],gyroADC[1],gyroADC[2]\n0,0,1,2,3\n")
    out = tmp_path / "out.mcap"
    line = import_refused(video, "--gyro", bad, "--out", out, "--exposure", "0.01")
    assert line == (
        f"lbds: error: {bad}: not a Gyroflow gyro log: its first line is "
        "'loopIteration,time,gyroADC[0],gyroADC[1]', not 'GYROFLOW IMU LOG' or "
        "'CAMERA IMU LOG'"
    )
    assert not out.exists() and not list(tmp_path.glob(".out.mcap.*"))
    line = import_refused(video, "--out", out, "--exposure", "0.01")  # no --gyro, no small.gcsv
    assert line == (
        f"lbds: error: {video}: no gyro data: no GoPro telemetry track (gpmd) in it and no gyro "
        "log beside it (small.gcsv); give its Gyroflow gyro log with --gyro FILE.gcsv"
    )


def test_without_a_timestamp_rows_before_the_first_frame_are_left_out_with_a_note(
    tmp_path: Path,
) -> None:
    video = _small_clip(tmp_path)
    log = tmp_path / "gyro.gcsv"
    t = np.arange(-100_000, 400_000, 10_000)  # µs: 10 rows before the first frame
    w = np.tile([0.1, -0.2, 0.3], (t.size, 1))
    _gcsv(log, t, w, np.tile([0.0, 0.0, G], (t.size, 1)), timestamp=False)
    summary = import_recording(video, out=tmp_path / "small.mcap", exposure_s=0.01, gyro_log=log)
    assert summary.kind == "video" and summary.topics == {"image": "small.mp4", "imu": "gyro.gcsv"}
    assert summary.counts[CAMERA_IMAGE.name] == 4 and summary.counts[IMU_TOPIC.name] == 40
    assert any("10 gyro rows before the video's first frame left out" in n for n in summary.notes)
    assert any("no camera calibration" in n for n in summary.notes)
    with Recording(tmp_path / "small.mcap") as rec:
        first = next(iter(rec.messages([IMU_TOPIC.name]))).message
        stamps = [i.message.device_timestamp for i in rec.messages([CAMERA_INFO.name])]
    assert (first.header.stamp.sec, first.header.stamp.nanosec) == (0, 0)
    assert stamps == [0, 100_000_000, 200_000_000, 300_000_000]
    assert (first.angular_velocity.x, first.angular_velocity.y) == pytest.approx(
        (0.1, -0.2), abs=GSCALE
    )


def test_topic_options_for_a_video_and_a_gyro_log_for_a_bag_are_refused(
    tmp_path: Path, import_sources: Any
) -> None:
    from lbds.dataset.importers import TopicChoice
    from lbds.schemas.errors import ConfigError

    video = _small_clip(tmp_path)
    out = tmp_path / "x.mcap"
    with pytest.raises(ConfigError, match=r"^imu: .* is a video, which has no topics") as topics:
        import_recording(video, out=out, exposure_s=0.01, choice=TopicChoice(imu="/a", pose="/b"))
    assert topics.value.parameter == "imu"
    with pytest.raises(ConfigError, match="a gyro log goes with a video source, not"):
        import_recording(import_sources.ros1, out=out, exposure_s=0.01, gyro_log=video)
    with pytest.raises(InputError, match=r"missing\.gcsv: no such file") as missing:
        import_recording(video, out=out, exposure_s=0.01, gyro_log=tmp_path / "missing.gcsv")
    assert missing.value.parameter == "gyro_log"
    assert not out.exists()


@pytest.mark.parametrize("direction", ["0", "2"])
def test_the_logs_readout_time_is_the_line_delay_of_a_top_to_bottom_shutter(
    tmp_path: Path, direction: str
) -> None:
    video = _small_clip(tmp_path)  # 48 rows
    log = video.with_suffix(".gcsv")
    head = ["CAMERA IMU LOG", "version,1.2", "id,x", "orientation,xzY", "frame_readout_time,9.6",
            f"frame_readout_direction,{direction}", "tscale,0.001", "gscale,0.001",
            "t,gx,gy,gz"]  # fmt: skip
    log.write_text("\n".join([*head, "0,100,200,300", "10,100,200,300"]) + "\n")
    summary = import_recording(video, out=tmp_path / "r.mcap", exposure_s=0.01)
    with Recording(tmp_path / "r.mcap") as rec:
        calibration = rec.metadata()[META_CALIBRATION]
        imu = [i.message for i in rec.messages([IMU_TOPIC.name])]
    # xzY: (−x, −z, y); gyro only: acceleration zero, its covariance −1 (ROS: no estimate)
    w = imu[0].angular_velocity
    assert (w.x, w.y, w.z) == pytest.approx((-0.1, -0.3, 0.2))
    assert imu[0].linear_acceleration_covariance[0] == -1.0
    if direction == "0":
        assert calibration["line_delay_s"] == pytest.approx(0.0096 / 48)
    else:
        assert calibration.get("line_delay_s", 0.0) == 0.0
        assert any("frame_readout_direction 2" in note for note in summary.notes)
