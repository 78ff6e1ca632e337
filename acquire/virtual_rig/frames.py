"""The rig's coordinate frames (thesis §4.4) as rotation matrices.

The camera frame is OpenCV's (x right, y down, z along the optical axis). The FOG and the IMU are
mounted with parallel axes; the optical axis is their -x and the upward vertical their -y. On
OptiTrack's rigid body the optical axis is -z and the upward vertical +y.

``R_a_b`` maps vectors expressed in frame b to frame a (its columns are b's axes in a).
"""

import numpy as np
from numpy.typing import NDArray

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
