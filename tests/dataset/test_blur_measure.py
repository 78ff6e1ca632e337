"""Tests of the §3.3 standard-deviation based blur measure."""

import numpy as np
import pytest
import skimage.data
from numpy.typing import NDArray

from lbds.dataset import blur_measure as bm

TRUE_LENGTHS = np.arange(5.0, 41.0, 1.0)


@pytest.fixture(scope="module")
def camera() -> NDArray[np.uint8]:
    return np.asarray(skimage.data.camera())


def _frame(image: NDArray, length: float, rng: np.random.Generator, angle: float = 0.0) -> NDArray:
    """A blurred, noisy, 8-bit frame."""
    blurred = bm.blur_image(image, length, angle_rad=angle)
    noisy = blurred + rng.normal(0.0, 1.0, blurred.shape)
    return np.clip(np.round(noisy), 0, 255).astype(np.uint8)


def test_image_std_is_eq_3_17() -> None:
    image = np.array([[0, 2], [4, 6]], dtype=np.uint8)
    assert bm.image_std(image) == pytest.approx(np.sqrt(5.0))  # 1/N, not 1/(N - 1)


def test_std_falls_with_blur_and_is_nearly_linear(camera: NDArray[np.uint8]) -> None:
    lengths, stds = bm.std_blur_curve(camera)
    assert np.all(np.diff(stds) < 0)
    function = bm.fit_blur_function(lengths, stds)
    assert function.slope < 0
    # The thesis's checkerboard: R² 0.9957; the camera photograph is more curved (0.963).
    assert function.r_squared > 0.95


def test_linear_estimate_tracks_true_length(camera: NDArray[np.uint8]) -> None:
    """The thesis's linear fit on camera() blurred by 5…40 px (horizontal, 1 grey level noise).

    Measured: signed mean error +0.62 px, error std 1.65 px, mean |error| 1.57 px, worst 2.9 px
    (under-estimates in the middle of the range, over-estimates at the ends, from the curvature
    of σ(L)); the thesis reports 1.26 px mean and 2.90 px std on real SensoRHex frames, where
    the reference is a different frame and itself not perfectly sharp.
    """
    rng = np.random.default_rng(0)
    function = bm.fit_blur_function(*bm.std_blur_curve(camera))
    estimates = np.array(
        [bm.blur_estimate_px(_frame(camera, L, rng), blur_function=function) for L in TRUE_LENGTHS]
    )
    error = estimates - TRUE_LENGTHS
    assert np.corrcoef(estimates, TRUE_LENGTHS)[0, 1] > 0.99
    assert np.all(np.diff(estimates) > 0)  # monotone in the true blur
    assert abs(error.mean()) < 1.26  # within the thesis's figures
    assert error.std() < 2.90
    assert np.abs(error).max() < 4.0


def test_interpolated_inverse_is_near_exact_on_same_content(camera: NDArray[np.uint8]) -> None:
    """Extension: inverting the measured curve; measured mean |error| 0.07 px."""
    rng = np.random.default_rng(1)
    estimates = np.array(
        [
            bm.blur_estimate_px(_frame(camera, L, rng), reference=camera, fit="interpolate")
            for L in TRUE_LENGTHS[::5]
        ]
    )
    assert np.abs(estimates - TRUE_LENGTHS[::5]).max() < 0.3


def test_sequence_picks_sharpest_per_block_and_estimates(camera: NDArray[np.uint8]) -> None:
    """Frames of a 'walking' sequence: shifted views of one scene, blur varying with time.

    Measured (0…30 px, 12 frames, 2 windows of 6): linear fit mean error +0.66 px, std 1.56 px,
    mean |error| 1.21 px (thesis: 1.26 / 2.90 px); "interpolate" -0.63 / 1.35 / 1.11 px.
    """
    rng = np.random.default_rng(2)
    lengths = np.array([12, 20, 0, 30, 8, 16, 25, 10, 0, 18, 6, 22], dtype=float)
    frames = []
    for i, L in enumerate(lengths):
        view = camera[i % 3 : 480 + i % 3, (2 * i) % 5 : 480 + (2 * i) % 5]
        frames.append(_frame(view, L, rng) if L > 0 else view)
    result = bm.blur_estimates_sequence(np.stack(frames), window=6, fit="linear")
    assert list(result.reference_index) == [2] * 6 + [8] * 6
    assert result.blur_px[2] == pytest.approx(0.0, abs=1.5)
    assert result.blur_px[8] == pytest.approx(0.0, abs=1.5)
    error = result.blur_px - lengths
    assert np.abs(error).mean() < 2.0
    assert np.corrcoef(result.blur_px, lengths)[0, 1] > 0.98


def test_sliding_windows_are_centred_and_clamped() -> None:
    stds = np.array([1.0, 5.0, 2.0, 3.0, 9.0, 1.0, 1.0])
    refs = bm.reference_indices(stds, 3, "sliding")
    assert list(refs) == [1, 1, 1, 4, 4, 4, 4]
    assert list(bm.reference_indices(stds, 3, "blocks")) == [1, 1, 1, 4, 4, 4, 6]


def test_vertical_blur_needs_vertical_curve(camera: NDArray[np.uint8]) -> None:
    rng = np.random.default_rng(3)
    frame = _frame(camera, 20.0, rng, angle=np.pi / 2)
    vertical = bm.blur_estimate_px(frame, reference=camera, angle_rad=np.pi / 2)
    assert vertical == pytest.approx(20.0, abs=2.5)


@pytest.mark.parametrize("angle", [0.3, 1.0, 1.9, 2.8])
def test_direction_extension_finds_blur_direction(camera: NDArray[np.uint8], angle: float) -> None:
    rng = np.random.default_rng(4)
    got = bm.blur_direction_rad(_frame(camera, 15.0, rng, angle), reference=camera)
    difference = (got - angle + np.pi / 2) % np.pi - np.pi / 2
    assert abs(difference) < np.radians(5)


def test_flat_reference_is_rejected() -> None:
    with pytest.raises(ValueError, match="texture"):
        bm.blur_estimate_px(np.full((20, 20), 7), reference=np.full((20, 20), 7))
    with pytest.raises(ValueError, match="reference"):
        bm.blur_estimate_px(np.zeros((4, 4)))
