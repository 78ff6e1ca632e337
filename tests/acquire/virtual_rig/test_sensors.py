"""The virtual rig's sensors have Table 4.2's rates, ranges and noise, on their own clocks."""

import numpy as np
from scipy.spatial.transform import Rotation

from lbds.acquire.virtual_rig.frames import R_CAMERA_FOG
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.streams import SensorStreams, read_sensor_streams


def _streams(run) -> SensorStreams:
    with Recording(run.recording) as recording:
        return read_sensor_streams(recording)


def _rate(log_time_ns: np.ndarray) -> float:
    return (log_time_ns.size - 1) / ((log_time_ns[-1] - log_time_ns[0]) / 1e9)


def test_streams_run_at_their_rates(robot_run) -> None:
    streams = _streams(robot_run)
    fog, imu, camera, mocap = streams.fog, streams.gx1, streams.camera, streams.mocap
    assert fog is not None and imu is not None and camera is not None and mocap is not None
    assert abs(_rate(fog.log_time_ns) / 600 - 1) < 0.01
    assert abs(_rate(imu.log_time_ns) / 333.33 - 1) < 0.01
    true_fps = robot_run.truth["camera"]["true_frame_rate_hz"]
    assert true_fps != robot_run.truth["camera"]["nominal_frame_rate_hz"]
    assert abs(_rate(camera.log_time_ns) / true_fps - 1) < 0.01
    span = mocap.frame_number[-1] - mocap.frame_number[0]
    received_fraction = (mocap.frame_number.size - 1) / span
    assert abs(_rate(mocap.log_time_ns) / (120 * received_fraction) - 1) < 0.01
    assert 0.8 < received_fraction < 0.97  # about 10 % lost (§4.4)


def test_device_clocks_map_onto_host_time_as_the_truth_says(robot_run) -> None:
    """Receive stamps lag the true event times by a small, one-sided latency."""
    clocks = robot_run.truth["clocks"]
    origin = robot_run.truth["time_origin_ns"]
    streams = _streams(robot_run)
    fog, info = streams.fog, streams.camera
    assert fog is not None and info is not None
    t_true = clocks["fog"]["rate"] * fog.counter / 600 + clocks["fog"]["offset_s"]
    latency = (fog.log_time_ns - origin) / 1e9 - t_true
    assert latency.min() > 0 and np.median(latency) < 0.003
    t_stamp = (
        clocks["camera"]["rate"] * info.device_timestamp / info.tick_hz
        + clocks["camera"]["offset_s"]
    )
    starts = np.array([f["t_exposure_s"][0] for f in robot_run.truth["frames"]])
    offset = robot_run.truth["camera"]["exposure_start_offset_s"]
    assert np.allclose(starts - t_stamp, offset, atol=2e-9)


def test_imu_words_stay_in_range_and_have_mems_noise(robot_run) -> None:
    imu = _streams(robot_run).gx1
    assert imu is not None
    assert np.abs(imu.gyro_counts).max() <= 32767
    assert np.abs(np.rad2deg(imu.angular_velocity_rad_s)).max() <= 300.0
    assert np.abs(imu.acceleration_g).max() <= 5.0
    # at 8 cm/s the motion is smooth at 333 Hz: second differences are mostly noise
    noise = np.diff(np.rad2deg(imu.angular_velocity_rad_s), 2, axis=0).std(axis=0) / np.sqrt(6)
    assert np.all((noise > 0.4) & (noise < 0.65))  # 0.5 °/s per sample
    gravity = np.linalg.norm(imu.acceleration_g, axis=1).mean()
    assert abs(gravity - 1.0) < 0.03


def test_fog_follows_the_true_rotation_with_fog_grade_noise(robot_run) -> None:
    fog = _streams(robot_run).fog
    assert fog is not None
    clock = robot_run.truth["clocks"]["fog"]
    t = clock["rate"] * fog.counter / 600 + clock["offset_s"]
    rate_fog = np.diff(fog.angle_rad, axis=0) / np.diff(t)[:, None]
    t_mid = 0.5 * (t[1:] + t[:-1])
    a = robot_run.arrays
    r = Rotation.from_quat(a["q_wc_xyzw"])
    omega_c = (r[:-1].inv() * r[1:]).as_rotvec() / np.diff(a["t_s"])[:, None]
    omega_fog = omega_c @ R_CAMERA_FOG  # camera → FOG axes
    t_truth = 0.5 * (a["t_s"][1:] + a["t_s"][:-1])
    truth = np.stack([np.interp(t_mid, t_truth, omega_fog[:, i]) for i in range(3)], axis=1)
    inside = (t_mid > 0.1) & (t_mid < t_truth[-1] - 0.1)
    error = np.rad2deg(rate_fog[inside] - truth[inside])
    assert np.sqrt(np.mean(error**2)) < 0.05  # °/s: an order below the MEMS gyro's 0.5
