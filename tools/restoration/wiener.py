"""Wiener deconvolution (thesis eq. 1.2) with a constant noise-to-signal ratio."""

from __future__ import annotations

from typing import Any

import numpy as np
import numpy.typing as npt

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
    as_float_image,
    check_nsr,
    per_channel,
    prepare_psf,
)

__all__ = ["wiener", "wiener_filter"]


def wiener_filter(
    otf: npt.NDArray[np.complexfloating[Any, Any]], nsr: float
) -> npt.NDArray[np.complexfloating[Any, Any]]:
    """``conj(H) / (|H|^2 + nsr)`` of a transfer function (of any shape), 0 where that is 0/0."""
    power = otf.real**2 + otf.imag**2
    denom = power + power.dtype.type(nsr)
    with np.errstate(divide="ignore", invalid="ignore"):
        out: npt.NDArray[np.complexfloating[Any, Any]] = np.where(
            denom > 0, np.conj(otf) / denom, 0
        ).astype(otf.dtype)
    return out


def wiener(
    blurred: npt.NDArray[Any], psf: npt.NDArray[Any], *, nsr: float, boundary: Boundary = "pad"
) -> AnyFloatArray:
    """Wiener deconvolution, eq. 1.2 with a constant noise-to-signal power ratio.

    ``F = conj(H) G / (|H|^2 + nsr)`` where ``nsr = N / S`` of eq. 1.2. ``nsr = 0`` is the plain
    inverse filter (eq. 2.9), with frequencies where ``H = 0`` set to 0.

    Args:
        blurred: ``(H, W)`` or ``(H, W, C)`` blurred image.
        psf: ``(kh, kw)`` PSF.
        nsr: noise-to-signal power ratio, >= 0. The best value grows with the noise
            (``bench/wiener_nsr.py``, 12 photo × blur cases per noise level, σ of a [0, 1]
            frame): 5e-3 at σ = 0.002, 1e-2 at 0.005, 2e-2 at 0.01, 3e-2 at 0.02, so roughly 1.5
            to 2.5 σ; 1e-3 is worse than the blurred input from σ = 0.01 on. ``lbds bench``'s
            0.01 loses the least in the worst of those 48 cases (2.7 dB below that case's best).
        boundary: ``"pad"``, ``"reflect"`` or ``"periodic"`` (package docstring).

    Returns:
        Restored image, same shape and float dtype as ``blurred`` after conversion.
    """
    check_nsr(nsr)
    img = as_float_image(blurred)
    k = prepare_psf(psf, img.dtype)
    shape = fft_shape(img.shape[:2], k.shape, boundary)

    def make() -> npt.NDArray[np.complexfloating[Any, Any]]:
        out = wiener_filter(transfer_function(k, shape), nsr)
        out.setflags(write=False)
        return out

    filt = memo(("wiener", psf_key(k), shape, float(nsr)), make)

    def one(ch: AnyFloatArray) -> AnyFloatArray:
        g = rfft2(extend_frame(ch, k, shape, boundary))
        g *= filt
        out = irfft2(g, s=shape, overwrite_x=True)
        return crop(out, ch.shape, ch.dtype)

    return per_channel(one, img)
