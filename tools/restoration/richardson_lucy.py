"""Richardson-Lucy deconvolution (thesis eq. 1.1), single- and multi-frame."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.boundary import extend_frame
from lbds.tools.restoration.fft import crop, fft_shape
from lbds.tools.restoration.inputs import Boundary, Psf, as_float_image, per_channel, prepare_psf
from lbds.tools.restoration.rl_update import richardson_lucy_grid

__all__ = ["richardson_lucy", "richardson_lucy_frames"]


def richardson_lucy(
    blurred: npt.NDArray[Any],
    psf: npt.NDArray[Any],
    *,
    iterations: int = 30,
    eps: float = 1e-7,
    boundary: Boundary = "pad",
) -> AnyFloatArray:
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
        boundary: ``"pad"``, ``"reflect"`` or ``"periodic"`` (package docstring).

    Returns:
        Restored image, same shape and float dtype as ``blurred`` after conversion.
    """
    if iterations < 0:
        raise InputError(f"iterations must be >= 0, got {iterations}")
    if not eps > 0:
        raise InputError(f"eps must be > 0, got {eps}")
    img = as_float_image(blurred)
    k = prepare_psf(psf, img.dtype)
    return per_channel(
        lambda ch: richardson_lucy_frames(
            [ch], [k], iterations=iterations, eps=eps, boundary=boundary
        ),
        img,
    )


def richardson_lucy_frames(
    frames: Sequence[AnyFloatArray],
    kernels: Sequence[Psf],
    *,
    iterations: int,
    eps: float,
    boundary: Boundary,
) -> AnyFloatArray:
    """Richardson-Lucy from ``n`` registered single-channel frames ``(H, W)`` of one scene.

    The Poisson likelihood of all frames, maximised by ordered subsets (Hudson & Larkin 1994,
    OS-EM): iteration ``i`` is eq. 1.1's update with frame ``i mod n`` alone, ``f <- f · (h_i* ⋆
    (g_i / (h_i ⊗ f)))``, starting from the frames' mean. Each iteration costs what a
    single-frame one does, and the frames' information enters in turn; one frame (or ``n``
    copies of one) is eq. 1.1. When every PSF is a single row (column) the transforms run along
    rows (columns) only. With ``boundary="pad"`` each frame is padded with the blur of the scene
    beyond it (:mod:`~lbds.tools.restoration.boundary`).
    """
    transpose = all(k.shape[1] == 1 for k in kernels) and any(k.shape[0] > 1 for k in kernels)
    if transpose:  # vertical PSFs: run the row-wise path on the transposed frames
        kernels = [
            Psf(np.ascontiguousarray(k.values.T), (k.center[1], k.center[0])) for k in kernels
        ]
        frames = [np.ascontiguousarray(f.T) for f in frames]
    kmax = (max(k.shape[0] for k in kernels), max(k.shape[1] for k in kernels))
    shape = fft_shape(frames[0].shape, kmax, boundary, pad_factor=1)
    grids = [extend_frame(f, k, shape, boundary) for f, k in zip(frames, kernels, strict=True)]
    f = richardson_lucy_grid(grids, kernels, iterations=iterations, eps=eps, observed=None)
    out = crop(f, frames[0].shape, frames[0].dtype)
    return np.ascontiguousarray(out.T) if transpose else out
