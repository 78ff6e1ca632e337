"""Synchronisation of a simulated SensoRHex run against its ground truth, and the pure parts."""

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from lbds.dataset.camera_sync import (
    GyroTrack,
    SyncResult,
    align_shift,
    homography_rotation,
    synchronise,
)
from lbds.dataset.virtual_rig.scenarios import scenario
from lbds.dataset.virtual_rig.simulate import simulate


@pytest.fixture(scope="module")
def synced(tmp_path_factory: pytest.TempPathFactory) -> tuple[SyncResult, dict[str, Any]]:
    out = tmp_path_factory.mktemp("sync") / "r.mcap"
    result = simulate(scenario("sensorhex-35", duration_s=10.0), out=out, seed=3)
    truth = json.loads(Path(result.truth).read_text())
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


def test_align_shift_finds_a_known_shift_with_outliers() -> None:
    rng = np.random.default_rng(1)
    t = np.arange(0.0, 12.0, 1 / 600)
    angle = np.stack(
        [0.02 * np.sin(2 * np.pi * f * t + p) for f, p in ((5.0, 0.0), (7.0, 1.0), (9.0, 2.0))],
        axis=1,
    )
    gyro = GyroTrack.from_fog(t, angle, np.eye(3))
    true_starts = 1.0 + np.arange(140) / 14.0
    measured = gyro.window_mean(true_starts, 0.03)
    measured = np.diff(measured, axis=0) + rng.normal(0, 2e-4, (139, 3))
    measured[::17] = rng.normal(0, 0.02, measured[::17].shape)  # tracking failures
    measured[5] = np.nan
    fit = align_shift(gyro, measured, true_starts + 0.1234, exposure_s=0.03, frame_period_s=1 / 14)
    assert fit.start_offset_s == pytest.approx(-0.1234, abs=2e-4)
    assert fit.correlation > 0.9
    assert fit.n_pairs < 139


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
