"""Camera orientation from gyro rates: exact for a constant rate, refused outside the samples."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from lbds.dataset.exposure_motion import GyroTrack, sub_instants
from lbds.schemas.errors import InputError


def test_a_constant_rate_turns_by_rate_times_time() -> None:
    t = np.linspace(0.0, 1.0, 601)
    omega = np.array([0.2, -0.1, 0.05])  # rad/s in camera axes
    track = GyroTrack.from_rates(t, np.tile(omega, (t.size, 1)))
    relative = track.relative(0.25, [0.25, 0.5, 0.75])
    rotvec = Rotation.from_matrix(relative).as_rotvec()
    np.testing.assert_allclose(rotvec, np.outer([0.0, 0.25, 0.5], omega), atol=1e-12)
    with pytest.raises(InputError, match="outside the gyro samples"):
        track.relative(0.5, [1.5])


def test_fog_angles_turn_the_camera_through_the_mounting_without_rates() -> None:
    t = np.arange(0.0, 0.1, 1 / 600)
    r_camera_fog = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    angles = np.outer(t, [0.3, 0.0, 0.0])  # 0.3 rad/s about the FOG's x
    track = GyroTrack.from_angles(
        np.append(t, t[-1]), np.vstack([angles, angles[-1]]) @ r_camera_fog.T
    )
    assert track.t.size == t.size  # the repeated last time is dropped
    rotvec = Rotation.from_matrix(track.relative(0.0, [0.05])).as_rotvec()
    np.testing.assert_allclose(rotvec, [[0.0, 0.0, -0.3 * 0.05]], atol=1e-12)
    with pytest.raises(InputError, match="1 gyro sample"):
        GyroTrack.from_angles([0.0], [[0.0, 0.0, 0.0]])


def test_sub_instants_span_the_exposure_with_the_middle_at_mid_exposure() -> None:
    instants = sub_instants([1.0, 1.03], samples=7)
    assert instants[0] == 1.0 and instants[-1] == 1.03 and instants[3] == pytest.approx(1.015)


def test_one_gyro_sample_is_refused_as_input_not_a_scipy_error() -> None:
    with pytest.raises(InputError, match="1 gyro sample"):
        GyroTrack.from_rates([0.5], [[0.0, 0.0, 1.0]])
