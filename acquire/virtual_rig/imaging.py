"""The virtual rig's camera: exact imaging of a planar scene under 6-D camera motion.

Thesis §2.3.1 projects the camera's 6-D motion onto the image plane (eqs. 2.46–2.50) to get the
spatially varying motion-blur PSF. Here the same pinhole model is applied exactly instead of
through velocities: the scene is a plane, so each camera pose maps the texture to the image by a
homography, and a blurred frame is the irradiance integrated over the exposure, i.e. the mean of
the texture warped by the sub-poses sampled over the exposure.

A camera with a lens (radial-tangential or fisheye distortion) or a rolling shutter is rendered
by :mod:`lbds.acquire.virtual_rig.raycast` (each pixel's ray through ``Camera.unproject``, then the
same homographies); the ground truth here (corners, trajectories, blur) takes a
:class:`~lbds.schemas.camera.Camera` wherever it takes ``K`` and projects through it.

Conventions:
    * Camera frame: OpenCV (x right, y down, z along the optical axis); pinhole intrinsics
      K (3, 3) in pixels, no distortion (or a ``Camera``, where a function says so).
    * Pose: ``R_wc`` (3, 3) camera-to-world rotation, ``p_wc`` (3,) camera centre in world
      metres; a world point ``X_w`` is at ``X_c = R_wc.T @ (X_w - p_wc)`` in the camera and at
      pixel ``K X_c / z``.
    * Pixels: (x, y), pixel centres at integer coordinates (pixel (0, 0) is centred at 0, 0).
    * ``image_size`` is (width, height).
"""

# The thesis's and OpenCV's notation: K, R_wc, poses_R are matrices, not constants.
# ruff: noqa: N803, N806

import logging
from typing import NamedTuple, TypeAlias

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbds.acquire.virtual_rig.scenes import PlanarScene
from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

Image = NDArray[np.float32]
#: A camera: a pinhole ``K`` (3, 3) or a :class:`~lbds.schemas.camera.Camera`.
CameraLike: TypeAlias = Camera | ArrayLike

#: The level is floor(log2(texels per pixel) + this), so its texel spans (2**(this - 1), 2**this]
#: = (0.54, 1.07] image pixels: never below half a pixel (aliasing), never much above one.
LEVEL_TOLERANCE = 0.1
#: Grid of image points (columns, rows) used to probe the texel footprint and the motion.
_FOOTPRINT_GRID = (3, 3)
_MOTION_GRID = (9, 7)
#: Largest unrolled window of a tiled texture (float32: 48 MB).
_MAX_WINDOW_TEXELS = 12_000_000
#: Below this mean electron count shot noise is drawn exactly from a Poisson distribution;
#: above it from the Gaussian with the same mean and variance.
_POISSON_EXACT_BELOW_E = 20.0
_ADC_MAX = 255


def homography(
    K: ArrayLike, R_wc: ArrayLike, p_wc: ArrayLike, scene: PlanarScene, level: int = 0
) -> FloatArray:
    """The exact homography from a texture pyramid level to the image of one camera pose.

    Args:
        K: (3, 3) pinhole intrinsics, pixels.
        R_wc: (3, 3) camera-to-world rotation.
        p_wc: (3,) camera centre, world metres.
        scene: the textured plane.
        level: pyramid level of the texture coordinates (level ``l`` texel ``(c, r)`` is level-0
            texel ``(2**l c, 2**l r)``).

    Returns:
        (3, 3) H with ``H @ (col, row, 1) = z * (x, y, 1)``: unnormalised, so the third
        component is the depth z of the plane point in the camera, metres (> 0 in front).
    """
    poses_R = np.asarray(R_wc, dtype=np.float64)[None]
    poses_p = np.asarray(p_wc, dtype=np.float64)[None]
    return texture_homographies(np.asarray(K, dtype=np.float64), poses_R, poses_p, scene, level)[0]


def render_exposure(
    scene: PlanarScene,
    K: ArrayLike,
    image_size: tuple[int, int],
    poses_R: ArrayLike,
    poses_p: ArrayLike,
    *,
    out: Image | None = None,
) -> Image:
    """Irradiance integrated over an exposure: the mean of the scene warped by every sub-pose.

    Each sub-pose warps the pyramid level whose texel is nearest one image pixel without
    dropping much below half a pixel (:func:`pyramid_level`) with cv2.warpPerspective
    (INTER_LINEAR, black outside a finite scene) and accumulates it in float32. A tiled scene is
    first unrolled, once per exposure and level, into a window covering every sub-pose's view,
    because OpenCV's BORDER_WRAP is ~10x slower than an in-bounds warp; BORDER_WRAP remains
    the fallback (views past the horizon, windows above 12 Mtexel). Image rays that miss the
    plane (behind the camera or past its horizon) are black. The caller chooses the sub-poses
    so that consecutive ones move the image by about a pixel at most
    (:func:`max_displacement_px`); an exposure of one pose renders a sharp frame.

    Args:
        scene: the textured plane.
        K: (3, 3) pinhole intrinsics, pixels.
        image_size: (width, height) pixels.
        poses_R: (S, 3, 3) camera-to-world rotations over the exposure.
        poses_p: (S, 3) camera centres over the exposure, world metres.
        out: optional (height, width) float32 buffer to render into (overwritten).

    Returns:
        (height, width) float32 irradiance in the texture's radiance units (``out`` if given).
    """
    Rs, ps = _as_poses(poses_R, poses_p)
    width, height = image_size
    if out is None:
        out = np.zeros((height, width), dtype=np.float32)
    elif out.shape != (height, width) or out.dtype != np.float32:
        raise InputError(f"out must be float32 of shape {(height, width)}")
    else:
        out.fill(0.0)
    warped = np.empty_like(out)
    level0_from_image = np.asarray(
        np.linalg.inv(texture_homographies(np.asarray(K, np.float64), Rs, ps, scene, 0)), np.float64
    )  # (S, 3, 3)
    inverse_depth = level0_from_image[:, 2] @ _image_corners_h(image_size).T  # (S, 4)
    whole_view = np.all(inverse_depth > 0.0, axis=1)
    levels = _levels_from_footprints(level0_from_image, image_size, len(scene.pyramid))
    level_from_image = _level_scaling(levels) @ level0_from_image
    sources = {
        int(level): _warp_source(
            scene, level, level_from_image[whole_view & (levels == level)], image_size
        )
        for level in np.unique(levels[whole_view])
    }
    for s, texture_from_image in enumerate(level_from_image):
        if np.all(inverse_depth[s] <= 0.0):
            continue  # the plane is nowhere in front of the camera
        if whole_view[s]:
            source = sources[int(levels[s])]
        else:
            source = WarpSource(scene.pyramid[levels[s]], 0, 0, wrap_or_black(scene))
        window_from_image = texture_from_image.copy()
        window_from_image[:2] -= np.outer([source.col0, source.row0], texture_from_image[2])
        cv2.warpPerspective(
            source.texture,
            window_from_image,
            (width, height),
            dst=warped,
            flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
            borderMode=source.border,
            borderValue=0.0,
        )
        if not whole_view[s]:
            _blank_rays_missing_plane(warped, texture_from_image)
        cv2.add(out, warped, dst=out)
    out *= np.float32(1.0 / len(Rs))
    return out


def pyramid_level(
    scene: PlanarScene, K: ArrayLike, image_size: tuple[int, int], R_wc: ArrayLike, p_wc: ArrayLike
) -> int:
    """The pyramid level :func:`render_exposure` warps for one pose.

    The texel footprint is the square root of the Jacobian determinant of the image-to-texture
    map, the median over a 3x3 grid of image points whose rays meet the plane; the level is the
    coarsest whose texel is at most ~1.07 image pixels, hence more than ~0.54 (clamped to the
    pyramid: a magnified texture uses level 0).

    Args:
        scene: the textured plane.
        K: (3, 3) pinhole intrinsics, pixels.
        image_size: (width, height) pixels.
        R_wc: (3, 3) camera-to-world rotation.
        p_wc: (3,) camera centre, world metres.
    """
    texture_from_image = np.asarray(np.linalg.inv(homography(K, R_wc, p_wc, scene)), np.float64)
    return int(_levels_from_footprints(texture_from_image[None], image_size, len(scene.pyramid))[0])


def max_displacement_px(
    K: CameraLike,
    image_size: tuple[int, int],
    scene: PlanarScene,
    poses_R: ArrayLike,
    poses_p: ArrayLike,
) -> float:
    """Largest image motion between consecutive sub-poses, over a 9x7 grid of image points.

    The grid points are taken in the middle sub-pose's image and followed with
    :func:`pixel_trajectories`; points whose rays miss the plane are ignored.

    Args:
        K: (3, 3) pinhole intrinsics, pixels, or the Camera.
        image_size: (width, height) pixels.
        scene: the textured plane.
        poses_R: (S, 3, 3) camera-to-world rotations.
        poses_p: (S, 3) camera centres, world metres.

    Returns:
        pixels; 0.0 for fewer than two sub-poses or a plane out of view.
    """
    Rs, ps = _as_poses(poses_R, poses_p)
    if len(Rs) < 2:
        return 0.0
    width, height = image_size
    xs = np.linspace(0.0, width - 1.0, _MOTION_GRID[0])
    ys = np.linspace(0.0, height - 1.0, _MOTION_GRID[1])
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    trajectories = pixel_trajectories(scene, K, Rs, ps, grid, reference_index=len(Rs) // 2)
    steps = np.linalg.norm(np.diff(trajectories, axis=0), axis=-1)
    if not np.any(np.isfinite(steps)):
        log.debug("max_displacement_px: the plane is out of view")
        return 0.0
    return float(np.nanmax(steps))


def project_corners(
    scene: PlanarScene,
    K: CameraLike,
    image_size: tuple[int, int],
    R_wc: ArrayLike,
    p_wc: ArrayLike,
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Exact image positions of the scene's ground-truth corners in one pose.

    Args:
        scene: the textured plane (for a tiled scene, the corners of one period only).
        K: (3, 3) pinhole intrinsics, pixels, or the Camera (its lens applies).
        image_size: (width, height) pixels.
        R_wc: (3, 3) camera-to-world rotation.
        p_wc: (3,) camera centre, world metres.

    Returns:
        xy: (M, 2) pixel coordinates (NaN for corners behind the camera);
        visible: (M,) in front of the camera and inside the image
        (``-0.5 <= x < width - 0.5``, same for y).
    """
    corners_w = (
        scene.origin_w
        + scene.corners_uv[:, :1] * scene.axis_u_w
        + scene.corners_uv[:, 1:] * scene.axis_v_w
    )
    xy, in_front = as_camera(K).project_world(R_wc, p_wc, corners_w)
    width, height = image_size
    with np.errstate(invalid="ignore"):
        inside = (xy >= -0.5).all(axis=1) & (xy[:, 0] < width - 0.5) & (xy[:, 1] < height - 0.5)
    return xy, in_front & inside


def pixel_trajectories(
    scene: PlanarScene,
    K: CameraLike,
    poses_R: ArrayLike,
    poses_p: ArrayLike,
    pixels: ArrayLike,
    *,
    reference_index: int,
) -> FloatArray:
    """Image trajectories, over the sub-poses, of the plane points seen at ``pixels``.

    This is the exact, per-pixel (hence spatially varying) PSF trajectory of thesis §2.3.1/§2.4:
    the plane point imaged at each pixel in the reference sub-pose, projected by every sub-pose.
    With a distorted Camera the pixel's ray comes from ``Camera.unproject`` and the plane points
    are projected back through ``Camera.project_world``.

    Args:
        scene: the textured plane.
        K: (3, 3) pinhole intrinsics, pixels, or the Camera.
        poses_R: (S, 3, 3) camera-to-world rotations.
        poses_p: (S, 3) camera centres, world metres.
        pixels: (P, 2) pixel coordinates (x, y) in the reference sub-pose.
        reference_index: index of the sub-pose the pixels refer to.

    Returns:
        (S, P, 2) pixel coordinates; NaN where the reference ray misses the plane or the point is
        behind the camera in that sub-pose.
    """
    camera = as_camera(K)
    Rs, ps = _as_poses(poses_R, poses_p)
    pixels_xy = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
    if camera.is_distorted or camera.lens_model == "fisheye":
        return _lens_trajectories(scene, camera, Rs, ps, pixels_xy, reference_index)
    image_from_texture = texture_homographies(camera.camera_matrix, Rs, ps, scene, 0)  # (S, 3, 3)
    pixels_h = np.column_stack([pixels_xy, np.ones(len(pixels_xy))])
    texels_h = pixels_h @ np.linalg.inv(image_from_texture[reference_index]).T  # (P, 3)
    hits_plane = texels_h[:, 2] > 0.0  # the third component is 1 / depth
    projected = np.einsum("sij,pj->spi", image_from_texture, texels_h)
    valid = hits_plane[None, :] & (projected[..., 2] > 0.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = projected[..., :2] / projected[..., 2:]
    xy[~valid] = np.nan
    return xy


def _lens_trajectories(
    scene: PlanarScene,
    camera: Camera,
    Rs: FloatArray,
    ps: FloatArray,
    pixels_xy: FloatArray,
    reference_index: int,
) -> FloatArray:
    """:func:`pixel_trajectories` through a lens: unproject, meet the plane, project."""
    rays = camera.unproject(pixels_xy)  # (P, 3)
    ray_from_texture = texture_homographies(np.eye(3), Rs, ps, scene, 0)[reference_index]
    texels_h = rays @ np.linalg.inv(ray_from_texture).T  # (c, r, 1) / depth scale
    hits_plane = texels_h[:, 2] > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = scene.texel_m * texels_h[:, :2] / texels_h[:, 2:]
    points_w = scene.origin_w + uv[:, :1] * scene.axis_u_w + uv[:, 1:] * scene.axis_v_w
    points_c = np.einsum("spk,ski->spi", points_w[None] - ps[:, None], Rs)  # R^T (X - p)
    xy, in_front = camera.project(points_c)
    xy[~(in_front & hits_plane[None])] = np.nan
    return xy


def as_camera(K: CameraLike) -> Camera:
    """A Camera as it is, or the pinhole ``Camera.pinhole(K)`` of a (3, 3) ``K``."""
    return K if isinstance(K, Camera) else Camera.pinhole(np.asarray(K, dtype=np.float64))


def blur_extent_px(trajectories: ArrayLike) -> FloatArray:
    """Diameter of each trajectory: the largest distance between any two of its points.

    For a straight motion this is the blur length ``v T f / Z``. Exact (all pairs, in chunks of
    trajectories, O(P S^2)).

    Args:
        trajectories: (S, P, 2) pixel positions, as from :func:`pixel_trajectories`.

    Returns:
        (P,) pixels; NaN for a trajectory with a NaN point.
    """
    points = np.asarray(trajectories, dtype=np.float64)
    n_samples, n_points = points.shape[:2]
    extent = np.empty(n_points)
    chunk = max(1, 2**21 // max(1, n_samples * n_samples))
    for start in range(0, n_points, chunk):
        block = points[:, start : start + chunk]  # (S, p, 2)
        differences = block[:, None] - block[None, :]  # (S, S, p, 2)
        squared = np.square(differences).sum(axis=-1)  # (S, S, p)
        extent[start : start + chunk] = np.sqrt(squared.max(axis=(0, 1)))
    return extent


def sensor_readout(
    irradiance: Image,
    rng: np.random.Generator,
    *,
    full_well_e: float = 10000.0,
    read_noise_e: float = 8.0,
    exposure_scale: float = 1.0,
    gain: float = 1.0,
) -> NDArray[np.uint8]:
    """Mono8 read-out of an irradiance image: shot noise, full-well clipping, read noise, ADC.

    Expected electrons ``irradiance * full_well_e * exposure_scale``; shot noise (Poisson:
    drawn exactly below 20 e-, above as the Gaussian of equal mean and variance, which is
    indistinguishable there and much faster) plus Gaussian read noise of ``read_noise_e``, drawn
    together as one Gaussian of the summed variance, capped at the full well (a saturated pixel
    reads full); the ADC maps ``full_well_e / gain`` electrons to 255, rounds to the nearest
    count and clips to [0, 255].
    So at unit gain and exposure an irradiance of 1 just saturates.

    Args:
        irradiance: (H, W) float32, e.g. from :func:`render_exposure`.
        rng: the noise source (same state, same frame).
        full_well_e: full-well capacity, electrons.
        read_noise_e: read-noise standard deviation, electrons.
        exposure_scale: multiplies the mean electron count (relative exposure time).
        gain: analogue gain; DN per electron is ``gain * 255 / full_well_e``.

    Returns:
        (H, W) uint8.
    """
    mean_e = np.maximum(np.asarray(irradiance, dtype=np.float32), 0.0)
    mean_e *= np.float32(full_well_e * exposure_scale)
    # Shot and read noise in one Gaussian draw of their summed variance (one random array, not
    # two: the read-out is a third of a rendered frame's cost).
    electrons = rng.standard_normal(mean_e.shape, dtype=np.float32)
    electrons *= np.sqrt(mean_e + np.float32(read_noise_e**2))
    electrons += mean_e
    low = mean_e < _POISSON_EXACT_BELOW_E
    if np.any(low):
        dark = mean_e[low]
        read = rng.standard_normal(dark.shape, dtype=np.float32) * np.float32(read_noise_e)
        electrons[low] = rng.poisson(dark) + read
    np.minimum(electrons, np.float32(full_well_e), out=electrons)  # the well saturates
    electrons *= np.float32(gain * _ADC_MAX / full_well_e)
    np.rint(electrons, out=electrons)
    np.clip(electrons, 0, _ADC_MAX, out=electrons)
    return electrons.astype(np.uint8)


# --- helpers ------------------------------------------------------------------------------------


def _as_poses(poses_R: ArrayLike, poses_p: ArrayLike) -> tuple[FloatArray, FloatArray]:
    Rs = np.asarray(poses_R, dtype=np.float64).reshape(-1, 3, 3)
    ps = np.asarray(poses_p, dtype=np.float64).reshape(-1, 3)
    if len(Rs) != len(ps) or len(Rs) == 0:
        raise InputError(f"need S >= 1 matching poses, got {len(Rs)} rotations, {len(ps)} centres")
    return Rs, ps


def texture_homographies(
    K: FloatArray, Rs: FloatArray, ps: FloatArray, scene: PlanarScene, level: int
) -> FloatArray:
    """(S, 3, 3) image-from-texture homographies: ``K [s R^T u, s R^T v, R^T (o - p)]``."""
    step_m = scene.texel_m * 2.0**level
    columns_w = np.stack(
        np.broadcast_arrays(
            step_m * scene.axis_u_w, step_m * scene.axis_v_w, scene.origin_w[None] - ps
        ),
        axis=-1,
    )  # (S, 3, 3): world vectors as columns
    camera = np.einsum("sji,sjk->sik", Rs, columns_w)  # R^T @ columns
    return np.einsum("ij,sjk->sik", K, camera)


def _image_corners_h(image_size: tuple[int, int]) -> FloatArray:
    """(4, 3) homogeneous outer corners of the image (pixel edges, not centres)."""
    width, height = image_size
    x0, y0, x1, y1 = -0.5, -0.5, width - 0.5, height - 0.5
    return np.array([[x0, y0, 1.0], [x1, y0, 1.0], [x0, y1, 1.0], [x1, y1, 1.0]])


def _levels_from_footprints(
    texture_from_image: FloatArray, image_size: tuple[int, int], n_levels: int
) -> NDArray[np.intp]:
    """(S,) pyramid levels from the median texels-per-pixel over a grid of image points.

    Args:
        texture_from_image: (S, 3, 3) image-to-level-0-texture homographies.
    """
    width, height = image_size
    xx, yy = np.meshgrid(
        np.linspace(0.0, width - 1.0, _FOOTPRINT_GRID[0]),
        np.linspace(0.0, height - 1.0, _FOOTPRINT_GRID[1]),
    )
    points_h = np.column_stack([xx.ravel(), yy.ravel(), np.ones(xx.size)])  # (N, 3)
    mapped = np.einsum("sij,nj->sni", texture_from_image, points_h)  # (c w, r w, w), w = 1/z
    w = mapped[..., 2]
    in_front = w > 0.0
    with np.errstate(divide="ignore", invalid="ignore"):
        texels = mapped[..., :2] / w[..., None]  # (S, N, 2)
        # Jacobian of a homography: d(texel)/d(pixel) = (A - t b^T) / w.
        A = texture_from_image[:, None, :2, :2]
        b = texture_from_image[:, None, 2, :2]
        jacobians = (A - texels[..., :, None] * b[..., None, :]) / w[..., None, None]
        texels_per_pixel = np.sqrt(np.abs(np.linalg.det(jacobians)))  # (S, N)
    texels_per_pixel[~in_front] = np.nan
    levels = np.zeros(len(texture_from_image), dtype=np.intp)
    seen = in_front.any(axis=1)
    if np.any(seen):
        median = np.nanmedian(texels_per_pixel[seen], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            raw = np.floor(np.log2(median) + LEVEL_TOLERANCE)
        levels[seen] = np.clip(np.nan_to_num(raw, nan=0.0, posinf=0.0, neginf=0.0), 0, n_levels - 1)
    return levels


def _level_scaling(levels: NDArray[np.intp]) -> FloatArray:
    """(S, 3, 3) maps from level-0 texel coordinates to those of ``levels``."""
    scaling = np.zeros((len(levels), 3, 3))
    scaling[:, 0, 0] = scaling[:, 1, 1] = 0.5 ** levels.astype(np.float64)
    scaling[:, 2, 2] = 1.0
    return scaling


class WarpSource(NamedTuple):
    """The image warped for one level: texture (or window of it) whose texel (0, 0) is the
    level's texel (col0, row0)."""

    texture: Image
    col0: int
    row0: int
    border: int


def wrap_or_black(scene: PlanarScene) -> int:
    return cv2.BORDER_WRAP if scene.tile else cv2.BORDER_CONSTANT


def _warp_source(
    scene: PlanarScene, level: int, level_from_image: FloatArray, image_size: tuple[int, int]
) -> WarpSource:
    """What to warp at ``level`` for views that lie wholly in front of the camera.

    A finite scene, or a tiled one whose views stay inside one period, warps the level itself.
    Otherwise the periodic texture is unrolled into the window spanning every view's texels.

    Args:
        level_from_image: (n, 3, 3) image-to-level-texture homographies of those views.
    """
    if not scene.tile or len(level_from_image) == 0:
        return WarpSource(scene.pyramid[level], 0, 0, wrap_or_black(scene))
    image_corners = _image_corners_h(image_size)
    mapped = np.einsum("sij,nj->sni", level_from_image, image_corners)
    texels = (mapped[..., :2] / mapped[..., 2:]).reshape(-1, 2)
    return warp_source_for_texels(scene, level, texels, margin=2)


def warp_source_for_texels(
    scene: PlanarScene, level: int, texels: FloatArray, *, margin: int
) -> "WarpSource":
    """What to warp at ``level`` to reach ``texels`` (n, 2) (level coordinates, in front).

    Args:
        margin: texels added on every side of the span of ``texels``.
    """
    texture = scene.pyramid[level]
    if not scene.tile or len(texels) == 0:
        return WarpSource(texture, 0, 0, wrap_or_black(scene))
    col0, row0 = np.floor(texels.min(axis=0)).astype(int) - margin
    col1, row1 = np.ceil(texels.max(axis=0)).astype(int) + margin + 1
    height, width = texture.shape
    if col0 >= 0 and row0 >= 0 and col1 <= width and row1 <= height:
        return WarpSource(texture, 0, 0, cv2.BORDER_WRAP)
    if (col1 - col0) * (row1 - row0) > _MAX_WINDOW_TEXELS:
        log.debug(
            "tiled view of %d x %d texels: warping with BORDER_WRAP", col1 - col0, row1 - row0
        )
        return WarpSource(texture, 0, 0, cv2.BORDER_WRAP)
    rows = np.arange(row0, row1) % height
    cols = np.arange(col0, col1) % width
    window = np.ascontiguousarray(texture.take(rows, axis=0).take(cols, axis=1))
    return WarpSource(window, int(col0), int(row0), cv2.BORDER_REPLICATE)


def _blank_rays_missing_plane(image: Image, texture_from_image: FloatArray) -> None:
    """Zero, in place, the pixels whose rays do not meet the plane in front of the camera."""
    height, width = image.shape
    a, b, c = texture_from_image[2]
    inverse_depth = (a * np.arange(width))[None, :] + (b * np.arange(height) + c)[:, None]
    image[inverse_depth <= 0.0] = 0.0
