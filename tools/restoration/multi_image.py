"""Multi-image deblurring of registered frames of one scene (thesis §2.2, eqs 2.12-2.18)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.boundary import extend_frame
from lbds.tools.restoration.fft import (
    crop,
    fft_shape,
    irfft2,
    memo,
    psf_key,
    rfft2,
    transfer_function,
)
from lbds.tools.restoration.inputs import (
    Boundary,
    as_float_frames,
    check_nsr,
    per_channel_frames,
    prepare_psf,
)
from lbds.tools.restoration.richardson_lucy import richardson_lucy_frames

__all__ = ["multi_filters", "multi_image"]


def multi_filters(
    otfs: npt.NDArray[np.complexfloating[Any, Any]],
    nsr: float,
    mode: Literal["select", "regularised"],
) -> npt.NDArray[np.complexfloating[Any, Any]]:
    """``(n, …)`` one filter per frame from their ``(n, …)`` transfer functions, whose product
    with the frames' spectra sums to the restored spectrum (:func:`multi_image`'s modes)."""
    power = otfs.real**2 + otfs.imag**2
    dtype = power.dtype
    nsr_t = dtype.type(nsr)
    if mode == "select":
        # one filter per frame: the windowed inverse where that frame's |H_i| is largest
        best = np.argmax(power, axis=0)
        p = np.take_along_axis(power, best[None], axis=0)[0]
        denom = p + nsr_t
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(denom > 0, 1 / denom, 0).astype(dtype)
        window = best[None] == np.arange(len(otfs)).reshape(-1, *([1] * best.ndim))
        out = np.where(window, np.conj(otfs) * inv, 0).astype(otfs.dtype)
    else:
        denom = power.sum(axis=0) + nsr_t
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = np.where(denom > 0, 1 / denom, 0).astype(dtype)
        out = (np.conj(otfs) * inv).astype(otfs.dtype)
    result: npt.NDArray[np.complexfloating[Any, Any]] = out
    return result


def multi_image(
    blurred_frames: Sequence[npt.NDArray[Any]],
    psfs: Sequence[npt.NDArray[Any]],
    *,
    nsr: float = 1e-3,
    mode: Literal["select", "regularised", "rl"] = "select",
    iterations: int = 30,
    boundary: Boundary = "pad",
) -> AnyFloatArray:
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
        boundary: ``"pad"``, ``"reflect"`` or ``"periodic"`` (package docstring).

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
    check_nsr(nsr)
    frames = as_float_frames(blurred_frames)
    dtype = np.result_type(*frames)
    frames = [f.astype(dtype, copy=False) for f in frames]
    kernels = [prepare_psf(p, dtype, f"psfs[{i}]") for i, p in enumerate(psfs)]
    if mode == "rl":

        def one_rl(channels: list[AnyFloatArray]) -> AnyFloatArray:
            return richardson_lucy_frames(
                channels, kernels, iterations=iterations, eps=1e-7, boundary=boundary
            )

        return per_channel_frames(one_rl, frames)
    kmax = (max(k.shape[0] for k in kernels), max(k.shape[1] for k in kernels))
    shape = fft_shape(frames[0].shape[:2], kmax, boundary)

    def make() -> npt.NDArray[np.complexfloating[Any, Any]]:
        out = multi_filters(np.stack([transfer_function(k, shape) for k in kernels]), nsr, mode)
        out.setflags(write=False)
        return out

    key = ("multi", mode, tuple(psf_key(k) for k in kernels), shape, float(nsr))
    filters = memo(key, make)

    def one(channels: list[AnyFloatArray]) -> AnyFloatArray:
        spec = np.zeros(filters.shape[1:], dtype=filters.dtype)
        for ch, k, filt in zip(channels, kernels, filters, strict=True):
            g = rfft2(extend_frame(ch, k, shape, boundary))
            g *= filt
            spec += g
        out = irfft2(spec, s=shape, overwrite_x=True)
        return crop(out, channels[0].shape, dtype)

    return per_channel_frames(one, frames)
