"""Synchronisation of a simulated SensoRHex run against its ground truth, and the pure parts."""

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate
from lbds.dataset.camera_sync import SyncResult, synchronise
from lbds.dataset.gyro_alignment import AngleTrack, align_shift
from lbds.dataset.image_rotations import RotationTracker, homography_rotation, pair_homography
from lbds.dataset.sync_streams import fit_sensor_clocks
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.streams import read_sensor_streams
from lbds.schemas.topics import META_RUN


@pytest.fixture(scope="module")
def simulated(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    out = tmp_path_factory.mktemp("sync") / "r.mcap"
    result = simulate(scenario("sensorhex-35", duration_s=10.0), out=out, seed=3)
    return out, json.loads(Path(result.truth).read_text())


@pytest.fixture(scope="module")
def synced(simulated: tuple[Path, dict[str, Any]]) -> tuple[SyncResult, dict[str, Any]]:
    out, truth = simulated
    return synchronise(out), truth


def _map_error_s(result: SyncResult, truth: dict[str, Any], stream: str) -> float:
    """Largest host-time error of a stream's map over the run (camera: of the exposure start)."""
    true = truth["clocks"][stream]
    host = np.linspace(0.0, truth["frames"][-1]["t_exposure_s"][1], 64)
    device = (host - true["offset_s"]) / true["rate"]
    fitted = result.clocks[stream].host_time(device)
    if stream == "camera":
        fitted = fitted + result.exposure_start_offset_s
        host = host + truth["camera"]["exposure_start_offset_s"]
    return float(np.max(np.abs(fitted - host)))


def test_camera_exposure_start_within_a_millisecond(
    synced: tuple[SyncResult, dict[str, Any]],
) -> None:
    result, truth = synced
    # Measured on this run: 0.06 ms, rate 8 ppm (bench target 0.5 ms, 50 ppm).
    assert _map_error_s(result, truth, "camera") < 0.001
    assert abs(result.clocks["camera"].rate - truth["clocks"]["camera"]["rate"]) < 100e-6
    starts = np.array([f["t_exposure_s"][0] for f in truth["frames"]])
    assert result.shift is not None
    assert result.shift.correlation > 0.9
    assert result.shift.peak_ratio > 3.0
    assert result.camera_latency_s == pytest.approx(0.028, abs=0.002)  # the virtual transfer
    assert result.exposure_s == pytest.approx(truth["camera"]["exposure_s"])
    assert result.frame_rate_hz == pytest.approx(truth["camera"]["true_frame_rate_hz"], rel=1e-3)
    assert starts.size == 148


@pytest.mark.parametrize("stream", ["fog", "imu", "mocap"])
def test_sensor_maps_within_two_milliseconds(
    synced: tuple[SyncResult, dict[str, Any]], stream: str
) -> None:
    result, truth = synced
    assert _map_error_s(result, truth, stream) < 0.002
    assert abs(result.clocks[stream].rate - truth["clocks"][stream]["rate"]) < 50e-6
    assert result.fits[stream].n_points > 100


def test_result_serialises_like_the_truth(synced: tuple[SyncResult, dict[str, Any]]) -> None:
    result, truth = synced
    out = json.loads(json.dumps(result.to_json()))
    assert set(out["clocks"]) == set(truth["clocks"])
    assert set(out["clocks"]["camera"]) == {"offset_s", "rate"}
    assert out["time_origin_ns"] == truth["time_origin_ns"]


def test_homography_of_a_small_rotation_gives_it_back() -> None:
    k = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    delta = np.array([0.01, -0.02, 0.015])
    r_21, _ = cv2.Rodrigues(-delta)  # camera turned by +delta: points move by exp(-delta)
    h = k @ r_21 @ np.linalg.inv(k)
    np.testing.assert_allclose(homography_rotation(2.0 * h, k), delta, atol=1e-6)


_K_HALF = np.array([[860.0, 0, 319.5], [0, 860.0, 239.5], [0, 0, 1]])  # half-size SensoRHex


def _rotated_pair(
    texture: Any, delta: np.ndarray, rng: np.random.Generator, noise: float = 2.0
) -> tuple[np.ndarray, np.ndarray]:
    """(480, 640) uint8 views of ``texture(u, v)`` before and after the camera turns by delta."""
    r_21, _ = cv2.Rodrigues(-delta)
    views = []
    for h in (np.eye(3), _K_HALF @ r_21 @ np.linalg.inv(_K_HALF)):
        ys, xs = np.mgrid[0:480, 0:640].astype(float)
        acc = np.zeros((480, 640))
        for oy in range(4):  # 4 × 4 supersampling: the sensor integrates each pixel
            for ox in range(4):
                pts = np.stack([xs + (ox + 0.5) / 4 - 0.5, ys + (oy + 0.5) / 4 - 0.5, 1 + 0 * xs])
                src = np.einsum("ij,jhw->ihw", np.linalg.inv(h), pts)
                acc += texture(src[0] / src[2], src[1] / src[2])
        image = acc / 16 + rng.normal(0.0, noise, acc.shape)
        views.append(np.clip(image, 0, 255).astype(np.uint8))
    return views[0], views[1]


def test_pair_homography_tracks_a_sharp_fine_checkerboard() -> None:
    # 10.5 px squares (the simulated SensoRHex board at half size): a deep pyramid's coarse
    # levels are flat grey and start LK periods off, so it loses such sharp frames (with depth
    # 4 alone, sensorhex-22 seed 2 at 14 fps lost 38 % of its pairs, the start was 0.8 ms off).
    def board(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        return 20.0 + 180.0 * ((np.floor(u / 10.5) + np.floor(v / 10.5)) % 2)

    rng = np.random.default_rng(0)
    for delta in (np.array([1.1e-3, -1.8e-3, -3.7e-3]), np.array([-2.5e-3, 3.6e-3, 3.8e-3])):
        previous, current = _rotated_pair(board, delta, rng)
        h = pair_homography(previous, current)
        assert h is not None
        np.testing.assert_allclose(homography_rotation(h, _K_HALF), delta, atol=2e-4)
        deep = pair_homography(previous, current, pyramid_levels=(4,))
        assert deep is None or np.max(np.abs(homography_rotation(deep, _K_HALF) - delta)) > 1e-3


def test_pair_homography_falls_back_to_a_deep_pyramid_for_fast_motion() -> None:
    # 39 px between frames on a random texture: beyond a shallow pyramid, within a deep one.
    field = cv2.GaussianBlur(np.random.default_rng(2).uniform(0, 255, (128, 128)), (0, 0), 1.0)
    field = ((field - field.min()) / np.ptp(field) * 200 + 20).astype(np.float32)

    def texture(u: np.ndarray, v: np.ndarray) -> np.ndarray:
        cells = (u / 6).astype(np.float32), (v / 6).astype(np.float32)
        return np.asarray(
            cv2.remap(field, *cells, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP), dtype=float
        )

    delta = np.array([0.0, 0.045, 0.002])
    previous, current = _rotated_pair(texture, delta, np.random.default_rng(3))
    shallow = pair_homography(previous, current, pyramid_levels=(1,))
    assert shallow is None or np.max(np.abs(homography_rotation(shallow, _K_HALF) - delta)) > 3e-4
    h = pair_homography(previous, current)
    assert h is not None
    np.testing.assert_allclose(homography_rotation(h, _K_HALF), delta, atol=2e-4)


def test_align_shift_finds_a_known_shift_with_outliers() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 12.0, 1 / 600)
    angle = np.stack(
        [0.02 * np.sin(2 * np.pi * f * t + p) for f, p in ((5.0, 0.0), (7.0, 1.0), (9.0, 2.0))],
        axis=1,
    )
    gyro = AngleTrack.from_fog(t, angle, np.eye(3))
    true_starts = 1.0 + np.arange(140) / 14.0
    measured = gyro.window_mean(true_starts, 0.03)
    measured = np.diff(measured, axis=0) + rng.normal(0, 2e-4, (139, 3))
    measured[::17] = rng.normal(0, 0.02, measured[::17].shape)  # tracking failures
    measured[5] = np.nan
    fit = align_shift(gyro, measured, true_starts + 0.1234, exposure_s=0.03, frame_period_s=1 / 14)
    assert fit.start_offset_s == pytest.approx(-0.1234, abs=2e-4)
    assert fit.correlation > 0.9
    assert fit.n_pairs < 139


def test_align_shift_does_not_depend_on_the_coarse_grid(
    simulated: tuple[Path, dict[str, Any]],
) -> None:
    # The image rotations and gyro of the simulated run, as synchronise() aligns them; the first
    # guess is moved by fractions of the 1 ms coarse step. Outliers decided once at the coarse
    # optimum made the answer jump with the grid's phase (here by 0.14 ms; in sensorhex-08
    # seed 3 at 14 fps by 0.8 ms, two orders of magnitude above its standard error).
    out, truth = simulated
    with Recording(out) as rec:
        meta = rec.metadata()
        tracker = RotationTracker(np.asarray(truth["calibration"]["camera_matrix"], float))
        streams = read_sensor_streams(rec, on_image=tracker.add)
    fog_fit = fit_sensor_clocks(streams, int(meta[META_RUN]["time_origin_ns"]), [])["fog"]
    assert streams.fog is not None and streams.camera is not None
    gyro = AngleTrack.from_fog(
        fog_fit.host_time(streams.fog.device_s),
        streams.fog.angle_rad,
        np.asarray(truth["calibration"]["R_camera_fog"], float),
    )
    measured = tracker.result()
    cam_s = streams.camera.device_s
    clock = truth["clocks"]["camera"]
    true_starts = (
        clock["rate"] * cam_s + clock["offset_s"] + truth["camera"]["exposure_start_offset_s"]
    )
    errors = []
    for k in range(10):
        guess = true_starts[: measured.shape[0] + 1] + 0.02 + k * 1e-4
        fit = align_shift(gyro, measured, guess, exposure_s=0.03, frame_period_s=1 / 15)
        errors.append(0.02 + k * 1e-4 + fit.start_offset_s)
    assert np.ptp(errors) < 1e-4
    assert np.max(np.abs(errors)) < 5e-4


@pytest.fixture(scope="module")
def rail_synced(tmp_path_factory: pytest.TempPathFactory) -> tuple[SyncResult, dict[str, Any]]:
    out = tmp_path_factory.mktemp("rail") / "r.mcap"
    result = simulate(scenario("Sp05"), out=out, seed=1)
    truth = json.loads(Path(result.truth).read_text())
    return synchronise(out), truth


def test_rail_camera_exposure_start_and_rail_map(
    rail_synced: tuple[SyncResult, dict[str, Any]],
) -> None:
    result, truth = rail_synced
    assert result.rail is not None
    assert result.rail.n_triggers == len(truth["frames"]) == 30
    assert _map_error_s(result, truth, "camera") < 0.0005
    assert abs(result.clocks["camera"].rate - truth["clocks"]["camera"]["rate"]) < 20e-6
    assert _map_error_s(result, truth, "rail") < 0.001
    # The images see the exposure delay after the trigger (the virtual camera's 3 ms).
    delay = truth["camera"]["exposure_start_offset_s"]
    assert result.trigger_to_exposure_s == pytest.approx(delay, abs=0.0005)
    out = json.loads(json.dumps(result.to_json()))
    assert set(out["clocks"]) == {"camera", "rail"}
    assert out["quality"]["rail"]["delay_frames"] == 15
