"""Motion-blur point spread functions from camera motion (thesis §2.3.1, §2.4).

The thesis projects the 6-D camera motion onto the image plane through the image velocities of
eqs. 2.46–2.50 (pinhole projection, eq. 2.46, differentiated with the scene point moving as
``Ẋ = -ω × X - v``, eq. 2.48, giving the rotational field of eq. 2.49 and the full 6-D field of
eq. 2.50) and integrates them over the exposure into the 2-D, nonlinear pixel trajectory of
§2.4 (Fig. 2.9) whose time-uniform occupation is the PSF. Here the integration is done exactly
instead of through velocities: each sub-instant's camera pose is applied to the scene point
itself, which is what integrating eq. 2.50 converges to. With rotation only this is the
homography ``K Rᵀ K⁻¹``; eq. 2.49 is its first-order (small-angle) form.

With a lens (:class:`lbds.schemas.camera.Camera`: radial-tangential or fisheye distortion) the
trajectory is taken in the *distorted* image: the pixel is unprojected to its ray
(``Camera.unproject``), the ray (or the scene point on it) is moved by each sub-instant's pose
and projected back through the lens (``Camera.project``). A distortion-free camera (a ``K``
matrix or ``Camera.pinhole(K)``) takes the homography path above, bit for bit as before.

Rolling shutter (``Camera.line_delay_s`` > 0): row ``y`` is exposed ``row_delay_s(y)`` after
row 0, so each row of a PSF grid has its own exposure window and its own motion;
:func:`psf_grid` and :func:`tile_paths` take one motion per grid row (``rotations_c0`` of shape
(Gy, S, 3, 3)), each relative to its own row's reference instant (the row's mid-exposure).
:func:`lbds.dataset.exposure_motion.robot_exposure_motion` computes them (``row_delays_s``).

Conventions:
    * Camera frame: OpenCV (x right, y down, z along the optical axis); ``camera`` is a
      :class:`~lbds.schemas.camera.Camera` or a (3, 3) pinhole ``K`` in pixels (no distortion).
    * Motion over one exposure is given at S sub-instants relative to a *reference instant*:
      ``rotations_c0[s]`` is the orientation of the camera at instant s expressed in the
      reference camera's coordinates and ``translations_c0[s]`` its centre, so a point
      ``X_c0`` of the reference camera is at ``X_cs = R_sᵀ (X_c0 - t_s)`` at instant s.
      :func:`relative_poses` turns world poses ``R_wc``/``p_wc`` into this form.
    * Pixels are (x, y) with pixel centres at integer coordinates; ``image_size`` is (w, h).
    * Kernel centring: a kernel's centre pixel ``(k // 2, k // 2)`` is the *reference point*,
      i.e. where the scene point is imaged at the reference instant — **not** the centroid of
      the trajectory. Use mid-exposure as the reference instant (every function here that picks
      one does): then convolving the sharp mid-exposure image with the kernel gives the blurred
      frame without a shift, and for symmetric motion the centroid coincides with the centre.
    * Kernels are float32, ≥ 0 and sum to 1 (``DESIGN.md``, "Splits (HDF5)", ``psf/kernels``);
      kernel ``[r, c]`` weights the image offset ``(c - k // 2, r - k // 2)`` (x, y): the
      blurred image is ``B(x) = Σ k[d] I(x - d)``, i.e. ``cv2.filter2D`` with the flipped kernel,
      or a true convolution (``scipy.signal.convolve``) with the kernel as is.
"""

# The thesis's and OpenCV's notation: K, R are matrices, not constants.
# ruff: noqa: N803, N806

import logging
import math
from typing import Any

import cv2
import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbds.dataset.quaternions import cumulative_rotations
from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

Kernel = NDArray[np.float32]

#: Largest distance (px) between consecutive points of a densified trajectory.
MAX_STEP_PX = 0.25
#: Default cap on the common kernel size of :func:`psf_grid`.
DEFAULT_MAX_SIZE = 255

__all__ = [
    "DEFAULT_MAX_SIZE",
    "MAX_STEP_PX",
    "as_camera",
    "blur_extent_px",
    "kernel_size_for",
    "linear_psf",
    "pixel_paths",
    "psf_grid",
    "rasterise",
    "rasterise_many",
    "relative_poses",
    "rotations_from_rates",
    "tile_centers",
    "tile_paths",
]


# --- geometry ------------------------------------------------------------------------------------


def relative_poses(
    R_wc: ArrayLike, p_wc: ArrayLike | None = None, *, reference_index: int
) -> tuple[FloatArray, FloatArray | None]:
    """World poses of S sub-instants → motion relative to the reference sub-instant.

    Args:
        R_wc: (S, 3, 3) camera-to-world rotations.
        p_wc: (S, 3) camera centres in world metres, or None.
        reference_index: the sub-instant the motion is relative to (use the middle one).

    Returns:
        ``rotations_c0`` (S, 3, 3) ``= R_wc[ref]ᵀ R_wc[s]`` and ``translations_c0`` (S, 3)
        ``= R_wc[ref]ᵀ (p_wc[s] - p_wc[ref])`` (None without ``p_wc``), as :func:`pixel_paths`
        takes them.
    """
    Rs = _as_rotations(R_wc, "R_wc")
    n = len(Rs)
    if not -n <= reference_index < n:
        raise InputError(f"reference_index {reference_index} out of range for {n} poses")
    R0 = Rs[reference_index]
    rotations = np.einsum("ji,sjk->sik", R0, Rs)
    if p_wc is None:
        return rotations, None
    ps = np.asarray(p_wc, dtype=np.float64)
    if ps.shape != (n, 3):
        raise InputError(f"p_wc must have shape ({n}, 3), got {ps.shape}")
    return rotations, (ps - ps[reference_index]) @ R0


def as_camera(camera: Camera | ArrayLike) -> Camera:
    """A :class:`Camera` as is; a (3, 3) ``K`` as ``Camera.pinhole(K)``."""
    if isinstance(camera, Camera):
        return camera
    return Camera.pinhole(_as_matrix(camera))


def _is_pinhole(camera: Camera) -> bool:
    """Whether rays map to pixels by ``K`` alone (no lens distortion, not equidistant)."""
    return camera.lens_model != "fisheye" and not camera.is_distorted


def pixel_paths(
    camera: Camera | ArrayLike,
    rotations_c0: ArrayLike,
    pixels: ArrayLike,
    *,
    translations_c0: ArrayLike | None = None,
    depth_m: float | ArrayLike | None = None,
) -> FloatArray:
    """Where the scene points seen at ``pixels`` at the reference instant are imaged over time.

    Rotation only, this is exact and independent of depth: the pixel's ray ``r`` is imaged
    along ``R_sᵀ r`` (for a pinhole ``x_s ~ K R_sᵀ K⁻¹ x_0``). With a translation the point is
    placed at its depth along the reference ray (``X_c0 = z r / r_z``) and moved as
    ``X_cs = R_sᵀ (X_c0 - t_s)`` (the integrated form of thesis eq. 2.50). Rays and pixels go
    through the camera's lens (module docstring); the pixels are in the distorted image.

    Args:
        camera: the :class:`~lbds.schemas.camera.Camera`, or a (3, 3) pinhole ``K``, pixels.
        rotations_c0: (S, 3, 3) camera orientation at each sub-instant relative to the
            reference instant (in reference camera coordinates).
        pixels: (P, 2) pixel coordinates (x, y) at the reference instant.
        translations_c0: (S, 3) camera centre at each sub-instant in reference camera
            coordinates, metres; None for rotation only.
        depth_m: scene depth along the reference optical axis (z, metres): a scalar (a
            fronto-parallel plane) or (P,) per pixel. Needed with ``translations_c0``.

    Returns:
        (S, P, 2) pixel coordinates; NaN where the point is behind the camera.
    """
    cam = as_camera(camera)
    Rs = _as_rotations(rotations_c0, "rotations_c0")
    xy = np.asarray(pixels, dtype=np.float64)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise InputError(f"pixels must have shape (P, 2), got {xy.shape}")
    pinhole = _is_pinhole(cam)
    K_ = cam.camera_matrix
    if pinhole:
        rays = np.column_stack([xy, np.ones(len(xy))]) @ np.linalg.inv(K_).T  # (P, 3), z = 1
    else:
        rays = cam.unproject(xy)  # (P, 3) unit rays
    if translations_c0 is None:
        points_s = np.einsum("sji,pj->spi", Rs, rays)  # R_sᵀ X
    else:
        ts = np.asarray(translations_c0, dtype=np.float64)
        if ts.shape != (len(Rs), 3):
            raise InputError(f"translations_c0 must have shape ({len(Rs)}, 3), got {ts.shape}")
        depth = _depths(depth_m, len(xy))
        if not pinhole:
            with np.errstate(divide="ignore", invalid="ignore"):
                rays = np.where(rays[:, 2:] > 0.0, rays / rays[:, 2:], np.nan)  # z = 1
        points_c0 = rays * depth[:, None]
        points_s = np.einsum("sji,spj->spi", Rs, points_c0[None] - ts[:, None])
    if not pinhole:
        return cam.project(points_s)[0]
    projected = points_s @ K_.T
    with np.errstate(divide="ignore", invalid="ignore"):
        out = projected[..., :2] / projected[..., 2:]
    out[projected[..., 2] <= 0.0] = np.nan
    return out


def tile_paths(
    camera: Camera | ArrayLike,
    centers: ArrayLike,
    rotations_c0: ArrayLike,
    *,
    translations_c0: ArrayLike | None = None,
    depth_m: float | ArrayLike | None = None,
) -> FloatArray:
    """:func:`pixel_paths` of a grid of tile centres, with one motion per grid row or for all.

    Args:
        camera: the camera (or a pinhole ``K``).
        centers: (Gy, Gx, 2) tile centres (x, y), pixels (:func:`tile_centers`).
        rotations_c0: (S, 3, 3) for every tile, or (Gy, S, 3, 3): grid row i's own motion
            (a rolling shutter's window of that row, relative to the row's reference instant).
        translations_c0: (S, 3) or (Gy, S, 3) to match, metres; None for rotation only.
        depth_m: scalar or (Gy * Gx,) depths in row-major tile order.

    Returns:
        (S, Gy * Gx, 2) pixel positions of each tile centre's scene point over its exposure.
    """
    c = np.asarray(centers, dtype=np.float64)
    if c.ndim != 3 or c.shape[2] != 2:
        raise InputError(f"centers must have shape (Gy, Gx, 2), got {c.shape}")
    gy, gx = c.shape[:2]
    R = np.asarray(rotations_c0, dtype=np.float64)
    pixels = c.reshape(-1, 2)
    if R.ndim == 3:
        return pixel_paths(camera, R, pixels, translations_c0=translations_c0, depth_m=depth_m)
    if R.ndim != 4 or R.shape[0] != gy:
        raise InputError(f"rotations_c0 must be (S, 3, 3) or ({gy}, S, 3, 3), got {R.shape}")
    T = None if translations_c0 is None else np.asarray(translations_c0, dtype=np.float64)
    if T is not None and T.shape != (*R.shape[:2], 3):
        raise InputError(f"translations_c0 must be {(*R.shape[:2], 3)} for {R.shape} rotations")
    depth = None
    if depth_m is not None:
        depth = np.broadcast_to(np.asarray(depth_m, dtype=np.float64), (gy * gx,))
    cam = as_camera(camera)
    rows = [
        pixel_paths(
            cam,
            R[i],
            c[i],
            translations_c0=None if T is None else T[i],
            depth_m=None if depth is None else depth[i * gx : (i + 1) * gx],
        )
        for i in range(gy)
    ]
    return np.concatenate(rows, axis=1)


def rotations_from_rates(
    t_s: ArrayLike, omega_c: ArrayLike, t_ref_s: float, t_eval_s: ArrayLike
) -> FloatArray:
    """Integrate gyro rates (camera axes) to rotations relative to a reference instant.

    The rates are taken as piecewise linear between samples; the orientation obeys
    ``Ṙ = R [ω]×`` (body rates), integrated over a grid made of the samples plus the reference
    and evaluation instants, each step the exact rotation of the step's mean rate (the midpoint
    of the linear piece, i.e. the trapezoid rule). The error is second order in the sample
    interval (coning terms); at 600 Hz it is far below 0.01° over an exposure.

    Args:
        t_s: (N,) increasing sample times, seconds (N ≥ 2).
        omega_c: (N, 3) angular rates about the camera's x, y, z axes, rad/s.
        t_ref_s: the reference instant (mid-exposure, normally); within the samples.
        t_eval_s: (S,) instants to evaluate, before or after ``t_ref_s``, within the samples.

    Returns:
        (S, 3, 3) ``rotations_c0``: the camera orientation at each ``t_eval_s`` in the camera
        coordinates of ``t_ref_s``, as :func:`pixel_paths` takes it.
    """
    t = np.asarray(t_s, dtype=np.float64)
    w = np.asarray(omega_c, dtype=np.float64)
    t_eval = np.atleast_1d(np.asarray(t_eval_s, dtype=np.float64))
    if t.ndim != 1 or t.size < 2 or w.shape != (t.size, 3):
        raise InputError(f"need t_s (N,) with N ≥ 2 and omega_c (N, 3); got {t.shape}, {w.shape}")
    if np.any(np.diff(t) <= 0.0):
        raise InputError("t_s must be strictly increasing")
    if t_eval.ndim != 1:
        raise InputError(f"t_eval_s must be (S,), got {t_eval.shape}")
    queries = np.append(t_eval, float(t_ref_s))
    if queries.min() < t[0] or queries.max() > t[-1]:
        raise InputError(
            f"instants [{queries.min():.6f}, {queries.max():.6f}] s lie outside the rate samples "
            f"[{t[0]:.6f}, {t[-1]:.6f}] s"
        )
    lo, hi = queries.min(), queries.max()
    grid = np.unique(np.concatenate([t[(t > lo) & (t < hi)], queries]))
    rates = np.column_stack([np.interp(grid, t, w[:, k]) for k in range(3)])
    steps = 0.5 * (rates[1:] + rates[:-1]) * np.diff(grid)[:, None]  # (G - 1, 3) rotation vectors
    absolute = cumulative_rotations(steps)  # (G,) orientation at each grid time w.r.t. grid[0]
    ref = absolute[np.searchsorted(grid, float(t_ref_s))]
    at = absolute[np.searchsorted(grid, t_eval)]
    return (ref.inv() * at).as_matrix()


# --- kernels -------------------------------------------------------------------------------------


def kernel_size_for(offsets: ArrayLike) -> int:
    """The odd kernel size that holds offsets (…, 2) px: ``2 ceil(max |offset|) + 3``."""
    o = np.asarray(offsets, dtype=np.float64)
    finite = o[np.isfinite(o)]
    reach = float(np.abs(finite).max()) if finite.size else 0.0
    return 2 * math.ceil(reach) + 3


def rasterise(path: ArrayLike, *, size: int | None = None) -> Kernel:
    """The PSF of one trajectory over an exposure (thesis §2.4, Fig. 2.9).

    The samples are taken as uniform in time with the path linear between them, from the
    first sample to the last. The path is densified so consecutive points are ≤ 0.25 px apart
    (each segment of the input path cut into equal pieces, the pieces' midpoints carrying equal
    shares of the segment's time) and every point is splatted with bilinear weights. This is
    the time-uniform occupation of the continuous path sampled with a linear-interpolation
    (tent) pixel: a straight path of L px at constant speed gives ``1/L`` on the L - 1 inner
    pixels and ``1/(2L)`` on the two end pixels, L + 1 columns in all (an exact box of length L,
    as the virtual rig renders it, not a box of L + 1 whole pixels).

    Args:
        path: (S, 2) pixel offsets (x, y) relative to the kernel centre (the reference point,
            which should be the mid-exposure position). S = 1 gives a (sub-pixel) delta.
        size: odd kernel size; None for ``2 ceil(max |offset|) + 3``. Mass falling outside a
            too-small kernel is dropped (the rest renormalised) with a logged warning.

    Returns:
        (size, size) float32, ≥ 0, summing to 1, centre ``(size // 2, size // 2)``.
    """
    p = np.asarray(path, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) == 0:
        raise InputError(f"path must have shape (S, 2) with S ≥ 1, got {p.shape}")
    return rasterise_many(p[:, None, :], size=size)[0]


def rasterise_many(paths: ArrayLike, *, size: int | None = None) -> Kernel:
    """:func:`rasterise` for P trajectories at once (vectorised).

    Args:
        paths: (S, P, 2) pixel offsets relative to each kernel's centre.
        size: common odd kernel size; None for the one that holds every path.

    Returns:
        (P, size, size) float32 kernels.
    """
    p = np.asarray(paths, dtype=np.float64)
    if p.ndim != 3 or p.shape[2] != 2 or p.shape[0] == 0:
        raise InputError(f"paths must have shape (S, P, 2) with S ≥ 1, got {p.shape}")
    if not np.all(np.isfinite(p)):
        raise InputError("paths contain NaN or infinite offsets (point behind the camera?)")
    k = kernel_size_for(p) if size is None else _check_size(size)
    points, weights, owner = _densify(p)
    return _splat(points, weights, owner, n_paths=p.shape[1], size=k)


def blur_with(
    image: ArrayLike,
    kernel: ArrayLike,
    *,
    border: int = cv2.BORDER_REFLECT_101,
    dtype: Any = np.float64,
) -> NDArray[Any]:
    """The blur forward model on the image grid: ``B(x) = Σ k[d] I(x − d)`` (module docstring).

    Args:
        image: (H, W) grey image.
        kernel: (kh, kw) centred kernel (odd sizes; its centre is offset 0).
        border: OpenCV's border mode (default: mirrored without repeating the edge pixel).
        dtype: float64 or float32 result (float32 filters in half the time).

    Returns:
        (H, W) the blurred image.
    """
    depth = cv2.CV_32F if np.dtype(dtype) == np.float32 else cv2.CV_64F
    flipped = np.ascontiguousarray(np.asarray(kernel)[::-1, ::-1], dtype=np.dtype(dtype))
    # filter2D correlates; the flipped kernel makes it the convolution above.
    return np.asarray(cv2.filter2D(np.asarray(image, dtype=np.dtype(dtype)), depth, flipped,
                                   borderType=border))  # fmt: skip


def linear_psf(
    length_px: float, angle_rad: float, *, size: int | None = None, oversample: int = 16
) -> Kernel:
    """The 1-D linear motion PSF (thesis §2.3.1): a straight path of ``length_px`` centred on
    the kernel centre, rasterised by :func:`rasterise`. The one linear PSF of lbds.

    **Angle.** ``angle_rad`` is measured from the image x axis (columns, rightwards) towards +y
    (rows, downwards): OpenCV's pixel coordinates, the ones of every kernel here (module
    docstring), i.e. clockwise as the image is displayed. The path's end points are the offsets
    ``±(L / 2) (cos a, sin a)`` from the centre; ``a`` and ``a + π`` give the same kernel. (A
    mirror-image convention, counter-clockwise on screen as MATLAB's ``fspecial('motion')``,
    is *not* used anywhere: blurring with one and deblurring with the other halves the PSNR of
    an oblique blur.)

    **Size.** Odd; by default the smallest that holds the path,
    ``2 ceil((L / 2) max(|cos a|, |sin a|)) + 1`` (31 for 30 px horizontal, 27 for 30 px at
    30°, 1 for L = 0). A given ``size`` must be odd and at least that.

    **Sampling.** The path is cut into ``ceil(oversample · L)`` equal pieces whose midpoints
    are splatted with bilinear weights: the continuous box of length L seen through the tent
    pixel, so a horizontal line of integer length is exactly ``1/L`` on the L - 1 inner pixels
    and ``1/(2L)`` on the two end pixels, and its spectrum keeps the box's zeros at
    ``n / L`` cycles per pixel.

    Args:
        length_px: blur length L ≥ 0 (the path's diameter, :func:`blur_extent_px`).
        angle_rad: direction of the motion (above).
        size: odd kernel size; None for the smallest that holds the path.
        oversample: path pieces per pixel of length (≥ 1).

    Returns:
        (size, size) float32 kernel, ≥ 0, summing to 1, centre ``(size // 2, size // 2)``.

    Raises:
        InputError: a negative or non-finite length or angle, ``oversample < 1``, or a
            ``size`` that is even or too small for the path.
    """
    if not math.isfinite(length_px) or length_px < 0:
        raise InputError(f"length_px must be finite and ≥ 0, got {length_px}")
    if not math.isfinite(angle_rad):
        raise InputError(f"angle_rad must be finite, got {angle_rad}")
    if oversample < 1:
        raise InputError(f"oversample must be ≥ 1, got {oversample}")
    direction = np.array([math.cos(angle_rad), math.sin(angle_rad)])
    extent = 0.5 * float(length_px) * float(np.abs(direction).max())
    needed = 2 * max(0, math.ceil(extent - 1e-9)) + 1
    k = needed if size is None else _check_size(size)
    if k < needed:
        raise InputError(f"size={size} is too small for a {length_px} px line (need {needed})")
    pieces = max(1, math.ceil(float(length_px) * oversample))
    half = 0.5 * float(length_px) * direction
    return rasterise(np.linspace(-half, half, pieces + 1), size=k)


def tile_centers(image_size: tuple[int, int], grid: tuple[int, int]) -> FloatArray:
    """Centres of a Gy × Gx grid of tiles: ``((j + ½) w / Gx - ½, (i + ½) h / Gy - ½)``.

    Returns:
        (Gy, Gx, 2) pixel coordinates (x, y).
    """
    w, h = _check_image_size(image_size)
    gy, gx = _check_grid(grid)
    xs = (np.arange(gx) + 0.5) * w / gx - 0.5
    ys = (np.arange(gy) + 0.5) * h / gy - 0.5
    return np.stack(np.meshgrid(xs, ys), axis=-1)


def psf_grid(
    camera: Camera | ArrayLike,
    image_size: tuple[int, int],
    rotations_c0: ArrayLike,
    *,
    grid: tuple[int, int] = (1, 1),
    translations_c0: ArrayLike | None = None,
    depth_m: float | ArrayLike | None = None,
    size: int | None = None,
    max_size: int = DEFAULT_MAX_SIZE,
) -> tuple[Kernel, FloatArray]:
    """Spatially varying PSFs on a grid of tile centres (thesis §2.3.1, Fig. 2.8; §2.4).

    Each kernel is the rasterised trajectory (:func:`tile_paths`, :func:`rasterise`) of the
    scene point imaged at its tile centre at the reference instant, in the camera's distorted
    image, centred on that point. Gy = Gx = 1 gives the uniform PSF of the image centre.

    Args:
        camera: the :class:`~lbds.schemas.camera.Camera`, or a (3, 3) pinhole ``K``, pixels.
        image_size: (width, height) pixels.
        rotations_c0: (S, 3, 3) relative rotations (see :func:`pixel_paths`), the reference
            instant mid-exposure; or (Gy, S, 3, 3), one motion per grid row (a rolling
            shutter: each row's own window, relative to its own mid-exposure).
        grid: (Gy, Gx) tiles.
        translations_c0: (S, 3) or (Gy, S, 3) relative camera centres, metres, or None.
        depth_m: scene depth, scalar or (Gy * Gx,) in row-major tile order; needed with
            ``translations_c0``.
        size: common odd kernel size; None for the largest any tile needs.
        max_size: cap on the kernel size (odd); larger motion is clipped with a warning.

    Returns:
        ``kernels`` (Gy, Gx, k, k) float32 and ``centers`` (Gy, Gx, 2) float64 (x, y).
    """
    centers = tile_centers(image_size, grid)
    gy, gx = centers.shape[:2]
    pixels = centers.reshape(-1, 2)
    paths = tile_paths(
        camera, centers, rotations_c0, translations_c0=translations_c0, depth_m=depth_m
    )
    offsets = paths - pixels[None]
    cap = _check_size(max_size)
    k = kernel_size_for(offsets) if size is None else _check_size(size)
    if k > cap:
        log.warning(
            "blur of %.1f px needs %d-px kernels; clipped to max_size %d (mass outside dropped)",
            float(np.nanmax(blur_extent_px(paths))),
            k,
            cap,
        )
        k = cap
    kernels = rasterise_many(offsets, size=k)
    return kernels.reshape(gy, gx, k, k), centers


def blur_extent_px(path: ArrayLike) -> float | FloatArray:
    """Diameter of a trajectory: the largest distance between any two of its samples.

    The benchmark's ``frames/blur_px`` is the largest of these over the PSF grid. Exact, all
    pairs (O(S²) per path, chunked over paths).

    Args:
        path: (S, 2) for one trajectory or (S, P, 2) for P of them.

    Returns:
        float for (S, 2), else (P,); NaN where a path has a NaN sample.
    """
    p = np.asarray(path, dtype=np.float64)
    single = p.ndim == 2
    if single:
        p = p[:, None, :]
    if p.ndim != 3 or p.shape[2] != 2 or p.shape[0] == 0:
        raise InputError(f"path must have shape (S, 2) or (S, P, 2), got {np.shape(path)}")
    n_samples, n_paths = p.shape[:2]
    extent = np.empty(n_paths)
    chunk = max(1, 2**21 // (n_samples * n_samples))
    for start in range(0, n_paths, chunk):
        block = p[:, start : start + chunk]
        squared = np.square(block[:, None] - block[None, :]).sum(axis=-1)  # (S, S, p)
        extent[start : start + chunk] = np.sqrt(squared.max(axis=(0, 1)))
    return float(extent[0]) if single else extent


# --- internals -----------------------------------------------------------------------------------


def _densify(paths: FloatArray) -> tuple[FloatArray, FloatArray, NDArray[np.intp]]:
    """Cut every segment of (S, P, 2) paths into pieces ≤ MAX_STEP_PX long.

    Returns:
        points (M, 2) at the pieces' midpoints, their time weights (M,) (each path's sum to 1)
        and the index of their path (M,).
    """
    n_samples, n_paths = paths.shape[:2]
    if n_samples == 1:
        return paths[0], np.ones(n_paths), np.arange(n_paths)
    start = paths[:-1].reshape(-1, 2)  # (G, 2), segment g = s * P + path
    delta = (paths[1:] - paths[:-1]).reshape(-1, 2)
    pieces = np.maximum(1, np.ceil(np.hypot(delta[:, 0], delta[:, 1]) / MAX_STEP_PX)).astype(
        np.intp
    )
    segment = np.repeat(np.arange(len(pieces)), pieces)
    first = np.cumsum(pieces) - pieces
    fraction = (np.arange(segment.size) - first[segment] + 0.5) / pieces[segment]
    points = start[segment] + fraction[:, None] * delta[segment]
    weights = 1.0 / ((n_samples - 1) * pieces[segment])
    return points, weights, segment % n_paths


def _splat(
    points: FloatArray,
    weights: FloatArray,
    owner: NDArray[np.intp],
    *,
    n_paths: int,
    size: int,
) -> Kernel:
    """Bilinear splat of weighted points (offsets from the centre) into (P, k, k) kernels."""
    c = size // 2
    xy = points + c
    base = np.floor(xy)
    frac = xy - base
    x0 = base[:, 0].astype(np.intp)
    y0 = base[:, 1].astype(np.intp)
    fx, fy = frac[:, 0], frac[:, 1]
    cols = np.concatenate([x0, x0 + 1, x0, x0 + 1])
    rows = np.concatenate([y0, y0, y0 + 1, y0 + 1])
    mass = np.concatenate(
        [
            (1 - fx) * (1 - fy) * weights,
            fx * (1 - fy) * weights,
            (1 - fx) * fy * weights,
            fx * fy * weights,
        ]
    )
    paths = np.tile(owner, 4)
    inside = (cols >= 0) & (cols < size) & (rows >= 0) & (rows < size)
    flat = (paths * size + rows) * size + cols
    kernels = np.bincount(flat[inside], weights=mass[inside], minlength=n_paths * size * size)
    kernels = kernels.reshape(n_paths, size, size)
    total = kernels.sum(axis=(1, 2))
    if np.any(total <= 0.0):
        raise InputError(f"a path lies entirely outside the {size}×{size} kernel")
    dropped = 1.0 - total.min()
    if dropped > 1e-9:
        log.warning("%.1f %% of a PSF fell outside the %d-px kernel", 100 * dropped, size)
    return (kernels / total[:, None, None]).astype(np.float32)


def _as_matrix(K: ArrayLike) -> FloatArray:
    K_ = np.asarray(K, dtype=np.float64)
    if K_.shape != (3, 3):
        raise InputError(f"K must be (3, 3), got {K_.shape}")
    return K_


def _as_rotations(R: ArrayLike, name: str) -> FloatArray:
    Rs = np.asarray(R, dtype=np.float64)
    if Rs.ndim != 3 or Rs.shape[1:] != (3, 3) or len(Rs) == 0:
        raise InputError(f"{name} must have shape (S, 3, 3) with S ≥ 1, got {Rs.shape}")
    return Rs


def _depths(depth_m: float | ArrayLike | None, n: int) -> FloatArray:
    if depth_m is None:
        raise InputError("translations_c0 needs depth_m (a scene depth, scalar or per pixel)")
    depth = np.broadcast_to(np.asarray(depth_m, dtype=np.float64), (n,))
    if not np.all(np.isfinite(depth)) or np.any(depth <= 0.0):
        raise InputError("depth_m must be finite and > 0")
    return depth


def _check_size(size: int) -> int:
    if int(size) != size or size < 1 or size % 2 == 0:
        raise InputError(f"kernel size must be a positive odd integer, got {size}")
    return int(size)


def _check_image_size(image_size: tuple[int, int]) -> tuple[int, int]:
    w, h = image_size
    if w < 1 or h < 1:
        raise InputError(f"image_size must be (width, height) ≥ 1, got {image_size}")
    return int(w), int(h)


def _check_grid(grid: tuple[int, int]) -> tuple[int, int]:
    gy, gx = grid
    if gy < 1 or gx < 1:
        raise InputError(f"grid must be (Gy, Gx) ≥ 1, got {grid}")
    return int(gy), int(gx)
