"""Spatially varying Richardson-Lucy on one global blur model, applied tile by tile.

The blur of a PSF grid is modelled as an overlap-add of windowed convolutions (Nagy & O'Leary
1998; Hirsch et al. 2010, "efficient filter flow")::

    H f = Σ_r  h_r ⊗ (w_r · f)

where ``w_r`` are the grid's blending windows (a partition of unity, :func:`blend_windows`) and
``h_r`` the cell's kernel: a point at ``q`` is blurred by the windows' mix of the neighbouring
kernels, so the PSF changes continuously across the frame. Each term is computed on its window's
support only, by FFTs of that support plus the kernel (each tile transformed at its own size,
its kernel's transform computed once), and the adjoint ``Hᵀ r = Σ_r w_r · (h_r* ⋆ r)`` likewise.
Richardson-Lucy (eq. 1.1) then runs on the whole frame, ``f <- f · Hᵀ(g / H f)``: unlike
deblurring tiles independently and blending the results (:mod:`.tiling`), no tile needs context
beyond its window, and no tile edge can ring into the result.

The frame is padded as the uniform :func:`~lbds.tools.restoration.richardson_lucy` pads it (one
kernel support; by default with the blur of the scene beyond it, here by the grid's mean kernel,
:mod:`~lbds.tools.restoration.boundary`) and the terms wrap around the padded frame, so with one
kernel everywhere this *is* the uniform method (to rounding), and ``Hᵀ 1 = 1``.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.fft as sfft

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.boundary import extend_frame
from lbds.tools.restoration.fft import RFFT2, crop, fft_shape
from lbds.tools.restoration.inputs import Boundary, Psf, as_float_image, per_channel, prepare_psf

__all__ = ["blend_windows", "grid_axes", "richardson_lucy_varying"]


def grid_axes(
    centers: npt.NDArray[Any], grid_shape: tuple[int, int]
) -> tuple[npt.NDArray[np.float64], npt.NDArray[np.float64]]:
    """The grid's row ``y`` (Gy,) and column ``x`` (Gx,) of ``centers`` (Gy, Gx, 2) pixel (x, y).

    Raises:
        InputError: a grid that is not rectilinear (to 0.5 px) and increasing.
    """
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


def blend_windows(coords: npt.NDArray[np.float64], n: int, blend: float) -> npt.NDArray[np.float64]:
    """(G, n) partition of unity over pixel positions 0..n-1, one window per grid centre.

    Neighbouring cells cross-fade linearly over ``blend`` times their centres' spacing, centred
    on the midpoint between them; elsewhere a cell's window is 1 inside it and 0 outside, and
    the outer cells' windows stay 1 out to the border. ``blend=1`` is the bilinear "hat" (1 at
    a centre, 0 at the neighbouring centres).

    Raises:
        InputError: ``blend`` outside ``(0, 1]``.
    """
    if not 0 < blend <= 1:
        raise InputError(f"blend must be in (0, 1], got {blend}")
    pos = np.arange(n, dtype=np.float64)
    # past[i]: 0 before the boundary between centres i and i + 1, 1 after it, a ramp across it
    past = [
        np.clip((pos - 0.5 * (a + b)) / (blend * (b - a)) + 0.5, 0.0, 1.0)
        for a, b in itertools.pairwise(coords)
    ]
    return np.stack([u - v for u, v in zip([np.ones(n), *past], [*past, np.zeros(n)], strict=True)])


def padded_windows(
    coords: npt.NDArray[np.float64], length: int, padded: int, blend: float
) -> npt.NDArray[np.float64]:
    """(G, padded) windows of one axis of the padded frame, a partition of unity around it.

    Over the frame's ``length`` pixels they are :func:`blend_windows`; across the padding the
    last cell cross-fades linearly into the first, so that the terms see the padded frame as the
    periodic image it is (the padding itself runs from the frame's far edge into its near one).
    """
    windows = blend_windows(coords, length, blend)
    if padded > length:
        t = (np.arange(padded - length) + 0.5) / (padded - length)
        pad = np.zeros((len(coords), padded - length))
        pad[-1] += 1.0 - t
        pad[0] += t
        windows = np.concatenate([windows, pad], axis=1)
    return windows


def _cyclic_support(window: npt.NDArray[np.float64]) -> tuple[int, int]:
    """``(start, length)`` of the one run of positive values of ``window`` seen as cyclic."""
    inside = window > 0
    if inside.all():
        return 0, len(window)
    outside = np.flatnonzero(~inside)
    if inside[0] and inside[-1]:  # the run wraps: it starts after the last gap
        return int(outside[-1]) + 1 - len(window), len(window) - len(outside)
    found = np.flatnonzero(inside)
    return int(found[0]), len(found)


def _wrapped(start: int, length: int, n: int) -> list[tuple[slice, slice]]:
    """Indices ``start .. start + length - 1`` modulo ``n`` as ``(frame slice, term slice)``
    pieces (one when nothing wraps)."""
    pieces = []
    done, at = 0, start % n
    while done < length:
        take = min(length - done, n - at)
        pieces.append((slice(at, at + take), slice(done, done + take)))
        done, at = done + take, 0
    return pieces


Pieces = list[tuple[tuple[slice, slice], tuple[slice, slice]]]


@dataclass
class _Term:
    """One grid cell's term: its window on its support, its kernel's transform, and where the
    support and the full convolution lie in the (cyclic) padded frame."""

    window: AnyFloatArray  # (h, w) on the support
    support: Pieces  # frame ⇄ window pieces
    otf: npt.NDArray[Any]  # the kernel zero-padded at the top-left, transformed
    otf_conj: npt.NDArray[Any]
    fft: RFFT2  # of the term's own size, shared by the terms of that size
    out_shape: tuple[int, int]  # support + kernel - 1
    spread: Pieces  # frame ⇄ full convolution pieces


def _pieces(rows: tuple[int, int], cols: tuple[int, int], shape: tuple[int, int]) -> Pieces:
    ys, xs = _wrapped(*rows, shape[0]), _wrapped(*cols, shape[1])
    return [((fy, fx), (ty, tx)) for fy, ty in ys for fx, tx in xs]


def flow_terms(
    shape: tuple[int, int],
    kernels: list[list[Psf]],
    wy: npt.NDArray[np.float64],
    wx: npt.NDArray[np.float64],
    dtype: npt.DTypeLike,
) -> list[_Term]:
    transforms: dict[tuple[int, int], RFFT2] = {}
    terms = []
    for i, row in enumerate(kernels):
        r0, h = _cyclic_support(wy[i])
        for j, k in enumerate(row):
            c0, w = _cyclic_support(wx[j])
            kh, kw = k.shape
            out_shape = (h + kh - 1, w + kw - 1)
            size = (
                sfft.next_fast_len(out_shape[0], real=True),
                sfft.next_fast_len(out_shape[1], real=True),
            )
            if size not in transforms:
                transforms[size] = RFFT2(size, dtype)
            fft = transforms[size]
            padded = np.zeros(size, dtype=dtype)
            padded[:kh, :kw] = k.values
            otf = fft.forward(padded).copy()
            wy_i = wy[i, np.arange(r0, r0 + h) % shape[0]]
            wx_j = wx[j, np.arange(c0, c0 + w) % shape[1]]
            terms.append(
                _Term(
                    window=(wy_i[:, None] * wx_j[None, :]).astype(dtype),
                    support=_pieces((r0, h), (c0, w), shape),
                    otf=otf,
                    otf_conj=np.conj(otf),
                    fft=fft,
                    out_shape=out_shape,
                    spread=_pieces(
                        (r0 - k.center[0], out_shape[0]), (c0 - k.center[1], out_shape[1]), shape
                    ),
                )
            )
    return terms


def apply_flow(f: AnyFloatArray, terms: list[_Term], out: AnyFloatArray) -> AnyFloatArray:
    """``out = H f`` (module docstring), the terms wrapping around the frame."""
    out.fill(0)
    for t in terms:
        fft = t.fft
        fft.real.fill(0)
        for frame_part, term_part in t.support:
            np.multiply(f[frame_part], t.window[term_part], out=fft.real[term_part])
        spec = fft.forward(fft.real)
        spec *= t.otf
        full = fft.inverse(spec)
        for frame_part, term_part in t.spread:
            out[frame_part] += full[term_part]
    return out


def apply_flow_adjoint(r: AnyFloatArray, terms: list[_Term], out: AnyFloatArray) -> AnyFloatArray:
    """``out = Hᵀ r``: each term's correlation with its kernel, windowed, summed."""
    out.fill(0)
    for t in terms:
        fft = t.fft
        fft.real.fill(0)
        for frame_part, term_part in t.spread:
            fft.real[term_part] = r[frame_part]
        spec = fft.forward(fft.real)
        spec *= t.otf_conj
        correlation = fft.inverse(spec)
        for frame_part, term_part in t.support:
            out[frame_part] += correlation[term_part] * t.window[term_part]
    return out


def richardson_lucy_varying(
    blurred: npt.NDArray[Any],
    psf_grid: npt.NDArray[Any],
    centers: npt.NDArray[Any],
    *,
    iterations: int = 30,
    blend: float = 0.25,
    eps: float = 1e-7,
    boundary: Boundary = "pad",
) -> AnyFloatArray:
    """Richardson-Lucy under the spatially varying blur of a PSF grid (module docstring).

    Args:
        blurred: ``(H, W)`` or ``(H, W, C)`` image, >= 0.
        psf_grid: ``(Gy, Gx, kh, kw)`` kernels, ``psf_grid[i, j]`` valid at ``centers[i, j]``.
        centers: ``(Gy, Gx, 2)`` pixel ``(x, y)``, a rectilinear increasing grid.
        iterations: multiplicative updates (>= 0).
        blend: how far neighbouring cells' kernels mix, a fraction of the centres' spacing
            (:func:`blend_windows`; 1 = bilinear, the smoothest and 2-3 times the work).
        eps: lower bound of the re-blurred estimate in the ratio.
        boundary: as :func:`~lbds.tools.restoration.richardson_lucy` (``"pad"``: the padding is
            the blur of the scene beyond the frame, :mod:`~lbds.tools.restoration.boundary`).

    Returns:
        The restored image, ``blurred``'s shape and float dtype.
    """
    if iterations < 0:
        raise InputError(f"iterations must be >= 0, got {iterations}")
    img = as_float_image(blurred)
    grid = np.asarray(psf_grid)
    if grid.ndim != 4:
        raise InputError(f"psf_grid must be (Gy, Gx, kh, kw), got shape {grid.shape}")
    ys, xs = grid_axes(centers, grid.shape[:2])
    kernels = [[prepare_psf(k, img.dtype) for k in row] for row in grid]
    kmax = (
        max(k.shape[0] for row in kernels for k in row),
        max(k.shape[1] for row in kernels for k in row),
    )
    shape = fft_shape(img.shape[:2], kmax, boundary, pad_factor=1)
    height, width = img.shape[:2]
    terms = flow_terms(
        shape,
        kernels,
        padded_windows(ys, height, shape[0], blend),
        padded_windows(xs, width, shape[1], blend),
        img.dtype,
    )
    floor = img.dtype.type(eps)
    correction = np.empty(shape, dtype=img.dtype)
    # the scene beyond the frame blurred by the grid's mean kernel (the border cells' own would
    # differ by a little more than the extension's own error)
    mean_psf = prepare_psf(grid.mean(axis=(0, 1)), img.dtype)

    def one(channel: AnyFloatArray) -> AnyFloatArray:
        g = np.maximum(extend_frame(channel, mean_psf, shape, boundary), 0)
        f = g.copy()
        reblur = np.empty_like(g)
        for _ in range(iterations):
            apply_flow(f, terms, reblur)
            np.maximum(reblur, floor, out=reblur)
            np.divide(g, reblur, out=reblur)
            f *= apply_flow_adjoint(reblur, terms, correction)
            np.maximum(f, 0, out=f)
        return crop(f, channel.shape, img.dtype)

    return per_channel(one, img)
