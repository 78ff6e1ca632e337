"""FD-AROC: the feature-detection ROC metric of the thesis (§3.4) and its MinDist companion.

A deblurring method is scored by how well a corner detector run on its output finds the
ground-truth corners, over the detector's whole threshold range. Every convention is stated here
once (DESIGN.md, "Benchmark definitions"); those of the images, points, detectors and their
candidates are in :mod:`lbds.tools.metrics.detectors`. ``lbds bench``
(:mod:`lbds.tools.benchmark`) scores with :func:`roc_curve` at its defaults: the shared
thresholds, floors and cap are this module's, and nothing else sets them.

**Thresholds.** The detections at threshold ``t`` are the candidates with response ``>= t``.
Two sets of thresholds (``thresholds=`` of :func:`roc_curve`):

* ``"fixed"`` (:func:`detector_thresholds`, :func:`roc_curve`'s default, what ``lbds bench``
  uses): DESIGN.md compares
  methods "on the same frames, detectors and thresholds" and the thesis (§3.4.1) sweeps the
  detector's sensitivity parameter over one set of values, so every method, frame and split of
  a detector is scored at literally the same thresholds: Harris (and Shi-Tomasi, ORB, SIFT)
  ``n_thresholds - 1`` values spaced geometrically over :data:`THRESHOLD_RANGES` (Harris
  ``1e-1`` down to ``1e-12`` in OpenCV's units for a ``[0, 1]`` frame; 100 thresholds = a
  factor 1.29 per step), then ``-inf`` (every candidate); FAST every integer score from 254
  down to 1 (all of its operating points on an 8-bit frame; a threshold between two integers
  detects the same set), then ``-inf``, whatever ``n_thresholds``. A geometric grid treats
  every response scale alike: scaling a method's responses by ``c`` shifts its curve along the
  same grid.
* ``"sweep"`` (:func:`sweep_thresholds`): each frame's own
  thresholds, spanning its candidates' responses from the largest (one detection, "almost
  nothing") to the smallest (every candidate). By default (``spacing="geometric"``) the number
  of detections grows geometrically from 1 to all candidates, so the region where the
  detections are about as many as the corners is resolved however many weak noise maxima
  there are; ``"quantile"`` spaces the counts linearly and ``"linear"`` spaces the thresholds
  evenly in response value. Not the same thresholds across methods, and with 50 000+
  candidates per 1280×960 frame its 100 steps are coarse where it matters (Sp05 checkerboard,
  R-L, Harris: 0.62 against 0.81 with the fixed grid and 0.82 with 2000 steps).

Explicit thresholds (an array) are used as given, e.g. computed once and shared by methods.

**Matching.** A detection is a true positive when it is matched one-to-one to a ground-truth
corner within ``radius``: the circle's *diameter* is the frame's largest blur extent (§3.4.1),
so ``radius = max(blur_px / 2, floor)``. The floor is the detector's own localisation error
(:data:`LOCALISATION_FLOOR_PX`): even on a sharp frame a detector's peaks sit a pixel or more
from the true corner (FAST's a median 2.1 px), and with a smaller circle a sharp frame would
score below a blurred one (a sharp checkerboard scored FAST 0.00 at 1.5 px against 0.81 at its
floor). Each floor is the 95th percentile of the detector's peak-to-corner distance on the
sharp references of a rail and a robot split, rounded up to 0.5 px
(``bench/detector_localisation.py``, 20 frames of Sp05 and SensoRHex): Harris 2.0, Shi-Tomasi
2.5, FAST 3.5, SIFT 3.5, ORB 4.5 px. The radius is capped,
``radius = max(min(blur_px / 2, max_radius), floor)``: the thesis's circle presumes corners
farther apart than the blur (its checkerboard); with dense ground truth (e.g. Shi-Tomasi corners
of a textured scene, ~10 px apart) a 25 px circle covers the whole frame, every detection finds
some corner and FD-AROC tends to 1 as the blur *grows* (the pebble scene's No-DB FD-AROC rose
from 0.61 at Sp02 to 0.97 at Sp05 without the cap). :func:`roc_curve` caps at half the corner
spacing by default (``cap_radius=True``: ``max_radius = corner_spacing / 2``,
:func:`corner_spacing` being the median nearest-neighbour distance), which keeps neighbouring
circles apart, as ``lbds bench`` does; the checkerboard (80 px squares) is capped only from
80 px of blur on. ``cap_radius=False`` lets the blur alone set the radius (up to an explicit
``max_radius``).
The assignment is a *maximum-cardinality* bipartite matching (Hopcroft-Karp) on the
detection-corner pairs at distance ``<= radius``: TP is the largest number of corners that can
be given distinct detections. Detections left over --
including a second detection near an already matched corner (the "diplopia" effect) -- are false
positives; corners left over are false negatives.

**The thesis's counting** (``protocol="thesis"``, ``lbds bench --protocol thesis``): §3.4.1
counts "a detected corner point [...] as a TP if the location of it is in the vicinity of the
ground truth corner", the vicinity being the full circle of the blur's diameter. So: no cap at
half the corner spacing (the floor stays: §3.4.1 has no sharp frames), every detection inside
some corner's circle is a true positive (diplopia is not penalised), FN is the number of corners
with no detection in their circle, ``TPR = TP / (TP + FN)`` (eq. 3.18 as written, which no
longer equals ``TP / M``) and ``FPR = FP / (TP + FP)`` (eq. 3.20). It rewards a cluster of
detections around a blurred corner, so it ranks methods differently from the default
(``protocol="lbds"``), which DESIGN.md settles on; it is there to set our figures beside the
thesis's tables.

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
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import maximum_bipartite_matching
from scipy.spatial import cKDTree

from lbds.schemas.errors import ConfigError, InputError
from lbds.tools.arrays import AnyFloatArray, FloatArray
from lbds.tools.metrics.detectors import candidates

__all__ = [
    "LOCALISATION_FLOOR_PX",
    "PROTOCOLS",
    "SPACINGS",
    "THRESHOLD_MODES",
    "THRESHOLD_RANGES",
    "RocCurve",
    "corner_spacing",
    "detector_thresholds",
    "fd_aroc",
    "match_one_to_one",
    "min_dist",
    "roc_curve",
    "roc_from_candidates",
    "roc_points",
    "sweep_thresholds",
]

log = logging.getLogger(__name__)

Spacing = Literal["geometric", "quantile", "linear"]
SPACINGS: tuple[str, ...] = ("geometric", "quantile", "linear")
#: Each detector's smallest matching radius, px: its localisation error on sharp frames
#: (module docstring, "Matching").
LOCALISATION_FLOOR_PX: dict[str, float] = {
    "harris": 2.0,
    "shi-tomasi": 2.5,
    "fast": 3.5,
    "orb": 4.5,
    "sift": 3.5,
}
#: How true positives are counted (module docstring): one-to-one (DESIGN.md) or as §3.4.1.
Protocol = Literal["lbds", "thesis"]
PROTOCOLS: tuple[str, ...] = ("lbds", "thesis")
#: The two threshold sets of :func:`roc_curve` (module docstring, "Thresholds").
ThresholdMode = Literal["fixed", "sweep"]
THRESHOLD_MODES: tuple[str, ...] = ("fixed", "sweep")
#: Threshold range (largest, smallest) of each detector's responses on [0, 1] images.
THRESHOLD_RANGES: dict[str, tuple[float, float]] = {
    "harris": (1e-1, 1e-12),
    "shi-tomasi": (1.0, 1e-8),
    "fast": (254.0, 1.0),
    "orb": (1e-1, 1e-10),
    "sift": (1.0, 1e-5),
}


# --------------------------------------------------------------------------------------------
# thresholds
# --------------------------------------------------------------------------------------------


def detector_thresholds(detector: str, n: int = 100) -> FloatArray:
    """The fixed thresholds of a detector, shared by every method, frame and split.

    ``n - 1`` thresholds spaced geometrically from the largest to the smallest value of
    :data:`THRESHOLD_RANGES`, then ``-inf`` (every candidate detected). FAST: every integer
    score 254, 253, ..., 1, then ``-inf``, whatever ``n`` (its scores are integers, so these are
    all its operating points).

    Returns:
        ``(T,)`` decreasing thresholds.

    Raises:
        ConfigError: ``n < 2`` (named as the ``--thresholds`` option of ``lbds bench``).
    """
    if n < 2:
        raise ConfigError(f"--thresholds {n}: need at least 2")
    hi, lo = THRESHOLD_RANGES[detector]
    values = np.geomspace(hi, lo, n - 1)
    if detector == "fast":
        values = np.arange(254.0, 0.0, -1.0)  # every integer score: all its operating points
    return np.append(values, -np.inf)


def _thresholds_from_responses(responses: AnyFloatArray, n: int, spacing: str) -> FloatArray:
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
) -> FloatArray:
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


def _check_points(points: npt.NDArray[Any], name: str) -> FloatArray:
    """``(K, 2)`` finite float64 points (an empty input gives ``(0, 2)``)."""
    p = np.asarray(points, dtype=np.float64)
    if p.size == 0:
        return np.zeros((0, 2), dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"{name} must be (K, 2) (x, y) points, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError(f"{name} contains NaN or infinite values")
    return p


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

    Half of it is the cap on the matching radius that keeps neighbouring corners' matching
    circles apart (module docstring, "Matching"); ``inf`` for fewer than 2 corners.
    """
    gt = _check_points(corners, "corners")
    if len(gt) < 2:
        return math.inf
    return float(np.median(cKDTree(gt).query(gt, k=2)[0][:, 1]))


def _pair_graph(detections: FloatArray, corners: FloatArray, radius: float) -> csr_matrix:
    """Biadjacency (detections x corners) of the pairs at distance <= radius."""
    near, graph = near_pair_graph(detections, corners, radius)
    full = csr_matrix((len(detections), len(corners)), dtype=np.int8)
    if len(near) == 0:
        return full
    rows = np.repeat(near, np.diff(graph.indptr))
    return csr_matrix(
        (graph.data, (rows, graph.indices)), shape=(len(detections), len(corners)), dtype=np.int8
    )


def near_pair_graph(
    detections: FloatArray, corners: FloatArray, radius: float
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
    # per column: numpy's reductions over axis 0 of a (K, 2) array are slow
    low = [min(detections[:, a].min(), corners[:, a].min()) for a in (0, 1)]
    high = [max(detections[:, a].max(), corners[:, a].max()) for a in (0, 1)]
    origin = np.floor(np.array(low)) - reach
    size = np.ceil(np.array(high) - origin) + reach + 1
    mask = np.zeros((int(size[1]), int(size[0])), dtype=np.uint8)
    _raster_discs(mask, np.rint(corners - origin).astype(np.int64), reach)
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


#: Disc pixels times corners up to which :func:`_raster_discs` sets the pixels in one go.
_STENCIL_PIXELS = 4_000_000


def _raster_discs(mask: npt.NDArray[np.uint8], centres: npt.NDArray[np.int64], reach: int) -> None:
    """Set ``mask`` to 1 on the discs of radius ``reach`` around ``centres`` ``(M, 2)`` (x, y),
    which lie at least ``reach`` inside it (as ``cv2.circle`` fills them)."""
    disc = np.zeros((2 * reach + 1, 2 * reach + 1), dtype=np.uint8)
    cv2.circle(disc, (reach, reach), reach, 1, thickness=-1)
    dy, dx = np.nonzero(disc)
    if len(dy) * len(centres) > _STENCIL_PIXELS:  # large discs: one at a time
        for x, y in centres:
            cv2.circle(mask, (int(x), int(y)), reach, 1, thickness=-1)
        return
    rows = centres[:, 1, None] + (dy - reach)[None, :]
    cols = centres[:, 0, None] + (dx - reach)[None, :]
    mask[rows.ravel(), cols.ravel()] = 1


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

    thresholds: FloatArray
    n_detections: npt.NDArray[np.int64]
    tp: npt.NDArray[np.int64]
    n_corners: int
    radius: float
    fpr: FloatArray
    tpr: FloatArray

    @property
    def points(self) -> FloatArray:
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
    protocol: Protocol = "lbds",
) -> RocCurve:
    """The ROC of precomputed candidates (see :func:`candidates`) over ``thresholds``.

    Args:
        points: ``(K, 2)`` candidate ``(x, y)`` points.
        responses: ``(K,)`` their responses.
        corners: ``(M, 2)`` ground-truth corners, ``M >= 1``.
        thresholds: ``(T,)`` thresholds; detections at ``t`` are the candidates with
            response >= ``t``.
        radius: matching radius in pixels.
        protocol: ``"lbds"`` (one-to-one matching) or ``"thesis"`` (every detection in a
            circle is a true positive; module docstring).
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
    near, graph = near_pair_graph(pts, gt, float(radius))
    # number of candidates with response >= t (responses are sorted in decreasing order)
    counts = np.searchsorted(-resp, -th, side="right").astype(np.int64)
    # of those, the ones with a corner within the radius (only they can be true positives)
    near_counts = np.searchsorted(near, counts, side="left")
    m = len(gt)
    if protocol == "lbds":
        tp = _prefix_matching_sizes(graph, near_counts).astype(np.int64)
        found = tp  # TP + FN = M
    elif protocol == "thesis":
        tp = near_counts.astype(np.int64)
        found = _corners_found(graph, near_counts)
    else:
        raise InputError(f"protocol {protocol!r}: choose one of {', '.join(PROTOCOLS)}")
    with np.errstate(divide="ignore", invalid="ignore"):
        fpr = np.where(counts > 0, (counts - tp) / np.maximum(counts, 1), 0.0)
        # TPR = TP / (TP + FN), FN = the corners without a detection in their circle
        tpr = np.where(tp > 0, tp / np.maximum(tp + (m - found), 1), 0.0)
    return RocCurve(
        thresholds=th,
        n_detections=counts,
        tp=tp,
        n_corners=m,
        radius=float(radius),
        fpr=fpr.astype(np.float64),
        tpr=tpr.astype(np.float64),
    )


def _corners_found(graph: csr_matrix, near_counts: npt.NDArray[np.intp]) -> npt.NDArray[np.int64]:
    """Per prefix ``p`` of the near detections, the corners with a detection among them.

    Args:
        graph: ``(N, M)`` biadjacency of the near detections (in response order) to the corners.
        near_counts: ``(T,)`` prefix lengths.
    """
    if graph.nnz == 0:
        return np.zeros(len(near_counts), dtype=np.int64)
    rows = np.repeat(np.arange(graph.shape[0]), np.diff(graph.indptr))
    first = np.full(graph.shape[1], graph.shape[0], dtype=np.int64)
    np.minimum.at(first, graph.indices, rows)  # each corner's first detection in its circle
    first.sort()
    return np.searchsorted(first, near_counts, side="left").astype(np.int64)


def roc_curve(
    image: npt.NDArray[Any],
    corners: npt.NDArray[Any],
    *,
    blur_px: float,
    detector: str,
    n_thresholds: int = 100,
    thresholds: npt.ArrayLike | ThresholdMode = "fixed",
    spacing: Spacing = "geometric",
    min_radius: float | None = None,
    max_radius: float | None = None,
    cap_radius: bool = True,
    protocol: Protocol = "lbds",
    **options: Any,
) -> RocCurve:
    """Feature-detection ROC of one frame (§3.4.1; conventions in the module docstring).

    The defaults are ``lbds bench``'s.

    Args:
        image: ``(H, W)`` or ``(H, W, 3)`` frame (blurred, deblurred or sharp).
        corners: ``(M, 2)`` ground-truth ``(x, y)`` corners of this frame, ``M >= 1``.
        blur_px: the frame's largest blur extent in pixels (the matching circle's diameter).
        detector: ``"harris"``, ``"shi-tomasi"``, ``"fast"``, ``"orb"`` or ``"sift"``.
        n_thresholds: thresholds of the sweep or of the fixed set (FAST's fixed set always has
            its 255).
        thresholds: ``"fixed"`` (the default: :func:`detector_thresholds`, shared by every
            frame and method), ``"sweep"`` (:func:`sweep_thresholds` of this frame), or
            explicit ``(T,)`` thresholds used as given.
        spacing: spacing of the sweep.
        min_radius: smallest matching radius in pixels (None: the detector's
            :data:`LOCALISATION_FLOOR_PX`).
        max_radius: largest matching radius in pixels (None: no explicit cap).
        cap_radius: cap the radius at half the :func:`corner_spacing` of ``corners`` as well
            (module docstring, "Matching"); False: only ``max_radius`` caps it. The thesis's
            protocol never caps.
        protocol: ``"lbds"`` or ``"thesis"`` (module docstring).
        **options: detector settings (:func:`~lbds.tools.metrics.detectors.candidates`).

    Returns:
        The :class:`RocCurve`.
    """
    if protocol not in PROTOCOLS:
        raise InputError(f"protocol {protocol!r}: choose one of {', '.join(PROTOCOLS)}")
    if min_radius is None:
        if detector not in LOCALISATION_FLOOR_PX:
            raise InputError(f"detector {detector!r}: choose one of {', '.join(THRESHOLD_RANGES)}")
        min_radius = LOCALISATION_FLOOR_PX[detector]
    cap = max_radius
    if cap_radius and protocol == "lbds":
        half_spacing = 0.5 * corner_spacing(corners)
        if math.isfinite(half_spacing):
            cap = half_spacing if cap is None else min(cap, half_spacing)
    radius = _radius(blur_px, min_radius, cap)
    pts, resp = candidates(image, detector, **options)
    if isinstance(thresholds, str) and thresholds == "sweep":
        th = _thresholds_from_responses(resp, n_thresholds, spacing)
    elif isinstance(thresholds, str):
        if thresholds != "fixed":
            raise InputError(f"thresholds must be 'fixed', 'sweep' or an array, got {thresholds!r}")
        th = detector_thresholds(detector, n_thresholds)
    else:
        th = np.asarray(thresholds, dtype=np.float64)
    curve = roc_from_candidates(pts, resp, corners, th, radius=radius, protocol=protocol)
    log.debug(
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
    **options: Any,
) -> FloatArray:
    """``(T, 2)`` ``(fpr, tpr)`` points of :func:`roc_curve` (same keywords), in threshold order."""
    return roc_curve(image, corners, blur_px=blur_px, detector=detector, **options).points


# --------------------------------------------------------------------------------------------
# scalar scores
# --------------------------------------------------------------------------------------------


def _check_roc(points: npt.NDArray[Any]) -> FloatArray:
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
