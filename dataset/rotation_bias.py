"""The biases a rotation carries where it is compared or used: the gyro's and the images'.

* A MEMS gyro's bias, its mean rate over the window where its rates are used (:func:`gyro_bias`
  over :func:`frames_window`), removed by ``lbds sync`` and ``lbds export`` alike.
* The image rotations' bias against the gyro (:func:`bias_groups`, :func:`fitted_bias`): the
  camera's translation poses as rotation (a walk past a wall, a forward flight: the image moves
  sideways as if the camera turned), steady while the speed is, so
  :func:`lbds.dataset.gyro_alignment.align_shift` fits it per axis with the shift.
"""

import numpy as np

from lbds.schemas.arrays import FloatArray

__all__ = ["bias_groups", "fitted_bias", "frames_window", "gyro_bias", "without_mean_rate"]


def gyro_bias(
    t_s: FloatArray, rate: FloatArray, *, window_s: tuple[float, float] | None = None
) -> FloatArray:
    """A MEMS gyro's bias: its mean rate over the window where its rates are used, (3,).

    The window is the frames' exposure span (``lbds sync`` and ``lbds export`` pass the same,
    :func:`frames_window`): a bias taken over a long record (mostly flight) is off over the
    frames' few seconds (EuRoC V1_01: 0.005 rad/s over 4.7 s, against a motion of 0.02° per
    frame). A mean over the frames' own span takes the bias as what the rates add up to there,
    right for a camera with no net turn over it (a still MAV, a walk). Without a window, or one
    holding fewer than two samples, the record's trapezoid mean.

    Args:
        t_s: (M,) ascending seconds; rate: (M, 3) rad/s.
        window_s: the span (start, end), s, on ``t_s``'s timeline.
    """
    t = np.asarray(t_s, dtype=float)
    rate = np.asarray(rate, dtype=float)
    if t.size < 2:
        return np.zeros(rate.shape[1])
    if window_s is not None:
        lo, hi = max(window_s[0], float(t[0])), min(window_s[1], float(t[-1]))
        inside = (t > lo) & (t < hi)
        if hi > lo and np.count_nonzero(inside) >= 2:
            tw = np.concatenate([[lo], t[inside], [hi]])
            rw = np.stack([np.interp(tw, t, rate[:, i]) for i in range(rate.shape[1])], 1)
            rw[1:-1] = rate[inside]
            return np.asarray(np.trapezoid(rw, tw, axis=0) / (hi - lo), dtype=float)
    return np.asarray(np.trapezoid(rate, t, axis=0) / (t[-1] - t[0]), dtype=float)


def frames_window(starts_s: FloatArray, ends_s: FloatArray) -> tuple[float, float]:
    """The frames' exposure span (first start, last end), s: where a gyro's bias is fitted.

    Args:
        starts_s, ends_s: (N,) the frames' exposure starts and ends on the host timeline.
    """
    return float(np.min(starts_s)), float(np.max(ends_s))


def without_mean_rate(
    t_s: FloatArray, rate: FloatArray, *, window_s: tuple[float, float] | None = None
) -> FloatArray:
    """A MEMS gyro's rates less their bias (:func:`gyro_bias` over ``window_s``), (M, 3).

    ``lbds sync`` and ``lbds export`` remove the same bias, fitted over the frames' exposure
    span (:func:`frames_window`), before turning an IMU's rates into rotations.

    Args:
        t_s: (M,) ascending seconds; rate: (M, 3) rad/s.
        window_s: the span the bias is fitted over; None: the whole record.
    """
    if np.asarray(t_s).size < 2:
        return rate
    return rate - gyro_bias(t_s, rate, window_s=window_s)


def bias_groups(base_starts_s: FloatArray, window_s: float | None) -> FloatArray | None:
    """Which window of ``window_s`` seconds each frame pair's image bias belongs to, (P, G).

    The camera's translation poses as a rotation (a walk past a wall, a forward flight: the
    image moves sideways as if the camera turned), steady while the speed is; a bias per
    window and axis of the image rotations, fitted with the shift (:func:`remove_bias`), takes
    it up. ``inf``: one bias for the whole clip; None: no bias (None returned).

    Args:
        base_starts_s: (N,) or (N − 1, 2) window starts as :func:`predicted_rotations` takes
            them.
    """
    if window_s is None:
        return None
    starts = np.asarray(base_starts_s, dtype=float)
    t = starts.mean(axis=1) if starts.ndim == 2 else 0.5 * (starts[1:] + starts[:-1])
    if not np.isfinite(window_s):
        return np.ones((t.size, 1))
    index = np.floor((t - np.min(t, initial=0.0)) / window_s).astype(int)
    return np.asarray(np.arange(int(index.max(initial=0)) + 1)[None, :] == index[:, None], float)


def fitted_bias(
    residual: FloatArray,
    weights: FloatArray,
    groups: FloatArray,
    *,
    robust_chi2: float | None = None,
) -> FloatArray:
    """Each pair's image bias, (P, 3): the weighted mean residual of its window per axis.

    With ``robust_chi2`` one reweighting step follows, the pairs weighted by Tukey's biweight
    of their residual less the first bias (outliers take no part).

    Args:
        residual: (P, 3) measured − predicted rotations; weights: (P, 3), 0 for pairs left out;
        groups: (P, G) from :func:`bias_groups`.
    """
    w = weights
    bias = np.zeros_like(residual)
    for _ in range(1 if robust_chi2 is None else 2):
        bias = groups @ ((groups.T @ (w * residual)) / np.maximum(groups.T @ w, 1e-300))
        if robust_chi2 is not None:
            r = residual - bias
            q = np.minimum(np.sum(weights * r * r, axis=1) / robust_chi2, 1.0)
            w = weights * ((1.0 - q) ** 2)[:, None]
    return np.asarray(bias, dtype=float)
