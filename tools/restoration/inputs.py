"""Input checks shared by the restoration methods: images, PSFs and per-channel dispatch.

The conventions (dtypes, PSF normalisation and centre) are those of the package docstring,
:mod:`lbds.tools.restoration`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any, Literal, NamedTuple

import numpy as np
import numpy.typing as npt

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray, as_unit_float

__all__ = [
    "Boundary",
    "Psf",
    "as_float_frames",
    "as_float_image",
    "check_nsr",
    "check_psf",
    "per_channel",
    "per_channel_frames",
    "prepare_psf",
]

#: How the FFT methods treat the frame's borders (package docstring, "Boundaries").
Boundary = Literal["pad", "reflect", "periodic"]


def as_float_image(image: npt.NDArray[Any], name: str = "blurred") -> AnyFloatArray:
    """``image`` ``(H, W)`` or ``(H, W, C)`` as float32/float64 (the package's dtype rules).

    Raises:
        InputError: another shape, an empty image, an unsupported dtype, NaN or infinity.
    """
    arr = np.asarray(image)
    if arr.ndim not in (2, 3):
        raise InputError(f"{name} must be (H, W) or (H, W, C), got shape {arr.shape}")
    if arr.shape[0] < 1 or arr.shape[1] < 1:
        raise InputError(f"{name} must not be empty, got shape {arr.shape}")
    return as_unit_float(arr, name)


def as_float_frames(blurred_frames: Sequence[npt.NDArray[Any]]) -> list[AnyFloatArray]:
    """:func:`as_float_image` of each of ``n`` frames, which must share one shape.

    Raises:
        InputError: a bad frame, or frames of different shapes.
    """
    frames = [as_float_image(f, f"blurred_frames[{i}]") for i, f in enumerate(blurred_frames)]
    if any(f.shape != frames[0].shape for f in frames):
        raise InputError(f"blurred_frames differ in shape: {[f.shape for f in frames]}")
    return frames


def check_nsr(nsr: float) -> None:
    """Raise :class:`~lbds.schemas.errors.InputError` unless ``nsr`` is finite and >= 0."""
    if not math.isfinite(nsr) or nsr < 0:
        raise InputError(f"nsr must be finite and >= 0, got {nsr}")


def check_psf(psf: npt.NDArray[Any], dtype: npt.DTypeLike, name: str = "psf") -> AnyFloatArray:
    """A PSF ``(kh, kw)``, checked (finite, >= 0, positive sum) and normalised to sum 1.

    Returns:
        ``(kh, kw)`` kernel in ``dtype``.

    Raises:
        InputError: not 2-D, empty, NaN or infinite values, all zeros, or negative values.
    """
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


class Psf(NamedTuple):
    """A checked PSF cropped to its support: ``values`` with the centre pixel ``center``."""

    values: AnyFloatArray
    center: tuple[int, int]

    @property
    def shape(self) -> tuple[int, int]:
        return (int(self.values.shape[0]), int(self.values.shape[1]))


def prepare_psf(psf: npt.NDArray[Any], dtype: npt.DTypeLike, name: str = "psf") -> Psf:
    """:func:`check_psf`, then crop the kernel's all-zero border rows and columns.

    The centre ``(kh // 2, kw // 2)`` of the kernel as given is kept (the crop is extended to
    contain it), so cropping changes neither the blur nor its alignment, only the FFT padding
    (a horizontal line PSF in a square kernel becomes a single row).
    """
    k = check_psf(psf, dtype, name)
    cy, cx = k.shape[0] // 2, k.shape[1] // 2
    rows = np.flatnonzero(k.any(axis=1))
    cols = np.flatnonzero(k.any(axis=0))
    r0, r1 = min(int(rows[0]), cy), max(int(rows[-1]), cy) + 1
    c0, c1 = min(int(cols[0]), cx), max(int(cols[-1]), cx) + 1
    return Psf(np.ascontiguousarray(k[r0:r1, c0:c1]), (cy - r0, cx - c0))


def per_channel(
    fn: Callable[[AnyFloatArray], AnyFloatArray], image: AnyFloatArray
) -> AnyFloatArray:
    """``fn`` of a ``(H, W)`` image, or of each channel of a ``(H, W, C)`` one, stacked."""
    if image.ndim == 2:
        return fn(image)
    return np.stack([fn(image[..., c]) for c in range(image.shape[2])], axis=-1)


def per_channel_frames(
    fn: Callable[[list[AnyFloatArray]], AnyFloatArray], frames: Sequence[AnyFloatArray]
) -> AnyFloatArray:
    """:func:`per_channel` for ``n`` frames of one shape: ``fn`` gets one channel of each."""
    if frames[0].ndim == 2:
        return fn(list(frames))
    channels = range(frames[0].shape[2])
    return np.stack([fn([f[..., c] for f in frames]) for c in channels], axis=-1)
