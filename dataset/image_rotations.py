"""Rotation increments of a camera between consecutive images (thesis §4.5).

The rotation between two frames is measured from feature tracks (:func:`pair_rotation`):
Lucas–Kanade corners tracked in the distorted images on the shallowest image pyramid that tracks
(a deep pyramid aliases fine texture), turned into unit rays by the calibrated lens
(:meth:`lbds.schemas.camera.Camera.unproject`), and a fit of the ray pairs. A fisheye or
radial-tangential lens is thereby handled exactly; a homography through ``K`` of the distorted
pixels (:func:`pair_homography`, :func:`homography_rotation`) is not a model of such an image
(2 mrad off on a fisheye pair where the rays give 3e-5 rad).

Two fits of the rays: a RANSAC homography on their pinhole coordinates projected onto SO(3)
(:func:`normalised_homography_rotation`, the default: on a pinhole camera it is exactly the
former homography through ``K``) and a rotation-only Kabsch fit in RANSAC on the bearing vectors
(:func:`ray_rotation`). Measured on the virtual rig (8 s runs, 22 cm/s, seeds 1-2; the wall at
0.5 m or 1.2 m at the end of the walk): the rotation-only fit lets the walk's translation pose as
rotation (correlation of image and gyro rotations 0.78 at 0.5 m, 0.95 at 1.2 m, against 0.997
with the homography, and sensorhex-48 seed 1 fell below the refusal threshold, 0.58), because the
homography's extra freedom absorbs part of a plane's translational image motion. Two more:
the essential matrix (:func:`essential_rotation`, which separates rotation from translation
where the scene has depth) and a choice between it and the homography per pair by Torr's GRIC
(:func:`gric`).

With a rolling shutter a tracked point in row ``y`` is seen ``Camera.row_delay_s(y)`` after row
0, so each pair also reports the mean row delay of its inlier points (:attr:`RotationTracker.
row_delays`); :mod:`lbds.dataset.camera_sync` shifts that pair's gyro windows by it.
:class:`RotationTracker` takes a recording's images one at a time, by frame id, so that only
frames consecutive in the camera's sequence form a pair.
"""

import itertools
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera

#: RANSAC hypotheses of the rotation-only fit (2 rays each; with half the tracks outliers, the
#: chance that all miss an all-inlier sample is 0.75²⁰⁰ ≈ 1e-25).
RANSAC_HYPOTHESES = 200


def homography_rotation(h: FloatArray, camera_matrix: FloatArray) -> FloatArray:
    """Rotation increment of the camera implied by an inter-frame homography (rotation-only model).

    For a rotating camera ``x₂ = K R₂ᵀ R₁ K⁻¹ x₁`` with ``R`` camera-to-world; with
    ``R₂ = R₁ exp([δ])`` the homography is ``K exp(−[δ]) K⁻¹``, so ``δ = −log(K⁻¹ H K)`` after
    normalising the determinant and projecting onto SO(3).

    Args:
        h: (3, 3) homography mapping pixels of frame 1 to frame 2.
        camera_matrix: (3, 3) K of those pixels.

    Returns:
        (3,) rotation increment δ in camera axes, rad.
    """
    m = np.linalg.inv(camera_matrix) @ h @ camera_matrix
    det = np.linalg.det(m)
    if det <= 0:
        return np.full(3, np.nan)
    m = m / np.cbrt(det)
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    if np.linalg.det(r) < 0:
        return np.full(3, np.nan)
    rotvec, _ = cv2.Rodrigues(r)
    return -np.asarray(rotvec, dtype=float).ravel()


def pair_homography(
    previous: NDArray[Any],
    current: NDArray[Any],
    *,
    max_features: int = 400,
    ransac_px: float = 1.5,
    min_inliers: int = 20,
    pyramid_levels: tuple[int, ...] = (1, 4),
    enough_inliers: float = 0.5,
) -> FloatArray | None:
    """Homography from ``previous`` to ``current`` by tracked corners (LK, forward-backward check).

    The corners are tracked with the shallowest image pyramid of ``pyramid_levels`` first; a
    deeper one is tried only when fewer than ``enough_inliers`` of the corners agree with the
    homography, and the depth with the most inliers wins. A coarse pyramid level reaches
    further but aliases fine texture (a checkerboard's squares shrink below a pixel: the level
    is flat grey and LK starts the finer levels periods off), so a deep pyramid alone loses the
    sharp frames of a fine pattern to the forward-backward check and leaves the blurred,
    noisier ones. A shallow one tracks a few pixels between frames (at half size, depth 1
    about 10 px, 10 mrad at the SensoRHex camera's focal length, depth 4 some 40 px); beyond
    its reach only a part of the corners agrees.

    Args:
        previous, current: (H, W) uint8 images.
        max_features, ransac_px, min_inliers: corners tracked, RANSAC threshold (px), and the
            fewest consistent corners accepted.
        pyramid_levels: LK pyramid depths (``maxLevel``) to try, in order.
        enough_inliers: fraction of the corners that ends the search at a depth.

    Returns:
        (3, 3) homography, or None when too few corners agree at every depth.
    """
    p0 = cv2.goodFeaturesToTrack(previous, max_features, 0.01, 12, blockSize=7)
    if p0 is None or len(p0) < min_inliers:
        return None
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    best: FloatArray | None = None
    best_inliers = min_inliers - 1
    for level in pyramid_levels:
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(
            previous, current, p0, None, winSize=(21, 21), maxLevel=level, criteria=criteria
        )
        p0r, st2, _ = cv2.calcOpticalFlowPyrLK(
            current, previous, p1, None, winSize=(21, 21), maxLevel=level, criteria=criteria
        )
        good = (st1.ravel() == 1) & (st2.ravel() == 1)
        good &= np.linalg.norm((p0 - p0r).reshape(-1, 2), axis=1) < 0.5
        if np.count_nonzero(good) <= best_inliers:
            continue
        h, inliers = cv2.findHomography(p0[good], p1[good], cv2.RANSAC, ransac_px)
        count = 0 if h is None or inliers is None else int(inliers.sum())
        if count > best_inliers:
            best, best_inliers = np.asarray(h, dtype=float), count
        if best_inliers >= enough_inliers * len(p0):
            break
    return best


def kabsch(a: FloatArray, b: FloatArray, weights: FloatArray | None = None) -> FloatArray:
    """Rotation ``R`` minimising ``Σ w |b − R a|²`` over unit vectors (Kabsch / Wahba).

    Args:
        a, b: (..., M, 3) ray pairs (leading axes: independent problems).
        weights: (..., M) non-negative weights; all 1 when None.

    Returns:
        (..., 3, 3) proper rotations.
    """
    w = np.ones(a.shape[:-1]) if weights is None else weights
    h = np.einsum("...m,...mi,...mj->...ij", w, b, a)
    u, _, vt = np.linalg.svd(h)
    d = np.sign(np.linalg.det(u @ vt))
    fix = np.ones((*d.shape, 3))
    fix[..., 2] = np.where(d == 0, 1.0, d)
    return np.asarray((u * fix[..., None, :]) @ vt, dtype=float)


def ray_rotation(
    rays_1: FloatArray,
    rays_2: FloatArray,
    *,
    threshold_rad: float,
    min_inliers: int = 20,
    hypotheses: int = RANSAC_HYPOTHESES,
    seed: int = 0,
) -> tuple[FloatArray, NDArray[np.bool_]] | None:
    """Rotation increment of the camera from ray pairs of one scene point in two frames.

    A rotating camera sees a far point's ray ``b = R₂ᵀ R₁ a`` (``R`` camera-to-world); with
    ``R₂ = R₁ exp([δ])`` that is ``b = exp(−[δ]) a``. RANSAC on two-ray Kabsch fits picks the
    rotation most rays agree with (angle between ``R a`` and ``b`` under ``threshold_rad``), then
    Kabsch on its inliers refines it (twice, re-selecting the inliers).

    Args:
        rays_1, rays_2: (M, 3) unit rays in frames 1 and 2.
        threshold_rad: inlier angle.
        min_inliers: fewest agreeing rays accepted.
        hypotheses: RANSAC samples.
        seed: of the sampler (the answer is reproducible).

    Returns:
        δ (3,) in camera axes, rad, and the inlier mask (M,); None when fewer than
        ``min_inliers`` rays agree.
    """
    m = rays_1.shape[0]
    if m < max(min_inliers, 2):
        return None
    rng = np.random.default_rng(seed)
    first = rng.integers(0, m, hypotheses)
    second = (first + rng.integers(1, m, hypotheses)) % m  # never the same ray twice
    sample = np.stack([first, second], axis=1)
    candidates = kabsch(rays_1[sample], rays_2[sample])  # (S, 3, 3)
    cos_threshold = np.cos(threshold_rad)
    agree = np.einsum("sij,mj,mi->sm", candidates, rays_1, rays_2) > cos_threshold
    inliers = agree[int(np.argmax(agree.sum(axis=1)))]
    for _ in range(2):
        if np.count_nonzero(inliers) < max(min_inliers, 2):
            return None
        rotation = kabsch(rays_1[inliers], rays_2[inliers])
        inliers = np.einsum("ij,mj,mi->m", rotation, rays_1, rays_2) > cos_threshold
    if np.count_nonzero(inliers) < max(min_inliers, 2):
        return None
    rotvec, _ = cv2.Rodrigues(rotation)
    return -np.asarray(rotvec, dtype=float).ravel(), inliers


def _track(
    previous: NDArray[Any], current: NDArray[Any], p0: NDArray[Any], level: int
) -> tuple[NDArray[Any], NDArray[np.bool_]]:
    """LK tracks of corners ``p0`` (K, 1, 2) at pyramid depth ``level`` with a forward-backward
    check (0.5 px): the tracked points (K, 1, 2) and which are good (K,)."""
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(
        previous, current, p0, None, winSize=(21, 21), maxLevel=level, criteria=criteria
    )
    p0r, st2, _ = cv2.calcOpticalFlowPyrLK(
        current, previous, p1, None, winSize=(21, 21), maxLevel=level, criteria=criteria
    )
    good = (st1.ravel() == 1) & (st2.ravel() == 1)
    good &= np.linalg.norm((p0 - p0r).reshape(-1, 2), axis=1) < 0.5
    return p1, good


#: Rays further than this from the optical axis take no part in the homography model (their
#: pinhole coordinates grow without bound towards 90°).
MAX_HOMOGRAPHY_ANGLE_RAD = np.deg2rad(75.0)


def normalised_homography_rotation(
    rays_1: FloatArray,
    rays_2: FloatArray,
    *,
    threshold: float,
    min_inliers: int = 20,
) -> tuple[FloatArray, NDArray[np.bool_]] | None:
    """Rotation increment from ray pairs by a RANSAC homography on their pinhole coordinates.

    The lens is already undone (the rays), so this is :func:`homography_rotation` with ``K = I``
    on ``(x / z, y / z)``. Against a rotation-only fit (:func:`ray_rotation`) the homography's
    eight degrees of freedom absorb part of the image motion that the camera's translation
    causes in front of a plane (the wall): ``H = R − t nᵀ / d``, whose projection onto SO(3)
    keeps only the skew half of ``t nᵀ / d``.

    Args:
        rays_1, rays_2: (M, 3) unit rays in frames 1 and 2.
        threshold: RANSAC reprojection threshold in normalised coordinates (px / f).
        min_inliers: fewest agreeing rays accepted.

    Returns:
        δ (3,) in camera axes, rad, and the inlier mask (M,); None when too few agree.
    """
    n1, n2, usable = _pinhole(rays_1, rays_2)
    if usable.size < max(min_inliers, 4):
        return None
    h, mask = cv2.findHomography(n1, n2, cv2.RANSAC, threshold)
    if h is None or mask is None or int(mask.sum()) < min_inliers:
        return None
    rotation = homography_rotation(np.asarray(h, dtype=float), np.eye(3))
    if not np.all(np.isfinite(rotation)):
        return None
    inliers = np.zeros(rays_1.shape[0], dtype=bool)
    inliers[usable[mask.ravel() == 1]] = True
    return rotation, inliers


def _pinhole(rays_1: FloatArray, rays_2: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[Any]]:
    """The pinhole coordinates (K, 2) of the ray pairs within :data:`MAX_HOMOGRAPHY_ANGLE_RAD`
    of the optical axis in both frames, and their indices (K,)."""
    cos_max = np.cos(MAX_HOMOGRAPHY_ANGLE_RAD)
    usable = np.flatnonzero((rays_1[:, 2] > cos_max) & (rays_2[:, 2] > cos_max))
    return (
        rays_1[usable, :2] / rays_1[usable, 2:],
        rays_2[usable, :2] / rays_2[usable, 2:],
        usable,
    )


def gric(residual_sq: FloatArray, *, sigma: float, manifold_dim: int, parameters: int) -> float:
    """Torr's geometric robust information criterion of a two-view model (lower is better).

    ``GRIC = Σ min(e²/σ², 2 (r − d)) + ln(r) d n + ln(r n) k`` with ``r = 4`` (two image
    points), ``d`` the model's manifold dimension (a homography 2, an essential matrix 3) and
    ``k`` its parameters (8, 5): the homography wins where both fit (a far scene, a pure turn,
    a plane), the essential matrix where the scene's depth and the camera's translation make
    parallax.

    Args:
        residual_sq: (n,) squared residuals (transfer error, Sampson distance), the units of
            ``sigma``.
        sigma: the tracks' noise.
    """
    n, r = residual_sq.size, 4
    rho = np.minimum(residual_sq / sigma**2, 2.0 * (r - manifold_dim))
    return float(np.sum(rho) + np.log(r) * manifold_dim * n + np.log(r * n) * parameters)


def essential_rotation(
    rays_1: FloatArray,
    rays_2: FloatArray,
    *,
    threshold: float,
    min_inliers: int = 20,
) -> tuple[FloatArray, NDArray[np.bool_], float, float] | None:
    """Rotation increment from ray pairs by the essential matrix, with both models' GRIC.

    ``cv2.findEssentialMat`` (RANSAC, five points) on the rays' pinhole coordinates, then
    ``cv2.recoverPose`` (the cheirality check) gives the rotation apart from the translation;
    a homography is fitted to the same tracks so that :func:`gric` can say which model the
    tracks support.

    Args:
        rays_1, rays_2: (M, 3) unit rays in frames 1 and 2.
        threshold: RANSAC threshold in normalised coordinates (px / f); the tracks' noise is
            taken as half of it.
        min_inliers: fewest agreeing rays accepted.

    Returns:
        δ (3,) in camera axes, rad, the inlier mask (M,), and the GRIC of the essential matrix
        and of the homography; None when too few agree.
    """
    n1, n2, usable = _pinhole(rays_1, rays_2)
    if usable.size < max(min_inliers, 5):
        return None
    e, mask = cv2.findEssentialMat(
        n1, n2, np.eye(3), method=cv2.RANSAC, prob=0.999, threshold=threshold
    )
    if e is None or mask is None or int(mask.sum()) < min_inliers:
        return None
    e = np.asarray(e, dtype=float)[:3]
    count, r, _, pose_mask = cv2.recoverPose(e, n1, n2, np.eye(3), mask=mask.copy())
    if int(count) < min_inliers:
        return None
    h, _ = cv2.findHomography(n1, n2, cv2.RANSAC, threshold)
    x1 = np.column_stack([n1, np.ones(len(n1))])
    x2 = np.column_stack([n2, np.ones(len(n2))])
    ex1, etx2 = x1 @ e.T, x2 @ e
    sampson = np.sum(x2 * ex1, axis=1) ** 2 / np.maximum(
        ex1[:, 0] ** 2 + ex1[:, 1] ** 2 + etx2[:, 0] ** 2 + etx2[:, 1] ** 2, 1e-300
    )
    sigma = threshold / 2
    gric_e = gric(sampson, sigma=sigma, manifold_dim=3, parameters=5)
    gric_h = np.inf
    if h is not None:
        mapped = x1 @ np.asarray(h, dtype=float).T
        transfer = np.sum((mapped[:, :2] / mapped[:, 2:] - n2) ** 2, axis=1)
        gric_h = gric(transfer, sigma=sigma, manifold_dim=2, parameters=8)
    inliers = np.zeros(rays_1.shape[0], dtype=bool)
    inliers[usable[np.asarray(pose_mask).ravel() > 0]] = True
    rotvec, _ = cv2.Rodrigues(np.asarray(r, dtype=float))
    return -np.asarray(rotvec, dtype=float).ravel(), inliers, gric_e, gric_h


@dataclass(frozen=True)
class PairRotation:
    """One frame pair's rotation from its tracks (:func:`pair_rotation`).

    Attributes:
        rotation: (3,) δ in camera axes, rad (frame 1 → frame 2).
        mean_row: mean pixel row of the inlier tracks (over both frames), at the tracked scale.
        n_inliers: tracks that agree with the model.
    """

    rotation: FloatArray
    mean_row: float
    n_inliers: int


def pair_rotation(
    previous: NDArray[Any],
    current: NDArray[Any],
    camera: Camera,
    *,
    model: str = "homography",
    max_features: int = 400,
    ransac_px: float = 1.5,
    min_inliers: int = 20,
    pyramid_levels: tuple[int, ...] = (1, 4),
    enough_inliers: float = 0.5,
) -> PairRotation | None:
    """Rotation from ``previous`` to ``current`` by tracked corners and the lens's rays.

    The corners are tracked in the distorted images as :func:`pair_homography` does (shallowest
    pyramid first, a deeper one only when under ``enough_inliers`` of them agree; the depth with
    the most inliers wins); each track becomes a ray pair through ``camera`` (its lens model),
    and the rotation is fitted to the rays.

    Args:
        previous, current: (H, W) uint8 images at the scale of ``camera``.
        camera: the camera of these images (``Camera.scaled`` of the full-size one).
        model: ``"homography"`` (:func:`normalised_homography_rotation`, the default: it keeps
            part of a translation's image motion from posing as rotation), ``"rotation"``
            (:func:`ray_rotation`, Kabsch in RANSAC: exact for a purely rotating camera, valid
            over a fisheye's whole field), ``"essential"`` (:func:`essential_rotation`: the
            rotation apart from the translation, degenerate on a plane) or ``"gric"`` (per
            pair the essential matrix where :func:`gric` prefers it to the homography, else
            the homography); compared in ``bench/sync_real.py``'s model comparison.
        max_features, ransac_px, min_inliers: corners tracked, RANSAC threshold (px at the
            image centre: ``ransac_px / f``), and the fewest consistent corners accepted.
        pyramid_levels, enough_inliers: as :func:`pair_homography`.

    Returns:
        The rotation, or None when too few corners agree at every depth.
    """
    p0 = cv2.goodFeaturesToTrack(previous, max_features, 0.01, 12, blockSize=7)
    if p0 is None or len(p0) < min_inliers:
        return None
    rays_0 = camera.unproject(p0.reshape(-1, 2).astype(float))
    focal = float(np.sqrt(camera.camera_matrix[0, 0] * camera.camera_matrix[1, 1]))
    best: PairRotation | None = None
    for level in pyramid_levels:
        p1, good = _track(previous, current, p0, level)
        if np.count_nonzero(good) < max(min_inliers, (best.n_inliers + 1) if best else 0):
            continue
        rays_1 = camera.unproject(p1.reshape(-1, 2)[good].astype(float))
        if model == "rotation":
            found = ray_rotation(
                rays_0[good], rays_1, threshold_rad=ransac_px / focal, min_inliers=min_inliers
            )
        elif model in ("essential", "gric"):
            pose = essential_rotation(
                rays_0[good], rays_1, threshold=ransac_px / focal, min_inliers=min_inliers
            )
            found = pose[:2] if pose is not None else None
            if model == "gric" and (pose is None or pose[3] <= pose[2]):
                found = normalised_homography_rotation(
                    rays_0[good], rays_1, threshold=ransac_px / focal, min_inliers=min_inliers
                )
        else:
            found = normalised_homography_rotation(
                rays_0[good], rays_1, threshold=ransac_px / focal, min_inliers=min_inliers
            )
        if found is None:
            continue
        rotation, inliers = found
        count = int(np.count_nonzero(inliers))
        if best is None or count > best.n_inliers:
            rows = np.concatenate(
                [p0.reshape(-1, 2)[good][inliers, 1], p1.reshape(-1, 2)[good][inliers, 1]]
            )
            best = PairRotation(rotation, float(np.mean(rows)), count)
        if best.n_inliers >= enough_inliers * len(p0):
            break
    return best


class RotationTracker:
    """Rotation increments between consecutive images, fed one image at a time.

    Only images that are consecutive in the camera's sequence (frame ids differing by one) are
    tracked against each other: a pair across a missing frame spans two frame periods.

    Args:
        camera: the full-size images' camera (a (3, 3) K is read as a pinhole global shutter).
        scale: images are resized by this factor before tracking.
        model: the rotation fit of :func:`pair_rotation`.

    Attributes:
        camera: the camera at the tracked scale (``camera.scaled(scale)``).
        rotations: per image after the first, in feed order, the (3,) rotation from the previous
            image (NaN where lost or across a gap in the frame ids).
        pairs: frame id → (3,) rotation from frame ``id − 1`` to frame ``id`` (tracked pairs).
        row_delays: frame id → the mean row delay (s) of that pair's inlier tracks (0 with a
            global shutter).
        frame_ids: the frame id of each image fed.
        spread: each image's grey-level standard deviation (of 255), a measure of its texture.
    """

    def __init__(
        self, camera: Camera | FloatArray, *, scale: float = 0.5, model: str = "homography"
    ) -> None:
        full = camera if isinstance(camera, Camera) else Camera.pinhole(np.asarray(camera, float))
        self.model = model
        self.camera = full.scaled(scale)
        self.camera_matrix = self.camera.camera_matrix
        self.scale = scale
        self.rotations: list[FloatArray] = []
        self.pairs: dict[int, FloatArray] = {}
        self.row_delays: dict[int, float] = {}
        self.frame_ids: list[int] = []
        self.spread: list[float] = []
        self._previous: NDArray[Any] | None = None

    def add(self, image: NDArray[Any], frame_id: int | None = None) -> None:
        """Track one (H, W) uint8 image against the previous one if it is the next frame.

        Args:
            image: (H, W) uint8.
            frame_id: the camera's frame id (the image's MCAP sequence); None: the one after
                the previous image's.
        """
        small = cv2.resize(image, None, fx=self.scale, fy=self.scale, interpolation=cv2.INTER_AREA)
        previous_id = self.frame_ids[-1] if self.frame_ids else -1
        if frame_id is None:
            frame_id = previous_id + 1
        if self._previous is not None:
            rot = np.full(3, np.nan)
            if frame_id == previous_id + 1:
                found = pair_rotation(self._previous, small, self.camera, model=self.model)
                if found is not None:
                    rot = found.rotation
                    self.row_delays[frame_id] = float(self.camera.row_delay_s(found.mean_row))
                self.pairs[frame_id] = rot
            self.rotations.append(rot)
        self._previous = small
        self.frame_ids.append(int(frame_id))
        self.spread.append(float(np.std(small)))

    def result(self) -> FloatArray:
        """(N − 1, 3) rotation from image i to i + 1 in feed order, rad; NaN where lost."""
        return np.asarray(self.rotations, dtype=float).reshape(-1, 3)

    def rotations_between(self, frame_ids: NDArray[np.int64]) -> FloatArray:
        """Rotations between consecutive entries of ``frame_ids``, (K − 1, 3), rad.

        Row j is the tracked rotation from frame ``frame_ids[j]`` to ``frame_ids[j + 1]`` when
        those are consecutive in the camera's sequence, NaN otherwise (a gap, or lost).
        """
        ids = np.asarray(frame_ids, dtype=np.int64)
        nan = np.full(3, np.nan)
        rows = [
            self.pairs.get(int(b), nan) if b == a + 1 else nan for a, b in itertools.pairwise(ids)
        ]
        return np.asarray(rows, dtype=float).reshape(-1, 3)

    def row_delays_between(self, frame_ids: NDArray[np.int64]) -> FloatArray:
        """Mean row delay (s) of each pair of :meth:`rotations_between`, (K − 1,); 0 if lost."""
        ids = np.asarray(frame_ids, dtype=np.int64)
        return np.asarray(
            [self.row_delays.get(int(b), 0.0) if b == a + 1 else 0.0
             for a, b in itertools.pairwise(ids)],
            dtype=float,
        )  # fmt: skip


def image_rotations(
    images: Iterable[NDArray[Any]], camera: Camera | FloatArray, *, scale: float = 0.5
) -> FloatArray:
    """Rotation increments between consecutive images.

    Args:
        images: N (H, W) uint8 frames in order (consumed once; a generator is fine).
        camera: the full-size images' camera, or their (3, 3) pinhole K.
        scale: images are resized by this factor before tracking.

    Returns:
        (N − 1, 3) rotation from frame i to i + 1 in camera axes, rad; NaN rows where tracking
        failed.
    """
    tracker = RotationTracker(camera, scale=scale)
    for image in images:
        tracker.add(image)
    return tracker.result()
