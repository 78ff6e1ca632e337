"""FD-AROC: the feature-detection ROC metric of the thesis (§3.4) and its MinDist companion.

A deblurring method is scored by how well a corner detector run on its output finds the
ground-truth corners, over the detector's whole threshold range. Every convention is stated here
once (DESIGN.md, "Benchmark definitions"):

**Images.** ``(H, W)`` grey, or ``(H, W, 3)`` RGB (converted to grey with OpenCV's luma weights).
Float images are taken to be in ``[0, 1]``; integer images are divided by their dtype's maximum.
Harris and Shi-Tomasi run on the float32 ``[0, 1]`` image (overshoot of deblurred frames is kept);
FAST, ORB and SIFT need 8 bits: ``round(clip(image, 0, 1) * 255)``.

**Points.** Every point array is ``(K, 2)`` in pixel coordinates ``(x, y)`` = (column, row), the
OpenCV keypoint convention, with ``(0, 0)`` the centre of the top-left pixel.

**Detectors and thresholds.** Each detector yields *candidates*: locations with a response, after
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

The detections at threshold ``t`` are the candidates with response ``>= t``.
:func:`sweep_thresholds` spans the candidates' response range from the largest response (one
detection, "almost nothing") to the smallest (every candidate). By default
(``spacing="geometric"``) the number of detections grows geometrically from 1 to all candidates,
so the region where the detections are about as many as the corners is resolved however many
weak noise maxima there are; ``"quantile"`` spaces the counts linearly and ``"linear"`` spaces the
thresholds evenly in response value. To compare methods at the same thresholds (DESIGN.md), compute
the thresholds once (e.g. on the blurred frame) and pass them as ``thresholds=`` to
:func:`roc_curve` / :func:`roc_points`.

**Matching.** A detection is a true positive when it is matched one-to-one to a ground-truth
corner within ``radius``: the circle's *diameter* is the frame's largest blur extent (§3.4.1),
so ``radius = max(blur_px / 2, min_radius)`` with ``min_radius = 1.5`` px so that sharp frames
still tolerate the detectors' pixel-level localisation. Optionally the radius is capped,
``radius = max(min(blur_px / 2, max_radius), min_radius)``: the thesis's circle presumes corners
farther apart than the blur (its checkerboard); with dense ground truth (e.g. Shi-Tomasi corners
of a textured scene, ~10 px apart) a 25 px circle covers the whole frame, every detection finds
some corner and FD-AROC tends to 1 as the blur *grows*. ``max_radius = corner_spacing / 2``
(:func:`corner_spacing`, the median nearest-neighbour distance) keeps neighbouring circles
apart; ``lbds bench`` uses that cap, :func:`roc_curve` applies none unless asked.
The assignment is a *maximum-cardinality* bipartite matching (Hopcroft-Karp) on the
detection-corner pairs at distance ``<= radius``: TP is the largest number of corners that can
be given distinct detections. Detections left over --
including a second detection near an already matched corner (the "diplopia" effect) -- are false
positives; corners left over are false negatives.

**Rates.** ``TPR = TP / (TP + FN) = TP / M`` (eq. 3.18, ``M`` ground-truth corners, which must be
> 0) and ``FPR = FP / (TP + FP)`` (eq. 3.20, i.e. 1 - precision). When nothing is detected,
``FPR := 0`` (and TPR = 0): no detection, no false alarm.

**Area (FD-AROC).** The points are sorted by FPR (ties by TPR) and closed by two end points,
then integrated with the trapezoid rule:

* start ``(0, 0)``: the empty detection set, i.e. the operating point of an infinitely high
  threshold under the convention above;
* end ``(1, TPR_max)``: the limit of adding ever more false detections to the most permissive
  operating point -- FPR tends to 1 while TP, hence TPR, stays at its maximum.

A perfect detector (every point at FPR 0) scores 1, a detector that finds no corner (TPR 0
everywhere) scores 0, as §3.4.1 states. ``(1, 1)`` is *not* used as the end point: it would give
a detector that never finds a corner an area of up to 0.5.

**MinDist.** The smallest Euclidean distance from a measured point to the ideal ``(FPR 0, TPR 1)``;
the end points are not measured points and are not included.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching
from scipy.spatial import cKDTree

from lbds.schemas.errors import InputError

__all__ = [
    "DETECTORS",
    "MIN_RADIUS_PX",
    "SPACINGS",
    "RocCurve",
    "candidates",
    "corner_spacing",
    "detect",
    "fast_response",
    "fd_aroc",
    "harris_response",
    "match_one_to_one",
    "min_dist",
    "roc_curve",
    "roc_from_candidates",
    "roc_points",
    "shi_tomasi_response",
    "sweep_thresholds",
]

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.floating[Any]]
Detector = Literal["harris", "shi-tomasi", "fast", "orb", "sift"]
Spacing = Literal["geometric", "quantile", "linear"]
SPACINGS: tuple[str, ...] = ("geometric", "quantile", "linear")
DETECTORS: tuple[str, ...] = ("harris", "shi-tomasi", "fast", "orb", "sift")
MIN_RADIUS_PX = 1.5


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
    arr = _grey(image)
    if np.issubdtype(arr.dtype, np.integer):
        return (arr.astype(np.float32) / np.float32(np.iinfo(arr.dtype).max)).astype(np.float32)
    if arr.dtype == np.bool_ or np.issubdtype(arr.dtype, np.floating):
        out = np.ascontiguousarray(arr, dtype=np.float32)
        if not np.all(np.isfinite(out)):
            raise InputError("image contains NaN or infinite values")
        return out
    raise InputError(f"image has unsupported dtype {arr.dtype}")


def _to_uint8(image: npt.NDArray[Any]) -> npt.NDArray[np.uint8]:
    """Grey uint8 image: uint8 as is, others through [0, 1] (clipped) times 255."""
    arr = _grey(image)
    if arr.dtype == np.uint8:
        return np.ascontiguousarray(arr)
    f = _to_float01(arr)
    return np.rint(np.clip(f, 0.0, 1.0) * 255.0).astype(np.uint8)


def _check_points(points: npt.NDArray[Any], name: str) -> npt.NDArray[np.float64]:
    p = np.asarray(points, dtype=np.float64)
    if p.size == 0:
        return np.zeros((0, 2), dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"{name} must be (K, 2) (x, y) points, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{name} contains NaN or infinite values")
    return p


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
) -> tuple[npt.NDArray[np.float64], FloatArray]:
    if len(keypoints) == 0:
        return np.zeros((0, 2)), np.zeros(0)
    pts = np.asarray(cv2.KeyPoint.convert(keypoints), dtype=np.float64).reshape(-1, 2)
    resp = np.fromiter((kp.response for kp in keypoints), dtype=np.float64, count=len(keypoints))
    return pts, resp


def _map_maxima(
    response: npt.NDArray[np.float32], nms_radius: int
) -> tuple[npt.NDArray[np.float64], FloatArray]:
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
    lab = labels[rows, cols]
    count = np.bincount(lab, minlength=n_labels)[1:]
    cx = np.bincount(lab, weights=cols, minlength=n_labels)[1:] / count
    cy = np.bincount(lab, weights=rows, minlength=n_labels)[1:] / count
    value = np.zeros(n_labels)
    value[lab] = response[rows, cols]
    return np.column_stack([cx, cy]), value[1:]


def candidates(
    image: npt.NDArray[Any], detector: str, **options: Any
) -> tuple[npt.NDArray[np.float64], FloatArray]:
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


def _merge_duplicates(
    pts: npt.NDArray[np.float64], resp: FloatArray
) -> tuple[npt.NDArray[np.float64], FloatArray]:
    key = np.round(pts * 1000.0).astype(np.int64)
    order = np.lexsort((-resp, key[:, 1], key[:, 0]))
    key_sorted = key[order]
    first = np.ones(len(order), dtype=bool)
    first[1:] = np.any(key_sorted[1:] != key_sorted[:-1], axis=1)
    keep = order[first]
    return pts[keep], resp[keep]


def detect(
    image: npt.NDArray[Any], detector: str, threshold: float, **options: Any
) -> npt.NDArray[np.float64]:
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


def _thresholds_from_responses(
    responses: FloatArray, n: int, spacing: str
) -> npt.NDArray[np.float64]:
    if n < 1:
        raise InputError(f"n must be >= 1, got {n}")
    if spacing not in SPACINGS:
        raise InputError(f"spacing must be one of {SPACINGS}, got {spacing!r}")
    if len(responses) == 0:
        return np.full(n, np.inf)
    desc = np.sort(np.asarray(responses, dtype=np.float64))[::-1]
    if spacing == "linear":
        return np.linspace(desc[0], desc[-1], n)
    if spacing == "geometric":
        counts = np.rint(np.geomspace(1, len(desc), n)).astype(np.intp)
    else:
        counts = np.rint(np.linspace(1, len(desc), n)).astype(np.intp)
    return desc[counts - 1]


def sweep_thresholds(
    image: npt.NDArray[Any],
    detector: str,
    *,
    n: int = 100,
    spacing: Spacing = "geometric",
    **options: Any,
) -> npt.NDArray[np.float64]:
    """``n`` thresholds spanning the detector's candidate responses on ``image``.

    From the largest response (a single detection) down to the smallest (every candidate
    detected). ``"geometric"``: the number of detections grows geometrically from 1 to all
    ``K`` candidates (``K^(1/(n-1))`` per step), which resolves the ROC's knee -- where the
    detections are about as many as the corners -- even when noise maxima make ``K`` far
    larger; ``"quantile"``: it grows linearly; ``"linear"``: thresholds evenly spaced in
    response value. An image without candidates gives ``n`` infinite thresholds (nothing
    detected at any of them).

    Returns:
        ``(n,)`` float64 thresholds in decreasing order (repeated values are possible).
    """
    _, resp = candidates(image, detector, **options)
    return _thresholds_from_responses(resp, n, spacing)


# --------------------------------------------------------------------------------------------
# matching and the ROC
# --------------------------------------------------------------------------------------------


def _radius(blur_px: float, min_radius: float, max_radius: float | None = None) -> float:
    if not np.isfinite(blur_px) or blur_px < 0:
        raise InputError(f"blur_px must be finite and >= 0, got {blur_px}")
    if not np.isfinite(min_radius) or min_radius < 0:
        raise InputError(f"min_radius must be finite and >= 0, got {min_radius}")
    radius = 0.5 * float(blur_px)
    if max_radius is not None:
        if not max_radius > 0:
            raise InputError(f"max_radius must be > 0, got {max_radius}")
        radius = min(radius, float(max_radius))
    return max(radius, float(min_radius))


def corner_spacing(corners: npt.NDArray[Any]) -> float:
    """Median distance from a ground-truth corner to its nearest other corner, in pixels.

    Half of it is the ``max_radius`` of :func:`roc_curve` that keeps neighbouring corners'
    matching circles apart (module docstring, "Matching"); ``inf`` for fewer than 2 corners.
    """
    gt = _check_points(corners, "corners")
    if len(gt) < 2:
        return math.inf
    return float(np.median(cKDTree(gt).query(gt, k=2)[0][:, 1]))


def _pair_graph(
    detections: npt.NDArray[np.float64], corners: npt.NDArray[np.float64], radius: float
) -> csr_matrix:
    """Biadjacency (detections x corners) of the pairs at distance <= radius."""
    near, graph = _near_pair_graph(detections, corners, radius)
    full = csr_matrix((len(detections), len(corners)), dtype=np.int8)
    if len(near) == 0:
        return full
    rows = np.repeat(near, np.diff(graph.indptr))
    return csr_matrix(
        (graph.data, (rows, graph.indices)), shape=(len(detections), len(corners)), dtype=np.int8
    )


def _near_pair_graph(
    detections: npt.NDArray[np.float64], corners: npt.NDArray[np.float64], radius: float
) -> tuple[npt.NDArray[np.intp], csr_matrix]:
    """The detections with a corner within ``radius`` and their biadjacency to the corners.

    Returns:
        ``near`` ``(N,)`` indices of those detections (increasing) and the ``(N, M)`` graph
        whose row ``i`` is detection ``near[i]``. The other detections can never be matched.
    """
    k, m = len(detections), len(corners)
    if k == 0 or m == 0:
        return np.zeros(0, dtype=np.intp), csr_matrix((0, m), dtype=np.int8)
    # a conservative raster of the discs first (cheap), then exact distances on what it keeps
    reach = math.ceil(radius) + 2
    origin = np.floor(np.minimum(detections.min(axis=0), corners.min(axis=0))) - reach
    size = np.ceil(np.maximum(detections.max(axis=0), corners.max(axis=0)) - origin) + reach + 1
    mask = np.zeros((int(size[1]), int(size[0])), dtype=np.uint8)
    for x, y in np.rint(corners - origin).astype(np.int64):
        cv2.circle(mask, (int(x), int(y)), reach, 1, thickness=-1)
    pix = np.rint(detections - origin).astype(np.int64)
    near = np.flatnonzero(mask[pix[:, 1], pix[:, 0]])
    if len(near) == 0:
        return near, csr_matrix((0, m), dtype=np.int8)
    pairs = cKDTree(detections[near]).sparse_distance_matrix(
        cKDTree(corners), radius, output_type="ndarray"
    )
    keep = np.unique(pairs["i"])
    rows = np.searchsorted(keep, pairs["i"])
    near = near[keep]
    graph = csr_matrix(
        (np.ones(len(rows), dtype=np.int8), (rows, pairs["j"])), shape=(len(near), m), dtype=np.int8
    )
    return near, graph


def _matching_size(graph: csr_matrix) -> int:
    if graph.nnz == 0:
        return 0
    match = maximum_bipartite_matching(graph, perm_type="column")
    return int(np.count_nonzero(match >= 0))


def _prefix_matching_sizes(
    graph: csr_matrix, prefixes: npt.NDArray[np.intp]
) -> npt.NDArray[np.intp]:
    """Maximum matching size of the first ``p`` rows of ``graph`` for every ``p`` in ``prefixes``.

    The size ``TP(p)`` is non-decreasing in ``p`` and grows by at most 1 per added row, so
    between two computed prefixes ``a < b``: ``TP(a) == TP(b)`` fixes every prefix between them
    to that value, and ``TP(b) - TP(a) == b - a`` fixes them to ``TP(a) + (p - a)``. Only the
    other intervals are bisected, which needs far fewer matchings than one per prefix.
    """
    unique = np.unique(np.asarray(prefixes, dtype=np.intp))
    sizes: dict[int, int] = {}

    def size(p: int) -> int:
        if p not in sizes:
            sizes[p] = _matching_size(graph[:p]) if p > 0 else 0
        return sizes[p]

    stack = [(0, len(unique) - 1)] if len(unique) else []
    while stack:
        lo, hi = stack.pop()
        a, b = int(unique[lo]), int(unique[hi])
        ta, tb = size(a), size(b)
        if hi - lo <= 1:
            continue
        if ta == tb or tb - ta == b - a:
            for i in range(lo + 1, hi):
                p = int(unique[i])
                sizes[p] = ta if ta == tb else ta + (p - a)
            continue
        mid = (lo + hi) // 2
        stack.append((lo, mid))
        stack.append((mid, hi))
    return np.array([sizes[int(p)] for p in prefixes], dtype=np.intp)


def match_one_to_one(
    detections: npt.NDArray[Any], corners: npt.NDArray[Any], *, radius: float
) -> int:
    """Number of true positives: the maximum one-to-one matching within ``radius``.

    Args:
        detections: ``(K, 2)`` detected ``(x, y)`` points.
        corners: ``(M, 2)`` ground-truth ``(x, y)`` corners.
        radius: largest detection-corner distance of a match (inclusive), >= 0.

    Returns:
        TP, between 0 and ``min(K, M)``; ``K - TP`` detections are false positives.
    """
    if not np.isfinite(radius) or radius < 0:
        raise InputError(f"radius must be finite and >= 0, got {radius}")
    det = _check_points(detections, "detections")
    gt = _check_points(corners, "corners")
    return _matching_size(_pair_graph(det, gt, float(radius)))


@dataclass(frozen=True)
class RocCurve:
    """One frame's feature-detection ROC (module docstring for every convention).

    Attributes:
        thresholds: ``(T,)`` thresholds, in the order given (default: decreasing).
        n_detections: ``(T,)`` detections at each threshold (TP + FP).
        tp: ``(T,)`` true positives.
        n_corners: ground-truth corners ``M`` (TP + FN).
        radius: matching radius in pixels.
        fpr: ``(T,)`` ``FP / (TP + FP)``, 0 when nothing is detected.
        tpr: ``(T,)`` ``TP / M``.
    """

    thresholds: npt.NDArray[np.float64]
    n_detections: npt.NDArray[np.int64]
    tp: npt.NDArray[np.int64]
    n_corners: int
    radius: float
    fpr: npt.NDArray[np.float64]
    tpr: npt.NDArray[np.float64]

    @property
    def points(self) -> npt.NDArray[np.float64]:
        """``(T, 2)`` ``(fpr, tpr)``."""
        return np.column_stack([self.fpr, self.tpr])

    @property
    def fd_aroc(self) -> float:
        return fd_aroc(self.points)

    @property
    def min_dist(self) -> float:
        return min_dist(self.points)


def roc_from_candidates(
    points: npt.NDArray[Any],
    responses: npt.NDArray[Any],
    corners: npt.NDArray[Any],
    thresholds: npt.NDArray[Any],
    *,
    radius: float,
) -> RocCurve:
    """The ROC of precomputed candidates (see :func:`candidates`) over ``thresholds``.

    Args:
        points: ``(K, 2)`` candidate ``(x, y)`` points.
        responses: ``(K,)`` their responses.
        corners: ``(M, 2)`` ground-truth corners, ``M >= 1``.
        thresholds: ``(T,)`` thresholds; detections at ``t`` are the candidates with
            response >= ``t``.
        radius: matching radius in pixels.
    """
    pts = _check_points(points, "points")
    resp = np.asarray(responses, dtype=np.float64).reshape(-1)
    if len(resp) != len(pts):
        raise InputError(f"{len(pts)} points but {len(resp)} responses")
    gt = _check_points(corners, "corners")
    if len(gt) == 0:
        raise InputError("corners must not be empty: TPR = TP / (TP + FN) is undefined")
    th = np.asarray(thresholds, dtype=np.float64).reshape(-1)
    if th.size == 0 or np.any(np.isnan(th)):
        raise InputError("thresholds must be a non-empty array without NaN")
    order = np.argsort(-resp, kind="stable")
    pts, resp = pts[order], resp[order]
    near, graph = _near_pair_graph(pts, gt, float(radius))
    # number of candidates with response >= t (responses are sorted in decreasing order)
    counts = np.searchsorted(-resp, -th, side="right").astype(np.int64)
    # of those, the ones with a corner within the radius (only they can be true positives)
    near_counts = np.searchsorted(near, counts, side="left")
    tp = _prefix_matching_sizes(graph, near_counts).astype(np.int64)
    m = len(gt)
    with np.errstate(divide="ignore", invalid="ignore"):
        fpr = np.where(counts > 0, (counts - tp) / np.maximum(counts, 1), 0.0)
    tpr = tp / m
    return RocCurve(
        thresholds=th,
        n_detections=counts,
        tp=tp,
        n_corners=m,
        radius=float(radius),
        fpr=fpr.astype(np.float64),
        tpr=tpr.astype(np.float64),
    )


def roc_curve(
    image: npt.NDArray[Any],
    corners: npt.NDArray[Any],
    *,
    blur_px: float,
    detector: str,
    n_thresholds: int = 100,
    thresholds: npt.NDArray[Any] | None = None,
    spacing: Spacing = "geometric",
    min_radius: float = MIN_RADIUS_PX,
    max_radius: float | None = None,
    **options: Any,
) -> RocCurve:
    """Feature-detection ROC of one frame (§3.4.1; conventions in the module docstring).

    Args:
        image: ``(H, W)`` or ``(H, W, 3)`` frame (blurred, deblurred or sharp).
        corners: ``(M, 2)`` ground-truth ``(x, y)`` corners of this frame, ``M >= 1``.
        blur_px: the frame's largest blur extent in pixels (the matching circle's diameter).
        detector: ``"harris"``, ``"shi-tomasi"``, ``"fast"``, ``"orb"`` or ``"sift"``.
        n_thresholds: thresholds of the default sweep (:func:`sweep_thresholds`).
        thresholds: explicit thresholds, overriding the sweep (to share them across methods).
        spacing: spacing of the default sweep.
        min_radius: smallest matching radius in pixels.
        max_radius: largest matching radius in pixels (None: no cap, the blur alone sets it);
            e.g. ``corner_spacing(corners) / 2`` (module docstring, "Matching").
        **options: detector settings (:func:`candidates`).

    Returns:
        The :class:`RocCurve`.
    """
    radius = _radius(blur_px, min_radius, max_radius)
    pts, resp = candidates(image, detector, **options)
    th = (
        _thresholds_from_responses(resp, n_thresholds, spacing)
        if thresholds is None
        else np.asarray(thresholds, dtype=np.float64)
    )
    curve = roc_from_candidates(pts, resp, corners, th, radius=radius)
    logger.debug(
        "%s: %d candidates, %d corners, radius %.2f px, FD-AROC %.4f",
        detector,
        len(pts),
        curve.n_corners,
        radius,
        curve.fd_aroc,
    )
    return curve


def roc_points(
    image: npt.NDArray[Any],
    corners: npt.NDArray[Any],
    *,
    blur_px: float,
    detector: str,
    n_thresholds: int = 100,
    thresholds: npt.NDArray[Any] | None = None,
    min_radius: float = MIN_RADIUS_PX,
    max_radius: float | None = None,
    **options: Any,
) -> npt.NDArray[np.float64]:
    """``(T, 2)`` ``(fpr, tpr)`` points of :func:`roc_curve`, in threshold order."""
    return roc_curve(
        image,
        corners,
        blur_px=blur_px,
        detector=detector,
        n_thresholds=n_thresholds,
        thresholds=thresholds,
        min_radius=min_radius,
        max_radius=max_radius,
        **options,
    ).points


# --------------------------------------------------------------------------------------------
# scalar scores
# --------------------------------------------------------------------------------------------


def _check_roc(points: npt.NDArray[Any]) -> npt.NDArray[np.float64]:
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or p.shape[0] == 0:
        raise InputError(f"points must be a non-empty (T, 2) (fpr, tpr) array, got {p.shape}")
    if not np.all(np.isfinite(p)) or p.min() < 0 or p.max() > 1:
        raise InputError("points must be finite (fpr, tpr) rates in [0, 1]")
    return p


def fd_aroc(points: npt.NDArray[Any]) -> float:
    """FD-AROC: area under the ROC, sorted by FPR, closed by ``(0, 0)`` and ``(1, TPR_max)``.

    Args:
        points: ``(T, 2)`` ``(fpr, tpr)`` rates in ``[0, 1]``.

    Returns:
        The trapezoid-rule area in ``[0, 1]`` (1 = perfect detector, 0 = no corner found).
    """
    p = _check_roc(points)
    order = np.lexsort((p[:, 1], p[:, 0]))
    fpr = np.concatenate([[0.0], p[order, 0], [1.0]])
    tpr = np.concatenate([[0.0], p[order, 1], [p[:, 1].max()]])
    return float(np.trapezoid(tpr, fpr))


def min_dist(points: npt.NDArray[Any]) -> float:
    """MinDist: the smallest distance of a ROC point to the ideal ``(FPR 0, TPR 1)``.

    Args:
        points: ``(T, 2)`` ``(fpr, tpr)`` rates in ``[0, 1]``.

    Returns:
        Distance in ``[0, sqrt(2)]`` (0 = perfect).
    """
    p = _check_roc(points)
    return float(np.min(np.hypot(p[:, 0], 1.0 - p[:, 1])))
