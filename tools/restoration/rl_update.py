"""Richardson-Lucy's multiplicative update (thesis eq. 1.1) on one periodic FFT grid.

The loop every R-L variant runs once its frames are on a grid: :func:`richardson_lucy_grid`, one
or more registered frames (ordered subsets), optionally with only some grid pixels observed
(:class:`UnknownBoundary`, what :mod:`~lbds.tools.restoration.boundary` uses to estimate the
scene beyond a frame).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np
import numpy.typing as npt

from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.fft import RFFT2, Spectrum, psf_to_otf
from lbds.tools.restoration.inputs import Psf

__all__ = ["UnknownBoundary", "richardson_lucy_grid"]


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
