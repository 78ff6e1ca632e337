"""Tests of lbds.tools.metrics.fdaroc and .detectors (conventions in their docstrings)."""

from __future__ import annotations

from typing import Any, cast

import cv2
import numpy as np
import pytest
from skimage import data

from lbds.dataset.psf import linear_psf
from lbds.tools import metrics as fd
from lbds.tools import restoration as d
from lbds.tools.metrics import fdaroc


def _squares(
    size: int = 256, sq: int = 20, gap: int = 20, off: int = 18
) -> tuple[np.ndarray, np.ndarray]:
    """Bright squares on a dark background and their 4 corners each (L-corners, (x, y))."""
    img = np.full((size, size), 0.2, np.float32)
    corners = []
    for y0 in range(off, size - sq - 4, sq + gap):
        for x0 in range(off, size - sq - 4, sq + gap):
            img[y0 : y0 + sq, x0 : x0 + sq] = 0.8
            x1, y1 = x0 + sq - 1, y0 + sq - 1
            corners += [(x0, y0), (x1, y0), (x0, y1), (x1, y1)]
    return img, np.array(corners, dtype=np.float64)


def _checkerboard(size: int = 256, sq: int = 32) -> tuple[np.ndarray, np.ndarray]:
    yy, xx = np.mgrid[0:size, 0:size]
    img = (((xx // sq) + (yy // sq)) % 2).astype(np.float32) * 0.6 + 0.2
    ticks = np.arange(sq, size - 1, sq) - 0.5  # corners lie between pixel centres
    corners = np.array([(x, y) for y in ticks for x in ticks])
    return img, corners


# ------------------------------------------------------------------------------------------
# area and MinDist
# ------------------------------------------------------------------------------------------


def test_fd_aroc_hand_computed() -> None:
    points = np.array([[0.5, 0.8], [0.2, 0.5]])  # deliberately unsorted
    # closed by (0, 0) and (1, TPR_max = 0.8):
    #   (0,0)-(0.2,0.5): 0.2 * 0.25 = 0.05
    #   (0.2,0.5)-(0.5,0.8): 0.3 * 0.65 = 0.195
    #   (0.5,0.8)-(1,0.8): 0.5 * 0.8 = 0.4
    assert fd.fd_aroc(points) == pytest.approx(0.645)
    assert fd.min_dist(points) == pytest.approx(np.hypot(0.2, 0.5))


def test_fd_aroc_extremes() -> None:
    perfect = np.column_stack([np.zeros(11), np.linspace(0, 1, 11)])
    assert fd.fd_aroc(perfect) == pytest.approx(1.0)
    assert fd.min_dist(perfect) == 0.0
    blind = np.column_stack([np.linspace(0, 1, 11), np.zeros(11)])
    assert fd.fd_aroc(blind) == 0.0
    assert fd.min_dist(blind) == pytest.approx(1.0)


def test_fd_aroc_matches_sklearn_auc_on_a_monotone_curve() -> None:
    metrics = pytest.importorskip("sklearn.metrics")
    rng = np.random.default_rng(0)
    fpr = np.sort(rng.uniform(0, 1, 30))
    tpr = np.sort(rng.uniform(0, 1, 30))
    points = np.column_stack([fpr, tpr])[::-1]  # order of decreasing threshold, reversed
    x = np.concatenate([[0.0], fpr, [1.0]])
    y = np.concatenate([[0.0], tpr, [tpr.max()]])
    assert fd.fd_aroc(points) == pytest.approx(metrics.auc(x, y), abs=1e-12)


def test_roc_scores_reject_bad_points() -> None:
    with pytest.raises(ValueError, match="points"):
        fd.fd_aroc(np.zeros((0, 2)))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        fd.fd_aroc(np.array([[0.1, 1.2]]))
    with pytest.raises(ValueError, match="points"):
        fd.min_dist(np.zeros(3))


# ------------------------------------------------------------------------------------------
# matching
# ------------------------------------------------------------------------------------------


def test_match_one_to_one_counts_diplopia_as_false_positive() -> None:
    corners = np.array([[10.0, 10.0], [50.0, 50.0]])
    detections = np.array([[10.5, 10.0], [9.0, 10.5], [11.0, 11.0], [100.0, 100.0]])
    assert fd.match_one_to_one(detections, corners, radius=3.0) == 1
    assert fd.match_one_to_one(detections, corners, radius=0.1) == 0
    assert fd.match_one_to_one(np.zeros((0, 2)), corners, radius=3.0) == 0


@pytest.mark.parametrize("radius", [0.5, 3.0, 12.0, 60.0])
def test_pairs_within_the_radius_are_exactly_the_brute_force_ones(radius: float) -> None:
    rng = np.random.default_rng(int(radius * 10))
    detections = rng.uniform(-5, 405, size=(3000, 2))
    corners = np.vstack([rng.uniform(0, 400, size=(400, 2)), detections[:40] + 0.3])
    near, graph = fdaroc.near_pair_graph(detections, corners, radius)
    distances = np.hypot(*(detections[:, None, :] - corners[None, :, :]).transpose(2, 0, 1))
    expected = distances <= radius
    assert near.tolist() == np.flatnonzero(expected.any(axis=1)).tolist()
    np.testing.assert_array_equal(graph.toarray().astype(bool), expected[near])


def test_match_one_to_one_is_maximum_not_greedy() -> None:
    corners = np.array([[0.0, 0.0], [3.0, 0.0]])
    # greedy-by-distance takes d0-A (1.4) first and then matches nothing else
    detections = np.array([[1.4, 0.0], [-1.5, 0.0]])
    assert fd.match_one_to_one(detections, corners, radius=1.6) == 2


def test_match_radius_is_inclusive() -> None:
    corners = np.array([[0.0, 0.0]])
    assert fd.match_one_to_one(np.array([[3.0, 4.0]]), corners, radius=5.0) == 1
    assert fd.match_one_to_one(np.array([[3.0, 4.0]]), corners, radius=4.99) == 0


# ------------------------------------------------------------------------------------------
# ROC from candidates (no detector involved)
# ------------------------------------------------------------------------------------------


def test_perfect_detector_scores_one() -> None:
    corners = np.random.default_rng(1).uniform(0, 200, (40, 2))
    responses = np.linspace(1.0, 2.0, 40)
    curve = fd.roc_from_candidates(
        corners, responses, corners, np.linspace(2.0, 1.0, 50), radius=1.5
    )
    assert np.all(curve.fpr == 0)
    assert curve.tpr[-1] == 1.0
    assert curve.fd_aroc == pytest.approx(1.0)
    assert curve.min_dist == 0.0


def test_detections_far_from_corners_score_zero() -> None:
    corners = np.array([[10.0, 10.0], [20.0, 20.0]])
    far = np.random.default_rng(2).uniform(100, 200, (30, 2))
    curve = fd.roc_from_candidates(
        far, np.arange(30.0), corners, np.linspace(29, 0, 20), radius=5.0
    )
    assert np.all(curve.tp == 0) and np.all(curve.tpr == 0)
    assert curve.fd_aroc == 0.0


def test_roc_hand_computed_small_case() -> None:
    corners = np.array([[0.0, 0.0], [10.0, 0.0], [20.0, 0.0], [30.0, 0.0]])
    # responses 5..1: two true corners, a diplopia twin, a far miss, a third corner
    points = np.array([[0.5, 0.0], [10.0, 0.5], [0.0, 0.8], [60.0, 60.0], [20.0, 0.2]])
    responses = np.array([5.0, 4.0, 3.0, 2.0, 1.0])
    thresholds = np.array([10.0, 4.5, 3.5, 2.5, 1.5, 0.5])
    curve = fd.roc_from_candidates(points, responses, corners, thresholds, radius=1.0)
    np.testing.assert_array_equal(curve.n_detections, [0, 1, 2, 3, 4, 5])
    np.testing.assert_array_equal(curve.tp, [0, 1, 2, 2, 2, 3])
    np.testing.assert_allclose(curve.tpr, [0, 0.25, 0.5, 0.5, 0.5, 0.75])
    np.testing.assert_allclose(curve.fpr, [0, 0, 0, 1 / 3, 0.5, 0.4])  # nothing detected: 0
    # sorted by FPR: (0,0) (0,.25) (0,.5) (1/3,.5) (.4,.75) (.5,.5), closed by (1, .75)
    area = (1 / 3) * 0.5 + (0.4 - 1 / 3) * 0.625 + 0.1 * 0.625 + 0.5 * 0.625
    assert curve.fd_aroc == pytest.approx(area)
    assert curve.min_dist == pytest.approx(np.hypot(0.4, 0.25))  # (0.4, 0.75) beats (0, 0.5)


def test_roc_requires_corners() -> None:
    with pytest.raises(ValueError, match="corners"):
        fd.roc_from_candidates(np.zeros((1, 2)), np.ones(1), np.zeros((0, 2)), [0.5], radius=1)


# ------------------------------------------------------------------------------------------
# detectors on images
# ------------------------------------------------------------------------------------------


@pytest.mark.parametrize("detector", ["harris", "shi-tomasi", "fast"])
def test_sharp_synthetic_corners_are_found_perfectly(detector: str) -> None:
    img, corners = _squares()
    curve = fd.roc_curve(img, corners, blur_px=0, detector=detector)
    assert curve.radius == fd.LOCALISATION_FLOOR_PX[detector]
    assert curve.fd_aroc >= 0.99
    assert curve.min_dist <= 0.01


def test_checkerboard_corners_between_pixels_are_one_detection_each() -> None:
    img, corners = _checkerboard()
    pts, _ = fd.candidates(img, "harris")
    assert len(pts) == len(corners)
    assert fd.match_one_to_one(pts, corners, radius=0.01) == len(corners)


def test_blur_lowers_the_score_and_the_radius_follows_the_blur() -> None:
    img, corners = _squares()
    blurred = d.blur(img, linear_psf(12, 0.0))
    kw: dict[str, Any] = {"detector": "harris", "thresholds": "sweep"}
    sharp_score = fd.roc_curve(img, corners, blur_px=0, **kw).fd_aroc
    curve = fd.roc_curve(blurred, corners, blur_px=12, **kw)
    assert curve.radius == 6.0
    assert curve.fd_aroc < sharp_score
    tight = fd.roc_curve(blurred, corners, blur_px=0, **kw)
    assert tight.fd_aroc < curve.fd_aroc  # a 2 px circle misses the displaced corners


@pytest.mark.parametrize("detector", ["harris", "shi-tomasi", "fast", "orb"])
def test_a_sharp_frame_scores_above_its_blurred_self_at_the_detectors_floor(detector: str):
    """Scored as a frame without blur (the floor is the whole radius), sharp squares beat the
    same squares blurred by 12 px (scored with their 6 px circle)."""
    img, corners = _squares()
    sharp = fd.roc_curve(img, corners, blur_px=0, detector=detector)
    blurred = fd.roc_curve(d.blur(img, linear_psf(12, 0.3)), corners, blur_px=12, detector=detector)
    assert sharp.fd_aroc > blurred.fd_aroc, (sharp.fd_aroc, blurred.fd_aroc)
    too_tight = fd.roc_curve(img, corners, blur_px=0, detector=detector, min_radius=0.25)
    assert too_tight.fd_aroc <= sharp.fd_aroc


def test_roc_curve_structure() -> None:
    img = cv2.resize(data.camera(), (256, 256), interpolation=cv2.INTER_AREA)
    corners = fd.detect(img, "harris", fd.sweep_thresholds(img, "harris", n=3)[1])
    for detector in fd.DETECTORS:
        curve = fd.roc_curve(
            img, corners, blur_px=4, detector=detector, n_thresholds=25, thresholds="sweep"
        )
        assert curve.points.shape == (25, 2)
        assert np.all(np.diff(curve.thresholds) <= 0)
        assert np.all(np.diff(curve.n_detections) >= 0)
        assert np.all(np.diff(curve.tp) >= 0)
        assert np.all(curve.tp <= np.minimum(curve.n_detections, len(corners)))
        assert 0.0 <= curve.fd_aroc <= 1.0
    points = fd.roc_points(img, corners, blur_px=4, detector="fast", n_thresholds=10)
    assert points.shape == (255, 2)  # FAST's fixed thresholds: every integer score


def test_sweep_thresholds_span_nothing_to_everything() -> None:
    img = cv2.resize(data.camera(), (256, 256), interpolation=cv2.INTER_AREA)
    for spacing in fd.SPACINGS:
        th = fd.sweep_thresholds(img, "harris", n=40, spacing=cast(Any, spacing))
        _, resp = fd.candidates(img, "harris")
        assert th.shape == (40,)
        assert th[0] == resp.max() and th[-1] == resp.min()
        assert len(fd.detect(img, "harris", th[0])) == 1
        assert len(fd.detect(img, "harris", th[-1])) == len(resp)
    flat = np.full((64, 64), 0.5, np.float32)
    assert np.all(np.isinf(fd.sweep_thresholds(flat, "harris", n=5)))
    with pytest.raises(ValueError, match="spacing"):
        fd.sweep_thresholds(img, "harris", spacing=cast(Any, "log"))


def test_shared_thresholds_are_used_as_given() -> None:
    img, corners = _squares()
    th = np.array([0.5, 0.05, 0.001])
    curve = fd.roc_curve(img, corners, blur_px=0, detector="harris", thresholds=th)
    np.testing.assert_array_equal(curve.thresholds, th)


def test_roc_curve_defaults_are_the_bench_conventions() -> None:
    img, corners = _squares()
    blurred = d.blur(img, linear_psf(12, 0.0))
    fixed = fd.roc_curve(blurred, corners, blur_px=12, detector="harris", thresholds="fixed")
    shared = fd.detector_thresholds("harris", 100)
    np.testing.assert_array_equal(fixed.thresholds, shared)
    given = fd.roc_curve(blurred, corners, blur_px=12, detector="harris", thresholds=shared)
    assert fixed.fd_aroc == given.fd_aroc
    fast = fd.roc_curve(blurred, corners, blur_px=12, detector="fast", thresholds="fixed")
    assert len(fast.thresholds) == 255  # every integer score, then -inf
    default = fd.roc_curve(blurred, corners, blur_px=12, detector="harris")
    np.testing.assert_array_equal(default.thresholds, shared)
    sweep = fd.roc_curve(blurred, corners, blur_px=12, detector="harris", thresholds="sweep")
    np.testing.assert_array_equal(sweep.thresholds, fd.sweep_thresholds(blurred, "harris", n=100))
    # the radius: half the blur, capped at half the corner spacing (19 px) unless asked not to
    assert fd.corner_spacing(corners) == 19.0
    assert fd.roc_curve(blurred, corners, blur_px=40, detector="harris").radius == 9.5
    uncapped = fd.roc_curve(blurred, corners, blur_px=40, detector="harris", cap_radius=False)
    assert uncapped.radius == 20.0
    tighter = fd.roc_curve(blurred, corners, blur_px=40, detector="harris", max_radius=3.0)
    assert tighter.radius == 3.0
    with pytest.raises(ValueError, match="thresholds"):
        fd.roc_curve(img, corners, blur_px=0, detector="harris", thresholds=cast(Any, "all"))


def test_fast_response_matches_opencv_segment_test() -> None:
    img = cv2.resize(data.camera(), (256, 256), interpolation=cv2.INTER_AREA)
    score = fd.fast_response(img)
    for t in (5, 20, 50):
        det = cv2.FastFeatureDetector.create(threshold=t, nonmaxSuppression=False)
        theirs = {(round(p[0]), round(p[1])) for p in cv2.KeyPoint.convert(det.detect(img))}
        ours = {(int(c), int(r)) for r, c in np.argwhere(score >= t)}
        assert ours == theirs


def test_detect_returns_points_inside_the_image() -> None:
    img = cv2.resize(data.camera(), (256, 256), interpolation=cv2.INTER_AREA)
    for detector in fd.DETECTORS:
        pts = fd.detect(img, detector, -np.inf)
        assert pts.ndim == 2 and pts.shape[1] == 2 and len(pts) > 0
        assert np.all((pts >= 0) & (pts <= 255))
    rgb = np.stack([img] * 3, axis=-1)
    np.testing.assert_allclose(fd.harris_response(rgb), fd.harris_response(img), atol=1e-6)
    with pytest.raises(ValueError, match="detector"):
        fd.detect(img, "surf", 0.0)


def test_thesis_protocol_counts_every_detection_in_a_circle() -> None:
    """Corner A has three detections (diplopia), corner B none, one detection is far from both.
    One-to-one: TP 1 of 2 corners, FP 3. §3.4.1: TP 3, FN 1 (B), FP 1."""
    corners = np.array([[10.0, 10.0], [60.0, 10.0]])
    points = np.array([[10.0, 10.0], [12.0, 10.0], [10.0, 12.5], [30.0, 40.0]])
    responses = np.array([4.0, 3.0, 2.0, 1.0])
    ours = fd.roc_from_candidates(points, responses, corners, [-np.inf], radius=3.0)
    assert (ours.tp[0], ours.tpr[0], ours.fpr[0]) == (1, 0.5, 0.75)
    thesis = fd.roc_from_candidates(
        points, responses, corners, [3.5, 2.5, -np.inf], radius=3.0, protocol="thesis"
    )
    np.testing.assert_array_equal(thesis.tp, [1, 2, 3])
    np.testing.assert_allclose(thesis.tpr, [1 / 2, 2 / 3, 3 / 4])  # TP / (TP + FN), FN = 1
    np.testing.assert_allclose(thesis.fpr, [0.0, 0.0, 1 / 4])
    with pytest.raises(ValueError, match="protocol"):
        fd.roc_from_candidates(points, responses, corners, [0.0], radius=3.0, protocol="x")


def test_thesis_protocol_draws_the_full_blur_circle() -> None:
    img, corners = _squares()
    blurred = d.blur(img, linear_psf(12, 0.0))
    assert fd.roc_curve(blurred, corners, blur_px=40, detector="harris").radius == 9.5
    thesis = fd.roc_curve(blurred, corners, blur_px=40, detector="harris", protocol="thesis")
    assert thesis.radius == 20.0
    assert fd.roc_curve(img, corners, blur_px=0, detector="fast", protocol="thesis").radius == 3.5
