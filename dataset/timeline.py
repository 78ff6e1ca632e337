"""A recording's streams on the rig timeline, by the clock maps of its sync result.

``lbds sync`` writes each stream's map ``t_host_s = rate · t_device_s + offset_s`` and the camera's
exposure timing (``run.sync.json``, :meth:`lbds.dataset.sync_result.SyncResult.to_json`). This
module reads a recording's samples once (:func:`lbds.schemas.recording.streams.
read_sensor_streams`; of the images only their frame ids) and places them on that timeline
(seconds from the run's ``time_origin_ns``) with the device times the sync used: the gyro the
sync aligned the images with gets exactly the sample times the sync gave it
(:func:`lbds.dataset.sync_streams.gyro_sample_times`). The images are read separately, in order
and one at a time (:func:`iter_images`), so that a sequence never has to be in memory whole.
"""

import logging
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbds.dataset.frame_match import match_frames
from lbds.dataset.sync_streams import imu_message_seconds
from lbds.schemas.arrays import FloatArray
from lbds.schemas.clock import ClockMap
from lbds.schemas.errors import RecordingError
from lbds.schemas.images import image_array
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.rotation_source import RotationSource, choose_rotation_source
from lbds.schemas.recording.streams import ImageIndex, SensorStreams, read_sensor_streams
from lbds.schemas.topics import CAMERA_IMAGE, META_CALIBRATION, META_RUN

log = logging.getLogger(__name__)

Streams = dict[str, dict[str, NDArray[Any]]]


@dataclass(frozen=True)
class CameraFrames:
    """The camera's frames that have both an image and frame info, in frame-id order.

    Attributes:
        frame_id: (N,) the camera's frame counter, ascending.
        t_exposure: (N, 2) exposure start and end on the rig timeline, seconds.
        log_time_ns: (N,) host receive time of the frame info.
        image_log_time_ns: (N,) host receive time of the image (where :func:`iter_images` finds
            it by time).
        left_out: frames left out for a missing image or frame info (a recovered recording).
        notes: what was left out, one line per kind.
    """

    frame_id: NDArray[np.int64]
    t_exposure: FloatArray
    log_time_ns: NDArray[np.int64]
    image_log_time_ns: NDArray[np.int64]
    left_out: int = 0
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class Timeline:
    """What a recording holds, on the rig timeline.

    Attributes:
        frames: the camera's frames and their exposure windows.
        motion: per stream (``fog``, ``imu``, ``mocap``, ``rail``), ``t`` (T,) seconds and fields:
            fog ``angle_rad`` (T, 3) in FOG axes, ``counter``; imu ``angular_velocity_rad_s``,
            ``acceleration_g``, ``magnetic_field_gauss`` (T, 3) in IMU axes, ``timer_ticks``
            (``t`` the samples' times, half a tick after their stamps, as the sync placed them);
            mocap ``position_m`` (T, 3), ``orientation_xyzw`` (T, 4) (rigid body in the mocap
            world), ``tracking_valid`` (T,), ``frame_number``; rail ``position_m``,
            ``velocity_setpoint_m_s``, ``trigger_count``, ``sample_index``; a
            ``sensor_msgs/msg/Imu`` topic that is the rotation source (by its
            :attr:`~lbds.schemas.recording.rotation_source.RotationSource.stream`, e.g.
            ``imu_data`` for ``/imu/data``): ``angular_velocity_rad_s`` and
            ``linear_acceleration_m_s2`` (T, 3) in its axes. Sorted by ``t``.
        metadata: the recording's metadata records by name.
        sync: the sync result (JSON form) the times come from.
        rotation: the rotation source (:func:`~lbds.schemas.recording.rotation_source.
            choose_rotation_source`, the sync's when it names one), None without a gyro.
    """

    frames: CameraFrames
    motion: Streams
    metadata: dict[str, dict[str, Any]]
    sync: dict[str, Any]
    rotation: RotationSource | None = None

    @property
    def calibration(self) -> dict[str, Any]:
        return self.metadata.get(META_CALIBRATION, {})


def _clock(sync: Mapping[str, Any], name: str, path: Path) -> ClockMap:
    clocks = sync.get("clocks", {})
    if name not in clocks:
        raise RecordingError(
            f"{path}: the sync result has no clock map for {name!r}; run `lbds sync` on it again"
        )
    return ClockMap.from_json(clocks[name])


def sync_rotation_source(
    rec: Recording, sync: Mapping[str, Any], *, source: str
) -> RotationSource | None:
    """The rotation source of a recording as its sync result names it (``quality.
    rotation_source``), else by the one rule.

    Raises:
        InputError: the rule cannot choose (several ``sensor_msgs/msg/Imu`` topics).
    """
    named = str(sync.get("quality", {}).get("rotation_source", "") or "") or None
    if named is not None and named not in rec.topics:
        named = None
    return choose_rotation_source(rec.topics, topic=named, source=source)


def read_timeline(
    path: str | Path, sync: Mapping[str, Any], *, body: str | None = None
) -> Timeline:
    """Read every non-image sample of a recording and place it on the rig timeline.

    Args:
        path: the ``.mcap``.
        sync: its sync result (``run.sync.json`` as a dict).
        body: the mocap rigid body to take (default: the first one seen).

    Frames are those with both an image and frame info, matched by frame id (the image's MCAP
    sequence, :mod:`lbds.dataset.frame_match`); the others are left out and counted.

    Raises:
        RecordingError: not a complete recording, no camera frames, or a map is missing.
    """
    path = Path(path)
    with Recording(path) as rec:
        metadata = rec.metadata()
        rotation = sync_rotation_source(rec, sync, source=str(path))
        generic = [rotation.topic] if rotation is not None and rotation.generic else []
        streams = read_sensor_streams(rec, imu_topics=generic, body=body)
    info = streams.camera
    if info is None or info.frame_id.size == 0:
        raise RecordingError(f"{path}: no camera frames (/camera/frame_info) to export")
    images = streams.images
    image_ids = np.zeros(0, np.int64) if images is None else images.frame_id
    match = match_frames(info.frame_id, image_ids)
    for note in match.notes():  # the export logs them as warnings with its other notes
        log.info("%s: %s", path, note)
    if match.frame_ids.size == 0:
        raise RecordingError(
            f"{path}: no camera frame has both an image and frame info "
            f"({info.frame_id.size} frame infos, {image_ids.size} images); nothing to export"
        )
    row = match.info_index
    camera = sync.get("camera", {})
    start = _clock(sync, "camera", path).host_time(info.device_s[row]) + float(
        camera.get("exposure_start_offset_s", 0.0)
    )
    frames = CameraFrames(
        frame_id=match.frame_ids,
        t_exposure=np.column_stack([start, start + exposure_lengths(info.exposure_s[row], camera)]),
        log_time_ns=info.log_time_ns[row],
        image_log_time_ns=_image_log_times(images, match.frame_ids),
        left_out=match.left_out,
        notes=tuple(match.notes()),
    )
    motion = _motion(streams, sync, path, rotation)
    if META_RUN not in metadata:
        log.warning("%s: no lbds.run record; times count from the sync result's origin", path)
    return Timeline(
        frames=frames, motion=motion, metadata=metadata, sync=dict(sync), rotation=rotation
    )


def exposure_lengths(reported_s: NDArray[Any], camera: Mapping[str, Any]) -> FloatArray:
    """Each frame's exposure length, s: its own frame info's where the sync kept the camera's
    report (a camera whose exposure changes: the recorder's adaptive exposure), else the sync
    result's one length.

    Args:
        reported_s: (N,) ``exposure_s`` of each frame's ``/camera/frame_info``.
        camera: the sync result's ``camera`` section.
    """
    length = float(camera["exposure_s"])
    reported = np.asarray(reported_s, dtype=np.float64)
    kept = camera.get("exposure_s_reported")
    if (
        reported.size
        and kept is not None
        and np.isclose(float(kept), length, rtol=0.0, atol=1e-9)
        and np.all(np.isfinite(reported) & (reported > 0.0))
    ):
        return reported
    return np.full(reported.shape, length)


def _motion(
    streams: SensorStreams, sync: Mapping[str, Any], path: Path, rotation: RotationSource | None
) -> Streams:
    """Each motion stream with ``t`` from its device time and map, sorted by ``t``."""
    motion: Streams = {}
    fog = streams.fog
    if fog is not None and fog.counter.size:
        motion["fog"] = {
            "t": _clock(sync, "fog", path).host_time(fog.device_s),
            "angle_rad": fog.angle_rad,
            "counter": fog.counter,
        }
    imu = streams.gx1
    if imu is not None and imu.timer_ticks.size:
        motion["imu"] = {
            "t": _clock(sync, "imu", path).host_time(imu.sample_s),
            "angular_velocity_rad_s": imu.angular_velocity_rad_s,
            "acceleration_g": imu.acceleration_g,
            "magnetic_field_gauss": imu.magnetic_field_gauss,
            "timer_ticks": imu.timer_ticks,
        }
    mocap = streams.mocap
    if mocap is not None and mocap.log_time_ns.size:
        ok = mocap.has_clock
        motion["mocap"] = {
            "t": _clock(sync, "mocap", path).host_time(mocap.device_s(mocap.stamp_mid_exposure)),
            "position_m": mocap.position_m[ok],
            "orientation_xyzw": mocap.orientation_xyzw[ok],
            "tracking_valid": mocap.tracking_valid[ok],
            "frame_number": mocap.frame_number[ok],
        }
    rail = streams.rail
    if rail is not None and rail.sample_index.size:
        motion["rail"] = {
            "t": _clock(sync, "rail", path).host_time(rail.device_s),
            "position_m": rail.position_m,
            "velocity_setpoint_m_s": rail.velocity_setpoint_m_s,
            "trigger_count": rail.trigger_count,
            "sample_index": rail.sample_index,
        }
    for fields in motion.values():
        order = np.argsort(fields["t"], kind="stable")
        for key in fields:
            fields[key] = fields[key][order]
    if rotation is not None and rotation.generic:
        data = streams.imu_messages.get(rotation.topic)
        if data is not None and data.log_time_ns.size > 1:
            motion[rotation.stream] = _generic_imu(streams, sync, path, rotation)
    return motion


def _generic_imu(
    streams: SensorStreams, sync: Mapping[str, Any], path: Path, gyro: RotationSource
) -> dict[str, NDArray[Any]]:
    """A generic IMU topic's samples on the timeline, as the sync placed them, sorted by ``t``."""
    data = streams.imu_messages[gyro.topic]
    origin = int(sync.get("time_origin_ns", 0))
    t = imu_message_seconds(data, origin, label=f"{path}: {gyro.topic}")
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate([[True], np.diff(t) > 0])  # a repeated stamp: its first sample
    if not np.all(keep):
        log.info("%s: %s: %d samples with a repeated stamp left out", path, gyro.topic,
                 int(np.count_nonzero(~keep)))  # fmt: skip
    order = order[keep]
    return {
        "t": t[keep],
        "angular_velocity_rad_s": data.angular_velocity_rad_s[order],
        "linear_acceleration_m_s2": data.linear_acceleration_m_s2[order],
    }


def _image_log_times(images: ImageIndex | None, frame_ids: NDArray[np.int64]) -> NDArray[np.int64]:
    """(N,) log time of the image of each matched frame (each id has exactly one image)."""
    if images is None or frame_ids.size == 0:
        return np.zeros(frame_ids.shape, np.int64)
    order = np.argsort(images.frame_id, kind="stable")
    found = order[np.searchsorted(images.frame_id, frame_ids, sorter=order)]
    return np.asarray(images.log_time_ns[found], dtype=np.int64)


def iter_images(
    path: str | Path, *, start_ns: int | None = None, end_ns: int | None = None
) -> Iterator[tuple[int, NDArray[np.uint8]]]:
    """``(frame_id, image)`` of the camera frames logged in ``[start_ns, end_ns)`` (all when
    None) in recording order; mono8 (H, W) or RGB. Only the chunks holding those are read.

    The image's MCAP sequence number is its frame id (the recorder's contract).
    """
    with Recording(path) as rec:
        for item in rec.messages([CAMERA_IMAGE.name], start_ns=start_ns, end_ns=end_ns):
            yield int(item.sequence), image_array(item.message)
