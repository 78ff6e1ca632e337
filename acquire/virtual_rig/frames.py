"""The rig's coordinate frames (thesis §4.4) as rotation matrices.

The camera frame is OpenCV's (x right, y down, z along the optical axis). The FOG and the IMU are
mounted with parallel axes; the optical axis is their -x and the upward vertical their -y. On
OptiTrack's rigid body the optical axis is -z and the upward vertical +y.

``R_a_b`` maps vectors expressed in frame b to frame a (its columns are b's axes in a).

These are the drawing's (nominal) mountings; a real rig's gyros sit a little off them
(:func:`mounting_rotations`).
"""

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

# FOG / IMU axes in camera coordinates: x_f = -z_c, y_f = +y_c (both point down), z_f = x_c.
R_CAMERA_FOG: NDArray[np.float64] = np.array(
    [
        [0.0, 0.0, 1.0],
        [0.0, 1.0, 0.0],
        [-1.0, 0.0, 0.0],
    ]
)
R_CAMERA_IMU: NDArray[np.float64] = R_CAMERA_FOG.copy()
# Rigid-body axes in camera coordinates: x_b = x_c, y_b = -y_c, z_b = -z_c.
R_CAMERA_BODY: NDArray[np.float64] = np.diag([1.0, -1.0, -1.0])


def mounting_rotations(
    *, error_deg: float, rig_seed: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """The true ``R_camera_fog`` and ``R_camera_imu`` of one rig.

    Each is the nominal rotation followed by an error rotation of ``error_deg`` degrees about an
    axis (in camera axes) drawn from ``rig_seed``, one axis for the FOG and one for the IMU:
    ``R_true = R_error @ R_nominal``, so ``R_true R_nominalᵀ`` turns by exactly ``error_deg``.
    The same seed and angle give the same rig, whatever else of the run changes.

    Returns:
        (3, 3) R_camera_fog, (3, 3) R_camera_imu.
    """
    if error_deg == 0.0:
        return R_CAMERA_FOG.copy(), R_CAMERA_IMU.copy()
    rng = np.random.default_rng([rig_seed, 0x6D6F756E])  # "moun"
    axes = rng.normal(size=(2, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    errors = Rotation.from_rotvec(axes * np.deg2rad(error_deg)).as_matrix()
    return errors[0] @ R_CAMERA_FOG, errors[1] @ R_CAMERA_IMU
