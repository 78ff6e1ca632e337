"""A gyro's rates as two arrays, ``t`` (N,) and ``ω`` (N, 3), from a CSV or a recording's topic.

* :func:`read_gyro_csv`: columns ``ts, wx, wy, wz`` (ns and rad/s; more columns allowed, ``#``
  before the header allowed, ``.csv`` or ``.csv.gz``), as EuRoC's and Kalibr's ``imu0.csv``.
* :func:`read_gyro_topic`: one stream of an lbds recording on the rig timeline (host seconds
  from the run's ``time_origin_ns``, each device clock mapped as ``lbds sync`` maps it,
  :func:`lbds.dataset.sync_streams.fit_sensor_clocks`, its samples placed as the sync places
  them, :func:`lbds.dataset.sync_streams.gyro_sample_times`): the FOG (its integrated angles
  differentiated: calibration compares rates), the 3DM-GX1 (``angular_velocity_rad_s`` at its
  samples' times, half a tick after their stamps) or any ``sensor_msgs/msg/Imu`` topic
  (``angular_velocity`` at ``header.stamp``, placed by
  :func:`lbds.dataset.sync_streams.imu_message_seconds`). The topic is chosen by the one rule
  of sync, export and calibrate (:func:`default_gyro_topic`).
"""

import csv
import gzip
import io
import logging
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lbds.dataset.sync_streams import fit_sensor_clocks, gyro_sample_times
from lbds.schemas.arrays import FloatArray
from lbds.schemas.clock import ClockMap
from lbds.schemas.errors import InputError, RecordingError
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.rotation_source import choose_rotation_source
from lbds.schemas.recording.rotation_source import stream_name as rotation_stream_name
from lbds.schemas.recording.streams import (
    IMU_MESSAGE_TYPE,
    CameraInfoStream,
    read_sensor_streams,
)
from lbds.schemas.topics import FOG, IMU, META_RUN

log = logging.getLogger(__name__)

#: The gyro CSV's columns (others may follow or sit between).
GYRO_COLUMNS = ("ts", "wx", "wy", "wz")
#: The ROS 2 message type whose ``angular_velocity`` any other topic may give.
IMU_MSG = IMU_MESSAGE_TYPE


@dataclass(frozen=True)
class GyroSeries:
    """A gyro's samples.

    Attributes:
        t_s: (N,) sample times, seconds (from ``origin_ns``), strictly increasing.
        omega: (N, 3) rates about the gyro's axes, rad/s.
        origin_ns: the instant of ``t_s = 0``, ns, on the gyro's (CSV) or the rig's timeline.
        stream: the calibration record's name of the gyro: ``fog``, ``imu`` or a sanitised topic.
        source: what it was read from, for messages.
    """

    t_s: FloatArray
    omega: FloatArray
    origin_ns: int
    stream: str
    source: str


def _sorted(t_ns: Any, omega: FloatArray, source: str) -> tuple[Any, FloatArray]:
    order = np.argsort(t_ns, kind="stable")
    t_sorted, w = t_ns[order], omega[order]
    keep = np.concatenate([[True], np.diff(t_sorted) > 0])
    if np.count_nonzero(~keep):
        log.warning("%s: %d gyro samples repeat a time stamp; dropped", source, int((~keep).sum()))
    return t_sorted[keep], w[keep]


def read_gyro_csv(path: Path, *, origin_ns: int | None = None, stream: str = "imu") -> GyroSeries:
    """Read a gyro CSV (module docstring).

    Args:
        path: the file.
        origin_ns: ``t_s = (ts − origin_ns) / 1e9``; None: the first sample's ``ts``.
        stream: the record's name for the gyro (``R_camera_<stream>``).

    Raises:
        InputError: naming the file and what is wrong (unreadable, a missing column, a row that is
            not numeric, fewer than two samples, a rate that is not finite).
    """
    try:
        raw = path.read_bytes()
        text = gzip.decompress(raw).decode() if raw[:2] == b"\x1f\x8b" else raw.decode()
    except (OSError, EOFError, gzip.BadGzipFile, UnicodeDecodeError) as err:
        raise InputError(f"{path}: cannot read the gyro CSV ({err})") from err
    rows = csv.reader(io.StringIO(text))
    header = [name.strip().lstrip("#").strip().lower() for name in next(rows, [])]
    # EuRoC spells them "timestamp [ns]", "w_RS_S_x [rad s^-1]": keep the first word's tail.
    aliases = {_alias(name): i for i, name in enumerate(header)}
    missing = [name for name in GYRO_COLUMNS if name not in aliases]
    if missing:
        raise InputError(
            f"{path}: not a gyro CSV (no column {', '.join(missing)} in the header "
            f"{','.join(header)[:80]!r}); expected ts,wx,wy,wz in ns and rad/s"
        )
    index = [aliases[name] for name in GYRO_COLUMNS]
    stamps: list[int] = []
    values: list[list[float]] = []
    for line, row in enumerate(rows, start=2):
        if not row or row[0].lstrip().startswith("#"):
            continue
        try:
            stamp = int(row[index[0]])
            values.append([float(row[i]) for i in index[1:]])
        except (ValueError, IndexError) as err:
            raise InputError(f"{path}: line {line} of the gyro CSV is not numeric ({err})") from err
        if not 0 <= stamp < 2**63:
            raise InputError(
                f"{path}: line {line} of the gyro CSV: time stamp {stamp} is not a time in ns "
                "(0 to 2^63 - 1)"
            )
        stamps.append(stamp)
    if len(stamps) < 2:
        raise InputError(f"{path}: the gyro CSV has {len(stamps)} sample(s), at least 2 needed")
    omega = np.asarray(values, dtype=np.float64)
    if not np.all(np.isfinite(omega)):
        raise InputError(f"{path}: the gyro CSV holds a rate that is NaN or infinite")
    t_ns, omega = _sorted(np.asarray(stamps, dtype=np.int64), omega, str(path))
    origin = int(t_ns[0]) if origin_ns is None else int(origin_ns)
    t_s = (t_ns - np.int64(origin)).astype(np.float64) / 1e9
    return GyroSeries(t_s, omega, origin, stream, str(path))


def _alias(name: str) -> str:
    """``ts`` for ``ts``/``timestamp [ns]``/``t``, ``wx`` for ``wx``/``w_RS_S_x [rad s^-1]``."""
    word = name.split("[")[0].strip()
    if word in ("ts", "t", "timestamp", "time", "t_ns", "timestamp_ns"):
        return "ts"
    match = re.fullmatch(r"(?:w|omega|gyro|w_rs_s)_?([xyz])", word)
    return f"w{match.group(1)}" if match else word


def sanitise(topic: str) -> str:
    """A topic's name as a calibration key's tail: ``/vectornav/imu`` → ``vectornav_imu``."""
    return re.sub(r"[^0-9a-zA-Z]+", "_", topic).strip("_").lower() or "gyro"


def stream_name(topic: str) -> str:
    """``fog`` for the FOG, ``imu`` for the 3DM-GX1, else the topic as ``lbds sync`` and
    ``lbds export`` name it (:func:`lbds.schemas.recording.rotation_source.stream_name`)."""
    return rotation_stream_name(topic)


def default_gyro_topic(recording: Recording) -> str:
    """The rotation source by the one rule of sync, export and calibrate: the FOG if present,
    else the 3DM-GX1, else the only ``sensor_msgs/msg/Imu`` topic
    (:func:`~lbds.schemas.recording.rotation_source.choose_rotation_source`).

    Raises:
        RecordingError: no gyro topic. InputError: several Imu topics to choose from.
    """
    chosen = choose_rotation_source(recording.topics, source=str(recording.path))
    if chosen is None:
        raise RecordingError(
            f"{recording.path}: no gyro topic ({FOG.name}, {IMU.name} or any {IMU_MSG}); "
            "record a gyro, or name a gyro topic",
            remedy="gyro_topic",
        )
    return chosen.topic


def read_gyro_topic(recording: Recording, topic: str) -> GyroSeries:
    """One gyro stream of a recording on the rig timeline (module docstring), its samples placed
    as ``lbds sync`` places them (:func:`lbds.dataset.sync_streams.gyro_sample_times`).

    Raises:
        InputError: the topic is missing, of another type, or has fewer than two samples.
    """
    return read_gyro_and_frames(recording, topic)[0]


def read_gyro_and_frames(
    recording: Recording, topic: str
) -> tuple[GyroSeries, CameraInfoStream | None]:
    """:func:`read_gyro_topic` and the camera's frame info, read in the same one pass.

    Raises:
        InputError: the topic is missing, of another type, or has fewer than two samples.
    """
    label = f"{recording.path}:{topic}"
    source = choose_rotation_source(recording.topics, topic=topic, source=str(recording.path))
    assert source is not None
    meta = recording.metadata()
    origin = int(meta.get(META_RUN, {}).get("time_origin_ns", recording.start_ns))
    streams = read_sensor_streams(recording, imu_topics=[topic] if source.generic else [])
    clocks: dict[str, ClockMap] = dict(fit_sensor_clocks(streams, origin, []))
    t_host, samples = gyro_sample_times(recording.path, source, streams, clocks, origin)
    if source.kind == "fog":  # the rates of the FOG's integrated angles
        order = np.argsort(t_host, kind="stable")
        t_host, angles = t_host[order], samples[order]
        keep = np.concatenate([[True], np.diff(t_host) > 0])
        t_host, angles = t_host[keep], angles[keep]
        omega = np.gradient(angles, t_host, axis=0)
        return GyroSeries(t_host, omega, origin, source.stream, label), streams.camera
    t_host, omega = _sorted(t_host, samples, label)
    return GyroSeries(t_host, omega, origin, source.stream, label), streams.camera
