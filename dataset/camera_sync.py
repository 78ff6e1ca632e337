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
   between frames consecutive in the camera's sequence is measured from feature tracks turned
   into rays by the calibrated lens (:class:`lbds.schemas.camera.Camera`,
   :mod:`lbds.dataset.image_rotations`) and compared with the rotation the gyro predicts between
   the two exposures' centroids (the image "position" of a blurred frame is its orientation
   averaged over the exposure window; with a rolling shutter, over the window of the pair's
   tracked rows). The gyro is the FOG, else the 3DM-GX1, or any ``sensor_msgs/msg/Imu`` topic
   (``gyro_topic``; :func:`lbds.dataset.sync_streams.rotation_source`). A frame pair takes part
   at every candidate shift at which the gyro record covers it (never a prediction held past the
   record's end; the cost is the mean over the pairs each shift has). A coarse-to-fine search of
   the shift over ±2 s (``search_s``), then a sub-millisecond parabolic refinement, aligns them;
   a moving-block bootstrap over the frame pairs gives the 95 % interval
   (:func:`lbds.dataset.gyro_alignment.bootstrap_shift`). Without evidence for one shift (too
   few tracked pairs, no distinct minimum, an optimum at the window's edge, an interval wider
   than a quarter frame) synchronising refuses (:mod:`lbds.dataset.sync_checks`) rather than
   return a guess.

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
``clocks.camera.offset_s + camera.exposure_start_offset_s``. Its interval (``camera.
exposure_start_ci_s`` in the JSON) is that of the image/gyro alignment; the gyro's own clock map
(the FOG's envelope: up to 0.3 ms on the virtual rig) is not in it.

Timing models (``SyncResult.timing_model``; no silent fallback, docs/architecture.md "Time"):

* ``gyro``: the image/gyro alignment above, the default when the recording has a rotation source;
  the exposure start is measured, so ``exposure_start_offset_s`` only splits it between the
  camera's clock offset and the given delay.
* ``envelope``: each exposure ends as its frame arrives (the camera's receive envelope), then
  moved by ``exposure_start_offset_s``.
* ``stamp``: each exposure starts at the frame's stamp plus ``exposure_start_offset_s`` (a phone's
  ``SENSOR_TIMESTAMP`` is its exposure start). Stamps within a second of the receive times are
  on the host clock and taken as they are, as a ``sensor_msgs/msg/Imu`` topic's
  (:func:`lbds.dataset.sync_streams.imu_message_seconds`); others are mapped by their receive
  envelope.
* ``rail``: a rail set, placed by the controller's triggers.

Without a rotation source, synchronising refuses unless the caller names ``envelope`` or
``stamp``; with one, a named model is used instead of the alignment (and a note says so).
"""

import logging
from collections.abc import Callable, Mapping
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
    gyro_covers,
    pair_starts,
    pair_weights,
    predicted_rotations,
    shift_coverage,
)
from lbds.dataset.image_rotations import RotationTracker
from lbds.dataset.rail_sync import RailCameraFit, rail_camera
from lbds.dataset.rotation_bias import frames_window
from lbds.dataset.sync_checks import (
    check_not_stabilised,
    check_pairs,
    check_shift,
    refuse_without_images,
)
from lbds.dataset.sync_result import SyncResult
from lbds.dataset.sync_streams import (
    angle_track,
    fit_sensor_clocks,
    rotation_source,
    seconds_since,
)
from lbds.schemas.arrays import FloatArray
from lbds.schemas.calibration import Calibration, check_calibration, resolve_calibration
from lbds.schemas.camera import Camera
from lbds.schemas.clock import ClockMap
from lbds.schemas.errors import CalibrationMissing, InputError, RecordingError
from lbds.schemas.recording.reader import Recording, recording_identity
from lbds.schemas.recording.rotation_source import RotationSource
from lbds.schemas.recording.streams import IMU_MESSAGE_TYPE, SensorStreams, read_sensor_streams
from lbds.schemas.topics import (
    CAMERA_IMAGE,
    CAMERA_INFO,
    FOG,
    IMU,
    META_CALIBRATION,
    META_RUN,
    RAIL,
)

__all__ = ["TIMING_MODELS", "SyncResult", "synchronise"]

log = logging.getLogger(__name__)

#: The image rotations' bias (translation posing as rotation) is fitted with the shift per
#: window of this many seconds (``inf``: one bias per clip; measured in bench/sync_real.py's
#: model comparison).
IMAGE_BIAS_WINDOW_S: float | None = float("inf")

#: The timing models a caller may name (module docstring); ``rail`` is a rail set's own.
TIMING_MODELS = ("gyro", "envelope", "stamp")


# --- the whole recording ------------------------------------------------------------------------


def synchronise(
    recording_path: str | Path,
    *,
    exposure_start_offset_s: float = 0.0,
    search_s: float = 2.0,
    image_scale: float = 0.5,
    exposure_tolerance_s: float = 0.005,
    calibration: Mapping[str, Any] | Calibration | None = None,
    gyro_topic: str | None = None,
    timing: str | None = None,
    image_bias_window_s: float | None = IMAGE_BIAS_WINDOW_S,
    rotation_model: str = "homography",
) -> SyncResult:
    """Synchronise a recording: every stream's clock map and the camera's exposure timing.

    Images are matched with their frame info by frame id (:mod:`lbds.dataset.frame_match`);
    frames that lack one of the two are left out and counted (``frames_left_out``, a note).
    The images' rotations are compared with the FOG's, or without a FOG (or with
    ``gyro_topic``) with an IMU's angular velocity; without any gyro synchronising refuses
    unless ``timing`` names ``envelope`` or ``stamp`` (module docstring, "Timing models").

    Args:
        recording_path: the ``.mcap``.
        exposure_start_offset_s: delay from the camera's timestamp event to the exposure start
            (from its documentation; not observable, see the module docstring).
        search_s: half-width of the coarse search of the image/gyro shift.
        image_scale: downscaling of the images before tracking.
        exposure_tolerance_s: the reported exposure is kept when the images' estimate is within
            this of it.
        calibration: the calibration to use instead of the recording's record: resolved
            (:func:`lbds.schemas.calibration.resolve_calibration`, the record with override
            files), or a record; its content hash goes into the result.
        gyro_topic: the rotation source: ``/fog``, ``/imu/raw`` or a ``sensor_msgs/msg/Imu``
            topic (its rates turned into camera axes by ``R_camera_<stream>``,
            :func:`lbds.schemas.recording.rotation_source.stream_name`, else ``R_camera_imu``);
            None: the one rule's choice (the FOG, else the 3DM-GX1, else the only
            ``sensor_msgs/msg/Imu`` topic).
        timing: the timing model (:data:`TIMING_MODELS`, module docstring); None: ``gyro``.
            ``envelope`` or ``stamp`` is used even where a gyro is present.
        image_bias_window_s: the image rotations' bias per axis fitted with the shift, one
            per window of this length (``inf``: one for the clip; None: none;
            :func:`lbds.dataset.rotation_bias.bias_groups`).
        rotation_model: the per-pair rotation fit (:func:`lbds.dataset.image_rotations.
            pair_rotation`'s ``model``).

    Returns:
        The maps and timing.

    Raises:
        RecordingError: the file is not a complete recording, has fewer than two frame infos,
            or has a gyro but the images do not fix the camera's timing (none, flat, too
            few tracked pairs, no distinct minimum: :mod:`lbds.dataset.sync_checks`), or has
            no gyro and ``timing`` names no model that needs none (remedy ``timing``).
        InputError: ``timing`` is not a timing model; ``gyro_topic`` is not in the recording or
            not a rotation source, or several ``sensor_msgs/msg/Imu`` topics and no FOG or
            3DM-GX1.
    """
    if timing is not None and timing not in TIMING_MODELS:
        raise InputError(
            f"timing={timing!r} is not a timing model; choose from {', '.join(TIMING_MODELS)}",
            parameter="timing",
        )
    notes: list[str] = []
    rail_images: dict[int, NDArray[Any]] = {}
    with Recording(recording_path) as rec:
        meta = rec.metadata()
        origin_ns = int(meta.get(META_RUN, {}).get("time_origin_ns", rec.start_ns))
        resolved = _calibration(calibration, meta.get(META_CALIBRATION), recording_path)
        record = resolved.as_dict()
        identity = recording_identity(rec)
        is_rail = RAIL.name in rec.topics
        source = None if is_rail else rotation_source(recording_path, rec, gyro_topic)
        model = "rail" if is_rail else (timing or "gyro")
        if source is not None and model != "gyro":
            notes.append(
                f"timing model {model} as chosen: the images were not aligned with {source.topic}"
            )
            source = None
        tracker = None
        if source is not None:
            check_not_stabilised(recording_path, meta.get(META_RUN, {}))
            tracker = _tracker(recording_path, rec, record, image_scale, source, rotation_model)
        sink: Callable[[NDArray[Any], int], None] | None = None
        if tracker is not None:
            sink = tracker.add
        elif is_rail and CAMERA_IMAGE.name in rec.topics and _rail_px_per_m(record):

            def sink(image: NDArray[Any], frame_id: int) -> None:
                rail_images[frame_id] = image

        generic = [source.topic] if source is not None and source.generic else []
        streams = read_sensor_streams(rec, on_image=sink, imu_topics=generic)
    fits = fit_sensor_clocks(streams, origin_ns, notes)
    info = streams.camera
    if info is None or info.log_time_ns.size < 2:
        found = 0 if info is None else int(info.log_time_ns.size)
        raise RecordingError(
            f"{recording_path}: {CAMERA_INFO.name} has {found} message(s); synchronising needs "
            "the camera's frame info (device stamps) of at least two frames"
        )
    if model == "gyro" and source is None:
        raise _no_gyro(recording_path)
    made_of = {"recording_id": identity, "calibration_hash": resolved.content_hash}
    cam_dev = info.device_s
    cam_host = seconds_since(info.log_time_ns, origin_ns)
    exposure = float(np.median(info.exposure_s))
    # A frame arrives its own exposure after its start: with a changing exposure (the
    # recorder's adaptive exposure) the envelope is fitted to the arrivals less each frame's
    # excess over the median, and the alignment (a window of the median length) is centred on
    # each frame's.
    excess = np.asarray(info.exposure_s, dtype=float) - exposure
    if not np.all(np.isfinite(excess)) or not np.any(excess != 0.0):
        excess = np.zeros_like(cam_host)
    else:
        notes.append(
            f"camera exposure changes from frame to frame ({np.min(info.exposure_s) * 1e3:.2f}"
            f" … {np.max(info.exposure_s) * 1e3:.2f} ms, median {exposure * 1e3:.2f}): each "
            "frame's window is its own"
        )
    cam = fits["camera"] = fit_clock(cam_dev, cam_host - excess)
    nominal_fps = float(np.median(info.frame_rate_hz))
    fps = float(1.0 / (np.median(np.diff(np.sort(cam_dev))) * cam.rate))
    if is_rail:
        images, counts = _rail_frames(info.frame_id, rail_images, notes)
        return _synchronise_rail(
            recording_path, streams, fits, record, images, origin_ns, notes,
            cam_dev=cam_dev, cam_host=cam_host, exposure=exposure,
            exposure_start_offset_s=exposure_start_offset_s, frames=counts, made_of=made_of,
        )  # fmt: skip
    if nominal_fps > 0 and abs(fps - nominal_fps) > 0.01 * nominal_fps:
        notes.append(f"camera runs at {fps:.3f} fps, configured {nominal_fps:.3f}")
        log.warning("camera runs at %.3f fps where %.3f are configured", fps, nominal_fps)

    # First guess: the exposure ends as the frame arrives (zero transfer); the shift finds the rest.
    base_starts = cam.host_time(cam_dev) - exposure + excess / 2
    start_offset = cam.offset_s - exposure
    aligned = _Alignment()
    if tracker is not None and source is not None:
        # An IMU's bias: its mean rate over the frames' exposure span (export's, once the
        # shift places the frames; found with the first guess, then again at the shift).
        window = frames_window(base_starts, base_starts + exposure + excess)
        gyro = angle_track(
            recording_path, source, streams, fits, record, origin_ns, bias_window_s=window
        )
        if source.kind != "fog":
            notes.append(f"camera timed against the angular velocity of {source.topic}")
        aligned = _align_images(
            recording_path, tracker, streams, gyro, source, base_starts,
            exposure=exposure, fps=fps, search_s=search_s, notes=notes,
            bias_window_s=image_bias_window_s,
        )  # fmt: skip
        assert aligned.shift is not None
        moved = aligned.shift.start_offset_s
        if source.kind != "fog" and abs(moved) > 1e-3:
            window = (window[0] + moved, window[1] + moved)
            gyro = angle_track(
                recording_path, source, streams, fits, record, origin_ns, bias_window_s=window
            )
            aligned = _align_images(
                recording_path, tracker, streams, gyro, source, base_starts,
                exposure=exposure, fps=fps, search_s=search_s, notes=[],
                bias_window_s=image_bias_window_s,
            )  # fmt: skip
        if source.kind != "fog":
            notes.append(
                f"{source.label} bias: its mean rate over the frames' span {window[0]:.2f} … "
                f"{window[1]:.2f} s"
            )
        if abs(aligned.exposure_s - exposure) > exposure_tolerance_s:
            notes.append(
                f"images suggest {aligned.exposure_s * 1e3:.1f} ms exposure, camera reports "
                f"{exposure * 1e3:.1f} ms; keeping the report"
            )
        assert aligned.shift is not None
        start_offset += aligned.shift.start_offset_s
    camera_rate = cam.rate
    if model == "envelope":
        start_offset += exposure_start_offset_s
        notes.append(
            "timing model envelope: each exposure ends as its frame arrives (the camera's "
            "receive envelope), moved by the exposure start offset"
        )
    elif model == "stamp":
        stamp_map, how = _stamp_clock(info.device_timestamp, info.tick_hz, cam_host, origin_ns)
        stamp_map = stamp_map if stamp_map is not None else ClockMap(cam.rate, cam.offset_s)
        camera_rate = stamp_map.rate
        start_offset = stamp_map.offset_s + exposure_start_offset_s
        notes.append(f"timing model stamp: each exposure starts at its frame's stamp ({how})")

    clocks = {name: ClockMap(f.rate, f.offset_s) for name, f in fits.items()}
    clocks["camera"] = ClockMap(camera_rate, start_offset - exposure_start_offset_s)
    ends = camera_rate * cam_dev + start_offset + exposure + excess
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
        rotation_source="" if aligned.shift is None or source is None else source.topic,
        timing_model=model,
        **made_of,
    )
    log.info("synchronised %s: camera exposure start offset %.6f s", recording_path,
             result.camera_exposure_start_offset_s)  # fmt: skip
    return result


def _no_gyro(path: str | Path) -> RecordingError:
    """The refusal of a recording without a rotation source when no timing model is named."""
    return RecordingError(
        f"{path}: no gyro (no {FOG.name}, {IMU.name} or {IMU_MESSAGE_TYPE} topic) to time "
        "the camera's exposures against; choose a timing model: envelope (each exposure ends "
        "as its frame arrives) or stamp (each exposure starts at its frame's stamp)",
        remedy="timing",
    )


def _stamp_clock(
    device_timestamp: NDArray[Any], tick_hz: FloatArray, host_s: FloatArray, origin_ns: int
) -> tuple[ClockMap | None, str]:
    """The map from the frames' stamps to the host timeline for the ``stamp`` model.

    Stamps in ns within a second of the receive times are on the host clock: taken as they are
    (rate 1). None otherwise (the caller maps them by the receive envelope).
    """
    if np.all(tick_hz == 1e9):
        stamp_s = seconds_since(np.asarray(device_timestamp, np.int64), origin_ns)
        if abs(float(np.median(host_s - stamp_s))) <= 1.0:
            return ClockMap(1.0, -origin_ns / 1e9), "the stamps on the host clock, as they are"
    return None, "a device clock, mapped by the frames' receive envelope"


def _calibration(
    given: Mapping[str, Any] | Calibration | None,
    recorded: Mapping[str, Any] | None,
    path: str | Path,
) -> Calibration:
    """The calibration the sync uses: ``given`` (resolved by the caller, or a record to check)
    else the recording's record."""
    if isinstance(given, Calibration):
        return given
    if given is not None:
        return Calibration(check_calibration(given, source=f"{path}: calibration"))
    return resolve_calibration(recorded, source=str(path))


def _tracker(
    path: str | Path,
    rec: Recording,
    calibration: dict[str, Any],
    image_scale: float,
    source: RotationSource,
    rotation_model: str = "homography",
) -> RotationTracker:
    """The image tracker of a robot recording with a rotation source.

    Raises:
        RecordingError: a gyro and frame info, but no images or no calibration to compare them
            by.
    """
    counts = {name: topic.message_count for name, topic in rec.topics.items()}
    frames = counts.get(CAMERA_INFO.name, 0)
    if counts.get(CAMERA_IMAGE.name, 0) == 0:
        raise refuse_without_images(
            path, frames, f"no {CAMERA_IMAGE.name} messages", gyro=source.label
        )
    keys = source.rotation_keys
    missing = [] if "camera_matrix" in calibration else ["camera_matrix"]
    if not any(key in calibration for key in keys):
        missing.append(source.rotation_key)
    if missing:
        raise CalibrationMissing(
            f"{path}: has {source.label} samples and images, but its {META_CALIBRATION} record "
            f"has no {' or '.join(missing)}, without which the images cannot be compared with "
            f"the {source.label}; add the calibration to the rig file (or the recording's "
            "metadata) and record again, or give a calibration file that has it"
        )
    camera = Camera.from_calibration(calibration, source=str(path))
    return RotationTracker(camera, scale=image_scale, model=rotation_model)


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
    """What the images add to the camera's timing (empty: a named ``envelope`` or ``stamp``
    model)."""

    shift: ShiftFit | None = None
    exposure_s: float = float("nan")
    curves: dict[str, FloatArray] = field(default_factory=dict)
    frames: dict[str, int] = field(default_factory=dict)


def _align_images(
    path: str | Path,
    tracker: RotationTracker,
    streams: SensorStreams,
    gyro: AngleTrack,
    source: RotationSource,
    base_starts: FloatArray,
    *,
    exposure: float,
    fps: float,
    search_s: float,
    notes: list[str],
    bias_window_s: float | None,
) -> _Alignment:
    """Match images to frame info, align their rotations with the gyro's, estimate the exposure.

    A frame pair takes part at every candidate shift at which the gyro record covers its two
    exposure windows (:func:`lbds.dataset.gyro_alignment.shift_coverage`), never with a
    prediction held past the record's end (holding the record's last angle would predict no
    rotation where the images show one: a false 15° spike on a real clip). ``frames`` counts
    those the record covers at every shift of the search (``pairs_covered_whole_search``), the
    frames outside it at the widest shift (``outside_gyro_search``) and at the optimum
    (``outside_gyro``, and a note).

    Args:
        gyro: the rotation source's angles in camera axes on host time.
        base_starts: (N,) first guess of each frame-info row's exposure start, host s.

    Raises:
        RecordingError: the images do not fix the timing (:mod:`lbds.dataset.sync_checks`).
    """
    assert streams.camera is not None
    info_ids = streams.camera.frame_id
    image_ids = np.zeros(0, np.int64) if streams.images is None else streams.images.frame_id
    match = match_frames(info_ids, image_ids)
    for note in match.notes():
        notes.append(note)
        log.warning("%s: %s", path, note)
    measured = tracker.rotations_between(match.frame_ids)
    gaps = int(np.count_nonzero(~consecutive(match.frame_ids)))
    starts = base_starts[match.info_index]
    camera = tracker.camera
    windows: FloatArray = starts
    last_row_s = 0.0
    if camera.is_rolling_shutter:
        windows = pair_starts(starts, tracker.row_delays_between(match.frame_ids))
        height = camera.image_size[1] if camera.image_size else 2 * camera.camera_matrix[1, 2]
        last_row_s = float(camera.row_delay_s(height - 1))
    covered = gyro_covers(gyro, windows, exposure_s=exposure, margin_s=search_s)

    def outside(shift_s: float, margin_s: float) -> int:
        """Frames whose exposure (all rows) ± margin the gyro record does not cover."""
        lo = starts + shift_s - margin_s
        hi = starts + shift_s + exposure + last_row_s + margin_s
        return int(np.count_nonzero((lo < gyro.t_s[0]) | (hi > gyro.t_s[-1])))

    tracked = int(np.count_nonzero(np.all(np.isfinite(measured), axis=1)))
    # Pairs the record covers at some shift of the search (each takes part at every shift
    # whose prediction it has: gyro_alignment.shift_coverage).
    reach = gyro_covers(gyro, windows, exposure_s=exposure, margin_s=0.0) | np.any(
        shift_coverage(gyro, windows, np.array([-search_s, search_s]), exposure), axis=0
    )
    usable = int(np.count_nonzero(np.all(np.isfinite(measured), axis=1) & reach))
    frames = {
        "matched": int(match.frame_ids.size),
        "left_out": match.left_out,
        "info_without_image": int(match.info_without_image.size),
        "image_without_info": int(match.image_without_info.size),
        "repeated_ids": int(match.repeated.size),
        "pairs": int(measured.shape[0]) - gaps,
        "pairs_tracked": tracked,
        "outside_gyro_search": outside(0.0, search_s),
        "pairs_covered_whole_search": int(np.count_nonzero(covered)),
    }
    check_pairs(
        path, tracked=usable, pairs=frames["pairs"], spread=tracker.spread,
        left_out=match.left_out, outside_gyro=int(np.count_nonzero(~reach)),
        untracked=frames["pairs"] - tracked, frames=frames["matched"],
        gyro_late_s=float(gyro.t_s[0] - np.min(starts)),
    )  # fmt: skip
    shift = align_shift(
        gyro, measured, windows, exposure_s=exposure, search_s=search_s, frame_period_s=1.0 / fps,
        bias_window_s=bias_window_s,
    )  # fmt: skip
    at_optimum = gyro_covers(
        gyro, windows + shift.start_offset_s, exposure_s=exposure, margin_s=0.0
    )
    bias = np.asarray(shift.image_bias_rad)
    turn = np.linalg.norm(
        predicted_rotations(gyro, windows + shift.start_offset_s, exposure), axis=1
    )
    turn_at = at_optimum & np.all(np.isfinite(measured), axis=1)
    counts = {
        "pairs": frames["pairs"], "tracked": tracked, "inliers": shift.n_pairs,
        "outside": int(np.count_nonzero(~at_optimum & np.all(np.isfinite(measured), axis=1))),
    }  # fmt: skip
    check_shift(
        path, shift_s=shift.start_offset_s, search_s=search_s, peak_ratio=shift.peak_ratio,
        correlation=shift.correlation, n_pairs=shift.n_pairs, gyro=source.label,
        rotation_key=source.rotation_key, ci_s=(shift.ci_low_s, shift.ci_high_s),
        frame_period_s=1.0 / fps, pair_counts=counts,
        motion_rad=(float(np.median(turn[turn_at])) if turn_at.any() else 0.0, shift.rms_rad),
        gyro_late_s=float(gyro.t_s[0] - np.min(starts)),
    )  # fmt: skip
    frames["outside_gyro"] = outside(shift.start_offset_s, 0.0)
    measured = np.where(at_optimum[:, None], measured, np.nan)
    frames["pairs_used"] = int(np.count_nonzero(np.all(np.isfinite(measured), axis=1)))
    if frames["outside_gyro"]:
        note = (
            f"left out {frames['outside_gyro']} frames that the {source.label} record "
            f"({gyro.t_s[0]:.2f} … {gyro.t_s[-1]:.2f} s) does not cover"
        )
        notes.append(note)
        log.info("%s: %s", path, note)
    if not np.any(bias != 0.0):  # the alignment found no bias in the images
        bias_window_s = None
    weights = pair_weights(
        gyro, measured, windows + shift.start_offset_s, exposure_s=exposure,
        bias_window_s=bias_window_s,
    )  # fmt: skip
    exposure_est, _ = estimate_exposure(
        gyro, measured, windows, centre_shift_s=shift.start_offset_s + exposure / 2,
        candidates_s=np.linspace(0.0, min(2 * exposure + 0.01, 0.9 / fps), 41), weights=weights,
        bias_window_s=bias_window_s,
    )  # fmt: skip
    if np.any(bias != 0.0):
        notes.append(
            "image rotations carry a bias of ("
            + ", ".join(f"{b * fps:+.3f}" for b in bias)
            + ") rad/s about the camera's x, y, z against the gyro (the camera's translation "
            "posing as rotation), fitted with the shift"
        )
    nan = np.where(np.all(np.isfinite(measured), axis=1)[:, None], 0.0, np.nan)
    curves = {
        "t_s": 0.5 * (starts[1:] + starts[:-1]) + shift.start_offset_s + exposure / 2,
        "image": measured,
        "gyro_before": predicted_rotations(gyro, windows, exposure) + nan,
        "gyro_after": predicted_rotations(gyro, windows + shift.start_offset_s, exposure)
        + bias
        + nan,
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
    streams: SensorStreams,
    fits: dict[str, ClockFit],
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
    made_of: dict[str, str],
) -> SyncResult:
    """A rail set: controller clock, camera from the triggers, exposure delay from the images."""
    enc = streams.rail
    assert enc is not None
    rate_hz = enc.rate_hz
    if rate_hz <= 0 or enc.log_time_ns.size < 2:
        raise RecordingError(
            f"{recording_path}: the rail needs its controller's rate (rate_hz in the description "
            f"of the device recording {RAIL.name}) and at least two {RAIL.name} samples; found "
            f"rate {rate_hz}, {enc.log_time_ns.size} sample(s)"
        )
    rail_dev = enc.device_s
    rail = fits["rail"] = fit_clock(rail_dev, seconds_since(enc.log_time_ns, origin_ns))
    try:
        placed: RailCameraFit = rail_camera(
            camera_device_s=cam_dev,
            encoder_host_s=rail.host_time(rail_dev),
            sample_index=enc.sample_index,
            trigger_count=enc.trigger_count,
            position_m=enc.position_m,
            setpoint_m_s=enc.velocity_setpoint_m_s,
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
        timing_model="rail",
        **made_of,
    )
    log.info("synchronised rail set %s: camera exposure start offset %.6f s", recording_path,
             result.camera_exposure_start_offset_s)  # fmt: skip
    return result
