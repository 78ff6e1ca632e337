"""Non-blind motion deblurring: Wiener, Richardson-Lucy, Krishnan-Fergus and multi-image.

Every function here takes the blurred frame(s) and the PSF(s) and returns the restored image;
there is no I/O. The methods are the ones compared in the thesis's chapter 5:

* :func:`wiener` -- eq. 1.2 with a constant noise-to-signal ratio.
* :func:`richardson_lucy` -- eq. 1.1, with precomputed real FFTs (``scipy.fft``, all cores).
* :func:`krishnan_fergus` -- Krishnan & Fergus (NIPS 2009), "Fast image deconvolution using
  hyper-Laplacian priors": half-quadratic splitting with the beta continuation.
* :func:`multi_image` -- the thesis's multi-image deblurring (§2.2, eqs 2.12-2.18) and a
  regularised (multi-frame Wiener) variant.
* :func:`spatially_varying` / :func:`spatially_varying_multi` -- the above applied on overlapping
  tiles, one kernel per tile, blended with a bilinear partition of unity.

Conventions shared by all functions:

* **Images.** ``(H, W)`` grey or ``(H, W, C)`` (each channel is deblurred independently).
  ``float32`` and ``float64`` inputs keep their dtype and are processed in that precision
  (``float32`` is computed with ``complex64`` FFTs). Integer and boolean inputs are converted to
  ``float32`` in ``[0, 1]`` (divided by the dtype's maximum, e.g. 255 for ``uint8``); ``float16``
  becomes ``float32``. Float images are expected in ``[0, 1]`` (the default regularisation weights
  assume it). Results are not clipped: ringing may leave values slightly outside ``[0, 1]``.
* **PSFs.** ``(kh, kw)`` arrays, non-negative (eq. 2.5); each is normalised to sum to 1 (eq. 2.7).
  The kernel centre is the pixel ``(kh // 2, kw // 2)`` (MATLAB ``psf2otf`` convention); for odd
  sizes that is the middle pixel. The PSF is zero-padded to the FFT size and circularly shifted so
  that this centre lands at ``(0, 0)``, so the result is not translated.
* **Blur model.** ``g = h ⊗ f + n`` (eq. 2.4), a true convolution.
* **Boundaries** (``boundary=``). FFT deconvolution assumes a periodic image; the frame's borders
  are not periodic and the mismatch rings across the whole frame. ``"pad"`` (default) pads every
  axis along which the PSF's support extends by twice the support's size (then up to a fast
  FFT length; :func:`krishnan_fergus` pads both axes by at least 16 px because its gradient prior
  couples both; :func:`richardson_lucy` pads by one support size, which saves FFT work and
  restored as well in tests with 15-50 px blur, while Krishnan-Fergus lost up to 4 dB with it
  on tiles whose far side did not fit the PSF) with a *symmetric reflection cross-faded by a
  raised cosine* from the bottom/right edge into the top/left edge, so the padded frame is
  periodic and continuous; the padding is cropped off afterwards. ``"periodic"`` uses the frame
  as it is (exact when the blur really was circular, e.g. synthetic data and tests).
* **Speed.** ``scipy.fft`` on all cores in the input's precision; the PSF's transform is computed
  once per call. PSFs are cropped to their support first (keeping their centre), so a horizontal
  line PSF costs no vertical padding, and :func:`richardson_lucy` then uses row-wise 1-D FFTs.
"""

from __future__ import annotations

import functools
import logging
import math
import os
from collections import OrderedDict
from collections.abc import Callable, Sequence
from typing import Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt
import scipy.fft as sfft

from lbds.schemas.errors import InputError

__all__ = [
    "blur",
    "clear_filter_cache",
    "krishnan_fergus",
    "linear_psf",
    "multi_image",
    "psf_to_otf",
    "richardson_lucy",
    "spatially_varying",
    "spatially_varying_multi",
    "wiener",
]

logger = logging.getLogger(__name__)

FloatArray = npt.NDArray[np.floating[Any]]
Boundary = Literal["pad", "periodic"]
DeblurFn = Callable[..., FloatArray]

_WORKERS = -1  # scipy.fft: use all cores


# --------------------------------------------------------------------------------------------
# input handling
# --------------------------------------------------------------------------------------------


def _as_float_image(image: npt.NDArray[Any], name: str = "blurred") -> FloatArray:
    """Return ``image`` as float32/float64 following the module's dtype rules."""
    arr = np.asarray(image)
    if arr.ndim not in (2, 3):
        raise InputError(f"{name} must be (H, W) or (H, W, C), got shape {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise InputError(f"{name} must not be empty, got shape {arr.shape}")
    if arr.dtype == np.float32 or arr.dtype == np.float64:
        out = arr
    elif arr.dtype == np.bool_:
        out = arr.astype(np.float32)
    elif np.issubdtype(arr.dtype, np.integer):
        out = arr.astype(np.float32) / np.float32(np.iinfo(arr.dtype).max)
    elif np.issubdtype(arr.dtype, np.floating):
        out = arr.astype(np.float32)
    else:
        raise InputError(f"{name} has unsupported dtype {arr.dtype}")
    if not np.all(np.isfinite(out)):
        raise InputError(f"{name} contains NaN or infinite values")
    return out


def _check_psf(psf: npt.NDArray[Any], dtype: npt.DTypeLike, name: str = "psf") -> FloatArray:
    """Validate a PSF (2-D, finite, non-negative, positive sum) and normalise it to sum 1."""
    k = np.asarray(psf, dtype=np.float64)
    if k.ndim != 2 or k.size == 0:
        raise InputError(f"{name} must be a non-empty (kh, kw) array, got shape {k.shape}")
    if not np.all(np.isfinite(k)):
        raise InputError(f"{name} contains NaN or infinite values")
    peak = float(np.max(np.abs(k)))
    if peak == 0.0:
        raise InputError(f"{name} is all zeros")
    if float(k.min()) < -1e-6 * peak:
        raise InputError(f"{name} has negative values (min {k.min():.3g}); a PSF is >= 0")
    k = np.clip(k, 0.0, None)
    return (k / k.sum()).astype(dtype)


class _Psf(NamedTuple):
    """A validated PSF cropped to its support: ``values`` with the centre pixel ``center``."""

    values: FloatArray
    center: tuple[int, int]

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.values.shape[0]), int(self.values.shape[1]))


def _prepare_psf(psf: npt.NDArray[Any], dtype: npt.DTypeLike, name: str = "psf") -> _Psf:
    """Validate and normalise a PSF, then crop its all-zero border rows and columns.

    The centre ``(kh // 2, kw // 2)`` of the kernel as given is kept (the crop is extended to
    contain it), so cropping changes neither the blur nor its alignment, only the FFT padding
    (a horizontal line PSF in a square kernel becomes a single row).
    """
    k = _check_psf(psf, dtype, name)
    cy, cx = k.shape[0] // 2, k.shape[1] // 2
    rows = np.flatnonzero(k.any(axis=1))
    cols = np.flatnonzero(k.any(axis=0))
    r0, r1 = min(int(rows[0]), cy), max(int(rows[-1]), cy) + 1
    c0, c1 = min(int(cols[0]), cx), max(int(cols[-1]), cx) + 1
    return _Psf(np.ascontiguousarray(k[r0:r1, c0:c1]), (cy - r0, cx - c0))


def _per_channel(fn: Callable[[FloatArray], FloatArray], image: FloatArray) -> FloatArray:
    if image.ndim == 2:
        return fn(image)
    return np.stack([fn(image[..., c]) for c in range(image.shape[2])], axis=-1)


def _per_channel_frames(
    fn: Callable[[list[FloatArray]], FloatArray], frames: Sequence[FloatArray]
) -> FloatArray:
    """:func:`_per_channel` for ``n`` frames of one shape: ``fn`` gets one channel of each."""
    if frames[0].ndim == 2:
        return fn(list(frames))
    channels = range(frames[0].shape[2])
    return np.stack([fn([f[..., c] for f in frames]) for c in channels], axis=-1)


# --------------------------------------------------------------------------------------------
# FFT plumbing
# --------------------------------------------------------------------------------------------


class _RFFT2:
    """Real 2-D FFTs of one shape with preallocated output buffers.

    The iterative methods run hundreds of transforms of one size; ``scipy.fft`` allocates a new
    multi-megabyte output each time, and with glibc's default heap trimming every such
    allocation page-faults fresh memory, which costs about as much as the transform itself.
    When scipy's pocketfft bindings accept an ``out`` buffer (checked once at import against
    ``scipy.fft``) the transforms write into reused buffers; otherwise this falls back to
    ``scipy.fft.rfft2`` / ``irfft2``. Both use all cores (``workers=-1``).
    """

    def __init__(
        self,
        shape: tuple[int, int],
        dtype: npt.DTypeLike,
        *,
        rows_only: bool = False,
        normalise: bool = True,
    ) -> None:
        self.shape = shape
        self.rows_only = rows_only
        self.normalise = normalise
        self.dtype = np.dtype(dtype)
        cdtype = np.complex64 if self.dtype == np.float32 else np.complex128
        self.spec: npt.NDArray[Any] = np.empty((shape[0], shape[1] // 2 + 1), dtype=cdtype)
        self.real: npt.NDArray[Any] = np.empty(shape, dtype=self.dtype)
        self.size = shape[1] if rows_only else shape[0] * shape[1]
        self.scale = 1.0 / self.size  # a Python float keeps the buffer's precision

    def forward(self, x: FloatArray) -> npt.NDArray[np.complexfloating[Any, Any]]:
        """``rfft2(x)`` (``rfft`` of each row if ``rows_only``) into the shared spectrum buffer.

        The buffer is overwritten by the next call.
        """
        if _POCKETFFT is None:
            if self.rows_only:
                self.spec = sfft.rfft(x, axis=1, workers=_WORKERS)
            else:
                self.spec = sfft.rfft2(x, workers=_WORKERS)
            return self.spec
        _POCKETFFT.r2c(x, (1,) if self.rows_only else (0, 1), True, 0, self.spec, _NTHREADS)
        return self.spec

    def inverse(self, spec: npt.NDArray[np.complexfloating[Any, Any]]) -> FloatArray:
        """The inverse of :meth:`forward` into the shared real buffer; ``spec`` is destroyed.

        Without ``normalise`` the result is ``self.size`` times the inverse transform (the
        caller folds ``1 / size`` into a spectrum it multiplies anyway). The buffer is
        overwritten by the next call.
        """
        norm = "backward" if self.normalise else "forward"
        if _POCKETFFT is None:
            if self.rows_only:
                self.real = sfft.irfft(
                    spec, n=self.shape[1], axis=1, norm=norm, workers=_WORKERS, overwrite_x=True
                )
            else:
                self.real = sfft.irfft2(
                    spec, s=self.shape, norm=norm, workers=_WORKERS, overwrite_x=True
                )
            return self.real
        if not self.rows_only:
            _POCKETFFT.c2c(spec, (0,), False, 0, spec, _NTHREADS)
        _POCKETFFT.c2r(spec, (1,), self.shape[1], False, 0, self.real, _NTHREADS)
        if self.normalise:
            self.real *= self.scale
        return self.real


def _load_pocketfft() -> Any:
    """scipy's private pocketfft module if its ``out=`` API behaves as expected, else None."""
    try:
        from scipy.fft._pocketfft import pypocketfft

        rng = np.random.default_rng(0)
        for shape in ((6, 8), (5, 7)):
            for dtype in (np.float32, np.float64):
                x = rng.random(shape).astype(dtype)
                spec = np.empty((shape[0], shape[1] // 2 + 1), np.result_type(dtype, 1j))
                pypocketfft.r2c(x, (0, 1), True, 0, spec, 1)
                if not np.allclose(spec, sfft.rfft2(x), atol=1e-4):
                    return None
                ref = sfft.irfft2(spec, s=shape)
                out = np.empty(shape, dtype)
                pypocketfft.c2c(spec, (0,), False, 0, spec, 1)
                pypocketfft.c2r(spec, (1,), shape[1], False, 0, out, 1)
                if not np.allclose(out / (shape[0] * shape[1]), ref, atol=1e-4):
                    return None
        return pypocketfft
    except Exception:  # private API changed: fall back to scipy.fft
        return None


_POCKETFFT = _load_pocketfft()
_NTHREADS = os.cpu_count() or 1


def _fft_shape(
    image_shape: tuple[int, int],
    kernel_shape: tuple[int, int],
    boundary: Boundary,
    *,
    min_pad: int = 0,
    pad_factor: int = 2,
) -> tuple[int, int]:
    """FFT grid: the image, plus (``"pad"``) ``pad_factor`` kernel sizes on every axis it blurs."""
    if boundary not in ("pad", "periodic"):
        raise InputError(f"boundary must be 'pad' or 'periodic', got {boundary!r}")
    if boundary == "periodic":
        if kernel_shape[0] > image_shape[0] or kernel_shape[1] > image_shape[1]:
            raise InputError(f"psf support {kernel_shape} is larger than the image {image_shape}")
        return image_shape
    out = []
    for n, k in zip(image_shape, kernel_shape, strict=True):
        pad = max(pad_factor * k if k > 1 else 0, min_pad)
        out.append(n if pad == 0 else sfft.next_fast_len(n + pad, real=True))
    return (out[0], out[1])


def _pad_axis_periodic(image: FloatArray, target: int, axis: int) -> FloatArray:
    """Extend ``image`` along ``axis`` to ``target`` samples, periodic and continuous.

    The appended samples cross-fade (raised cosine) from the symmetric reflection of the last
    samples into the symmetric reflection of the first ones, so that index ``target - 1`` joins
    index ``0`` smoothly when the result is seen as periodic.
    """
    n = image.shape[axis]
    p = target - n
    if p <= 0:
        return image
    t = np.arange(p)
    end_idx = np.clip(n - 1 - t, 0, n - 1)
    start_idx = np.clip(p - 1 - t, 0, n - 1)
    m = (0.5 - 0.5 * np.cos(np.pi * (t + 0.5) / p)).astype(image.dtype)
    shape = [1, 1]
    shape[axis] = p
    m = m.reshape(shape)
    fill = (1 - m) * np.take(image, end_idx, axis=axis) + m * np.take(image, start_idx, axis=axis)
    return np.concatenate([image, fill], axis=axis)


def _pad_image(image: FloatArray, shape: tuple[int, int]) -> FloatArray:
    """Pad a 2-D image to ``shape`` (image at the top-left corner), periodic and smooth."""
    out = _pad_axis_periodic(image, shape[0], 0)
    return np.ascontiguousarray(_pad_axis_periodic(out, shape[1], 1))


def psf_to_otf(
    psf: npt.NDArray[Any],
    shape: tuple[int, int],
    *,
    center: tuple[int, int] | None = None,
    real: bool = True,
) -> npt.NDArray[np.complexfloating[Any, Any]]:
    """Optical transfer function of a PSF on an FFT grid (MATLAB ``psf2otf``).

    Args:
        psf: ``(kh, kw)`` kernel, used as given (not normalised here).
        shape: ``(Ny, Nx)`` FFT grid, at least the kernel's size.
        center: the kernel's centre pixel; default ``(kh // 2, kw // 2)``.
        real: return the half spectrum of ``rfft2`` (``(Ny, Nx // 2 + 1)``) if True, else the
            full ``fft2`` spectrum ``(Ny, Nx)``.

    Returns:
        The transform of the zero-padded kernel circularly shifted so that its centre pixel
        sits at ``(0, 0)``; complex64 for float32 kernels, else complex128.
    """
    k = np.asarray(psf)
    if k.ndim != 2:
        raise InputError(f"psf must be (kh, kw), got shape {k.shape}")
    kh, kw = k.shape
    if kh > shape[0] or kw > shape[1]:
        raise InputError(f"psf of shape {k.shape} is larger than the FFT grid {shape}")
    cy, cx = (kh // 2, kw // 2) if center is None else center
    padded = np.zeros(shape, dtype=k.dtype if k.dtype == np.float32 else np.float64)
    padded[:kh, :kw] = k
    padded = np.roll(padded, (-cy, -cx), axis=(0, 1))
    if real:
        return sfft.rfft2(padded, workers=_WORKERS)
    return sfft.fft2(padded, workers=_WORKERS)


def _crop(x: FloatArray, shape: tuple[int, ...], dtype: npt.DTypeLike) -> FloatArray:
    return np.ascontiguousarray(x[: shape[0], : shape[1]], dtype=dtype)


#: Filters (transfer functions and what is derived from them) of the last few PSFs and FFT
#: grids: a sequence deblurred frame by frame with one kernel computes them once.
_FILTER_CACHE: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
_FILTER_CACHE_SIZE = 8


def _memo(key: tuple[Any, ...], make: Callable[[], Any]) -> Any:
    """``make()``, remembered under ``key`` in a small LRU cache (results are read-only)."""
    hit = _FILTER_CACHE.get(key)
    if hit is not None:
        _FILTER_CACHE.move_to_end(key)
        return hit
    value = make()
    _FILTER_CACHE[key] = value
    while len(_FILTER_CACHE) > _FILTER_CACHE_SIZE:
        _FILTER_CACHE.popitem(last=False)
    return value


def clear_filter_cache() -> None:
    """Forget the cached filters (e.g. to time the first call on a new PSF)."""
    _FILTER_CACHE.clear()


def _psf_key(k: _Psf) -> tuple[Any, ...]:
    return (k.values.dtype.str, k.values.shape, k.center, k.values.tobytes())


def _otf(k: _Psf, shape: tuple[int, int]) -> npt.NDArray[np.complexfloating[Any, Any]]:
    """:func:`psf_to_otf` (half spectrum) of a prepared PSF; a few-row kernel without a 2-D FFT.

    For ``kh`` rows the transform is ``Σ_y exp(-2πi u (y - cy) / Ny) R_y(v)`` with ``R_y`` the
    1-D real FFT of row ``y`` shifted by ``cx``: ``kh`` row FFTs and a ``(Ny, kh)`` product,
    cheaper than a full-grid FFT for ``kh <= 8`` (a horizontal line PSF has ``kh = 1``).
    """
    kh, kw = k.shape
    if kh > 8 or kh > shape[0] or kw > shape[1]:
        return psf_to_otf(k.values, shape, center=k.center)
    cy, cx = k.center
    rows = np.zeros((kh, shape[1]), dtype=k.values.dtype)
    rows[:, :kw] = k.values
    rows = np.roll(rows, -cx, axis=1)
    spectra = sfft.rfft(rows, axis=1)
    u = np.fft.fftfreq(shape[0])[:, None]
    phase = np.exp(-2j * np.pi * u * (np.arange(kh)[None, :] - cy))
    out = phase.astype(spectra.dtype) @ spectra
    return np.ascontiguousarray(out)


# --------------------------------------------------------------------------------------------
# PSF helper and forward model
# --------------------------------------------------------------------------------------------


def linear_psf(
    length_px: float, angle_rad: float, *, size: int | None = None, oversample: int = 16
) -> npt.NDArray[np.float64]:
    """Anti-aliased linear (box) motion-blur PSF.

    The segment of length ``length_px`` is centred on the kernel's centre pixel and sampled at
    ``ceil(length_px * oversample)`` evenly spaced points, each splatted onto its four
    neighbouring pixels with bilinear weights. The result is the continuous box of width
    ``length_px`` (the thesis's linear PSF, §2.2.1) convolved with a one-pixel triangle, so its
    spectrum keeps the box's zeros at ``n / length_px`` cycles per pixel.

    Args:
        length_px: blur extent in pixels (>= 0; 0 gives the identity kernel).
        angle_rad: direction, counter-clockwise from the +x axis as the image is displayed
            (rows grow downward, like MATLAB ``fspecial('motion')``).
        size: odd-or-even side ``k`` of the square kernel; default the smallest odd size that
            holds the segment. Too small a size raises :class:`~lbds.schemas.errors.InputError`.
        oversample: samples per pixel of length.

    Returns:
        ``(k, k)`` float64 kernel, >= 0, summing to 1, centre at ``(k // 2, k // 2)``.
    """
    if not math.isfinite(length_px) or length_px < 0:
        raise InputError(f"length_px must be finite and >= 0, got {length_px}")
    if not math.isfinite(angle_rad):
        raise InputError(f"angle_rad must be finite, got {angle_rad}")
    if oversample < 1:
        raise InputError(f"oversample must be >= 1, got {oversample}")
    dx, dy = math.cos(angle_rad), -math.sin(angle_rad)
    extent = 0.5 * length_px * max(abs(dx), abs(dy))
    half = max(0, math.ceil(extent - 1e-9))
    needed = 2 * half + 1
    k = needed if size is None else int(size)
    if k < 1:
        raise InputError(f"size must be >= 1, got {size}")
    c = k // 2
    n = max(1, math.ceil(length_px * oversample))
    t = ((np.arange(n) + 0.5) / n - 0.5) * length_px
    x = c + t * dx
    y = c + t * dy
    x0 = np.floor(x).astype(np.int64)
    y0 = np.floor(y).astype(np.int64)
    fx = x - x0
    fy = y - y0
    kernel = np.zeros((k, k), dtype=np.float64)
    for oy, ox, wgt in (
        (0, 0, (1 - fy) * (1 - fx)),
        (0, 1, (1 - fy) * fx),
        (1, 0, fy * (1 - fx)),
        (1, 1, fy * fx),
    ):
        yy, xx = y0 + oy, x0 + ox
        inside = (yy >= 0) & (yy < k) & (xx >= 0) & (xx < k)
        if np.any(~inside & (wgt > 1e-12)):
            raise InputError(f"size={size} is too small for a {length_px} px line (need {needed})")
        np.add.at(kernel, (yy[inside], xx[inside]), wgt[inside])
    kernel = np.clip(kernel, 0.0, None)
    return kernel / kernel.sum()


def blur(
    sharp: npt.NDArray[Any],
    psf: npt.NDArray[Any],
    *,
    boundary: Literal["symmetric", "periodic"] = "symmetric",
) -> FloatArray:
    """Forward model ``g = h ⊗ f`` (eq. 2.4 without noise), by FFT.

    Args:
        sharp: ``(H, W)`` or ``(H, W, C)`` image (dtype rules of the module).
        psf: ``(kh, kw)`` kernel (normalised to sum 1), centre ``(kh // 2, kw // 2)``.
        boundary: ``"symmetric"`` extends the scene by mirror reflection (a linear convolution of
            the reflected scene, cropped); ``"periodic"`` is the circular convolution.

    Returns:
        Blurred image, same shape, float dtype as the input's float conversion.
    """
    img = _as_float_image(sharp, "sharp")
    k = _check_psf(psf, img.dtype)
    kh, kw = k.shape

    def one(ch: FloatArray) -> FloatArray:
        if boundary == "periodic":
            if kh > ch.shape[0] or kw > ch.shape[1]:
                raise InputError(f"psf {k.shape} larger than image {ch.shape}")
            otf = psf_to_otf(k, ch.shape)
            return sfft.irfft2(
                sfft.rfft2(ch, workers=_WORKERS) * otf, s=ch.shape, workers=_WORKERS
            ).astype(ch.dtype)
        if boundary != "symmetric":
            raise InputError(f"boundary must be 'symmetric' or 'periodic', got {boundary!r}")
        py, px = kh, kw
        padded = np.pad(ch, ((py, py), (px, px)), mode="symmetric")
        shape = (
            sfft.next_fast_len(padded.shape[0] + kh, real=True),
            sfft.next_fast_len(padded.shape[1] + kw, real=True),
        )
        otf = psf_to_otf(k, shape)
        full = sfft.irfft2(
            sfft.rfft2(padded, s=shape, workers=_WORKERS) * otf, s=shape, workers=_WORKERS
        )
        return np.ascontiguousarray(
            full[py : py + ch.shape[0], px : px + ch.shape[1]], dtype=ch.dtype
        )

    return _per_channel(one, img)


# --------------------------------------------------------------------------------------------
# Wiener (eq. 1.2)
# --------------------------------------------------------------------------------------------


def wiener(
    blurred: npt.NDArray[Any], psf: npt.NDArray[Any], *, nsr: float, boundary: Boundary = "pad"
) -> FloatArray:
    """Wiener deconvolution, eq. 1.2 with a constant noise-to-signal power ratio.

    ``F = conj(H) G / (|H|^2 + nsr)`` where ``nsr = N / S`` of eq. 1.2. ``nsr = 0`` is the plain
    inverse filter (eq. 2.9), with frequencies where ``H = 0`` set to 0.

    Args:
        blurred: ``(H, W)`` or ``(H, W, C)`` blurred image.
        psf: ``(kh, kw)`` PSF.
        nsr: noise-to-signal power ratio, >= 0 (typically 1e-3 ... 1e-2 for 8-bit frames).
        boundary: ``"pad"`` or ``"periodic"`` (module docstring).

    Returns:
        Restored image, same shape and float dtype as ``blurred`` after conversion.
    """
    if not math.isfinite(nsr) or nsr < 0:
        raise InputError(f"nsr must be finite and >= 0, got {nsr}")
    img = _as_float_image(blurred)
    k = _prepare_psf(psf, img.dtype)
    shape = _fft_shape(img.shape[:2], k.shape, boundary)

    def make() -> npt.NDArray[np.complexfloating[Any, Any]]:
        otf = _otf(k, shape)
        power = (otf.real**2 + otf.imag**2).astype(img.dtype)
        denom = power + img.dtype.type(nsr)
        with np.errstate(divide="ignore", invalid="ignore"):
            out = np.where(denom > 0, np.conj(otf) / denom, 0).astype(otf.dtype)
        out.setflags(write=False)
        return out

    filt = _memo(("wiener", _psf_key(k), shape, float(nsr)), make)

    def one(ch: FloatArray) -> FloatArray:
        g = sfft.rfft2(_pad_image(ch, shape), workers=_WORKERS)
        g *= filt
        out = sfft.irfft2(g, s=shape, workers=_WORKERS, overwrite_x=True)
        return _crop(out, ch.shape, ch.dtype)

    return _per_channel(one, img)


# --------------------------------------------------------------------------------------------
# Richardson-Lucy (eq. 1.1)
# --------------------------------------------------------------------------------------------


def richardson_lucy(
    blurred: npt.NDArray[Any],
    psf: npt.NDArray[Any],
    *,
    iterations: int = 30,
    eps: float = 1e-7,
    boundary: Boundary = "pad",
) -> FloatArray:
    """Richardson-Lucy deconvolution, eq. 1.1.

    ``f <- f · (h* ⋆ (g / (h ⊗ f)))`` where ``h*`` is the flipped PSF (correlation), computed
    with the PSF's real FFT precomputed once: four real FFTs of the padded frame per iteration,
    into reused buffers. A PSF whose support is a single row (column), e.g. the rail's
    horizontal blur, is applied with 1-D FFTs along rows (columns) only. The estimate starts
    from the blurred frame (clamped to >= 0) and stays >= 0.

    Args:
        blurred: ``(H, W)`` or ``(H, W, C)`` blurred image, >= 0.
        psf: ``(kh, kw)`` PSF.
        iterations: number of multiplicative updates (>= 0).
        eps: lower bound of the re-blurred estimate in the ratio ``g / (h ⊗ f)``.
        boundary: ``"pad"`` or ``"periodic"`` (module docstring).

    Returns:
        Restored image, same shape and float dtype as ``blurred`` after conversion.
    """
    if iterations < 0:
        raise InputError(f"iterations must be >= 0, got {iterations}")
    if not eps > 0:
        raise InputError(f"eps must be > 0, got {eps}")
    img = _as_float_image(blurred)
    k = _prepare_psf(psf, img.dtype)
    return _per_channel(
        lambda ch: _richardson_lucy_frames(
            [ch], [k], iterations=iterations, eps=eps, boundary=boundary
        ),
        img,
    )


def _richardson_lucy_frames(
    frames: Sequence[FloatArray],
    kernels: Sequence[_Psf],
    *,
    iterations: int,
    eps: float,
    boundary: Boundary,
) -> FloatArray:
    """Richardson-Lucy from ``n`` registered single-channel frames ``(H, W)`` of one scene.

    ``f <- f · (1/n) Σ_i h_i* ⋆ (g_i / (h_i ⊗ f))``, the multiplicative update of the Poisson
    likelihood of all frames (one frame: eq. 1.1), starting from the frames' mean. When every
    PSF is a single row (column) the transforms run along rows (columns) only.
    """
    dtype = frames[0].dtype
    transpose = all(k.shape[1] == 1 for k in kernels) and any(k.shape[0] > 1 for k in kernels)
    if transpose:  # vertical PSFs: run the row-wise path on the transposed frames
        kernels = [
            _Psf(np.ascontiguousarray(k.values.T), (k.center[1], k.center[0])) for k in kernels
        ]
        frames = [np.ascontiguousarray(f.T) for f in frames]
    rows_only = all(k.shape[0] == 1 for k in kernels)
    kmax = (max(k.shape[0] for k in kernels), max(k.shape[1] for k in kernels))
    shape = _fft_shape(frames[0].shape, kmax, boundary, pad_factor=1)
    otf_shape = (1, shape[1]) if rows_only else shape
    # fold the inverse FFT's 1 / N (and the mean over the frames) into the transfer functions
    scale = 1.0 / (shape[1] if rows_only else shape[0] * shape[1])
    otfs = [psf_to_otf(k.values, otf_shape, center=k.center) * scale for k in kernels]
    otf_conjs = [np.conj(otf) / len(kernels) for otf in otfs]
    floor = dtype.type(eps)
    gs = [np.maximum(_pad_image(f, shape), 0) for f in frames]
    f: FloatArray = np.array(gs[0] if len(gs) == 1 else np.mean(gs, axis=0, dtype=dtype))
    fft = _RFFT2(shape, dtype, rows_only=rows_only, normalise=False)
    if len(gs) == 1:  # four transforms per iteration, all into the reused buffers
        (g,), (otf,), (otf_conj,) = gs, otfs, otf_conjs
        for _ in range(iterations):
            spec = fft.forward(f)
            spec *= otf
            reblur = fft.inverse(spec)
            np.maximum(reblur, floor, out=reblur)
            np.divide(g, reblur, out=reblur)
            spec = fft.forward(reblur)
            spec *= otf_conj
            f *= fft.inverse(spec)
            np.maximum(f, 0, out=f)
    else:  # 2n + 2 transforms: the corrections are summed as spectra, one inverse
        for _ in range(iterations):
            spec_f = fft.forward(f).copy()
            correction = np.zeros_like(spec_f)
            for g, otf, otf_conj in zip(gs, otfs, otf_conjs, strict=True):
                reblur = fft.inverse(spec_f * otf)
                np.maximum(reblur, floor, out=reblur)
                np.divide(g, reblur, out=reblur)
                spec = fft.forward(reblur)
                spec *= otf_conj
                correction += spec
            f *= fft.inverse(correction)
            np.maximum(f, 0, out=f)
    out = _crop(f, frames[0].shape, dtype)
    return np.ascontiguousarray(out.T) if transpose else out


# --------------------------------------------------------------------------------------------
# Krishnan & Fergus 2009
# --------------------------------------------------------------------------------------------


def _hyper_laplacian_shrinkage(
    v: npt.NDArray[np.float64], alpha: float, beta: float, iterations: int = 60
) -> npt.NDArray[np.float64]:
    """Exact minimiser of ``|w|^alpha + beta/2 (w - v)^2`` for ``v >= 0``, ``0 < alpha < 1``.

    For ``v > 0`` the minimiser is 0 or the largest root in ``(0, v)`` of
    ``g(w) = alpha w^(alpha-1) + beta (w - v)`` (for alpha = 1/2 the cubic
    ``w^3 - 2v w^2 + v^2 w - 1/(4 beta^2) = 0``, for alpha = 2/3 the quartic
    ``w^4 - 3v w^3 + 3v^2 w^2 - v^3 w + 8/(27 beta^3) = 0`` of Krishnan & Fergus). ``g`` is
    convex on ``w > 0``, so Newton's method started at ``w = v`` decreases monotonically to that
    root when it exists; it fails (slope <= 0 or w <= 0) when it does not.
    """
    w = v.astype(np.float64, copy=True)
    ok = v > 0
    for _ in range(iterations):
        wc = np.where(ok, w, 1.0)
        g = alpha * wc ** (alpha - 1) + beta * (wc - v)
        dg = alpha * (alpha - 1) * wc ** (alpha - 2) + beta
        ok &= dg > 0
        w = np.where(ok, wc - g / np.where(ok, dg, 1.0), 0.0)
        ok &= w > 0
    w = np.where(ok, w, 0.0)
    cost_w = np.abs(w) ** alpha + 0.5 * beta * (w - v) ** 2
    cost_0 = 0.5 * beta * v**2
    return np.where(ok & (cost_w < cost_0), w, 0.0)


@functools.lru_cache(maxsize=64)
def _shrinkage_table(alpha: float, beta: float, vmax: float, n: int = 16384) -> FloatArray:
    """Exact w-subproblem solutions at ``n`` points of ``[0, vmax]`` plus one guard entry."""
    table = _hyper_laplacian_shrinkage(np.linspace(0.0, vmax, n), alpha, beta)
    table = np.append(table, table[-1])
    table.setflags(write=False)
    return table


class _ShrinkageTable:
    """Lookup table of the w-subproblem for one (alpha, beta), as in Krishnan & Fergus' code.

    ``n`` exact solutions on a uniform grid of ``|v|`` in ``[0, vmax]``, linearly interpolated;
    magnitudes beyond ``vmax`` are solved directly.
    """

    def __init__(self, alpha: float, beta: float, vmax: float, dtype: npt.DTypeLike) -> None:
        self.alpha = alpha
        self.beta = beta
        table64 = _shrinkage_table(alpha, beta, vmax)
        n = len(table64) - 1
        self.scale = (n - 1) / vmax
        self.table = table64.astype(dtype)
        self.slope = np.diff(table64).astype(dtype)

    def __call__(self, v: FloatArray) -> FloatArray:
        mag = np.abs(v)
        pos = mag * self.scale
        idx = pos.astype(np.intp)
        big = idx >= len(self.slope) - 1
        np.minimum(idx, len(self.slope) - 1, out=idx)
        pos -= idx.astype(v.dtype)
        w = self.table[idx]
        w += pos * self.slope[idx]
        if np.any(big):
            w[big] = _hyper_laplacian_shrinkage(
                mag[big].astype(np.float64), self.alpha, self.beta
            ).astype(v.dtype)
        return np.copysign(w, v)


def _shrink(v: FloatArray, alpha: float, beta: float, table: _ShrinkageTable | None) -> FloatArray:
    if alpha == 1.0:
        t = v.dtype.type(1.0 / beta)
        return np.sign(v) * np.maximum(np.abs(v) - t, 0)
    assert table is not None
    return table(v)


def krishnan_fergus(
    blurred: npt.NDArray[Any],
    psf: npt.NDArray[Any],
    *,
    lam: float = 2000.0,
    alpha: float = 2.0 / 3.0,
    beta0: float = 1.0,
    beta_rate: float = 2.0 * math.sqrt(2.0),
    beta_max: float = 256.0,
    inner_iterations: int = 1,
    boundary: Boundary = "pad",
) -> FloatArray:
    """Krishnan & Fergus (2009) non-blind deconvolution with a hyper-Laplacian gradient prior.

    Minimises ``lam/2 ||h ⊗ x - g||^2 + sum |∇x|^alpha`` by half-quadratic splitting: auxiliary
    gradients ``w`` with penalty ``beta/2 ||w - ∇x||^2``, ``beta`` from ``beta0`` multiplied by
    ``beta_rate`` while ``beta < beta_max`` (the paper's 1, ×2√2, up to 256: six outer
    iterations). ``∇`` is the pair of circular forward differences ``[1, -1]`` along x and y.

    * w-subproblem: per pixel ``min_w |w|^alpha + beta/2 (w - v)^2``; alpha = 1 is soft
      thresholding; for 0 < alpha < 1 (1/2 and 2/3 in the paper) a lookup table per beta, as in
      the authors' code, whose entries are the exact roots (the cubic for 1/2, the quartic for
      2/3, found by Newton's method; values beyond the table are solved directly).
    * x-subproblem: ``X = (conj(H) G + (beta/lam) Σ conj(D_i) W_i) / (|H|^2 + (beta/lam) Σ|D_i|^2)``
      in the Fourier domain.

    Args:
        blurred: ``(H, W)`` or ``(H, W, C)`` blurred image in ``[0, 1]``.
        psf: ``(kh, kw)`` PSF.
        lam: data-term weight ``lambda`` (the paper uses 2000 for ``[0, 1]`` images with ~1%
            noise; larger = sharper and noisier).
        alpha: prior exponent, 0 < alpha <= 1 (2/3 natural images, 1/2 sparser).
        beta0, beta_rate, beta_max: the beta continuation.
        inner_iterations: alternations per beta value (the paper uses 1).
        boundary: ``"pad"`` or ``"periodic"`` (module docstring).

    Returns:
        Restored image, same shape and float dtype as ``blurred`` after conversion.
    """
    if not (0 < alpha <= 1):
        raise InputError(f"alpha must be in (0, 1], got {alpha}")
    if not (math.isfinite(lam) and lam > 0):
        raise InputError(f"lam must be finite and > 0, got {lam}")
    if not (beta0 > 0 and beta_rate > 1 and beta_max > 0):
        raise InputError(
            f"need beta0 > 0, beta_rate > 1, beta_max > 0; got {beta0}, {beta_rate}, {beta_max}"
        )
    if inner_iterations < 1:
        raise InputError(f"inner_iterations must be >= 1, got {inner_iterations}")
    img = _as_float_image(blurred)
    dtype = img.dtype
    k = _prepare_psf(psf, dtype)
    # the gradient prior couples every axis, so pad both even for a 1-row PSF
    shape = _fft_shape(img.shape[:2], k.shape, boundary, min_pad=16)
    otf = psf_to_otf(k.values, shape, center=k.center)
    ny, nx = shape
    # |D_x|^2 + |D_y|^2 of the circular forward differences on the rfft2 grid
    wy = 2 * np.pi * np.fft.fftfreq(ny)[:, None]
    wx = 2 * np.pi * np.fft.rfftfreq(nx)[None, :]
    grad_power = ((2 - 2 * np.cos(wx)) + (2 - 2 * np.cos(wy))).astype(dtype)
    otf_power = (otf.real**2 + otf.imag**2).astype(dtype)
    betas: list[float] = []
    beta = beta0
    while beta < beta_max:
        betas.append(beta)
        beta *= beta_rate

    def one(ch: FloatArray) -> FloatArray:
        g = _pad_image(ch, shape)
        fft = _RFFT2(shape, g.dtype)
        numer_data = np.conj(otf) * fft.forward(g)
        x = g.copy()
        gx = np.empty_like(x)
        gy = np.empty_like(x)
        div = np.empty_like(x)
        # table range: a power of two above twice the frame's range (so tables are reused)
        vmax = float(2.0 ** math.ceil(math.log2(max(1.0, 2.0 * float(np.max(np.abs(g)))))))
        for beta_i in betas:
            gamma = dtype.type(beta_i / lam)
            denom = otf_power + gamma * grad_power
            table = None if alpha == 1.0 else _ShrinkageTable(alpha, beta_i, vmax, dtype)
            for _ in range(inner_iterations):
                # forward differences (circular)
                np.subtract(x[:, 1:], x[:, :-1], out=gx[:, :-1])
                np.subtract(x[:, 0], x[:, -1], out=gx[:, -1])
                np.subtract(x[1:, :], x[:-1, :], out=gy[:-1, :])
                np.subtract(x[0, :], x[-1, :], out=gy[-1, :])
                w_x = _shrink(gx, alpha, beta_i, table)
                w_y = _shrink(gy, alpha, beta_i, table)
                # adjoint of the forward differences: D^T w = w[i-1] - w[i]
                np.subtract(w_x[:, -1], w_x[:, 0], out=div[:, 0])
                np.subtract(w_x[:, :-1], w_x[:, 1:], out=div[:, 1:])
                div[0, :] += w_y[-1, :] - w_y[0, :]
                div[1:, :] += w_y[:-1, :] - w_y[1:, :]
                spec = fft.forward(div)
                spec *= gamma
                spec += numer_data
                spec /= denom
                x = fft.inverse(spec)
        return _crop(x, ch.shape, ch.dtype)

    return _per_channel(one, img)


# --------------------------------------------------------------------------------------------
# multi-image deblurring (thesis §2.2)
# --------------------------------------------------------------------------------------------


def multi_image(
    blurred_frames: Sequence[npt.NDArray[Any]],
    psfs: Sequence[npt.NDArray[Any]],
    *,
    nsr: float = 1e-3,
    mode: Literal["select", "regularised", "rl"] = "select",
    iterations: int = 30,
    boundary: Boundary = "pad",
) -> FloatArray:
    """Multi-image deblurring of registered frames of one scene with different PSFs (§2.2).

    ``mode="select"`` is the thesis's method (eqs 2.15-2.18): at each frequency the frame whose
    PSF has the largest ``|H_i|`` is inverted there (window ``W_i`` of eq. 2.17; ties go to the
    first frame) and the windowed inverses are summed. Each windowed inverse is
    ``conj(H_i) G_i / (|H_i|^2 + nsr)``: ``nsr = 0`` is exactly eq. 2.16 (frequencies where every
    ``H_i`` is 0 are set to 0), a small ``nsr`` guards the shared near-zeros.

    ``mode="regularised"`` is the multi-frame Wiener combination
    ``F = Σ conj(H_i) G_i / (Σ |H_i|^2 + nsr)``, which uses every frame at every frequency and
    does not amplify noise near the PSFs' shared zeros.

    ``mode="rl"`` is multi-frame Richardson-Lucy: ``iterations`` multiplicative updates
    ``f <- f · (1/n) Σ_i h_i* ⋆ (g_i / (h_i ⊗ f))`` of the Poisson likelihood of all frames,
    from their mean (``nsr`` is not used). Like :func:`richardson_lucy` it keeps the estimate
    >= 0 and stops early instead of dividing by the shared near-zeros; each frame fills in the
    frequencies the other's PSF removes. Twice the cost of :func:`richardson_lucy` for two
    frames.

    Works for any number of frames (one frame reduces to :func:`wiener`) and any PSFs (linear
    or nonlinear). The frames must already be registered (same scene position) by the caller.

    Args:
        blurred_frames: ``n`` frames, all ``(H, W)`` or all ``(H, W, C)`` of one shape.
        psfs: ``n`` PSFs ``(kh_i, kw_i)``, one per frame (sizes may differ).
        nsr: noise-to-signal power ratio, >= 0.
        mode: ``"select"``, ``"regularised"`` or ``"rl"``.
        iterations: updates of ``mode="rl"`` (>= 0).
        boundary: ``"pad"`` or ``"periodic"`` (module docstring).

    Returns:
        Restored image of the frames' shape; float32 unless every frame is float64.
    """
    if len(blurred_frames) == 0:
        raise InputError("blurred_frames must not be empty")
    if len(psfs) != len(blurred_frames):
        raise InputError(f"psfs has {len(psfs)} kernels for {len(blurred_frames)} blurred_frames")
    if mode not in ("select", "regularised", "rl"):
        raise InputError(f"mode must be 'select', 'regularised' or 'rl', got {mode!r}")
    if iterations < 0:
        raise InputError(f"iterations must be >= 0, got {iterations}")
    if not math.isfinite(nsr) or nsr < 0:
        raise InputError(f"nsr must be finite and >= 0, got {nsr}")
    frames = [_as_float_image(f, f"blurred_frames[{i}]") for i, f in enumerate(blurred_frames)]
    if any(f.shape != frames[0].shape for f in frames):
        raise InputError(f"blurred_frames differ in shape: {[f.shape for f in frames]}")
    dtype = np.result_type(*frames)
    frames = [f.astype(dtype, copy=False) for f in frames]
    kernels = [_prepare_psf(p, dtype, f"psfs[{i}]") for i, p in enumerate(psfs)]
    if mode == "rl":

        def one_rl(channels: list[FloatArray]) -> FloatArray:
            return _richardson_lucy_frames(
                channels, kernels, iterations=iterations, eps=1e-7, boundary=boundary
            )

        return _per_channel_frames(one_rl, frames)
    kmax = (max(k.shape[0] for k in kernels), max(k.shape[1] for k in kernels))
    shape = _fft_shape(frames[0].shape[:2], kmax, boundary)

    def make() -> npt.NDArray[np.complexfloating[Any, Any]]:
        otfs = np.stack([_otf(k, shape) for k in kernels])
        power = (otfs.real**2 + otfs.imag**2).astype(dtype)
        nsr_t = dtype.type(nsr)
        if mode == "select":
            # one filter per frame: the windowed inverse where that frame's |H_i| is largest
            best = np.argmax(power, axis=0)
            p = np.take_along_axis(power, best[None], axis=0)[0]
            denom = p + nsr_t
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = np.where(denom > 0, 1 / denom, 0).astype(dtype)
            window = best[None] == np.arange(len(kernels))[:, None, None]
            out = np.where(window, np.conj(otfs) * inv, 0).astype(otfs.dtype)
        else:
            denom = power.sum(axis=0) + nsr_t
            with np.errstate(divide="ignore", invalid="ignore"):
                inv = np.where(denom > 0, 1 / denom, 0).astype(dtype)
            out = (np.conj(otfs) * inv).astype(otfs.dtype)
        out.setflags(write=False)
        return out

    key = ("multi", mode, tuple(_psf_key(k) for k in kernels), shape, float(nsr))
    filters = _memo(key, make)

    def one(channels: list[FloatArray]) -> FloatArray:
        spec = np.zeros(filters.shape[1:], dtype=filters.dtype)
        for ch, filt in zip(channels, filters, strict=True):
            g = sfft.rfft2(_pad_image(ch, shape), workers=_WORKERS)
            g *= filt
            spec += g
        out = sfft.irfft2(spec, s=shape, workers=_WORKERS, overwrite_x=True)
        return _crop(out, channels[0].shape, dtype)

    return _per_channel_frames(one, frames)


# --------------------------------------------------------------------------------------------
# spatially varying blur: tiles with a bilinear partition of unity
# --------------------------------------------------------------------------------------------

_METHODS: dict[str, DeblurFn] = {
    "wiener": wiener,
    "richardson_lucy": richardson_lucy,
    "krishnan_fergus": krishnan_fergus,
}


def _grid_axes(
    centers: npt.NDArray[Any], grid_shape: tuple[int, int]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    c = np.asarray(centers, dtype=np.float64)
    gy, gx = grid_shape
    if c.shape != (gy, gx, 2):
        raise InputError(f"centers must have shape {(gy, gx, 2)}, got {c.shape}")
    xs = c[0, :, 0]
    ys = c[:, 0, 1]
    if (
        np.max(np.abs(c[..., 0] - xs[None, :])) > 0.5
        or np.max(np.abs(c[..., 1] - ys[:, None])) > 0.5
    ):
        raise InputError("centers must form a rectilinear grid (same x per column, y per row)")
    if np.any(np.diff(xs) <= 0) or np.any(np.diff(ys) <= 0):
        raise InputError("centers must increase along the grid (x along columns, y along rows)")
    return ys, xs


def _hat_weights(coords: npt.NDArray[np.float64], n: int) -> npt.NDArray[np.float64]:
    """(G, n) piecewise-linear partition of unity over pixel positions 0..n-1."""
    pos = np.arange(n, dtype=np.float64)
    eye = np.eye(len(coords))
    return np.stack([np.interp(pos, coords, eye[i]) for i in range(len(coords))])


def _tiled(
    deblur_tile: Callable[[list[FloatArray], list[FloatArray]], FloatArray],
    images: list[FloatArray],
    grids: list[npt.NDArray[Any]],
    centers: npt.NDArray[Any],
    overlap: int | None,
) -> FloatArray:
    grid0 = np.asarray(grids[0])
    if grid0.ndim != 4:
        raise InputError(f"psf_grid must be (Gy, Gx, kh, kw), got shape {grid0.shape}")
    for i, g in enumerate(grids):
        if np.asarray(g).shape[:2] != grid0.shape[:2]:
            raise InputError(
                f"psf_grids[{i}] has grid {np.asarray(g).shape[:2]}, expected {grid0.shape[:2]}"
            )
    gy, gx = grid0.shape[:2]
    h, w = images[0].shape[:2]
    kmax = max(max(np.asarray(g).shape[2], np.asarray(g).shape[3]) for g in grids)
    margin = 2 * kmax if overlap is None else int(overlap)
    if margin < 0:
        raise InputError(f"overlap must be >= 0, got {overlap}")
    if gy == 1 and gx == 1:
        return deblur_tile(images, [np.asarray(g)[0, 0] for g in grids])
    ys, xs = _grid_axes(centers, (gy, gx))
    wy_all = _hat_weights(ys, h)
    wx_all = _hat_weights(xs, w)
    out: FloatArray | None = None
    for i in range(gy):
        rows = np.flatnonzero(wy_all[i] > 0)
        if rows.size == 0:
            continue
        r0, r1 = int(rows[0]), int(rows[-1]) + 1
        for j in range(gx):
            cols = np.flatnonzero(wx_all[j] > 0)
            if cols.size == 0:
                continue
            c0, c1 = int(cols[0]), int(cols[-1]) + 1
            t0, t1 = max(0, r0 - margin), min(h, r1 + margin)
            s0, s1 = max(0, c0 - margin), min(w, c1 + margin)
            tiles = [im[t0:t1, s0:s1] for im in images]
            res = deblur_tile(tiles, [np.asarray(g)[i, j] for g in grids])
            if out is None:
                out = np.zeros(images[0].shape, dtype=res.dtype)
            weight = (wy_all[i, r0:r1, None] * wx_all[j, None, c0:c1]).astype(res.dtype)
            part = res[r0 - t0 : r1 - t0, c0 - s0 : c1 - s0]
            if part.ndim == 3:
                out[r0:r1, c0:c1] += part * weight[..., None]
            else:
                out[r0:r1, c0:c1] += part * weight
    assert out is not None
    return out


def spatially_varying(
    method: str | DeblurFn,
    blurred: npt.NDArray[Any],
    psf_grid: npt.NDArray[Any],
    centers: npt.NDArray[Any],
    *,
    overlap: int | None = None,
    **params: Any,
) -> FloatArray:
    """Deblur a spatially varying blur with one kernel per grid cell, without seams.

    Kernel ``psf_grid[i, j]`` is valid at pixel ``centers[i, j]``. Every cell's tile spans the
    neighbouring centres (to the image border for the outer cells) plus ``overlap`` pixels of
    context on each side; it is deblurred on its own with its kernel, and the results are
    blended with separable bilinear "hat" weights (1 at the cell's centre, 0 at the neighbouring
    centres, constant beyond the outer centres). These weights sum to 1 at every pixel (a
    partition of unity), so the output is continuous across tiles.

    Args:
        method: ``"wiener"``, ``"richardson_lucy"``, ``"krishnan_fergus"`` or a callable
            ``(blurred, psf, **params) -> image``.
        blurred: ``(H, W)`` or ``(H, W, C)`` image.
        psf_grid: ``(Gy, Gx, kh, kw)`` kernels (the split's ``psf/kernels[n]``).
        centers: ``(Gy, Gx, 2)`` pixel centres as ``(x, y)`` = (column, row); the grid must be
            rectilinear (same x down a column, same y along a row, to 0.5 px) and increasing.
        overlap: context margin in pixels around each tile; default twice the kernel size.
        **params: forwarded to the method (e.g. ``nsr=...``, ``iterations=...``).

    Returns:
        Restored image of ``blurred``'s shape.
    """
    fn = _resolve_method(method)
    img = _as_float_image(blurred)
    grid = np.asarray(psf_grid)
    return _tiled(lambda ims, ks: fn(ims[0], ks[0], **params), [img], [grid], centers, overlap)


def spatially_varying_multi(
    blurred_frames: Sequence[npt.NDArray[Any]],
    psf_grids: Sequence[npt.NDArray[Any]],
    centers: npt.NDArray[Any],
    *,
    overlap: int | None = None,
    **params: Any,
) -> FloatArray:
    """:func:`multi_image` on overlapping tiles, for spatially varying blur.

    Args:
        blurred_frames: ``n`` registered frames of one shape.
        psf_grids: ``n`` kernel grids ``(Gy, Gx, kh_i, kw_i)``, all on the same grid.
        centers: ``(Gy, Gx, 2)`` ``(x, y)`` centres shared by all grids (see
            :func:`spatially_varying`).
        overlap: context margin in pixels; default twice the largest kernel size.
        **params: forwarded to :func:`multi_image` (``nsr``, ``mode``, ``iterations``,
            ``boundary``).

    Returns:
        Restored image of the frames' shape.
    """
    if len(blurred_frames) == 0 or len(psf_grids) != len(blurred_frames):
        raise InputError(
            f"need one psf grid per frame: {len(psf_grids)} psf_grids, "
            f"{len(blurred_frames)} blurred_frames"
        )
    frames = [_as_float_image(f, f"blurred_frames[{i}]") for i, f in enumerate(blurred_frames)]
    if any(f.shape != frames[0].shape for f in frames):
        raise InputError(f"blurred_frames differ in shape: {[f.shape for f in frames]}")
    grids = [np.asarray(g) for g in psf_grids]
    return _tiled(lambda ims, ks: multi_image(ims, ks, **params), frames, grids, centers, overlap)


def _resolve_method(method: str | DeblurFn) -> DeblurFn:
    if callable(method):
        return method
    try:
        return _METHODS[method]
    except KeyError:
        raise InputError(
            f"method must be one of {sorted(_METHODS)} or a callable, got {method!r}"
        ) from None
