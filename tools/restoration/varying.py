"""The restoration methods under a PSF grid's spatially varying blur, on one global model.

Every method runs on the whole padded frame, the uniform method's FFT grid (padded by the grid's
largest kernel support; with ``boundary="pad"`` the padding is the blur of the scene beyond the
frame, estimated band by band along each border with the border cells' kernels,
:func:`~lbds.tools.restoration.boundary.extend_frame_bands`), with the grid's cells computed by
:mod:`~lbds.tools.restoration.filter_flow`:

* :func:`richardson_lucy_varying`, and :func:`multi_image_varying` with ``mode="rl"``:
  Richardson-Lucy (eq. 1.1; ordered subsets over the frames) with the filter-flow blur
  ``H f = Σ_r h_r ⊗ (w_r · f)`` and its adjoint;
* :func:`wiener_varying`, and :func:`multi_image_varying` with ``"select"`` or
  ``"regularised"``: each cell's filter applied to its support and a margin of context, the
  results summed under the cells' windows (``Σ_r w_r · W_r g``);
* :func:`krishnan_fergus_varying`: half-quadratic splitting on the whole frame, the
  x-subproblem solved for each cell's kernel on its region and blended likewise.

With one kernel everywhere each is the uniform method (Richardson-Lucy to rounding; the others
to the margin's truncation of the filter). Against the independent tiles of
:func:`~lbds.tools.restoration.tiling.tiled` (each tile deblurred with its own padding estimate)
no tile needs its own padding, and the cells' pieces are transformed in batches. What each
costs against its uniform version, and how its result compares with the tiles', on a robot
frame: ``bench/deblur_speed.py``.
"""

from __future__ import annotations

import hashlib
import itertools
from collections.abc import Sequence
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.boundary import Band, extend_frame_bands
from lbds.tools.restoration.fft import crop, fft_shape, memo
from lbds.tools.restoration.filter_flow import BLEND, Flow, Regions, grid_axes, grid_cells
from lbds.tools.restoration.inputs import (
    Boundary,
    as_float_frames,
    as_float_image,
    check_nsr,
    per_channel,
    per_channel_frames,
    prepare_psf,
)
from lbds.tools.restoration.krishnan_fergus import (
    MIN_PAD,
    check_parameters,
    gradient_power,
    half_quadratic,
)
from lbds.tools.restoration.multi_image import multi_filters

__all__ = [
    "krishnan_fergus_varying",
    "multi_image_varying",
    "richardson_lucy_varying",
    "wiener_varying",
]

#: Context around each cell for the one-pass and half-quadratic methods, in kernel supports
#: (the largest side), and at least ``MIN_MARGIN`` px: on the robot split's largest blur one
#: support restores Wiener and Krishnan-Fergus within 0.02 dB of two (the independent tiles').
MARGIN_SUPPORTS = 1
MIN_MARGIN = 8
#: The filters' cells cross-fade bilinearly, as the independent tiles do: on the robot split
#: the mix of neighbouring cells' restorations scores up to 0.3 dB above a narrow blend.
FILTER_BLEND = 1.0


class _Grid:
    """A PSF grid's kernels, prepared, and the blur along the frame's borders."""

    def __init__(self, psf_grid: npt.NDArray[Any], dtype: npt.DTypeLike, name: str) -> None:
        grid = np.asarray(psf_grid)
        if grid.ndim != 4:
            raise InputError(f"{name} must be (Gy, Gx, kh, kw), got shape {grid.shape}")
        self.grid = grid
        self.dtype = dtype
        self.shape = (int(grid.shape[0]), int(grid.shape[1]))
        self.kernels = [prepare_psf(k, dtype, name) for k in grid.reshape(-1, *grid.shape[2:])]

    def support(self) -> tuple[int, int]:
        return (max(k.shape[0] for k in self.kernels), max(k.shape[1] for k in self.kernels))

    def extend(
        self,
        frame: AnyFloatArray,
        centers: npt.NDArray[Any],
        shape: tuple[int, int],
        boundary: Boundary,
    ) -> AnyFloatArray:
        """``frame`` on the padded frame ``shape``: each grid row's left and right borders
        (their cells' mean kernel) and each grid column's top and bottom ones extended by the
        blur there (:func:`~lbds.tools.restoration.boundary.extend_frame_bands`)."""
        ys, xs = grid_axes(centers, self.shape)
        g = self.grid

        def bands(coords: npt.NDArray[Any], end: int, edges: list[npt.NDArray[Any]]) -> list[Band]:
            cuts = [0, *(round(0.5 * float(a + b)) for a, b in itertools.pairwise(coords)), end]
            return [
                (cuts[i], cuts[i + 1], prepare_psf(edge, self.dtype))
                for i, edge in enumerate(edges)
            ]

        rows = bands(ys, frame.shape[0], [0.5 * (g[i, 0] + g[i, -1]) for i in range(len(ys))])
        cols = bands(xs, shape[1], [0.5 * (g[0, j] + g[-1, j]) for j in range(len(xs))])
        return extend_frame_bands(frame, rows, cols, shape, boundary)


def _grids(
    psf_grids: Sequence[npt.NDArray[Any]], dtype: npt.DTypeLike
) -> tuple[list[_Grid], tuple[int, int]]:
    """The prepared grids, all on one grid, and their largest kernel support."""
    names = (
        ["psf_grid"] if len(psf_grids) == 1 else [f"psf_grids[{i}]" for i in range(len(psf_grids))]
    )
    grids = [_Grid(g, dtype, name) for g, name in zip(psf_grids, names, strict=True)]
    for i, g in enumerate(grids):
        if g.shape != grids[0].shape:
            raise InputError(f"psf_grids[{i}] has grid {g.shape}, expected {grids[0].shape}")
    supports = [g.support() for g in grids]
    return grids, (max(s[0] for s in supports), max(s[1] for s in supports))


def _digest(grids: list[_Grid], centers: npt.NDArray[Any]) -> bytes:
    """What identifies the grids' filters: their kernels, centres and dtype."""
    digest = hashlib.blake2b(digest_size=20)
    for g in grids:
        digest.update(f"{g.grid.shape} {np.dtype(g.dtype)}".encode())
        digest.update(np.ascontiguousarray(g.grid, dtype=np.float64).data)
    digest.update(np.ascontiguousarray(centers, dtype=np.float64).data)
    return digest.digest()


def _margin(support: tuple[int, int], margin: int | None) -> tuple[int, int]:
    if margin is not None:
        if margin < 0:
            raise InputError(f"margin must be >= 0, got {margin}")
        return (margin, margin)
    m = max(MIN_MARGIN, MARGIN_SUPPORTS * max(support))
    return (m, m)


def richardson_lucy_varying(
    blurred: npt.NDArray[Any],
    psf_grid: npt.NDArray[Any],
    centers: npt.NDArray[Any],
    *,
    iterations: int = 30,
    blend: float = BLEND,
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
            (:func:`~lbds.tools.restoration.filter_flow.blend_windows`; 1 = bilinear).
        eps: lower bound of the re-blurred estimate in the ratio.
        boundary: as :func:`~lbds.tools.restoration.richardson_lucy`.

    Returns:
        The restored image, ``blurred``'s shape and float dtype.
    """
    img = as_float_image(blurred)
    return per_channel(
        lambda ch: _rl_frames([ch], [psf_grid], centers, iterations, blend, eps, boundary), img
    )


def _rl_frames(
    frames: list[AnyFloatArray],
    psf_grids: Sequence[npt.NDArray[Any]],
    centers: npt.NDArray[Any],
    iterations: int,
    blend: float,
    eps: float,
    boundary: Boundary,
) -> AnyFloatArray:
    """Richardson-Lucy of registered one-channel frames, ordered subsets (iteration ``i`` with
    frame ``i mod n``), each frame under its own grid's filter flow."""
    if iterations < 0:
        raise InputError(f"iterations must be >= 0, got {iterations}")
    if not eps > 0:
        raise InputError(f"eps must be > 0, got {eps}")
    dtype = frames[0].dtype
    grids, support = _grids(psf_grids, dtype)
    shape = fft_shape(frames[0].shape, support, boundary, pad_factor=1)
    cells = grid_cells(shape, frames[0].shape, centers, grids[0].shape, blend, dtype)
    flows = [Flow(shape, cells, g.kernels, dtype) for g in grids]
    gs = [
        np.maximum(g.extend(f, centers, shape, boundary), 0)
        for f, g in zip(frames, grids, strict=True)
    ]
    f: AnyFloatArray = np.array(gs[0] if len(gs) == 1 else np.mean(gs, axis=0, dtype=dtype))
    floor = dtype.type(eps)
    reblur = np.empty(shape, dtype=dtype)
    correction = np.empty(shape, dtype=dtype)
    for i in range(iterations):
        n = i % len(gs)
        flows[n].blur(f, reblur)
        np.maximum(reblur, floor, out=reblur)
        np.divide(gs[n], reblur, out=reblur)
        f *= flows[n].adjoint(reblur, correction)
        np.maximum(f, 0, out=f)
    return crop(f, frames[0].shape, dtype)


def _filtered(
    frames: list[AnyFloatArray],
    grids: list[_Grid],
    centers: npt.NDArray[Any],
    regions: Regions,
    shape: tuple[int, int],
    boundary: Boundary,
    filters: list[list[npt.NDArray[Any]]],
) -> AnyFloatArray:
    """``Σ_r w_r · Σ_i F_ri G_ri``: frame ``i``'s region spectra times ``filters[i]``."""
    total: list[npt.NDArray[Any]] | None = None
    for frame, grid, frame_filters in zip(frames, grids, filters, strict=True):
        spectra = regions.spectra(grid.extend(frame, centers, shape, boundary))
        for spec, filt in zip(spectra, frame_filters, strict=True):
            spec *= filt
        total = spectra if total is None else [a + b for a, b in zip(total, spectra, strict=True)]
    assert total is not None
    out = regions.blend(total, np.empty(shape, dtype=frames[0].dtype))
    return crop(out, frames[0].shape, frames[0].dtype)


def wiener_varying(
    blurred: npt.NDArray[Any],
    psf_grid: npt.NDArray[Any],
    centers: npt.NDArray[Any],
    *,
    nsr: float,
    blend: float = FILTER_BLEND,
    margin: int | None = None,
    boundary: Boundary = "pad",
) -> AnyFloatArray:
    """Wiener deconvolution (eq. 1.2) under a PSF grid's spatially varying blur.

    Args:
        blurred, psf_grid, centers: as :func:`richardson_lucy_varying`.
        nsr: as :func:`~lbds.tools.restoration.wiener`.
        blend: as :func:`richardson_lucy_varying`; default ``FILTER_BLEND`` (bilinear).
        margin: context around each cell (px) on every side; default ``MARGIN_SUPPORTS``
            times the grid's largest kernel side, at least ``MIN_MARGIN``.
        boundary: as :func:`~lbds.tools.restoration.wiener`.

    Returns:
        The restored image, ``blurred``'s shape and float dtype.
    """
    return multi_image_varying(
        [blurred], [psf_grid], centers, nsr=nsr, mode="regularised", blend=blend, margin=margin,
        boundary=boundary,
    )  # fmt: skip


def multi_image_varying(
    blurred_frames: Sequence[npt.NDArray[Any]],
    psf_grids: Sequence[npt.NDArray[Any]],
    centers: npt.NDArray[Any],
    *,
    nsr: float = 1e-3,
    mode: Literal["select", "regularised", "rl"] = "select",
    iterations: int = 30,
    blend: float | None = None,
    margin: int | None = None,
    boundary: Boundary = "pad",
) -> AnyFloatArray:
    """:func:`~lbds.tools.restoration.multi_image` under spatially varying blur.

    Args:
        blurred_frames: ``n`` registered frames of one shape.
        psf_grids: ``n`` kernel grids ``(Gy, Gx, kh_i, kw_i)``, all on the same grid.
        centers: ``(Gy, Gx, 2)`` pixel ``(x, y)`` shared by the grids.
        nsr, mode, iterations, boundary: as :func:`~lbds.tools.restoration.multi_image`.
        blend: as :func:`richardson_lucy_varying`; default ``BLEND`` for ``"rl"``, else
            ``FILTER_BLEND``.
        margin: as :func:`wiener_varying` (``"select"`` and ``"regularised"``).

    Returns:
        Restored image of the frames' shape.
    """
    if len(blurred_frames) == 0 or len(psf_grids) != len(blurred_frames):
        raise InputError(
            f"need one psf grid per frame: {len(psf_grids)} psf_grids, "
            f"{len(blurred_frames)} blurred_frames"
        )
    if mode not in ("select", "regularised", "rl"):
        raise InputError(f"mode must be 'select', 'regularised' or 'rl', got {mode!r}")
    check_nsr(nsr)
    frames = as_float_frames(blurred_frames)
    dtype = np.result_type(*frames)
    frames = [f.astype(dtype, copy=False) for f in frames]
    if mode == "rl":
        rl_blend, eps = BLEND if blend is None else blend, 1e-7
        return per_channel_frames(
            lambda chs: _rl_frames(chs, psf_grids, centers, iterations, rl_blend, eps, boundary),
            frames,
        )
    grids, support = _grids(psf_grids, dtype)
    shape = fft_shape(frames[0].shape[:2], support, boundary)
    cell_blend = FILTER_BLEND if blend is None else blend
    cells = grid_cells(shape, frames[0].shape[:2], centers, grids[0].shape, cell_blend, dtype)
    regions = Regions(shape, cells, _margin(support, margin), dtype)

    def make() -> list[list[npt.NDArray[Any]]]:
        otfs = [regions.transfer_functions(g.kernels) for g in grids]  # [frame][group]
        per_group = [
            multi_filters(np.stack([o[q] for o in otfs]), nsr, mode)
            for q in range(len(regions.groups))
        ]
        return [[f[i] for f in per_group] for i in range(len(frames))]

    key = ("multi varying", _digest(grids, centers), shape, regions.margin, cell_blend, nsr, mode)
    filters = memo(key, make)
    return per_channel_frames(
        lambda chs: _filtered(chs, grids, centers, regions, shape, boundary, filters), frames
    )


def krishnan_fergus_varying(
    blurred: npt.NDArray[Any],
    psf_grid: npt.NDArray[Any],
    centers: npt.NDArray[Any],
    *,
    lam: float = 2000.0,
    alpha: float = 2.0 / 3.0,
    beta0: float = 1.0,
    beta_rate: float = 2.0 * np.sqrt(2.0),
    beta_max: float = 256.0,
    inner_iterations: int = 1,
    blend: float = FILTER_BLEND,
    margin: int | None = None,
    boundary: Boundary = "pad",
) -> AnyFloatArray:
    """Krishnan-Fergus under a PSF grid's spatially varying blur (module docstring).

    Args:
        blurred, psf_grid, centers: as :func:`richardson_lucy_varying`.
        lam, alpha, beta0, beta_rate, beta_max, inner_iterations, boundary: as
            :func:`~lbds.tools.restoration.krishnan_fergus`.
        blend: as :func:`wiener_varying`.
        margin: as :func:`wiener_varying`.

    Returns:
        The restored image, ``blurred``'s shape and float dtype.
    """
    betas = check_parameters(lam, alpha, beta0, beta_rate, beta_max, inner_iterations)
    img = as_float_image(blurred)
    dtype = img.dtype
    grids, support = _grids([psf_grid], dtype)
    grid = grids[0]
    shape = fft_shape(img.shape[:2], support, boundary, min_pad=MIN_PAD)
    cells = grid_cells(shape, img.shape[:2], centers, grid.shape, blend, dtype)
    regions = Regions(shape, cells, _margin(support, margin), dtype)

    def make() -> tuple[list[Any], list[Any], list[Any]]:
        otfs = regions.transfer_functions(grid.kernels)
        powers = [(o.real**2 + o.imag**2).astype(dtype) for o in otfs]
        return otfs, powers, [gradient_power(group.size, dtype) for group in regions.groups]

    key = ("krishnan varying", _digest(grids, centers), shape, regions.margin, blend)
    otfs, otf_power, grad_power = memo(key, make)

    def one(ch: AnyFloatArray) -> AnyFloatArray:
        g = grid.extend(ch, centers, shape, boundary)
        numer_data = [np.conj(o) * s for o, s in zip(otfs, regions.spectra(g), strict=True)]
        x = np.empty(shape, dtype=dtype)

        def solve(div: AnyFloatArray, gamma: float) -> AnyFloatArray:
            gamma_t = dtype.type(gamma)
            spectra = regions.spectra(div)
            for spec, nd, op, gp in zip(spectra, numer_data, otf_power, grad_power, strict=True):
                spec *= gamma_t
                spec += nd
                spec /= op + gamma_t * gp
            return regions.blend(spectra, x)

        out = half_quadratic(
            g.copy(), solve, lam=lam, alpha=alpha, betas=betas, inner_iterations=inner_iterations
        )
        return crop(out, ch.shape, ch.dtype)

    return per_channel(one, img)
