"""The rolling-shutter pose solve (dataset/calibration/rolling_shutter_poses): its pieces."""

import numpy as np
from scipy.spatial.transform import Rotation

from lbds.dataset.calibration import rolling_shutter_poses as rsp


def _problem(seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, rsp.CornerSet]:
    """Four views of 6 corners, the second and third 3 intervals apart (a gap)."""
    rng = np.random.default_rng(seed)
    t_ref = np.array([0.0, 0.05, 0.2, 0.25])
    view = np.repeat(np.arange(4), 6)
    tau = rng.uniform(-0.01, 0.01, view.size)
    centre_views, weights = rsp.centre_interpolation(t_ref, view, t_ref[view] + tau)
    corners = rsp.CornerSet(
        view=view,
        objects=np.c_[rng.uniform(-0.2, 0.2, (view.size, 2)), np.zeros(view.size)],
        normalised=rng.normal(0.0, 0.1, (view.size, 2)),
        tau=tau,
        gyro_rotvec=rng.normal(0.0, 0.01, (view.size, 3)),
        centre_views=centre_views,
        centre_weights=weights,
    )
    R_ct = Rotation.from_euler("x", 180, degrees=True) * Rotation.from_rotvec(
        rng.normal(0.0, 0.1, (4, 3))
    )
    c = np.c_[rng.normal(0.0, 0.05, (4, 2)), -np.full(4, 0.8)]
    Q = Rotation.from_euler("xyz", [10, -80, 30], degrees=True).as_matrix()
    return R_ct.as_matrix(), c, Q, corners


def test_centre_weights_interpolate_a_parabola_and_a_line_at_gaps() -> None:
    t_ref = np.array([0.0, 0.05, 0.2, 0.25])
    view = np.array([0, 1, 2, 3])
    t_k = t_ref + 0.01
    views, weights = rsp.centre_interpolation(t_ref, view, t_k)
    np.testing.assert_allclose(weights.sum(axis=1), 1.0)
    # view 1 has no next (a gap): a line through views 0 and 1
    np.testing.assert_array_equal(views[1], [0, 1, 1])
    np.testing.assert_allclose(weights[1] @ t_ref[views[1]], t_k[1])
    assert weights[1, 2] == 0.0
    # a parabola through three views is reproduced exactly between them
    t = np.array([0.0, 0.05, 0.1])
    _, w = rsp.centre_interpolation(t, np.array([1]), np.array([0.06]))
    path = 3.0 + 2.0 * t - 5.0 * t**2
    np.testing.assert_allclose(w[0] @ path, 3.0 + 2.0 * 0.06 - 5.0 * 0.06**2)


def test_jacobian_matches_finite_differences() -> None:
    R_ct, c, Q, corners = _problem()
    residual, J = rsp.corner_residuals(R_ct, c, Q, corners, jacobian=True)
    assert J is not None and J.shape == (residual.size, 6 * 4 + 3)
    dense = J.toarray()
    h = 1e-7
    for column in range(J.shape[1]):
        step = np.zeros(J.shape[1])
        step[column] = h
        plus = rsp.corner_residuals(*rsp.apply_step(R_ct, c, Q, step), corners)[0]
        minus = rsp.corner_residuals(*rsp.apply_step(R_ct, c, Q, -step), corners)[0]
        numeric = (plus - minus) / (2 * h)
        # φ's columns are small-angle (the rows' rotations are 0.01 rad): a few per cent
        tolerance = 0.05 if column >= 24 else 1e-5
        scale = max(float(np.abs(numeric).max()), 1e-9)
        assert np.abs(dense[:, column] - numeric).max() <= tolerance * scale, column
