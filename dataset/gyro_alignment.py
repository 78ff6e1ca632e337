"""The camera's exposure timing from the images against the gyro (thesis §4.5): pure numpy.

The image "position" of a blurred frame is the camera's orientation averaged over its exposure
window, so the rotation measured between two consecutive frames (:mod:`lbds.dataset.
image_rotations`) equals the difference of the gyro's window means over the two exposures.
:class:`AngleTrack` holds the FOG's integrated angles in camera axes ready for window means;
:func:`align_shift` finds the shift of the exposure windows that best explains the measured
rotations (a coarse search with a robust Tukey-biweight cost, then a parabolic refinement), with
per-pair weights from the pairs' residual spread and predicted blur (:func:`pair_weights`);
:func:`estimate_exposure` does the same for the exposure length.
"""

import logging
from dataclasses import dataclass

import numpy as np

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
    """

    start_offset_s: float
    exposure_s: float
    rms_rad: float
    correlation: float
    peak_ratio: float
    shift_std_s: float
    n_pairs: int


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
    """Rotation between consecutive exposure centroids as the gyro sees it, (N − 1, 3)."""
    mean = gyro.window_mean(starts_s, exposure_s)
    return mean[1:] - mean[:-1]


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
) -> FloatArray:
    """Weighted mean squared rotation residual for each candidate shift, (S,).

    ``weights`` is per pair (N − 1,) or per pair and axis (N − 1, 3). With ``fit_gain`` each
    axis of the prediction is scaled by its least-squares gain first, so a systematic
    under-estimate of the image rotation (parallax, blur) does not bias the shift.

    With ``robust_chi2`` the weights are inverse variances and each pair's normalised squared
    residual ``q = Σ w r²`` enters through Tukey's biweight, ``ρ(q) = c²/3 · (1 − (1 − q/c²)³)``
    for ``q < c² = robust_chi2`` and ``c²/3`` beyond: a pair is an outlier or not at each shift
    by its own residual there, not by a mask decided at another shift. The result is then the
    mean ρ over the weighted pairs.
    """
    out = np.empty(shifts_s.shape[0])
    w = weights if weights.ndim == 2 else weights[:, None]
    used = np.any(w > 0, axis=1)
    total = max(float(np.sum(w)), 1e-300)
    for k, shift in enumerate(shifts_s):
        pred = predicted_rotations(gyro, base_starts_s + shift, exposure_s)
        if fit_gain:
            gain = np.sum(w * measured * pred, 0) / np.maximum(np.sum(w * pred * pred, 0), 1e-30)
            pred = pred * np.clip(gain, 0.0, None)
        r = measured - pred
        if robust_chi2 is None:
            out[k] = float(np.sum(w * r * r) / total)
            continue
        q = np.minimum(np.sum(w * r * r, axis=1)[used] / robust_chi2, 1.0)
        out[k] = float(robust_chi2 / 3 * np.mean(1.0 - (1.0 - q) ** 3)) if q.size else 0.0
    return out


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
) -> FloatArray:
    """Inverse variances of the rotation residual per frame pair and axis, (N − 1, 3); 0 if NaN.

    The axes are not equally well measured: the camera's translation (a walking robot's bounce)
    shifts the image like a rotation about the camera's x and y axes, never like one about its
    optical axis, so x and y residuals can be an order of magnitude larger. Each axis' noise is
    its robust residual spread at ``starts_s``, and each pair's grows with the blur the gyro
    predicts within its two exposures (tracking in blurred frames is both noisier and biased):
    ``σ² = σ_axis² · (1 + (blur / blur_scale)²)``.
    """
    return _residuals_and_noise_weights(
        gyro, measured, starts_s, exposure_s=exposure_s, blur_scale_rad=blur_scale_rad
    )[1]


def _residuals_and_noise_weights(
    gyro: AngleTrack,
    measured: FloatArray,
    starts_s: FloatArray,
    *,
    exposure_s: float,
    blur_scale_rad: float,
) -> tuple[FloatArray, FloatArray]:
    """The rotation residuals (N − 1, 3; 0 where NaN) and :func:`pair_noise_weights`."""
    valid = np.all(np.isfinite(measured), axis=1)
    meas = np.where(valid[:, None], measured, 0.0)
    r = meas - predicted_rotations(gyro, starts_s, exposure_s)
    if not valid.any():
        return r, np.zeros_like(meas)
    blur = np.linalg.norm(
        gyro.window_mean(starts_s + exposure_s, 0.0) - gyro.window_mean(starts_s, 0.0), axis=1
    )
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
) -> FloatArray:
    """:func:`pair_noise_weights`, 0 for outliers at ``starts_s``, (N − 1, 3).

    Pairs whose normalised residual exceeds ``sigmas`` per axis (``√(Σ w r²) ≥ sigmas · √3``:
    tracking failures, NaN) get weight 0.
    """
    r, weights = _residuals_and_noise_weights(
        gyro, measured, starts_s, exposure_s=exposure_s, blur_scale_rad=blur_scale_rad
    )
    keep = np.sum(weights * r * r, axis=1) < 3 * sigmas**2
    return np.asarray(weights * keep[:, None], dtype=float)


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

    Returns:
        The fit; ``start_offset_s`` is the shift.
    """
    valid = np.all(np.isfinite(measured), axis=1)
    weights = valid.astype(float)
    meas = np.where(valid[:, None], measured, 0.0)
    shifts = np.arange(-search_s, search_s + coarse_step_s / 2, coarse_step_s)
    coarse = _cost(gyro, meas, base_starts_s, shifts, exposure_s, weights)
    best = float(shifts[np.argmin(coarse)])
    # Weigh the axes and pairs by their noise around that first optimum, search again with a
    # robust cost that judges each pair by its residual at every candidate shift.
    cut = 3 * biweight_sigmas**2
    for _ in range(2):
        noise = pair_noise_weights(gyro, measured, base_starts_s + best, exposure_s=exposure_s)
        coarse = _cost(gyro, meas, base_starts_s, shifts, exposure_s, noise, robust_chi2=cut)
        best = float(shifts[np.argmin(coarse)])

    noise = pair_noise_weights(gyro, measured, base_starts_s + best, exposure_s=exposure_s)
    local = np.arange(best - 3 * coarse_step_s, best + 3 * coarse_step_s + 1e-12, 1e-4)
    fine = _cost(gyro, meas, base_starts_s, local, exposure_s, noise, robust_chi2=cut)
    centre = float(local[np.argmin(fine)])
    near = np.abs(local - centre) <= 0.0008
    shift = _parabola_vertex(local[near], fine[near])
    weights = pair_weights(
        gyro, measured, base_starts_s + shift, exposure_s=exposure_s, sigmas=inlier_sigmas
    )

    pred = predicted_rotations(gyro, base_starts_s + shift, exposure_s)
    w = np.any(weights > 0, axis=1)
    res = meas[w] - pred[w]
    rms = float(np.sqrt(np.mean(np.sum(res * res, axis=1))))
    corr = float(np.sum(meas[w] * pred[w]) / np.sqrt(np.sum(meas[w] ** 2) * np.sum(pred[w] ** 2)))
    far = np.abs(shifts - shift) > frame_period_s / 4
    coarse_w = _cost(gyro, meas, base_starts_s, shifts[far], exposure_s, weights)
    best_cost = float(_cost(gyro, meas, base_starts_s, np.array([shift]), exposure_s, weights)[0])
    h = 1e-4
    jac = (
        predicted_rotations(gyro, base_starts_s + shift + h, exposure_s)
        - predicted_rotations(gyro, base_starts_s + shift - h, exposure_s)
    ) / (2 * h)
    full_res = meas - pred
    dof = max(int(np.count_nonzero(weights)) - 1, 1)
    chi2 = float(np.sum(weights * full_res**2)) / dof
    shift_std = float(np.sqrt(chi2 / max(float(np.sum(weights * jac**2)), 1e-30)))
    return ShiftFit(
        start_offset_s=shift,
        exposure_s=exposure_s,
        rms_rad=rms,
        correlation=corr,
        peak_ratio=float(np.min(coarse_w) / max(best_cost, 1e-30)) if coarse_w.size else np.inf,
        shift_std_s=shift_std,
        n_pairs=int(np.count_nonzero(w)),
    )


def estimate_exposure(
    gyro: AngleTrack,
    measured: FloatArray,
    base_starts_s: FloatArray,
    *,
    centre_shift_s: float,
    candidates_s: FloatArray,
    weights: FloatArray | None = None,
) -> tuple[float, FloatArray]:
    """Exposure length that best explains the image rotations, the exposure centroid held fixed.

    Args:
        centre_shift_s: the fitted exposure centroid is ``base_starts_s + centre_shift_s``.
        candidates_s: (E,) exposure lengths to try.
        weights: (N − 1,) or (N − 1, 3) pair weights (:func:`pair_weights`); all valid when None.

    Returns:
        The best length (parabolic refinement) and the cost of each candidate (E,).
    """
    valid = np.all(np.isfinite(measured), axis=1)
    if weights is None:
        weights = valid.astype(float)
    else:
        weights = weights * (valid[:, None] if weights.ndim == 2 else valid)
    meas = np.where(valid[:, None], measured, 0.0)
    costs = np.array(
        [
            _cost(gyro, meas, base_starts_s, np.array([centre_shift_s - e / 2]), e, weights)[0]
            for e in candidates_s
        ]
    )
    k = int(np.argmin(costs))
    lo, hi = max(k - 2, 0), min(k + 3, candidates_s.size)
    if hi - lo >= 3:
        return _parabola_vertex(candidates_s[lo:hi], costs[lo:hi]), costs
    return float(candidates_s[k]), costs
