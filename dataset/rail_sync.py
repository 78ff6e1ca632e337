"""Synchronisation of a rail set (thesis §4.2): the controller's triggers place the camera.

On the rail the camera is hardware-triggered by the cart controller at fixed positions, and the
camera stamps each trigger's reception on its own clock. The controller's 1 kHz encoder stream
(``/rail/encoder``) counts the triggers it has issued, so:

1. the controller clock (device time ``sample_index / rate_hz``) is mapped onto host time by the
   lower envelope of its receive stamps (:mod:`lbds.dataset.clock_fit`);
2. the tick at which ``trigger_count`` increments is trigger ``i``'s instant, which frame ``i``
   stamps: a least-squares line of those host instants against the camera's stamps is the camera
   map of its stamp event (both sides are exact instants, no one-sided latency);
3. the exposure's delay after the trigger is seen in the images of a sideways set: a frame taken
   while the cart moves is its sharp reference (taken at rest at the same trigger position)
   blurred along the path the cart travelled during the exposure. The delay for which the
   reference blurred along the encoder's path matches the frame (:func:`frame_delay`) places
   each exposure on the host timeline; the median over the frames is kept.

Every function here is pure (numpy / OpenCV on arrays); :func:`lbds.dataset.camera_sync.
synchronise` reads the recording and calls them.
"""

import logging
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lbds.dataset.psf import blur_with
from lbds.schemas.arrays import FloatArray

log = logging.getLogger(__name__)


def trigger_ticks(sample_index: NDArray[Any], trigger_count: NDArray[Any]) -> NDArray[np.int64]:
    """Controller ticks at which a trigger was issued, one entry per trigger, in order.

    Args:
        sample_index: (N,) controller sample counter of each encoder sample.
        trigger_count: (N,) triggers issued so far at that sample.

    Returns:
        (K,) ticks; a tick at which the count rose by ``n`` appears ``n`` times (samples lost
        in between are attributed to the first sample seen after them).
    """
    order = np.argsort(np.asarray(sample_index), kind="stable")
    ticks = np.asarray(sample_index, dtype=np.int64)[order]
    count = np.asarray(trigger_count, dtype=np.int64)[order]
    steps = np.diff(count, prepend=count[:1])
    steps[0] = count[0] if ticks.size else 0  # triggers before the first sample kept
    steps = np.clip(steps, 0, None)
    return np.repeat(ticks, steps)


def line_fit(x: FloatArray, y: FloatArray) -> tuple[float, float, float]:
    """Least-squares ``y = rate · x + offset`` (x centred for precision); returns rate, offset, rms.

    Args:
        x, y: (N,) with N ≥ 2.
    """
    x0 = float(np.mean(x))
    rate, intercept = np.polyfit(x - x0, y, 1)
    rms = float(np.sqrt(np.mean((y - (rate * (x - x0) + intercept)) ** 2)))
    return float(rate), float(intercept - rate * x0), rms


def path_kernel(displacement_px: FloatArray) -> tuple[NDArray[np.float32], int]:
    """A 1-D correlation kernel that blurs an image along x by a sampled displacement path.

    Args:
        displacement_px: (S,) image displacement at S equally spaced instants of the exposure.

    Returns:
        The (1, 2M + 1) kernel for ``cv2.filter2D`` (anchor at its centre, tap ``M + i`` reads
        the source at ``x + i``), summing to 1, and M.
    """
    m = int(np.ceil(np.max(np.abs(displacement_px)))) + 1
    kernel = np.zeros(2 * m + 1)
    # blurred(x) = mean_s source(x − d_s): the source offset is −d_s, linearly split.
    offset = -np.asarray(displacement_px, dtype=float) + m
    lo = np.floor(offset).astype(int)
    frac = offset - lo
    np.add.at(kernel, lo, 1.0 - frac)
    np.add.at(kernel, np.minimum(lo + 1, 2 * m), frac)
    kernel /= kernel.sum()
    return kernel.astype(np.float32).reshape(1, -1), m


def blur_along_path(image: NDArray[Any], displacement_px: FloatArray) -> NDArray[np.float32]:
    """``image`` (H, W) averaged over the horizontal displacement path (S,), (H, W) float32."""
    kernel, _ = path_kernel(displacement_px)  # a correlation kernel: flip it for blur_with
    return blur_with(image, kernel[:, ::-1], border=cv2.BORDER_REPLICATE, dtype=np.float32)


def frame_delay(
    reference: NDArray[Any],
    blurred: NDArray[Any],
    *,
    reference_position_m: float,
    trigger_host_s: float,
    encoder_host_s: FloatArray,
    encoder_position_m: FloatArray,
    exposure_s: float,
    px_per_m: float,
    iterations: int = 5,
    samples: int = 256,
    rows: int = 640,
    margin: int = 100,
) -> float:
    """Delay from a trigger to its exposure start, from one moving frame and its reference.

    For a candidate delay the encoder says where the cart was during the exposure; blurring the
    sharp reference along that path predicts the frame. The residual displacement between
    prediction and frame (first by phase correlation, then by Gauss-Newton least squares on the
    intensities, which has no sub-pixel bias) is turned into a correction of the delay by the
    cart's speed; a few iterations converge.

    Args:
        reference, blurred: (H, W) frames; only the central ``rows`` rows, ``margin`` columns
            in from either side, are compared.
        reference_position_m: the encoder position of the reference (cart at rest).
        trigger_host_s: the moving frame's trigger instant on host time.
        encoder_host_s, encoder_position_m: (M,) the encoder track on host time, ascending.
        exposure_s: exposure length, s.
        px_per_m: image displacement per metre of cart travel (signed).

    Returns:
        The delay, s (NaN when the cart does not move during the exposure).
    """
    h, w = np.asarray(reference).shape
    top = max((h - rows) // 2, 0)
    band = (slice(top, top + min(rows, h)), slice(margin, max(w - margin, margin + 1)))
    ref = np.asarray(reference, dtype=np.float32)
    cur = np.ascontiguousarray(np.asarray(blurred, dtype=np.float32)[band])
    window = cv2.createHanningWindow((cur.shape[1], cur.shape[0]), cv2.CV_32F)
    frac = (np.arange(samples) + 0.5) / samples
    delay = 0.0
    for i in range(iterations):
        t = trigger_host_s + delay + frac * exposure_s
        path = px_per_m * (np.interp(t, encoder_host_s, encoder_position_m) - reference_position_m)
        speed_px_s = (path[-1] - path[0]) / (exposure_s * (1 - 1 / samples))
        if abs(speed_px_s) < 1.0:
            return float("nan")
        predicted = np.ascontiguousarray(blur_along_path(ref, path)[band])
        if i == 0:  # coarse: robust to a large initial residual
            (dx, _), _ = cv2.phaseCorrelate(predicted, cur, window)
        else:  # least squares (Gauss-Newton) on the intensities: unbiased at small residuals
            grad = np.gradient(predicted, axis=1)
            dx = -float(np.sum((cur - predicted) * grad) / max(float(np.sum(grad * grad)), 1e-12))
        step = float(dx) / speed_px_s
        delay += step
        if i > 0 and abs(step) < 1e-5:
            break
    return delay


@dataclass(frozen=True)
class DelayFit:
    """The exposure's delay after the trigger, from the moving frames against their references.

    Attributes:
        delay_s: median over the frames of exposure start − trigger instant, s.
        delay_std_s: robust standard error of that median, s.
        per_frame_s: (K,) each moving frame's delay (NaN where it was not measured).
        n_frames: frames that entered the median.
    """

    delay_s: float
    delay_std_s: float
    per_frame_s: FloatArray
    n_frames: int

    @classmethod
    def from_frames(cls, per_frame_s: FloatArray) -> "DelayFit":
        ok = np.isfinite(per_frame_s)
        if not ok.any():
            return cls(float("nan"), float("nan"), per_frame_s, 0)
        median = float(np.median(per_frame_s[ok]))
        mad = float(1.4826 * np.median(np.abs(per_frame_s[ok] - median)))
        return cls(median, mad / float(np.sqrt(ok.sum())), per_frame_s, int(ok.sum()))


def pair_references(
    trigger_position_m: FloatArray, trigger_speed_m_s: FloatArray, *, rest_m_s: float = 1e-3
) -> list[tuple[int, int]]:
    """(reference trigger, moving trigger) pairs at the same position.

    A reference is a trigger issued with the cart at rest; each moving trigger is paired with
    the reference nearest in position (within 2 mm).

    Args:
        trigger_position_m: (K,) encoder position at each trigger.
        trigger_speed_m_s: (K,) the cart's speed at each trigger.
    """
    rest = np.flatnonzero(np.abs(trigger_speed_m_s) < rest_m_s)
    moving = np.flatnonzero(np.abs(trigger_speed_m_s) >= rest_m_s)
    pairs: list[tuple[int, int]] = []
    if rest.size == 0:
        return pairs
    for k in moving:
        j = rest[np.argmin(np.abs(trigger_position_m[rest] - trigger_position_m[k]))]
        if abs(trigger_position_m[j] - trigger_position_m[k]) < 0.002:
            pairs.append((int(j), int(k)))
    return pairs


@dataclass(frozen=True)
class RailCameraFit:
    """The camera of a rail set placed from the controller's triggers.

    Attributes:
        rate, offset_s: map of the camera's stamp event onto host time.
        trigger_rms_s: RMS residual of the trigger instants about that line, s.
        n_triggers: frame ↔ trigger pairs in the line fit.
        delay: the exposure's delay after the trigger from the images, or None when the set
            has no usable reference/moving pairs (a zoom set, no calibration).
    """

    rate: float
    offset_s: float
    trigger_rms_s: float
    n_triggers: int
    delay: DelayFit | None


def rail_camera(
    *,
    camera_device_s: FloatArray,
    encoder_host_s: FloatArray,
    sample_index: NDArray[Any],
    trigger_count: NDArray[Any],
    position_m: FloatArray,
    setpoint_m_s: FloatArray,
    rate_hz: float,
    rail_map: tuple[float, float],
    images: list[NDArray[Any] | None] | None,
    exposure_s: float,
    px_per_m: float | None,
    notes: list[str],
) -> RailCameraFit:
    """Camera map from the triggers and the exposure delay from the images (module docstring).

    Args:
        camera_device_s: (N,) the frames' device stamps, s, in frame order.
        encoder_host_s: (M,) each encoder sample's tick on host time (the controller map).
        sample_index, trigger_count, position_m, setpoint_m_s: (M,) encoder fields.
        rate_hz: the controller's sample rate.
        rail_map: (rate, offset_s) of the controller clock on host time.
        images: the N frames (H, W) in frame order (None for a frame without its image), or
            None to skip the delay.
        exposure_s: exposure length, s.
        px_per_m: image displacement per metre of travel along camera +x (signed), or None
            when the rail does not move the camera sideways.
        notes: remarks for the result are appended here.

    Raises:
        ValueError: fewer than two triggers pair with frames.
    """
    ticks = trigger_ticks(sample_index, trigger_count)
    order = np.argsort(camera_device_s, kind="stable")
    n = min(ticks.size, order.size)
    if ticks.size != order.size:
        notes.append(
            f"rail: {ticks.size} triggers but {order.size} frames; paired the first {n} in order"
        )
    if n < 2:
        raise ValueError(f"only {n} camera frames pair with rail triggers")
    trigger_host = np.asarray(rail_map[0] * ticks[:n] / rate_hz + rail_map[1], dtype=float)
    rate, offset, rms = line_fit(np.asarray(camera_device_s, float)[order[:n]], trigger_host)
    delay = None
    if images is not None and px_per_m is not None and len(images) >= order.size:
        delay = _delay_from_images(
            ticks[:n], order[:n], trigger_host, encoder_host_s, sample_index, position_m,
            setpoint_m_s, images, exposure_s, px_per_m, rate_hz,
        )  # fmt: skip
        if delay is None or delay.n_frames == 0:
            notes.append("rail: no reference/moving frame pairs; exposure delay not measured")
            delay = None
    return RailCameraFit(rate, offset, rms, n, delay)


def _delay_from_images(
    ticks: NDArray[np.int64],
    frames: NDArray[np.intp],
    trigger_host: FloatArray,
    encoder_host_s: FloatArray,
    sample_index: NDArray[Any],
    position_m: FloatArray,
    setpoint_m_s: FloatArray,
    images: list[NDArray[Any] | None],
    exposure_s: float,
    px_per_m: float,
    rate_hz: float,
) -> DelayFit | None:
    order = np.argsort(encoder_host_s, kind="stable")
    enc_t, enc_p = encoder_host_s[order], np.asarray(position_m, float)[order]
    at = np.searchsorted(np.asarray(sample_index)[order], ticks)
    at = np.clip(at, 0, enc_t.size - 1)
    trig_pos = enc_p[at]
    trig_speed = np.asarray(setpoint_m_s, float)[order][at]
    pairs = pair_references(trig_pos, trig_speed)
    per_frame = []
    for j, k in pairs:
        reference, moving = images[frames[j]], images[frames[k]]
        if reference is None or moving is None:  # a frame without its image (recovered file)
            continue
        per_frame.append(
            frame_delay(
                reference,
                moving,
                reference_position_m=float(trig_pos[j]),
                trigger_host_s=float(trigger_host[k]),
                encoder_host_s=enc_t,
                encoder_position_m=enc_p,
                exposure_s=exposure_s,
                px_per_m=px_per_m,
            )
        )
    if not per_frame:
        return None
    fit = DelayFit.from_frames(np.asarray(per_frame, dtype=float))
    log.info("rail: exposure delay %.3f ms ± %.3f over %d frames", fit.delay_s * 1e3,
             fit.delay_std_s * 1e3, fit.n_frames)  # fmt: skip
    return fit
