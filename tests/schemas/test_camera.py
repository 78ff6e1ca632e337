"""The one projection of world points."""

import numpy as np

from lbds.schemas.camera import project_points


def test_points_project_through_k_and_the_pose_and_behind_is_nan() -> None:
    K = np.array([[1720.4, 0.0, 639.5], [0.0, 1720.4, 479.5], [0.0, 0.0, 1.0]])
    # camera at (1, 2, 0) looking along world +x: camera z = world x, x = −world y, y = −world z
    R_wc = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    p_wc = np.array([1.0, 2.0, 0.0])
    points = np.array([[3.0, 2.0, 0.0], [3.0, 1.9, -0.1], [0.0, 2.0, 0.0]])
    pixels, in_front = project_points(K, R_wc, p_wc, points)
    np.testing.assert_allclose(pixels[0], [639.5, 479.5])
    np.testing.assert_allclose(pixels[1], [639.5 + 1720.4 * 0.1 / 2, 479.5 + 1720.4 * 0.1 / 2])
    assert in_front.tolist() == [True, True, False] and np.isnan(pixels[2]).all()
