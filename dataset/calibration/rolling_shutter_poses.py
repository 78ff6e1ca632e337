"""Rolling-shutter target poses, solved with the gyro's rotation within each frame.

A rolling-shutter view sees corner ``k`` at its own row's instant ``t_k = t + τ_k`` (``τ_k`` the
row's delay), so a moving camera's view is no single pose. The first-order correction of
:mod:`.rolling_shutter` (corners moved by their image velocity from the neighbouring frames) is
good enough for intrinsics, but the camera–gyro rotation is sensitive to what it leaves: on the
virtual rig's 1720 px radtan lens (20 ms readout, 15 fps, a target 2–3 m away, the camera moving
at 0.7 m/s) it left per-view orientation errors of 0.33° (0.011° with a global shutter) that
turned the fitted ``R_camera_fog`` by 0.82°.

Here every view's pose is the camera at its mean row's instant ``t_ref``, and corner ``k`` is
seen by the camera moved over ``τ'_k = t_k − t_ref``:

* turned by the gyro's rotation over ``[t_ref + δ, t_k + δ]`` (bias removed), brought into the
  camera's axes by ``Q`` (the current ``R_camera_gyro``);
* at the centre that the parabola through its own and its neighbouring views' centres gives at
  ``t_k`` (Lagrange weights of the three views' ``t_ref``; a line at a gap). A constant velocity
  instead (a central difference) leaves 1.8 px at the ends of a 38 ms readout of the tests'
  synthetic rig swaying 0.3 m at 1.3 Hz.

One sparse Gauss–Newton (Levenberg–Marquardt) problem holds every view's pose (6 each: the
velocities tie neighbours together) and a correction ``φ`` of ``Q`` (3), since the rows' skew
itself measures the camera's rate in its axes: fixing ``Q`` at a first fit's value converges
only by halves over repeated refits (0.43°, 0.22°, 0.12°, … on that radtan run) while solving
for ``φ`` gives 0.02° at once. Velocities taken from the neighbours in a fixed-point iteration
instead diverge: a planar target seen by a narrow lens trades a lateral velocity for a tilt.
Huber weights keep a wrong detection from pulling its neighbours.

Pure numpy/scipy, no I/O; :func:`lbds.dataset.calibration.camera_imu.calibrate_views_gyro`
runs it between two camera–gyro fits.
"""

# R, Q and J are matrices, as in the thesis.
# ruff: noqa: N803, N806

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import coo_matrix, csr_matrix, diags
from scipy.sparse.linalg import spsolve
from scipy.spatial.transform import Rotation

from lbds.dataset.calibration.detections import View
from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera

log = logging.getLogger(__name__)

#: Views further apart than this many median intervals give no velocity (as view pairs).
MAX_GAP_INTERVALS = 2.5
#: Corners whose residual exceeds this many robust sigmas get Huber weights below 1.
HUBER_SIGMAS = 3.0
#: ``gyro_rotation(start_s, end_s)``: rotation vectors (..., 3) of the gyro over each interval.
GyroRotation = Callable[[FloatArray, FloatArray], FloatArray]
#: Levenberg–Marquardt iterations at most, the step (rad or m) under which it stops, and the
#: damping (relative to the normal equations' diagonal) beyond which no step is tried.
MAX_ITERATIONS = 20
STEP_TOLERANCE = 1e-9
MAX_DAMPING = 1e6


@dataclass(frozen=True)
class RollingShutterFit:
    """The solved poses and figures of the solve.

    Attributes:
        R_target_camera: (V, 3, 3) camera axes → target axes at each view's ``t_ref``.
        p_target_camera: (V, 3) camera centres in target axes, m.
        R_camera_gyro: (3, 3) the rotation the rows' skew gives (``Q`` with ``φ``).
        rms_before, rms_after: reprojection RMS over all corners, pixels (the focal length ×
            normalised units), with the starting poses and with the solved ones.
        iterations: Levenberg–Marquardt iterations run.
    """

    R_target_camera: FloatArray
    p_target_camera: FloatArray
    R_camera_gyro: FloatArray
    rms_before: float
    rms_after: float
    iterations: int


@dataclass(frozen=True)
class CornerSet:
    """Every used corner of every view, flattened: what the residuals need."""

    view: NDArray[np.intp]  # (M,) index of the corner's view (0 … V − 1)
    objects: FloatArray  # (M, 3) target points
    normalised: FloatArray  # (M, 2) undistorted observations
    tau: FloatArray  # (M,) row instant − the view's t_ref, s
    gyro_rotvec: FloatArray  # (M, 3) gyro rotation t_ref → t_k, gyro axes, bias removed
    centre_views: NDArray[np.intp]  # (M, 3) the views whose centres interpolate the corner's
    centre_weights: FloatArray  # (M, 3) their Lagrange weights at the corner's instant


def solve_rolling_shutter_poses(
    views: Sequence[View],
    camera: Camera,
    *,
    frame_times_s: FloatArray,
    R_target_camera: FloatArray,
    p_target_camera: FloatArray,
    gyro_rotation: GyroRotation,
    R_camera_gyro: FloatArray,
    time_offset_s: float,
    gyro_bias_rad_s: FloatArray,
) -> RollingShutterFit:
    """Every view's pose at its mean row's instant, solved jointly (module docstring).

    Args:
        views: the views whose poses are given, in the order of the arrays below (in time).
        camera: the calibrated camera with its ``line_delay_s`` (> 0).
        frame_times_s: (V,) each view's frame time (row 0) on the camera's timeline; a view's
            pose is the camera's at its corners' mean row instant, as
            :func:`lbds.dataset.calibration.view_poses.view_poses` places it.
        R_target_camera: (V, 3, 3) and p_target_camera: (V, 3): starting poses.
        gyro_rotation: ``gyro_rotation(start_s, end_s)`` → rotation vectors (..., 3) of the
            gyro's rotation over each interval, gyro axes, on the gyro's clock.
        R_camera_gyro, time_offset_s, gyro_bias_rad_s: a first camera–gyro fit.
    """
    corners = _gather(views, camera, frame_times_s, gyro_rotation, time_offset_s, gyro_bias_rad_s)
    R_ct = np.transpose(np.asarray(R_target_camera, dtype=np.float64), (0, 2, 1))
    c = np.asarray(p_target_camera, dtype=np.float64).copy()
    Q = np.asarray(R_camera_gyro, dtype=np.float64)
    focal = float(np.sqrt(abs(np.linalg.det(camera.camera_matrix[:2, :2]))))
    rms_before = focal * float(np.sqrt(np.mean(corner_residuals(R_ct, c, Q, corners)[0] ** 2)))
    damping, iterations = 1e-6, 0
    while iterations < MAX_ITERATIONS:
        iterations += 1
        residual, J = corner_residuals(R_ct, c, Q, corners, jacobian=True)
        assert J is not None
        weights = _huber(residual)  # re-weighted each iteration, fixed within it
        cost = float(np.sum(weights * residual**2))
        JW = J.T.multiply(weights[None, :]).tocsr()
        H, g = (JW @ J).tocsc(), JW @ residual
        accepted = None
        while accepted is None and damping <= MAX_DAMPING:
            step = -np.asarray(spsolve((H + diags(damping * H.diagonal())).tocsc(), g))
            trial = apply_step(R_ct, c, Q, step)
            if float(np.sum(weights * corner_residuals(*trial, corners)[0] ** 2)) <= cost:
                accepted = trial
            else:
                damping *= 10.0
        if accepted is None:  # no step lowers the cost: at the minimum
            break
        R_ct, c, Q = accepted
        damping = max(damping / 10.0, 1e-9)
        if np.max(np.abs(step)) < STEP_TOLERANCE:
            break
    residual, _ = corner_residuals(R_ct, c, Q, corners)
    rms_after = focal * float(np.sqrt(np.mean(residual**2)))
    log.info("rolling-shutter poses: %d views, RMS %.3f → %.3f px in %d iterations",
             len(views), rms_before, rms_after, iterations)  # fmt: skip
    return RollingShutterFit(
        R_target_camera=np.transpose(R_ct, (0, 2, 1)),
        p_target_camera=c,
        R_camera_gyro=Q,
        rms_before=rms_before,
        rms_after=rms_after,
        iterations=iterations,
    )


def _gather(
    views: Sequence[View],
    camera: Camera,
    frame_times_s: FloatArray,
    gyro_rotation: GyroRotation,
    time_offset_s: float,
    bias: FloatArray,
) -> CornerSet:
    """The corners with finite rays, their row instants and the gyro's rotation to them."""
    sizes = [len(v.image_points) for v in views]
    pixels = np.concatenate([np.asarray(v.image_points, float).reshape(-1, 2) for v in views])
    objects = np.concatenate([np.asarray(v.object_points, float).reshape(-1, 3) for v in views])
    view = np.repeat(np.arange(len(views)), sizes)
    rays = camera.unproject(pixels)
    ok = np.all(np.isfinite(rays), axis=1) & (rays[:, 2] > 1e-6)
    t_k = np.asarray(frame_times_s, dtype=np.float64)[view] + camera.row_delay_s(pixels[:, 1])
    view, objects, rays, t_k = view[ok], objects[ok], rays[ok], t_k[ok]
    t_ref = np.bincount(view, weights=t_k, minlength=len(views)) / np.bincount(
        view, minlength=len(views)
    )  # each view's mean row instant
    tau = t_k - t_ref[view]
    rotvec = gyro_rotation(t_ref[view] + time_offset_s, t_k + time_offset_s)
    rotvec = rotvec - np.asarray(bias, dtype=np.float64)[None, :] * tau[:, None]
    centre_views, weights = centre_interpolation(t_ref, view, t_k)
    return CornerSet(view, objects, rays[:, :2] / rays[:, 2:3], tau, rotvec, centre_views, weights)


def centre_interpolation(
    t_ref: FloatArray, view: NDArray[np.intp], t_k: FloatArray
) -> tuple[NDArray[np.intp], FloatArray]:
    """Per corner the views (M, 3) (previous, own, next) and Lagrange weights (M, 3) whose
    weighted centres give the camera's centre at ``t_k``: a parabola through the three, a line
    through two at a gap (the missing neighbour's weight 0), the view's own alone."""
    n = t_ref.size
    index = np.arange(n)
    dt = np.diff(t_ref)
    interval = float(np.median(dt)) if dt.size else 0.0
    gap = dt > MAX_GAP_INTERVALS * interval
    has_previous = ~np.concatenate([[True], gap])
    has_next = ~np.concatenate([gap, [True]])
    views = np.stack(
        [np.where(has_previous, index - 1, index), index, np.where(has_next, index + 1, index)],
        axis=1,
    )[view]
    present = np.stack([has_previous[view], np.ones(view.size, bool), has_next[view]], axis=1)
    t = t_ref[views]  # (M, 3) the three views' instants (a missing one repeats the own view's)
    weights = np.zeros((view.size, 3))
    for j in range(3):  # Lagrange basis over the present instants
        w = present[:, j].astype(float)
        for m in range(3):
            if m != j:
                use = present[:, m] & present[:, j]
                w *= np.where(use, (t_k - t[:, m]) / np.where(use, t[:, j] - t[:, m], 1.0), 1.0)
        weights[:, j] = w
    return views, weights


def _skew(a: FloatArray) -> FloatArray:
    """Cross-product matrices (..., 3, 3) of vectors (..., 3): ``skew(a) @ b = a × b``."""
    x, y, z = np.moveaxis(a, -1, 0)
    zero = np.zeros_like(x)
    return np.stack(
        [np.stack([zero, -z, y], -1), np.stack([z, zero, -x], -1), np.stack([-y, x, zero], -1)],
        axis=-2,
    )


def corner_residuals(
    R_ct: FloatArray, c: FloatArray, Q: FloatArray, corners: CornerSet, *, jacobian: bool = False
) -> tuple[FloatArray, csr_matrix | None]:
    """Normalised reprojection residuals (2M,) and, if asked, their Jacobian (2M, 6V + 3).

    Parameters per view: a rotation ``ε`` (``R_ct ← Exp(ε) R_ct``, camera axes) and the centre
    ``c``; then ``φ`` (``Q ← Exp(φ) Q``).
    """
    i = corners.view
    n_views = R_ct.shape[0]
    centre = np.einsum("kj,kjl->kl", corners.centre_weights, c[corners.centre_views])
    d = corners.objects - centre
    y = np.einsum("kij,kj->ki", R_ct[i], d)
    w = corners.gyro_rotvec @ Q.T  # the camera's rotation t_ref → t_k, camera axes
    D = Rotation.from_rotvec(-w).as_matrix()  # (M, 3, 3): t_ref's axes → t_k's
    P = np.einsum("kij,kj->ki", D, y)
    z = P[:, 2]
    residual = (P[:, :2] / z[:, None] - corners.normalised).ravel()
    if not jacobian:
        return residual, None
    m = i.size
    du_dP = np.zeros((m, 2, 3))
    du_dP[:, 0, 0] = du_dP[:, 1, 1] = 1.0 / z
    du_dP[:, :, 2] = -P[:, :2] / (z**2)[:, None]
    A = du_dP @ D  # (M, 2, 3): d residual / d y
    d_rot = -A @ _skew(y)  # y ← y + ε × y
    d_centre = -A @ R_ct[i]  # d residual / d the corner's centre
    d_phi = -du_dP @ _skew(P) @ _skew(w)  # small-angle: P ≈ y − w × y, w ← w + φ × w
    rows = np.repeat(np.arange(2 * m).reshape(m, 2), 3, axis=1)  # (M, 6): each row thrice
    blocks = [
        (rows, 6 * i[:, None] + np.arange(3), d_rot),
        *[
            (rows, 6 * corners.centre_views[:, j, None] + 3 + np.arange(3),
             d_centre * corners.centre_weights[:, j, None, None])
            for j in range(3)
        ],
        (rows, np.full((m, 3), 6 * n_views) + np.arange(3), d_phi),
    ]  # fmt: skip
    r_idx, c_idx, values = [], [], []
    for row, col, value in blocks:
        r_idx.append(row.reshape(m, 2, 3).ravel())
        c_idx.append(np.broadcast_to(col[:, None, :], (m, 2, 3)).ravel())
        values.append(value.ravel())
    J = coo_matrix(
        (np.concatenate(values), (np.concatenate(r_idx), np.concatenate(c_idx))),
        shape=(2 * m, 6 * n_views + 3),
    ).tocsr()  # duplicates (a missing neighbour's zero weight on the own view) add up
    return residual, J


def apply_step(
    R_ct: FloatArray, c: FloatArray, Q: FloatArray, step: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    n = R_ct.shape[0]
    per_view = step[: 6 * n].reshape(n, 6)
    R_new = Rotation.from_rotvec(per_view[:, :3]).as_matrix() @ R_ct
    Q_new = Rotation.from_rotvec(step[6 * n :]).as_matrix() @ Q
    return R_new, c + per_view[:, 3:], Q_new


def _huber(residual: FloatArray) -> FloatArray:
    """Per-residual IRLS weights (2M,): 1 inside :data:`HUBER_SIGMAS` robust σ of each corner's
    residual norm, falling as 1/norm beyond (both coordinates of a corner alike)."""
    norm = np.hypot(residual[0::2], residual[1::2])
    sigma = 1.4826 * float(np.median(norm)) if norm.size else 0.0
    limit = HUBER_SIGMAS * max(sigma, 1e-12)
    weight = np.where(norm <= limit, 1.0, limit / np.maximum(norm, 1e-300))
    return np.repeat(weight, 2)
