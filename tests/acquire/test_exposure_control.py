"""The adaptive exposure's control law, on numbers alone, and the frame-exposure schedule."""

import math

import numpy as np
import pytest

from lbds.acquire.camera_common import ExposureSchedule
from lbds.acquire.exposure_control import (
    ExposureLimits,
    compensating_gain_db,
    exposure_for_rates,
    grid_pixels,
    pixel_speeds_px_s,
    rates_from_angles,
)
from lbds.schemas.camera import Camera
from lbds.schemas.errors import ConfigError, InputError

F = 1000.0
#: A pinhole with its principal point at (500, 400): the image corners at x = ±0.5, y = ±0.4.
PINHOLE = Camera.pinhole([[F, 0, 500], [0, F, 400], [0, 0, 1]], (1001, 801))
LIMITS = ExposureLimits(nominal_s=0.030, min_s=1e-4, max_s=0.060, gain_range_db=(0.0, 24.0))


def test_a_pan_moves_the_principal_point_by_f_omega_and_the_corners_faster() -> None:
    pan = np.array([[0.0, 0.1, 0.0]])  # 0.1 rad/s about the camera's y axis
    centre = pixel_speeds_px_s(pan, PINHOLE, pixels=[[500.0, 400.0]])
    assert centre[0] == pytest.approx(F * 0.1, rel=1e-3)
    # pinhole flow of a pan at (x, y): f ω (1 + x², x y); the corner (0.5, 0.4) is the fastest
    assert pixel_speeds_px_s(pan, PINHOLE)[0] == pytest.approx(
        F * 0.1 * math.hypot(1.25, 0.2), rel=1e-3
    )


def test_a_roll_moves_the_corners_by_their_radius_and_not_the_centre() -> None:
    roll = np.array([[0.0, 0.0, 1.0]])
    assert pixel_speeds_px_s(roll, PINHOLE, pixels=[[500.0, 400.0]])[0] == pytest.approx(0.0)
    assert pixel_speeds_px_s(roll, PINHOLE)[0] == pytest.approx(math.hypot(500, 400), rel=1e-3)


def test_speeds_go_through_the_lens() -> None:
    """A fisheye's image edge moves slower than a pinhole's of the same focal length."""
    fisheye = Camera(PINHOLE.camera_matrix, np.zeros(4), "fisheye", (1001, 801))
    pan = np.array([[0.0, 0.1, 0.0]])
    edge = [[0.0, 400.0]]
    # equidistant: r = f θ, so the edge's speed is f ω, against f ω (1 + x²) for the pinhole
    assert pixel_speeds_px_s(pan, fisheye, pixels=edge)[0] == pytest.approx(100.0, rel=1e-3)
    assert pixel_speeds_px_s(pan, PINHOLE, pixels=edge)[0] == pytest.approx(125.0, rel=1e-3)


def test_the_exposure_keeps_the_predicted_blur_at_the_headroom_and_the_gain_compensates() -> None:
    # 0.8 rad/s of pan: the corner moves 1012.7 px/s
    rates = np.array([[0.0, 0.2, 0.0], [0.0, 0.8, 0.0], [0.0, -0.5, 0.0]])
    setting = exposure_for_rates(rates, camera=PINHOLE, max_blur_px=10.0, limits=LIMITS)
    speed = F * 0.8 * math.hypot(1.25, 0.2)
    assert setting.speed_px_s == pytest.approx(speed, rel=1e-3)
    assert setting.exposure_s == pytest.approx(0.8 * 10.0 / speed, rel=1e-3)
    assert setting.predicted_blur_px == pytest.approx(8.0, rel=1e-3)
    assert setting.gain_db == pytest.approx(20 * math.log10(0.030 / setting.exposure_s), rel=1e-6)


def test_calm_keeps_the_nominal_exposure_and_fast_stops_at_the_camera_limit() -> None:
    calm = exposure_for_rates(np.zeros((5, 3)), camera=PINHOLE, max_blur_px=10, limits=LIMITS)
    assert (calm.exposure_s, calm.gain_db) == (0.030, 0.0)
    slow = exposure_for_rates([[0, 0.01, 0]], camera=PINHOLE, max_blur_px=10, limits=LIMITS)
    assert slow.exposure_s == 0.030  # 0.5 s would keep 10 px; never longer than the nominal
    wild = exposure_for_rates([[0, 500.0, 0]], camera=PINHOLE, max_blur_px=10, limits=LIMITS)
    assert wild.exposure_s == LIMITS.min_s
    assert wild.gain_db == 24.0  # 20 log10(300) = 49.5 dB, bounded by the camera's 24
    assert wild.predicted_blur_px > 10  # said, not hidden
    empty = exposure_for_rates(np.zeros((0, 3)), camera=PINHOLE, max_blur_px=10, limits=LIMITS)
    assert empty.exposure_s == 0.030 and empty.speed_px_s == 0.0


def test_a_camera_without_gain_gets_none_and_a_nominal_gain_is_the_base() -> None:
    no_gain = ExposureLimits(nominal_s=0.03, min_s=1e-4, max_s=0.06)
    setting = exposure_for_rates([[0, 1.0, 0]], camera=PINHOLE, max_blur_px=10, limits=no_gain)
    assert setting.gain_db is None
    assert compensating_gain_db(
        0.015, nominal_s=0.03, nominal_gain_db=3.0, gain_range_db=(0.0, 24.0)
    ) == pytest.approx(3.0 + 20 * math.log10(2))
    assert (
        compensating_gain_db(0.03, nominal_s=0.03, nominal_gain_db=3.0, gain_range_db=None) is None
    )


def test_bad_inputs_are_one_line_errors() -> None:
    with pytest.raises(InputError, match="max blur"):
        exposure_for_rates([[0, 1, 0]], camera=PINHOLE, max_blur_px=0.0, limits=LIMITS)
    with pytest.raises(InputError, match="headroom"):
        exposure_for_rates([[0, 1, 0]], camera=PINHOLE, max_blur_px=5, limits=LIMITS, headroom=2)
    with pytest.raises(InputError, match=r"expected \(N, 3\)"):
        exposure_for_rates([0, 1, 0], camera=PINHOLE, max_blur_px=5, limits=LIMITS)
    with pytest.raises(InputError, match="exposure limits"):
        ExposureLimits(nominal_s=0.03, min_s=0.01, max_s=0.001)
    with pytest.raises(InputError, match="image_size"):
        grid_pixels(Camera.pinhole(PINHOLE.camera_matrix))


def test_rates_from_the_fog_s_integrated_angles() -> None:
    t = np.arange(12) / 600.0
    angles = np.outer(t, [0.5, -1.0, 2.0]) + 0.1
    rates = rates_from_angles(t, angles, span=3)
    assert rates.shape == (9, 3)
    np.testing.assert_allclose(rates, np.tile([0.5, -1.0, 2.0], (9, 1)), atol=1e-12)
    assert rates_from_angles(t[:2], angles[:2], span=3).shape == (0, 3)


def test_an_exposure_change_applies_from_the_latency_th_frame_after_it() -> None:
    schedule = ExposureSchedule(0.030, 0.0, latency_frames=2)
    assert schedule.next_frame() == (0.030, 0.0)
    schedule.change(0.010, 9.5)
    assert schedule.next_frame() == (0.030, 0.0)  # already exposing when the change came
    assert schedule.next_frame() == (0.010, 9.5)
    schedule.change(0.020, 3.5)
    schedule.change(0.005, 15.6)
    assert schedule.next_frame(skipped=1) == (0.005, 15.6)  # a lost frame counts
    with pytest.raises(ConfigError, match="exposure_latency_frames"):
        ExposureSchedule(0.03, 0.0, latency_frames=0)
