"""A blind estimate of a linear motion blur's length from the image alone (and where its
direction comes from).

The blind track's baseline (:mod:`lbds.tools.benchmark.builtin`): estimate, then deconvolve with
the estimated :func:`lbds.dataset.psf.linear_psf`. Two classical steps, pure numpy:

* **Direction.** Motion blur along a direction u removes the image's gradients along u, so u is
  the eigenvector of the smallest eigenvalue of the image's gradient structure tensor (for a
  scene whose sharp gradients have no preferred direction):
  :func:`lbds.dataset.blur_measure.blur_direction_rad` without a reference.
* **Length.** A box of length L along u has a spectrum ``sinc(π L f·u)`` whose zeros repeat every
  ``1/L`` along u, so the power cepstrum ``IFFT(log |G|)`` has a negative peak at distance L
  from the origin along u (Rom 1975; Moghaddam & Jamzad 2007). The image is Hann-windowed first,
  so its borders do not add a cross to the spectrum.

It fails where the scene has a preferred direction of its own (a rail's vertical stripes) or
the blur is no straight line; the estimate then is a guess, and the benchmark scores it as it
is.
"""

import math

import numpy as np
import numpy.typing as npt

from lbds.dataset.blur_measure import grey_float
from lbds.schemas.errors import InputError
from lbds.tools.arrays import FloatArray

#: Shortest length the cepstrum is searched from (px): below it the origin's peak dominates.
MIN_LENGTH_PX = 3.0


def blur_length_px(
    image: npt.NDArray[np.floating], angle_rad: float, *, max_length_px: float = 80.0
) -> float:
    """The blur's length along ``angle_rad`` from the power cepstrum's minimum (module
    docstring), searched from :data:`MIN_LENGTH_PX` to ``max_length_px``."""
    grey = grey_float(image)
    h, w = grey.shape
    window = np.outer(np.hanning(h), np.hanning(w))
    spectrum = np.abs(np.fft.fft2((grey - grey.mean()) * window))
    cepstrum = np.real(np.fft.ifft2(np.log(spectrum + 1e-3 * spectrum.max() + 1e-12)))
    cepstrum = np.fft.fftshift(cepstrum)
    cy, cx = h // 2, w // 2
    top = min(max_length_px, 0.45 * min(h, w))
    if top <= MIN_LENGTH_PX:
        raise InputError(f"a {w}×{h} image is too small to estimate a blur length")
    radii = np.arange(MIN_LENGTH_PX, top, 0.25)
    x = cx + radii * math.cos(angle_rad)
    y = cy + radii * math.sin(angle_rad)
    profile = _bilinear(cepstrum, x, y) + _bilinear(cepstrum, 2 * cx - x, 2 * cy - y)
    return float(radii[int(np.argmin(profile))])


def _bilinear(values: FloatArray, x: FloatArray, y: FloatArray) -> FloatArray:
    x0 = np.clip(np.floor(x).astype(int), 0, values.shape[1] - 2)
    y0 = np.clip(np.floor(y).astype(int), 0, values.shape[0] - 2)
    fx, fy = x - x0, y - y0
    return (
        values[y0, x0] * (1 - fx) * (1 - fy)
        + values[y0, x0 + 1] * fx * (1 - fy)
        + values[y0 + 1, x0] * (1 - fx) * fy
        + values[y0 + 1, x0 + 1] * fx * fy
    )
