"""The alignment on hard clips (issue 19 items 2 and 4): a steady translation posing as rotation
is fitted as the images' bias, and a short clip of strong motion syncs from a few pairs with an
interval that covers the truth as often as it claims.

Synthetic gyro tracks and image rotations (no rendering), so each test takes a second or two.
"""

import numpy as np
import pytest

from lbds.dataset.gyro_alignment import AngleTrack, ShiftFit, align_shift
from lbds.dataset.sync_checks import MIN_PAIRS, check_pairs
from lbds.schemas.errors import RecordingError

EXPOSURE_S = 0.01


def _gyro(duration_s: float, seed: int) -> AngleTrack:
    """A camera turning by a few sines per axis (strong motion: some 0.3 rad/s)."""
    t = np.arange(0.0, duration_s, 1 / 500)
    rng = np.random.default_rng(seed)
    freqs, phases = rng.uniform(0.7, 2.5, (3, 3)), rng.uniform(0, 2 * np.pi, (3, 3))
    angle = np.stack(
        [sum(0.03 * np.sin(2 * np.pi * f * t + p) for f, p in zip(freqs[k], phases[k], strict=True))
         for k in range(3)],
        axis=1,
    )  # fmt: skip
    return AngleTrack.from_fog(t, angle, np.eye(3))


def _measured(
    gyro: AngleTrack, starts: np.ndarray, noise_rad: float, seed: int, bias: np.ndarray
) -> np.ndarray:
    rotations = np.diff(gyro.window_mean(starts, EXPOSURE_S), axis=0)
    noise = np.random.default_rng(seed).normal(0.0, noise_rad, rotations.shape)
    return np.asarray(rotations + noise + bias, dtype=float)


def _fit(gyro: AngleTrack, measured: np.ndarray, guess: np.ndarray, **options: object) -> ShiftFit:
    return align_shift(
        gyro, measured, guess, exposure_s=EXPOSURE_S, search_s=0.1, frame_period_s=1 / 15,
        **options,
    )  # fmt: skip


def test_a_steady_translation_is_fitted_as_the_images_bias() -> None:
    """A walk past a wall adds a constant rotation about the camera's y axis that the gyro does
    not see (0.26 rad/s on the virtual rig): with the bias fitted the shift is found and the
    bias measured; without, the correlation falls."""
    gyro = _gyro(5.0, seed=1)
    true_starts = 0.5 + np.arange(60) / 15.0
    bias = np.array([0.0, 0.017, 0.0])
    measured = _measured(gyro, true_starts, 3e-4, seed=2, bias=bias)
    fit = _fit(gyro, measured, true_starts + 0.040, bias_window_s=float("inf"),
               bootstrap_replicates=100)  # fmt: skip
    assert fit.start_offset_s == pytest.approx(-0.040, abs=3e-4)
    np.testing.assert_allclose(fit.image_bias_rad, bias, atol=5e-4)
    assert fit.correlation > 0.99
    assert fit.ci_low_s <= -0.040 <= fit.ci_high_s
    plain = _fit(gyro, measured, true_starts + 0.040, bootstrap_replicates=0)
    assert plain.correlation < fit.correlation - 0.05
    assert plain.image_bias_rad == (0.0, 0.0, 0.0)


def test_no_bias_is_fitted_where_the_images_show_none() -> None:
    """Without a translation the BIC keeps the plain fit: the same shift as with no bias."""
    gyro = _gyro(4.0, seed=3)
    true_starts = 0.5 + np.arange(45) / 15.0
    measured = _measured(gyro, true_starts, 3e-4, seed=4, bias=np.zeros(3))
    fit = _fit(
        gyro, measured, true_starts + 0.02, bias_window_s=float("inf"), bootstrap_replicates=0
    )
    plain = _fit(gyro, measured, true_starts + 0.02, bootstrap_replicates=0)
    assert fit.image_bias_rad == (0.0, 0.0, 0.0)
    assert fit.start_offset_s == plain.start_offset_s


def test_seven_pairs_of_strong_motion_sync_with_an_interval_that_covers() -> None:
    """Eight frames (seven pairs) of strong motion: every clip within a few ms, and the 95 %
    interval covers the truth in at least 13 of 15 clips (its width, not a pair count, says how
    sure it is)."""
    covered, errors, widths = 0, [], []
    for seed in range(15):
        gyro = _gyro(3.0, seed=10 + seed)
        true_starts = 1.0 + np.arange(8) / 15.0
        measured = _measured(gyro, true_starts, 1e-3, seed=seed, bias=np.zeros(3))
        fit = _fit(gyro, measured, true_starts + 0.03, bootstrap_replicates=100)
        error = fit.start_offset_s + 0.03
        errors.append(error)
        widths.append(fit.ci_high_s - fit.ci_low_s)
        covered += fit.ci_low_s <= -0.03 <= fit.ci_high_s
    assert np.max(np.abs(errors)) < 0.005
    assert covered >= 13, (covered, np.round(np.array(errors) * 1e3, 2), widths)
    assert np.median(widths) < 0.25 / 15  # narrow enough to pass sync_checks' width check


def test_too_few_frames_is_named_as_the_cause() -> None:
    """Five frames give four pairs, fewer than the six a sync rests on: the refusal names the
    frames, not the texture."""
    assert MIN_PAIRS == 6
    with pytest.raises(RecordingError) as caught:
        check_pairs(
            "clip.mcap", tracked=4, pairs=4, spread=[80.0] * 5, left_out=0, untracked=0,
            frames=5,
        )  # fmt: skip
    message = str(caught.value)
    assert "too few frames (5 matched frames give 4 consecutive pairs)" in message
    assert "at least 6 are needed" in message
    assert "textured" not in message
