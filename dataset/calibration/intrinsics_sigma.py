"""Standard deviations of a camera calibration's fx, fy, cx, cy: the Jacobian's and a bootstrap's.

Both come from each view's share of the least-squares problem, the Schur complement of its pose:
with ``Aᵢ``, ``Bᵢ`` view i's residual Jacobians (central differences through :class:`Camera`)
with respect to the intrinsics ``θ = [fx, fy, cx, cy, *distortion]`` and to its pose, and ``rᵢ``
its residuals,

* ``Nᵢ = Aᵢᵀ Aᵢ − Aᵢᵀ Bᵢ (Bᵢᵀ Bᵢ)⁻¹ Bᵢᵀ Aᵢ`` and ``gᵢ = Aᵢᵀ rᵢ − Aᵢᵀ Bᵢ (Bᵢᵀ Bᵢ)⁻¹ Bᵢᵀ rᵢ``.

:func:`jacobian_sigma`: ``σ² (Σ Nᵢ)⁻¹`` with ``σ²`` the residual variance: honest only when
every corner's error is independent noise. It is not on real footage: a view's corners share its
blur, its lighting and the lens model's misfit there, so the error moves with the views chosen
(EuRoC imu_april: fx over 454–462 px across random sets of 60 views where the Jacobian says
σ 0.5 px). :func:`bootstrap_sigma` resamples the views instead: each resample's calibration is
one Gauss–Newton step from the solution, ``δθ = −(Σ wᵢ Nᵢ)⁻¹ Σ wᵢ gᵢ`` for the views' counts
``wᵢ`` in the resample (a view drawn twice keeps one pose); σ is the spread of those.

Measured (2026-12-25; the coverage itself in ``bench/calibration_accuracy.py``): on EuRoC cam0
the bootstrap's σ(fx) is 1.7–2.5 px where the Jacobian's is 0.4–0.5 px, and 20 random subsets
of 300 views calibrate within 2σ of the 300-view value in 95–100 % of cases per parameter; on
the virtual rig's radtan lens (calib-checkerboard, 20 s) σ(fx) 5.3 px against the Jacobian's
0.8 px, where 25 full refits of the same resamples spread by 5.1 px and random sets of 60 of its
views by 4.6 px.
"""

# K is a matrix, as in OpenCV's documentation.
# ruff: noqa: N806

import itertools
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from lbds.dataset.calibration.detections import View
from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera

#: Bootstrap resamples of the views.
BOOTSTRAP_RESAMPLES = 500


def project_view(
    camera: Camera, rvec: FloatArray, tvec: FloatArray, points: FloatArray
) -> FloatArray:
    """(M, 2) pixels of target points (M, 3) seen from the pose ``rvec``, ``tvec`` (OpenCV's)."""
    R, _ = cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3))
    return camera.project(points @ R.T + np.asarray(tvec, dtype=np.float64).reshape(3))[0]


def _with_parameters(camera: Camera, theta: FloatArray) -> Camera:
    """A camera with intrinsics ``[fx, fy, cx, cy, *distortion]`` (zero skew)."""
    K = np.array([[theta[0], 0.0, theta[2]], [0.0, theta[1], theta[3]], [0.0, 0.0, 1.0]])
    return Camera(K, theta[4:], camera.lens_model, camera.image_size, camera.line_delay_s)


@dataclass(frozen=True)
class ViewShares:
    """Each view's share of the calibration's normal equations (module docstring).

    Attributes:
        normal: (V, P, P) ``Nᵢ``; gradient: (V, P) ``gᵢ``; squares: (V,) ``|rᵢ|²``;
        residuals: (V,) residual count of each view; theta: (P,) the intrinsics.
    """

    normal: FloatArray
    gradient: FloatArray
    squares: FloatArray
    residuals: FloatArray
    theta: FloatArray


def view_shares(
    camera: Camera,
    views: Sequence[View],
    rvecs: Sequence[FloatArray],
    tvecs: Sequence[FloatArray],
) -> ViewShares:
    """The views' shares at a solution (its camera and every view's pose).

    The Jacobians by central differences, each step one projection of every view's corners.
    """
    K = camera.camera_matrix
    theta = np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2], *camera.distortion], dtype=np.float64)
    p = theta.size
    poses = np.array(
        [np.concatenate([np.ravel(r), np.ravel(t)]) for r, t in zip(rvecs, tvecs, strict=True)],
        dtype=np.float64,
    ).reshape(-1, 6)
    pixels = np.concatenate([v.image_points for v in views]).reshape(-1, 2)
    bounds = np.cumsum([0, *(len(v.image_points) for v in views)])

    def in_camera(pose_step: FloatArray) -> FloatArray:
        """Every view's corners in its camera's axes, each pose moved by ``pose_step`` (6,)."""
        parts = []
        for view, pose in zip(views, poses, strict=True):
            moved = pose + pose_step * np.maximum(1.0, np.abs(pose))
            R, _ = cv2.Rodrigues(moved[:3])
            parts.append(view.object_points @ R.T + moved[3:])
        return np.concatenate(parts).reshape(-1, 3)

    def residual(cam: Camera, points: FloatArray) -> FloatArray:
        return cam.project(points)[0] - pixels  # (ΣM, 2)

    base = in_camera(np.zeros(6))
    r0 = residual(camera, base)
    A = np.empty((*r0.shape, p))  # (ΣM, 2, P)
    for j in range(p):
        step = np.zeros(p)
        step[j] = 1e-6 * max(1.0, abs(theta[j]))
        plus = residual(_with_parameters(camera, theta + step), base)
        minus = residual(_with_parameters(camera, theta - step), base)
        A[..., j] = (plus - minus) / (2 * step[j])
    B = np.empty((*r0.shape, 6))
    for j in range(6):
        step = np.zeros(6)
        step[j] = 1e-7
        plus, minus = residual(camera, in_camera(step)), residual(camera, in_camera(-step))
        scale = 1e-7 * np.maximum(1.0, np.abs(np.repeat(poses[:, j], np.diff(bounds))))
        B[..., j] = (plus - minus) / (2 * scale[:, None])
    normal = np.zeros((len(views), p, p))
    gradient = np.zeros((len(views), p))
    squares = np.zeros(len(views))
    for i, (a, b) in enumerate(itertools.pairwise(bounds)):
        Ai, Bi, ri = A[a:b].reshape(-1, p), B[a:b].reshape(-1, 6), r0[a:b].ravel()
        solve = np.linalg.lstsq(Bi.T @ Bi, Bi.T, rcond=None)[0]  # (BᵀB)⁻¹ Bᵀ
        normal[i] = Ai.T @ Ai - Ai.T @ Bi @ (solve @ Ai)
        gradient[i] = Ai.T @ ri - Ai.T @ Bi @ (solve @ ri)
        squares[i] = float(ri @ ri)
    return ViewShares(normal, gradient, squares, 2.0 * np.diff(bounds), theta)


def jacobian_sigma(shares: ViewShares) -> FloatArray:
    """(4,) σ of fx, fy, cx, cy under independent corner noise; NaN for a singular problem."""
    V, p = shares.gradient.shape
    dof = max(float(shares.residuals.sum()) - p - 6 * V, 1.0)
    try:
        covariance = np.linalg.inv(shares.normal.sum(axis=0)) * (shares.squares.sum() / dof)
    except np.linalg.LinAlgError:
        return np.full(4, np.nan)
    return np.sqrt(np.maximum(np.diag(covariance)[:4], 0.0))


def bootstrap_sigma(
    shares: ViewShares, *, resamples: int = BOOTSTRAP_RESAMPLES, seed: int = 0
) -> FloatArray:
    """(4,) σ of fx, fy, cx, cy over resamples of the views (module docstring); NaN when most
    resamples are singular."""
    V = shares.gradient.shape[0]
    rng = np.random.default_rng(seed)
    counts = rng.multinomial(V, np.full(V, 1.0 / V), size=resamples).astype(np.float64)
    normals = np.einsum("bv,vij->bij", counts, shares.normal)
    gradients = counts @ shares.gradient
    steps = np.full((resamples, gradients.shape[1]), np.nan)
    for k in range(resamples):
        try:
            steps[k] = -np.linalg.solve(normals[k], gradients[k])
        except np.linalg.LinAlgError:
            continue
    finite = np.all(np.isfinite(steps), axis=1)
    if np.count_nonzero(finite) < resamples // 2:
        return np.full(4, np.nan)
    return np.asarray(np.std(steps[finite, :4], axis=0, ddof=1))
