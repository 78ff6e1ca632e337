"""What synchronising reads of a recording: one pass over its streams, and their clock fits.

:func:`read_streams` reads the device and host stamps of every stream the sync uses (and feeds
each image to a callback, so a recording never has to be in memory); :func:`fit_sensor_clocks`
fits the FOG's, IMU's and mocap's clocks as lower envelopes (:mod:`lbds.dataset.clock_fit`), the
serial frames' transmission time removed. :func:`rotation_source` picks the gyro the images are
compared with (the FOG, else the 3DM-GX1, or ``lbds sync --gyro TOPIC``: also any
``sensor_msgs/msg/Imu`` topic), and :func:`angle_track` turns its samples into angles in camera
axes on the host timeline.
"""

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbds.dataset.clock_fit import ClockFit, fit_clock
from lbds.dataset.gyro_alignment import AngleTrack
from lbds.schemas.arrays import FloatArray
from lbds.schemas.devices import (
    FOG_RATE_HZ,
    GX1_RAW_REPLY_BYTES,
    GX1_TICK_S,
    SERIAL_BITS_PER_BYTE,
)
from lbds.schemas.errors import InputError
from lbds.schemas.images import grey, image_array
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import CAMERA_IMAGE, CAMERA_INFO, FOG, IMU, MOCAP_FRAME, RAIL

log = logging.getLogger(__name__)


def seconds_since(ns: NDArray[Any], origin_ns: int) -> FloatArray:
    """Host seconds of integer-ns stamps, counted from ``origin_ns``, (N,)."""
    return (np.asarray(ns, dtype=np.int64) - np.int64(origin_ns)).astype(float) / 1e9


#: Fields read of each topic in the one pass over a recording.
_FIELDS: dict[str, tuple[str, ...]] = {
    FOG.name: ("counter_unwrapped", "angle_rad"),
    IMU.name: ("timer_ticks_unwrapped", "angular_velocity_rad_s"),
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


#: Fields of a ``sensor_msgs/msg/Imu`` topic read as a rotation source (``lbds sync --gyro``).
IMU_MSG_FIELDS = (
    "header.stamp.sec",
    "header.stamp.nanosec",
    "angular_velocity.x",
    "angular_velocity.y",
    "angular_velocity.z",
)


def _field(message: Any, path: str) -> Any:
    for part in path.split("."):
        message = getattr(message, part)
    return message


def read_streams(
    recording: Recording,
    on_image: Callable[[NDArray[Any], int], None] | None,
    *,
    imu_topic: str | None = None,
) -> dict[str, dict[str, NDArray[Any]]]:
    """One pass over a recording: the columns of :data:`_FIELDS`, images fed to ``on_image``.

    Args:
        recording: the open recording.
        on_image: called as ``on_image(image, frame_id)`` with each (H, W) uint8 image and its
            MCAP sequence (the camera's frame id), in log-time order; None: images not read.
        imu_topic: a ``sensor_msgs/msg/Imu`` topic to read too (:data:`IMU_MSG_FIELDS`, and
            ``publish_time_ns``).

    Returns:
        Per topic present, ``log_time_ns`` (N,) and each field (N, ...), in log-time order; with
        ``on_image``, also the images' ``log_time_ns`` and ``frame_id`` (M,).
    """
    fields = dict(_FIELDS)
    if imu_topic is not None and imu_topic not in fields:
        fields[imu_topic] = (*IMU_MSG_FIELDS, "publish_time_ns")
    present = [name for name in fields if name in recording.topics]
    with_images = on_image is not None and CAMERA_IMAGE.name in recording.topics
    wanted = present + ([CAMERA_IMAGE.name] if with_images else [])
    columns: dict[str, dict[str, list[Any]]] = {
        name: {key: [] for key in ("log_time_ns", *fields[name])} for name in present
    }
    if with_images:
        columns[CAMERA_IMAGE.name] = {"log_time_ns": [], "frame_id": []}
    for item in recording.messages(wanted):
        col = columns[item.topic]
        col["log_time_ns"].append(item.log_time_ns)
        if item.topic == CAMERA_IMAGE.name:
            assert on_image is not None
            col["frame_id"].append(item.sequence)
            on_image(grey(image_array(item.message)), int(item.sequence))
            continue
        for key in fields[item.topic]:
            if key == "publish_time_ns":
                col[key].append(item.publish_time_ns)
            else:
                col[key].append(_field(item.message, key))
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
            seconds_since(fog["log_time_ns"], origin_ns),
            min_latency_s=_serial_latency_s(device, _fog_frame_bytes(device)),
        )
    imu = streams.get(IMU.name)
    if imu is not None and imu["log_time_ns"].size > 1:
        device = devices.get("imu", {})
        fits["imu"] = fit_clock(
            imu["timer_ticks_unwrapped"].astype(float)
            * float(device.get("timer_tick_s", GX1_TICK_S)),
            seconds_since(imu["log_time_ns"], origin_ns),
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
        fits["mocap"] = fit_clock(
            ticks[ok] / hz[ok], seconds_since(mocap["log_time_ns"][ok], origin_ns)
        )
    return fits


@dataclass(frozen=True)
class RotationSource:
    """The gyro the images are compared with.

    Attributes:
        topic: its topic.
        label: for messages (``FOG``, ``IMU``, the topic).
        rotation_key: the calibration field turning its axes into the camera's.
        generic: a ``sensor_msgs/msg/Imu`` topic (not one of lbds's own).
    """

    topic: str
    label: str
    rotation_key: str
    generic: bool = False


#: The message type of a generic IMU topic usable with ``--gyro``.
IMU_MESSAGE_TYPE = "sensor_msgs/msg/Imu"


def rotation_source(
    path: str | Path, rec: Recording, gyro_topic: str | None
) -> RotationSource | None:
    """The rotation source of a robot recording, None when it has none (envelope fallback).

    Raises:
        InputError: ``gyro_topic`` is not a topic of the recording, or not a gyro.
    """
    topics = rec.topics
    counts = {name: topic.message_count for name, topic in topics.items()}
    fog = RotationSource(FOG.name, "FOG", "R_camera_fog")
    gx1 = RotationSource(IMU.name, "IMU", "R_camera_imu")
    if gyro_topic is not None:
        if gyro_topic not in topics:
            raise InputError(
                f"{path}: --gyro {gyro_topic}: no such topic; it has {', '.join(topics)}"
            )
        if gyro_topic in (FOG.name, IMU.name):
            chosen = fog if gyro_topic == FOG.name else gx1
        elif topics[gyro_topic].type_name == IMU_MESSAGE_TYPE:
            key = "R_camera_" + gyro_topic.strip("/").replace("/", "_")
            chosen = RotationSource(gyro_topic, gyro_topic, key, generic=True)
        else:
            raise InputError(
                f"{path}: --gyro {gyro_topic} is a {topics[gyro_topic].type_name}; give "
                f"{FOG.name}, {IMU.name} or a {IMU_MESSAGE_TYPE} topic"
            )
        if counts.get(gyro_topic, 0) < 2:
            raise InputError(f"{path}: --gyro {gyro_topic} has {counts.get(gyro_topic, 0)} "
                             "message(s); at least two are needed")  # fmt: skip
    elif counts.get(FOG.name, 0) >= 2:
        chosen = fog
    elif counts.get(IMU.name, 0) >= 2:
        chosen = gx1
    else:
        return None
    if counts.get(CAMERA_INFO.name, 0) < 2:
        return None
    return chosen


def angle_track(
    path: str | Path,
    source: RotationSource,
    streams: dict[str, dict[str, NDArray[Any]]],
    fits: dict[str, ClockFit],
    devices: dict[str, Any],
    calibration: dict[str, Any],
    origin_ns: int,
) -> AngleTrack:
    """The rotation source's angles in camera axes on the host timeline."""
    key = source.rotation_key if source.rotation_key in calibration else "R_camera_imu"
    rotation = np.asarray(calibration[key], dtype=float)
    data = streams[source.topic]
    if source.topic == FOG.name:
        rate_hz = float(devices.get("fog", {}).get("rate_hz", FOG_RATE_HZ))
        t = fits["fog"].host_time(data["counter_unwrapped"].astype(float) / rate_hz)
        return AngleTrack.from_fog(t, np.asarray(data["angle_rad"], dtype=float), rotation)
    if source.topic == IMU.name:
        tick_s = float(devices.get("imu", {}).get("timer_tick_s", GX1_TICK_S))
        # The GX1 stamps a sample with the timer's last tick (6.5536 ms, a sample every 3 ms): the
        # sample was taken on average half a tick later (on a 6 s run the camera came 3.3 ms off
        # without this).
        ticks = data["timer_ticks_unwrapped"].astype(float) + 0.5
        t = fits["imu"].host_time(ticks * tick_s)
        rates = np.asarray(data["angular_velocity_rad_s"], dtype=float)
        return AngleTrack.from_rates(t, rates, rotation)
    stamp = imu_sample_seconds(
        data["header.stamp.sec"], data["header.stamp.nanosec"], data["publish_time_ns"],
        data["log_time_ns"], origin_ns, label=f"{path}: {source.topic}",
    )  # fmt: skip
    rates = np.stack([data[f"angular_velocity.{axis}"] for axis in "xyz"], axis=1)
    return AngleTrack.from_rates(stamp, rates.astype(float), rotation)


def imu_sample_seconds(
    sec: NDArray[Any],
    nanosec: NDArray[Any],
    publish_time_ns: NDArray[Any],
    log_time_ns: NDArray[Any],
    origin_ns: int,
    *,
    label: str = "imu",
) -> FloatArray:
    """The host seconds of a ``sensor_msgs/msg/Imu`` topic's samples, (N,).

    A ROS driver stamps each sample (``header.stamp``) on the host's clock: the stamps are taken
    as they are when within a second of the receive stamps, else (a device clock) mapped by their
    lower envelope against the receive stamps. Without stamps the publish time stands in for
    them. ``lbds sync`` and ``lbds export`` place a generic IMU by this one rule.

    Args:
        sec, nanosec: (N,) the header stamps' fields.
        publish_time_ns, log_time_ns: (N,) the MCAP times of the messages.
        origin_ns: host ns of the timeline's 0.
        label: names the topic in the log.
    """
    stamp_ns = np.asarray(sec).astype(np.int64) * 1_000_000_000 + np.asarray(nanosec).astype(
        np.int64
    )
    if not np.all(stamp_ns > 0):  # no sensor stamps: the publish time stands in for them
        stamp_ns = np.asarray(publish_time_ns).astype(np.int64)
    host = seconds_since(log_time_ns, origin_ns)
    stamp = seconds_since(stamp_ns, origin_ns)
    if abs(float(np.median(host - stamp))) > 1.0:
        fit = fit_clock(stamp - stamp[0], host)
        log.info("%s clock rate %.9f, latency median %.4f s", label, fit.rate,
                 fit.latency_median_s)  # fmt: skip
        stamp = fit.host_time(stamp - stamp[0])
    return stamp
