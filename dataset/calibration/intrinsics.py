"""The camera's intrinsics and lens from views of a planar target (``lbds calibrate camera``).

Pure functions, no I/O: :func:`calibrate_intrinsics` picks views spread over time, the image and
the target's tilt (:func:`select_views`), solves with OpenCV, drops views whose reprojection error
is far above the median and solves again, and refuses (one-line :class:`InputError` with the
figures) rather than returning a number it cannot back: too few usable views, a focal length or
principal point whose standard deviation is a sizeable fraction of it, a fit worse than
:data:`MAX_RMS_PX`.

Lens models (``lens_model``, as in :mod:`lbds.schemas.camera`):

* ``radtan``: ``cv2.calibrateCamera`` with ``CALIB_FIX_K3``, so 4 coefficients ``k1 k2 p1 p2``:
  the radial-tangential model of EuRoC's and Kalibr's ``pinhole`` + ``radial-tangential``
  calibrations (a k3 mostly fits noise at the image corners with few views there).
* ``pinhole``: ``cv2.calibrateCamera`` with every distortion coefficient fixed at 0.
* ``fisheye``: ``cv2.fisheye.calibrate`` (equidistant, ``k1 … k4``) with
  ``CALIB_RECOMPUTE_EXTRINSIC | CALIB_FIX_SKEW``.

Degenerate view sets are refused with their figures: views that repeat another (:func:`copies`)
are left out and counted, and too few distinct ones refused; a target whose normal hardly turns
over the views (:func:`normal_spread_deg`) is refused.

Standard deviations of fx, fy, cx, cy: a bootstrap over the views
(:func:`lbds.dataset.calibration.intrinsics_sigma.bootstrap_sigma`); the Jacobian's (OpenCV's
``stdDeviationsIntrinsics`` for radtan and pinhole, the same estimate computed for fisheye) is
kept beside it, but assumes independent corner errors: on EuRoC's imu_april it is 4× too small.
"""

# K is a matrix, as in OpenCV's documentation.
# ruff: noqa: N806

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
from numpy.typing import NDArray

from lbds.dataset.calibration.detections import View, finite_views
from lbds.dataset.calibration.intrinsics_sigma import (
    BOOTSTRAP_RESAMPLES,
    bootstrap_sigma,
    jacobian_sigma,
    project_view,
    view_shares,
)
from lbds.dataset.calibration.rolling_shutter import unskewed_views
from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera, LensModel
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

Progress = Callable[[str, int, int], None]

#: Fewest views a calibration is made from.
MIN_VIEWS = 10
#: Fewest corners a view needs to be used.
MIN_VIEW_CORNERS = 8
#: A view is an outlier when its RMS exceeds this many times the median view's …
OUTLIER_FACTOR = 3.0
#: … and this many pixels (views of a good fit are never dropped for being 0.2 px off).
OUTLIER_FLOOR_PX = 0.5
#: Rounds of dropping outliers and solving again.
OUTLIER_ROUNDS = 3
#: A calibration whose focal length's standard deviation exceeds this fraction of it is refused …
MAX_RELATIVE_FOCAL_SIGMA = 0.02
#: … and so is one whose principal point's standard deviation exceeds this many pixels …
MAX_CENTRE_SIGMA_PX = 20.0
#: … and one whose reprojection error is above this.
MAX_RMS_PX = 5.0
#: Largest image size (pixels each way) inferred from corners.
MAX_INFERRED_SIZE_PX = 100_000
#: Most views one solve takes (its cost grows with the square of the views: 300 take ~20 s).
MAX_VIEWS = 400
#: A view whose corners lie closer than this (RMS, pixels) to one line is left out.
MIN_VIEW_SPREAD_PX = 2.0
#: A view repeats another when their corners differ by less than this RMS, pixels.
COPY_TOLERANCE_PX = 0.05
#: Least angle between two views' target normals: below it focal length and distance trade off.
MIN_NORMAL_SPREAD_DEG = 10.0
LENS_MODELS: tuple[LensModel, ...] = ("radtan", "pinhole", "fisheye")


@dataclass(frozen=True)
class ViewError:
    """One view's reprojection error."""

    t_ns: int
    frame_id: int
    corners: int
    rms_px: float
    view: str = ""  # the view's label (its file name, frame id or stamp)


@dataclass(frozen=True)
class IntrinsicsResult:
    """A camera calibration and the figures that back it.

    Attributes:
        camera: the calibrated camera.
        rms_px: reprojection RMS over every used corner, pixels.
        per_view: the used views' errors, in time order.
        dropped: the views dropped as outliers, with their errors in the solution that had them.
        corners_used: corners in the used views.
        sigma: standard deviations of ``fx``, ``fy``, ``cx``, ``cy``, pixels (the bootstrap's).
        sigma_method: how ``sigma`` was found, in words.
        sigma_jacobian: the Jacobian's standard deviations (independent corner errors).
        views_usable: distinct views with at least :data:`MIN_VIEW_CORNERS` corners.
        normal_spread_deg: the largest angle between two used views' target normals.
        image_points: (M, 2) every used corner, pixels (for a coverage plot).
        notes: what a user should know (outliers dropped, views left out).
    """

    camera: Camera
    rms_px: float
    per_view: list[ViewError]
    dropped: list[ViewError]
    corners_used: int
    sigma: dict[str, float]
    sigma_method: str
    sigma_jacobian: dict[str, float]
    views_usable: int
    normal_spread_deg: float
    image_points: FloatArray
    notes: list[str] = field(default_factory=list)


def infer_image_size(views: Sequence[View]) -> tuple[int, int]:
    """The smallest image (width, height) holding every detected corner (finite ones only).

    Raises:
        InputError: no finite corner, or corners beyond :data:`MAX_INFERRED_SIZE_PX`.
    """
    points = np.concatenate([v.image_points for v in views] or [np.zeros((0, 2))])
    points = points[np.all(np.isfinite(points), axis=1)]
    if points.size == 0:
        raise InputError(
            "no finite corners to infer the image size from; give the image size",
            remedy="image_size",
        )
    top = points.max(axis=0)
    if not np.all(top < MAX_INFERRED_SIZE_PX):
        raise InputError(
            f"corners reach ({top[0]:.3g}, {top[1]:.3g}) px, no camera's image; check the "
            "detections, or give the image size",
            remedy="image_size",
        )
    return int(np.ceil(top[0])) + 1, int(np.ceil(top[1])) + 1


# -- view selection ---------------------------------------------------------------------------


def view_features(views: Sequence[View], image_size: tuple[int, int]) -> FloatArray:
    """(N, 6) what makes views differ: corner centroid x, y (fractions of the image), the
    target's apparent size (log of its extent over the image's), its tilt (the plane normal's x
    and y under a rough pinhole guess) and the time (fraction of the views' span)."""
    W, H = image_size
    f0 = 0.8 * max(W, H)
    K0_inv = np.linalg.inv(np.array([[f0, 0.0, W / 2], [0.0, f0, H / 2], [0.0, 0.0, 1.0]]))
    t = np.array([v.t_ns for v in views], dtype=np.float64)
    span = max(float(t.max() - t.min()), 1.0) if t.size else 1.0
    rows = []
    for view, t_ns in zip(views, t, strict=True):
        pts = view.image_points
        centre = pts.mean(axis=0) / (W, H)
        extent = np.ptp(pts, axis=0)
        size = 0.5 * np.log(max(extent[0] * extent[1], 1.0) / (W * H))
        tilt = np.zeros(2)
        Hm, _ = cv2.findHomography(view.object_points[:, :2], pts, 0)
        if Hm is not None:
            M = K0_inv @ Hm
            r1 = M[:, 0] / np.linalg.norm(M[:, 0])
            r2 = M[:, 1] / np.linalg.norm(M[:, 1])
            normal = np.cross(r1, r2)
            normal /= np.linalg.norm(normal) * (np.sign(normal[2]) or 1.0)
            tilt = normal[:2]
        rows.append(
            [centre[0], centre[1], 0.5 * size, tilt[0], tilt[1], 0.5 * (t_ns - t[0]) / span]
        )
    return np.nan_to_num(np.asarray(rows, dtype=np.float64).reshape(-1, 6))


def select_views(
    views: Sequence[View], *, image_size: tuple[int, int], max_views: int
) -> list[View]:
    """At most ``max_views`` views, spread out (greedy farthest point in :func:`view_features`,
    each distance weighted by the square root of the view's corner count, starting from the view
    with most corners). Returned in time order."""
    if len(views) <= max_views:
        return list(views)
    features = view_features(views, image_size)
    corners = np.array([v.ids.size for v in views], dtype=np.float64)
    weight = np.sqrt(corners / corners.max())
    chosen = [int(np.argmax(corners))]
    distance = np.linalg.norm(features - features[chosen[0]], axis=1)
    while len(chosen) < max_views:
        distance[chosen] = -1.0
        pick = int(np.argmax(distance * weight))
        chosen.append(pick)
        distance = np.minimum(distance, np.linalg.norm(features - features[pick], axis=1))
    return [views[i] for i in sorted(chosen, key=lambda i: views[i].t_ns)]


# -- solving ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Solution:
    camera: Camera
    rvecs: list[FloatArray]
    tvecs: list[FloatArray]
    sigma: FloatArray | None  # fx fy cx cy, when OpenCV gives them


def solve_views(
    views: Sequence[View], image_size: tuple[int, int], lens_model: LensModel, line_delay_s: float
) -> _Solution:
    objects = [v.object_points.astype(np.float64).reshape(-1, 1, 3) for v in views]
    images = [v.image_points.astype(np.float64).reshape(-1, 1, 2) for v in views]
    try:
        if lens_model == "fisheye":
            flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
            criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 200, 1e-12)
            _rms, K, D, rvecs, tvecs = cv2.fisheye.calibrate(
                objects, images, image_size, np.eye(3), np.zeros(4), flags=flags, criteria=criteria
            )
            camera = Camera(K, np.ravel(D)[:4], "fisheye", image_size, line_delay_s)
            return _Solution(camera, list(rvecs), list(tvecs), None)
        flags = cv2.CALIB_FIX_K3
        if lens_model == "pinhole":
            flags |= cv2.CALIB_FIX_K1 | cv2.CALIB_FIX_K2 | cv2.CALIB_ZERO_TANGENT_DIST
        criteria = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-12)
        objects32 = [o.astype(np.float32) for o in objects]
        images32 = [i.astype(np.float32) for i in images]
        result = cv2.calibrateCameraExtended(
            objects32, images32, image_size, np.eye(3), np.zeros(5), flags=flags, criteria=criteria
        )
    except cv2.error as err:
        log.debug("OpenCV: %s", err)
        raise InputError(
            f"OpenCV could not calibrate a {lens_model} lens from {len(views)} views (its "
            f"{err.func or 'solver'} failed); check the target, the detections and the lens model"
        ) from err
    _rms, K, D, rvecs, tvecs, std_intrinsics = result[:6]
    distortion = np.zeros(0) if lens_model == "pinhole" else np.ravel(D)[:4]
    camera = Camera(K, distortion, lens_model, image_size, line_delay_s)
    sigma = np.ravel(std_intrinsics)[:4].astype(np.float64)
    return _Solution(camera, list(rvecs), list(tvecs), sigma)


def _view_errors(solution: _Solution, views: Sequence[View]) -> list[FloatArray]:
    """Per view, (m,) each corner's reprojection error, pixels."""
    return [
        np.linalg.norm(
            project_view(solution.camera, r, t, v.object_points) - v.image_points, axis=1
        )
        for v, r, t in zip(views, solution.rvecs, solution.tvecs, strict=True)
    ]


def _errors_of(views: Sequence[View], errors: Sequence[FloatArray]) -> list[ViewError]:
    return [
        ViewError(v.t_ns, v.frame_id, int(e.size), float(np.sqrt(np.mean(e**2))), v.label)
        for v, e in zip(views, errors, strict=True)
    ]


def _spread_px(points: FloatArray) -> float:
    """The RMS distance (pixels) of points (M, 2) from their best-fitting line."""
    centred = points - points.mean(axis=0)
    return float(np.linalg.svd(centred, compute_uv=False)[-1] / np.sqrt(max(len(points), 1)))


def copies(views: Sequence[View], *, tolerance_px: float = COPY_TOLERANCE_PX) -> NDArray[np.bool_]:
    """(N,) True for each view that repeats an earlier one: the same corner ids at an RMS
    difference below ``tolerance_px`` (one image stored under several stamps, a still camera)."""
    repeated = np.zeros(len(views), dtype=bool)
    groups: dict[bytes, list[int]] = {}
    for i, view in enumerate(views):
        groups.setdefault(np.asarray(view.ids, dtype=np.int64).tobytes(), []).append(i)
    for members in groups.values():
        if len(members) < 2:
            continue
        centres = np.array([views[i].image_points.mean(axis=0) for i in members])
        order = np.argsort(centres[:, 0], kind="stable")
        for a, first in enumerate(order):
            if repeated[members[first]]:
                continue
            for second in order[a + 1 :]:
                if centres[second, 0] - centres[first, 0] >= tolerance_px:
                    break  # the RMS difference is at least the centroids' distance
                i, j = members[first], members[second]
                if repeated[j] or abs(centres[second, 1] - centres[first, 1]) >= tolerance_px:
                    continue
                difference = views[i].image_points - views[j].image_points
                if np.sqrt(np.mean(np.sum(difference**2, axis=1))) < tolerance_px:
                    repeated[max(i, j)] = True
    return repeated


def normal_spread_deg(rvecs: Sequence[FloatArray]) -> float:
    """The largest angle (degrees) between two views' target normals, in the camera's axes."""
    normals = np.array(
        [cv2.Rodrigues(np.asarray(r, np.float64).reshape(3))[0][:, 2] for r in rvecs]
    )
    cosines = np.clip(normals @ normals.T, -1.0, 1.0)
    return float(np.degrees(np.arccos(np.min(np.abs(cosines))))) if len(normals) else 0.0


def calibrate_intrinsics(
    views: Sequence[View],
    *,
    image_size: tuple[int, int],
    lens_model: LensModel = "radtan",
    max_views: int = 60,
    line_delay_s: float = 0.0,
    progress: Progress | None = None,
) -> IntrinsicsResult:
    """Calibrate a camera from views of a planar target.

    Args:
        views: the target's views (image points in the distorted image, pixels).
        image_size: (width, height) pixels.
        lens_model: ``"radtan"``, ``"pinhole"`` or ``"fisheye"`` (module docstring).
        max_views: most views solved with (:func:`select_views` picks them), at most
            :data:`MAX_VIEWS`.
        line_delay_s: the rolling shutter's row delay (datasheet), stored in the camera; static
            views cannot measure it. When > 0, each view's corners are first brought to one
            instant (:func:`lbds.dataset.calibration.rolling_shutter.unskewed_views`).
        progress: ``progress(step, done, total)``.

    Raises:
        InputError: too few usable views, or a degenerate or poor solution (with its figures).
    """
    if lens_model not in LENS_MODELS:
        raise InputError(f"lens model {lens_model!r} is not one of {', '.join(LENS_MODELS)}")
    if not MIN_VIEWS <= max_views <= MAX_VIEWS:
        raise InputError(
            f"max views {max_views}: give {MIN_VIEWS} to {MAX_VIEWS} (each view adds a pose to "
            "one solve; 60 spread views pin a camera down)"
        )
    W, H = image_size
    views, finite_note = finite_views(views)
    notes = [finite_note] if finite_note else []
    usable = [v for v in views if v.ids.size >= MIN_VIEW_CORNERS]
    reasons = []  # why views are not usable, for a refusal
    if len(usable) < len(views):
        reasons.append(
            f"{len(views) - len(usable)} show fewer than {MIN_VIEW_CORNERS} target corners"
        )
    flat = np.array([_spread_px(v.image_points) < MIN_VIEW_SPREAD_PX for v in usable], bool)
    if flat.any():
        reasons.append(
            f"{int(flat.sum())} have their corners on one point or line (spread < "
            f"{MIN_VIEW_SPREAD_PX:g} px across it)"
        )
        notes.append(f"{int(flat.sum())} of {flat.size} views left out: {reasons[-1]}")
        usable = [v for v, f in zip(usable, flat, strict=True) if not f]
    repeated = copies(usable)
    if repeated.any():
        reasons.append(
            f"{int(repeated.sum())} of {repeated.size} views are copies of another (corner RMS "
            f"difference < {COPY_TOLERANCE_PX:g} px)"
        )
        notes.append(f"{reasons[-1]}, left out")
        usable = [v for v, r in zip(usable, repeated, strict=True) if not r]
    if len(usable) < MIN_VIEWS:
        why = (
            f"are usable: {', '.join(reasons)}"
            if flat.any() or repeated.any()
            else f"show {MIN_VIEW_CORNERS} or more target corners"
        )
        raise InputError(
            f"only {len(usable)} of {len(views)} views {why}; a calibration needs at least "
            f"{MIN_VIEWS}: show the target in more positions and tilts"
        )
    if line_delay_s > 0.0:
        usable, corrected = unskewed_views(usable, line_delay_s)
        notes.append(
            f"rolling shutter: {corrected} of {len(usable)} views brought to their mean row's "
            "instant by the corners' image velocity in the neighbouring views"
        )
    chosen = select_views(usable, image_size=image_size, max_views=max_views)
    if len(chosen) < len(usable):
        notes.append(f"{len(chosen)} of {len(usable)} usable views chosen (max_views)")
    dropped: list[ViewError] = []
    total_steps = OUTLIER_ROUNDS + 2
    for round_index in range(OUTLIER_ROUNDS + 1):
        if progress is not None:
            progress("calibrating", round_index, total_steps)
        solution = solve_views(chosen, image_size, lens_model, line_delay_s)
        errors = _view_errors(solution, chosen)
        per_view = _errors_of(chosen, errors)
        rms = np.array([e.rms_px for e in per_view])
        limit = max(OUTLIER_FACTOR * float(np.median(rms)), OUTLIER_FLOOR_PX)
        bad = ~(rms <= limit)
        if not bad.any() or round_index == OUTLIER_ROUNDS:
            break
        if len(chosen) - int(bad.sum()) < MIN_VIEWS:
            raise InputError(
                f"{int(bad.sum())} of {len(chosen)} views reproject worse than {limit:.2f} px "
                f"(median {np.median(rms):.2f} px), leaving fewer than {MIN_VIEWS}; check the "
                "detections, the target and the lens model"
            )
        dropped += [e for e, b in zip(per_view, bad, strict=True) if b]
        chosen = [v for v, b in zip(chosen, bad, strict=True) if not b]
        log.info("dropping %d outlier views (RMS > %.2f px)", int(bad.sum()), limit)
    if dropped:
        notes.append(
            f"{len(dropped)} outlier views dropped (RMS above {OUTLIER_FACTOR:g} × the median)"
        )
    all_errors = np.concatenate(errors)
    rms_px = float(np.sqrt(np.mean(all_errors**2)))
    camera = solution.camera
    K = camera.camera_matrix
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not np.all(np.isfinite([fx, fy, cx, cy, rms_px])) or min(fx, fy) <= 0:
        raise InputError(
            f"the calibration failed (fx {fx:.1f}, fy {fy:.1f}, cx {cx:.1f}, cy {cy:.1f} px, "
            f"RMS {rms_px:.3f} px, {len(chosen)} views); check the target and the lens model"
        )
    spread = normal_spread_deg(solution.rvecs)
    if spread < MIN_NORMAL_SPREAD_DEG:
        raise InputError(
            f"degenerate calibration: the target's normal turns by only {spread:.1f}° over the "
            f"{len(chosen)} views (at least {MIN_NORMAL_SPREAD_DEG:g}° needed: focal length and "
            "distance trade off); show the target tilted (±30° or more) about both axes"
        )
    if progress is not None:
        progress("calibrating", OUTLIER_ROUNDS + 1, total_steps)
    shares = view_shares(camera, chosen, solution.rvecs, solution.tvecs)
    sigma = bootstrap_sigma(shares)
    sigma_jacobian = solution.sigma if solution.sigma is not None else jacobian_sigma(shares)
    figures = (
        f"fx {fx:.1f} ± {sigma[0]:.2f}, fy {fy:.1f} ± {sigma[1]:.2f}, cx {cx:.1f} ± "
        f"{sigma[2]:.2f}, cy {cy:.1f} ± {sigma[3]:.2f} px, RMS {rms_px:.3f} px, "
        f"{len(chosen)} views"
    )
    if not (0.0 <= cx <= W and 0.0 <= cy <= H):
        raise InputError(
            f"degenerate calibration: the principal point is outside the {W}x{H} image "
            f"({figures}); check the image size, or show the target tilted and in every part"
        )
    relative = np.asarray(sigma[:2]) / np.array([fx, fy])
    if (
        not np.all(np.isfinite(sigma))
        or np.max(relative) > MAX_RELATIVE_FOCAL_SIGMA
        or np.max(sigma[2:]) > MAX_CENTRE_SIGMA_PX
    ):
        raise InputError(
            f"degenerate calibration: the views do not pin the focal length or the principal "
            f"point down ({figures}); show the target tilted (±30° or more), near and far"
        )
    if rms_px > MAX_RMS_PX:
        raise InputError(
            f"the views do not fit one {lens_model} camera ({figures}); check the target, the "
            "lens model and the detections"
        )
    if progress is not None:
        progress("calibrating", total_steps, total_steps)
    names = ("fx", "fy", "cx", "cy")
    return IntrinsicsResult(
        camera=camera,
        rms_px=rms_px,
        per_view=per_view,
        dropped=dropped,
        corners_used=int(all_errors.size),
        sigma=dict(zip(names, (float(v) for v in sigma), strict=True)),
        sigma_method=f"bootstrap over the {len(chosen)} views ({BOOTSTRAP_RESAMPLES} resamples)",
        sigma_jacobian=dict(zip(names, (float(v) for v in sigma_jacobian), strict=True)),
        views_usable=len(usable),
        normal_spread_deg=spread,
        image_points=np.concatenate([v.image_points for v in chosen]),
        notes=notes,
    )
