"""What synchronising makes of a recording's streams: their clock fits and the gyro's angles.

The streams are read once by :func:`lbds.schemas.recording.streams.read_sensor_streams` (typed
per-stream arrays with device times; images fed to a callback, so a recording never has to be
in memory). :func:`fit_sensor_clocks` fits the FOG's, IMU's and mocap's clocks as lower
envelopes (:mod:`lbds.dataset.clock_fit`), the serial frames' transmission time removed.
:func:`rotation_source` picks the gyro the images are compared with by the one rule of
:func:`lbds.schemas.recording.rotation_source.choose_rotation_source` (the FOG, else the
3DM-GX1, else the only ``sensor_msgs/msg/Imu`` topic, or the one the caller names), and
:func:`angle_track` turns its samples into angles in camera axes on the host timeline. The
times of each gyro's samples come from :func:`gyro_sample_times`, which ``lbds export`` uses too.
"""

import logging
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbds.dataset.clock_fit import ClockFit, fit_clock
from lbds.dataset.gyro_alignment import AngleTrack
from lbds.schemas.arrays import FloatArray
from lbds.schemas.clock import ClockMap
from lbds.schemas.devices import SERIAL_BITS_PER_BYTE
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.rotation_source import (
    RotationSource,
    camera_rotation,
    choose_rotation_source,
)
from lbds.schemas.recording.streams import ImuMessageStream, SensorStreams
from lbds.schemas.topics import CAMERA_INFO

log = logging.getLogger(__name__)


def seconds_since(ns: NDArray[Any], origin_ns: int) -> FloatArray:
    """Host seconds of integer-ns stamps, counted from ``origin_ns``, (N,)."""
    return (np.asarray(ns, dtype=np.int64) - np.int64(origin_ns)).astype(float) / 1e9


def serial_latency_s(baud: float, frame_bytes: float) -> float:
    """The transmission time of one serial frame, s (0 when the baud rate is unknown)."""
    return frame_bytes * SERIAL_BITS_PER_BYTE / baud if baud > 0 else 0.0


def fit_sensor_clocks(
    streams: SensorStreams, origin_ns: int, notes: list[str]
) -> dict[str, ClockFit]:
    """Envelope fits of the FOG, IMU and mocap streams that are present (module docstring)."""
    fits: dict[str, ClockFit] = {}
    fog = streams.fog
    if fog is not None and fog.log_time_ns.size > 1:
        fits["fog"] = fit_clock(
            fog.device_s,
            seconds_since(fog.log_time_ns, origin_ns),
            min_latency_s=serial_latency_s(fog.baud, fog.frame_bytes),
        )
    imu = streams.gx1
    if imu is not None and imu.log_time_ns.size > 1:
        fits["imu"] = fit_clock(
            imu.clock_s,
            seconds_since(imu.log_time_ns, origin_ns),
            min_latency_s=serial_latency_s(imu.baud, imu.reply_bytes),
        )
    mocap = streams.mocap
    if mocap is not None and mocap.log_time_ns.size > 1:
        ticks = mocap.stamp_transmit
        if np.any(ticks <= 0):
            ticks = mocap.stamp_mid_exposure
            notes.append("mocap: no transmit stamps; fitted on mid-exposure stamps")
        fits["mocap"] = fit_clock(
            mocap.device_s(ticks), seconds_since(mocap.log_time_ns[mocap.has_clock], origin_ns)
        )
    return fits


def rotation_source(
    path: str | Path, rec: Recording, gyro_topic: str | None
) -> RotationSource | None:
    """The rotation source of a robot recording, None when it has none (a named timing model) or
    too few frame infos to time against it.

    Raises:
        InputError: ``gyro_topic`` is not a topic of the recording or not a gyro, or several
            ``sensor_msgs/msg/Imu`` topics and no FOG or 3DM-GX1
            (:func:`~lbds.schemas.recording.rotation_source.choose_rotation_source`).
    """
    chosen = choose_rotation_source(rec.topics, topic=gyro_topic, source=str(path))
    info = rec.topics.get(CAMERA_INFO.name)
    if chosen is None or info is None or info.message_count < 2:
        return None
    return chosen


def gyro_sample_times(
    path: str | Path,
    source: RotationSource,
    streams: SensorStreams,
    clocks: dict[str, ClockMap],
    origin_ns: int,
) -> tuple[FloatArray, FloatArray]:
    """The rotation source's samples on the host timeline, as sync and export place them.

    Returns:
        ``t`` (N,) host seconds (unsorted, as read) and the samples (N, 3): the FOG's integrated
        angles, else the IMU's rates, in the gyro's axes. The FOG by its counter and clock map,
        the 3DM-GX1 by its samples' time (half a tick after their stamps:
        :attr:`~lbds.schemas.recording.streams.Gx1Stream.sample_s`) and its timer's clock map, a
        ``sensor_msgs/msg/Imu`` topic by :func:`imu_message_seconds`.
    """
    if source.kind == "fog":
        assert streams.fog is not None
        return clocks["fog"].host_time(streams.fog.device_s), streams.fog.angle_rad
    if source.kind == "gx1":
        assert streams.gx1 is not None
        return clocks["imu"].host_time(streams.gx1.sample_s), streams.gx1.angular_velocity_rad_s
    data = streams.imu_messages[source.topic]
    t = imu_message_seconds(data, origin_ns, label=f"{path}: {source.topic}")
    return t, data.angular_velocity_rad_s


def angle_track(
    path: str | Path,
    source: RotationSource,
    streams: SensorStreams,
    fits: dict[str, ClockFit],
    calibration: dict[str, Any],
    origin_ns: int,
    *,
    bias_window_s: tuple[float, float] | None = None,
) -> AngleTrack:
    """The rotation source's angles in camera axes on the host timeline.

    An IMU's bias is its mean rate over ``bias_window_s`` (the frames' exposure span,
    :func:`lbds.dataset.rotation_bias.frames_window`, as export removes it).

    Raises:
        CalibrationMissing: the calibration has no rotation for its axes.
    """
    rotation = camera_rotation(calibration, source, source=str(path))
    clocks: dict[str, ClockMap] = dict(fits)
    t, samples = gyro_sample_times(path, source, streams, clocks, origin_ns)
    if source.kind == "fog":
        return AngleTrack.from_fog(t, samples, rotation)
    return AngleTrack.from_rates(t, samples, rotation, bias_window_s=bias_window_s)


def imu_message_seconds(stream: ImuMessageStream, origin_ns: int, *, label: str) -> FloatArray:
    """The host seconds of a ``sensor_msgs/msg/Imu`` topic's samples, (N,).

    A ROS driver stamps each sample (``header.stamp``) on the host's clock: the stamps are taken
    as they are when within a second of the receive stamps, else (a device clock) mapped by their
    lower envelope against the receive stamps. Without stamps the publish time stands in for
    them. ``lbds sync``, ``lbds export`` and ``lbds calibrate`` place a generic IMU by this rule.

    Args:
        stream: the topic's samples.
        origin_ns: host ns of the timeline's 0.
        label: names the topic in the log.
    """
    stamp_ns = stream.stamp_ns
    if not np.all(stamp_ns > 0):  # no sensor stamps: the publish time stands in for them
        stamp_ns = stream.publish_time_ns
    host = seconds_since(stream.log_time_ns, origin_ns)
    stamp = seconds_since(stamp_ns, origin_ns)
    if abs(float(np.median(host - stamp))) > 1.0:
        fit = fit_clock(stamp - stamp[0], host)
        log.info("%s clock rate %.9f, latency median %.4f s", label, fit.rate,
                 fit.latency_median_s)  # fmt: skip
        stamp = fit.host_time(stamp - stamp[0])
    return stamp
