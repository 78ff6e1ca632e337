"""The camera's orientation in each view of a calibration target (PnP), for the camera–gyro fit.

Rolling shutter: a view's pose is the camera's orientation at the mean instant of the rows its
corners were seen on, the frame's stamp plus ``mean(rows) · line_delay_s``; the skew is corrected
to first order first (:mod:`.rolling_shutter`). Views with too few corners or a high reprojection
error (a wrong detection, a planar target's pose flip) are left out and counted.
"""

# R is a matrix, as in the thesis.
# ruff: noqa: N806

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbds.dataset.calibration.detections import View
from lbds.dataset.calibration.rolling_shutter import unskewed_views
from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera

#: Fewest corners for a view's pose.
MIN_VIEW_POINTS = 8
#: A view whose PnP reprojection RMS exceeds this (pixels) and :data:`MAX_VIEW_RMS_FACTOR` × the
#: median view's is dropped (a wrong detection or a pose flip).
MAX_VIEW_RMS_PX = 1.0
MAX_VIEW_RMS_FACTOR = 5.0


@dataclass(frozen=True)
class ViewPoses:
    """The camera's orientation in each view whose pose the target gave.

    Attributes:
        t_s: (V,) observation instants, seconds (the frame's stamp + the rolling-shutter delay
            of the mean detected row), ascending.
        R_target_camera: (V, 3, 3) camera axes → target axes.
        rms_px: (V,) reprojection RMS of each pose, pixels.
        n_points: (V,) corners used.
        p_target_camera: (V, 3) camera centres in target axes, m.
        view_index: (V,) each pose's index in the views given to :func:`view_poses`.
        dropped_few_points: views left out for fewer than :data:`MIN_VIEW_POINTS` corners, or
            corners no pose fits (all at one pixel, on one line).
        dropped_rms: views left out for a high reprojection error.
    """

    t_s: FloatArray
    R_target_camera: FloatArray
    rms_px: FloatArray
    n_points: NDArray[np.int64]
    p_target_camera: FloatArray
    view_index: NDArray[np.intp]
    dropped_few_points: int
    dropped_rms: int


def view_poses(
    views: Sequence[View],
    camera: Camera,
    *,
    origin_ns: int,
    times_s: ArrayLike | None = None,
    min_points: int = MIN_VIEW_POINTS,
    max_rms_px: float = MAX_VIEW_RMS_PX,
) -> ViewPoses:
    """PnP per view on normalised coordinates (so every lens model works), refined by LM.

    Args:
        views: the target's views (``t_ns``, distorted ``image_points`` (M, 2), ``object_points``
            (M, 3)).
        camera: the calibrated camera (its lens undistorts; its ``line_delay_s`` places the
            rolling shutter's observation instant).
        origin_ns: ``t_s = (t_ns − origin_ns) / 1e9`` when ``times_s`` is None.
        times_s: (len(views),) each view's frame time in seconds instead (e.g. on a recording's
            rig timeline); the rolling-shutter delay is added to it.
        min_points: fewest corners for a pose.
        max_rms_px: a pose with a higher RMS (and :data:`MAX_VIEW_RMS_FACTOR` × the median) is
            dropped.

    Returns:
        The poses, in time order.
    """
    base = frame_times_s(views, origin_ns=origin_ns, times_s=times_s)
    seen_views = list(views)  # a view's instant: the mean of the rows its corners were seen on
    if camera.line_delay_s > 0.0:  # a skewed view's PnP pose is off by degrees when moving fast
        views, _ = unskewed_views(views, camera.line_delay_s)
    t_list: list[float] = []
    rotations: list[FloatArray] = []
    centres: list[FloatArray] = []
    indices: list[int] = []
    rms: list[float] = []
    counts: list[int] = []
    few = 0
    # One call for every view's corners: the lens's Newton iterations cost per call, not per point.
    sizes = [len(view.image_points) for view in views]
    all_pixels = np.concatenate(
        [np.asarray(v.image_points, dtype=np.float64).reshape(-1, 2) for v in views]
        or [np.zeros((0, 2))]
    )
    all_rays = np.split(camera.unproject(all_pixels), np.cumsum(sizes)[:-1])
    for index, (view, seen, t0, rays) in enumerate(
        zip(views, seen_views, base, all_rays, strict=True)
    ):
        pixels = np.asarray(view.image_points, dtype=np.float64).reshape(-1, 2)
        objects = np.asarray(view.object_points, dtype=np.float64).reshape(-1, 3)
        ok = np.all(np.isfinite(rays), axis=1) & (rays[:, 2] > 1e-6)
        if int(ok.sum()) < min_points:
            few += 1
            continue
        normalised = rays[ok, :2] / rays[ok, 2:3]
        pose = _pnp(objects[ok], normalised)
        if pose is None:
            few += 1
            continue
        R_ct, t_ct = pose
        projected, _ = camera.project(objects[ok] @ R_ct.T + t_ct)
        error = np.linalg.norm(projected - pixels[ok], axis=1)
        t_list.append(float(t0) + float(np.mean(camera.row_delay_s(seen.image_points[ok, 1]))))
        rotations.append(R_ct.T)
        centres.append(-R_ct.T @ t_ct)
        indices.append(index)
        rms.append(float(np.sqrt(np.mean(error**2))) if np.all(np.isfinite(error)) else np.inf)
        counts.append(int(ok.sum()))
    t = np.asarray(t_list)
    R = np.asarray(rotations).reshape(-1, 3, 3)
    rms_px = np.asarray(rms)
    keep = np.ones(t.size, dtype=bool)
    if t.size:
        limit = max(max_rms_px, MAX_VIEW_RMS_FACTOR * float(np.median(rms_px)))
        keep = rms_px <= limit
    order = np.argsort(t[keep], kind="stable")
    return ViewPoses(
        t_s=t[keep][order],
        R_target_camera=R[keep][order],
        rms_px=rms_px[keep][order],
        n_points=np.asarray(counts, dtype=np.int64)[keep][order],
        p_target_camera=np.asarray(centres).reshape(-1, 3)[keep][order],
        view_index=np.asarray(indices, dtype=np.intp)[keep][order],
        dropped_few_points=few,
        dropped_rms=int(np.count_nonzero(~keep)),
    )


def frame_times_s(
    views: Sequence[View], *, origin_ns: int, times_s: ArrayLike | None
) -> FloatArray:
    """(V,) each view's frame time, seconds: ``times_s`` as given, else from ``t_ns``."""
    if times_s is not None:
        return np.asarray(times_s, dtype=np.float64)
    return np.array([(v.t_ns - origin_ns) / 1e9 for v in views], dtype=np.float64)


def _pnp(objects: FloatArray, normalised: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """Target → camera rotation (3, 3) and translation (3,) from normalised image points."""
    K = np.eye(3)
    no_distortion = np.zeros(4)
    try:  # corners all at one pixel, or on one line, make OpenCV raise
        ok, rvec, tvec = cv2.solvePnP(
            objects.reshape(-1, 1, 3), normalised.reshape(-1, 1, 2), K, no_distortion,
            flags=cv2.SOLVEPNP_ITERATIVE,
        )  # fmt: skip
        if not ok:
            return None
        rvec, tvec = cv2.solvePnPRefineLM(
            objects.reshape(-1, 1, 3), normalised.reshape(-1, 1, 2), K, no_distortion, rvec, tvec
        )
    except cv2.error:
        return None
    if not (np.all(np.isfinite(rvec)) and np.all(np.isfinite(tvec))) or tvec[2, 0] <= 0:
        return None
    return cv2.Rodrigues(rvec)[0], tvec.ravel()
