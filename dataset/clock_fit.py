"""Fit a device clock onto host time from one-sided-latency receive stamps (pure numpy).

Every sample carries its device stamp ``t_device`` and the host receive stamp ``t_host``. The host
receives a sample after the event by a latency that is never negative (transmission, transfer,
scheduling, rare long spikes), so the points ``(t_device, t_host)`` all lie *above* the true line
``t_host = rate · t_device + offset``. A least-squares line would sit in the middle of the jitter;
the lower envelope does not (TICSync, convex-hull clock synchronisation): the fitted line is the
line below all points that minimises the mean vertical gap. It is one edge of the points' lower
convex hull, the one spanning the mean device time, found in O(N log N).

Quantised device stamps (e.g. the 3DM-GX1's 6.5536 ms timer ticks, which *floor* the continuous
timer) need no special treatment: the true event lies within one tick after the stamp, which only
adds a one-sided, uniform term to the latency, and the envelope still touches the samples whose
event fell just after a tick. The fitted line then maps the continuous timer (the floor's
argument) onto host time.

Outliers *below* the line (a corrupted device stamp) would break any envelope; they are removed
first against a rough lower line through binned minima (``max_below_s``).
"""

import logging
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbds.schemas.arrays import FloatArray
from lbds.schemas.clock import ClockMap

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ClockFit(ClockMap):
    """A fitted clock map (``t_host_s = rate · t_device_s + offset_s``) and how it was found.

    Attributes:
        rate: host seconds per device second.
        offset_s: host time of device time 0, with the known minimum latency removed: the line is
            the lower envelope of the receive stamps shifted down by ``min_latency_s``.
        latency_median_s: median of the receive latency above the envelope (host − line), s.
        latency_p95_s: its 95th percentile, s.
        n_points: samples used in the fit.
        n_rejected: samples dropped as lying implausibly far below the line.
        span_s: device-time span of the samples, s.
        support: device times (2,) of the two hull vertices that define the line.
    """

    latency_median_s: float
    latency_p95_s: float
    n_points: int
    n_rejected: int
    span_s: float
    support: tuple[float, float]


def lower_hull(x: FloatArray, y: FloatArray) -> NDArray[np.intp]:
    """Indices of the lower convex hull of points sorted by x (Andrew's monotone chain).

    Args:
        x: (N,) ascending abscissae (ties allowed).
        y: (N,) ordinates.

    Returns:
        (H,) indices into x/y of the hull vertices, left to right.
    """
    hull: list[int] = []
    for i in range(x.shape[0]):
        while len(hull) >= 2:
            a, b = hull[-2], hull[-1]
            cross = (x[b] - x[a]) * (y[i] - y[a]) - (y[b] - y[a]) * (x[i] - x[a])
            if cross > 0:  # left turn: b stays on the lower hull
                break
            hull.pop()
        if hull and x[hull[-1]] == x[i]:
            if y[i] < y[hull[-1]]:
                hull[-1] = i
            continue
        hull.append(i)
    return np.asarray(hull, dtype=np.intp)


def _envelope_line(x: FloatArray, y: FloatArray) -> tuple[float, float, int, int]:
    """Slope, intercept and support of the lower-envelope line of sorted points.

    The line under all points minimising mean(y − a·x − b) is the hull edge that spans mean(x).
    """
    hull = lower_hull(x, y)
    if hull.shape[0] == 1:
        return 1.0, float(y[hull[0]] - x[hull[0]]), int(hull[0]), int(hull[0])
    mean_x = float(np.mean(x))
    k = int(np.searchsorted(x[hull], mean_x, side="right")) - 1
    k = int(np.clip(k, 0, hull.shape[0] - 2))
    i, j = int(hull[k]), int(hull[k + 1])
    slope = float((y[j] - y[i]) / (x[j] - x[i]))
    return slope, float(y[i] - slope * x[i]), i, j


def _rough_lower_line(x: FloatArray, y: FloatArray, *, bins: int = 16) -> tuple[float, float]:
    """A line through the minima of ``bins`` equal slices of x (median of pairwise slopes)."""
    edges = np.linspace(x[0], x[-1], bins + 1)
    slot = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, bins - 1)
    bx, by = [], []
    for b in range(bins):
        members = np.flatnonzero(slot == b)
        if members.size:
            m = members[np.argmin(y[members])]
            bx.append(x[m])
            by.append(y[m])
    px, py = np.asarray(bx), np.asarray(by)
    if px.size < 2:
        return 1.0, float(np.min(y - x))
    i, j = np.triu_indices(px.size, 1)
    ok = px[j] != px[i]
    slope = float(np.median((py[j] - py[i])[ok] / (px[j] - px[i])[ok]))
    # The binned minima of the *other* slices may still hide an outlier: take a low quantile.
    intercept = float(np.median(py - slope * px))
    return slope, intercept


def fit_clock(
    t_device_s: ArrayLike,
    t_host_s: ArrayLike,
    *,
    min_latency_s: float = 0.0,
    max_below_s: float = 0.05,
) -> ClockFit:
    """Fit ``t_host = rate · t_device + offset`` as the lower envelope of the receive stamps.

    Args:
        t_device_s: (N,) device stamps, seconds on the device's nominal rate (any order, N ≥ 2).
            Quantised stamps are fine (see the module docstring).
        t_host_s: (N,) host receive stamps, seconds.
        min_latency_s: known shortest latency from the event to the host stamp (e.g. a serial
            frame's transmission time); the offset is shifted down by it.
        max_below_s: samples more than this far below a rough lower line (binned minima) are
            taken as corrupted device stamps and dropped before the envelope fit.

    Returns:
        The fit and its quality figures.

    Raises:
        ValueError: fewer than two samples, or all at one device time.
    """
    x_all = np.asarray(t_device_s, dtype=float).ravel()
    y_all = np.asarray(t_host_s, dtype=float).ravel()
    if x_all.shape != y_all.shape:
        raise ValueError(f"device and host stamps differ in length: {x_all.size} vs {y_all.size}")
    finite = np.isfinite(x_all) & np.isfinite(y_all)
    x_all, y_all = x_all[finite], y_all[finite]
    if x_all.size < 2 or np.ptp(x_all) == 0:
        raise ValueError("a clock fit needs at least two samples at different device times")
    order = np.argsort(x_all, kind="stable")
    x_all, y_all = x_all[order], y_all[order]
    # Centre both axes: device times of thousands of seconds would cost digits in the hull.
    x0, y0 = float(x_all[0]), float(y_all[0])
    x, y = x_all - x0, y_all - y0

    slope, intercept = _rough_lower_line(x, y)
    keep = y - (slope * x + intercept) >= -max_below_s
    rejected = int(np.count_nonzero(~keep))
    if rejected:
        log.warning("clock fit: dropped %d sample(s) lying > %.3f s below the envelope",
                    rejected, max_below_s)  # fmt: skip
        x, y = x[keep], y[keep]
    slope, intercept, i, j = _envelope_line(x, y)

    latency = y - (slope * x + intercept)
    rate = slope
    offset = y0 + intercept - slope * x0 - min_latency_s
    fit = ClockFit(
        rate=rate,
        offset_s=offset,
        latency_median_s=float(np.median(latency)) + min_latency_s,
        latency_p95_s=float(np.percentile(latency, 95)) + min_latency_s,
        n_points=int(x.size),
        n_rejected=rejected,
        span_s=float(x[-1] - x[0]),
        support=(float(x[i] + x0), float(x[j] + x0)),
    )
    log.debug("clock fit: rate %.9f, offset %.6f s, latency median %.3f ms over %d samples",
              rate, offset, fit.latency_median_s * 1e3, fit.n_points)  # fmt: skip
    return fit
