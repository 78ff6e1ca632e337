"""The camera geometry: where world points land in the image (one home for projection).

Pinhole today (``K``, the calibration's ``camera_matrix``); the lens models of the calibration
issue (radial-tangential, equidistant fisheye, rolling-shutter line delay) extend this module.
Camera axes are OpenCV's: x right, y down, z along the optical axis.
"""

# K, R are matrices, as in the thesis.
# ruff: noqa: N803, N806

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbds.schemas.arrays import FloatArray

#: Points nearer the camera plane than this (metres) count as behind it.
MIN_DEPTH_M = 1e-6


def project_points(
    K: ArrayLike, R_wc: ArrayLike, p_wc: ArrayLike, points_w: ArrayLike
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Pixel positions of world points seen from a camera pose.

    Args:
        K: (3, 3) pinhole intrinsics, pixels.
        R_wc: (3, 3) camera-to-world rotation (its columns are the camera's axes in the world).
        p_wc: (3,) camera centre, world metres.
        points_w: (M, 3) world points, metres.

    Returns:
        pixels: (M, 2) pixel (x, y), NaN for points behind the camera;
        in_front: (M,) the points at a depth above :data:`MIN_DEPTH_M`.
    """
    R = np.asarray(R_wc, dtype=np.float64)
    points_c = (np.asarray(points_w, dtype=np.float64) - np.asarray(p_wc, np.float64)) @ R
    projected = points_c @ np.asarray(K, dtype=np.float64).T  # rows: K Rᵀ (X − p)
    in_front = points_c[:, 2] > MIN_DEPTH_M
    with np.errstate(divide="ignore", invalid="ignore"):
        pixels = np.where(in_front[:, None], projected[:, :2] / projected[:, 2:], np.nan)
    return pixels, in_front
