"""The camera's exposure timing from the images against the gyro (thesis §4.5): pure numpy.

The image "position" of a blurred frame is the camera's orientation averaged over its exposure
window, so the rotation measured between two consecutive frames (:mod:`lbds.dataset.
image_rotations`) equals the difference of the gyro's window means over the two exposures.
:class:`AngleTrack` holds the FOG's integrated angles in camera axes ready for window means;
:func:`align_shift` finds the shift of the exposure windows that best explains the measured
rotations (a coarse search with a robust Tukey-biweight cost, then a parabolic refinement), with
per-pair weights from the pairs' residual spread and predicted blur (:func:`pair_weights`);
:func:`estimate_exposure` does the same for the exposure length; :func:`bootstrap_shift` gives
the shift's confidence interval. :meth:`AngleTrack.from_rates` prepares an IMU's rates, and
:func:`pair_starts` a rolling shutter's per-pair windows.

Translation posing as rotation (the walk's bounce in front of the wall moves the image like a
rotation about the camera's x and y axes). Measured 2026-12-16 on 8 s virtual-rig runs
(sensorhex-22 and -48, seeds 1–2, the wall at 0.5 m or 1.2 m at the end of the walk; 7 runs),
error of the alignment alone (the FOG map's own error removed), mean |error| over the runs:

* robust per-pair weights (per-axis noise weights, blur inflation, Tukey biweight: kept):
  0.10 ms (worst 0.19 ms);
* the same with a least-squares gain per axis (``_cost(fit_gain=True)``): 0.38 ms (worst
  1.04 ms at 48 cm/s: the gain takes up the phase error it should expose);
* both rotation signals high-passed (minus a 7-pair moving mean): 0.25 ms (worst 0.62 ms),
  peak ratios halved;
* the image model matters more: a rotation-only ray fit (Kabsch) instead of the homography on
  rays (:mod:`lbds.dataset.image_rotations`) 0.29 ms, correlation down to 0.58.

A steady translation (walking past a wall, flying forward) shows as a constant rotation rate the
gyro does not see: :func:`align_shift` fits it per axis with the shift (``bias_window_s``,
:func:`lbds.dataset.rotation_bias.fitted_bias`); ``bench/sync_real.py``'s model comparison
measures it against the image models.
"""

import logging
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.stats import t as student_t

from lbds.dataset.rotation_bias import (
    bias_groups,
    fitted_bias,
    without_mean_rate,
)
from lbds.schemas.arrays import FloatArray

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ShiftFit:
    """Alignment of the image rotations with the gyro's.

    Attributes:
        start_offset_s: host time of the exposure start of device time 0 relative to the camera's
            envelope map: ``t_start = rate · t_device + envelope_offset + start_offset_s``.
        exposure_s: exposure length used in the model, s.
        rms_rad: RMS residual of the per-pair rotation (rad) at the optimum, inlier pairs.
        correlation: normalised correlation of measured and predicted rotations at the optimum.
        peak_ratio: cost of the best shift outside ±(a quarter frame) over the optimum (> 1; the
            larger, the sharper and less ambiguous the alignment).
        shift_std_s: Gauss-Newton standard error of the shift, s.
        n_pairs: frame pairs used (inliers).
        ci_low_s, ci_high_s: the shift's ``ci_level`` confidence interval from a moving-block
            bootstrap over the frame pairs (:func:`bootstrap_shift`), s; NaN when not computed.
        ci_level: its coverage (0.95).
        bootstrap_std_s: standard deviation of the bootstrap's shifts, s.
        image_bias_rad: (3,) the image rotations' fitted bias per pair and camera axis (the
            mean over the pairs of its windows), rad; zeros when none is fitted.
    """

    start_offset_s: float
    exposure_s: float
    rms_rad: float
    correlation: float
    peak_ratio: float
    shift_std_s: float
    n_pairs: int
    ci_low_s: float = float("nan")
    ci_high_s: float = float("nan")
    ci_level: float = 0.95
    bootstrap_std_s: float = float("nan")
    image_bias_rad: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class AngleTrack:
    """The FOG's integrated rotation in camera axes on host time, prepared for window means.

    Attributes:
        t_s: (M,) host seconds, ascending.
        angle: (M, 3) integrated rotation about the camera's x, y, z, rad.
        cumulative: (M, 3) ∫ angle dt from t_s[0], rad·s.
    """

    t_s: FloatArray
    angle: FloatArray
    cumulative: FloatArray

    @classmethod
    def from_fog(
        cls, t_host_s: FloatArray, angle_rad: FloatArray, r_camera_fog: FloatArray
    ) -> "AngleTrack":
        """From FOG samples: host times (M,), integrated angles about the FOG axes (M, 3)."""
        order = np.argsort(t_host_s)
        t = np.asarray(t_host_s, dtype=float)[order]
        angle = np.asarray(angle_rad, dtype=float)[order] @ np.asarray(r_camera_fog).T
        steps = 0.5 * (angle[1:] + angle[:-1]) * np.diff(t)[:, None]
        cumulative = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
        return cls(t, angle, cumulative)

    @classmethod
    def from_rates(
        cls,
        t_host_s: FloatArray,
        rate_rad_s: FloatArray,
        r_camera_gyro: FloatArray,
        *,
        remove_mean: bool = True,
        bias_window_s: tuple[float, float] | None = None,
    ) -> "AngleTrack":
        """From a rate gyro (an IMU): host times (M,), angular velocity about its axes (M, 3).

        The rates are turned into camera axes and integrated (trapezoid). A MEMS gyro's bias
        (the 3DM-GX1's is some 0.3 °/s) would add ``bias · Δt`` to every frame pair's predicted
        rotation; with ``remove_mean`` the mean rate over ``bias_window_s`` (the frames'
        exposure span; None: the record) is taken as the bias and removed (:func:`gyro_bias`).
        """
        order = np.argsort(t_host_s)
        t = np.asarray(t_host_s, dtype=float)[order]
        rate = np.asarray(rate_rad_s, dtype=float)[order] @ np.asarray(r_camera_gyro).T
        if remove_mean:
            rate = without_mean_rate(t, rate, window_s=bias_window_s)
        steps = 0.5 * (rate[1:] + rate[:-1]) * np.diff(t)[:, None]
        angle = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
        return cls.from_fog(t, angle, np.eye(3))

    def window_mean(self, start_s: FloatArray, length_s: float) -> FloatArray:
        """Mean integrated rotation over windows ``[start, start + length]``, (N, 3)."""
        if length_s <= 1e-6:
            return np.stack([np.interp(start_s, self.t_s, self.angle[:, i]) for i in range(3)], 1)
        a = np.stack([np.interp(start_s, self.t_s, self.cumulative[:, i]) for i in range(3)], 1)
        b = np.stack(
            [np.interp(start_s + length_s, self.t_s, self.cumulative[:, i]) for i in range(3)], 1
        )
        return (b - a) / length_s


def predicted_rotations(gyro: AngleTrack, starts_s: FloatArray, exposure_s: float) -> FloatArray:
    """Rotation between consecutive exposure centroids as the gyro sees it, (N − 1, 3).

    Args:
        starts_s: (N,) exposure starts of consecutive frames, or (N − 1, 2) per pair the two
            window starts (a rolling shutter: each pair's frame starts plus its tracks' mean
            row delay, :func:`pair_starts`).
    """
    starts = np.asarray(starts_s, dtype=float)
    if starts.ndim == 2:
        mean = gyro.window_mean(starts.ravel(), exposure_s).reshape(-1, 2, 3)
        return mean[:, 1] - mean[:, 0]
    mean = gyro.window_mean(starts, exposure_s)
    return mean[1:] - mean[:-1]


def pair_starts(starts_s: FloatArray, row_delay_s: FloatArray) -> FloatArray:
    """Per pair the two frames' window starts seen at its tracks' rows, (N − 1, 2).

    A rolling-shutter row ``y`` starts exposing ``row_delay_s(y)`` after row 0, so the tracks of
    a pair (mean row delay ``d``) see the windows ``[start + d, start + d + exposure]``.

    Args:
        starts_s: (N,) exposure starts of row 0.
        row_delay_s: (N − 1,) each pair's mean row delay.
    """
    starts = np.asarray(starts_s, dtype=float)
    delay = np.asarray(row_delay_s, dtype=float)
    return np.stack([starts[:-1] + delay, starts[1:] + delay], axis=1)


def gyro_covers(
    gyro: AngleTrack, starts_s: FloatArray, *, exposure_s: float, margin_s: float
) -> NDArray[np.bool_]:
    """Which frame pairs the gyro record covers at every shift within ``±margin_s``, (N − 1,).

    A pair is covered when both windows ``[start − margin, start + exposure + margin]`` lie
    inside the record: beyond it :meth:`AngleTrack.window_mean` would hold the last angle and
    predict a rotation that never happened (a frame after the gyro's end looks still).

    Args:
        starts_s: (N,) or (N − 1, 2) window starts as :func:`predicted_rotations` takes them.
    """
    starts = np.asarray(starts_s, dtype=float)
    if starts.ndim == 1:
        starts = np.stack([starts[:-1], starts[1:]], axis=1)
    lo = np.min(starts, axis=1) - margin_s
    hi = np.max(starts, axis=1) + exposure_s + margin_s
    return np.asarray((lo >= gyro.t_s[0]) & (hi <= gyro.t_s[-1]), dtype=bool)


def shift_coverage(
    gyro: AngleTrack, base_starts_s: FloatArray, shifts_s: FloatArray, exposure_s: float
) -> NDArray[np.bool_]:
    """Which frame pairs the gyro record covers at each candidate shift, (S, N − 1).

    A pair takes part at a shift when both its windows, moved by it, lie inside the record
    (:func:`gyro_covers` with no margin): a pair near an end of the record counts at every shift
    whose prediction it has, so a turn in the record's last half second still fixes the shift.

    Args:
        base_starts_s: (N,) or (N − 1, 2) window starts as :func:`predicted_rotations` takes them.
        shifts_s: (S,) candidate shifts, s.
    """
    starts = np.asarray(base_starts_s, dtype=float)
    if starts.ndim == 1:
        starts = np.stack([starts[:-1], starts[1:]], axis=1)
    lo = np.min(starts, axis=1)[None, :] + np.asarray(shifts_s, dtype=float)[:, None]
    hi = np.max(starts, axis=1)[None, :] + exposure_s + np.asarray(shifts_s, dtype=float)[:, None]
    return np.asarray((lo >= gyro.t_s[0]) & (hi <= gyro.t_s[-1]), dtype=bool)


#: Fewest of the pairs with weight that a candidate shift must cover, as a fraction of the most
#: any shift covers: a shift that keeps only a few pairs is no candidate (its mean cost rests on
#: too little).
MIN_COVERED_FRACTION = 0.5


def _cost(
    gyro: AngleTrack,
    measured: FloatArray,
    base_starts_s: FloatArray,
    shifts_s: FloatArray,
    exposure_s: float,
    weights: FloatArray,
    *,
    fit_gain: bool = False,
    robust_chi2: float | None = None,
    groups: FloatArray | None = None,
) -> FloatArray:
    """Weighted mean squared rotation residual for each candidate shift, (S,).

    ``weights`` is per pair (N − 1,) or per pair and axis (N − 1, 3). With ``fit_gain`` each
    axis of the prediction is scaled by its least-squares gain first, so a systematic
    under-estimate of the image rotation (parallax, blur) does not bias the shift.

    At each shift only the pairs the gyro record covers there take part (:func:`shift_coverage`)
    and the cost is their mean; a shift covering fewer than :data:`MIN_COVERED_FRACTION` of the
    most covered gets ``inf``.

    With ``robust_chi2`` the weights are inverse variances and each pair's normalised squared
    residual ``q = Σ w r²`` enters through Tukey's biweight, ``ρ(q) = c²/3 · (1 − (1 − q/c²)³)``
    for ``q < c² = robust_chi2`` and ``c²/3`` beyond: a pair is an outlier or not at each shift
    by its own residual there, not by a mask decided at another shift. The result is then the
    mean ρ over the weighted pairs.

    With ``groups`` (:func:`~lbds.dataset.rotation_bias.bias_groups`) each shift's residuals
    lose their fitted bias per window and axis first
    (:func:`~lbds.dataset.rotation_bias.fitted_bias`).
    """
    out = np.empty(shifts_s.shape[0])
    w = weights if weights.ndim == 2 else weights[:, None]
    used = np.any(w > 0, axis=1)
    cover = shift_coverage(gyro, base_starts_s, shifts_s, exposure_s) & used[None, :]
    counts = np.count_nonzero(cover, axis=1)
    least = MIN_COVERED_FRACTION * max(int(np.max(counts, initial=0)), 1)
    for k, shift in enumerate(shifts_s):
        if counts[k] < least or counts[k] == 0:
            out[k] = np.inf
            continue
        wk = w * cover[k][:, None]
        pred = predicted_rotations(gyro, base_starts_s + shift, exposure_s)
        if fit_gain:
            gain = np.sum(wk * measured * pred, 0) / np.maximum(np.sum(wk * pred * pred, 0), 1e-30)
            pred = pred * np.clip(gain, 0.0, None)
        r = measured - pred
        if groups is not None:
            r = r - fitted_bias(r, wk, groups, robust_chi2=robust_chi2)
        if robust_chi2 is None:
            out[k] = float(np.sum(wk * r * r) / max(float(np.sum(wk)), 1e-300))
            continue
        q = np.minimum(np.sum(w * r * r, axis=1)[cover[k]] / robust_chi2, 1.0)
        out[k] = float(robust_chi2 / 3 * np.mean(1.0 - (1.0 - q) ** 3))
    return out


def _pair_losses(
    gyro: AngleTrack,
    measured: FloatArray,
    base_starts_s: FloatArray,
    shifts_s: FloatArray,
    exposure_s: float,
    weights: FloatArray,
    robust_chi2: float,
    groups: FloatArray | None = None,
) -> FloatArray:
    """Each pair's Tukey-biweight loss ``ρ(Σ w r²)`` at each shift (as :func:`_cost`), (S, P);
    NaN where the gyro record does not cover the pair at that shift."""
    w = weights if weights.ndim == 2 else weights[:, None]
    out = np.empty((shifts_s.shape[0], measured.shape[0]))
    cover = shift_coverage(gyro, base_starts_s, shifts_s, exposure_s)
    for k, shift in enumerate(shifts_s):
        r = measured - predicted_rotations(gyro, base_starts_s + shift, exposure_s)
        if groups is not None:
            r = r - fitted_bias(r, w * cover[k][:, None], groups, robust_chi2=robust_chi2)
        q = np.minimum(np.sum(w * r * r, axis=1) / robust_chi2, 1.0)
        out[k] = robust_chi2 / 3 * (1.0 - (1.0 - q) ** 3)
    out[~cover] = np.nan
    return out


#: Margin around the coarse optimum within which the gyro must cover a pair for it to take part
#: in the sub-millisecond refinement (its ±3 ms grid and more).
REFINE_MARGIN_S = 0.02

#: Half-width within which the search steps at its fine step throughout (a frame-rate camera
#: against its host stamps, the search before it widened to ±2 s); beyond, coarse to fine.
DENSE_SEARCH_S = 0.5


def search_grid(
    cost: Callable[[FloatArray], FloatArray],
    *,
    search_s: float,
    step_s: float,
    coarse_factor: int = 4,
    minima: int = 5,
) -> tuple[FloatArray, FloatArray]:
    """Coarse to fine: the cost at every ``step_s`` within ±:data:`DENSE_SEARCH_S`, at every
    ``coarse_factor · step_s`` beyond it up to ±``search_s``, then at every ``step_s`` within
    ±2 coarse steps of the ``minima`` lowest local minima found beyond.

    Args:
        cost: the cost of an array of shifts, (S,) → (S,).
        search_s: the search's half-width, s; step_s: its fine step, s.

    Returns:
        The shifts evaluated (ascending) and their costs, (S,) each.
    """
    dense_s = min(search_s, DENSE_SEARCH_S)
    dense = np.arange(-dense_s, dense_s + step_s / 2, step_s)
    if search_s <= DENSE_SEARCH_S + 1e-9:
        return dense, cost(dense)
    coarse_step = coarse_factor * step_s
    outer = np.arange(dense_s + coarse_step, search_s + coarse_step / 2, coarse_step)
    coarse = np.concatenate([-outer[::-1], dense, outer])
    c = cost(coarse)
    finite = np.isfinite(c)
    lower = np.r_[True, c[1:] <= c[:-1]] & np.r_[c[:-1] <= c[1:], True] & finite
    lower &= np.abs(coarse) > dense_s
    picks = np.flatnonzero(lower)
    picks = picks[np.argsort(c[picks])][:minima]
    fine_all = np.arange(-search_s, search_s + step_s / 2, step_s)
    near = np.zeros(fine_all.size, dtype=bool)
    for k in picks:
        near |= np.abs(fine_all - coarse[k]) <= 2 * coarse_step + 1e-12
    near &= np.abs(fine_all) > dense_s + 1e-9
    extra = fine_all[near]
    shifts = np.concatenate([coarse, extra])
    costs = np.concatenate([c, cost(extra)])
    order = np.argsort(shifts, kind="stable")
    shifts, costs = shifts[order], costs[order]
    keep = np.r_[True, np.diff(shifts) > 1e-9]
    return shifts[keep], costs[keep]


def bootstrap_shift(
    gyro: AngleTrack,
    measured: FloatArray,
    base_starts_s: FloatArray,
    *,
    shift_s: float,
    exposure_s: float,
    weights: FloatArray,
    robust_chi2: float,
    search_s: float,
    coarse_step_s: float = 0.001,
    replicates: int = 400,
    block_pairs: int = 5,
    level: float = 0.95,
    seed: int = 0,
    bias_window_s: float | None = None,
) -> tuple[float, float, float]:
    """Confidence interval of the shift: a moving-block bootstrap over the frame pairs.

    Each replicate draws blocks of ``block_pairs`` consecutive pairs with replacement (pairs
    share frames and the walk's slow translation, so their residuals are not independent) and
    re-finds the minimum of the same robust cost (:func:`_cost` with ``weights``) over the whole
    search window at twice the coarse step, on a 0.1 ms grid within ±10 ms of ``shift_s``,
    refined by a parabola. A cost without one distinct minimum sends replicates to other minima,
    and the interval widens to show it. The interval is widened to the delete-one jackknife's
    ``shift_s ± t · SE`` (Student's t with one pair fewer degrees of freedom than pairs) where
    that is wider: with a few pairs the bootstrap's blocks overlap and its interval is too
    narrow (measured on 1.3 s clips of 8 pairs in ``bench/sync_accuracy.py``).

    Args:
        shift_s: the estimate (:func:`align_shift`).
        weights: (P, 3) inverse variances at the estimate (:func:`pair_noise_weights`).
        robust_chi2: the biweight's cut, as in the estimate.
        search_s, coarse_step_s: the estimate's search window and coarse step.
        replicates, block_pairs, level, seed: the bootstrap's size, block length, coverage and
            random seed (the interval is reproducible).
        bias_window_s: the image bias's window
            (:func:`~lbds.dataset.rotation_bias.bias_groups`), fitted at each shift over all
            pairs, as in the estimate.

    Returns:
        The interval's low and high ends and the replicates' standard deviation, s; NaN if
        fewer than two pairs have weight.
    """
    valid = np.all(np.isfinite(measured), axis=1)
    used = np.flatnonzero(valid & np.any(weights > 0, axis=1))
    if used.size < 2:
        return float("nan"), float("nan"), float("nan")
    meas = np.where(valid[:, None], measured, 0.0)
    step = 2 * coarse_step_s  # far from the estimate a replicate's minimum needs no finer grid
    dense_s = min(search_s, DENSE_SEARCH_S)
    outer = np.arange(dense_s + 2 * step, search_s + step, 2 * step)  # coarser still beyond
    coarse = np.concatenate([-outer[::-1], np.arange(-dense_s, dense_s + step / 2, step), outer])
    fine = shift_s + np.arange(-0.01, 0.01 + 5e-5, 1e-4)
    grid = np.unique(np.concatenate([coarse, fine]))
    groups = bias_groups(base_starts_s, bias_window_s)
    losses = _pair_losses(gyro, meas, base_starts_s, grid, exposure_s, weights, robust_chi2, groups)
    losses = losses[:, used]
    covered = np.isfinite(losses)
    losses = np.where(covered, losses, 0.0)
    rng = np.random.default_rng(seed)
    block = max(1, min(block_pairs, used.size))
    n_blocks = -(-used.size // block)
    first = rng.integers(0, used.size - block + 1, (replicates, n_blocks))
    drawn = (first[:, :, None] + np.arange(block)).reshape(replicates, -1)[:, : used.size]
    counts = np.stack([np.bincount(row, minlength=used.size) for row in drawn])
    shifts = _replicate_minima(grid, losses, covered, counts)
    alpha = (1.0 - level) / 2
    lo, hi = np.quantile(shifts, [alpha, 1.0 - alpha])
    # Few pairs: the blocks overlap and the replicates barely differ, so the percentile interval
    # is too narrow; the delete-one jackknife's standard error with Student's t is not.
    m = used.size
    if groups is None:
        left_out = _replicate_minima(grid, losses, covered, 1.0 - np.eye(m))
    else:  # the bias trades against the shift on a short clip: fitted again without each pair
        left_out = _jackknife_with_bias(
            gyro, meas, base_starts_s, fine, exposure_s, weights, robust_chi2, groups, used
        )
    jack_se = float(np.sqrt((m - 1) / m * np.sum((left_out - left_out.mean()) ** 2)))
    half = float(student_t.ppf(1.0 - alpha, m - 1)) * jack_se
    lo, hi = min(float(lo), shift_s - half), max(float(hi), shift_s + half)
    return lo, hi, max(float(np.std(shifts)), jack_se)


def _jackknife_with_bias(
    gyro: AngleTrack,
    measured: FloatArray,
    base_starts_s: FloatArray,
    shifts_s: FloatArray,
    exposure_s: float,
    weights: FloatArray,
    robust_chi2: float,
    groups: FloatArray,
    used: NDArray[np.int64],
) -> FloatArray:
    """Delete-one jackknife of the shift with the image bias fitted again without each pair
    (:func:`_pair_losses` fits it over all), on ``shifts_s`` (S,), (len(used),).

    Args:
        measured: (P, 3) with 0 where NaN; weights: (P, 3); groups: (P, G); used: the pairs
            with weight.
    """
    pred = np.stack([predicted_rotations(gyro, base_starts_s + sh, exposure_s) for sh in shifts_s])
    cover = shift_coverage(gyro, base_starts_s, shifts_s, exposure_s)  # (S, P)
    residual = measured[None] - pred  # (S, P, 3)
    out = np.empty(used.size)
    for n, i in enumerate(used):
        keep = np.zeros(measured.shape[0], dtype=bool)
        keep[used] = True
        keep[i] = False
        w = weights[None] * (cover & keep[None])[:, :, None]  # (S, P, 3)
        wb = w
        for _ in range(2):  # as fitted_bias: a weighted mean, one biweight reweighting
            num = np.einsum("pg,spa->sga", groups, wb * residual)
            bias = np.einsum("pg,sga->spa", groups, num / np.maximum(
                np.einsum("pg,spa->sga", groups, wb), 1e-300))  # fmt: skip
            q = np.minimum(np.sum(w * (residual - bias) ** 2, axis=2) / robust_chi2, 1.0)
            wb = w * ((1.0 - q) ** 2)[:, :, None]
        rho = robust_chi2 / 3 * (1.0 - (1.0 - q) ** 3)
        taken = cover & keep[None]
        with np.errstate(invalid="ignore", divide="ignore"):
            cost = np.where(taken.any(axis=1), np.sum(rho * taken, 1) / taken.sum(1), np.inf)
        k = int(np.argmin(cost))
        near = np.abs(shifts_s - shifts_s[k]) <= 0.0008
        out[n] = _parabola_vertex(shifts_s[near], cost[near]) if near.sum() >= 3 else shifts_s[k]
    return out


def _replicate_minima(
    grid: FloatArray, losses: FloatArray, covered: NDArray[np.bool_], counts: FloatArray
) -> FloatArray:
    """Each replicate's shift: the minimum of its mean loss over the pairs it draws (counts)
    that the record covers at each shift, refined by a parabola, (B,).

    Args:
        grid: (S,) shifts; losses, covered: (S, P) per pair (0 where not covered);
        counts: (B, P) how often each replicate draws each pair.
    """
    n_cover = counts @ covered.T.astype(float)
    least = MIN_COVERED_FRACTION * np.max(n_cover, axis=1, keepdims=True)
    with np.errstate(invalid="ignore", divide="ignore"):
        costs = np.where(n_cover >= np.maximum(least, 1), (counts @ losses.T) / n_cover, np.inf)
    shifts = np.empty(counts.shape[0])
    for b in range(counts.shape[0]):
        k = int(np.argmin(costs[b]))
        near = np.abs(grid - grid[k]) <= 0.0008
        if np.count_nonzero(near) < 3:
            near = np.zeros(grid.size, dtype=bool)
            near[max(k - 1, 0) : k + 2] = True
        shifts[b] = _parabola_vertex(grid[near], costs[b, near]) if near.sum() >= 3 else grid[k]
    return shifts


def _parabola_vertex(x: FloatArray, y: FloatArray) -> float:
    """Abscissa of the vertex of the least-squares parabola through (x, y); argmin if not convex."""
    c2, c1, _ = np.polyfit(x - x[0], y, 2)
    if c2 <= 0:
        return float(x[np.argmin(y)])
    return float(np.clip(x[0] - c1 / (2 * c2), x[0], x[-1]))


def pair_noise_weights(
    gyro: AngleTrack,
    measured: FloatArray,
    starts_s: FloatArray,
    *,
    exposure_s: float,
    blur_scale_rad: float = 0.0025,
    bias_window_s: float | None = None,
) -> FloatArray:
    """Inverse variances of the rotation residual per frame pair and axis, (N − 1, 3); 0 if NaN.

    The axes are not equally well measured: the camera's translation (a walking robot's bounce)
    shifts the image like a rotation about the camera's x and y axes, never like one about its
    optical axis, so x and y residuals can be an order of magnitude larger. Each axis' noise is
    its robust residual spread at ``starts_s``, and each pair's grows with the blur the gyro
    predicts within its two exposures (tracking in blurred frames is both noisier and biased):
    ``σ² = σ_axis² · (1 + (blur / blur_scale)²)``. With ``bias_window_s`` the residuals
    lose their median per window and axis first (:func:`~lbds.dataset.rotation_bias.bias_groups`).
    """
    return _residuals_and_noise_weights(
        gyro, measured, starts_s, exposure_s=exposure_s, blur_scale_rad=blur_scale_rad,
        bias_window_s=bias_window_s,
    )[1]  # fmt: skip


def _residuals_and_noise_weights(
    gyro: AngleTrack,
    measured: FloatArray,
    starts_s: FloatArray,
    *,
    exposure_s: float,
    blur_scale_rad: float,
    bias_window_s: float | None = None,
) -> tuple[FloatArray, FloatArray]:
    """The rotation residuals (N − 1, 3; 0 where NaN; less their bias per window) and
    :func:`pair_noise_weights`."""
    valid = np.all(np.isfinite(measured), axis=1)
    valid &= gyro_covers(gyro, starts_s, exposure_s=exposure_s, margin_s=0.0)
    meas = np.where(valid[:, None], measured, 0.0)
    r = meas - predicted_rotations(gyro, starts_s, exposure_s)
    r[~valid] = 0.0
    if not valid.any():
        return r, np.zeros_like(meas)
    groups = bias_groups(starts_s, bias_window_s)
    if groups is not None:
        for g in groups.T.astype(bool):
            if np.any(g & valid):
                r[g] -= np.median(r[g & valid], axis=0)
        r[~valid] = 0.0
    flat = np.asarray(starts_s, dtype=float).ravel()
    blur = np.linalg.norm(
        gyro.window_mean(flat + exposure_s, 0.0) - gyro.window_mean(flat, 0.0), axis=1
    )
    if np.ndim(starts_s) == 2:
        pair_blur = np.max(blur.reshape(-1, 2), axis=1)
    else:
        pair_blur = np.maximum(blur[1:], blur[:-1])
    inflate = 1.0 + (pair_blur / blur_scale_rad) ** 2
    sigma = 1.4826 * np.median(np.abs(r[valid] / np.sqrt(inflate[valid, None])), axis=0) + 1e-7
    weights = valid[:, None] / (sigma[None, :] ** 2 * inflate[:, None])
    return r, np.asarray(weights, dtype=float)


def pair_weights(
    gyro: AngleTrack,
    measured: FloatArray,
    starts_s: FloatArray,
    *,
    exposure_s: float,
    sigmas: float = 3.0,
    blur_scale_rad: float = 0.0025,
    bias_window_s: float | None = None,
) -> FloatArray:
    """:func:`pair_noise_weights`, 0 for outliers at ``starts_s``, (N − 1, 3).

    Pairs whose normalised residual exceeds ``sigmas`` per axis (``√(Σ w r²) ≥ sigmas · √3``:
    tracking failures, NaN) get weight 0.
    """
    r, weights = _residuals_and_noise_weights(
        gyro, measured, starts_s, exposure_s=exposure_s, blur_scale_rad=blur_scale_rad,
        bias_window_s=bias_window_s,
    )  # fmt: skip
    keep = np.sum(weights * r * r, axis=1) < 3 * sigmas**2
    return np.asarray(weights * keep[:, None], dtype=float)


#: Least BIC gain (``n ln(RSS₀ / RSS₁) − k ln n`` over the pairs' 3 n residuals) for which the
#: image bias is fitted: 10 is "very strong" evidence (Kass and Raftery 1995). A walk past a
#: wall gains thousands; a clip with no translation gains nothing and keeps the plain fit.
BIAS_EVIDENCE_BIC = 10.0


def align_shift(
    gyro: AngleTrack,
    measured: FloatArray,
    base_starts_s: FloatArray,
    *,
    exposure_s: float,
    search_s: float = 0.5,
    coarse_step_s: float = 0.001,
    frame_period_s: float = 1 / 15,
    inlier_sigmas: float = 3.0,
    biweight_sigmas: float = 4.685,
    bootstrap_replicates: int = 400,
    bias_window_s: float | None = None,
) -> ShiftFit:
    """Shift of the exposure starts that best aligns image and gyro rotations.

    Args:
        gyro: the FOG track on host time.
        measured: (N − 1, 3) image rotation increments (NaN rows are skipped).
        base_starts_s: (N,) first guess of each exposure start on host time; the true starts are
            ``base_starts_s + shift`` with ``|shift| ≤ search_s``.
        exposure_s: exposure length, s.
        coarse_step_s: grid step of the coarse search.
        frame_period_s: used to judge the peak's sharpness (second-best minimum ≥ ¼ frame away).
        inlier_sigmas: pairs with residuals beyond this many robust sigmas per axis at the
            optimum are outliers for the quality figures (``n_pairs``, RMS, peak ratio, standard
            error).
        biweight_sigmas: after a first, unweighted coarse search the pairs are weighted per
            axis and by their blur (:func:`pair_noise_weights`) and the searches repeated with
            a robust cost, Tukey's biweight with this tuning constant per axis (4.685: 95 %
            efficiency for Gaussian noise): each pair is judged by its residual at each
            candidate shift, and tracking failures get no weight. Rejecting outliers once, at
            the coarse optimum, made the answer depend on where the 1 ms grid fell (up to
            0.8 ms on a simulated run): the pairs that disagree with that grid point, the
            most informative ones, are dropped and the grid point is kept.
        bootstrap_replicates: of the confidence interval (:func:`bootstrap_shift`); 0: none.
        bias_window_s: the image rotations' bias per axis is fitted with the shift, one per
            window of this length (``inf``: one for the clip; None: none), so that a steady
            translation posing as rotation does not pull the shift
            (:func:`~lbds.dataset.rotation_bias.bias_groups`); kept only where its BIC gain
            exceeds :data:`BIAS_EVIDENCE_BIC`.

    Returns:
        The fit; ``start_offset_s`` is the shift.
    """
    valid = np.all(np.isfinite(measured), axis=1)
    weights = valid.astype(float)
    meas = np.where(valid[:, None], measured, 0.0)
    bias_windows = groups = bias_groups(base_starts_s, bias_window_s)

    def cost(sh: FloatArray, w: FloatArray, robust: float | None = None) -> FloatArray:
        return _cost(
            gyro, meas, base_starts_s, sh, exposure_s, w, robust_chi2=robust, groups=groups
        )

    def search(w: FloatArray, robust: float | None) -> tuple[FloatArray, FloatArray]:
        return search_grid(lambda sh: cost(sh, w, robust), search_s=search_s, step_s=coarse_step_s)

    shifts, coarse = search(weights, None)
    if bias_windows is not None:
        # The bias only where the images show one: by the BIC of the unweighted fits with and
        # without it (on a short clip a bias and a shift explain the same smooth motion).
        with_bias = float(np.min(coarse))
        groups = None
        plain_shifts, plain = search(weights, None)
        n_obs = 3 * int(np.count_nonzero(valid))
        ratio = float(np.min(plain)) / max(with_bias, 1e-300)
        penalty = 3 * bias_windows.shape[1] * np.log(max(n_obs, 2))
        if n_obs * np.log(max(ratio, 1e-300)) - penalty > BIAS_EVIDENCE_BIC:
            groups = bias_windows
        else:
            shifts, coarse, bias_window_s = plain_shifts, plain, None
    best = float(shifts[np.argmin(coarse)])
    # Weigh the axes and pairs by their noise around that first optimum, search again with a
    # robust cost that judges each pair by its residual at every candidate shift.
    cut = 3 * biweight_sigmas**2
    for _ in range(2):
        noise = pair_noise_weights(
            gyro, measured, base_starts_s + best, exposure_s=exposure_s, bias_window_s=bias_window_s
        )
        shifts, coarse = search(noise, cut)
        best = float(shifts[np.argmin(coarse)])

    # The refinement's pairs are those the record covers within ±REFINE_MARGIN_S of the coarse
    # optimum, one set for its whole grid: a pair entering or leaving within it would make the
    # cost the parabola is fitted to jump.
    fixed = gyro_covers(gyro, base_starts_s + best, exposure_s=exposure_s, margin_s=REFINE_MARGIN_S)
    noise = pair_noise_weights(
        gyro, np.where(fixed[:, None], measured, np.nan), base_starts_s + best,
        exposure_s=exposure_s, bias_window_s=bias_window_s,
    )  # fmt: skip
    local = np.arange(best - 3 * coarse_step_s, best + 3 * coarse_step_s + 1e-12, 1e-4)
    fine = cost(local, noise, cut)
    centre = float(local[np.argmin(fine)])
    near = np.abs(local - centre) <= 0.0008
    shift = _parabola_vertex(local[near], fine[near])
    weights = pair_weights(
        gyro, measured, base_starts_s + shift, exposure_s=exposure_s, sigmas=inlier_sigmas,
        bias_window_s=bias_window_s,
    )  # fmt: skip

    pred = predicted_rotations(gyro, base_starts_s + shift, exposure_s)
    bias = np.zeros_like(pred)
    if groups is not None:
        bias = fitted_bias(meas - pred, weights, groups)
    pred = pred + bias
    w = np.any(weights > 0, axis=1)
    mean_bias = [float(b) for b in (np.mean(bias[w], axis=0) if w.any() else np.zeros(3))]
    res = meas[w] - pred[w]
    rms = float(np.sqrt(np.mean(np.sum(res * res, axis=1))))
    corr = float(np.sum(meas[w] * pred[w]) / np.sqrt(np.sum(meas[w] ** 2) * np.sum(pred[w] ** 2)))
    far = np.abs(shifts - shift) > frame_period_s / 4
    coarse_w = cost(shifts[far], weights)
    coarse_w = coarse_w[np.isfinite(coarse_w)]
    best_cost = float(cost(np.array([shift]), weights)[0])
    h = 1e-4
    jac = (
        predicted_rotations(gyro, base_starts_s + shift + h, exposure_s)
        - predicted_rotations(gyro, base_starts_s + shift - h, exposure_s)
    ) / (2 * h)
    full_res = meas - pred
    dof = max(int(np.count_nonzero(weights)) - 1, 1)
    chi2 = float(np.sum(weights * full_res**2)) / dof
    shift_std = float(np.sqrt(chi2 / max(float(np.sum(weights * jac**2)), 1e-30)))
    ci = (float("nan"),) * 3
    if bootstrap_replicates > 0:
        final_noise = pair_noise_weights(
            gyro,
            measured,
            base_starts_s + shift,
            exposure_s=exposure_s,
            bias_window_s=bias_window_s,
        )
        ci = bootstrap_shift(
            gyro, measured, base_starts_s, shift_s=shift, exposure_s=exposure_s,
            weights=final_noise, robust_chi2=cut, search_s=search_s,
            coarse_step_s=coarse_step_s, replicates=bootstrap_replicates,
            bias_window_s=bias_window_s,
        )  # fmt: skip
    return ShiftFit(
        start_offset_s=shift,
        exposure_s=exposure_s,
        rms_rad=rms,
        correlation=corr,
        peak_ratio=float(np.min(coarse_w) / max(best_cost, 1e-30)) if coarse_w.size else np.inf,
        shift_std_s=shift_std,
        n_pairs=int(np.count_nonzero(w)),
        ci_low_s=ci[0],
        ci_high_s=ci[1],
        bootstrap_std_s=ci[2],
        image_bias_rad=(mean_bias[0], mean_bias[1], mean_bias[2]),
    )


def estimate_exposure(
    gyro: AngleTrack,
    measured: FloatArray,
    base_starts_s: FloatArray,
    *,
    centre_shift_s: float,
    candidates_s: FloatArray,
    weights: FloatArray | None = None,
    bias_window_s: float | None = None,
) -> tuple[float, FloatArray]:
    """Exposure length that best explains the image rotations, the exposure centroid held fixed.

    Args:
        centre_shift_s: the fitted exposure centroid is ``base_starts_s + centre_shift_s``.
        candidates_s: (E,) exposure lengths to try.
        weights: (N − 1,) or (N − 1, 3) pair weights (:func:`pair_weights`); all valid when None.
        bias_window_s: the image bias fitted with each length (:func:`align_shift`).

    Returns:
        The best length (parabolic refinement) and the cost of each candidate (E,).
    """
    valid = np.all(np.isfinite(measured), axis=1)
    if weights is None:
        weights = valid.astype(float)
    else:
        weights = weights * (valid[:, None] if weights.ndim == 2 else valid)
    meas = np.where(valid[:, None], measured, 0.0)
    groups = bias_groups(base_starts_s, bias_window_s)
    costs = np.array(
        [
            _cost(
                gyro, meas, base_starts_s, np.array([centre_shift_s - e / 2]), e, weights,
                groups=groups,
            )[0]
            for e in candidates_s
        ]
    )  # fmt: skip
    k = int(np.argmin(costs))
    lo, hi = max(k - 2, 0), min(k + 3, candidates_s.size)
    if hi - lo >= 3:
        return _parabola_vertex(candidates_s[lo:hi], costs[lo:hi]), costs
    return float(candidates_s[k]), costs
