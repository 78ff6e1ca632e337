"""Spatially varying blur: the methods by name, and independent tiles for any method.

:func:`spatially_varying` and :func:`spatially_varying_multi` run the built-in methods on one
global model of the grid's blur (:mod:`~lbds.tools.restoration.varying`); a callable method is
run by :func:`tiled`: each cell of the PSF grid deblurred on its own overlapping tile, the
results blended with a bilinear partition of unity (also the reference ``bench/deblur_speed.py``
compares the global models with).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.filter_flow import blend_windows, grid_axes
from lbds.tools.restoration.inputs import as_float_image
from lbds.tools.restoration.varying import (
    krishnan_fergus_varying,
    multi_image_varying,
    richardson_lucy_varying,
    wiener_varying,
)

__all__ = ["DeblurFn", "spatially_varying", "spatially_varying_multi", "tiled"]

#: How far neighbouring tiles cross-fade, as a fraction of their centres' spacing (1: bilinear).
BLEND = 1.0
#: A single-frame method: ``(blurred, psf, **params) -> restored``.
DeblurFn = Callable[..., AnyFloatArray]
#: A deblurring of tiles: ``(tiles of each frame, their kernels) -> restored tile``.
TileFn = Callable[[list[AnyFloatArray], list[AnyFloatArray]], AnyFloatArray]

_VARYING: dict[str, Callable[..., AnyFloatArray]] = {
    "wiener": wiener_varying,
    "richardson_lucy": richardson_lucy_varying,
    "krishnan_fergus": krishnan_fergus_varying,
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


def tiled(
    deblur_tile: TileFn,
    images: list[AnyFloatArray],
    grids: list[npt.NDArray[Any]],
    centers: npt.NDArray[Any],
    *,
    overlap: int | None = None,
    blend: float = BLEND,
) -> AnyFloatArray:
    """Each grid cell's tile of every image deblurred with its kernels, blended without seams.

    Every cell's tile spans the neighbouring centres (to the image border for the outer cells)
    plus ``overlap`` pixels of context on each side; ``deblur_tile`` restores it on its own,
    and the results are blended with separable weights (:func:`~lbds.tools.restoration.
    filter_flow.blend_windows`; bilinear "hat" weights by default, 1 at the cell's centre, 0 at
    the neighbouring centres), a partition of unity, so the output is continuous across tiles.

    Args:
        deblur_tile: ``(tiles, kernels) -> restored tile``, a tile and a kernel per image.
        images: ``n`` float images of one shape ``(H, W)`` or ``(H, W, C)``.
        grids: ``n`` kernel grids ``(Gy, Gx, kh_i, kw_i)`` on one grid.
        centers: ``(Gy, Gx, 2)`` pixel ``(x, y)``, a rectilinear increasing grid.
        overlap: context in pixels; default twice the largest kernel support (its non-zero
            part, not the array size).
        blend: how far neighbouring tiles cross-fade, a fraction of the centres' spacing.

    Returns:
        The restored image, the images' shape.
    """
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
    blend: float | None = None,
    **params: Any,
) -> AnyFloatArray:
    """Deblur a spatially varying blur, kernel ``psf_grid[i, j]`` valid at ``centers[i, j]``.

    A built-in method by name runs on one global model of the grid's blur
    (:mod:`~lbds.tools.restoration.varying`); a callable runs on independent tiles
    (:func:`tiled`).

    Args:
        method: ``"wiener"``, ``"richardson_lucy"``, ``"krishnan_fergus"`` or a callable
            ``(blurred, psf, **params) -> image``.
        blurred: ``(H, W)`` or ``(H, W, C)`` image.
        psf_grid: ``(Gy, Gx, kh, kw)`` kernels (the split's ``psf/kernels[n]``).
        centers: ``(Gy, Gx, 2)`` pixel centres as ``(x, y)`` = (column, row); the grid must be
            rectilinear (same x down a column, same y along a row, to 0.5 px) and increasing.
        overlap: a callable's tiles' context (:func:`tiled`), the context of Wiener's and
            Krishnan-Fergus' cells (their ``margin``); not for Richardson-Lucy.
        blend: how far neighbouring cells mix; default the method's (the global models'
            :data:`~lbds.tools.restoration.filter_flow.BLEND`, the tiles' bilinear 1).
        **params: forwarded to the method (e.g. ``nsr=...``, ``iterations=...``).

    Returns:
        Restored image of ``blurred``'s shape.
    """
    options: dict[str, Any] = {} if blend is None else {"blend": blend}
    if isinstance(method, str):
        varying = _VARYING.get(method)
        if varying is None:
            raise InputError(
                f"method must be one of {sorted(_VARYING)} or a callable, got {method!r}"
            )
        if overlap is not None:
            if method == "richardson_lucy":
                raise InputError("overlap: Richardson-Lucy's global model has no tiles")
            options["margin"] = overlap
        return varying(blurred, psf_grid, centers, **options, **params)
    img = as_float_image(blurred)
    return tiled(
        lambda ims, ks: method(ims[0], ks[0], **params),
        [img],
        [np.asarray(psf_grid)],
        centers,
        overlap=overlap,
        **options,
    )


def spatially_varying_multi(
    blurred_frames: Sequence[npt.NDArray[Any]],
    psf_grids: Sequence[npt.NDArray[Any]],
    centers: npt.NDArray[Any],
    **params: Any,
) -> AnyFloatArray:
    """:func:`~lbds.tools.restoration.multi_image` under spatially varying blur, on one global
    model (:func:`~lbds.tools.restoration.varying.multi_image_varying`, whose ``params`` these
    are: ``nsr``, ``mode``, ``iterations``, ``blend``, ``margin``, ``boundary``)."""
    return multi_image_varying(blurred_frames, psf_grids, centers, **params)
