"""The one reader of a recording's sensor streams: typed per-stream arrays with device times.

:func:`read_sensor_streams` reads every sensor stream of a recording in one pass (in log-time
order) into one frozen dataclass per stream: the FOG, the 3DM-GX1, every ``sensor_msgs/msg/Imu``
topic, the mocap frames, the camera's frame info and the rail encoder, each with its host receive
stamps and its device times (the device clock's native stamp converted by the device's
description, found by topic: :class:`~lbds.schemas.recording.rig_devices.RigDevices`). Images
are never kept: their frame ids and receive stamps are indexed, and each decoded image is handed
to a callback when one is given, so a recording never has to be in memory. ``lbds sync``,
``lbds export``, ``lbds calibrate`` and the viewer all read through it.

The FOG is modelled by its integrated angles, as it reports them: the rotation between two
samples is the difference of their angles, so no stage differentiates the angles into rates
(noise) to integrate them back (a smoothing of the increments).

The 3DM-GX1 stamps each sample with its timer's last tick (6.5536 ms ticks, a sample every
3 ms): the clock of the ticks is what its receive stamps follow (:attr:`Gx1Stream.clock_s`,
fitted by ``lbds sync``), and a sample was taken on average half a tick after its stamp
(:attr:`Gx1Stream.sample_s`, placed by that clock's map: the times the sync aligns with and the
split's ``motion/imu/t``).
"""

import logging
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbds.schemas.arrays import FloatArray
from lbds.schemas.errors import RecordingError
from lbds.schemas.images import grey, image_array
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.rig_devices import RigDevices
from lbds.schemas.topics import CAMERA_IMAGE, CAMERA_INFO, FOG, IMU, META_RIG, MOCAP_FRAME, RAIL

log = logging.getLogger(__name__)

IntArray = NDArray[np.int64]
#: The ROS 2 message type of a generic IMU topic.
IMU_MESSAGE_TYPE = "sensor_msgs/msg/Imu"


@dataclass(frozen=True)
class FogStream:
    """``/fog``: the FOG's integrated angles.

    Attributes:
        log_time_ns: (N,) host receive stamps.
        counter: (N,) unwrapped sample counter.
        angle_rad: (N, 3) integrated angles about the FOG's axes, rad.
        rate_hz: its output rate (its description's).
        baud, frame_bytes: its serial line (the frames' transmission time), 0 when unknown.
    """

    log_time_ns: IntArray
    counter: IntArray
    angle_rad: FloatArray
    rate_hz: float
    baud: float = 0.0
    frame_bytes: float = 0.0

    @property
    def device_s(self) -> FloatArray:
        """(N,) device seconds: ``counter / rate_hz``."""
        return self.counter.astype(np.float64) / self.rate_hz


@dataclass(frozen=True)
class Gx1Stream:
    """``/imu/raw``: the 3DM-GX1's samples (module docstring for its two device times).

    Attributes:
        log_time_ns: (N,) host receive stamps.
        timer_ticks: (N,) unwrapped timer ticks of each sample's stamp.
        angular_velocity_rad_s: (N, 3) rates about its axes.
        acceleration_g: (N, 3); magnetic_field_gauss: (N, 3).
        gyro_counts: (N, 3) raw gyro counts.
        tick_s: its timer's tick, s.
        baud, reply_bytes: its serial line (0 baud: unknown).
        gain_scales: read from its EEPROM (None: not read).
    """

    log_time_ns: IntArray
    timer_ticks: IntArray
    angular_velocity_rad_s: FloatArray
    acceleration_g: FloatArray
    magnetic_field_gauss: FloatArray
    gyro_counts: FloatArray
    tick_s: float
    baud: float = 0.0
    reply_bytes: float = 0.0
    gain_scales: Mapping[str, float] | None = None

    @property
    def clock_s(self) -> FloatArray:
        """(N,) the timer's device seconds at each stamp: what its clock map is fitted on."""
        return self.timer_ticks.astype(np.float64) * self.tick_s

    @property
    def sample_s(self) -> FloatArray:
        """(N,) device seconds of each sample: half a tick after its stamp."""
        return (self.timer_ticks.astype(np.float64) + 0.5) * self.tick_s


@dataclass(frozen=True)
class ImuMessageStream:
    """A ``sensor_msgs/msg/Imu`` topic.

    Attributes:
        topic: its topic.
        log_time_ns, publish_time_ns: (N,) its MCAP stamps.
        stamp_ns: (N,) ``header.stamp`` (0 where a message has none).
        angular_velocity_rad_s: (N, 3); linear_acceleration_m_s2: (N, 3), in its axes.
    """

    topic: str
    log_time_ns: IntArray
    publish_time_ns: IntArray
    stamp_ns: IntArray
    angular_velocity_rad_s: FloatArray
    linear_acceleration_m_s2: FloatArray


@dataclass(frozen=True)
class MocapStream:
    """``/mocap/frame``: one rigid body per frame.

    Attributes:
        log_time_ns: (N,) host receive stamps.
        frame_number: (N,) NatNet frame numbers.
        stamp_transmit, stamp_mid_exposure: (N,) high-resolution clock ticks.
        hires_clock_hz: (N,) that clock's frequency (0: unknown).
        position_m: (N, 3), orientation_xyzw: (N, 4) of the body (NaN where absent).
        tracking_valid: (N,) tracked in that frame.
    """

    log_time_ns: IntArray
    frame_number: IntArray
    stamp_transmit: FloatArray
    stamp_mid_exposure: FloatArray
    hires_clock_hz: FloatArray
    position_m: FloatArray
    orientation_xyzw: FloatArray
    tracking_valid: NDArray[np.bool_]

    @property
    def has_clock(self) -> NDArray[np.bool_]:
        """(N,) frames with a known clock frequency."""
        return self.hires_clock_hz > 0

    def device_s(self, stamps: FloatArray) -> FloatArray:
        """Device seconds of clock ticks, (M,) for the frames of :attr:`has_clock`."""
        ok = self.has_clock
        return np.asarray(stamps, dtype=np.float64)[ok] / self.hires_clock_hz[ok]


@dataclass(frozen=True)
class CameraInfoStream:
    """``/camera/frame_info``.

    Attributes:
        log_time_ns: (N,) host receive stamps.
        frame_id: (N,) the camera's frame counter.
        device_timestamp: (N,) its timestamp ticks; tick_hz: (N,) their rate.
        exposure_s: (N,) each frame's exposure; frame_rate_hz: (N,) its configured rate.
    """

    log_time_ns: IntArray
    frame_id: IntArray
    device_timestamp: IntArray
    tick_hz: FloatArray
    exposure_s: FloatArray
    frame_rate_hz: FloatArray

    @property
    def device_s(self) -> FloatArray:
        """(N,) device seconds: ``device_timestamp / tick_hz``."""
        return self.device_timestamp.astype(np.float64) / self.tick_hz


@dataclass(frozen=True)
class RailStream:
    """``/rail/encoder``.

    Attributes:
        log_time_ns: (N,) host receive stamps.
        sample_index: (N,) the controller's sample counter.
        position_m, velocity_setpoint_m_s: (N,).
        trigger_count: (N,) camera triggers so far.
        rate_hz: the controller's rate (its description's; 0: unknown).
    """

    log_time_ns: IntArray
    sample_index: IntArray
    position_m: FloatArray
    velocity_setpoint_m_s: FloatArray
    trigger_count: IntArray
    rate_hz: float

    @property
    def device_s(self) -> FloatArray:
        """(N,) device seconds: ``sample_index / rate_hz``.

        Raises:
            RecordingError: the rate is unknown.
        """
        if self.rate_hz <= 0:
            raise RecordingError(
                f"{RAIL.name}: the rail controller's rate_hz is not in its device description"
            )
        return self.sample_index.astype(np.float64) / self.rate_hz


@dataclass(frozen=True)
class ImageIndex:
    """The camera images: (M,) ``log_time_ns`` and ``frame_id`` (their MCAP sequence)."""

    log_time_ns: IntArray
    frame_id: IntArray


@dataclass(frozen=True)
class SensorStreams:
    """Every sensor stream of a recording (None: not recorded).

    Attributes:
        devices: the recording's device descriptions, by topic.
        imu_messages: each ``sensor_msgs/msg/Imu`` topic read, by topic.
    """

    devices: RigDevices
    fog: FogStream | None = None
    gx1: Gx1Stream | None = None
    imu_messages: Mapping[str, ImuMessageStream] = field(default_factory=dict)
    mocap: MocapStream | None = None
    camera: CameraInfoStream | None = None
    rail: RailStream | None = None
    images: ImageIndex | None = None


#: Fields of lbds's own topics: message attribute, in the order the columns are kept.
_OWN_FIELDS: dict[str, tuple[str, ...]] = {
    FOG.name: ("counter_unwrapped", "angle_rad"),
    IMU.name: (
        "timer_ticks_unwrapped",
        "angular_velocity_rad_s",
        "acceleration_g",
        "magnetic_field_gauss",
        "gyro_counts",
    ),
    CAMERA_INFO.name: (
        "frame_id",
        "device_timestamp",
        "timestamp_tick_hz",
        "exposure_s",
        "frame_rate_hz",
    ),
    RAIL.name: ("sample_index", "position_m", "velocity_setpoint_m_s", "trigger_count"),
}


class _Mocap:
    """Collects one rigid body per mocap frame: ``body`` by name, else the first one seen."""

    def __init__(self, body: str | None) -> None:
        self.body = body
        self.body_id: int | None = None
        self.rows: list[tuple[Any, ...]] = []

    def add(self, log_time_ns: int, message: Any) -> None:
        chosen = None
        for b in message.rigid_bodies:
            if self.body is not None and b.name != self.body:
                continue
            if self.body_id is None:
                self.body_id = int(b.id)
            if int(b.id) == self.body_id:
                chosen = b
                break
        if chosen is None:
            pose = (np.nan,) * 7
            valid = False
        else:
            p, q = chosen.position, chosen.orientation
            pose = (p.x, p.y, p.z, q.x, q.y, q.z, q.w)
            valid = bool(chosen.tracking_valid)
        self.rows.append((log_time_ns, message.frame_number, message.stamp_transmit,
                          message.stamp_camera_mid_exposure, message.hires_clock_hz, *pose,
                          valid))  # fmt: skip

    def stream(self) -> MocapStream:
        table = np.asarray(self.rows, dtype=np.float64).reshape(-1, 13)
        return MocapStream(
            log_time_ns=np.asarray([r[0] for r in self.rows], dtype=np.int64),
            frame_number=np.asarray([r[1] for r in self.rows], dtype=np.int64),
            stamp_transmit=table[:, 2],
            stamp_mid_exposure=table[:, 3],
            hires_clock_hz=table[:, 4],
            position_m=table[:, 5:8],
            orientation_xyzw=table[:, 8:12],
            tracking_valid=table[:, 12].astype(bool),
        )


def _vectors(values: list[Any]) -> FloatArray:
    return np.asarray(values, dtype=np.float64).reshape(-1, 3)


def imu_message_topics(recording: Recording) -> list[str]:
    """The recording's ``sensor_msgs/msg/Imu`` topics, in summary order."""
    return [name for name, t in recording.topics.items() if t.type_name == IMU_MESSAGE_TYPE]


def read_sensor_streams(
    recording: Recording,
    *,
    on_image: Callable[[NDArray[np.uint8], int], None] | None = None,
    imu_topics: Iterable[str] | None = None,
    body: str | None = None,
    grey_images: bool = True,
) -> SensorStreams:
    """Read every sensor stream of a recording once (module docstring).

    Args:
        recording: the open recording.
        on_image: called as ``on_image(image, frame_id)`` with each image (in log-time order)
            and its MCAP sequence (the camera's frame id); None: images are indexed, not decoded.
        imu_topics: the ``sensor_msgs/msg/Imu`` topics to read; None: every one recorded.
        body: the mocap rigid body to take by name; None: the first one seen (by its id).
        grey_images: hand ``on_image`` (H, W) uint8 grey images; False: as recorded.

    Raises:
        RecordingError: a damaged chunk, or an unsound device description.
    """
    devices = RigDevices.from_record(
        recording.metadata().get(META_RIG), source=f"{recording.path}: lbds.rig"
    )
    present = recording.topics
    generic = list(imu_message_topics(recording) if imu_topics is None else imu_topics)
    own = [name for name in _OWN_FIELDS if name in present]
    wanted = own + [t for t in generic if t in present and t not in _OWN_FIELDS]
    if MOCAP_FRAME.name in present:
        wanted.append(MOCAP_FRAME.name)
    images = on_image is not None and CAMERA_IMAGE.name in present
    if images:
        wanted.append(CAMERA_IMAGE.name)
    columns: dict[str, list[list[Any]]] = {name: [] for name in wanted}
    mocap = _Mocap(body)
    image_rows: list[tuple[int, int]] = []
    for item in recording.messages(wanted):
        topic, m = item.topic, item.message
        if topic == CAMERA_IMAGE.name:
            assert on_image is not None
            image_rows.append((item.log_time_ns, item.sequence))
            picture = image_array(m)
            on_image(grey(picture) if grey_images else picture, int(item.sequence))
        elif topic == MOCAP_FRAME.name:
            mocap.add(item.log_time_ns, m)
        elif topic in _OWN_FIELDS:
            columns[topic].append([item.log_time_ns, *(getattr(m, k) for k in _OWN_FIELDS[topic])])
        else:
            w, a, s = m.angular_velocity, m.linear_acceleration, m.header.stamp
            columns[topic].append([item.log_time_ns, item.publish_time_ns,
                                   int(s.sec) * 1_000_000_000 + int(s.nanosec),
                                   (w.x, w.y, w.z), (a.x, a.y, a.z)])  # fmt: skip
    if CAMERA_IMAGE.name in present and not images:
        image_rows = [(s.log_time_ns, s.sequence) for s in recording.stamps([CAMERA_IMAGE.name])]
    return SensorStreams(
        devices=devices,
        fog=_fog(columns.get(FOG.name), devices),
        gx1=_gx1(columns.get(IMU.name), devices),
        imu_messages={
            t: _imu_message(t, columns[t]) for t in generic if columns.get(t) is not None
        },
        mocap=mocap.stream() if MOCAP_FRAME.name in present else None,
        camera=_camera(columns.get(CAMERA_INFO.name)),
        rail=_rail(columns.get(RAIL.name), devices),
        images=None
        if CAMERA_IMAGE.name not in present
        else ImageIndex(
            np.asarray([r[0] for r in image_rows], dtype=np.int64).reshape(-1),
            np.asarray([r[1] for r in image_rows], dtype=np.int64).reshape(-1),
        ),
    )


def _column(rows: list[list[Any]], i: int, dtype: Any) -> NDArray[Any]:
    return np.asarray([r[i] for r in rows], dtype=dtype)


def _fog(rows: list[list[Any]] | None, devices: RigDevices) -> FogStream | None:
    if rows is None:
        return None
    d = devices.fog
    return FogStream(
        log_time_ns=_column(rows, 0, np.int64),
        counter=_column(rows, 1, np.int64),
        angle_rad=_vectors([r[2] for r in rows]),
        rate_hz=d.rate_hz,
        baud=d.baud,
        frame_bytes=d.frame_bytes,
    )


def _gx1(rows: list[list[Any]] | None, devices: RigDevices) -> Gx1Stream | None:
    if rows is None:
        return None
    d = devices.gx1
    return Gx1Stream(
        log_time_ns=_column(rows, 0, np.int64),
        timer_ticks=_column(rows, 1, np.int64),
        angular_velocity_rad_s=_vectors([r[2] for r in rows]),
        acceleration_g=_vectors([r[3] for r in rows]),
        magnetic_field_gauss=_vectors([r[4] for r in rows]),
        gyro_counts=_vectors([r[5] for r in rows]),
        tick_s=d.timer_tick_s,
        baud=d.baud,
        reply_bytes=d.reply_bytes,
        gain_scales=d.gain_scales,
    )


def _imu_message(topic: str, rows: list[list[Any]]) -> ImuMessageStream:
    return ImuMessageStream(
        topic=topic,
        log_time_ns=_column(rows, 0, np.int64),
        publish_time_ns=_column(rows, 1, np.int64),
        stamp_ns=_column(rows, 2, np.int64),
        angular_velocity_rad_s=_vectors([r[3] for r in rows]),
        linear_acceleration_m_s2=_vectors([r[4] for r in rows]),
    )


def _camera(rows: list[list[Any]] | None) -> CameraInfoStream | None:
    if rows is None:
        return None
    return CameraInfoStream(
        log_time_ns=_column(rows, 0, np.int64),
        frame_id=_column(rows, 1, np.int64),
        device_timestamp=_column(rows, 2, np.int64),
        tick_hz=_column(rows, 3, np.float64),
        exposure_s=_column(rows, 4, np.float64),
        frame_rate_hz=_column(rows, 5, np.float64),
    )


def _rail(rows: list[list[Any]] | None, devices: RigDevices) -> RailStream | None:
    if rows is None:
        return None
    return RailStream(
        log_time_ns=_column(rows, 0, np.int64),
        sample_index=_column(rows, 1, np.int64),
        position_m=_column(rows, 2, np.float64),
        velocity_setpoint_m_s=_column(rows, 3, np.float64),
        trigger_count=_column(rows, 4, np.int64),
        rate_hz=devices.rail.rate_hz,
    )
