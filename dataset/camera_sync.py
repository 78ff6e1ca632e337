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

import numpy as np
from numpy.typing import NDArray

from lbds.dataset.clock_fit import ClockFit, fit_clock
from lbds.dataset.frame_match import consecutive, match_frames
from lbds.dataset.gyro_alignment import (
    AngleTrack,
    ShiftFit,
    align_shift,
    estimate_exposure,
    pair_weights,
    predicted_rotations,
)
from lbds.dataset.image_rotations import RotationTracker
from lbds.dataset.rail_sync import RailCameraFit, rail_camera
from lbds.dataset.sync_checks import check_pairs, check_shift, refuse_without_images
from lbds.dataset.sync_streams import fit_sensor_clocks, read_streams, seconds_since
from lbds.schemas.arrays import FloatArray
from lbds.schemas.clock import ClockMap
from lbds.schemas.devices import (
    FOG_RATE_HZ,
)
from lbds.schemas.errors import RecordingError
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import (
    CAMERA_IMAGE,
    CAMERA_INFO,
    FOG,
    META_CALIBRATION,
    META_RIG,
    META_RUN,
    RAIL,
)

log = logging.getLogger(__name__)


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

    clocks: dict[str, ClockMap]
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


# --- the whole recording ------------------------------------------------------------------------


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
    cam_host = seconds_since(info["log_time_ns"], origin_ns)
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

    clocks = {name: ClockMap(f.rate, f.offset_s) for name, f in fits.items()}
    clocks["camera"] = ClockMap(cam.rate, start_offset - exposure_start_offset_s)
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
    gyro = AngleTrack.from_fog(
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
    rail = fits["rail"] = fit_clock(rail_dev, seconds_since(enc["log_time_ns"], origin_ns))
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
    clocks = {name: ClockMap(f.rate, f.offset_s) for name, f in fits.items()}
    clocks["camera"] = ClockMap(placed.rate, start_offset - exposure_start_offset_s)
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
