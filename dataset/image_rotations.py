"""Rotation increments of a camera between consecutive images (thesis §4.5).

The rotation between two frames is measured from feature tracks: Lucas–Kanade corners on the
shallowest image pyramid that tracks (:func:`pair_homography`; a deep pyramid aliases fine
texture), a RANSAC homography ``H``, and the rotation of ``K⁻¹ H K`` (:func:`homography_rotation`).
:class:`RotationTracker` takes a recording's images one at a time, by frame id, so that only
frames consecutive in the camera's sequence form a pair. :mod:`lbds.dataset.camera_sync`
compares these rotations with the FOG's.
"""

import itertools
from collections.abc import Iterable
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lbds.schemas.arrays import FloatArray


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


class RotationTracker:
    """Rotation increments between consecutive images, fed one image at a time.

    Only images that are consecutive in the camera's sequence (frame ids differing by one) are
    tracked against each other: a pair across a missing frame spans two frame periods.

    Args:
        camera_matrix: (3, 3) K of the full-size images.
        scale: images are resized by this factor before tracking.

    Attributes:
        rotations: per image after the first, in feed order, the (3,) rotation from the previous
            image (NaN where lost or across a gap in the frame ids).
        pairs: frame id → (3,) rotation from frame ``id − 1`` to frame ``id`` (tracked pairs).
        frame_ids: the frame id of each image fed.
        spread: each image's grey-level standard deviation (of 255), a measure of its texture.
    """

    def __init__(self, camera_matrix: FloatArray, *, scale: float = 0.5) -> None:
        k = np.diag([scale, scale, 1.0]) @ np.asarray(camera_matrix, dtype=float)
        k[0, 2] = (camera_matrix[0, 2] + 0.5) * scale - 0.5
        k[1, 2] = (camera_matrix[1, 2] + 0.5) * scale - 0.5
        self.camera_matrix = k
        self.scale = scale
        self.rotations: list[FloatArray] = []
        self.pairs: dict[int, FloatArray] = {}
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
                h = pair_homography(self._previous, small)
                if h is not None:
                    rot = homography_rotation(h, self.camera_matrix)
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


def image_rotations(
    images: Iterable[NDArray[Any]], camera_matrix: FloatArray, *, scale: float = 0.5
) -> FloatArray:
    """Rotation increments between consecutive images.

    Args:
        images: N (H, W) uint8 frames in order (consumed once; a generator is fine).
        camera_matrix: (3, 3) K of the full-size images.
        scale: images are resized by this factor before tracking.

    Returns:
        (N − 1, 3) rotation from frame i to i + 1 in camera axes, rad; NaN rows where tracking
        failed.
    """
    tracker = RotationTracker(camera_matrix, scale=scale)
    for image in images:
        tracker.add(image)
    return tracker.result()
