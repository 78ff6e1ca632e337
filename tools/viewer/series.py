"""Pure numpy helpers of the viewer: plotted series, their downsampling, frames at a time.

Nothing here reads a file. Times are float seconds on the rig timeline (docs/architecture.md,
"Time")."""

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lbds.schemas.arrays import FloatArray

#: Points the page asks for at most, over every stream of a chart together.
MAX_POINTS = 4000


@dataclass
class Stream:
    """One sensor's samples on the rig timeline.

    Attributes:
        name: ``fog``, ``imu``, ``mocap`` or a split's motion stream.
        t: (N,) ascending seconds.
        columns: per quantity, (N, k) float values (``angle`` and ``rate`` for the sensors).
    """

    name: str
    t: FloatArray
    columns: dict[str, FloatArray] = field(default_factory=dict)

    def window(self, start: float, end: float) -> "Stream":
        """The samples with ``start <= t <= end``."""
        lo = int(np.searchsorted(self.t, start, side="left"))
        hi = int(np.searchsorted(self.t, end, side="right"))
        return Stream(self.name, self.t[lo:hi], {k: v[lo:hi] for k, v in self.columns.items()})


def spread_duplicates(t: FloatArray) -> FloatArray:
    """Quantised stamps made strictly increasing: a run of n equal times is spread evenly over
    the step to the next distinct time (the median step after the last).

    Device timers coarser than the sample period (the GX1's 6.5536 ms ticks at a 3 ms period)
    and serial reads that return several frames at once give such runs.

    Args:
        t: (N,) nondecreasing seconds.

    Returns:
        (N,) strictly increasing where ``t`` had runs, else ``t`` itself.
    """
    t = np.asarray(t, dtype=float)
    if t.size < 2 or np.all(np.diff(t) > 0):
        return t
    values, starts, counts = np.unique(t, return_index=True, return_counts=True)
    steps = np.diff(values)
    last = float(np.median(steps)) if steps.size else 1e-6
    gap = np.r_[steps, last]
    rank = np.arange(t.size) - np.repeat(starts, counts)
    return np.asarray(t + rank / np.repeat(counts, counts) * np.repeat(gap, counts), dtype=float)


def derivative(t: FloatArray, values: FloatArray) -> FloatArray:
    """Time derivative of sampled values (central differences, one-sided at the ends).

    Args:
        t: (N,) ascending seconds, N ≥ 2.
        values: (N, k).

    Returns:
        (N, k) per second; zeros when N < 2.
    """
    v = np.asarray(values, dtype=float)
    if t.size < 2:
        return np.zeros_like(v)
    return np.asarray(np.gradient(v, np.asarray(t, dtype=float), axis=0), dtype=float)


def integral(t: FloatArray, values: FloatArray) -> FloatArray:
    """Cumulative trapezoid integral from ``t[0]`` (rates → angles), (N, k)."""
    v = np.asarray(values, dtype=float)
    steps = 0.5 * (v[1:] + v[:-1]) * np.diff(t)[:, None]
    return np.concatenate([np.zeros((1, v.shape[1])), np.cumsum(steps, axis=0)])


def relative_rotations(quaternions_xyzw: FloatArray) -> FloatArray:
    """Orientation relative to the first sample, as rotation vectors in the body's axes.

    Args:
        quaternions_xyzw: (N, 4) body-to-world orientations, N ≥ 1.

    Returns:
        (N, 3) rad, ``log(R₀ᵀ R_i)``: for small motion the integrated body rates.
    """
    r = Rotation.from_quat(np.asarray(quaternions_xyzw, dtype=float))
    return np.asarray((r[0].inv() * r).as_rotvec(), dtype=float)


def body_rates(t: FloatArray, quaternions_xyzw: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Angular rates in the body's axes between consecutive orientations.

    Returns:
        ``t_mid`` (N − 1,) the midpoints and ``rates`` (N − 1, 3) rad/s, ``log(R_iᵀ R_{i+1}) / dt``.
    """
    r = Rotation.from_quat(np.asarray(quaternions_xyzw, dtype=float))
    if len(r) < 2:
        return np.zeros(0), np.zeros((0, 3))
    step = (r[:-1].inv() * r[1:]).as_rotvec()
    dt = np.diff(t)
    return 0.5 * (t[1:] + t[:-1]), np.asarray(step / dt[:, None], dtype=float)


def minmax_downsample(
    t: FloatArray, columns: list[FloatArray], start: float, end: float, buckets: int
) -> tuple[FloatArray, list[FloatArray]]:
    """The samples inside ``[start, end]``, at most two per bucket, keeping each bucket's extremes.

    Each of ``buckets`` equal time bins keeps its first and last sample time; every column's
    minimum and maximum in the bin go to those two times in the order they occurred, so the
    plotted envelope is exact and a bin moves its points by at most its own width.

    Args:
        t: (N,) ascending seconds.
        columns: arrays of (N, k_j) values.
        start, end: the window, seconds.
        buckets: number of bins (≥ 1).

    Returns:
        ``t_out`` (P,) and the columns (P, k_j), P ≤ 2 · buckets; the raw samples when they fit.
    """
    lo = int(np.searchsorted(t, start, side="left"))
    hi = int(np.searchsorted(t, end, side="right"))
    # one sample beyond each edge, so lines reach the border of the plot
    lo, hi = max(lo - 1, 0), min(hi + 1, t.size)
    tw = t[lo:hi]
    cols = [np.asarray(c, dtype=float).reshape(t.size, -1)[lo:hi] for c in columns]
    if tw.size <= 2 * buckets or end <= start:
        return tw, cols
    b = np.clip(((tw - start) / (end - start) * buckets).astype(np.int64), -1, buckets)
    first = np.flatnonzero(np.r_[True, b[1:] != b[:-1]])  # start index of every bin
    last = np.r_[first[1:], tw.size] - 1
    single = first == last
    keep_t = np.empty(2 * first.size)
    keep_t[0::2] = tw[first]
    keep_t[1::2] = tw[last]
    out_cols: list[FloatArray] = []
    for col in cols:
        out = np.empty((2 * first.size, col.shape[1]))
        for k in range(col.shape[1]):
            v = col[:, k]
            filled = np.where(np.isnan(v), np.inf, v)
            imin = _group_arg(filled, first, np.minimum)
            filled = np.where(np.isnan(v), -np.inf, v)
            imax = _group_arg(filled, first, np.maximum)
            early = np.minimum(imin, imax)
            late = np.maximum(imin, imax)
            out[0::2, k] = v[early]
            out[1::2, k] = v[late]
        out_cols.append(out)
    mask = np.ones(2 * first.size, dtype=bool)
    mask[1::2] = ~single  # a bin of one sample keeps it once
    return keep_t[mask], [c[mask] for c in out_cols]


def _group_arg(v: FloatArray, starts: NDArray[np.intp], ufunc: Any) -> NDArray[np.intp]:
    """Index of the extreme (``np.minimum`` or ``np.maximum``) of each group of ``v``."""
    extreme = ufunc.reduceat(v, starts)
    group = np.repeat(np.arange(starts.size), np.diff(np.r_[starts, v.size]))
    hit = v == extreme[group]
    # first hit of each group: the smallest index among hits
    index = np.where(hit, np.arange(v.size), v.size)
    first_hit: NDArray[np.intp] = np.minimum.reduceat(index, starts)
    return first_hit


def join(
    times: list[FloatArray], columns: list[list[FloatArray]]
) -> tuple[FloatArray, list[list[list[float | None]]]]:
    """Several streams on one time axis, as uPlot draws them (None where a stream has no sample).

    Args:
        times: per stream (P_s,) ascending seconds.
        columns: per stream, its (P_s,) columns.

    Returns:
        The union of the times (P,) and, per stream, its columns on it as lists with None.
    """
    union = np.unique(np.concatenate(times)) if times else np.zeros(0)
    out: list[list[list[float | None]]] = []
    for t, cols in zip(times, columns, strict=True):
        where = np.searchsorted(union, t)
        stream_cols = []
        for col in cols:
            full: list[float | None] = [None] * union.size
            for i, value in zip(where.tolist(), col.tolist(), strict=True):
                full[i] = None if value != value else value  # NaN → None
            stream_cols.append(full)
        out.append(stream_cols)
    return union, out


def nearest_frame(exposure: FloatArray, t: float) -> int:
    """The frame whose exposure midpoint is nearest to ``t``.

    Args:
        exposure: (N, 2) exposure start and end, seconds, N ≥ 1.
        t: seconds.

    Returns:
        Its index (inside its window when one contains ``t``, since windows do not overlap).
    """
    mid = exposure.mean(axis=1)
    return int(np.argmin(np.abs(mid - t)))


def evenly_spaced(n: int, count: int) -> list[int]:
    """``count`` frame indices spread evenly over ``n`` frames (all of them when fewer)."""
    if n <= count:
        return list(range(n))
    return [int(np.rint(v)) for v in np.linspace(0, n - 1, count)]
