"""Registration of a multi-image partner frame into its reference frame's view.

Multi-image deblurring (:func:`~lbds.tools.restoration.multi_image`) needs its frames
registered. Two cases occur in the benchmark (``lbds bench``, "Multi-image partner"):

* **Translation from corners** (rail pairs, the same view at two speeds): a residual shift
  taken from the frames' ground-truth corners when every corner has an unambiguous partner
  (:func:`corner_shift`, :func:`translate`, :func:`register_by_corners`).
* **Rotation from the gyro** (free-running frames of a walking robot): the camera rotation
  between the two mid-exposure instants, integrated from the synchronised gyro rates
  (:func:`rotation_between`), applied as the homography ``K Rᵀ K⁻¹`` of a pure rotation
  (:func:`rotation_homography`, :func:`warp_by_rotation`, :func:`register_by_rotation`).
  :func:`rate_field` and :func:`to_camera_axes` pick the gyro among a split's motion streams.
  The rotation leaves what the camera's translation moved (a walking robot's wall is 1–2 m away:
  several pixels between frames); :func:`refine_by_image` then aligns the warped partner to the
  reference by the images themselves (OpenCV's ECC, a homography, which is exact for a planar
  scene), starting from the gyro's warp.

Conventions: pixels are ``(x, y)``; ``K`` is the ``(3, 3)`` pinhole camera matrix; a rotation
``R`` is the partner camera's orientation in the reference camera's coordinates (as
:func:`lbds.dataset.psf.rotations_from_rates` gives it), so a pixel ``x`` of the reference view
is seen at ``K Rᵀ K⁻¹ x`` in the partner's. Images are resampled bilinearly with mirrored
borders (``cv2.BORDER_REFLECT``). Everything here is pure: arrays in, arrays out.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

from lbds.dataset.psf import rotations_from_rates
from lbds.tools.arrays import AnyFloatArray, FloatArray

__all__ = [
    "GYRO_STREAMS",
    "MIN_SHIFT_PX",
    "corner_shift",
    "rate_field",
    "refine_by_image",
    "register_by_corners",
    "register_by_rotation",
    "rotation_between",
    "rotation_homography",
    "to_camera_axes",
    "translate",
    "warp_by_rotation",
]

log = logging.getLogger(__name__)

#: Motion streams searched first for gyro rates, in this order; then the others as stored.
GYRO_STREAMS: tuple[str, ...] = ("imu", "fog")
#: Shifts at most this large (px, along both axes) are not applied: resampling would only blur.
MIN_SHIFT_PX = 0.01


# --------------------------------------------------------------------------------------------
# translation from corners
# --------------------------------------------------------------------------------------------


def corner_shift(corners: npt.ArrayLike, partner_corners: npt.ArrayLike) -> tuple[float, float]:
    """Translation ``(dx, dy)`` taking the frame's pixel coordinates to its partner's.

    The median offset from each corner of the frame to its nearest partner corner. Zero unless
    both frames have at least two corners and every corner's nearest partner lies within a
    quarter of the frame's corner spacing (the median nearest-neighbour distance), so that the
    shift is unambiguous.

    Args:
        corners: ``(M, 2)`` ground-truth ``(x, y)`` corners of the frame.
        partner_corners: ``(P, 2)`` those of the partner.

    Returns:
        ``(dx, dy)`` pixels: the frame's ``(x, y)`` is the partner's ``(x + dx, y + dy)``.
    """
    a = np.asarray(corners, dtype=np.float64).reshape(-1, 2)
    b = np.asarray(partner_corners, dtype=np.float64).reshape(-1, 2)
    if len(a) < 2 or len(b) < 2:
        return 0.0, 0.0
    spacing = float(np.median(cKDTree(a).query(a, k=2)[0][:, 1]))
    dist, idx = cKDTree(b).query(a)
    if not np.all(dist < 0.25 * spacing):
        return 0.0, 0.0
    d = np.median(b[idx] - a, axis=0)
    return float(d[0]), float(d[1])


def translate(image: AnyFloatArray, dx: float, dy: float) -> AnyFloatArray:
    """``image`` resampled so that its pixel ``(x + dx, y + dy)`` lands at ``(x, y)``.

    Args:
        image: ``(H, W)`` or ``(H, W, C)`` float image (the partner frame).
        dx, dy: the shift of :func:`corner_shift`, pixels.

    Returns:
        The shifted image, same shape and dtype.
    """
    return _resample(cv2.warpAffine, image, np.array([[1.0, 0.0, dx], [0.0, 1.0, dy]]))


def register_by_corners(
    partner_image: AnyFloatArray, corners: npt.ArrayLike, partner_corners: npt.ArrayLike
) -> AnyFloatArray:
    """The partner image in the frame's coordinates, by the corners' :func:`corner_shift`.

    Args:
        partner_image: ``(H, W)`` or ``(H, W, C)`` float image of the partner frame.
        corners: ``(M, 2)`` corners of the frame.
        partner_corners: ``(P, 2)`` corners of the partner.

    Returns:
        The shifted partner image, or ``partner_image`` itself when the shift is at most
        :data:`MIN_SHIFT_PX` along both axes (or ambiguous, hence zero).
    """
    dx, dy = corner_shift(corners, partner_corners)
    if abs(dx) > MIN_SHIFT_PX or abs(dy) > MIN_SHIFT_PX:
        return translate(partner_image, dx, dy)
    return partner_image


# --------------------------------------------------------------------------------------------
# rotation from the gyro
# --------------------------------------------------------------------------------------------


def rate_field(shapes: Mapping[str, Mapping[str, tuple[int, ...]]]) -> tuple[str, str] | None:
    """The gyro among a split's motion streams: the first stream with angular rates.

    Streams are searched in the order of :data:`GYRO_STREAMS`, then the others in the order
    given; a stream qualifies with a ``(T, 3)`` field other than ``t`` whose name contains
    ``angular_velocity`` or ``rate`` (fields in the order given).

    Args:
        shapes: per stream, per field, the field's shape (e.g.
            :meth:`lbds.dataset.split.Sequence.motion_shapes`).

    Returns:
        ``(stream, field)``, or None when no stream has angular rates.
    """
    for stream in (*GYRO_STREAMS, *shapes):
        if stream not in shapes:
            continue
        for name, shape in shapes[stream].items():
            if name == "t" or len(shape) != 2 or shape[1] != 3:
                continue
            if "angular_velocity" in name or "rate" in name:
                return stream, name
    return None


def to_camera_axes(
    stream: str, rates: npt.ArrayLike, calibration: Mapping[str, npt.NDArray[Any]]
) -> FloatArray:
    """Angular rates ``(T, 3)`` of ``stream`` rotated into camera axes.

    Args:
        stream: the motion stream's name.
        rates: ``(T, 3)`` rates in the stream's own axes, rad/s.
        calibration: the split's calibration; ``R_camera_<stream>`` (``R_camera_body`` for
            ``mocap``) rotates the stream's axes into the camera's, the identity when absent.

    Returns:
        ``(T, 3)`` float64 rates about the camera's x, y, z axes.
    """
    name = "R_camera_body" if stream == "mocap" else f"R_camera_{stream}"
    rot = calibration.get(name, np.eye(3))
    out: FloatArray = np.asarray(rates, np.float64) @ rot.T
    return out


def rotation_between(
    t: npt.ArrayLike, rates: npt.ArrayLike, t_ref: float, t_eval: float
) -> FloatArray | None:
    """The camera rotation from ``t_ref`` to ``t_eval``, integrated from gyro rates.

    Samples whose time does not increase are dropped first;
    :func:`lbds.dataset.psf.rotations_from_rates` integrates the rest.

    Args:
        t: ``(T,)`` sample times, seconds on the rig timeline.
        rates: ``(T, 3)`` angular rates in camera axes, rad/s.
        t_ref: the reference instant (the frame's mid-exposure).
        t_eval: the partner's instant (its mid-exposure).

    Returns:
        ``(3, 3)`` orientation of the camera at ``t_eval`` in the camera coordinates of
        ``t_ref``, or None when fewer than two samples exist or they do not cover both instants.
    """
    ts = np.asarray(t, dtype=np.float64)
    w = np.asarray(rates, dtype=np.float64)
    if len(ts) < 2 or min(t_ref, t_eval) < ts[0] or max(t_ref, t_eval) > ts[-1]:
        return None
    keep = np.concatenate([[True], np.diff(ts) > 0])
    rotation: FloatArray = rotations_from_rates(ts[keep], w[keep], t_ref, [t_eval])[0]
    return rotation


def rotation_homography(camera_matrix: npt.ArrayLike, rotation: npt.ArrayLike) -> FloatArray:
    """``K Rᵀ K⁻¹``: a pixel of the reference view to the same scene point's pixel in the other.

    Args:
        camera_matrix: ``(3, 3)`` ``K``.
        rotation: ``(3, 3)`` ``R``, the other camera's orientation in the reference's coordinates.

    Returns:
        ``(3, 3)`` homography.
    """
    k = np.asarray(camera_matrix, dtype=np.float64)
    h: FloatArray = k @ np.asarray(rotation, dtype=np.float64).T @ np.linalg.inv(k)
    return h


def warp_by_rotation(
    image: AnyFloatArray, camera_matrix: npt.ArrayLike, rotation: npt.ArrayLike
) -> AnyFloatArray:
    """``image``, seen from the rotated camera, warped into the reference view.

    Args:
        image: ``(H, W)`` or ``(H, W, C)`` float image taken by the rotated camera.
        camera_matrix: ``(3, 3)`` ``K``.
        rotation: ``(3, 3)`` ``R`` (:func:`rotation_between`).

    Returns:
        The warped image, same shape and dtype (mirrored borders).
    """
    return _resample(cv2.warpPerspective, image, rotation_homography(camera_matrix, rotation))


def _resample(warp: Callable[..., Any], image: AnyFloatArray, matrix: FloatArray) -> AnyFloatArray:
    """``warp`` (``cv2.warpAffine`` or ``cv2.warpPerspective``) of ``image`` by the inverse map
    ``matrix`` (a reference pixel to the image's pixel), bilinear, mirrored borders."""
    height, width = image.shape[:2]
    out: AnyFloatArray = warp(
        image,
        matrix,
        (width, height),
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_REFLECT,
    )
    return out


def register_by_rotation(
    image: AnyFloatArray,
    t: npt.ArrayLike,
    rates: npt.ArrayLike,
    t_ref: float,
    t_eval: float,
    camera_matrix: npt.ArrayLike,
) -> AnyFloatArray | None:
    """:func:`warp_by_rotation` by the :func:`rotation_between` the two instants.

    Args:
        image: ``(H, W)`` or ``(H, W, C)`` float image of the partner, taken at ``t_eval``.
        t: ``(T,)`` gyro sample times, seconds.
        rates: ``(T, 3)`` gyro rates in camera axes, rad/s.
        t_ref: the reference frame's mid-exposure.
        t_eval: the partner's mid-exposure.
        camera_matrix: ``(3, 3)`` ``K``.

    Returns:
        The partner in the reference view, or None when the gyro does not cover both instants.
    """
    rotation = rotation_between(t, rates, t_ref, t_eval)
    if rotation is None:
        return None
    return warp_by_rotation(image, camera_matrix, rotation)


#: ECC's work: its image scale, the Gaussian smoothing of both frames there (px), iterations and
#: the correlation increment at which it stops. Smoothing makes two differently blurred frames
#: of the same view comparable; the half scale keeps a 1280 × 960 pair under 0.2 s.
ECC_SCALE = 0.5
ECC_SIGMA_PX = 2.0
ECC_ITERATIONS = 60
ECC_EPS = 1e-5
#: A refinement that moves the image centre farther than this (px, full scale), or whose
#: correlation coefficient stays under :data:`ECC_MIN_CORRELATION`, is not believed (two views
#: of different scenes "converge" too: at 0.19 in the tests).
ECC_MAX_SHIFT_PX = 40.0
ECC_MIN_CORRELATION = 0.8


def refine_by_image(reference: AnyFloatArray, partner: AnyFloatArray) -> AnyFloatArray | None:
    """``partner`` (already roughly in ``reference``'s view) aligned to it by ECC, or None.

    The homography that maximises the enhanced correlation coefficient between the two frames,
    smoothed by :data:`ECC_SIGMA_PX` at :data:`ECC_SCALE`, starting from the identity. None when
    ECC does not converge, ends under :data:`ECC_MIN_CORRELATION` or moves the image centre more
    than :data:`ECC_MAX_SHIFT_PX`.

    Args:
        reference: ``(H, W)`` or ``(H, W, C)`` float frame.
        partner: the partner frame, same shape, warped by the gyro's rotation.
    """
    grey = [np.asarray(x, dtype=np.float32) for x in (reference, partner)]
    grey = [g.mean(axis=2) if g.ndim == 3 else g for g in grey]
    height, width = grey[0].shape
    small = [
        cv2.GaussianBlur(
            cv2.resize(g, None, fx=ECC_SCALE, fy=ECC_SCALE, interpolation=cv2.INTER_AREA),
            (0, 0),
            ECC_SIGMA_PX,
        )
        for g in grey
    ]
    start = np.eye(3, dtype=np.float32)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, ECC_ITERATIONS, ECC_EPS)
    try:
        mask = np.full(small[0].shape, 255, np.uint8)  # every pixel counts
        correlation, found = cv2.findTransformECC(
            small[0], small[1], start, cv2.MOTION_HOMOGRAPHY, criteria, mask, 1
        )
    except cv2.error as err:
        log.debug("ECC did not converge: %s", err)
        return None
    if not correlation >= ECC_MIN_CORRELATION:
        log.debug("ECC correlation %.3f: the frames do not show one view", correlation)
        return None
    scale = np.diag([ECC_SCALE, ECC_SCALE, 1.0])
    # reference pixel → partner pixel, at full scale
    full = np.linalg.inv(scale) @ np.asarray(found, dtype=np.float64) @ scale
    centre = np.array([width / 2, height / 2, 1.0])
    moved = full @ centre
    if not np.all(np.isfinite(moved)) or moved[2] <= 0:
        return None
    if np.hypot(*(moved[:2] / moved[2] - centre[:2])) > ECC_MAX_SHIFT_PX:
        return None
    return _resample(cv2.warpPerspective, partner, full)
