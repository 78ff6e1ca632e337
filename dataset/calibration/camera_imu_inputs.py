"""What ``lbds calibrate camera-imu`` reads: the target's views and one gyro, on one timeline.

* A detections CSV and a gyro CSV (:func:`csv_inputs`): both stamped in ns on one clock (EuRoC,
  Kalibr, yac); seconds count from the first view's stamp.
* An lbds recording (:func:`recording_inputs`): the views from its camera images
  (:func:`lbds.dataset.calibration.detections.read_recording_views`), each placed on the rig
  timeline as ``lbds sync`` places frames: the camera's device stamp (``/camera/frame_info``,
  matched by frame id) through the camera clock map, the lower envelope of device against host
  stamps (:func:`lbds.dataset.clock_fit.fit_clock`, as :mod:`lbds.dataset.camera_sync` fits it);
  the gyro through its own clock map (:mod:`.gyro_series`). The envelope's camera map still
  holds the transfer latency (the frame arrives after its exposure), so the fitted
  ``time_offset_s`` is then the gyro's time on the rig timeline minus the frame's mapped stamp.
"""

import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lbds.dataset.calibration.detections import (
    Progress,
    View,
    read_detections_csv,
    read_recording_views,
)
from lbds.dataset.calibration.gyro_series import (
    GyroSeries,
    default_gyro_topic,
    read_gyro_and_frames,
    read_gyro_csv,
)
from lbds.dataset.calibration.targets import check_object_points, parse_target
from lbds.dataset.clock_fit import fit_clock
from lbds.dataset.sync_streams import seconds_since
from lbds.schemas.arrays import FloatArray
from lbds.schemas.errors import ConfigError, InputError, RecordingError
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import CAMERA_INFO

log = logging.getLogger(__name__)

#: Largest distance (metres) of a CSV's target points from those of the target named.
TARGET_TOLERANCE_M = 1e-3


@dataclass(frozen=True)
class CameraImuInputs:
    """The views and the gyro on one timeline.

    Attributes:
        views: the target's views, in time order.
        view_times_s: (V,) each view's frame time, seconds from ``gyro.origin_ns`` (before the
            rolling-shutter delay of its rows).
        gyro: the gyro's samples (``t_s`` from the same origin).
        frames_without_info: views of a recording left out for a missing frame info.
        notes: what a user should know about the views read (:attr:`Detections.notes`).
    """

    views: list[View]
    view_times_s: FloatArray
    gyro: GyroSeries
    frames_without_info: int = 0
    notes: list[str] = field(default_factory=list)


def csv_inputs(detections: Path, gyro_csv: Path, *, target: str) -> CameraImuInputs:
    """A detections CSV and a gyro CSV on their shared clock.

    Raises:
        InputError: a file cannot be read, or the CSV's target points are not ``target``'s (its
            ``remedy`` is ``target``).
    """
    spec = parse_target(target)
    found = read_detections_csv(detections)
    if not found.views:
        raise InputError(f"{detections}: no views of the target")
    try:
        worst = max(check_object_points(spec, v.ids, v.object_points) for v in found.views)
    except InputError as err:
        raise InputError(
            f"{detections}: its corners are not those of the target {target} ({err}); give the "
            "target the detections were made with",
            remedy="target",
        ) from err
    if worst > TARGET_TOLERANCE_M:
        raise InputError(
            f"{detections}: its target points lie up to {worst * 1e3:.1f} mm from those of the "
            f"target {target}; give the target the detections were made with",
            remedy="target",
        )
    origin = found.views[0].t_ns
    gyro = read_gyro_csv(gyro_csv, origin_ns=origin)
    times = np.array([(v.t_ns - origin) / 1e9 for v in found.views], dtype=np.float64)
    return CameraImuInputs(list(found.views), times, gyro, notes=found.notes)


def recording_inputs(
    recording: Path,
    *,
    target: str,
    gyro_topic: str | None,
    progress: Progress | None = None,
) -> CameraImuInputs:
    """A recording's views (detected in its images) and one gyro topic on the rig timeline.

    Args:
        recording: the ``.mcap``.
        target: the target spec (:func:`lbds.dataset.calibration.targets.parse_target`).
        gyro_topic: the gyro's topic; None: the FOG if present, else the 3DM-GX1, else the only
            ``sensor_msgs/msg/Imu`` topic.
        progress: ``progress(step, done, total)`` while detecting.

    Raises:
        RecordingError: no images, no frame info, no gyro topic.
        InputError: a bad target spec.
    """
    spec = parse_target(target)
    with Recording(recording) as rec:
        topic = gyro_topic if gyro_topic is not None else default_gyro_topic(rec)
        gyro, info = read_gyro_and_frames(rec, topic)
    if info is None:
        raise RecordingError(
            f"{recording}: no {CAMERA_INFO.name}; the frames cannot be placed on the rig "
            "timeline without the camera's device stamps"
        )
    if info.log_time_ns.size < 2:
        raise RecordingError(f"{recording}: {CAMERA_INFO.name} has fewer than two messages")
    device_s = info.device_s
    camera_map = fit_clock(device_s, seconds_since(info.log_time_ns, gyro.origin_ns))
    frame_time = dict(
        zip(
            info.frame_id.tolist(),
            camera_map.host_time(device_s).tolist(),
            strict=True,
        )
    )
    found = read_recording_views(recording, spec, progress=progress)
    views = [v for v in found.views if v.frame_id in frame_time]
    missing = len(found.views) - len(views)
    if missing:
        log.warning("%s: %d views have no frame info; left out", recording, missing)
    if not views:
        raise RecordingError(
            f"{recording}: the target ({target}) was found in none of the "
            f"{CAMERA_INFO.name}-matched images; check the images and the target",
            remedy="target",
        )
    times = np.array([frame_time[v.frame_id] for v in views], dtype=np.float64)
    order = np.argsort(times, kind="stable")
    return CameraImuInputs(
        [views[i] for i in order], times[order], gyro, missing, notes=found.notes
    )


def gyro_source_kind(path: Path, gyro: str | None) -> str:
    """``"csv"`` for a detections CSV with a gyro CSV, ``"recording"`` for an ``.mcap``.

    Raises:
        ConfigError: a CSV without ``gyro`` (its ``remedy``), or a source that is neither.
    """
    name = path.name.lower()
    if name.endswith(".mcap"):
        return "recording"
    if name.endswith((".csv", ".csv.gz")):
        if gyro is None:
            raise ConfigError(
                f"{path}: a detections CSV needs its gyro CSV (ts,wx,wy,wz); give it",
                remedy="gyro",
            )
        return "csv"
    raise ConfigError(
        f"{path}: give a detections CSV (.csv, .csv.gz) and its gyro CSV, or a recording (.mcap)"
    )
