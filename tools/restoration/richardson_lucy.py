"""Richardson-Lucy deconvolution (thesis eq. 1.1), single- and multi-frame."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.fft import RFFT2, Spectrum, crop, fft_shape, pad_image, psf_to_otf
from lbds.tools.restoration.inputs import Boundary, Psf, as_float_image, per_channel, prepare_psf

__all__ = [
    "UnknownBoundary",
    "frame_mask",
    "richardson_lucy",
    "richardson_lucy_frames",
    "richardson_lucy_grid",
]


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
    rows (columns) only. With ``boundary="pad"`` the scene beyond the frame is unknown
    (:func:`richardson_lucy_grid`).
    """
    transpose = all(k.shape[1] == 1 for k in kernels) and any(k.shape[0] > 1 for k in kernels)
    if transpose:  # vertical PSFs: run the row-wise path on the transposed frames
        kernels = [
            Psf(np.ascontiguousarray(k.values.T), (k.center[1], k.center[0])) for k in kernels
        ]
        frames = [np.ascontiguousarray(f.T) for f in frames]
    kmax = (max(k.shape[0] for k in kernels), max(k.shape[1] for k in kernels))
    shape = fft_shape(frames[0].shape, kmax, boundary, pad_factor=1)
    grids = [pad_image(f, shape) for f in frames]
    observed = frame_mask(frames[0].shape, shape) if boundary == "pad" else None
    f = richardson_lucy_grid(grids, kernels, iterations=iterations, eps=eps, observed=observed)
    out = crop(f, frames[0].shape, frames[0].dtype)
    return np.ascontiguousarray(out.T) if transpose else out


def richardson_lucy_grid(
    grids: Sequence[AnyFloatArray],
    kernels: Sequence[Psf],
    *,
    iterations: int,
    eps: float,
    observed: npt.NDArray[np.bool_] | None,
) -> AnyFloatArray:
    """Richardson-Lucy of registered frames on one periodic FFT grid (frame by frame in turn, as
    :func:`richardson_lucy_frames`), the whole estimate.

    With ``observed`` only those grid pixels are data (Bertero & Boccacci 2005, "A simple method
    for the reduction of boundary effects in the Richardson-Lucy approach to image
    deconvolution"): ``f <- f · Hᵀ(M · g / H f) / Hᵀ M`` with ``M`` their indicator, so the rest
    of the grid converges to what the scene beyond the frame must have been to blur into it, and
    no border is treated differently from another. Without it every grid pixel is data.

    Args:
        grids: ``n`` frames on the grid ``(Ny, Nx)``, their padding filled (it starts the
            estimate).
        kernels: their PSFs.
        observed: ``(Ny, Nx)`` the pixels the frames observed, or None.

    Returns:
        ``(Ny, Nx)`` the estimate on the whole grid.
    """
    shape = grids[0].shape
    dtype = grids[0].dtype
    rows_only = all(k.shape[0] == 1 for k in kernels)
    otf_shape = (1, shape[1]) if rows_only else shape
    # fold the inverse FFT's 1 / N (and the mean over the frames) into the transfer functions
    scale = 1.0 / (shape[1] if rows_only else shape[0] * shape[1])
    otfs = [psf_to_otf(k.values, otf_shape, center=k.center) * scale for k in kernels]
    otf_conjs = [np.conj(otf) for otf in otfs]
    floor = dtype.type(eps)
    gs = [np.maximum(g, 0) for g in grids]
    f: AnyFloatArray = np.array(gs[0] if len(gs) == 1 else np.mean(gs, axis=0, dtype=dtype))
    fft = RFFT2((shape[0], shape[1]), dtype, rows_only=rows_only, normalise=False)
    seen: list[UnknownBoundary] = []
    if observed is not None:
        for g, otf_conj in zip(gs, otf_conjs, strict=True):

            def adjoint(r: AnyFloatArray, c: Spectrum = otf_conj) -> AnyFloatArray:
                spec = fft.forward(r)
                spec *= c
                return fft.inverse(spec)

            seen.append(UnknownBoundary(observed, dtype, adjoint))
            g *= seen[-1].mask
    # four transforms per iteration, all into the reused buffers; frame by frame in turn
    for i in range(iterations):
        n = i % len(gs)
        spec = fft.forward(f)
        spec *= otfs[n]
        reblur = fft.inverse(spec)
        np.maximum(reblur, floor, out=reblur)
        np.divide(gs[n], reblur, out=reblur)
        spec = fft.forward(reblur)
        spec *= otf_conjs[n]
        f *= fft.inverse(spec) if not seen else seen[n].normalised(fft.inverse(spec))
        np.maximum(f, 0, out=f)
    return f


def frame_mask(frame_shape: tuple[int, ...], grid_shape: tuple[int, int]) -> npt.NDArray[np.bool_]:
    """``(Ny, Nx)``: True on a frame ``(H, W)`` at the grid's top-left corner."""
    mask = np.zeros(grid_shape, dtype=bool)
    mask[: frame_shape[0], : frame_shape[1]] = True
    return mask


class UnknownBoundary:
    """Which pixels of an FFT grid are data, and ``Hᵀ M`` to normalise the update by.

    A grid pixel no observed pixel depends on (``Hᵀ M`` ≈ 0: padding beyond the kernels' reach)
    keeps its value: its update is 1.

    Args:
        observed: ``(Ny, Nx)`` the observed pixels ``M``.
        dtype: the grid's float dtype.
        adjoint: ``r -> Hᵀ r`` on the grid (a new or reused array; it is read at once).
    """

    def __init__(
        self,
        observed: npt.NDArray[np.bool_],
        dtype: npt.DTypeLike,
        adjoint: Callable[[AnyFloatArray], AnyFloatArray],
    ) -> None:
        self.mask = observed.astype(dtype)
        weight = adjoint(self.mask)
        reached = weight > 1e-3
        self.inverse_weight = np.where(reached, 1 / np.where(reached, weight, 1), 0).astype(dtype)
        self.unreached = (~reached).astype(dtype)

    def normalised(self, update: AnyFloatArray) -> AnyFloatArray:
        """``update / Hᵀ M`` where the frame reaches, 1 elsewhere (in place)."""
        update *= self.inverse_weight
        update += self.unreached
        return update
