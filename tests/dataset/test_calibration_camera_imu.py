"""Camera–gyro calibration (issue 11, deliverable 3) on a synthetic rig with a known answer.

A board is seen by a distorted camera that turns smoothly about all three axes; the gyro reads
the camera's rate turned into its own axes, plus a bias and noise, stamped ``time_offset_s``
later than the camera (``t_gyro = t_camera + time_offset_s``).
"""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lbds.acquire import messages
from lbds.dataset.calibration import camera_imu_inputs
from lbds.dataset.calibration.camera_imu import (
    CalibrationRefusedError,
    calibrate_camera_gyro,
    calibrate_views_gyro,
)
from lbds.dataset.calibration.detections import Detections, View
from lbds.dataset.calibration.gyro_series import read_gyro_csv, stream_name
from lbds.dataset.calibration.view_poses import view_poses
from lbds.schemas import topics
from lbds.schemas.camera import Camera
from lbds.schemas.errors import InputError
from lbds.schemas.recording.writer import RecordingWriter

ORIGIN_NS = 1_700_000_000_000_000_000
CAMERA = Camera(
    np.array([[400.0, 0.0, 320.0], [0.0, 400.0, 240.0], [0.0, 0.0, 1.0]]),
    np.array([-0.25, 0.07, 0.0002, -0.0001]),
    "radtan",
    (640, 480),
)
R_CAMERA_GYRO = Rotation.from_euler("xyz", [12.0, -95.0, 33.0], degrees=True).as_matrix()
BIAS = np.array([0.012, -0.02, 0.031])
OFFSET_S = 0.0137
#: Board: 7 × 6 corners, 6 cm apart, centred on the target origin.
_c, _r = np.meshgrid(np.arange(7), np.arange(6))
BOARD = np.stack([(_c.ravel() - 3) * 0.06, (_r.ravel() - 2.5) * 0.06, np.zeros(_c.size)], axis=1)
DISTANCE_M = 0.8


def _rotvec(t: np.ndarray, axes: str) -> np.ndarray:
    """A smooth orientation path (rotation vectors (T, 3), rad) turning about the given axes."""
    amplitude = {"x": 0.35, "y": 0.3, "z": 0.4}
    freq = {"x": (0.53, 1.31), "y": (0.71, 1.07), "z": (0.37, 1.61)}
    out = np.zeros((t.size, 3))
    for k, axis in enumerate("xyz"):
        if axis in axes:
            f1, f2 = freq[axis]
            out[:, k] = amplitude[axis] * (
                0.6 * np.sin(2 * np.pi * f1 * t + k) + 0.4 * np.sin(2 * np.pi * f2 * t + 2 * k)
            )
    return out


def _orientation(t: np.ndarray, axes: str) -> Rotation:
    """R_target_camera(t): the camera looking at the board, turned by the path."""
    base = Rotation.from_euler("x", 180.0, degrees=True)  # camera z towards the board
    return base * Rotation.from_rotvec(_rotvec(t, axes))


def _camera_rate(t: np.ndarray, axes: str, h: float = 1e-5) -> np.ndarray:
    """ω in camera axes (T, 3): log(R(t − h)ᵀ R(t + h)) / 2h."""
    return (_orientation(t - h, axes).inv() * _orientation(t + h, axes)).as_rotvec() / (2 * h)


def _centre(t: np.ndarray, axes: str, sway_m: float = 0.0) -> np.ndarray:
    """The camera's centre (T, 3) in target axes: on a sphere around the board's centre, looking
    at it, swayed sideways by up to ``sway_m``."""
    R = _orientation(t, axes).as_matrix()
    sway = sway_m * np.stack([np.sin(2 * np.pi * 1.3 * t), np.cos(2 * np.pi * 0.9 * t)], axis=1)
    return -R @ np.array([0.0, 0.0, DISTANCE_M]) + np.pad(sway, ((0, 0), (0, 1)))


def _seen(t: np.ndarray, axes: str, sway_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Each board corner k (M,) in the image of the camera at instant t[k]."""
    R = _orientation(t, axes).as_matrix()  # (M, 3, 3) camera → target axes
    return CAMERA.project(np.einsum("kji,kj->ki", R, BOARD - _centre(t, axes, sway_m)))


def synthetic_rig(
    *, axes: str = "xyz", duration_s: float = 10.0, fps: float = 20.0, seed: int = 1,
    pixel_noise: float = 0.1, gyro_noise: float = 0.003, gyro_hz: float = 200.0,
    bias: np.ndarray = BIAS, line_delay_s: float = 0.0, sway_m: float = 0.0,
) -> tuple[list[View], np.ndarray, np.ndarray]:  # fmt: skip
    """Views of the board (camera clock) and gyro samples (t_s from ORIGIN_NS on the gyro's
    clock, ω (N, 3)). With ``line_delay_s`` each corner is where the camera was at its row's
    instant (a rolling shutter; the camera circles the board, so it also moves)."""
    rng = np.random.default_rng(seed)
    t_views = np.arange(1.0, 1.0 + duration_s, 1.0 / fps)
    views = []
    for t in t_views:
        pixels, in_front = _seen(np.full(len(BOARD), t), axes, sway_m)
        for _ in range(4 if line_delay_s > 0 else 0):  # each corner at its own row's instant
            pixels, in_front = _seen(t + pixels[:, 1] * line_delay_s, axes, sway_m)
        inside = (
            in_front & (pixels[:, 0] > 0) & (pixels[:, 0] < 639) & (pixels[:, 1] > 0)
            & (pixels[:, 1] < 479)
        )  # fmt: skip
        noisy = pixels[inside] + rng.normal(0.0, pixel_noise, (int(inside.sum()), 2))
        views.append(View(ORIGIN_NS + round(t * 1e9), noisy, BOARD[inside], np.flatnonzero(inside)))
    t_gyro = np.arange(0.0, duration_s + 2.0, 1.0 / gyro_hz)
    omega_camera = _camera_rate(t_gyro - OFFSET_S, axes)  # the gyro at t shows t − offset
    omega = omega_camera @ R_CAMERA_GYRO + bias + rng.normal(0.0, gyro_noise, omega_camera.shape)
    return views, t_gyro, omega


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.rad2deg(Rotation.from_matrix(a.T @ b).magnitude()))


def test_recovers_rotation_offset_and_bias() -> None:
    views, t_gyro, omega = synthetic_rig()
    poses = view_poses(views, CAMERA, origin_ns=ORIGIN_NS)
    assert poses.t_s.size == len(views) and np.median(poses.rms_px) < 0.3
    result = calibrate_camera_gyro(poses.t_s, poses.R_target_camera, t_gyro, omega, seed=3)
    error_deg = _angle_deg(result.R_camera_gyro, R_CAMERA_GYRO)
    assert error_deg < 0.1, error_deg
    assert abs(result.time_offset_s - OFFSET_S) < 0.2e-3, result.time_offset_s
    assert np.all(np.abs(result.gyro_bias_rad_s - BIAS) < 2e-3), result.gyro_bias_rad_s
    # The uncertainties are honest: the errors lie within 4σ, and σ is small.
    assert abs(result.time_offset_s - OFFSET_S) < 4 * result.time_offset_sigma_s + 2e-5
    assert np.all(np.abs(result.gyro_bias_rad_s - BIAS) < 4 * result.gyro_bias_sigma_rad_s + 1e-4)
    assert 0 < np.max(result.rotation_sigma_deg) < 0.1
    assert result.bootstrap_resamples == 200 and result.bootstrap_sigma
    assert result.pairs_used >= len(views) - 5 and result.views_used >= len(views) - 3
    assert result.peak_ratio > 3 and result.excitation > 0.1


def test_a_large_bias_is_removed_inside_the_integration() -> None:
    """A bias taken out after the integration (ΔR_gyro · Exp(−b Δt)) turns the fitted rotation
    by about ½ Δt |b| about b (here 0.3°); taken out inside it, the rotation stays exact."""
    bias = np.array([0.05, -0.08, 0.2])
    views, t_gyro, omega = synthetic_rig(bias=bias, seed=4)
    poses = view_poses(views, CAMERA, origin_ns=ORIGIN_NS)
    result = calibrate_camera_gyro(poses.t_s, poses.R_target_camera, t_gyro, omega, bootstrap=0)
    error_deg = _angle_deg(result.R_camera_gyro, R_CAMERA_GYRO)
    assert error_deg < 0.08, error_deg
    assert np.all(np.abs(result.gyro_bias_rad_s - bias) < 2e-3), result.gyro_bias_rad_s


def test_refuses_a_rotation_about_one_axis() -> None:
    views, t_gyro, omega = synthetic_rig(axes="y")
    poses = view_poses(views, CAMERA, origin_ns=ORIGIN_NS)
    with pytest.raises(CalibrationRefusedError, match="every axis") as caught:
        calibrate_camera_gyro(poses.t_s, poses.R_target_camera, t_gyro, omega, bootstrap=0)
    assert "eigenvalue" in str(caught.value) and "\n" not in str(caught.value)


def test_refuses_a_gyro_that_does_not_move_with_the_camera() -> None:
    views, _, _ = synthetic_rig(seed=1)
    rng = np.random.default_rng(9)
    t_gyro = np.arange(0.0, 10.0, 1.0 / 200.0)
    omega = rng.normal(0.0, 0.5, (t_gyro.size, 3))  # another rig's motion: no shared pattern
    poses = view_poses(views, CAMERA, origin_ns=ORIGIN_NS)
    with pytest.raises(CalibrationRefusedError, match="no distinct minimum"):
        calibrate_camera_gyro(poses.t_s, poses.R_target_camera, t_gyro, omega, bootstrap=0)


def test_refuses_too_few_views() -> None:
    views, t_gyro, omega = synthetic_rig(duration_s=0.5)
    poses = view_poses(views, CAMERA, origin_ns=ORIGIN_NS)
    with pytest.raises(CalibrationRefusedError, match=r"only 10 views .* at least 20"):
        calibrate_camera_gyro(poses.t_s, poses.R_target_camera, t_gyro, omega)


def test_rolling_shutter_poses_are_solved_with_the_gyro() -> None:
    """A 38 ms readout of a camera that turns and sways 0.3 m: the first-order correction of
    the views (image velocity from the neighbouring frames) leaves the rotation 0.47° and the
    offset 0.3 ms off; solving the poses with the gyro's rotation within each frame (and the
    centres' parabola through neighbouring views) brings them to 0.21° and 0.006 ms here."""
    line_delay_s = 8e-5
    views, t_gyro, omega = synthetic_rig(line_delay_s=line_delay_s, sway_m=0.3)
    rolling = Camera(CAMERA.camera_matrix, CAMERA.distortion, "radtan", (640, 480), line_delay_s)
    poses = view_poses(views, rolling, origin_ns=ORIGIN_NS)
    first_order = calibrate_camera_gyro(
        poses.t_s, poses.R_target_camera, t_gyro, omega, bootstrap=0
    )
    assert _angle_deg(first_order.R_camera_gyro, R_CAMERA_GYRO) > 0.4
    assert abs(first_order.time_offset_s - OFFSET_S) > 0.2e-3
    found = calibrate_views_gyro(views, rolling, t_gyro, omega, origin_ns=ORIGIN_NS, bootstrap=0)
    assert found.rolling_shutter is not None and found.rolling_shutter.iterations > 1
    assert found.rolling_shutter.rms_after < found.rolling_shutter.rms_before
    assert found.rolling_shutter.rms_after < 0.12  # the corners' noise is 0.1 px
    result = found.calibration
    assert _angle_deg(result.R_camera_gyro, R_CAMERA_GYRO) < 0.3
    assert abs(result.time_offset_s - OFFSET_S) < 0.05e-3
    assert np.all(np.abs(result.gyro_bias_rad_s - BIAS) < 2e-3), result.gyro_bias_rad_s
    # Global shutter: one fit on the PnP poses, nothing solved again.
    views, t_gyro, omega = synthetic_rig()
    found = calibrate_views_gyro(views, CAMERA, t_gyro, omega, origin_ns=ORIGIN_NS, bootstrap=0)
    assert found.rolling_shutter is None
    assert _angle_deg(found.calibration.R_camera_gyro, R_CAMERA_GYRO) < 0.1


def test_view_poses_drop_sparse_views_and_time_rolling_shutter_rows() -> None:
    views, _, _ = synthetic_rig(duration_s=1.0)
    sparse = View(views[0].t_ns + 1, views[0].image_points[:5], views[0].object_points[:5],
                  views[0].ids[:5])  # fmt: skip
    rolling = Camera(CAMERA.camera_matrix, CAMERA.distortion, "radtan", (640, 480), 2e-5)
    poses = view_poses([*views, sparse], rolling, origin_ns=ORIGIN_NS)
    assert poses.dropped_few_points == 1 and poses.t_s.size == len(views)
    expected = np.array(
        [(v.t_ns - ORIGIN_NS) / 1e9 + np.mean(v.image_points[:, 1]) * 2e-5 for v in views]
    )
    np.testing.assert_allclose(poses.t_s, expected, atol=1e-12)
    # The poses themselves (these views are rendered with a global shutter): the camera's
    # orientation within a fraction of a degree (0.1 px noise on a 36 cm board at 0.8 m: planar
    # PnP trades some rotation for translation).
    poses = view_poses(views, CAMERA, origin_ns=ORIGIN_NS)
    truth = _orientation(np.array([(v.t_ns - ORIGIN_NS) / 1e9 for v in views]), "xyz")
    error = (truth.inv() * Rotation.from_matrix(poses.R_target_camera)).magnitude()
    assert np.rad2deg(np.median(error)) < 0.1 and np.rad2deg(error.max()) < 0.3


def test_gyro_csv_reader(tmp_path: Path) -> None:
    good = tmp_path / "imu.csv"
    good.write_text("#ts,wx,wy,wz,ax,ay,az\n2000,0.1,0.2,0.3,0,0,9.8\n1000,1,2,3,0,0,9.8\n")
    series = read_gyro_csv(good, origin_ns=0)
    np.testing.assert_allclose(series.t_s, [1e-6, 2e-6])
    np.testing.assert_allclose(series.omega, np.array([[1.0, 2.0, 3.0], [0.1, 0.2, 0.3]]))
    assert series.stream == "imu"
    assert [stream_name(t) for t in ("/fog", "/imu/raw", "/vectornav/imu")] == [
        "fog", "imu", "vectornav_imu",
    ]  # fmt: skip
    bad = tmp_path / "bad.csv"
    bad.write_text("#ts,wx,wy\n1,2,3\n")
    with pytest.raises(InputError, match=r"bad.csv: not a gyro CSV \(no column wz"):
        read_gyro_csv(bad)
    bad.write_text("ts,wx,wy,wz\n1,2,3,4\n2,x,3,4\n")
    with pytest.raises(InputError, match="line 3 of the gyro CSV is not numeric"):
        read_gyro_csv(bad)
    for stamp in ("99999999999999999999999", "-5"):  # issue 23 row N: beyond int64, negative
        bad.write_text(f"ts,wx,wy,wz\n1,2,3,4\n{stamp},1,3,4\n")
        with pytest.raises(InputError, match=f"line 3 of the gyro CSV: time stamp {stamp} is not"):
            read_gyro_csv(bad)


def test_a_recording_on_the_rig_timeline(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """FOG and frame info of a recording, each with its own clock and one-sided host latency:
    the views and the FOG are put on the rig timeline, and the offset and R_camera_fog found."""
    views, t_gyro, omega = synthetic_rig(gyro_hz=600.0, duration_s=8.0)
    rng = np.random.default_rng(4)
    host_offset_s = 0.3  # host time of motion time 0, for both device clocks below
    path = tmp_path / "run.mcap"
    steps = 0.5 * (omega[1:] + omega[:-1]) * np.diff(t_gyro)[:, None]
    angles = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
    with RecordingWriter(path) as writer:
        writer.add_metadata("lbds.run", {"time_origin_ns": ORIGIN_NS})
        writer.add_metadata("lbds.rig", {"devices": {"fog": {"rate_hz": 600.0}}})
        for k, (t, angle) in enumerate(zip(t_gyro, angles, strict=True)):
            latency = 0.0 if k % 50 == 0 else rng.exponential(0.002)
            host_ns = ORIGIN_NS + round((t + host_offset_s + latency) * 1e9)
            message = messages.fog_sample(
                host_ns=host_ns, counter=k & 0xFFFF, counter_unwrapped=k,
                angle_counts=[0, 0, 0], angle_rad=angle.tolist(),
            )  # fmt: skip
            writer.write(topics.FOG, message, log_time_ns=host_ns)
        for j, view in enumerate(views):
            t = (view.t_ns - ORIGIN_NS) / 1e9
            latency = 0.02 + (0.0 if j % 10 == 0 else rng.uniform(0.0, 0.004))
            host_ns = ORIGIN_NS + round((t + host_offset_s + latency) * 1e9)
            message = messages.camera_frame_info(
                host_ns=host_ns, frame_id=j, device_timestamp=round(t * 1e9) + 7 * 10**9,
                timestamp_tick_hz=10**9, exposure_s=0.005, gain_db=0.0, frame_rate_hz=20.0,
                trigger_mode="free_run", pixel_format="Mono8",
            )  # fmt: skip
            writer.write(topics.CAMERA_INFO, message, log_time_ns=host_ns, sequence=j)
    framed = [View(v.t_ns, v.image_points, v.object_points, v.ids, j) for j, v in enumerate(views)]
    monkeypatch.setattr(
        camera_imu_inputs, "read_recording_views",
        lambda *_a, **_k: Detections(framed, (640, 480), str(path)),
    )  # fmt: skip
    inputs = camera_imu_inputs.recording_inputs(
        path, target="checkerboard:7x6:0.06", gyro_topic=None
    )
    assert inputs.gyro.stream == "fog" and len(inputs.views) == len(views)
    poses = view_poses(inputs.views, CAMERA, origin_ns=0, times_s=inputs.view_times_s)
    result = calibrate_camera_gyro(
        poses.t_s, poses.R_target_camera, inputs.gyro.t_s, inputs.gyro.omega, bootstrap=50
    )
    # The camera map's envelope keeps the frames' 20 ms transfer latency: the offset is relative
    # to the frames' stamps mapped onto the rig timeline.
    expected_s = OFFSET_S - 0.02
    assert abs(result.time_offset_s - expected_s) < 0.3e-3, (result.time_offset_s, expected_s)
    assert _angle_deg(result.R_camera_gyro, R_CAMERA_GYRO) < 0.15, result.R_camera_gyro
    assert _angle_deg(result.R_camera_gyro, R_CAMERA_GYRO) < 0.15
    assert np.all(np.abs(result.gyro_bias_rad_s - BIAS) < 3e-3)


def test_views_farther_apart_than_the_offset_search_are_refused() -> None:
    views, t_gyro, omega = synthetic_rig(duration_s=30.0, fps=1.0)
    poses = view_poses(views, CAMERA, origin_ns=ORIGIN_NS)
    with pytest.raises(CalibrationRefusedError, match=r"the views are 1\.000 s apart \(median\), "
                       r"longer than the time offset's search ±0\.5 s"):  # fmt: skip
        calibrate_camera_gyro(poses.t_s, poses.R_target_camera, t_gyro, omega)
