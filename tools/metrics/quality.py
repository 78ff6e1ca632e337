"""Reference-based image-quality metrics of the thesis (Table 3.1, Tables 5.3-5.5).

Conventions:

* **Scale.** Both images are converted to float64 in ``[0, 1]`` the same way before comparing:
  integer images are divided by their dtype's maximum (255 for ``uint8``), float images are
  taken as they are (expected in ``[0, 1]``), so a ``uint8`` sharp frame can be compared with a
  float deblurred one. ``data_range`` is in those units and defaults to 1 (``(2^n - 1)`` of
  eq. 3.2 after scaling). Float images in ``[0, 255]`` need ``data_range=255``.
* **Shapes.** ``reference`` and ``test`` must have the same shape, ``(H, W)`` or ``(H, W, C)``.
* **Order.** ``reference`` is the sharp image ``x`` of eqs 3.1-3.10, ``test`` the degraded or
  restored one ``x'``.

Metrics:

* :func:`mse` (eq. 3.1), :func:`psnr` (eq. 3.2, dB; ``inf`` for identical images),
  :func:`mae` (eq. 3.10), :func:`nrmse` (eq. 3.9, normalised by the reference's range).
* :func:`ncc` -- eq. 3.3 as printed, ``Σ x x' / Σ x x``: a gain ratio, 1 for identical images and
  above 1 when the test image is brighter, as in Table 3.1's values (1.05-1.09). ``zero_mean=True``
  gives the usual zero-mean normalised cross-correlation (Pearson's r, in ``[-1, 1]``).
* :func:`ssim` -- eq. 3.8 with an 11x11 Gaussian window (sigma 1.5, truncated at 3.5 sigma),
  ``K1 = 0.01, K2 = 0.03``, population (not sample) covariances, averaged over the image minus a
  5-pixel border: the same as ``skimage.metrics.structural_similarity(..., gaussian_weights=True,
  sigma=1.5, use_sample_covariance=False)`` (colour: mean over channels).
* :func:`sift_keypoint_count` -- Table 5.3: the number of OpenCV SIFT keypoints (default
  parameters, the "default values" of §5.3). A location with several dominant orientations
  gives one keypoint per orientation, as in Lowe's code that the thesis used;
  ``distinct_locations=True`` counts locations instead.
* :func:`sift_descriptor_distances` / :func:`sift_descriptor_error` -- Table 5.4. SIFT keypoints
  and descriptors on both images; each descriptor is scaled to unit L2 norm (as in Lowe's code,
  which the thesis used). A test keypoint matches a sharp keypoint with Lowe's ``match.m`` rule:
  the angle ``acos(d_test · d_sharp)`` to the nearest sharp descriptor is below ``ratio = 0.6``
  times the angle to the second nearest; optionally the two keypoints must also be within
  ``max_displacement`` pixels (the frames are registered); each sharp keypoint is used once
  (the closest test match wins). The error is the mean Euclidean distance between matched
  unit descriptors (in ``[0, sqrt(2)]``); NaN when nothing matches.
* :func:`cornerness` -- Table 5.5: the mean Harris response ``det M - 0.04 trace(M)^2``
  (``cv2.cornerHarris``, 3x3 window, 3x3 Sobel, on the ``[0, 1]`` grey image) at the pixels
  nearest to the ground-truth corners; corners outside the frame are ignored. Absolute values
  depend on the Harris implementation and are not comparable with the thesis's numbers (whose
  implementation is not given); compare methods against the sharp frame's score.
"""

from __future__ import annotations

import logging
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from lbds.schemas.errors import InputError
from lbds.tools.arrays import FloatArray, as_unit_float
from lbds.tools.metrics.detectors import harris_response

__all__ = [
    "SsimReference",
    "cornerness",
    "mae",
    "mse",
    "ncc",
    "nrmse",
    "psnr",
    "sift_descriptor_distances",
    "sift_descriptor_error",
    "sift_keypoint_count",
    "ssim",
]

log = logging.getLogger(__name__)


def _to_unit(image: npt.NDArray[Any], name: str) -> FloatArray:
    """A non-empty ``(H, W)`` or ``(H, W, C)`` image as float64 on the ``[0, 1]`` scale."""
    arr = np.asarray(image)
    if arr.ndim not in (2, 3) or arr.size == 0:
        raise InputError(f"{name} must be a non-empty (H, W) or (H, W, C) image, got {arr.shape}")
    return as_unit_float(arr, name, dtype=np.float64)


def _pair(reference: npt.NDArray[Any], test: npt.NDArray[Any]) -> tuple[FloatArray, FloatArray]:
    x = _to_unit(reference, "reference")
    y = _to_unit(test, "test")
    if x.shape != y.shape:
        raise InputError(f"reference {x.shape} and test {y.shape} differ in shape")
    return x, y


def _check_range(data_range: float) -> float:
    if not np.isfinite(data_range) or data_range <= 0:
        raise InputError(f"data_range must be finite and > 0, got {data_range}")
    return float(data_range)


def mse(reference: npt.NDArray[Any], test: npt.NDArray[Any]) -> float:
    """Mean squared error, eq. 3.1, on the ``[0, 1]`` scale."""
    x, y = _pair(reference, test)
    return float(np.mean((x - y) ** 2))


def mae(reference: npt.NDArray[Any], test: npt.NDArray[Any]) -> float:
    """Mean absolute error, eq. 3.10, on the ``[0, 1]`` scale."""
    x, y = _pair(reference, test)
    return float(np.mean(np.abs(x - y)))


def nrmse(reference: npt.NDArray[Any], test: npt.NDArray[Any]) -> float:
    """Root mean squared error over the reference's range ``x_max - x_min`` (eq. 3.9)."""
    x, y = _pair(reference, test)
    span = float(x.max() - x.min())
    if span == 0:
        raise InputError("reference is constant: NRMSE is undefined")
    return float(np.sqrt(np.mean((x - y) ** 2)) / span)


def psnr(reference: npt.NDArray[Any], test: npt.NDArray[Any], *, data_range: float = 1.0) -> float:
    """Peak signal-to-noise ratio in dB, eq. 3.2: ``10 log10(data_range^2 / MSE)``.

    Args:
        reference: sharp image ``(H, W)`` or ``(H, W, C)``.
        test: degraded or restored image of the same shape.
        data_range: peak value on the ``[0, 1]`` scale (module docstring).

    Returns:
        PSNR in dB; ``inf`` when the images are equal.
    """
    peak = _check_range(data_range)
    err = mse(reference, test)
    if err == 0:
        return float("inf")
    return float(10.0 * np.log10(peak**2 / err))


def ncc(reference: npt.NDArray[Any], test: npt.NDArray[Any], *, zero_mean: bool = False) -> float:
    """Normalised cross-correlation.

    Args:
        reference: sharp image ``x``.
        test: image ``x'`` of the same shape.
        zero_mean: False: eq. 3.3, ``Σ x x' / Σ x x`` (Table 3.1's NCC); True: the zero-mean
            normalised cross-correlation ``Σ (x - x̄)(x' - x̄') / sqrt(Σ (x - x̄)^2 Σ (x' - x̄')^2)``.

    Returns:
        The score (1 for identical images).
    """
    x, y = _pair(reference, test)
    if zero_mean:
        xc = x - x.mean()
        yc = y - y.mean()
        denom = float(np.sqrt(np.sum(xc * xc) * np.sum(yc * yc)))
        if denom == 0:
            raise InputError("an image is constant: zero-mean NCC is undefined")
        return float(np.sum(xc * yc) / denom)
    energy = float(np.sum(x * x))
    if energy == 0:
        raise InputError("reference is all zeros: NCC (eq. 3.3) is undefined")
    return float(np.sum(x * y) / energy)


class SsimReference:
    """The reference's half of :func:`ssim`, computed once to score many test images.

    The local means and variances of the reference do not depend on the test image; the
    benchmark scores every method's output against one sharp frame, so they are filtered once.
    Computed in float32 (the result agrees with the float64 formula to about 1e-5).

    Args:
        reference: sharp image ``(H, W)`` or ``(H, W, C)``; each side >= the window size.
        data_range, sigma, k1, k2: as :func:`ssim`.
    """

    def __init__(
        self,
        reference: npt.NDArray[Any],
        *,
        data_range: float = 1.0,
        sigma: float = 1.5,
        k1: float = 0.01,
        k2: float = 0.03,
    ) -> None:
        peak = _check_range(data_range)
        if not sigma > 0:
            raise InputError(f"sigma must be > 0, got {sigma}")
        x = _to_unit32(reference, "reference")
        self.radius = int(3.5 * sigma + 0.5)
        win = 2 * self.radius + 1
        if x.shape[0] < win or x.shape[1] < win:
            raise InputError(f"images of shape {x.shape} are smaller than the {win}x{win} window")
        kernel = cv2.getGaussianKernel(win, sigma, cv2.CV_64F)
        self.kernel = (kernel / kernel.sum()).astype(np.float32)
        self.c1 = np.float32((k1 * peak) ** 2)
        self.c2 = np.float32((k2 * peak) ** 2)
        self.shape = x.shape
        channels = [x] if x.ndim == 2 else [x[..., c] for c in range(x.shape[2])]
        self._x = [np.ascontiguousarray(c) for c in channels]
        self._ux = [self._filter(c) for c in self._x]
        self._vx = [self._filter(c * c) - u * u for c, u in zip(self._x, self._ux, strict=True)]

    def _filter(self, image: npt.NDArray[np.float32]) -> npt.NDArray[np.float32]:
        out = cv2.sepFilter2D(
            image, cv2.CV_32F, self.kernel, self.kernel, borderType=cv2.BORDER_REFLECT
        )
        return np.asarray(out, dtype=np.float32)

    def score(self, test: npt.NDArray[Any]) -> float:
        """Mean SSIM of ``test`` (same shape as the reference) against the reference."""
        y = _to_unit32(test, "test")
        if y.shape != self.shape:
            raise InputError(f"reference {self.shape} and test {y.shape} differ in shape")
        ys = [y] if y.ndim == 2 else [y[..., c] for c in range(y.shape[2])]
        r = self.radius
        values = []
        for x, ux, vx, yc in zip(self._x, self._ux, self._vx, ys, strict=True):
            yc = np.ascontiguousarray(yc)
            uy = self._filter(yc)
            vy = self._filter(yc * yc) - uy * uy
            vxy = self._filter(x * yc) - ux * uy
            num = (2 * ux * uy + self.c1) * (2 * vxy + self.c2)
            den = (ux * ux + uy * uy + self.c1) * (vx + vy + self.c2)
            s = num / den
            values.append(float(s[r : s.shape[0] - r, r : s.shape[1] - r].mean(dtype=np.float64)))
        return float(np.mean(values))


def _to_unit32(image: npt.NDArray[Any], name: str) -> npt.NDArray[np.float32]:
    """:func:`_to_unit` in float32 (integers scaled by the reciprocal of their maximum)."""
    arr = np.asarray(image)
    if arr.ndim not in (2, 3) or arr.size == 0:
        raise InputError(f"{name} must be a non-empty (H, W) or (H, W, C) image, got {arr.shape}")
    if np.issubdtype(arr.dtype, np.integer):
        return arr.astype(np.float32) * np.float32(1.0 / np.iinfo(arr.dtype).max)
    return np.asarray(as_unit_float(arr, name), dtype=np.float32)


def ssim(
    reference: npt.NDArray[Any],
    test: npt.NDArray[Any],
    *,
    data_range: float = 1.0,
    sigma: float = 1.5,
    k1: float = 0.01,
    k2: float = 0.03,
) -> float:
    """Mean structural similarity, eq. 3.8, with a Gaussian window (module docstring).

    Args:
        reference: sharp image ``(H, W)`` or ``(H, W, C)``; each side >= the window size (11).
        test: image of the same shape.
        data_range: dynamic range on the ``[0, 1]`` scale.
        sigma: Gaussian window's standard deviation; the window is
            ``2 * int(3.5 * sigma + 0.5) + 1`` pixels wide.
        k1, k2: the constants of ``C1 = (k1 L)^2`` and ``C2 = (k2 L)^2``.

    Returns:
        Mean SSIM in ``[-1, 1]`` (float32 arithmetic, see :class:`SsimReference`).
    """
    ref = SsimReference(reference, data_range=data_range, sigma=sigma, k1=k1, k2=k2)
    return ref.score(test)


# --------------------------------------------------------------------------------------------
# SIFT (Tables 5.3, 5.4)
# --------------------------------------------------------------------------------------------


def _uint8_grey(image: npt.NDArray[Any], name: str) -> npt.NDArray[np.uint8]:
    arr = np.asarray(image)
    if arr.ndim == 3 and arr.shape[2] == 3:
        unit = _to_unit(arr, name).astype(np.float32)
        arr = cv2.cvtColor(unit, cv2.COLOR_RGB2GRAY)
    elif arr.ndim != 2:
        raise InputError(f"{name} must be (H, W) or (H, W, 3), got shape {arr.shape}")
    if arr.dtype == np.uint8:
        return np.ascontiguousarray(arr)
    return np.rint(np.clip(_to_unit(arr, name), 0.0, 1.0) * 255.0).astype(np.uint8)


def _sift(
    image: npt.NDArray[Any], name: str, options: dict[str, Any]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """SIFT keypoint locations ``(K, 2)`` (x, y) and unit-norm descriptors ``(K, 128)``."""
    sift = cv2.SIFT.create(**options)
    kps, desc = sift.detectAndCompute(_uint8_grey(image, name), None)
    if desc is None or len(kps) == 0:
        return np.zeros((0, 2)), np.zeros((0, 128))
    pts = np.asarray(cv2.KeyPoint.convert(kps), dtype=np.float64).reshape(-1, 2)
    d = desc.astype(np.float64)
    norm = np.linalg.norm(d, axis=1, keepdims=True)
    d = d / np.where(norm > 0, norm, 1.0)
    return pts, d


def sift_keypoint_count(
    image: npt.NDArray[Any], *, distinct_locations: bool = False, **options: Any
) -> int:
    """Number of SIFT keypoints (Table 5.3).

    Args:
        image: ``(H, W)`` or ``(H, W, 3)`` image (converted to 8-bit grey).
        distinct_locations: count locations (to 1e-3 px) rather than keypoints, so that the
            extra orientations of one location are not counted again.
        **options: keyword arguments of ``cv2.SIFT.create`` (default: OpenCV's defaults).

    Returns:
        The count.
    """
    sift = cv2.SIFT.create(**options)
    kps = sift.detect(_uint8_grey(image, "image"), None)
    if not distinct_locations or len(kps) == 0:
        return len(kps)
    pts = np.asarray(cv2.KeyPoint.convert(kps), dtype=np.float64).reshape(-1, 2)
    return len(np.unique(np.round(pts * 1000.0).astype(np.int64), axis=0))


def sift_descriptor_distances(
    sharp: npt.NDArray[Any],
    test: npt.NDArray[Any],
    *,
    ratio: float = 0.6,
    max_displacement: float | None = None,
    **options: Any,
) -> npt.NDArray[np.float64]:
    """Descriptor distances of the SIFT keypoints matched between ``sharp`` and ``test``.

    Args:
        sharp: the sharp reference image.
        test: the blurred or deblurred image (registered with ``sharp``).
        ratio: Lowe's angle-ratio threshold (``match.m``'s ``distRatio``), in (0, 1].
        max_displacement: if given, matched keypoints must also be within this many pixels.
        **options: keyword arguments of ``cv2.SIFT.create``.

    Returns:
        ``(Q,)`` Euclidean distances between matched unit descriptors, one per matched sharp
        keypoint (module docstring).
    """
    if not 0 < ratio <= 1:
        raise InputError(f"ratio must be in (0, 1], got {ratio}")
    if max_displacement is not None and not max_displacement >= 0:
        raise InputError(f"max_displacement must be >= 0, got {max_displacement}")
    ps, ds = _sift(sharp, "sharp", options)
    pt, dt = _sift(test, "test", options)
    if len(ds) < 2 or len(dt) == 0:
        return np.zeros(0)
    cos = np.clip(dt @ ds.T, -1.0, 1.0)  # (Kt, Ks)
    angles = np.arccos(cos)
    if max_displacement is not None:
        d2 = ((pt[:, None, :] - ps[None, :, :]) ** 2).sum(axis=2)
        far = d2 > max_displacement**2
    else:
        far = None
    best2 = np.argpartition(angles, 1, axis=1)[:, :2]
    a = np.take_along_axis(angles, best2, axis=1)
    first = np.where(a[:, 0] <= a[:, 1], best2[:, 0], best2[:, 1])
    a_first = np.minimum(a[:, 0], a[:, 1])
    a_second = np.maximum(a[:, 0], a[:, 1])
    ok = a_first < ratio * a_second
    if far is not None:
        ok &= ~far[np.arange(len(first)), first]
    test_idx = np.flatnonzero(ok)
    sharp_idx = first[test_idx]
    dist = np.linalg.norm(dt[test_idx] - ds[sharp_idx], axis=1)
    # one match per sharp keypoint: keep the closest
    order = np.lexsort((dist, sharp_idx))
    keep = np.ones(len(order), dtype=bool)
    keep[1:] = sharp_idx[order][1:] != sharp_idx[order][:-1]
    return dist[order][keep]


def sift_descriptor_error(
    sharp: npt.NDArray[Any],
    test: npt.NDArray[Any],
    *,
    ratio: float = 0.6,
    max_displacement: float | None = None,
    **options: Any,
) -> float:
    """Mean descriptor error of matched SIFT keypoints (Table 5.4); NaN if nothing matches.

    See :func:`sift_descriptor_distances` for the arguments.
    """
    dist = sift_descriptor_distances(
        sharp, test, ratio=ratio, max_displacement=max_displacement, **options
    )
    if len(dist) == 0:
        log.debug("no SIFT matches between sharp and test")
        return float("nan")
    return float(dist.mean())


# --------------------------------------------------------------------------------------------
# cornerness (Table 5.5)
# --------------------------------------------------------------------------------------------


def cornerness(
    image: npt.NDArray[Any],
    corners: npt.NDArray[Any],
    *,
    block_size: int = 3,
    ksize: int = 3,
    k: float = 0.04,
) -> float:
    """Mean Harris response at the ground-truth corners (Table 5.5; module docstring).

    Args:
        image: ``(H, W)`` or ``(H, W, 3)`` image (``[0, 1]`` float or integer).
        corners: ``(M, 2)`` ground-truth ``(x, y)`` corners.
        block_size, ksize, k: Harris settings (``cv2.cornerHarris``).

    Returns:
        Mean response over the corners inside the frame.
    """
    pts = np.asarray(corners, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 2 or len(pts) == 0:
        raise InputError(f"corners must be a non-empty (M, 2) array, got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise InputError("corners contains NaN or infinite values")
    resp = harris_response(image, block_size=block_size, ksize=ksize, k=k)
    cols = np.rint(pts[:, 0]).astype(np.intp)
    rows = np.rint(pts[:, 1]).astype(np.intp)
    inside = (rows >= 0) & (rows < resp.shape[0]) & (cols >= 0) & (cols < resp.shape[1])
    if not np.any(inside):
        raise InputError("no corner lies inside the image")
    return float(resp[rows[inside], cols[inside]].mean())
