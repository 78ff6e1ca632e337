"""A recording's streams on the rig timeline, by the clock maps of its sync result.

``lbds sync`` writes each stream's map ``t_host_s = rate · t_device_s + offset_s`` and the camera's
exposure timing (``run.sync.json``, :meth:`lbds.dataset.camera_sync.SyncResult.to_json`). This
module reads a recording's samples once (of the images only their frame ids) and places them on
that timeline (seconds from the run's ``time_origin_ns``), with the device times the sync used
(module docstring of :mod:`lbds.dataset.camera_sync`). The images are read separately, in order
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
from lbds.dataset.sync_streams import IMU_MESSAGE_TYPE, imu_sample_seconds
from lbds.schemas.arrays import FloatArray
from lbds.schemas.clock import ClockMap
from lbds.schemas.devices import FOG_RATE_HZ, GX1_TICK_S
from lbds.schemas.errors import RecordingError
from lbds.schemas.images import image_array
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

Streams = dict[str, dict[str, NDArray[Any]]]


@dataclass(frozen=True)
class CameraFrames:
    """The camera's frames that have both an image and frame info, in frame-id order.

    Attributes:
        frame_id: (N,) the camera's frame counter, ascending.
        t_exposure: (N, 2) exposure start and end on the rig timeline, seconds.
        log_time_ns: (N,) host receive time of the frame info.
        left_out: frames left out for a missing image or frame info (a recovered recording).
        notes: what was left out, one line per kind.
    """

    frame_id: NDArray[np.int64]
    t_exposure: FloatArray
    log_time_ns: NDArray[np.int64]
    left_out: int = 0
    notes: tuple[str, ...] = ()


@dataclass(frozen=True)
class Timeline:
    """What a recording holds, on the rig timeline.

    Attributes:
        frames: the camera's frames and their exposure windows.
        motion: per stream (``fog``, ``imu``, ``mocap``, ``rail``), ``t`` (T,) seconds and fields:
            fog ``angle_rad`` (T, 3) in FOG axes, ``counter``; imu ``angular_velocity_rad_s``,
            ``acceleration_g``, ``magnetic_field_gauss`` (T, 3) in IMU axes, ``timer_ticks``;
            mocap ``position_m`` (T, 3), ``orientation_xyzw`` (T, 4) (rigid body in the mocap
            world), ``tracking_valid`` (T,), ``frame_number``; rail ``position_m``,
            ``velocity_setpoint_m_s``, ``trigger_count``, ``sample_index``; a
            ``sensor_msgs/msg/Imu`` topic the sync used as its rotation source
            (:func:`generic_gyro`, e.g. ``imu_data`` for ``/imu/data``):
            ``angular_velocity_rad_s`` and ``linear_acceleration_m_s2`` (T, 3) in its axes.
            Sorted by ``t``.
        metadata: the recording's metadata records by name.
        sync: the sync result (JSON form) the times come from.
    """

    frames: CameraFrames
    motion: Streams
    metadata: dict[str, dict[str, Any]]
    sync: dict[str, Any]

    @property
    def calibration(self) -> dict[str, Any]:
        return self.metadata.get(META_CALIBRATION, {})

    @property
    def devices(self) -> dict[str, Any]:
        devices: dict[str, Any] = self.metadata.get(META_RIG, {}).get("devices", {})
        return devices


def _clock(sync: Mapping[str, Any], name: str, path: Path) -> ClockMap:
    clocks = sync.get("clocks", {})
    if name not in clocks:
        raise RecordingError(
            f"{path}: the sync result has no clock map for {name!r}; run `lbds sync` on it again"
        )
    return ClockMap.from_json(clocks[name])


#: Fields read of each topic: message attribute → column name.
_FIELDS: dict[str, dict[str, str]] = {
    CAMERA_INFO.name: {
        "frame_id": "frame_id",
        "device_timestamp": "device_timestamp",
        "timestamp_tick_hz": "tick_hz",
        "exposure_s": "exposure_s",
    },
    FOG.name: {"counter_unwrapped": "counter", "angle_rad": "angle_rad"},
    IMU.name: {
        "timer_ticks_unwrapped": "timer_ticks",
        "angular_velocity_rad_s": "angular_velocity_rad_s",
        "acceleration_g": "acceleration_g",
        "magnetic_field_gauss": "magnetic_field_gauss",
    },
    MOCAP_FRAME.name: {
        "frame_number": "frame_number",
        "stamp_camera_mid_exposure": "stamp",
        "hires_clock_hz": "hires_clock_hz",
    },
    RAIL.name: {
        "sample_index": "sample_index",
        "position_m": "position_m",
        "velocity_setpoint_m_s": "velocity_setpoint_m_s",
        "trigger_count": "trigger_count",
    },
}


@dataclass(frozen=True)
class GenericGyro:
    """A ``sensor_msgs/msg/Imu`` topic that ``lbds sync --gyro`` aligned the images with.

    Attributes:
        topic: its topic, e.g. ``/imu/data``.
        stream: its name in :attr:`Timeline.motion` (the topic, ``/`` as ``_``: ``imu_data``).
        rotation_key: the calibration field of its axes, ``R_camera_<stream>``; the export falls
            back on ``R_camera_imu`` as the sync does.
    """

    topic: str
    stream: str
    rotation_key: str


def generic_gyro(sync: Mapping[str, Any]) -> GenericGyro | None:
    """The sync's rotation source when it is a generic IMU topic (not the FOG or the GX1)."""
    topic = str(sync.get("quality", {}).get("rotation_source", "") or "")
    if not topic or topic in (FOG.name, IMU.name):
        return None
    stream = topic.strip("/").replace("/", "_")
    return GenericGyro(topic, stream, f"R_camera_{stream}")


def read_timeline(
    path: str | Path, sync: Mapping[str, Any], *, body: str | None = None
) -> Timeline:
    """Read every non-image sample of a recording and place it on the rig timeline.

    Args:
        path: the ``.mcap``.
        sync: its sync result (``run.sync.json`` as a dict).
        body: the mocap rigid body to take (default: the first one of each frame).

    Frames are those with both an image and frame info, matched by frame id (the image's MCAP
    sequence, :mod:`lbds.dataset.frame_match`); the others are left out and counted.

    Raises:
        RecordingError: not a complete recording, no camera frames, or a map is missing.
    """
    path = Path(path)
    image_ids: list[int] = []
    with Recording(path) as rec:
        metadata = rec.metadata()
        present = [name for name in _FIELDS if name in rec.topics]
        columns: dict[str, dict[str, list[Any]]] = {
            name: {key: [] for key in ("log_time_ns", *_FIELDS[name].values())} for name in present
        }
        if MOCAP_FRAME.name in columns:
            columns[MOCAP_FRAME.name] |= {"position_m": [], "orientation_xyzw": [], "valid": []}
        topics = present + [CAMERA_IMAGE.name] * (CAMERA_IMAGE.name in rec.topics)
        gyro = generic_gyro(sync)
        summary = None if gyro is None else rec.topics.get(gyro.topic)
        if gyro is not None and summary is not None and summary.type_name == IMU_MESSAGE_TYPE:
            topics.append(gyro.topic)
        imu_rows: list[tuple[Any, ...]] = []
        for item in rec.messages(topics, in_log_time_order=False):  # sorted by t below
            if item.topic == CAMERA_IMAGE.name:
                image_ids.append(item.sequence)
                continue
            if gyro is not None and item.topic == gyro.topic:
                m = item.message
                w, a = m.angular_velocity, m.linear_acceleration
                imu_rows.append((m.header.stamp.sec, m.header.stamp.nanosec,
                                 item.publish_time_ns, item.log_time_ns,
                                 w.x, w.y, w.z, a.x, a.y, a.z))  # fmt: skip
                continue
            col = columns[item.topic]
            col["log_time_ns"].append(item.log_time_ns)
            msg = item.message
            for attr, key in _FIELDS[item.topic].items():
                col[key].append(getattr(msg, attr))
            if item.topic == MOCAP_FRAME.name:
                _append_body(col, msg.rigid_bodies, body)
    arrays = {
        name: {key: np.asarray(values) for key, values in col.items()}
        for name, col in columns.items()
    }
    info = arrays.get(CAMERA_INFO.name)
    if info is None or info["frame_id"].size == 0:
        raise RecordingError(f"{path}: no camera frames (/camera/frame_info) to export")
    match = match_frames(info["frame_id"], image_ids)
    for note in match.notes():  # the export logs them as warnings with its other notes
        log.info("%s: %s", path, note)
    if match.frame_ids.size == 0:
        raise RecordingError(
            f"{path}: no camera frame has both an image and frame info "
            f"({info['frame_id'].size} frame infos, {len(image_ids)} images); nothing to export"
        )
    row = match.info_index
    camera = sync.get("camera", {})
    device_s = info["device_timestamp"][row].astype(np.float64) / info["tick_hz"][row].astype(
        np.float64
    )
    start = _clock(sync, "camera", path).host_time(device_s) + float(
        camera.get("exposure_start_offset_s", 0.0)
    )
    frames = CameraFrames(
        frame_id=match.frame_ids,
        t_exposure=np.column_stack(
            [start, start + exposure_lengths(info["exposure_s"][row], camera)]
        ),
        log_time_ns=info["log_time_ns"][row].astype(np.int64),
        left_out=match.left_out,
        notes=tuple(match.notes()),
    )
    devices = metadata.get(META_RIG, {}).get("devices", {})
    motion = _motion(arrays, devices, sync, path)
    if gyro is not None and len(imu_rows) > 1:
        motion[gyro.stream] = _generic_imu(imu_rows, sync, path, gyro)
    if META_RUN not in metadata:
        log.warning("%s: no lbds.run record; times count from the sync result's origin", path)
    return Timeline(frames=frames, motion=motion, metadata=metadata, sync=dict(sync))


def exposure_lengths(reported_s: NDArray[Any], camera: Mapping[str, Any]) -> FloatArray:
    """Each frame's exposure length, s: its own frame info's where the sync kept the camera's
    report (a camera whose exposure changes, ``lbds record --adaptive-exposure``), else the sync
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


def _append_body(col: dict[str, list[Any]], bodies: Any, name: str | None) -> None:
    chosen = next((b for b in bodies if name is None or b.name == name), None)
    if chosen is None:
        col["position_m"].append([np.nan] * 3)
        col["orientation_xyzw"].append([np.nan] * 4)
        col["valid"].append(False)
        return
    p, q = chosen.position, chosen.orientation
    col["position_m"].append([p.x, p.y, p.z])
    col["orientation_xyzw"].append([q.x, q.y, q.z, q.w])
    col["valid"].append(bool(chosen.tracking_valid))


def _motion(
    arrays: dict[str, dict[str, NDArray[Any]]],
    devices: Mapping[str, Any],
    sync: Mapping[str, Any],
    path: Path,
) -> Streams:
    """Each motion stream with ``t`` from its device time and map, sorted by ``t``."""
    motion: Streams = {}
    fog = arrays.get(FOG.name)
    if fog is not None and fog["counter"].size:
        hz = float(devices.get("fog", {}).get("rate_hz", FOG_RATE_HZ))
        motion["fog"] = {
            "t": _clock(sync, "fog", path).host_time(fog["counter"].astype(np.float64) / hz),
            "angle_rad": fog["angle_rad"].astype(np.float64).reshape(-1, 3),
            "counter": fog["counter"].astype(np.int64),
        }
    imu = arrays.get(IMU.name)
    if imu is not None and imu["timer_ticks"].size:
        tick = float(devices.get("imu", {}).get("timer_tick_s", GX1_TICK_S))
        motion["imu"] = {
            "t": _clock(sync, "imu", path).host_time(imu["timer_ticks"].astype(np.float64) * tick),
            "angular_velocity_rad_s": imu["angular_velocity_rad_s"].astype(np.float64),
            "acceleration_g": imu["acceleration_g"].astype(np.float64),
            "magnetic_field_gauss": imu["magnetic_field_gauss"].astype(np.float64),
            "timer_ticks": imu["timer_ticks"].astype(np.int64),
        }
    mocap = arrays.get(MOCAP_FRAME.name)
    if mocap is not None and mocap["stamp"].size:
        clock_hz = mocap["hires_clock_hz"].astype(np.float64)
        ok = clock_hz > 0
        motion["mocap"] = {
            "t": _clock(sync, "mocap", path).host_time(mocap["stamp"][ok] / clock_hz[ok]),
            "position_m": mocap["position_m"][ok].astype(np.float64),
            "orientation_xyzw": mocap["orientation_xyzw"][ok].astype(np.float64),
            "tracking_valid": mocap["valid"][ok].astype(bool),
            "frame_number": mocap["frame_number"][ok].astype(np.int64),
        }
    rail = arrays.get(RAIL.name)
    if rail is not None and rail["sample_index"].size:
        hz = float(devices.get("rail", {}).get("rate_hz", 1000.0))
        motion["rail"] = {
            "t": _clock(sync, "rail", path).host_time(rail["sample_index"] / hz),
            "position_m": rail["position_m"].astype(np.float64),
            "velocity_setpoint_m_s": rail["velocity_setpoint_m_s"].astype(np.float64),
            "trigger_count": rail["trigger_count"].astype(np.int64),
            "sample_index": rail["sample_index"].astype(np.int64),
        }
    for fields in motion.values():
        order = np.argsort(fields["t"], kind="stable")
        for key in fields:
            fields[key] = fields[key][order]
    return motion


def _generic_imu(
    rows: list[tuple[Any, ...]], sync: Mapping[str, Any], path: Path, gyro: GenericGyro
) -> dict[str, NDArray[Any]]:
    """A generic IMU topic's samples on the timeline, as the sync placed them, sorted by ``t``."""
    table = np.asarray(rows, dtype=object)
    origin = int(sync.get("time_origin_ns", 0))
    t = imu_sample_seconds(
        table[:, 0].astype(np.int64), table[:, 1].astype(np.int64), table[:, 2].astype(np.int64),
        table[:, 3].astype(np.int64), origin, label=f"{path}: {gyro.topic}",
    )  # fmt: skip
    order = np.argsort(t, kind="stable")
    t = t[order]
    keep = np.concatenate([[True], np.diff(t) > 0])  # a repeated stamp: its first sample
    if not np.all(keep):
        log.info("%s: %s: %d samples with a repeated stamp left out", path, gyro.topic,
                 int(np.count_nonzero(~keep)))  # fmt: skip
    order = order[keep]
    return {
        "t": t[keep],
        "angular_velocity_rad_s": table[order, 4:7].astype(np.float64),
        "linear_acceleration_m_s2": table[order, 7:10].astype(np.float64),
    }


def iter_images(path: str | Path) -> Iterator[tuple[int, NDArray[np.uint8]]]:
    """``(frame_id, image)`` of every camera frame in recording order; mono8 (H, W) or RGB.

    The image's MCAP sequence number is its frame id (the recorder's contract).
    """
    with Recording(path) as rec:
        for item in rec.messages([CAMERA_IMAGE.name]):
            yield int(item.sequence), image_array(item.message)
