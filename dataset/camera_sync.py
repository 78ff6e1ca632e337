"""Offline synchronisation of a recording: every device clock and the camera's exposure timing.

Thesis §4.5: the host receive stamps of a camera frame come long after its exposure (transfer),
and a free-running camera's frame rate may differ from its configured one (15 → 14 fps). The
images themselves, compared with the gyro, say when each exposure really happened.

Steps (:func:`synchronise` runs them on a recording; every other function is pure):

1. Each stream's device stamps against its host receive stamps, fitted as the lower envelope
   (:mod:`lbds.dataset.clock_fit`). For the FOG, IMU and mocap the latency floor is small (and the
   serial frames' transmission time is known and removed), so these maps are the answer. For the
   camera the envelope gives the rate and an offset that still contains exposure + transfer.
2. The camera's absolute timing from the images: images and frame info are paired by frame id
   (:mod:`lbds.dataset.frame_match`; frames lacking one are left out and counted), the rotation
   between frames consecutive in the camera's sequence is measured from feature tracks
   (:mod:`lbds.dataset.image_rotations`) and compared with the rotation the FOG predicts between
   the two exposures' centroids (the image "position" of a blurred frame is its orientation
   averaged over the exposure window). A coarse search of the shift over ±0.5 s, then a
   sub-millisecond parabolic refinement, aligns them. Without evidence for one shift (too few
   tracked pairs, no distinct minimum, an optimum at the window's edge) synchronising refuses
   (:mod:`lbds.dataset.sync_checks`) rather than return a guess.

Timeline: host seconds ``t_host_s = (host_ns − time_origin_ns) / 1e9`` with ``time_origin_ns`` of
the ``lbds.run`` record (the first message when the record has none), as in a simulated run's
truth file. Every map is ``t_host_s = rate · t_device_s + offset_s`` with the device times:

* camera: ``device_timestamp / timestamp_tick_hz`` (``/camera/frame_info``),
* fog: ``counter_unwrapped / 600``,
* imu: ``timer_ticks_unwrapped × 0.0065536`` (the map is that of the continuous timer),
* mocap: ``stamp_camera_mid_exposure / hires_clock_hz`` (fitted on ``stamp_transmit``, the same
  clock, which is what the host stamp follows).

For the camera only the exposure window is observable, not when the camera's timestamp event
happened before it: the exposure of the frame stamped ``t_device_s`` starts at
``rate · t_device_s + offset_s + exposure_start_offset_s`` and lasts ``exposure_s``.
``exposure_start_offset_s`` is taken as given (the camera's documented delay, default 0) and
``offset_s`` absorbs the rest, so ``offset_s + exposure_start_offset_s`` (:attr:`SyncResult.
camera_exposure_start_offset_s`) is the quantity to compare with the truth's
``clocks.camera.offset_s + camera.exposure_start_offset_s``.
"""

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lbds.dataset.clock_fit import ClockFit, fit_clock
from lbds.dataset.frame_match import consecutive, match_frames
from lbds.dataset.image_rotations import RotationTracker
from lbds.dataset.rail_sync import RailCameraFit, rail_camera
from lbds.dataset.sync_checks import check_pairs, check_shift, refuse_without_images
from lbds.schemas.errors import RecordingError
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import (
    CAMERA_IMAGE,
    CAMERA_INFO,
    FOG,
    IMU,
    META_CALIBRATION,
    META_RIG,
    META_RUN,
    MOCAP_FRAME,
    RAIL,
)

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]

FOG_RATE_HZ = 600.0
GX1_TICK_S = 0.0065536
GX1_RAW_REPLY_BYTES = 23
SERIAL_BITS_PER_BYTE = 10  # 8N1


@dataclass(frozen=True)
class StreamClock:
    """``t_host_s = rate · t_device_s + offset_s`` for one stream (keys as in the truth file)."""

    offset_s: float
    rate: float

    def host_time(self, t_device_s: FloatArray) -> FloatArray:
        """Host seconds of device seconds, same shape."""
        return self.rate * np.asarray(t_device_s, dtype=float) + self.offset_s

    def to_json(self) -> dict[str, float]:
        return {"offset_s": self.offset_s, "rate": self.rate}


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
class SyncResult:
    """Every clock map of a recording and the camera's exposure timing (module docstring).

    Attributes:
        clocks: ``camera``, ``fog``, ``imu``, ``mocap`` (those present) → map onto host seconds.
        exposure_start_offset_s: the exposure starts this long after the camera's stamp (given).
        exposure_s: exposure length (the camera's report when the images agree, else estimated).
        exposure_s_reported: what ``/camera/frame_info`` says.
        exposure_s_estimated: the length that best explains the images against the gyro (NaN when
            it was not estimated).
        frame_rate_hz: the camera's true frame rate from its stamps; nominal: as configured.
        camera_latency_s: host receive stamp − exposure end, lowest over the frames (transfer).
        fits: the envelope fit of each stream (quality figures).
        shift: the image/gyro alignment.
        time_origin_ns: host ns of ``t_host_s = 0``.
    """

    clocks: dict[str, StreamClock]
    exposure_start_offset_s: float
    exposure_s: float
    exposure_s_reported: float
    exposure_s_estimated: float
    frame_rate_hz: float
    nominal_frame_rate_hz: float
    camera_latency_s: float
    fits: dict[str, ClockFit]
    shift: ShiftFit | None
    time_origin_ns: int
    notes: list[str] = field(default_factory=list)
    #: For the plot of Fig. 4.19/4.20: per frame pair (N − 1,) its time ``t_s`` on the host
    #: timeline and the rotation (rad) the images show and the gyro predicts before and after
    #: the alignment: keys t_s, image, gyro_before, gyro_after, each (N − 1, 3) but t_s.
    curves: dict[str, FloatArray] = field(default_factory=dict)
    #: A rail set: the camera placed from the controller's triggers (None otherwise).
    rail: RailCameraFit | None = None
    #: Exposure start − the camera's stamp event as measured (rail: the trigger), NaN if unseen.
    trigger_to_exposure_s: float = float("nan")
    #: Frames matched by id and left out (:mod:`lbds.dataset.frame_match`): matched, left_out,
    #: info_without_image, image_without_info, repeated_ids, pairs, pairs_tracked (those known).
    frames: dict[str, int] = field(default_factory=dict)

    @property
    def frames_left_out(self) -> int:
        """Frames left out of the image alignment for a missing image or frame info."""
        return int(self.frames.get("left_out", 0))

    @property
    def camera_exposure_start_offset_s(self) -> float:
        """Offset of the map from camera device time to exposure start (observable part)."""
        return self.clocks["camera"].offset_s + self.exposure_start_offset_s

    def to_json(self) -> dict[str, Any]:
        """The clock maps and exposure timing in the truth file's layout, plus quality figures."""
        fits = {
            name: {
                "latency_median_s": f.latency_median_s,
                "latency_p95_s": f.latency_p95_s,
                "n_points": f.n_points,
                "n_rejected": f.n_rejected,
            }
            for name, f in self.fits.items()
        }
        shift = None if self.shift is None else self.shift.__dict__
        rail = None
        if self.rail is not None:
            d = self.rail.delay
            rail = {
                "trigger_rms_s": self.rail.trigger_rms_s,
                "n_triggers": self.rail.n_triggers,
                "trigger_to_exposure_s": self.trigger_to_exposure_s,
                "delay_std_s": float("nan") if d is None else d.delay_std_s,
                "delay_frames": 0 if d is None else d.n_frames,
            }
        return {
            "time_origin_ns": self.time_origin_ns,
            "clocks": {name: c.to_json() for name, c in self.clocks.items()},
            "camera": {
                "exposure_start_offset_s": self.exposure_start_offset_s,
                "exposure_s": self.exposure_s,
                "exposure_s_reported": self.exposure_s_reported,
                "exposure_s_estimated": self.exposure_s_estimated,
                "frame_rate_hz": self.frame_rate_hz,
                "nominal_frame_rate_hz": self.nominal_frame_rate_hz,
                "latency_s": self.camera_latency_s,
            },
            "frames_left_out": self.frames_left_out,
            "quality": {"fits": fits, "shift": shift, "rail": rail, "frames": self.frames},
            "notes": self.notes,
        }


# --- gyro prediction and alignment ----------------------------------------------------------------


@dataclass(frozen=True)
class GyroTrack:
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
    ) -> "GyroTrack":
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


def predicted_rotations(gyro: GyroTrack, starts_s: FloatArray, exposure_s: float) -> FloatArray:
    """Rotation between consecutive exposure centroids as the gyro sees it, (N − 1, 3)."""
    mean = gyro.window_mean(starts_s, exposure_s)
    return mean[1:] - mean[:-1]


def _cost(
    gyro: GyroTrack,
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
    gyro: GyroTrack,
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
    gyro: GyroTrack,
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
    gyro: GyroTrack,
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
    gyro: GyroTrack,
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
    gyro: GyroTrack,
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


# --- the whole recording --------------------------------------------------------------------------


def _seconds(ns: NDArray[Any], origin_ns: int) -> FloatArray:
    return (np.asarray(ns, dtype=np.int64) - np.int64(origin_ns)).astype(float) / 1e9


def _gray(msg: Any) -> NDArray[Any]:
    """A sensor_msgs/Image as an (H, W) uint8 array."""
    data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if msg.encoding in ("mono8", "8UC1"):
        return data.reshape(msg.height, msg.step)[:, : msg.width]
    channels = msg.step // msg.width
    image = data.reshape(msg.height, msg.width, channels)
    return np.asarray(cv2.cvtColor(image[..., :3], cv2.COLOR_RGB2GRAY))


#: Fields read of each topic in the one pass over a recording.
_FIELDS: dict[str, tuple[str, ...]] = {
    FOG.name: ("counter_unwrapped", "angle_rad"),
    IMU.name: ("timer_ticks_unwrapped",),
    MOCAP_FRAME.name: ("stamp_transmit", "stamp_camera_mid_exposure", "hires_clock_hz"),
    CAMERA_INFO.name: (
        "frame_id",
        "device_timestamp",
        "timestamp_tick_hz",
        "exposure_s",
        "frame_rate_hz",
    ),
    RAIL.name: ("sample_index", "position_m", "velocity_setpoint_m_s", "trigger_count"),
}


def read_streams(
    recording: Recording, on_image: Callable[[NDArray[Any], int], None] | None
) -> dict[str, dict[str, NDArray[Any]]]:
    """One pass over a recording: the columns of :data:`_FIELDS`, images fed to ``on_image``.

    Args:
        recording: the open recording.
        on_image: called as ``on_image(image, frame_id)`` with each (H, W) uint8 image and its
            MCAP sequence (the camera's frame id), in log-time order; None: images not read.

    Returns:
        Per topic present, ``log_time_ns`` (N,) and each field (N, ...), in log-time order; with
        ``on_image``, also the images' ``log_time_ns`` and ``frame_id`` (M,).
    """
    present = [name for name in _FIELDS if name in recording.topics]
    with_images = on_image is not None and CAMERA_IMAGE.name in recording.topics
    wanted = present + ([CAMERA_IMAGE.name] if with_images else [])
    columns: dict[str, dict[str, list[Any]]] = {
        name: {key: [] for key in ("log_time_ns", *_FIELDS[name])} for name in present
    }
    if with_images:
        columns[CAMERA_IMAGE.name] = {"log_time_ns": [], "frame_id": []}
    for item in recording.messages(wanted):
        col = columns[item.topic]
        col["log_time_ns"].append(item.log_time_ns)
        if item.topic == CAMERA_IMAGE.name:
            assert on_image is not None
            col["frame_id"].append(item.sequence)
            on_image(_gray(item.message), int(item.sequence))
            continue
        for key in _FIELDS[item.topic]:
            col[key].append(getattr(item.message, key))
    return {
        name: {key: np.asarray(values) for key, values in col.items()}
        for name, col in columns.items()
    }


def _serial_latency_s(device: dict[str, Any], frame_bytes: int) -> float:
    baud = float(device.get("baud", 0) or 0)
    return frame_bytes * SERIAL_BITS_PER_BYTE / baud if baud > 0 else 0.0


def _fog_frame_bytes(device: dict[str, Any]) -> int:
    try:
        from lbds.schemas import frame_spec

        return int(frame_spec(str(device.get("frame_spec", "fog_vg941_3md")))["length"])
    except Exception:  # an unknown spec only costs the latency floor
        log.warning("FOG frame spec unknown; its transmission time is not removed")
        return 0


def fit_sensor_clocks(
    streams: dict[str, dict[str, NDArray[Any]]],
    devices: dict[str, Any],
    origin_ns: int,
    notes: list[str],
) -> dict[str, ClockFit]:
    """Envelope fits of the FOG, IMU and mocap streams that are present (module docstring)."""
    fits: dict[str, ClockFit] = {}
    fog = streams.get(FOG.name)
    if fog is not None and fog["log_time_ns"].size > 1:
        device = devices.get("fog", {})
        fits["fog"] = fit_clock(
            fog["counter_unwrapped"].astype(float) / float(device.get("rate_hz", FOG_RATE_HZ)),
            _seconds(fog["log_time_ns"], origin_ns),
            min_latency_s=_serial_latency_s(device, _fog_frame_bytes(device)),
        )
    imu = streams.get(IMU.name)
    if imu is not None and imu["log_time_ns"].size > 1:
        device = devices.get("imu", {})
        fits["imu"] = fit_clock(
            imu["timer_ticks_unwrapped"].astype(float)
            * float(device.get("timer_tick_s", GX1_TICK_S)),
            _seconds(imu["log_time_ns"], origin_ns),
            min_latency_s=_serial_latency_s(device, GX1_RAW_REPLY_BYTES),
        )
    mocap = streams.get(MOCAP_FRAME.name)
    if mocap is not None and mocap["log_time_ns"].size > 1:
        hz = mocap["hires_clock_hz"].astype(float)
        ticks = mocap["stamp_transmit"].astype(float)
        if np.any(ticks <= 0):
            ticks = mocap["stamp_camera_mid_exposure"].astype(float)
            notes.append("mocap: no transmit stamps; fitted on mid-exposure stamps")
        ok = hz > 0
        fits["mocap"] = fit_clock(ticks[ok] / hz[ok], _seconds(mocap["log_time_ns"][ok], origin_ns))
    return fits


def synchronise(
    recording_path: str | Path,
    *,
    exposure_start_offset_s: float = 0.0,
    search_s: float = 0.5,
    image_scale: float = 0.5,
    exposure_tolerance_s: float = 0.005,
) -> SyncResult:
    """Synchronise a recording: every stream's clock map and the camera's exposure timing.

    Images are matched with their frame info by frame id (:mod:`lbds.dataset.frame_match`);
    frames that lack one of the two are left out and counted (``frames_left_out``, a note).
    Without any FOG the camera's offset comes from its receive envelope (a note says so).

    Args:
        recording_path: the ``.mcap``.
        exposure_start_offset_s: delay from the camera's timestamp event to the exposure start
            (from its documentation; not observable, see the module docstring).
        search_s: half-width of the coarse search of the image/gyro shift.
        image_scale: downscaling of the images before tracking.
        exposure_tolerance_s: the reported exposure is kept when the images' estimate is within
            this of it.

    Returns:
        The maps and timing.

    Raises:
        RecordingError: the file is not a complete recording, has fewer than two frame infos,
            or has FOG samples but the images do not fix the camera's timing (none, flat, too
            few tracked pairs, no distinct minimum: :mod:`lbds.dataset.sync_checks`).
    """
    notes: list[str] = []
    rail_images: dict[int, NDArray[Any]] = {}
    with Recording(recording_path) as rec:
        meta = rec.metadata()
        origin_ns = int(meta.get(META_RUN, {}).get("time_origin_ns", rec.start_ns))
        devices: dict[str, Any] = meta.get(META_RIG, {}).get("devices", {})
        calibration = meta.get(META_CALIBRATION, {})
        is_rail = RAIL.name in rec.topics
        tracker = None if is_rail else _tracker(recording_path, rec, calibration, image_scale)
        sink: Callable[[NDArray[Any], int], None] | None = None
        if tracker is not None:
            sink = tracker.add
        elif is_rail and CAMERA_IMAGE.name in rec.topics and _rail_px_per_m(calibration):

            def sink(image: NDArray[Any], frame_id: int) -> None:
                rail_images[frame_id] = image

        streams = read_streams(rec, sink)
    fits = fit_sensor_clocks(streams, devices, origin_ns, notes)
    info = streams.get(CAMERA_INFO.name)
    if info is None or info["log_time_ns"].size < 2:
        found = 0 if info is None else int(info["log_time_ns"].size)
        raise RecordingError(
            f"{recording_path}: {CAMERA_INFO.name} has {found} message(s); synchronising needs "
            "the camera's frame info (device stamps) of at least two frames"
        )
    cam_dev = info["device_timestamp"].astype(float) / info["timestamp_tick_hz"].astype(float)
    cam_host = _seconds(info["log_time_ns"], origin_ns)
    cam = fits["camera"] = fit_clock(cam_dev, cam_host)
    exposure = float(np.median(info["exposure_s"]))
    nominal_fps = float(np.median(info["frame_rate_hz"]))
    fps = float(1.0 / (np.median(np.diff(np.sort(cam_dev))) * cam.rate))
    if is_rail:
        images, counts = _rail_frames(info["frame_id"], rail_images, notes)
        return _synchronise_rail(
            recording_path, streams, fits, devices, calibration, images, origin_ns, notes,
            cam_dev=cam_dev, cam_host=cam_host, exposure=exposure,
            exposure_start_offset_s=exposure_start_offset_s, frames=counts,
        )  # fmt: skip
    if nominal_fps > 0 and abs(fps - nominal_fps) > 0.01 * nominal_fps:
        notes.append(f"camera runs at {fps:.3f} fps, configured {nominal_fps:.3f}")
        log.warning("camera runs at %.3f fps where %.3f are configured", fps, nominal_fps)

    # First guess: the exposure ends as the frame arrives (zero transfer); the shift finds the rest.
    base_starts = cam.host_time(cam_dev) - exposure
    start_offset = cam.offset_s - exposure
    aligned = _Alignment()
    if tracker is not None and "fog" in fits:
        aligned = _align_images(
            recording_path, tracker, streams, fits["fog"], devices, calibration, base_starts,
            exposure=exposure, fps=fps, search_s=search_s, notes=notes,
        )  # fmt: skip
        if abs(aligned.exposure_s - exposure) > exposure_tolerance_s:
            notes.append(
                f"images suggest {aligned.exposure_s * 1e3:.1f} ms exposure, camera reports "
                f"{exposure * 1e3:.1f} ms; keeping the report"
            )
        assert aligned.shift is not None
        start_offset += aligned.shift.start_offset_s
    else:
        notes.append("no FOG: camera offset from the receive envelope (exposure ends on arrival)")

    clocks = {name: StreamClock(f.offset_s, f.rate) for name, f in fits.items()}
    clocks["camera"] = StreamClock(start_offset - exposure_start_offset_s, cam.rate)
    ends = cam.rate * cam_dev + start_offset + exposure
    result = SyncResult(
        clocks=clocks,
        exposure_start_offset_s=exposure_start_offset_s,
        exposure_s=exposure,
        exposure_s_reported=exposure,
        exposure_s_estimated=aligned.exposure_s,
        frame_rate_hz=fps,
        nominal_frame_rate_hz=nominal_fps,
        camera_latency_s=float(np.min(cam_host - ends)),
        fits=fits,
        shift=aligned.shift,
        time_origin_ns=origin_ns,
        notes=notes,
        curves=aligned.curves,
        frames=aligned.frames,
    )
    log.info("synchronised %s: camera exposure start offset %.6f s", recording_path,
             result.camera_exposure_start_offset_s)  # fmt: skip
    return result


def _tracker(
    path: str | Path, rec: Recording, calibration: dict[str, Any], image_scale: float
) -> RotationTracker | None:
    """The image tracker of a robot recording with FOG, None without FOG (envelope fallback).

    Raises:
        RecordingError: FOG and frame info, but no images or no calibration to compare them by.
    """
    counts = {name: topic.message_count for name, topic in rec.topics.items()}
    frames = counts.get(CAMERA_INFO.name, 0)
    if counts.get(FOG.name, 0) < 2 or frames < 2:
        return None
    if counts.get(CAMERA_IMAGE.name, 0) == 0:
        raise refuse_without_images(path, frames, f"no {CAMERA_IMAGE.name} messages")
    missing = [key for key in ("camera_matrix", "R_camera_fog") if key not in calibration]
    if missing:
        raise RecordingError(
            f"{path}: has FOG samples and images, but its {META_CALIBRATION} record has no "
            f"{' or '.join(missing)}, without which the images cannot be compared with the FOG; "
            "add the calibration to the rig file (or the recording's metadata) and record again"
        )
    return RotationTracker(np.asarray(calibration["camera_matrix"], float), scale=image_scale)


def _rail_frames(
    info_ids: NDArray[Any], images: dict[int, NDArray[Any]], notes: list[str]
) -> tuple[list[NDArray[Any] | None] | None, dict[str, int]]:
    """The rail set's images in frame-info order by frame id (None where missing), and counts.

    Every frame info places a trigger, so none is dropped; a frame without its image only
    takes no part in the exposure delay. None (and no counts) when no image was read.
    """
    if not images:
        return None, {}
    match = match_frames(info_ids, list(images))
    notes.extend(f"rail: {note}" for note in match.notes())
    counts = {"matched": int(match.frame_ids.size), "left_out": match.left_out}
    return [images.get(int(i)) for i in np.asarray(info_ids)], counts


@dataclass(frozen=True)
class _Alignment:
    """What the images add to the camera's timing (empty: the envelope fallback)."""

    shift: ShiftFit | None = None
    exposure_s: float = float("nan")
    curves: dict[str, FloatArray] = field(default_factory=dict)
    frames: dict[str, int] = field(default_factory=dict)


def _align_images(
    path: str | Path,
    tracker: RotationTracker,
    streams: dict[str, dict[str, NDArray[Any]]],
    fog_fit: ClockFit,
    devices: dict[str, Any],
    calibration: dict[str, Any],
    base_starts: FloatArray,
    *,
    exposure: float,
    fps: float,
    search_s: float,
    notes: list[str],
) -> _Alignment:
    """Match images to frame info, align their rotations with the FOG's, estimate the exposure.

    Args:
        base_starts: (N,) first guess of each frame-info row's exposure start, host s.

    Raises:
        RecordingError: the images do not fix the timing (:mod:`lbds.dataset.sync_checks`).
    """
    info_ids = streams[CAMERA_INFO.name]["frame_id"]
    image_ids = streams.get(CAMERA_IMAGE.name, {}).get("frame_id", np.zeros(0, np.int64))
    match = match_frames(info_ids, image_ids)
    for note in match.notes():
        notes.append(note)
        log.warning("%s: %s", path, note)
    measured = tracker.rotations_between(match.frame_ids)
    gaps = int(np.count_nonzero(~consecutive(match.frame_ids)))
    tracked = int(np.count_nonzero(np.all(np.isfinite(measured), axis=1)))
    frames = {
        "matched": int(match.frame_ids.size),
        "left_out": match.left_out,
        "info_without_image": int(match.info_without_image.size),
        "image_without_info": int(match.image_without_info.size),
        "repeated_ids": int(match.repeated.size),
        "pairs": int(measured.shape[0]) - gaps,
        "pairs_tracked": tracked,
    }
    check_pairs(
        path, tracked=tracked, pairs=frames["pairs"], spread=tracker.spread,
        left_out=match.left_out,
    )  # fmt: skip
    fog = streams[FOG.name]
    gyro = GyroTrack.from_fog(
        fog_fit.host_time(
            fog["counter_unwrapped"].astype(float)
            / float(devices.get("fog", {}).get("rate_hz", FOG_RATE_HZ))
        ),
        np.asarray(fog["angle_rad"], dtype=float),
        np.asarray(calibration["R_camera_fog"], dtype=float),
    )
    starts = base_starts[match.info_index]
    shift = align_shift(
        gyro, measured, starts, exposure_s=exposure, search_s=search_s, frame_period_s=1.0 / fps
    )
    check_shift(
        path, shift_s=shift.start_offset_s, search_s=search_s, peak_ratio=shift.peak_ratio,
        correlation=shift.correlation, n_pairs=shift.n_pairs,
    )  # fmt: skip
    weights = pair_weights(gyro, measured, starts + shift.start_offset_s, exposure_s=exposure)
    exposure_est, _ = estimate_exposure(
        gyro, measured, starts, centre_shift_s=shift.start_offset_s + exposure / 2,
        candidates_s=np.linspace(0.0, min(2 * exposure + 0.01, 0.9 / fps), 41), weights=weights,
    )  # fmt: skip
    curves = {
        "t_s": 0.5 * (starts[1:] + starts[:-1]) + shift.start_offset_s + exposure / 2,
        "image": measured,
        "gyro_before": predicted_rotations(gyro, starts, exposure),
        "gyro_after": predicted_rotations(gyro, starts + shift.start_offset_s, exposure),
    }
    return _Alignment(shift, exposure_est, curves, frames)


def _rail_px_per_m(calibration: dict[str, Any]) -> float | None:
    """Image displacement per metre of cart travel along the rail (signed), sideways sets only.

    The content moves by ``−f_x / Z`` px per metre the camera moves along its +x axis; a rail
    that moves the camera along its optical axis (a zoom set) has no such single displacement.
    """
    direction = np.asarray(calibration.get("rail_direction_camera", [np.nan] * 3), float)
    distance = float(calibration.get("target_distance_m", np.nan))
    if "camera_matrix" not in calibration or not np.isfinite(distance) or distance <= 0:
        return None
    if not np.all(np.isfinite(direction)) or abs(direction[0]) < 0.99 * np.linalg.norm(direction):
        return None
    fx = float(np.asarray(calibration["camera_matrix"], float)[0, 0])
    return float(-np.sign(direction[0]) * fx / distance)


def _synchronise_rail(
    recording_path: str | Path,
    streams: dict[str, dict[str, NDArray[Any]]],
    fits: dict[str, ClockFit],
    devices: dict[str, Any],
    calibration: dict[str, Any],
    images: list[NDArray[Any] | None] | None,
    origin_ns: int,
    notes: list[str],
    *,
    cam_dev: FloatArray,
    cam_host: FloatArray,
    exposure: float,
    exposure_start_offset_s: float,
    frames: dict[str, int],
) -> SyncResult:
    """A rail set: controller clock, camera from the triggers, exposure delay from the images."""
    enc = streams[RAIL.name]
    rate_hz = float(devices.get("rail", {}).get("rate_hz", 0) or 0)
    if rate_hz <= 0 or enc["log_time_ns"].size < 2:
        raise RecordingError(
            f"{recording_path}: the rail needs its controller rate (lbds.rig devices.rail.rate_hz)"
            f" and at least two {RAIL.name} samples; found rate {rate_hz}, "
            f"{enc['log_time_ns'].size} sample(s)"
        )
    rail_dev = enc["sample_index"].astype(float) / rate_hz
    rail = fits["rail"] = fit_clock(rail_dev, _seconds(enc["log_time_ns"], origin_ns))
    try:
        placed: RailCameraFit = rail_camera(
            camera_device_s=cam_dev,
            encoder_host_s=rail.host_time(rail_dev),
            sample_index=enc["sample_index"],
            trigger_count=enc["trigger_count"],
            position_m=enc["position_m"].astype(float),
            setpoint_m_s=enc["velocity_setpoint_m_s"].astype(float),
            rate_hz=rate_hz,
            rail_map=(rail.rate, rail.offset_s),
            images=images,
            exposure_s=exposure,
            px_per_m=_rail_px_per_m(calibration),
            notes=notes,
        )
    except ValueError as err:
        raise RecordingError(f"{recording_path}: {err}; check {RAIL.name} trigger_count") from err
    delay = placed.delay
    if delay is not None and np.isfinite(delay.delay_s):
        start_offset = placed.offset_s + delay.delay_s
        stamp_to_exposure = delay.delay_s
    else:
        start_offset = placed.offset_s + exposure_start_offset_s
        stamp_to_exposure = float("nan")
        notes.append("rail: exposure start = trigger + the given exposure start offset")
    clocks = {name: StreamClock(f.offset_s, f.rate) for name, f in fits.items()}
    clocks["camera"] = StreamClock(start_offset - exposure_start_offset_s, placed.rate)
    ends = placed.rate * cam_dev + start_offset + exposure
    result = SyncResult(
        clocks=clocks,
        exposure_start_offset_s=exposure_start_offset_s,
        exposure_s=exposure,
        exposure_s_reported=exposure,
        exposure_s_estimated=float("nan"),
        frame_rate_hz=0.0,
        nominal_frame_rate_hz=0.0,
        camera_latency_s=float(np.min(cam_host - ends)),
        fits=fits,
        shift=None,
        time_origin_ns=origin_ns,
        notes=notes,
        rail=placed,
        trigger_to_exposure_s=stamp_to_exposure,
        frames=frames,
    )
    log.info("synchronised rail set %s: camera exposure start offset %.6f s", recording_path,
             result.camera_exposure_start_offset_s)  # fmt: skip
    return result
