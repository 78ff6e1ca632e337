"""A PSF grid's spatially varying blur as one global model, computed cell by cell.

The blur of a PSF grid is modelled as an overlap-add of windowed convolutions (Nagy & O'Leary
1998; Hirsch et al. 2010, "efficient filter flow")::

    H f = Σ_r  h_r ⊗ (w_r · f)

where ``w_r`` are the grid's blending windows (a partition of unity, :func:`blend_windows`) and
``h_r`` the cell's kernel: a point at ``q`` is blurred by the windows' mix of the neighbouring
kernels, so the PSF changes continuously across the frame. The frame is the padded, periodic
FFT grid of the uniform methods (:mod:`~lbds.tools.restoration.boundary`), so with one kernel
everywhere ``H`` *is* the uniform blur (to rounding).

Each term lives on its window's support only (:func:`grid_cells`), and the terms of one size are
transformed together (one batched FFT per size, :class:`~lbds.tools.restoration.fft.RFFT2`), so
an operator costs about one FFT of the frame times the terms' total area over the frame's (1.2
for a 5 × 7 grid of robot kernels with the default ``blend``, 1.8 with 0.25):

* :class:`Flow` -- ``H`` and ``Hᵀ r = Σ_r w_r · (h_r* ⋆ r)`` (the Richardson-Lucy methods);
* :class:`Regions` -- each cell's support with a margin of context, as spectra, and the windowed
  sum of the filtered regions back into one frame (the one-pass and half-quadratic methods:
  Wiener, multi-image, Krishnan-Fergus: each cell's filter where its window is).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import numpy.typing as npt
import scipy.fft as sfft

from lbds.schemas.errors import InputError
from lbds.tools.arrays import AnyFloatArray
from lbds.tools.restoration.fft import RFFT2, threads
from lbds.tools.restoration.inputs import Psf

__all__ = [
    "BLEND",
    "Cell",
    "Flow",
    "Regions",
    "blend_windows",
    "grid_axes",
    "grid_cells",
    "padded_windows",
]

#: How far neighbouring cells' kernels mix in Richardson-Lucy's blur, a fraction of their
#: centres' spacing. 0 cuts at the midpoints, so the supports tile the frame and nothing is
#: weighted: on the robot split's largest blur (5 × 7 grid, up to 29 px) 0.07 dB below 0.25,
#: whose terms are 1.5 times as large (``bench/deblur_speed.py``).
BLEND = 0.0

Spectrum = npt.NDArray[np.complexfloating[Any, Any]]
Pieces = list[tuple[tuple[slice, slice], tuple[slice, slice]]]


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


def _check_blend(blend: float) -> None:
    if not 0 <= blend <= 1:
        raise InputError(f"blend must be in [0, 1], got {blend}")


def _ramp(offset: npt.NDArray[np.float64], width: float) -> npt.NDArray[np.float64]:
    """0 before ``offset`` 0, 1 after it: linear over ``width`` centred on it, a step if 0."""
    if width == 0:
        return (offset >= 0).astype(np.float64)
    return np.clip(offset / width + 0.5, 0.0, 1.0)


def blend_windows(coords: npt.NDArray[np.float64], n: int, blend: float) -> npt.NDArray[np.float64]:
    """(G, n) partition of unity over pixel positions 0..n-1, one window per grid centre.

    Neighbouring cells cross-fade linearly over ``blend`` times their centres' spacing, centred
    on the midpoint between them; elsewhere a cell's window is 1 inside it and 0 outside, and
    the outer cells' windows stay 1 out to the border. ``blend=1`` is the bilinear "hat" (1 at
    a centre, 0 at the neighbouring centres), ``blend=0`` cuts at the midpoints.

    Raises:
        InputError: ``blend`` outside ``[0, 1]``.
    """
    _check_blend(blend)
    pos = np.arange(n, dtype=np.float64)
    # past[i]: 0 before the boundary between centres i and i + 1, 1 after it, a ramp across it
    past = [_ramp(pos - 0.5 * (a + b), blend * (b - a)) for a, b in itertools.pairwise(coords)]
    return np.stack([u - v for u, v in zip([np.ones(n), *past], [*past, np.zeros(n)], strict=True)])


def padded_windows(
    coords: npt.NDArray[np.float64], length: int, padded: int, blend: float
) -> npt.NDArray[np.float64]:
    """(G, padded) windows of one axis of the padded frame, a partition of unity around it.

    Over the frame's ``length`` pixels they are :func:`blend_windows`; across the padding the
    last cell cross-fades into the first (the padding runs from the frame's far edge into its
    near one, as the periodic grid joins them), linearly over ``blend`` times the centres' mean
    spacing (at most the padding) in the padding's middle, so each outer cell takes half of it.
    """
    windows = blend_windows(coords, length, blend)
    pad = padded - length
    if pad > 0:
        spacing = float(np.mean(np.diff(coords))) if len(coords) > 1 else float(length)
        t = _ramp(np.arange(pad) + 0.5 - 0.5 * pad, min(float(pad), blend * spacing))
        across = np.zeros((len(coords), pad))
        across[-1] += 1.0 - t
        across[0] += t
        windows = np.concatenate([windows, across], axis=1)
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
    """Indices ``start .. start + length - 1`` modulo ``n`` as ``(frame slice, local slice)``
    pieces (one when nothing wraps)."""
    pieces = []
    done, at = 0, start % n
    while done < length:
        take = min(length - done, n - at)
        pieces.append((slice(at, at + take), slice(done, done + take)))
        done, at = done + take, 0
    return pieces


def _pieces(
    rows: tuple[int, int],
    cols: tuple[int, int],
    shape: tuple[int, int],
    offset: tuple[int, int] = (0, 0),
) -> Pieces:
    """Frame ⇄ local pieces of a cyclic rectangle; local slices shifted by ``offset``."""
    ys, xs = _wrapped(*rows, shape[0]), _wrapped(*cols, shape[1])
    oy, ox = offset
    return [
        ((fy, fx), (slice(ty.start + oy, ty.stop + oy), slice(tx.start + ox, tx.stop + ox)))
        for fy, ty in ys
        for fx, tx in xs
    ]


@dataclass(frozen=True)
class Cell:
    """One grid cell: its window on its support, a cyclic rectangle of the padded frame."""

    rows: tuple[int, int]  # (start, length); the start may be negative (it wraps)
    cols: tuple[int, int]
    window: AnyFloatArray  # (rows length, cols length)


def grid_cells(
    shape: tuple[int, int],
    frame_shape: tuple[int, int],
    centers: npt.NDArray[Any],
    grid_shape: tuple[int, int],
    blend: float,
    dtype: npt.DTypeLike,
) -> list[Cell]:
    """The cells of a ``grid_shape`` grid on the padded frame ``shape``, row by row.

    Args:
        shape: the padded (FFT) frame.
        frame_shape: the frame, at the padded frame's top-left corner.
        centers: ``(Gy, Gx, 2)`` pixel ``(x, y)``, a rectilinear increasing grid.
        blend: :func:`blend_windows`.

    Raises:
        InputError: bad ``centers`` or ``blend``.
    """
    ys, xs = grid_axes(centers, grid_shape)
    wy = padded_windows(ys, frame_shape[0], shape[0], blend)
    wx = padded_windows(xs, frame_shape[1], shape[1], blend)
    cells = []
    for i in range(grid_shape[0]):
        r0, h = _cyclic_support(wy[i])
        a = wy[i, np.arange(r0, r0 + h) % shape[0]]
        for j in range(grid_shape[1]):
            c0, w = _cyclic_support(wx[j])
            b = wx[j, np.arange(c0, c0 + w) % shape[1]]
            cells.append(Cell((r0, h), (c0, w), (a[:, None] * b[None, :]).astype(dtype)))
    return cells


def _fast(n: int) -> int:
    return int(sfft.next_fast_len(n, real=True))


@dataclass
class _FlowTerm:
    window: AnyFloatArray
    support: Pieces  # frame ⇄ window (= buffer) pieces
    spread: Pieces  # frame ⇄ full convolution (= buffer) pieces
    core: Pieces  # frame ⇄ the support's place in the full convolution
    ring: Pieces  # frame ⇄ the rest of the full convolution


def _ring(
    rows: tuple[int, int], cols: tuple[int, int], out: tuple[int, int], at: tuple[int, int],
    shape: tuple[int, int],
) -> Pieces:  # fmt: skip
    """The full convolution ``out`` (starting at frame ``rows/cols`` minus ``at``) without the
    support: the bands above and below it and the pieces left and right of it."""
    (r0, h), (c0, w), (cy, cx) = rows, cols, at
    rects = [
        ((0, cy), (0, out[1])),
        ((cy + h, out[0]), (0, out[1])),
        ((cy, cy + h), (0, cx)),
        ((cy, cy + h), (cx + w, out[1])),
    ]
    pieces: Pieces = []
    for (y0, y1), (x0, x1) in rects:
        if y1 > y0 and x1 > x0:
            pieces += _pieces(
                (r0 - cy + y0, y1 - y0), (c0 - cx + x0, x1 - x0), shape, offset=(y0, x0)
            )
    return pieces


class _FlowBatch:
    """Terms of one FFT size transformed together: their kernels' spectra and input buffers."""

    def __init__(
        self,
        size: tuple[int, int],
        terms: list[_FlowTerm],
        kernels: list[Psf],
        dtype: np.dtype[Any],
        threads: int | None,
    ) -> None:
        n = len(terms)
        self.terms = terms
        self.fft = RFFT2((n, *size), dtype, normalise=False, threads=threads)
        padded = np.zeros((n, *size), dtype=dtype)
        for p, k in zip(padded, kernels, strict=True):
            p[: k.shape[0], : k.shape[1]] = k.values  # at the top-left: a full convolution
        self.otf = self.fft.forward(padded) * dtype.type(self.fft.scale)
        self.otf_conj = np.conj(self.otf)
        self.into = np.zeros((n, *size), dtype=dtype)  # zero outside each term's support
        self.back = np.zeros((n, *size), dtype=dtype)  # zero outside each term's spread

    def blur(self, f: AnyFloatArray, out: AnyFloatArray, cut: bool) -> AnyFloatArray:
        """The terms' full convolutions (the shared buffer); with ``cut``, their supports' part
        already written to ``out`` (the supports tile the frame)."""
        for buf, t in zip(self.into, self.terms, strict=True):
            for frame_part, term_part in t.support:
                if cut:
                    buf[term_part] = f[frame_part]
                else:
                    np.multiply(f[frame_part], t.window[term_part], out=buf[term_part])
        spec = self.fft.forward(self.into)
        spec *= self.otf
        full = self.fft.inverse(spec)
        if cut:
            for plane, t in zip(full, self.terms, strict=True):
                for frame_part, term_part in t.core:
                    out[frame_part] = plane[term_part]
        return full

    def adjoint(self, r: AnyFloatArray, out: AnyFloatArray, cut: bool) -> AnyFloatArray:
        """The terms' correlations (the shared buffer); with ``cut``, written to ``out``."""
        for buf, t in zip(self.back, self.terms, strict=True):
            for frame_part, term_part in t.spread:
                buf[term_part] = r[frame_part]
        spec = self.fft.forward(self.back)
        spec *= self.otf_conj
        correlation = self.fft.inverse(spec)
        if cut:
            for plane, t in zip(correlation, self.terms, strict=True):
                for frame_part, term_part in t.support:
                    out[frame_part] = plane[term_part]
        return correlation


_POOLS: dict[int, ThreadPoolExecutor] = {}


def _pool(workers: int) -> ThreadPoolExecutor | None:
    """A shared pool of ``workers`` threads (None for one: run in the caller's thread)."""
    if workers <= 1:
        return None
    if workers not in _POOLS:
        _POOLS[workers] = ThreadPoolExecutor(workers, thread_name_prefix="lbds-flow")
    return _POOLS[workers]


class Flow:
    """``H`` and ``Hᵀ`` of one PSF grid on the padded frame (module docstring).

    The terms of one FFT size are transformed together; with several FFT threads
    (:func:`~lbds.tools.restoration.fft.set_threads`) the batches run side by side, one thread
    each, gathering and scattering their terms too. With ``blend`` 0 (windows of 0 and 1) the
    supports tile the frame: nothing is weighted, and only the kernels' overhang is added up.

    Args:
        shape: the padded frame ``(Ny, Nx)``, seen as periodic.
        cells: :func:`grid_cells`.
        kernels: one prepared PSF per cell, in the cells' order.
        dtype: the frame's float dtype.
    """

    def __init__(
        self,
        shape: tuple[int, int],
        cells: list[Cell],
        kernels: list[Psf],
        dtype: npt.DTypeLike,
    ) -> None:
        dt = np.dtype(dtype)
        by_size: dict[tuple[int, int], list[tuple[_FlowTerm, Psf]]] = {}
        for cell, k in zip(cells, kernels, strict=True):
            (r0, h), (c0, w) = cell.rows, cell.cols
            kh, kw = k.shape
            out = (h + kh - 1, w + kw - 1)
            term = _FlowTerm(
                window=cell.window,
                support=_pieces(cell.rows, cell.cols, shape),
                spread=_pieces((r0 - k.center[0], out[0]), (c0 - k.center[1], out[1]), shape),
                core=_pieces(cell.rows, cell.cols, shape, offset=k.center),
                ring=_ring(cell.rows, cell.cols, out, k.center, shape),
            )
            by_size.setdefault((_fast(out[0]), _fast(out[1])), []).append((term, k))
        workers = threads()
        self.pool = _pool(workers)
        self.batches = []
        for size, members in by_size.items():
            # about as many batches as threads, so that the threads share the work evenly
            step = max(1, -(-len(members) // workers)) if self.pool else len(members)
            for i in range(0, len(members), step):
                part = members[i : i + step]
                self.batches.append(
                    _FlowBatch(size, [t for t, _ in part], [k for _, k in part], dt,
                               1 if self.pool else None)
                )  # fmt: skip
        # windows of 0 and 1 (blend 0): the supports tile the frame, and nothing is weighted
        self.cut = all(bool(np.all(c.window == 1)) for c in cells)

    def _each(self, run: Callable[[_FlowBatch], AnyFloatArray]) -> list[AnyFloatArray]:
        if self.pool is None:
            return [run(b) for b in self.batches]
        return list(self.pool.map(run, self.batches))

    def blur(self, f: AnyFloatArray, out: AnyFloatArray) -> AnyFloatArray:
        """``out = H f``."""
        if not self.cut:
            out.fill(0)
        planes = self._each(lambda b: b.blur(f, out, self.cut))
        for batch, full in zip(self.batches, planes, strict=True):
            for plane, t in zip(full, batch.terms, strict=True):
                for frame_part, term_part in t.ring if self.cut else t.spread:
                    out[frame_part] += plane[term_part]
        return out

    def adjoint(self, r: AnyFloatArray, out: AnyFloatArray) -> AnyFloatArray:
        """``out = Hᵀ r``: each term's correlation with its kernel, windowed, summed."""
        planes = self._each(lambda b: b.adjoint(r, out, self.cut))
        if self.cut:
            return out
        out.fill(0)
        for batch, correlation in zip(self.batches, planes, strict=True):
            for plane, t in zip(correlation, batch.terms, strict=True):
                for frame_part, term_part in t.support:
                    part = plane[term_part]
                    part *= t.window[term_part]
                    out[frame_part] += part
        return out


@dataclass
class _Region:
    window: AnyFloatArray
    region: Pieces  # frame ⇄ region (= buffer) pieces
    support: Pieces  # frame ⇄ the support's place in the region, window slices beside
    window_parts: list[tuple[slice, slice]]


class _RegionGroup:
    def __init__(self, size: tuple[int, int], regions: list[_Region], dtype: np.dtype[Any]):
        self.size = size
        self.regions = regions
        self.fft = RFFT2((len(regions), *size), dtype)
        self.buffer = np.empty((len(regions), *size), dtype=dtype)


class Regions:
    """Each cell's support plus ``margin`` of context on every side, cut from the padded frame.

    A region is transformed as periodic on its own (its length a fast FFT size, the margin
    grown to fill it; an axis the frame is no longer than is taken whole): a filter of that
    region is exact in its support when the filter's reach is within the margin. Regions of
    one size are transformed together, :attr:`groups` in a fixed order.

    Args:
        shape: the padded frame ``(Ny, Nx)``, seen as periodic.
        cells: :func:`grid_cells`.
        margin: ``(rows, columns)`` of context, >= 0.
        dtype: the frame's float dtype.
    """

    def __init__(
        self,
        shape: tuple[int, int],
        cells: list[Cell],
        margin: tuple[int, int],
        dtype: npt.DTypeLike,
    ) -> None:
        dt = np.dtype(dtype)
        self.margin = margin
        by_size: dict[tuple[int, int], list[tuple[int, _Region]]] = {}
        for index, cell in enumerate(cells):
            spans = []
            for (start, length), m, n in zip((cell.rows, cell.cols), margin, shape, strict=True):
                size = _fast(length + 2 * m)
                if size >= n:  # the whole axis: the padded frame is periodic already
                    spans.append(((start, n), 0))
                else:
                    begin = start - (size - length) // 2
                    spans.append(((begin, size), start - begin))
            (rows, oy), (cols, ox) = spans
            support = _pieces(cell.rows, cell.cols, shape)
            region = _Region(
                window=cell.window,
                region=_pieces(rows, cols, shape),
                support=[
                    (fp, (slice(ty.start + oy, ty.stop + oy), slice(tx.start + ox, tx.stop + ox)))
                    for fp, (ty, tx) in support
                ],
                window_parts=[tp for _, tp in support],
            )
            by_size.setdefault((rows[1], cols[1]), []).append((index, region))
        self.groups = [
            _RegionGroup(size, [r for _, r in members], dt) for size, members in by_size.items()
        ]
        self.cells_of_groups = [[i for i, _ in members] for members in by_size.values()]

    def spectra(self, x: AnyFloatArray) -> list[Spectrum]:
        """``(n, Ly, Lx // 2 + 1)`` per group: the regions' spectra of frame ``x`` (new arrays)."""
        out = []
        for group in self.groups:
            for buf, r in zip(group.buffer, group.regions, strict=True):
                for frame_part, region_part in r.region:
                    buf[region_part] = x[frame_part]
            out.append(group.fft.forward(group.buffer).copy())
        return out

    def transfer_functions(self, kernels: list[Psf]) -> list[Spectrum]:
        """Per group, each cell's kernel's transfer function on its region's grid (centred, the
        :func:`~lbds.tools.restoration.fft.psf_to_otf` convention; new arrays)."""
        out = []
        for group, cells in zip(self.groups, self.cells_of_groups, strict=True):
            group.buffer.fill(0)
            for plane, i in zip(group.buffer, cells, strict=True):
                k = kernels[i]
                rows = (np.arange(k.shape[0]) - k.center[0]) % group.size[0]
                cols = (np.arange(k.shape[1]) - k.center[1]) % group.size[1]
                plane[np.ix_(rows, cols)] = k.values
            out.append(group.fft.forward(group.buffer).copy())
        return out

    def blend(self, spectra: list[Spectrum], out: AnyFloatArray) -> AnyFloatArray:
        """``out = Σ_r w_r ·`` (region ``r`` of the inverse of ``spectra``); they are destroyed."""
        out.fill(0)
        for group, spec in zip(self.groups, spectra, strict=True):
            planes = group.fft.inverse(spec)
            for plane, r in zip(planes, group.regions, strict=True):
                for (frame_part, region_part), window_part in zip(
                    r.support, r.window_parts, strict=True
                ):
                    part = plane[region_part]
                    part *= r.window[window_part]
                    out[frame_part] += part
        return out
