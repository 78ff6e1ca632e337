"""The sync on real cameras: lens and rolling shutter, gyro coverage, an IMU as rotation source,
``--calibration`` overrides, and the confidence interval of the camera's offset."""

import json
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from lbds.dataset.camera_sync import synchronise
from lbds.dataset.gyro_alignment import AngleTrack, align_shift, gyro_covers, pair_starts
from lbds.dataset.image_rotations import (
    RotationTracker,
    homography_rotation,
    pair_homography,
    pair_rotation,
    ray_rotation,
)
from lbds.schemas.camera import Camera
from lbds.schemas.topics import CAMERA_INFO, FOG, IMU

LBDS = str(Path(sys.executable).with_name("lbds"))

_K = np.array([[300.0, 0, 319.5], [0, 300.0, 239.5], [0, 0, 1]])
_FISHEYE = Camera(_K, np.array([0.2, -0.05, 0.01, 0.0]), "fisheye", (640, 480))


def _texture() -> np.ndarray:
    field = cv2.GaussianBlur(np.random.default_rng(2).uniform(0, 255, (128, 128)), (0, 0), 1.0)
    return ((field - field.min()) / np.ptp(field) * 200 + 20).astype(np.float32)


def _render(camera: Camera, r_wc: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(H, W) uint8 view through ``camera`` turned by ``r_wc`` of a far textured plane."""
    field = _texture()
    width, height = camera.image_size or (640, 480)
    ys, xs = np.mgrid[0:height, 0:width].astype(float)
    acc = np.zeros((height, width))
    for oy in range(2):  # 2 × 2 supersampling
        for ox in range(2):
            px = np.stack([xs + (ox + 0.5) / 2 - 0.5, ys + (oy + 0.5) / 2 - 0.5], axis=-1)
            d = camera.unproject(px) @ r_wc.T
            u = (75.0 * d[..., 0] / d[..., 2]).astype(np.float32)
            v = (75.0 * d[..., 1] / d[..., 2]).astype(np.float32)
            acc += cv2.remap(field, u, v, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    return np.clip(acc / 4 + rng.normal(0, 2, acc.shape), 0, 255).astype(np.uint8)


# --- lens model -------------------------------------------------------------------------------


def test_a_fisheye_pair_gives_its_rotation_through_the_lens_where_k_alone_does_not() -> None:
    rng = np.random.default_rng(0)
    delta = np.array([0.004, -0.006, 0.01])  # the camera turns by δ between the frames
    r_2, _ = cv2.Rodrigues(delta)
    previous, current = _render(_FISHEYE, np.eye(3), rng), _render(_FISHEYE, r_2, rng)
    for model in ("homography", "rotation"):
        found = pair_rotation(previous, current, _FISHEYE, model=model)
        assert found is not None and found.n_inliers > 200
        np.testing.assert_allclose(found.rotation, delta, atol=1e-4)
    # Measured: 3e-5 rad through the lens, 2e-3 rad by a homography through K.
    h = pair_homography(previous, current)
    assert h is None or np.max(np.abs(homography_rotation(h, _K) - delta)) > 1e-3


def test_ray_rotation_fits_bearing_vectors_with_outliers() -> None:
    rng = np.random.default_rng(5)
    rays = rng.normal(size=(300, 3)) * [0.6, 0.6, 0.2] + [0, 0, 1]
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    delta = np.array([-0.02, 0.013, 0.007])
    r_21, _ = cv2.Rodrigues(-delta)
    seen = rays @ r_21.T + rng.normal(0, 2e-4, rays.shape)
    seen[:90] = rng.normal(size=(90, 3))  # 30 % wrong tracks
    seen /= np.linalg.norm(seen, axis=1, keepdims=True)
    found = ray_rotation(rays, seen, threshold_rad=1.5e-3)
    assert found is not None
    rotation, inliers = found
    np.testing.assert_allclose(rotation, delta, atol=5e-5)
    assert not inliers[:90].any() and inliers[90:].mean() > 0.95


def test_the_tracker_reports_each_pairs_mean_row_delay() -> None:
    camera = Camera(_K, np.zeros(4), "radtan", (640, 480), line_delay_s=2e-5)
    rng = np.random.default_rng(1)
    r_2, _ = cv2.Rodrigues(np.array([0.0, 0.01, 0.0]))
    tracker = RotationTracker(camera, scale=0.5)
    tracker.add(_render(camera, np.eye(3), rng), 7)
    tracker.add(_render(camera, r_2, rng), 8)
    # at half size a row is 4e-5 s: the delay is the full-size row time
    assert tracker.camera.line_delay_s == pytest.approx(4e-5)
    delay = tracker.row_delays[8]
    assert 0.3 * 480 * 2e-5 < delay < 0.7 * 480 * 2e-5
    assert tracker.row_delays_between(np.array([7, 8])).tolist() == [delay]


def _wavy_gyro() -> AngleTrack:
    t = np.arange(0.0, 12.0, 1 / 600)
    angle = np.stack(
        [0.02 * np.sin(2 * np.pi * f * t + p) for f, p in ((5.0, 0.0), (7.0, 1.0), (9.0, 2.0))],
        axis=1,
    )
    return AngleTrack.from_fog(t, angle, np.eye(3))


def test_a_rolling_shutter_pairs_row_delay_is_part_of_the_prediction() -> None:
    gyro = _wavy_gyro()
    rng = np.random.default_rng(2)
    starts = 1.0 + np.arange(140) / 14.0
    delays = rng.uniform(0.004, 0.012, 139)  # tracks' mean row delay per pair
    windows = pair_starts(starts, delays)
    mean = gyro.window_mean(windows.ravel(), 0.03).reshape(-1, 2, 3)
    measured = mean[:, 1] - mean[:, 0] + rng.normal(0, 2e-4, (139, 3))
    fit = align_shift(gyro, measured, windows + 0.05, exposure_s=0.03, frame_period_s=1 / 14)
    assert fit.start_offset_s == pytest.approx(-0.05, abs=2e-4)
    assert fit.ci_low_s <= -0.05 <= fit.ci_high_s
    ignored = align_shift(gyro, measured, starts + 0.05, exposure_s=0.03, frame_period_s=1 / 14)
    assert ignored.start_offset_s + 0.05 > 0.004  # row 0's timing is off by the row delay


def test_gyro_covers_only_pairs_inside_the_record_with_the_margin() -> None:
    gyro = _wavy_gyro()  # 0 … 12 s
    starts = np.array([0.2, 0.6, 1.0, 10.9, 11.3, 11.7])
    covered = gyro_covers(gyro, starts, exposure_s=0.03, margin_s=0.5)
    assert covered.tolist() == [False, True, True, True, False]  # 11.7 + 0.03 + 0.5 > 12


# --- recordings -------------------------------------------------------------------------------


def _start_error_s(result: Any, truth: dict[str, Any]) -> float:
    true = truth["clocks"]["camera"]
    delay = truth["camera"]["exposure_start_offset_s"]
    starts = np.array([f["t_exposure_s"][0] for f in truth["frames"]])
    device = (starts - delay - true["offset_s"]) / true["rate"]
    fitted = result.clocks["camera"].host_time(device) + result.exposure_start_offset_s
    return float(np.max(np.abs(fitted - starts)))


@pytest.fixture(scope="module")
def robot_synced(robot_run: Any) -> Any:
    return synchronise(robot_run.recording)


def test_the_interval_covers_the_truth(robot_run: Any, robot_synced: Any) -> None:
    result = robot_synced
    ci = result.camera_exposure_start_ci_s
    assert ci is not None and ci[0] < result.camera_exposure_start_offset_s < ci[1]
    truth = robot_run.truth
    true = truth["clocks"]["camera"]["offset_s"] + truth["camera"]["exposure_start_offset_s"]
    starts = np.array([f["t_exposure_s"][0] for f in truth["frames"]])
    # compare at the frames' mean device time, where the rate error does not move the offset
    device = np.mean((starts - true) / truth["clocks"]["camera"]["rate"])
    fitted = result.clocks["camera"].rate * device + result.camera_exposure_start_offset_s
    error = fitted - (truth["clocks"]["camera"]["rate"] * device + true)
    centre = result.camera_exposure_start_offset_s
    assert ci[0] - centre <= -error <= ci[1] - centre
    assert ci[1] - ci[0] < 0.002
    document = json.loads(json.dumps(result.to_json()))
    assert document["camera"]["exposure_start_ci_s"] == pytest.approx(list(ci))
    assert document["camera"]["exposure_start_ci_level"] == 0.95
    assert document["quality"]["rotation_source"] == FOG.name


def test_a_fog_record_cut_3_s_before_the_last_frame_gives_the_same_offset(
    robot_run: Any, robot_synced: Any, rewrite_recording: Callable[..., Path], tmp_path: Path
) -> None:
    from mcap.reader import make_reader

    with robot_run.recording.open("rb") as f:
        reader = make_reader(f)
        last_frame = max(m.log_time for _, _, m in reader.iter_messages([CAMERA_INFO.name]))
    with robot_run.recording.open("rb") as f:
        fog = [(m.sequence, m.log_time) for _, _, m in make_reader(f).iter_messages([FOG.name])]
    gone = {seq for seq, t in fog if t > last_frame - 3_000_000_000}
    assert gone and len(gone) < len(fog)
    cut = rewrite_recording(
        robot_run.recording, tmp_path / "cut.mcap",
        keep=lambda topic, seq: not (topic == FOG.name and seq in gone),
    )  # fmt: skip
    result = synchronise(cut)
    frames = len(robot_run.truth["frames"])
    # 3 s of 15 fps frames and the frames whose exposure ± 20 ms reaches past the record's end
    assert 44 <= result.frames["outside_gyro"] <= 48 < frames
    assert any("frames that the FOG record" in note for note in result.notes)
    # acceptance: the same offset within 0.5 ms (measured: 0.0x ms)
    offset = result.camera_exposure_start_offset_s
    assert offset == pytest.approx(robot_synced.camera_exposure_start_offset_s, abs=5e-4)
    assert np.all(np.isnan(result.curves["gyro_after"][-40:]))  # nothing predicted past the end


_IMU_MSG = """std_msgs/Header header
geometry_msgs/Quaternion orientation
float64[9] orientation_covariance
geometry_msgs/Vector3 angular_velocity
float64[9] angular_velocity_covariance
geometry_msgs/Vector3 linear_acceleration
float64[9] linear_acceleration_covariance
================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
================================================================================
MSG: geometry_msgs/Quaternion
float64 x
float64 y
float64 z
float64 w
================================================================================
MSG: geometry_msgs/Vector3
float64 x
float64 y
float64 z
"""


def test_a_sensor_msgs_imu_topic_is_a_rotation_source(robot_run: Any, tmp_path: Path) -> None:
    """The GX1's rates republished as a ROS driver would (host-clock stamps, sensor_msgs/Imu)."""
    from mcap.reader import make_reader
    from mcap.writer import CompressionType, Writer
    from mcap_ros2._dynamic import serialize_dynamic

    from lbds.dataset.sync_streams import fit_sensor_clocks
    from lbds.schemas.recording.reader import Recording
    from lbds.schemas.recording.streams import read_sensor_streams
    from lbds.schemas.topics import META_RUN

    with Recording(robot_run.recording) as rec:
        meta = rec.metadata()
        streams = read_sensor_streams(rec)
    origin = int(meta[META_RUN]["time_origin_ns"])
    imu_fit = fit_sensor_clocks(streams, origin, [])["imu"]
    assert streams.gx1 is not None
    sample_s = imu_fit.host_time(streams.gx1.sample_s)
    encode = serialize_dynamic("sensor_msgs/msg/Imu", _IMU_MSG)["sensor_msgs/msg/Imu"]
    out = tmp_path / "ros-imu.mcap"
    with robot_run.recording.open("rb") as src, out.open("wb") as dst:
        reader = make_reader(src)
        writer = Writer(dst, compression=CompressionType.ZSTD)
        writer.start(profile="ros2", library="lbds tests")
        summary = reader.get_summary()
        assert summary is not None
        schemas = {
            i: writer.register_schema(s.name, s.encoding, s.data)
            for i, s in summary.schemas.items()
        }
        channels = {
            i: writer.register_channel(c.topic, c.message_encoding, schemas[c.schema_id])
            for i, c in summary.channels.items()
        }
        imu_schema = writer.register_schema("sensor_msgs/msg/Imu", "ros2msg", _IMU_MSG.encode())
        imu_channel = writer.register_channel("/imu/data", "cdr", imu_schema)
        for record in reader.iter_metadata():
            writer.add_metadata(record.name, record.metadata)
        for _, channel, message in reader.iter_messages(log_time_order=True):
            if channel.topic not in (FOG.name, IMU.name):
                writer.add_message(
                    channels[channel.id], message.log_time, message.data,
                    message.publish_time, message.sequence,
                )  # fmt: skip
        for k, (t_s, log_ns) in enumerate(zip(sample_s, streams.gx1.log_time_ns, strict=True)):
            stamp = origin + round(t_s * 1e9)
            w = streams.gx1.angular_velocity_rad_s[k]
            data = encode(
                {
                    "header": {"stamp": {"sec": stamp // 10**9, "nanosec": stamp % 10**9},
                               "frame_id": "imu"},
                    "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    "orientation_covariance": [0.0] * 9,
                    "angular_velocity": {"x": w[0], "y": w[1], "z": w[2]},
                    "angular_velocity_covariance": [0.0] * 9,
                    "linear_acceleration": {"x": 0.0, "y": 0.0, "z": 0.0},
                    "linear_acceleration_covariance": [0.0] * 9,
                }
            )  # fmt: skip
            writer.add_message(imu_channel, int(log_ns), data, int(log_ns), k)
        writer.finish()
    # no FOG, no GX1, one Imu topic: the one rule takes it without being told (rotated by
    # R_camera_imu, the calibration having no R_camera_imu_data), as it does when named
    result = synchronise(out)
    assert result.rotation_source == "/imu/data" and result.timing_model == "gyro"
    assert _start_error_s(result, robot_run.truth) < 0.001
    assert synchronise(out, gyro_topic="/imu/data") == result
    # … and exports by the same rule, its rotation from /imu/data
    import h5py

    from lbds.dataset.export import export_split

    summary = export_split([out], split="SensoRHex", out=tmp_path / "imu.h5")
    assert summary.sequences["ros-imu"] > 50
    with h5py.File(summary.path) as split:
        motion = split["sequences/ros-imu/motion"]
        assert "imu_data" in motion and "fog" not in motion


def test_lbds_sync_times_a_fisheye_rolling_shutter_run_with_its_true_calibration(
    tmp_path: Path,
) -> None:
    """The virtual rig's fisheye with a 20 ms readout; the recording holds the drawn pinhole.

    Measured on 8 s of sensorhex-22 seed 1: the recorded pinhole calibration is refused
    (correlation 0.68, the shift 11 ms off), the true lens and rolling shutter give 0.12 ms
    (mid-run +0.08 ms inside its interval), the true lens without the row delay 10.4 ms off.
    """
    import subprocess

    import yaml

    from lbds.acquire.virtual_rig.scenarios import scenario
    from lbds.acquire.virtual_rig.simulate import simulate

    run = scenario("sensorhex-22", duration_s=4.0, lens="fisheye", readout_s=0.02)
    recording = tmp_path / "fisheye.mcap"
    truth = json.loads(simulate(run, out=recording, seed=1).truth.read_text())
    calibration = tmp_path / "true.yaml"
    calibration.write_text(yaml.safe_dump(truth["calibration"]))
    assert truth["calibration"]["lens_model"] == "fisheye"
    out = tmp_path / "fisheye.sync.json"
    done = subprocess.run(
        [LBDS, "sync", str(recording), "--out", str(out), "--calibration", str(calibration)],
        capture_output=True, text=True, timeout=600, check=False,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    document = json.loads(out.read_text())
    true = truth["clocks"]["camera"]
    starts = np.array([f["t_exposure_s"][0] for f in truth["frames"]])
    device = (starts - truth["camera"]["exposure_start_offset_s"] - true["offset_s"]) / true["rate"]
    clock = document["clocks"]["camera"]
    fitted = (
        clock["rate"] * device + clock["offset_s"] + document["camera"]["exposure_start_offset_s"]
    )
    assert np.max(np.abs(fitted - starts)) < 0.0005
    # without the row delay the exposure is placed half a readout late
    ignored = dict(truth["calibration"], line_delay_s=0.0)
    result = synchronise(recording, calibration=ignored)
    error = result.clocks["camera"].host_time(device) + result.exposure_start_offset_s - starts
    assert np.median(error) > 0.005
