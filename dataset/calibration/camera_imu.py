"""Each gyro against the camera: the rotation between their axes, the time offset, the gyro bias.

The camera's orientation in each view comes from the target (PnP,
:func:`~lbds.dataset.calibration.view_poses.view_poses`); the
rotation between two consecutive views, seen in the camera's axes, must equal the gyro's rotation
over the same interval turned into the camera's axes. :func:`calibrate_camera_gyro` fits the three
unknowns (pure numpy/scipy, no I/O):

* ``R_camera_gyro`` (3, 3): gyro axes → camera axes, ``ω_camera = R · ω_gyro``;
* ``time_offset_s``: ``t_gyro = t_camera + time_offset_s`` (Kalibr's ``timeshift_cam_imu``): add
  it to a view's camera time to get the gyro-clock instant that view shows;
* ``gyro_bias_rad_s`` (3,): in gyro axes; the gyro reads ``ω_true + bias``.

Steps:

1. Per view pair (consecutive views no more than :data:`MAX_GAP_INTERVALS` frame intervals
   apart), the camera's mean rate ``log(R_tc,iᵀ R_tc,i+1) / Δt`` and the gyro's mean rate over the
   shifted interval ``[t_i + δ, t_i+1 + δ]`` (its cumulative integral interpolated there).
2. A coarse search of δ over ±``max_offset_s``: the rotation-invariant rate magnitudes
   ``|ω_camera|`` against ``|ω_gyro|`` (a truncated squared difference), refined by a parabola.
3. ``R`` and ``b`` from Kabsch/Procrustes on the rate vectors at that δ.
4. Joint nonlinear least squares (``soft_l1``) over a rotation vector, δ and b on the relative
   rotation residuals ``log(ΔR_camᵀ · R ΔR_gyro(δ, b) Rᵀ) / Δt`` (rad/s), where ``ΔR_gyro`` is the
   gyro's orientation track (exact composition of its samples) slerped at the shifted instants,
   with the bias taken out inside the integration, ``Exp(−b Δt/2) · ΔR_gyro(δ, 0) · Exp(−b Δt/2)``
   (second order in the interval's rotation; ``ΔR_gyro · Exp(−b Δt)`` would turn the fitted
   rotation by ½ Δt |b| about b: 0.11° on EuRoC's imu_april, whose z bias is 0.077 rad/s); then
   a plain least-squares polish on the inlier pairs.
5. Uncertainty: 1σ from the Jacobian (``s² (JᵀJ)⁻¹``) and from resampling the view pairs, the
   one reported: per parameter the larger of a moving-block bootstrap's (blocks keep the
   correlation of neighbouring pairs, which share a view) and the batch means' over
   :data:`BATCHES` contiguous batches (errors that change along the run). Checked by coverage in
   ``bench/calibration_accuracy.py``; on EuRoC's imu_april over 20 windows of 30 % of the run the
   moving-block bootstrap alone put the full run's rotation within 2σ in 80–85 % of them about
   x and z, with the batch means 95 % about x, 80 % about z (windows of 60 %: 100 %).
   :func:`calibrate_views_gyro` adds the camera's principal-point σ to the rotation's
   (:func:`with_principal_point_sigma`), which no resampling sees; on the virtual rig (radtan,
   20 ms readout, 6 seeds, both gyros) the truth lies within 2σ in 27 of 36 axis cases without
   it, 34 of 36 with it (the two left: about z, 2.2σ and 2.5σ, both gyros of one seed).

Rolling shutter: a view's pose is the camera's orientation at the mean instant of the rows its
corners were seen on, the frame's stamp plus ``mean(rows) · line_delay_s`` (:func:`view_poses`);
``time_offset_s`` is then the offset of row 0. :func:`view_poses` corrects the skew to first order
(:mod:`.rolling_shutter`); :func:`calibrate_views_gyro` then solves the poses again with the
gyro's rotation within each frame (:mod:`.rolling_shutter_poses`) and fits once more.

Wrong poses (a detection error, a planar target's pose flip, a chessboard's reversed corner
order) make outlier pairs: the robust fit down-weights them and the polish leaves out pairs beyond
:data:`OUTLIER_SIGMAS` (``pairs_outliers``).

It refuses (:class:`CalibrationRefusedError`, one line of figures) rather than guess: too few
views or pairs, motion that does not turn about every axis (:data:`MIN_EXCITATION`), or a time
offset whose cost has no distinct minimum (:data:`MIN_PEAK_RATIO`) or whose minimum lies at the
edge of the search.
"""

# R is a matrix, as in the thesis.
# ruff: noqa: N803, N806

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from lbds.dataset.calibration.detections import View
from lbds.dataset.calibration.rolling_shutter import is_video
from lbds.dataset.calibration.rolling_shutter_poses import (
    RollingShutterFit,
    solve_rolling_shutter_poses,
)
from lbds.dataset.calibration.view_poses import (
    MAX_VIEW_RMS_PX,
    MIN_VIEW_POINTS,
    ViewPoses,
    frame_times_s,
    view_poses,
)
from lbds.dataset.quaternions import (
    cumulative_rotations,
    quat_exp,
    quat_inverse,
    quat_log,
    quat_multiply,
)
from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

#: Views further apart than this many (median) frame intervals make no pair (two: one dropped view).
MAX_GAP_INTERVALS = 2.5
#: Fewest views with a pose, and fewest view pairs, to calibrate from.
MIN_VIEWS = 20
MIN_PAIRS = 20
#: Least ratio of the smallest to the largest eigenvalue of Σ ω ωᵀ (camera rates, centred): below
#: it the motion does not turn the rig about every axis and one axis of R is unobservable.
MIN_EXCITATION = 0.02
#: Least ratio of the coarse cost at the best offset more than a frame interval away to the cost
#: at the optimum: below it the offset has no distinct minimum. Measured (2026-12-16): EuRoC's
#: imu_april 6.6, the tests' synthetic rig 15; a gyro of white noise 1.001, the rig's own gyro
#: played backwards 1.09.
MIN_PEAK_RATIO = 2.0
#: The coarse optimum must lie this far inside ±max_offset_s (else the minimum may lie beyond).
EDGE_MARGIN_S = 0.002
#: The coarse cost truncates each pair's squared difference at this many robust sigmas (of the
#: plain mean-square optimum), so a few wrong poses do not flatten it.
TRUNCATE_SIGMAS = 5.0
#: Coarse offset grid step, s.
COARSE_STEP_S = 0.001
#: The fine fit takes the pairs within the gyro's samples at the coarse offset ± this, s.
FINE_MARGIN_S = 0.05
#: Pairs whose residual (the norm of its 3 axes) exceeds this many robust per-axis sigmas are
#: outliers in the final polish (χ²₃ = 64: Gaussian pairs are never out; on the EuRoC fixture the
#: heavy tail of blurred views leaves out 7–9 % of the pairs).
OUTLIER_SIGMAS = 8.0
#: Contiguous batches of the pairs whose fits' spread bounds σ from below (batch means).
BATCHES = 4
#: Rolling-shutter pose solves, each with the gyro's rotation of the fit before it (the offset and
#: rotation it uses improve with each).
ROLLING_SHUTTER_PASSES = 2
#: The sign convention, as written into the output.
SIGN_CONVENTION = (
    "t_gyro = t_camera + time_offset_s (Kalibr timeshift_cam_imu); omega_camera = "
    "R_camera_<gyro> @ (omega_gyro - gyro_bias_rad_s)"
)


class CalibrationRefusedError(InputError):
    """The views and the gyro do not determine the calibration (figures in the message)."""


# --- the gyro ---------------------------------------------------------------------------------


@dataclass(frozen=True)
class GyroModel:
    """A gyro's samples prepared for interval means and relative rotations.

    Attributes:
        t_s: (N,) sample times, s, strictly increasing.
        omega: (N, 3) rates, gyro axes, rad/s.
        cumulative: (N, 3) ∫ ω dt from ``t_s[0]`` (trapezoid), rad.
        orientation: (N, 4) quaternions (x, y, z, w): the orientation at each sample in the axes
            of the first, each step the exact rotation of the step's mean rate.
        steps: (N − 1, 3) those steps' rotation vectors (between samples the rotation is slerped:
            a constant rate).
    """

    t_s: FloatArray
    omega: FloatArray
    cumulative: FloatArray
    orientation: FloatArray
    steps: FloatArray

    @classmethod
    def from_samples(cls, t_s: ArrayLike, omega: ArrayLike) -> "GyroModel":
        """Args: t_s (N,) seconds; omega (N, 3) rad/s (sorted here, repeated times dropped)."""
        t = np.asarray(t_s, dtype=np.float64)
        w = np.asarray(omega, dtype=np.float64).reshape(-1, 3)
        order = np.argsort(t, kind="stable")
        t, w = t[order], w[order]
        keep = np.concatenate([[True], np.diff(t) > 0])
        t, w = t[keep], w[keep]
        if t.size < 2:
            raise InputError("the gyro needs at least two samples at different times")
        steps = 0.5 * (w[1:] + w[:-1]) * np.diff(t)[:, None]
        cumulative = np.concatenate([np.zeros((1, 3)), np.cumsum(steps, axis=0)])
        orientation = cumulative_rotations(steps).as_quat()
        return cls(t, w, cumulative, orientation, steps)

    def mean_rates(self, start_s: FloatArray, end_s: FloatArray) -> FloatArray:
        """Mean rate over each interval ``[start, end]``, (..., 3) for (...) starts and ends."""
        a = np.stack([np.interp(start_s, self.t_s, self.cumulative[:, k]) for k in range(3)], -1)
        b = np.stack([np.interp(end_s, self.t_s, self.cumulative[:, k]) for k in range(3)], -1)
        return (b - a) / (end_s - start_s)[..., None]

    def at(self, t_s: FloatArray) -> FloatArray:
        """The orientation (..., 4) at instants (...) (clamped to the samples), slerped."""
        t = np.clip(t_s, self.t_s[0], self.t_s[-1])
        k = np.clip(np.searchsorted(self.t_s, t, side="right") - 1, 0, self.t_s.size - 2)
        fraction = (t - self.t_s[k]) / (self.t_s[k + 1] - self.t_s[k])
        return quat_multiply(self.orientation[k], quat_exp(fraction[..., None] * self.steps[k]))

    def relative(self, start_s: FloatArray, end_s: FloatArray) -> FloatArray:
        """The gyro's orientation at each end in its axes at the start, (..., 4)."""
        return quat_multiply(quat_inverse(self.at(start_s)), self.at(end_s))


# --- the fit ----------------------------------------------------------------------------------


@dataclass(frozen=True)
class CameraGyroCalibration:
    """The fitted rotation, offset and bias with their 1σ uncertainties and fit figures.

    Attributes:
        R_camera_gyro: (3, 3) gyro axes → camera axes.
        time_offset_s: ``t_gyro = t_camera + time_offset_s``.
        gyro_bias_rad_s: (3,) gyro axes.
        rotation_sigma_deg: (3,) 1σ of the rotation about the camera's x, y, z axes, degrees.
        time_offset_sigma_s, gyro_bias_sigma_rad_s: 1σ of the offset and (3,) of the bias.
        jacobian_sigma: the same three from the Jacobian (``rotation_deg``, ``time_offset_s``,
            ``gyro_bias_rad_s``); the fields above are the bootstrap's when it ran, else these.
            The Jacobian's treats the pairs as independent, but neighbouring pairs share a view
            and their residuals are anti-correlated, so it overstates σ (synthetic rig: 2–10×).
        bootstrap_sigma: the same from the bootstrap (empty when it did not run).
        residual_rms_rad_s: RMS of the inlier pairs' rate residuals (per axis).
        views_used: views whose pose entered some inlier pair.
        pairs_used: inlier view pairs of the final fit; pairs_outliers: the pairs left out.
        coarse_offset_s: the offset of the coarse search; peak_ratio its distinctness.
        excitation: smallest over largest eigenvalue of the camera rates' Σ ω ωᵀ.
        bootstrap_resamples: resamples run.
        camera_sigma_deg: (3,) the part of ``rotation_sigma_deg`` about x, y, z from the camera's
            principal point (:func:`with_principal_point_sigma`), degrees; zeros without it.
    """

    R_camera_gyro: FloatArray
    time_offset_s: float
    gyro_bias_rad_s: FloatArray
    rotation_sigma_deg: FloatArray
    time_offset_sigma_s: float
    gyro_bias_sigma_rad_s: FloatArray
    jacobian_sigma: dict[str, list[float] | float]
    bootstrap_sigma: dict[str, list[float] | float]
    residual_rms_rad_s: float
    views_used: int
    pairs_used: int
    pairs_outliers: int
    coarse_offset_s: float
    peak_ratio: float
    excitation: float
    bootstrap_resamples: int
    camera_sigma_deg: FloatArray = field(default_factory=lambda: np.zeros(3))


@dataclass(frozen=True)
class _Pairs:
    """Consecutive view pairs: instants (P,), intervals (P,), camera rotations and mean rates."""

    start_s: FloatArray
    end_s: FloatArray
    camera: FloatArray
    camera_rates: FloatArray
    first: NDArray[np.intp]


def view_pairs(t_s: FloatArray, R_target_camera: FloatArray) -> _Pairs:
    """Consecutive views at most :data:`MAX_GAP_INTERVALS` median frame intervals apart."""
    dt = np.diff(t_s)
    if dt.size == 0:
        return _Pairs(
            np.zeros(0), np.zeros(0), Rotation.identity(0), np.zeros((0, 3)), np.zeros(0, np.intp)
        )
    interval = float(np.median(dt[dt > 0])) if np.any(dt > 0) else 0.0
    first = np.flatnonzero((dt > 0) & (dt <= MAX_GAP_INTERVALS * interval))
    orient = Rotation.from_matrix(R_target_camera)
    relative = orient[first].inv() * orient[first + 1]
    rates = relative.as_rotvec() / dt[first, None]
    return _Pairs(t_s[first], t_s[first + 1], relative.as_quat(), rates, first)


def calibrate_camera_gyro(
    view_t_s: ArrayLike,
    R_target_camera: ArrayLike,
    gyro_t_s: ArrayLike,
    gyro_omega: ArrayLike,
    *,
    max_offset_s: float = 0.5,
    bootstrap: int = 200,
    block_pairs: int = 10,
    seed: int = 0,
) -> CameraGyroCalibration:
    """Fit the gyro's rotation into the camera, its time offset and bias (module docstring).

    Args:
        view_t_s: (V,) each view's observation instant, seconds, on the camera's clock.
        R_target_camera: (V, 3, 3) each view's camera axes → target axes.
        gyro_t_s: (N,) gyro sample times, seconds, same origin as ``view_t_s`` (gyro clock).
        gyro_omega: (N, 3) gyro rates, gyro axes, rad/s.
        max_offset_s: the coarse search spans ±this (more than a frame interval: the peak ratio
            compares the optimum with offsets a frame interval away).
        bootstrap: moving-block bootstrap resamples (0: Jacobian uncertainty only).
        block_pairs: consecutive pairs per bootstrap block.
        seed: the bootstrap's random seed.

    Raises:
        CalibrationRefusedError: too few views or pairs, one-axis motion, no distinct offset.
        InputError: arrays of the wrong shape.
    """
    t_v = np.asarray(view_t_s, dtype=np.float64).ravel()
    R_tc = np.asarray(R_target_camera, dtype=np.float64).reshape(-1, 3, 3)
    if t_v.size != R_tc.shape[0]:
        raise InputError(f"{t_v.size} view times but {R_tc.shape[0]} view orientations")
    if t_v.size < MIN_VIEWS:
        raise CalibrationRefusedError(
            f"only {t_v.size} views with a target pose, at least {MIN_VIEWS} are needed"
        )
    order = np.argsort(t_v, kind="stable")
    gyro = GyroModel.from_samples(gyro_t_s, gyro_omega)
    every_pair = view_pairs(t_v[order], R_tc[order])
    pairs = _within(every_pair, gyro, -max_offset_s, max_offset_s)
    if pairs.start_s.size < MIN_PAIRS:
        raise CalibrationRefusedError(
            f"only {pairs.start_s.size} consecutive view pairs lie within the gyro's samples "
            f"[{gyro.t_s[0]:.3f}, {gyro.t_s[-1]:.3f}] s ± {max_offset_s:g} s (views "
            f"{t_v.min():.3f} … {t_v.max():.3f} s), at least {MIN_PAIRS} are needed; are both "
            "on the same clock?"
        )
    excitation = _excitation(pairs.camera_rates)
    if not excitation >= MIN_EXCITATION:
        raise CalibrationRefusedError(
            f"the motion does not turn the camera about every axis: smallest/largest eigenvalue "
            f"of the rates' Σωωᵀ is {excitation:.4f} (at least {MIN_EXCITATION:g} needed) over "
            f"{pairs.start_s.size} view pairs; rotate about all three axes"
        )
    interval = float(np.median(pairs.end_s - pairs.start_s))
    if not interval < max_offset_s:
        raise CalibrationRefusedError(
            f"the views are {interval:.3f} s apart (median), longer than the time offset's search "
            f"±{max_offset_s:g} s, so no offset stands out; give consecutive frames of a video"
        )
    coarse, peak_ratio = _coarse_offset(gyro, pairs, max_offset_s, interval)
    if not peak_ratio >= MIN_PEAK_RATIO:
        raise CalibrationRefusedError(
            f"the time offset has no distinct minimum: peak ratio {peak_ratio:.2f} (at least "
            f"{MIN_PEAK_RATIO:g}) at {coarse * 1e3:+.1f} ms of ±{max_offset_s * 1e3:.0f} ms over "
            f"{pairs.start_s.size} view pairs; does the gyro move with the camera?"
        )
    if not abs(coarse) <= max_offset_s - EDGE_MARGIN_S:
        raise CalibrationRefusedError(
            f"the time offset's best value {coarse * 1e3:+.1f} ms lies at the edge of the search "
            f"(±{max_offset_s * 1e3:.0f} ms, peak ratio {peak_ratio:.2f}); widen the search "
            "(max_offset_s) or check that the views and the gyro are on the same clock"
        )
    # The fine fit also takes the pairs near the gyro's ends that the search's window left out.
    pairs = _within(every_pair, gyro, coarse - FINE_MARGIN_S, coarse + FINE_MARGIN_S)
    R0, b0 = _kabsch(
        pairs.camera_rates, gyro.mean_rates(pairs.start_s + coarse, pairs.end_s + coarse)
    )
    x0 = np.concatenate([np.zeros(3), [coarse], b0])
    scale = _robust_scale(_residuals(x0, R0, gyro, pairs))
    robust = least_squares(
        _residuals, x0, args=(R0, gyro, pairs), loss="soft_l1", f_scale=max(scale, 1e-6),
        x_scale=np.array([1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3]), method="trf",
    )  # fmt: skip
    after = _residuals(robust.x, R0, gyro, pairs)
    per_pair = np.linalg.norm(after.reshape(-1, 3), axis=1)
    inliers = np.flatnonzero(per_pair <= OUTLIER_SIGMAS * max(_robust_scale(after), 1e-12))
    used = _subset(pairs, inliers)
    if used.start_s.size < MIN_PAIRS:
        raise CalibrationRefusedError(
            f"only {used.start_s.size} of {pairs.start_s.size} view pairs agree with the gyro "
            f"(residual within {OUTLIER_SIGMAS:g} σ), at least {MIN_PAIRS} are needed"
        )
    final = least_squares(_residuals, robust.x, args=(R0, gyro, used), method="trf")
    x = final.x
    residual = final.fun
    dof = max(residual.size - x.size, 1)
    s2 = float(residual @ residual) / dof
    J = final.jac
    cov = s2 * np.linalg.pinv(J.T @ J)
    jac_sigma = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    boot_sigma = _bootstrap(x, residual, J, bootstrap, block_pairs, seed)
    sigma_all = jac_sigma if boot_sigma is None else boot_sigma
    R = Rotation.from_rotvec(x[:3]) * Rotation.from_matrix(R0)
    views = np.unique(np.concatenate([used.first, used.first + 1]))
    result = CameraGyroCalibration(
        R_camera_gyro=R.as_matrix(),
        time_offset_s=float(x[3]),
        gyro_bias_rad_s=x[4:].copy(),
        rotation_sigma_deg=np.rad2deg(sigma_all[:3]),
        time_offset_sigma_s=float(sigma_all[3]),
        gyro_bias_sigma_rad_s=sigma_all[4:].copy(),
        jacobian_sigma=_sigma_dict(jac_sigma),
        bootstrap_sigma={} if boot_sigma is None else _sigma_dict(boot_sigma),
        residual_rms_rad_s=float(np.sqrt(np.mean(residual**2))),
        views_used=int(views.size),
        pairs_used=int(used.start_s.size),
        pairs_outliers=int(pairs.start_s.size - used.start_s.size),
        coarse_offset_s=float(coarse),
        peak_ratio=float(peak_ratio),
        excitation=float(excitation),
        bootstrap_resamples=0 if boot_sigma is None else int(bootstrap),
    )
    log.info("camera-gyro: offset %.3f ms (coarse %.1f), %d pairs (%d outliers), rms %.4f rad/s",
             result.time_offset_s * 1e3, coarse * 1e3, result.pairs_used, result.pairs_outliers,
             result.residual_rms_rad_s)  # fmt: skip
    return result


def _within(pairs: _Pairs, gyro: GyroModel, low_s: float, high_s: float) -> _Pairs:
    """The pairs whose interval, shifted by any offset in [low, high], lies within the gyro's."""
    inside = (pairs.start_s + low_s >= gyro.t_s[0]) & (pairs.end_s + high_s <= gyro.t_s[-1])
    return _subset(pairs, np.flatnonzero(inside))


def _subset(pairs: _Pairs, index: NDArray[np.intp]) -> _Pairs:
    return _Pairs(
        pairs.start_s[index], pairs.end_s[index], pairs.camera[index],
        pairs.camera_rates[index], pairs.first[index],
    )  # fmt: skip


def _excitation(rates: FloatArray) -> float:
    """Smallest over largest eigenvalue of the centred rates' scatter (robust to outlier pairs)."""
    norm = np.linalg.norm(rates, axis=1)
    keep = norm <= 5.0 * float(np.median(norm)) + 1e-12
    centred = rates[keep] - np.mean(rates[keep], axis=0)
    eig = np.linalg.eigvalsh(centred.T @ centred)
    return float(eig[0] / eig[-1]) if eig[-1] > 0 else 0.0


def _robust_scale(values: FloatArray) -> float:
    """1.4826 × the median absolute value (a robust σ about 0)."""
    return float(1.4826 * np.median(np.abs(values))) if values.size else 0.0


def _coarse_offset(
    gyro: GyroModel, pairs: _Pairs, max_offset_s: float, interval_s: float
) -> tuple[float, float]:
    """Offset minimising the truncated squared difference of the rate magnitudes, and its peak
    ratio (the best cost more than one frame interval away over the optimum's)."""
    shifts = np.arange(-max_offset_s, max_offset_s + 0.5 * COARSE_STEP_S, COARSE_STEP_S)
    cam = np.linalg.norm(pairs.camera_rates, axis=1)
    starts = pairs.start_s[None, :] + shifts[:, None]
    ends = pairs.end_s[None, :] + shifts[:, None]
    gyr = np.linalg.norm(gyro.mean_rates(starts, ends), axis=-1)
    diff = gyr - cam[None, :]
    first = int(np.argmin(np.mean(diff**2, axis=1)))
    cut = TRUNCATE_SIGMAS * max(_robust_scale(diff[first]), 1e-6)
    cost = np.mean(np.minimum(diff**2, cut**2), axis=1)
    k = int(np.argmin(cost))
    best = float(shifts[k])
    if 0 < k < shifts.size - 1:
        c_m, c_0, c_p = cost[k - 1], cost[k], cost[k + 1]
        curvature = c_m - 2 * c_0 + c_p
        if curvature > 0:
            best += float(0.5 * (c_m - c_p) / curvature * COARSE_STEP_S)
    away = np.abs(shifts - shifts[k]) > interval_s
    ratio = float(np.min(cost[away]) / max(cost[k], 1e-300)) if np.any(away) else float("nan")
    return best, ratio


def _kabsch(camera_rates: FloatArray, gyro_rates: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``R``, ``b`` minimising Σ |ω_cam − R (ω_gyro − b)|² (centred Procrustes), twice with the
    pairs beyond 3 robust σ of the first fit left out."""
    keep = np.ones(camera_rates.shape[0], dtype=bool)
    R = np.eye(3)
    b = np.zeros(3)
    for _ in range(2):
        c, g = camera_rates[keep], gyro_rates[keep]
        c_mean, g_mean = c.mean(axis=0), g.mean(axis=0)
        H = (c - c_mean).T @ (g - g_mean)
        U, _, Vt = np.linalg.svd(H)
        D = np.diag([1.0, 1.0, float(np.sign(np.linalg.det(U @ Vt)))])
        R = U @ D @ Vt
        b = g_mean - R.T @ c_mean
        error = np.linalg.norm(camera_rates - (gyro_rates - b) @ R.T, axis=1)
        keep = error <= 3.0 * max(_robust_scale(error), 1e-9)
    return R, b


def _residuals(x: FloatArray, R0: FloatArray, gyro: GyroModel, pairs: _Pairs) -> FloatArray:
    """Per pair ``log(ΔR_camᵀ · R ΔR_gyro Rᵀ) / Δt`` (P · 3,), rad/s; x = [φ, δ, b],
    ``R = Exp(φ) R0``."""
    q_R = quat_multiply(quat_exp(x[:3]), Rotation.from_matrix(R0).as_quat())
    delta, bias = float(x[3]), x[4:]
    dt = pairs.end_s - pairs.start_s
    gyro_rel = gyro.relative(pairs.start_s + delta, pairs.end_s + delta)
    # The bias is removed inside the integration: to second order in the interval's rotation,
    # Exp(−b Δt/2) ΔR Exp(−b Δt/2). (A bias post-multiplied as ΔR Exp(−b Δt) leaves a rate
    # error ½ Δt ω × b: on the EuRoC fixture a 0.11° rotation about the bias's axis.)
    half = quat_exp(-0.5 * bias[None, :] * dt[:, None])
    gyro_rel = quat_multiply(quat_multiply(half, gyro_rel), half)
    in_camera = quat_multiply(quat_multiply(q_R, gyro_rel), quat_inverse(q_R))
    error = quat_log(quat_multiply(quat_inverse(pairs.camera), in_camera)) / dt[:, None]
    return error.ravel()


def _bootstrap(
    x: FloatArray,
    residual: FloatArray,
    J: FloatArray,
    resamples: int,
    block: int,
    seed: int,
) -> FloatArray | None:
    """1σ of [φ (camera axes, rad), δ, b], or None: per parameter the larger of a moving-block
    bootstrap's over the pairs and the batch means' over :data:`BATCHES` contiguous batches.

    Each resample's (and batch's) fit is one Gauss–Newton step from the optimum on its pairs'
    rows of the residuals ``residual`` (P · 3,) and Jacobian ``J`` (P · 3, 7) (the problem is
    near linear over their spread: on the EuRoC fixture 30 full refits gave the same σ within
    3 %). Batch means: the spread of the batches' fits over √BATCHES, which sees errors that
    change along the run (the motion, the blur) that blocks of a second do not.
    """
    n = residual.size // 3
    if resamples <= 1 or n < 2 * block:
        return None
    rng = np.random.default_rng(seed)
    blocks = int(np.ceil(n / block))
    r3 = residual.reshape(n, 3)
    J3 = J.reshape(n, 3, -1)

    def step(index: NDArray[np.intp]) -> FloatArray:
        return -np.linalg.lstsq(J3[index].reshape(-1, x.size), r3[index].ravel(), rcond=None)[0]

    samples = np.empty((resamples, x.size))
    for k in range(resamples):
        starts = rng.integers(0, n - block + 1, size=blocks)
        samples[k] = step((starts[:, None] + np.arange(block)[None, :]).ravel()[:n])
    batches = np.array([step(part) for part in np.array_split(np.arange(n), BATCHES)])
    batch_sigma = np.std(batches, axis=0, ddof=1) / np.sqrt(BATCHES)
    return np.maximum(np.std(samples, axis=0, ddof=1), batch_sigma)


def _sigma_dict(sigma: FloatArray) -> dict[str, list[float] | float]:
    return {
        "rotation_deg": np.rad2deg(sigma[:3]).tolist(),
        "time_offset_s": float(sigma[3]),
        "gyro_bias_rad_s": sigma[4:].tolist(),
    }


def with_principal_point_sigma(
    fit: CameraGyroCalibration, camera: Camera, sigma_px: tuple[float, float]
) -> CameraGyroCalibration:
    """The fit with the camera's principal-point uncertainty in its rotation's σ.

    A principal point off by (Δcx, Δcy) turns every pose's camera axes by Δcy/fy about x and
    Δcx/fx about y, and the fitted ``R_camera_gyro`` with them, whatever the motion; no
    resampling of the views sees it. On the virtual rig's radtan lens (seed 3) a cx 3.4 px off
    (fx 1720 px: 0.11°) turned both gyros' rotations by 0.12° about y where their bootstrap σ
    was 0.011° and 0.035°. Added in quadrature (``sigma_px``: σ of cx, cy, pixels).
    """
    K = camera.camera_matrix
    term = np.rad2deg([sigma_px[1] / K[1, 1], sigma_px[0] / K[0, 0], 0.0])
    total = np.sqrt(fit.rotation_sigma_deg**2 + term**2)
    return replace(fit, rotation_sigma_deg=total, camera_sigma_deg=term)


@dataclass(frozen=True)
class ViewsGyroCalibration:
    """What :func:`calibrate_views_gyro` found: the poses it fitted on, the fit, the RS solve.

    Attributes:
        poses: the views' poses the final fit used.
        calibration: the final camera–gyro fit.
        rolling_shutter: the joint rolling-shutter solve between the two fits (None for a global
            shutter, or views that are no video).
    """

    poses: ViewPoses
    calibration: CameraGyroCalibration
    rolling_shutter: RollingShutterFit | None


def calibrate_views_gyro(
    views: Sequence[View],
    camera: Camera,
    gyro_t_s: ArrayLike,
    gyro_omega: ArrayLike,
    *,
    origin_ns: int,
    times_s: ArrayLike | None = None,
    max_offset_s: float = 0.5,
    bootstrap: int = 200,
    principal_point_sigma_px: tuple[float, float] | None = None,
) -> ViewsGyroCalibration:
    """Poses of the views, then the camera–gyro fit; under a rolling shutter twice.

    With ``camera.line_delay_s`` > 0 and views of a video, a first fit on the first-order
    corrected poses (:func:`view_poses`) gives the gyro's rotation within each frame, every pose
    is solved again with it (:mod:`.rolling_shutter_poses`), and the fit is run on those. On the
    virtual rig's radtan lens (20 ms readout) the rotation's error fell from 0.82° to 0.02°.

    Args:
        views, camera, origin_ns, times_s: as :func:`view_poses` takes them.
        gyro_t_s, gyro_omega, max_offset_s, bootstrap: as :func:`calibrate_camera_gyro`.
        principal_point_sigma_px: σ of the camera's cx, cy (its calibration's), added to the
            rotation's σ (:func:`with_principal_point_sigma`); None: not known, not added.
    """
    found = _views_gyro(
        views, camera, gyro_t_s, gyro_omega, origin_ns=origin_ns, times_s=times_s,
        max_offset_s=max_offset_s, bootstrap=bootstrap,
    )  # fmt: skip
    if principal_point_sigma_px is None:
        return found
    fit = with_principal_point_sigma(found.calibration, camera, principal_point_sigma_px)
    return replace(found, calibration=fit)


def _views_gyro(
    views: Sequence[View],
    camera: Camera,
    gyro_t_s: ArrayLike,
    gyro_omega: ArrayLike,
    *,
    origin_ns: int,
    times_s: ArrayLike | None,
    max_offset_s: float,
    bootstrap: int,
) -> ViewsGyroCalibration:
    poses = view_poses(views, camera, origin_ns=origin_ns, times_s=times_s)
    if poses.t_s.size < MIN_VIEWS:
        raise CalibrationRefusedError(
            f"only {poses.t_s.size} of {len(views)} views give the target's pose "
            f"({poses.dropped_few_points} with fewer than {MIN_VIEW_POINTS} corners or corners "
            f"no pose fits, e.g. all at one pixel; {poses.dropped_rms} reprojecting worse than "
            f"{MAX_VIEW_RMS_PX:g} px), at least {MIN_VIEWS} are needed; check the detections"
        )
    video = is_video([v.t_ns for v in views])
    rolling = camera.line_delay_s > 0.0 and video
    fit = calibrate_camera_gyro(
        poses.t_s, poses.R_target_camera, gyro_t_s, gyro_omega, max_offset_s=max_offset_s,
        bootstrap=0 if rolling else bootstrap,
    )  # fmt: skip
    if not rolling:
        return ViewsGyroCalibration(poses, fit, None)
    base = frame_times_s(views, origin_ns=origin_ns, times_s=times_s)
    gyro = GyroModel.from_samples(gyro_t_s, gyro_omega)
    solved = None
    for rolling_pass in range(1, ROLLING_SHUTTER_PASSES + 1):
        solved = solve_rolling_shutter_poses(
            [views[i] for i in poses.view_index],
            camera,
            frame_times_s=base[poses.view_index],
            R_target_camera=poses.R_target_camera,
            p_target_camera=poses.p_target_camera,
            gyro_rotation=lambda start, end: quat_log(gyro.relative(start, end)),
            R_camera_gyro=fit.R_camera_gyro,
            time_offset_s=fit.time_offset_s,
            gyro_bias_rad_s=fit.gyro_bias_rad_s,
        )
        poses = replace(
            poses, R_target_camera=solved.R_target_camera, p_target_camera=solved.p_target_camera
        )
        fit = calibrate_camera_gyro(
            poses.t_s, poses.R_target_camera, gyro_t_s, gyro_omega, max_offset_s=max_offset_s,
            bootstrap=bootstrap if rolling_pass == ROLLING_SHUTTER_PASSES else 0,
        )  # fmt: skip
    return ViewsGyroCalibration(poses, fit, solved)
