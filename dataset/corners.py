"""Ground-truth corners of a benchmark frame (pure numpy / OpenCV).

Two sources, as the thesis's two rigs allow:

* **Found on the sharp reference** (rail sets, :func:`reference_corners`): the cart stood still
  at the trigger position, so its frame is sharp; Shi–Tomasi corners refined to sub-pixel
  accuracy (``cv2.goodFeaturesToTrack`` + ``cv2.cornerSubPix``) are the truth of the blurred
  frame taken at the same position (its kernels map the reference onto it).
* **Projected from the pattern geometry** (the robot, :func:`projected_corners`): the wall's
  pattern corners, surveyed in the mocap world (the calibration record's ``target``), projected
  through the camera's lens (:meth:`lbds.schemas.camera.Camera.project_world`, so the corners
  are where the distorted image shows them) with the camera's pose at mid-exposure; with a
  rolling shutter, with the pose at the mid-exposure of the row each corner lands on
  (``pose_of_row``).
"""

# K, R are matrices, as in the thesis.
# ruff: noqa: N803, N806

from collections.abc import Callable, Mapping
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera
from lbds.schemas.errors import InputError

#: Shi–Tomasi settings for the sharp references: strong corners, at least 8 px apart.
MAX_CORNERS = 4000
QUALITY_LEVEL = 0.05
MIN_DISTANCE_PX = 8
#: A corner closer than this to the image border is left out (the detectors' own margin).
BORDER_PX = 8
#: Fixed-point steps of a rolling shutter's corner (row → pose → row); 3 reach 1e-6 px.
ROLLING_SHUTTER_STEPS = 4

#: ``pose_of_row(y) -> (R_wc (M, 3, 3), p_wc (M, 3))``: the pose at image rows ``y`` (M,).
PoseOfRow = Callable[[FloatArray], tuple[FloatArray, FloatArray]]


def reference_corners(
    image: NDArray[Any],
    *,
    max_corners: int = MAX_CORNERS,
    quality_level: float = QUALITY_LEVEL,
    min_distance_px: float = MIN_DISTANCE_PX,
    border_px: float = BORDER_PX,
) -> FloatArray:
    """Sub-pixel Shi–Tomasi corners of a sharp frame.

    Args:
        image: (H, W) or (H, W, 3) uint8.

    Returns:
        (M, 2) pixel (x, y), strongest first.
    """
    grey = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY)
    found = cv2.goodFeaturesToTrack(
        grey, maxCorners=max_corners, qualityLevel=quality_level, minDistance=min_distance_px
    )
    if found is None:
        return np.zeros((0, 2))
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 40, 0.01)
    refined = cv2.cornerSubPix(grey, found.astype(np.float32), (5, 5), (-1, -1), criteria)
    points = refined.reshape(-1, 2).astype(np.float64)
    h, w = grey.shape[:2]
    return points[_inside(points, (w, h), border_px)]


def projected_corners(
    camera: Camera | ArrayLike,
    R_wc: ArrayLike,
    p_wc: ArrayLike,
    target: Mapping[str, Any],
    image_size: tuple[int, int],
    *,
    border_px: float = BORDER_PX,
    pose_of_row: PoseOfRow | None = None,
) -> FloatArray:
    """The pattern's corners seen by a camera at a pose.

    Args:
        camera: the :class:`~lbds.schemas.camera.Camera` (corners in its distorted image), or
            a (3, 3) pinhole ``K``; ``R_wc`` (3, 3) and ``p_wc`` (3,) the camera pose (world)
            at the reference instant (mid-exposure of row 0).
        target: ``origin_w``, ``axis_u_w``, ``axis_v_w`` (3,), ``corners_uv`` (M, 2) plane
            metres and ``period_m`` ((w, h) of a repeating pattern, or None), the calibration
            record's ``target``.
        image_size: (width, height).
        pose_of_row: a rolling shutter's pose at the mid-exposure of image rows (M,) → R_wc
            (M, 3, 3), p_wc (M, 3); each corner is then projected with the pose of the row it
            lands on (a fixed point, :data:`ROLLING_SHUTTER_STEPS` steps). None: one pose.

    Returns:
        (M', 2) pixel (x, y) of the corners in front of the camera and inside the image, in
        row-major order of the pattern (v, then u).
    """
    cam = camera if isinstance(camera, Camera) else Camera.pinhole(np.asarray(camera, float))
    R = np.asarray(R_wc, dtype=np.float64)
    p = np.asarray(p_wc, dtype=np.float64)
    origin = np.asarray(target["origin_w"], dtype=np.float64)
    u_axis = np.asarray(target["axis_u_w"], dtype=np.float64)
    v_axis = np.asarray(target["axis_v_w"], dtype=np.float64)
    uv = np.asarray(target["corners_uv"], dtype=np.float64).reshape(-1, 2)
    if uv.size == 0 or not np.all(np.isfinite(R)):
        return np.zeros((0, 2))
    period = target.get("period_m")
    if period is not None:
        uv = _tiled(uv, np.asarray(period, float), _visible_uv(cam, R, p, origin, u_axis, v_axis,
                                                                image_size))  # fmt: skip
    points_w = origin + uv[:, :1] * u_axis + uv[:, 1:] * v_axis
    projected, in_front = cam.project_world(R, p, points_w)
    if pose_of_row is not None and len(points_w):
        projected, in_front = _rolling_shutter_projection(
            cam, points_w, projected, in_front, pose_of_row, image_size
        )
    pixels = projected[in_front]
    order = np.lexsort((uv[in_front, 0], uv[in_front, 1]))
    pixels = pixels[order]
    return pixels[_inside(pixels, image_size, border_px)]


def _rolling_shutter_projection(
    camera: Camera,
    points_w: FloatArray,
    projected: FloatArray,
    in_front: NDArray[np.bool_],
    pose_of_row: PoseOfRow,
    image_size: tuple[int, int],
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Each point projected with the pose of the row it lands on (fixed-point iteration)."""
    height = image_size[1]
    for _ in range(ROLLING_SHUTTER_STEPS):
        rows = np.clip(np.nan_to_num(projected[:, 1], nan=0.0), 0.0, height - 1.0)
        R_rows, p_rows = pose_of_row(rows)
        points_c = np.einsum("mji,mj->mi", R_rows, points_w - p_rows)  # R_wcᵀ (X − p)
        projected, in_front = camera.project(points_c)
    return projected, in_front


def _inside(points: FloatArray, image_size: tuple[int, int], border_px: float) -> NDArray[Any]:
    w, h = image_size
    x, y = points[:, 0], points[:, 1]
    return (x >= border_px) & (x <= w - 1 - border_px) & (y >= border_px) & (y <= h - 1 - border_px)


def _visible_uv(
    camera: Camera,
    R: FloatArray,
    p: FloatArray,
    origin: FloatArray,
    u_axis: FloatArray,
    v_axis: FloatArray,
    image_size: tuple[int, int],
) -> FloatArray | None:
    """(2, 2) [[u_min, v_min], [u_max, v_max]] of the plane seen in the image, or None."""
    w, h = image_size
    edge = np.linspace(0.0, 1.0, 9)
    border = np.concatenate(
        [
            np.column_stack([edge * (w - 1), np.zeros_like(edge)]),
            np.column_stack([edge * (w - 1), np.full_like(edge, h - 1)]),
            np.column_stack([np.zeros_like(edge), edge * (h - 1)]),
            np.column_stack([np.full_like(edge, w - 1), edge * (h - 1)]),
        ]
    )
    rays_w = camera.unproject(border) @ R.T
    normal = np.cross(u_axis, v_axis)
    along = rays_w @ normal
    with np.errstate(divide="ignore", invalid="ignore"):
        s = ((origin - p) @ normal) / along
    hits = np.isfinite(s) & (s > 0)
    if not hits.any():
        return None
    if not hits.all():  # the horizon is in view: the plane's visible part is unbounded
        s = np.where(hits, s, np.nanmax(np.where(hits, s, np.nan)) * 10.0)
    points = p + s[:, None] * rays_w - origin
    uv = np.column_stack([points @ u_axis, points @ v_axis])
    return np.array([uv.min(axis=0), uv.max(axis=0)])


def _tiled(uv: FloatArray, period: FloatArray, box: FloatArray | None) -> FloatArray:
    """One period's corners repeated over the box (plus one period of margin), de-duplicated."""
    if box is None:
        return np.zeros((0, 2))
    # a period's corners may include both of its edges: fold them into one period first
    folded = np.round(np.mod(uv - uv.min(axis=0), period), 9)
    folded[np.isclose(folded, period[None], atol=1e-9)] = 0.0
    uv = np.unique(folded, axis=0) + uv.min(axis=0)
    lo = np.floor((box[0] - uv.max(axis=0)) / period).astype(int) - 1
    hi = np.ceil((box[1] - uv.min(axis=0)) / period).astype(int) + 1
    iu, iv = np.meshgrid(np.arange(lo[0], hi[0] + 1), np.arange(lo[1], hi[1] + 1))
    shifts = np.column_stack([iu.ravel(), iv.ravel()]) * period
    if len(shifts) * len(uv) > 5_000_000:
        raise InputError("the visible part of the pattern is too large to enumerate its corners")
    tiled = (uv[None, :, :] + shifts[:, None, :]).reshape(-1, 2)
    keep = np.all((tiled >= box[0] - 1e-9) & (tiled <= box[1] + 1e-9), axis=1)
    return tiled[keep]
