"""The blur forward model ``g = h ⊗ f`` (thesis eq. 2.4 without noise), by FFT.

The model the restoration methods invert (same PSF normalisation and centre, package
docstring): use it to make test frames that a method must restore. The §3.3 blur measure
(:mod:`lbds.dataset.blur_measure`) blurs with ``cv2.filter2D`` and mirrored borders that repeat
no edge pixel (``BORDER_REFLECT_101``); it agrees with :func:`blur` inside the frame (to about
1e-8 of the range) but not along its borders, so it keeps its own filter.
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
import numpy.typing as npt
import scipy.fft as sfft

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.fft import irfft2, psf_to_otf, rfft2
from lbds.tools.restoration.inputs import as_float_image, check_psf, per_channel

__all__ = ["blur"]


def blur(
    sharp: npt.NDArray[Any],
    psf: npt.NDArray[Any],
    *,
    boundary: Literal["symmetric", "periodic"] = "symmetric",
) -> AnyFloatArray:
    """Forward model ``g = h ⊗ f`` (eq. 2.4 without noise), by FFT.

    Args:
        sharp: ``(H, W)`` or ``(H, W, C)`` image (dtype rules of the package).
        psf: ``(kh, kw)`` kernel (normalised to sum 1), centre ``(kh // 2, kw // 2)``.
        boundary: ``"symmetric"`` extends the scene by mirror reflection (a linear convolution of
            the reflected scene, cropped); ``"periodic"`` is the circular convolution.

    Returns:
        Blurred image, same shape, float dtype as the input's float conversion.
    """
    img = as_float_image(sharp, "sharp")
    k = check_psf(psf, img.dtype)
    kh, kw = k.shape

    def one(ch: AnyFloatArray) -> AnyFloatArray:
        if boundary == "periodic":
            if kh > ch.shape[0] or kw > ch.shape[1]:
                raise InputError(f"psf {k.shape} larger than image {ch.shape}")
            otf = psf_to_otf(k, ch.shape)
            return irfft2(rfft2(ch) * otf, s=ch.shape).astype(ch.dtype)
        if boundary != "symmetric":
            raise InputError(f"boundary must be 'symmetric' or 'periodic', got {boundary!r}")
        py, px = kh, kw
        padded = np.pad(ch, ((py, py), (px, px)), mode="symmetric")
        shape = (
            sfft.next_fast_len(padded.shape[0] + kh, real=True),
            sfft.next_fast_len(padded.shape[1] + kw, real=True),
        )
        otf = psf_to_otf(k, shape)
        full = irfft2(rfft2(padded, s=shape) * otf, s=shape)
        return np.ascontiguousarray(
            full[py : py + ch.shape[0], px : px + ch.shape[1]], dtype=ch.dtype
        )

    return per_channel(one, img)
