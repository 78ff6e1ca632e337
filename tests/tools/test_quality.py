"""Tests of lbds.tools.metrics.quality against skimage.metrics and by construction."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from skimage import data, metrics

from lbds.dataset.psf import linear_psf
from lbds.tools import restoration as d
from lbds.tools.metrics import harris_response
from lbds.tools.metrics import quality as q


@pytest.fixture(scope="module")
def camera() -> np.ndarray:
    return cv2.resize(data.camera(), (256, 256), interpolation=cv2.INTER_AREA)


@pytest.fixture(scope="module")
def noisy(camera: np.ndarray) -> np.ndarray:
    rng = np.random.default_rng(0)
    return np.clip(camera + rng.normal(0, 12, camera.shape), 0, 255).astype(np.uint8)


def test_psnr_matches_skimage(camera: np.ndarray, noisy: np.ndarray) -> None:
    assert q.psnr(camera, noisy) == pytest.approx(
        metrics.peak_signal_noise_ratio(camera, noisy), abs=1e-9
    )
    a, b = camera / 255.0, noisy / 255.0
    assert q.psnr(a, b) == pytest.approx(
        metrics.peak_signal_noise_ratio(a, b, data_range=1.0), abs=1e-9
    )
    assert q.psnr(camera, b) == pytest.approx(q.psnr(camera, noisy))  # mixed scales
    assert q.psnr(camera * 1.0, noisy * 1.0, data_range=255.0) == pytest.approx(
        q.psnr(camera, noisy)
    )
    assert q.psnr(camera, camera) == float("inf")


def test_error_metrics_match_skimage(camera: np.ndarray, noisy: np.ndarray) -> None:
    a, b = camera / 255.0, noisy / 255.0
    assert q.mse(camera, noisy) == pytest.approx(metrics.mean_squared_error(a, b))
    assert q.nrmse(camera, noisy) == pytest.approx(
        metrics.normalized_root_mse(a, b, normalization="min-max")
    )
    assert q.mae(camera, noisy) == pytest.approx(float(np.mean(np.abs(a - b))))


@pytest.mark.parametrize("kind", ["uint8", "float", "blurred", "rgb"])
def test_ssim_matches_skimage(camera: np.ndarray, noisy: np.ndarray, kind: str) -> None:
    opts = {"gaussian_weights": True, "sigma": 1.5, "use_sample_covariance": False}
    if kind == "uint8":
        a, b, extra = camera, noisy, {}
    elif kind == "float":
        a, b, extra = camera / 255.0, noisy / 255.0, {"data_range": 1.0}
    elif kind == "blurred":
        a = camera / 255.0
        b = d.blur(a, linear_psf(11, 0.4))
        extra = {"data_range": 1.0}
    else:
        a = cv2.resize(data.astronaut(), (128, 128), interpolation=cv2.INTER_AREA)
        rng = np.random.default_rng(1)
        b = np.clip(a + rng.normal(0, 10, a.shape), 0, 255).astype(np.uint8)
        extra = {"channel_axis": -1}
    expected = metrics.structural_similarity(a, b, **opts, **extra)
    assert q.ssim(a, b) == pytest.approx(expected, abs=1e-3)
    assert q.ssim(a, a) == pytest.approx(1.0)


def test_ncc(camera: np.ndarray) -> None:
    a = camera / 255.0
    assert q.ncc(a, a) == pytest.approx(1.0)
    assert q.ncc(a, 1.1 * a) == pytest.approx(1.1)  # eq. 3.3 is a gain ratio
    assert q.ncc(a, 0.5 * a + 0.2, zero_mean=True) == pytest.approx(1.0)
    b = d.blur(a, linear_psf(15, 0.0))
    r = float(np.corrcoef(a.ravel(), b.ravel())[0, 1])
    assert q.ncc(a, b, zero_mean=True) == pytest.approx(r)
    with pytest.raises(ValueError, match="constant"):
        q.ncc(a, np.ones_like(a), zero_mean=True)


def test_shape_and_value_checks(camera: np.ndarray) -> None:
    with pytest.raises(ValueError, match="shape"):
        q.psnr(camera, camera[:-1])
    with pytest.raises(ValueError, match="data_range"):
        q.psnr(camera, camera, data_range=0.0)
    with pytest.raises(ValueError, match="window"):
        q.ssim(camera[:8, :8], camera[:8, :8])
    with pytest.raises(ValueError, match="NaN"):
        q.mse(np.full((4, 4), np.nan), np.zeros((4, 4)))


def test_sift_keypoints_drop_with_blur(camera: np.ndarray) -> None:
    sharp = q.sift_keypoint_count(camera)
    assert 0 < q.sift_keypoint_count(camera, distinct_locations=True) <= sharp
    mild = q.sift_keypoint_count(d.blur(camera, linear_psf(5, 0.0)))
    strong = q.sift_keypoint_count(d.blur(camera, linear_psf(25, 0.0)))
    assert sharp > mild > strong >= 0


def test_sift_descriptor_error(camera: np.ndarray, noisy: np.ndarray) -> None:
    assert q.sift_descriptor_error(camera, camera) == 0.0
    assert len(q.sift_descriptor_distances(camera, camera)) == q.sift_keypoint_count(camera)
    mild = q.sift_descriptor_error(camera, d.blur(camera, linear_psf(3, 0.0)))
    strong = q.sift_descriptor_error(camera, d.blur(camera, linear_psf(9, 0.0)))
    assert 0 < mild < strong < np.sqrt(2)
    dist = q.sift_descriptor_distances(camera, noisy, max_displacement=2.0)
    loose = q.sift_descriptor_distances(camera, noisy)
    assert 0 < len(dist) <= len(loose)
    flat = np.full((64, 64), 128, np.uint8)
    assert np.isnan(q.sift_descriptor_error(camera, flat))


def test_cornerness_at_ground_truth_corners() -> None:
    img = np.full((128, 128), 0.2, np.float32)
    img[32:96, 32:96] = 0.8
    corners = np.array([[32.0, 32.0], [95.0, 32.0], [32.0, 95.0], [95.0, 95.0]])
    sharp = q.cornerness(img, corners)
    resp = harris_response(img)
    assert sharp == pytest.approx(float(resp[[32, 32, 95, 95], [32, 95, 32, 95]].mean()))
    blurred = q.cornerness(d.blur(img, linear_psf(15, 0.0)), corners)
    assert sharp > blurred
    assert sharp > 0
    assert q.cornerness((img * 255).astype(np.uint8), corners) == pytest.approx(sharp, rel=1e-3)
    with pytest.raises(ValueError, match="inside"):
        q.cornerness(img, np.array([[500.0, 500.0]]))
