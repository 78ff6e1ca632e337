"""Corner detectors as the FD-AROC metric uses them: responses, candidates, detections.

The metric itself (thresholds, matching, ROC, FD-AROC) is :mod:`lbds.tools.metrics.fdaroc`;
the conventions here are part of its definition:

**Images.** ``(H, W)`` grey, or ``(H, W, 3)`` RGB (converted to grey with OpenCV's luma weights).
Float images are taken to be in ``[0, 1]``; integer images are divided by their dtype's maximum.
Harris and Shi-Tomasi run on the float32 ``[0, 1]`` image (overshoot of deblurred frames is kept);
FAST, ORB and SIFT need 8 bits: ``round(clip(image, 0, 1) * 255)``.

**Points.** Every point array is ``(K, 2)`` in pixel coordinates ``(x, y)`` = (column, row), the
OpenCV keypoint convention, with ``(0, 0)`` the centre of the top-left pixel.

**Detectors.** Each detector yields *candidates*: locations with a response, after
non-maximum suppression, computed once per image with the most permissive setting:

* ``"harris"``: ``cv2.cornerHarris`` (``block_size=3, ksize=3, k=0.04``);
* ``"shi-tomasi"``: ``cv2.cornerMinEigenVal`` (``block_size=3, ksize=3``);
* ``"fast"``: the FAST-9/16 score map (:func:`fast_response`, equal to OpenCV's ``cornerScore``:
  ``score >= t`` is exactly OpenCV's segment test at threshold ``t``);
* ``"orb"``: ``cv2.ORB`` keypoints (``nfeatures=200000, fastThreshold=1``), response = its Harris
  score (may be negative);
* ``"sift"``: ``cv2.SIFT`` keypoints (``contrastThreshold=0``), response = DoG contrast.

The three response maps are suppressed the same way: a candidate is a pixel with a response > 0
that is >= every response in its ``(2 nms_radius + 1)^2`` window (``nms_radius=1``), and a plateau
of such equal maxima (8-connected) is one candidate at the plateau's centroid -- e.g. the four
tied pixels around an ideal checkerboard corner that falls between pixel centres. (OpenCV's own
FAST suppression, a strict ``>``, drops such plateaus altogether, which loses many corners on
synthetic images; otherwise the candidates are the same.) ORB and SIFT keypoints at the same
location (to 1e-3 px; SIFT's extra orientations) are merged, keeping the largest response.

The detections at threshold ``t`` are the candidates with response ``>= t`` (:func:`detect`).
Which thresholds the metric sweeps is :mod:`lbds.tools.metrics.fdaroc`'s business.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray, FloatArray, as_unit_float

__all__ = [
    "DETECTORS",
    "Detector",
    "candidates",
    "detect",
    "fast_response",
    "harris_response",
    "shi_tomasi_response",
]

log = logging.getLogger(__name__)

Detector = Literal["harris", "shi-tomasi", "fast", "orb", "sift"]
DETECTORS: tuple[str, ...] = ("harris", "shi-tomasi", "fast", "orb", "sift")


# --------------------------------------------------------------------------------------------
# image conversion
# --------------------------------------------------------------------------------------------


def _grey(image: npt.NDArray[Any]) -> npt.NDArray[Any]:
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 3:
        if arr.dtype == np.float64 or arr.dtype == np.bool_:
            arr = arr.astype(np.float32)
        return cv2.cvtColor(arr, cv2.COLOR_RGB2GRAY)
    if arr.ndim != 2:
        raise InputError(f"image must be (H, W) or (H, W, 3), got shape {arr.shape}")
    if arr.size == 0:
        raise InputError("image must not be empty")
    return arr


def _to_float01(image: npt.NDArray[Any]) -> npt.NDArray[np.float32]:
    """Grey float32 image, integer inputs scaled to [0, 1], float inputs as they are."""
    return np.ascontiguousarray(as_unit_float(_grey(image), "image", dtype=np.float32))


def _to_uint8(image: npt.NDArray[Any]) -> npt.NDArray[np.uint8]:
    """Grey uint8 image: uint8 as is, others through [0, 1] (clipped) times 255."""
    arr = _grey(image)
    if arr.dtype == np.uint8:
        return np.ascontiguousarray(arr)
    f = _to_float01(arr)
    return np.rint(np.clip(f, 0.0, 1.0) * 255.0).astype(np.uint8)


# --------------------------------------------------------------------------------------------
# detector responses and candidates
# --------------------------------------------------------------------------------------------


def harris_response(
    image: npt.NDArray[Any], *, block_size: int = 3, ksize: int = 3, k: float = 0.04
) -> npt.NDArray[np.float32]:
    """Harris cornerness ``det(M) - k trace(M)^2`` at every pixel (``cv2.cornerHarris``).

    Args:
        image: ``(H, W)`` or ``(H, W, 3)`` image (module conventions; float32 in [0, 1]).
        block_size: side of the structure tensor's box window.
        ksize: Sobel aperture.
        k: Harris constant.

    Returns:
        ``(H, W)`` float32 response in OpenCV's units for a ``[0, 1]`` image.
    """
    out = cv2.cornerHarris(_to_float01(image), block_size, ksize, k)
    return np.asarray(out, dtype=np.float32)


def shi_tomasi_response(
    image: npt.NDArray[Any], *, block_size: int = 3, ksize: int = 3
) -> npt.NDArray[np.float32]:
    """Shi-Tomasi cornerness, the smaller structure-tensor eigenvalue (``cornerMinEigenVal``).

    Returns:
        ``(H, W)`` float32 response for the ``[0, 1]`` image.
    """
    out = cv2.cornerMinEigenVal(_to_float01(image), block_size, ksize=ksize)
    return np.asarray(out, dtype=np.float32)


# FAST's Bresenham circle of radius 3, as (dx, dy), in circular order
_FAST_CIRCLE = (
    (0, 3), (1, 3), (2, 2), (3, 1), (3, 0), (3, -1), (2, -2), (1, -3),
    (0, -3), (-1, -3), (-2, -2), (-3, -1), (-3, 0), (-3, 1), (-2, 2), (-1, 3),
)  # fmt: skip
_FAST_ARC = 9
_FAST_BAND = 48  # rows per block, to bound memory (and stay in cache)


def fast_response(image: npt.NDArray[Any]) -> npt.NDArray[np.float32]:
    """FAST-9/16 score at every pixel, as OpenCV's ``cornerScore``.

    With ``d_k = I(p) - I(circle_k)`` on the 8-bit image, the score is
    ``max(max_arc min_{k in arc} d_k, max_arc min_{k in arc} -d_k) - 1`` over the 16 arcs of 9
    contiguous circle pixels, so that ``score >= t`` exactly when OpenCV's segment test passes
    at threshold ``t`` (9 contiguous pixels all darker, or all brighter, by more than ``t``).
    The 3-pixel border, where the circle leaves the frame, is 0, as are negative scores.

    Returns:
        ``(H, W)`` float32 scores in 8-bit intensity units (0 ... 254).
    """
    u = _to_uint8(image)
    h, w = u.shape
    out = np.zeros((h, w), dtype=np.float32)
    if h < 7 or w < 7:
        return out
    n = len(_FAST_CIRCLE)
    # saturating uint8 differences: a negative d_k only ever makes an arc's minimum <= 0, i.e.
    # a score of 0 after the final "- 1" and clamp, so clamping each d_k at 0 changes nothing
    for r0 in range(3, h - 3, _FAST_BAND):
        r1 = min(r0 + _FAST_BAND, h - 3)
        centre = u[r0:r1, 3 : w - 3]
        e = np.empty((n + _FAST_ARC - 1, r1 - r0, w - 6), dtype=np.uint8)
        best: npt.NDArray[np.uint8] | None = None
        for darker in (False, True):
            for k, (dx, dy) in enumerate(_FAST_CIRCLE):
                ring = u[r0 + dy : r1 + dy, 3 + dx : w - 3 + dx]
                if darker:
                    cv2.subtract(ring, centre, dst=e[k])
                else:
                    cv2.subtract(centre, ring, dst=e[k])
            e[n:] = e[: _FAST_ARC - 1]  # wrap around the circle
            m2 = np.minimum(e[:-1], e[1:])
            m4 = np.minimum(m2[:-2], m2[2:])
            m8 = np.minimum(m4[:-4], m4[4:])
            m9 = np.minimum(m8[:n], e[_FAST_ARC - 1 : _FAST_ARC - 1 + n])
            arc_best = m9.max(axis=0)
            best = arc_best if best is None else np.maximum(best, arc_best)
        assert best is not None
        out[r0:r1, 3 : w - 3] = np.maximum(best, 1) - 1  # uint8: no wrap-around
    return out


def _keypoints_to_arrays(
    keypoints: Sequence[cv2.KeyPoint],
) -> tuple[FloatArray, AnyFloatArray]:
    if len(keypoints) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    pts = np.asarray(cv2.KeyPoint.convert(keypoints), dtype=np.float64).reshape(-1, 2)
    resp = np.fromiter((kp.response for kp in keypoints), dtype=np.float64, count=len(keypoints))
    return pts, resp


def _map_maxima(
    response: npt.NDArray[np.float32], nms_radius: int
) -> tuple[FloatArray, AnyFloatArray]:
    """Local maxima (> 0) of a response map over a ``(2 r + 1)^2`` window.

    A plateau of equal maxima (8-connected pixels; e.g. the four pixels around an ideal
    checkerboard corner that falls between pixel centres) is one candidate at its centroid.
    """
    if nms_radius < 0:
        raise InputError(f"nms_radius must be >= 0, got {nms_radius}")
    size = 2 * nms_radius + 1
    dilated = cv2.dilate(response, np.ones((size, size), np.uint8))
    mask = (response >= dilated) & (response > 0)
    rows, cols = np.nonzero(mask)
    if len(rows) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    # only equal values can be adjacent maxima, so 8-connected maxima are plateaus
    n_labels, labels = cv2.connectedComponents(mask.astype(np.uint8), connectivity=8)
    lab = np.asarray(labels, dtype=np.intp)[rows, cols]
    count = np.bincount(lab, minlength=n_labels)[1:]
    cx = np.bincount(lab, weights=cols, minlength=n_labels)[1:] / count
    cy = np.bincount(lab, weights=rows, minlength=n_labels)[1:] / count
    value = np.zeros(n_labels)
    value[lab] = response[rows, cols]
    return np.column_stack([cx, cy]), value[1:]


def candidates(
    image: npt.NDArray[Any], detector: str, **options: Any
) -> tuple[FloatArray, AnyFloatArray]:
    """All candidate detections of a detector, strongest first (module docstring).

    Args:
        image: ``(H, W)`` or ``(H, W, 3)`` image.
        detector: one of ``"harris"``, ``"shi-tomasi"``, ``"fast"``, ``"orb"``, ``"sift"``.
        **options: detector settings: ``block_size``, ``ksize``, ``k`` (Harris),
            ``nms_radius`` (Harris, Shi-Tomasi); for ORB and SIFT, keyword arguments of
            ``cv2.ORB.create`` / ``cv2.SIFT.create`` overriding the permissive defaults.

    Returns:
        ``points`` ``(K, 2)`` float64 ``(x, y)`` and ``responses`` ``(K,)`` float64, sorted by
        decreasing response.
    """
    if detector in ("harris", "shi-tomasi"):
        nms_radius = int(options.pop("nms_radius", 1))
        if detector == "harris":
            resp_map = harris_response(image, **options)
        else:
            resp_map = shi_tomasi_response(image, **options)
        pts, resp = _map_maxima(resp_map, nms_radius)
    elif detector == "fast":
        nms_radius = int(options.pop("nms_radius", 1))
        if options:
            raise InputError(f"fast takes only nms_radius, got {sorted(options)}")
        pts, resp = _map_maxima(fast_response(image), nms_radius)
    elif detector == "orb":
        params: dict[str, Any] = {"nfeatures": 200000, "fastThreshold": 1}
        params.update(options)
        pts, resp = _keypoints_to_arrays(cv2.ORB.create(**params).detect(_to_uint8(image)))
    elif detector == "sift":
        params = {"contrastThreshold": 0.0}
        params.update(options)
        pts, resp = _keypoints_to_arrays(cv2.SIFT.create(**params).detect(_to_uint8(image)))
    else:
        raise InputError(f"detector must be one of {DETECTORS}, got {detector!r}")
    if len(pts) and detector in ("orb", "sift"):
        pts, resp = _merge_duplicates(pts, resp)
    order = np.argsort(-resp, kind="stable")
    return pts[order], resp[order]


def _merge_duplicates(pts: FloatArray, resp: AnyFloatArray) -> tuple[FloatArray, AnyFloatArray]:
    key = np.round(pts * 1000.0).astype(np.int64)
    order = np.lexsort((-resp, key[:, 1], key[:, 0]))
    key_sorted = key[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = np.any(key_sorted[1:] != key_sorted[:-1], axis=1)
    keep = order[first]
    return pts[keep], resp[keep]


def detect(image: npt.NDArray[Any], detector: str, threshold: float, **options: Any) -> FloatArray:
    """Detections of ``detector`` at ``threshold``: the candidates with response >= threshold.

    Args:
        image: ``(H, W)`` or ``(H, W, 3)`` image.
        detector: ``"harris"``, ``"shi-tomasi"``, ``"fast"``, ``"orb"`` or ``"sift"``.
        threshold: in the detector's response units (FAST: 8-bit intensity difference).
        **options: see :func:`candidates`.

    Returns:
        ``(K, 2)`` float64 ``(x, y)`` points, strongest first.
    """
    pts, resp = candidates(image, detector, **options)
    return pts[resp >= threshold]
