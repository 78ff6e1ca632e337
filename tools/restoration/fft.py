"""The FFT engine of the restoration methods: real 2-D FFTs, padding, transfer functions.

* :class:`RFFT2` -- real 2-D (or row-wise) FFTs of one shape into reused buffers, through
  scipy's pocketfft bindings when their ``out=`` API behaves as expected (checked once at
  import), else ``scipy.fft``.
* :func:`rfft2` / :func:`irfft2` -- ``scipy.fft`` on the configured number of threads
  (:func:`set_threads`; all cores by default).
* :func:`fft_shape`, :func:`pad_image`, :func:`crop` -- the FFT grid of a frame and a kernel
  and the periodic, continuous padding of the package docstring ("Boundaries").
* :func:`psf_to_otf`, :func:`transfer_function` -- transfer functions (MATLAB ``psf2otf``
  convention).
* :func:`memo`, :func:`clear_filter_cache` -- the small LRU cache of filters derived from the
  last few PSFs and FFT grids.
"""

from __future__ import annotations

import logging
import os
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.fft as sfft

from lbds.schemas.errors import ConfigError, InputError
from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.inputs import Boundary, Psf

__all__ = [
    "RFFT2",
    "clear_filter_cache",
    "crop",
    "fft_shape",
    "irfft2",
    "memo",
    "pad_image",
    "psf_key",
    "psf_to_otf",
    "rfft2",
    "set_threads",
    "threads",
    "threads_from_environment",
    "transfer_function",
]

log = logging.getLogger(__name__)

Spectrum = npt.NDArray[np.complexfloating[Any, Any]]

#: The environment variable that sets the FFTs' threads (a whole number ≥ 1; unset: all cores).
THREADS_VARIABLE = "LBDS_THREADS"


def threads_from_environment() -> int | None:
    """``LBDS_THREADS`` as a thread count, or None when it is unset or empty.

    Raises:
        ConfigError: a value that is not a whole number ≥ 1.
    """
    raw = os.environ.get(THREADS_VARIABLE, "").strip()
    if not raw:
        return None
    if not raw.isdigit() or int(raw) < 1:
        raise ConfigError(f"{THREADS_VARIABLE}={raw!r}: give a whole number of threads ≥ 1")
    return int(raw)


_WORKERS = -1  # scipy.fft: use all cores
_NTHREADS = os.cpu_count() or 1  # pocketfft's threads


def set_threads(n: int | None) -> None:
    """Threads of every FFT of the package: ``n``; None: ``LBDS_THREADS``, else all cores.

    A Dask worker process per core sets 1 (``lbds bench``, unless ``--threads``), so that the
    workers do not compete for the cores.

    Raises:
        InputError: ``n`` < 1. ConfigError: a bad ``LBDS_THREADS``.
    """
    global _WORKERS, _NTHREADS
    if n is not None and n < 1:
        raise InputError(f"FFT threads must be >= 1, got {n}")
    chosen = n if n is not None else threads_from_environment()
    _WORKERS = -1 if chosen is None else int(chosen)
    _NTHREADS = (os.cpu_count() or 1) if chosen is None else int(chosen)


def threads() -> int:
    """The FFTs' threads now."""
    return _NTHREADS


set_threads(None)  # LBDS_THREADS, if set


def rfft2(x: AnyFloatArray, s: tuple[int, int] | None = None) -> Spectrum:
    """``scipy.fft.rfft2(x, s)`` on the package's FFT threads."""
    out: Spectrum = sfft.rfft2(x, s=s, workers=_WORKERS)
    return out


def irfft2(spec: Spectrum, s: tuple[int, ...], *, overwrite_x: bool = False) -> AnyFloatArray:
    """``scipy.fft.irfft2(spec, s)`` on the package's FFT threads."""
    out: AnyFloatArray = sfft.irfft2(spec, s=s, workers=_WORKERS, overwrite_x=overwrite_x)
    return out


class RFFT2:
    """Real 2-D (or row-wise) FFTs of one shape with preallocated output buffers.

    The iterative methods run hundreds of transforms of one size; ``scipy.fft`` allocates a new
    multi-megabyte output each time, and with glibc's default heap trimming every such
    allocation page-faults fresh memory, which costs about as much as the transform itself.
    When scipy's pocketfft bindings accept an ``out`` buffer (checked once at import against
    ``scipy.fft``) the transforms write into reused buffers; otherwise this falls back to
    ``scipy.fft.rfft2`` / ``irfft2``. Both use the package's FFT threads (:func:`set_threads`).
    A leading axis in ``shape`` is a batch: ``(n, Ny, Nx)`` transforms ``n`` planes in one call.
    ``threads`` fixes this transform's threads (e.g. 1 for transforms run side by side).
    """

    def __init__(
        self,
        shape: tuple[int, ...],
        dtype: npt.DTypeLike,
        *,
        rows_only: bool = False,
        normalise: bool = True,
        threads: int | None = None,
    ) -> None:
        self.shape = shape
        self.threads = threads
        self.rows_only = rows_only
        self.normalise = normalise
        self.dtype = np.dtype(dtype)
        cdtype = np.complex64 if self.dtype == np.float32 else np.complex128
        self.spec: npt.NDArray[Any] = np.empty((*shape[:-1], shape[-1] // 2 + 1), dtype=cdtype)
        self.real: npt.NDArray[Any] = np.empty(shape, dtype=self.dtype)
        last = len(shape) - 1
        self.axes = (last,) if rows_only else (last - 1, last)
        self.size = shape[-1] if rows_only else shape[-2] * shape[-1]
        self.scale = 1.0 / self.size  # a Python float keeps the buffer's precision

    def forward(self, x: AnyFloatArray) -> npt.NDArray[np.complexfloating[Any, Any]]:
        """``rfft2(x)`` (``rfft`` of each row if ``rows_only``) into the shared spectrum buffer.

        The buffer is overwritten by the next call.
        """
        if POCKETFFT is None:
            self.spec = sfft.rfftn(x, axes=self.axes, workers=self.threads or _WORKERS)
            return self.spec
        POCKETFFT.r2c(x, self.axes, True, 0, self.spec, self.threads or _NTHREADS)
        return self.spec

    def inverse(self, spec: npt.NDArray[np.complexfloating[Any, Any]]) -> AnyFloatArray:
        """The inverse of :meth:`forward` into the shared real buffer; ``spec`` is destroyed.

        Without ``normalise`` the result is ``self.size`` times the inverse transform (the
        caller folds ``1 / size`` into a spectrum it multiplies anyway). The buffer is
        overwritten by the next call.
        """
        norm = "backward" if self.normalise else "forward"
        n = self.threads or _NTHREADS
        if POCKETFFT is None:
            s = [self.shape[a] for a in self.axes]
            self.real = sfft.irfftn(
                spec, s=s, axes=self.axes, norm=norm, workers=self.threads or _WORKERS,
                overwrite_x=True,
            )  # fmt: skip
            return self.real
        if not self.rows_only:
            POCKETFFT.c2c(spec, self.axes[:1], False, 0, spec, n)
        POCKETFFT.c2r(spec, self.axes[-1:], self.shape[-1], False, 0, self.real, n)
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


POCKETFFT = _load_pocketfft()


def fft_shape(
    image_shape: tuple[int, int],
    kernel_shape: tuple[int, int],
    boundary: Boundary,
    *,
    min_pad: int = 0,
    pad_factor: int = 2,
) -> tuple[int, int]:
    """FFT grid: the image, plus ``pad_factor`` kernel sizes on every axis it blurs (unless
    ``"periodic"``)."""
    if boundary not in ("pad", "reflect", "periodic"):
        raise InputError(f"boundary must be 'pad', 'reflect' or 'periodic', got {boundary!r}")
    if boundary == "periodic":
        if kernel_shape[0] > image_shape[0] or kernel_shape[1] > image_shape[1]:
            raise InputError(f"psf support {kernel_shape} is larger than the image {image_shape}")
        return image_shape
    out = []
    for n, k in zip(image_shape, kernel_shape, strict=True):
        pad = max(pad_factor * k if k > 1 else 0, min_pad)
        out.append(n if pad == 0 else sfft.next_fast_len(n + pad, real=True))
    return (out[0], out[1])


def _pad_axis_periodic(image: AnyFloatArray, target: int, axis: int) -> AnyFloatArray:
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


def pad_image(image: AnyFloatArray, shape: tuple[int, int]) -> AnyFloatArray:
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
        return rfft2(padded)
    return sfft.fft2(padded, workers=_WORKERS)


def crop(x: AnyFloatArray, shape: tuple[int, ...], dtype: npt.DTypeLike) -> AnyFloatArray:
    """The top-left ``shape[:2]`` of a padded result ``x``, contiguous, in ``dtype``."""
    return np.ascontiguousarray(x[: shape[0], : shape[1]], dtype=dtype)


#: Filters (transfer functions and what is derived from them) of the last few PSFs and FFT
#: grids: a sequence deblurred frame by frame with one kernel computes them once.
_FILTER_CACHE: OrderedDict[tuple[Any, ...], Any] = OrderedDict()
_FILTER_CACHE_SIZE = 8


def memo(key: tuple[Any, ...], make: Callable[[], Any]) -> Any:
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


def psf_key(k: Psf) -> tuple[Any, ...]:
    """The part of a :func:`memo` key that identifies a prepared PSF (dtype, shape, values)."""
    return (k.values.dtype.str, k.values.shape, k.center, k.values.tobytes())


def transfer_function(k: Psf, shape: tuple[int, int]) -> npt.NDArray[np.complexfloating[Any, Any]]:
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
