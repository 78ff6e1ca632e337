"""Spatially varying blur: overlapping tiles, one kernel each, blended without seams.

Each cell of a PSF grid is deblurred on its own tile and the results are blended with a
bilinear partition of unity (:func:`spatially_varying`, :func:`spatially_varying_multi`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.filter_flow import blend_windows, grid_axes
from lbds.tools.restoration.inputs import as_float_frames, as_float_image
from lbds.tools.restoration.krishnan_fergus import krishnan_fergus
from lbds.tools.restoration.multi_image import multi_image
from lbds.tools.restoration.richardson_lucy import richardson_lucy
from lbds.tools.restoration.wiener import wiener

__all__ = ["DeblurFn", "spatially_varying", "spatially_varying_multi"]

#: How far neighbouring tiles cross-fade, as a fraction of their centres' spacing (1: bilinear).
BLEND = 1.0
#: A single-frame method: ``(blurred, psf, **params) -> restored``.
DeblurFn = Callable[..., AnyFloatArray]

_METHODS: dict[str, DeblurFn] = {
    "wiener": wiener,
    "richardson_lucy": richardson_lucy,
    "krishnan_fergus": krishnan_fergus,
}


def _support_px(grids: list[npt.NDArray[Any]]) -> int:
    """The largest side of any kernel's support (its non-zero part, centre included).

    A split stores every kernel of a frame in one array size, the largest blur's (37 px on the
    robot split, where most supports are 3-6 px): the tiles' context follows the support.
    """
    support = 1
    for grid in grids:
        g = np.asarray(grid)
        kh, kw = g.shape[2:]
        nonzero = g.reshape(-1, kh, kw) != 0
        rows = np.flatnonzero(nonzero.any(axis=(0, 2)))
        cols = np.flatnonzero(nonzero.any(axis=(0, 1)))
        if rows.size == 0:
            continue
        # symmetric about the centre pixel, as the kernels are applied (inputs.prepare_psf)
        half_h = max(kh // 2 - int(rows[0]), int(rows[-1]) - kh // 2)
        half_w = max(kw // 2 - int(cols[0]), int(cols[-1]) - kw // 2)
        support = max(support, 2 * half_h + 1, 2 * half_w + 1)
    return support


def _tiled(
    deblur_tile: Callable[[list[AnyFloatArray], list[AnyFloatArray]], AnyFloatArray],
    images: list[AnyFloatArray],
    grids: list[npt.NDArray[Any]],
    centers: npt.NDArray[Any],
    overlap: int | None,
    blend: float,
) -> AnyFloatArray:
    grid0 = np.asarray(grids[0])
    if grid0.ndim != 4:
        raise InputError(f"psf_grid must be (Gy, Gx, kh, kw), got shape {grid0.shape}")
    for i, g in enumerate(grids):
        if np.asarray(g).shape[:2] != grid0.shape[:2]:
            raise InputError(
                f"psf_grids[{i}] has grid {np.asarray(g).shape[:2]}, expected {grid0.shape[:2]}"
            )
    gy, gx = grid0.shape[:2]
    h, w = images[0].shape[:2]
    margin = 2 * _support_px(grids) if overlap is None else int(overlap)
    if margin < 0:
        raise InputError(f"overlap must be >= 0, got {overlap}")
    if gy == 1 and gx == 1:
        return deblur_tile(images, [np.asarray(g)[0, 0] for g in grids])
    ys, xs = grid_axes(centers, (gy, gx))
    wy_all = blend_windows(ys, h, blend)
    wx_all = blend_windows(xs, w, blend)
    out: AnyFloatArray | None = None
    for i in range(gy):
        rows = np.flatnonzero(wy_all[i] > 0)
        if rows.size == 0:
            continue
        r0, r1 = int(rows[0]), int(rows[-1]) + 1
        for j in range(gx):
            cols = np.flatnonzero(wx_all[j] > 0)
            if cols.size == 0:
                continue
            c0, c1 = int(cols[0]), int(cols[-1]) + 1
            t0, t1 = max(0, r0 - margin), min(h, r1 + margin)
            s0, s1 = max(0, c0 - margin), min(w, c1 + margin)
            tiles = [im[t0:t1, s0:s1] for im in images]
            res = deblur_tile(tiles, [np.asarray(g)[i, j] for g in grids])
            if out is None:
                out = np.zeros(images[0].shape, dtype=res.dtype)
            weight = (wy_all[i, r0:r1, None] * wx_all[j, None, c0:c1]).astype(res.dtype)
            part = res[r0 - t0 : r1 - t0, c0 - s0 : c1 - s0]
            if part.ndim == 3:
                out[r0:r1, c0:c1] += part * weight[..., None]
            else:
                out[r0:r1, c0:c1] += part * weight
    assert out is not None
    return out


def spatially_varying(
    method: str | DeblurFn,
    blurred: npt.NDArray[Any],
    psf_grid: npt.NDArray[Any],
    centers: npt.NDArray[Any],
    *,
    overlap: int | None = None,
    blend: float = BLEND,
    **params: Any,
) -> AnyFloatArray:
    """Deblur a spatially varying blur with one kernel per grid cell, without seams.

    Kernel ``psf_grid[i, j]`` is valid at pixel ``centers[i, j]``. Every cell's tile spans the
    neighbouring centres (to the image border for the outer cells) plus ``overlap`` pixels of
    context on each side; it is deblurred on its own with its kernel, and the results are
    blended with separable bilinear "hat" weights (1 at the cell's centre, 0 at the neighbouring
    centres, constant beyond the outer centres). These weights sum to 1 at every pixel (a
    partition of unity), so the output is continuous across tiles.

    Args:
        method: ``"wiener"``, ``"richardson_lucy"``, ``"krishnan_fergus"`` or a callable
            ``(blurred, psf, **params) -> image``.
        blurred: ``(H, W)`` or ``(H, W, C)`` image.
        psf_grid: ``(Gy, Gx, kh, kw)`` kernels (the split's ``psf/kernels[n]``).
        centers: ``(Gy, Gx, 2)`` pixel centres as ``(x, y)`` = (column, row); the grid must be
            rectilinear (same x down a column, same y along a row, to 0.5 px) and increasing.
        overlap: context margin in pixels around each tile; default twice the largest kernel
            support (its non-zero part, not the array size).
        **params: forwarded to the method (e.g. ``nsr=...``, ``iterations=...``).

    Returns:
        Restored image of ``blurred``'s shape.
    """
    fn = _resolve_method(method)
    img = as_float_image(blurred)
    grid = np.asarray(psf_grid)
    return _tiled(
        lambda ims, ks: fn(ims[0], ks[0], **params), [img], [grid], centers, overlap, blend
    )


def spatially_varying_multi(
    blurred_frames: Sequence[npt.NDArray[Any]],
    psf_grids: Sequence[npt.NDArray[Any]],
    centers: npt.NDArray[Any],
    *,
    overlap: int | None = None,
    blend: float = BLEND,
    **params: Any,
) -> AnyFloatArray:
    """:func:`multi_image` on overlapping tiles, for spatially varying blur.

    Args:
        blurred_frames: ``n`` registered frames of one shape.
        psf_grids: ``n`` kernel grids ``(Gy, Gx, kh_i, kw_i)``, all on the same grid.
        centers: ``(Gy, Gx, 2)`` ``(x, y)`` centres shared by all grids (see
            :func:`spatially_varying`).
        overlap: context margin in pixels; default twice the largest kernel support.
        **params: forwarded to :func:`multi_image` (``nsr``, ``mode``, ``iterations``,
            ``boundary``).

    Returns:
        Restored image of the frames' shape.
    """
    if len(blurred_frames) == 0 or len(psf_grids) != len(blurred_frames):
        raise InputError(
            f"need one psf grid per frame: {len(psf_grids)} psf_grids, "
            f"{len(blurred_frames)} blurred_frames"
        )
    frames = as_float_frames(blurred_frames)
    grids = [np.asarray(g) for g in psf_grids]
    return _tiled(
        lambda ims, ks: multi_image(ims, ks, **params), frames, grids, centers, overlap, blend
    )


def _resolve_method(method: str | DeblurFn) -> DeblurFn:
    if callable(method):
        return method
    try:
        return _METHODS[method]
    except KeyError:
        raise InputError(
            f"method must be one of {sorted(_METHODS)} or a callable, got {method!r}"
        ) from None
