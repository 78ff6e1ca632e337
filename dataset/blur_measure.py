"""The standard-deviation based motion-blur measure of thesis §3.3 (reference based).

The thesis's method (§3.3, Fig. 3.6), implemented step by step:

1. The grey-level standard deviation of an image, eq. 3.17: ``σ = sqrt(1/N Σ (x_i - µ)²)``
   (the population form, over all N pixels) — :func:`image_std`.
2. In a window of n consecutive frames (n = 10 in the thesis) the *reference* is the frame with
   the highest σ, taken as the sharpest — :func:`select_reference`.
3. The reference is blurred with synthetic linear motion PSFs of known lengths, and a line is
   fitted to σ against blur length (the thesis finds σ linear in the blur, R² = 0.9957 on a
   checkerboard, Fig. 3.5) — :func:`std_blur_curve`, :func:`fit_blur_function`.
4. The line is inverted into the "motion blur function" from σ to blur length, and the blur of
   every frame of the window is that function of its σ — :func:`blur_estimate_px`,
   :func:`blur_estimates_sequence`.

The thesis reports a mean error of 1.2598 px and an error standard deviation of 2.9042 px on
the SensoRHex sequence (§3.3.1).

Choices where the thesis is silent or ambiguous (each one a keyword):

* ``lengths_px``: the synthetic blur lengths of the fit — not given; default 0…40 px in 2-px
  steps (the blur range of the SensoRHex frames, Table 4.3), and the estimate is only
  meaningful inside that range.
* ``angle_rad``: the direction of the synthetic blur. The thesis speaks of "the magnitude of the
  blur in both directions" without saying how a direction enters; σ is a single number, so the
  measure gives a magnitude only. Default 0 (horizontal, the rail's and the robot's dominant
  direction); :func:`blur_direction_rad` is an *extension* (not in the thesis) that estimates
  the direction from the reference and can feed ``angle_rad``.
* ``fit``: ``"linear"`` (the thesis: least-squares line, inverted) or ``"interpolate"`` (an
  extension: invert the measured σ(L) curve piecewise linearly, which removes the error of the
  linear assumption when σ(L) is curved, as it is for natural images).
* ``windowing``: ``"blocks"`` (the thesis "separates the operation time into frame window[s] of
  a given length", so consecutive non-overlapping windows each with one reference) or
  ``"sliding"`` (a window centred on each frame, clamped at the ends).
* The estimate is the blur *added to the reference*; the reference is assumed sharp, so a
  blurred reference biases every estimate of its window low by about its own blur. Negative
  estimates (a frame sharper than its reference) are clipped to 0 unless ``clip=False``.
* Synthetic blurs are applied with mirrored borders (``cv2.BORDER_REFLECT_101``) in float, and
  σ is taken over the whole image.
"""

import logging
from typing import Any, Literal, NamedTuple

import cv2
import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike, NDArray

from lbds.dataset.psf import blur_with, linear_psf
from lbds.schemas.arrays import FloatArray
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

Fit = Literal["linear", "interpolate"]
Windowing = Literal["blocks", "sliding"]

#: Default synthetic blur lengths of the σ(L) fit, pixels.
DEFAULT_LENGTHS_PX: FloatArray = np.arange(0.0, 41.0, 2.0)
#: The thesis's frame window (§3.3).
DEFAULT_WINDOW = 10
#: The thesis's reported accuracy on SensoRHex frames (§3.3.1), pixels.
THESIS_MEAN_ERROR_PX = 1.2598
THESIS_ERROR_STD_PX = 2.9042

__all__ = [
    "DEFAULT_LENGTHS_PX",
    "DEFAULT_WINDOW",
    "THESIS_ERROR_STD_PX",
    "THESIS_MEAN_ERROR_PX",
    "BlurFunction",
    "SequenceEstimate",
    "blur_direction_rad",
    "blur_estimate_px",
    "blur_estimates_sequence",
    "blur_image",
    "fit_blur_function",
    "grey_float",
    "image_std",
    "select_reference",
    "std_blur_curve",
]


class BlurFunction(NamedTuple):
    """The "motion blur function" of §3.3: σ → blur length, from one reference's σ(L) curve.

    Attributes:
        lengths_px: (M,) synthetic blur lengths.
        stds: (M,) σ of the reference blurred by each.
        slope: of the fitted line σ = slope · L + intercept (σ per pixel; negative).
        intercept: σ at L = 0 of the line.
        fit: "linear" (invert the line) or "interpolate" (invert the curve).
    """

    lengths_px: FloatArray
    stds: FloatArray
    slope: float
    intercept: float
    fit: Fit

    def __call__(self, std: float) -> float:
        """Blur length (px) whose synthetic blur of the reference has standard deviation std."""
        if self.fit == "linear":
            return (std - self.intercept) / self.slope
        # σ falls with L; np.interp needs increasing abscissae, so walk the curve backwards.
        order = np.argsort(self.stds, kind="stable")
        return float(np.interp(std, self.stds[order], self.lengths_px[order]))

    @property
    def r_squared(self) -> float:
        """R² of the line (the thesis's linearity criterion, 0.9957 on its checkerboard)."""
        residual = self.stds - (self.slope * self.lengths_px + self.intercept)
        total = np.square(self.stds - self.stds.mean()).sum()
        return float(1.0 - np.square(residual).sum() / total) if total > 0 else 1.0


class SequenceEstimate(NamedTuple):
    """Per-frame results of :func:`blur_estimates_sequence`.

    Attributes:
        blur_px: (N,) estimated blur lengths, pixels.
        reference_index: (N,) index of the reference frame each estimate is relative to.
        stds: (N,) σ of each frame (eq. 3.17).
    """

    blur_px: FloatArray
    reference_index: NDArray[np.intp]
    stds: FloatArray


def image_std(image: ArrayLike) -> float:
    """Grey-level standard deviation of an image, thesis eq. 3.17 (1/N, all pixels).

    Args:
        image: (H, W) grey image, uint8 or float (or (H, W, 3), converted to grey).
    """
    array = np.asarray(image)
    grey = array if array.ndim == 2 and array.dtype in (np.uint8, np.float64) else grey_float(array)
    _, std = cv2.meanStdDev(np.ascontiguousarray(grey))  # 1/N, float64 sums: eq. 3.17, 20× np.std
    return float(std[0, 0])


def blur_image(image: ArrayLike, length_px: float, *, angle_rad: float = 0.0) -> FloatArray:
    """The image blurred by a linear motion PSF (:func:`lbds.dataset.psf.linear_psf`).

    Args:
        image: (H, W) grey image.
        length_px: blur length, pixels (0: unchanged).
        angle_rad: blur direction from the x axis.

    Returns:
        (H, W) float64, mirrored borders.
    """
    grey = grey_float(image)
    if length_px == 0:
        return grey
    kernel = _trim_symmetric(linear_psf(length_px, angle_rad).astype(np.float64))
    return blur_with(grey, kernel)


def std_blur_curve(
    reference: ArrayLike,
    *,
    lengths_px: ArrayLike = DEFAULT_LENGTHS_PX,
    angle_rad: float = 0.0,
) -> tuple[FloatArray, FloatArray]:
    """σ of the reference blurred by synthetic linear PSFs of known lengths (§3.3, Fig. 3.5).

    Args:
        reference: (H, W) the sharp reference frame.
        lengths_px: (M,) blur lengths, M ≥ 2, ≥ 0.
        angle_rad: direction of the synthetic blur.

    Returns:
        ``lengths_px`` (M,) and ``stds`` (M,).
    """
    lengths = np.asarray(lengths_px, dtype=np.float64).ravel()
    if lengths.size < 2 or np.unique(lengths).size < 2 or np.any(lengths < 0):
        raise InputError("lengths_px needs at least two distinct lengths ≥ 0")
    grey = grey_float(reference).astype(
        np.float32
    )  # float32 filtering: half the time, same σ to 1e-6
    stds = np.empty(lengths.size)
    for i, length in enumerate(lengths):
        blurred: NDArray[Any] = grey
        if length > 0:
            kernel = _trim_symmetric(linear_psf(float(length), angle_rad))
            blurred = blur_with(grey, kernel, dtype=np.float32)
        stds[i] = float(cv2.meanStdDev(blurred)[1][0, 0])
    return lengths, stds


def fit_blur_function(
    lengths_px: ArrayLike, stds: ArrayLike, *, fit: Fit = "linear"
) -> BlurFunction:
    """Fit the line σ = a L + b and return its inverse, the motion blur function (§3.3).

    Args:
        lengths_px: (M,) synthetic blur lengths.
        stds: (M,) σ of the reference blurred by each.
        fit: "linear" (the thesis) or "interpolate" (extension; see the module docstring).

    Returns:
        The :class:`BlurFunction`.
    """
    lengths = np.asarray(lengths_px, dtype=np.float64).ravel()
    sigma = np.asarray(stds, dtype=np.float64).ravel()
    if lengths.shape != sigma.shape or lengths.size < 2:
        raise InputError("lengths_px and stds must be (M,) with M ≥ 2")
    if fit not in ("linear", "interpolate"):
        raise InputError(f"fit must be 'linear' or 'interpolate', got {fit!r}")
    slope, intercept = np.polyfit(lengths, sigma, 1)
    span = float(sigma.max() - sigma.min())
    if not slope < 0 or span <= 1e-6 * max(1.0, float(sigma.max())):
        raise InputError(
            "σ does not fall with blur on this reference (flat or textureless image?); "
            "the §3.3 measure needs texture"
        )
    function = BlurFunction(lengths, sigma, float(slope), float(intercept), fit)
    log.debug("σ(L) = %.4f L + %.3f, R² %.4f", slope, intercept, function.r_squared)
    return function


def blur_estimate_px(
    image: ArrayLike,
    *,
    reference: ArrayLike | None = None,
    blur_function: BlurFunction | None = None,
    lengths_px: ArrayLike = DEFAULT_LENGTHS_PX,
    angle_rad: float = 0.0,
    fit: Fit = "linear",
    clip: bool = True,
) -> float:
    """The §3.3 blur estimate of one frame against the sharp reference of its window.

    Args:
        image: (H, W) frame, uint8 or float.
        reference: (H, W) the window's sharpest frame (:func:`select_reference`); not needed
            when ``blur_function`` is given.
        blur_function: a function already fitted to the reference (reuse it across a window).
        lengths_px: synthetic blur lengths of the fit.
        angle_rad: synthetic blur direction.
        fit: "linear" (the thesis) or "interpolate".
        clip: clip negative estimates (frames sharper than the reference) to 0.

    Returns:
        Blur length in pixels, relative to the reference.
    """
    if blur_function is None:
        if reference is None:
            raise InputError("give the window's reference frame or a fitted blur_function")
        lengths, stds = std_blur_curve(reference, lengths_px=lengths_px, angle_rad=angle_rad)
        blur_function = fit_blur_function(lengths, stds, fit=fit)
    estimate = float(blur_function(image_std(image)))
    return max(0.0, estimate) if clip else estimate


def select_reference(frames: ArrayLike) -> int:
    """Index of the frame with the highest σ (eq. 3.17): the window's reference (§3.3).

    Args:
        frames: (n, H, W) frames of one window.
    """
    stack = np.asarray(frames)
    if stack.ndim not in (3, 4) or len(stack) == 0:
        raise InputError(f"frames must be (n, H, W[, 3]) with n ≥ 1, got {stack.shape}")
    return int(np.argmax([image_std(frame) for frame in stack]))


def blur_estimates_sequence(
    frames: ArrayLike,
    *,
    window: int = DEFAULT_WINDOW,
    windowing: Windowing = "blocks",
    lengths_px: ArrayLike = DEFAULT_LENGTHS_PX,
    angle_rad: float = 0.0,
    fit: Fit = "linear",
    clip: bool = True,
) -> SequenceEstimate:
    """The §3.3 measure over an image sequence (Fig. 3.6): reference per window, σ(L) fit,
    inverse, estimate per frame.

    Args:
        frames: (N, H, W) consecutive frames (uint8 or float; (N, H, W, 3) is made grey).
        window: frames per window (the thesis: 10).
        windowing: "blocks" (consecutive non-overlapping windows) or "sliding" (centred on
            each frame).
        lengths_px, angle_rad, fit, clip: as :func:`blur_estimate_px`.

    Returns:
        :class:`SequenceEstimate` with (N,) blur estimates, reference indices and σ.
    """
    stack = np.asarray(frames)
    if stack.ndim not in (3, 4) or len(stack) == 0:
        raise InputError(f"frames must be (N, H, W[, 3]) with N ≥ 1, got {stack.shape}")
    if window < 1:
        raise InputError(f"window must be ≥ 1, got {window}")
    if windowing not in ("blocks", "sliding"):
        raise InputError(f"windowing must be 'blocks' or 'sliding', got {windowing!r}")
    stds = np.array([image_std(frame) for frame in stack])
    references = reference_indices(stds, window, windowing)
    functions: dict[int, BlurFunction] = {}
    blur = np.empty(len(stack))
    for i, ref in enumerate(references):
        if ref not in functions:
            lengths, curve = std_blur_curve(stack[ref], lengths_px=lengths_px, angle_rad=angle_rad)
            functions[ref] = fit_blur_function(lengths, curve, fit=fit)
        estimate = float(functions[ref](stds[i]))
        blur[i] = max(0.0, estimate) if clip else estimate
    return SequenceEstimate(blur, references, stds)


def blur_direction_rad(image: ArrayLike, *, reference: ArrayLike | None) -> float:
    """Extension (not in the thesis): the direction of the blur of ``image`` w.r.t. ``reference``.

    Motion blur along a direction u removes the image's derivatives along u most, so the
    direction minimises the ratio of directional gradient energies ``uᵀ G_img u / uᵀ G_ref u``
    (G: the images' mean gradient structure tensors), the smallest generalised eigenvector.
    Needs frames of alike content, as the §3.3 measure itself does. Without a reference (a
    blind estimate) ``G_ref`` is the identity: the scene's sharp gradients are taken to have no
    preferred direction.

    Args:
        image: (H, W) blurred frame.
        reference: (H, W) sharp reference of the same scene, or None.

    Returns:
        Angle from the x axis towards +y in [0, π) (a blur direction has no sign).
    """
    tensor_image = _structure_tensor(grey_float(image))
    tensor_reference = np.eye(2) if reference is None else _structure_tensor(grey_float(reference))
    _, vectors = scipy.linalg.eigh(tensor_image, tensor_reference)
    u = vectors[:, 0]  # eigenvalues ascending: the most attenuated direction
    return float(np.arctan2(u[1], u[0]) % np.pi)


# --- internals -----------------------------------------------------------------------------------


def _trim_symmetric(kernel: NDArray[Any]) -> NDArray[Any]:
    """Drop all-zero rows and columns in equal numbers from opposite sides (centre kept).

    A linear PSF of angle 0 is one row of a square kernel: trimmed, filter2D filters with a
    1 × (L + 1) kernel directly instead of a DFT of the square one (10× faster, same result).
    """
    rows = np.flatnonzero(kernel.any(axis=1))
    cols = np.flatnonzero(kernel.any(axis=0))
    h, w = kernel.shape
    dr = min(int(rows[0]), h - 1 - int(rows[-1]))
    dc = min(int(cols[0]), w - 1 - int(cols[-1]))
    return kernel[dr : h - dr, dc : w - dc]


def grey_float(image: ArrayLike) -> FloatArray:
    """(H, W) float64 of an (H, W) or (H, W, 3) image (RGB by its luma weights)."""
    array = np.asarray(image)
    if array.ndim == 3 and array.shape[2] == 3:
        array = array.astype(np.float64) @ np.array([0.299, 0.587, 0.114])
    if array.ndim != 2 or array.size == 0:
        raise InputError(f"image must be (H, W) or (H, W, 3), got {np.shape(image)}")
    return np.ascontiguousarray(array, dtype=np.float64)


def _structure_tensor(grey: FloatArray) -> FloatArray:
    gradients = np.gradient(grey)
    inner = (slice(2, -2), slice(2, -2))  # away from the border's one-sided differences
    gy, gx = np.asarray(gradients[0])[inner], np.asarray(gradients[1])[inner]
    return np.array([[np.mean(gx * gx), np.mean(gx * gy)], [np.mean(gx * gy), np.mean(gy * gy)]])


def reference_indices(stds: FloatArray, window: int, windowing: Windowing) -> NDArray[np.intp]:
    """Index of each frame's reference: the highest σ in its window."""
    n = len(stds)
    references = np.empty(n, dtype=np.intp)
    if windowing == "blocks":
        for start in range(0, n, window):
            stop = min(n, start + window)
            references[start:stop] = start + int(np.argmax(stds[start:stop]))
        return references
    half = window // 2
    for i in range(n):
        start = int(np.clip(i - half, 0, max(0, n - window)))
        stop = min(n, start + window)
        references[i] = start + int(np.argmax(stds[start:stop]))
    return references
