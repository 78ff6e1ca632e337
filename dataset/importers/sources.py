"""What every import source offers the shared import loop (:mod:`lbds.dataset.importers.run`).

A source is opened as a context manager (its streams are chosen on opening), then
:meth:`Source.events` yields its samples one at a time in receive-time order, so no source is
ever in memory whole.
"""

from collections.abc import Iterator
from dataclasses import dataclass
from types import TracebackType
from typing import Any, Literal, Protocol, Self

from lbds.dataset.importers.codecs import ImuSample, Pixels, PoseSample
from lbds.dataset.importers.topics import Role
from lbds.schemas.errors import InputError

IMAGE = Role("image", "image", ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"), True)
IMU = Role("IMU", "imu", ("sensor_msgs/msg/Imu",))
POSE = Role(
    "pose",
    "pose",
    (
        "geometry_msgs/msg/PoseStamped",
        "geometry_msgs/msg/TransformStamped",
        "nav_msgs/msg/Odometry",
    ),
)
CAMERA_INFO = Role("camera info", "camera_info", ("sensor_msgs/msg/CameraInfo",))


@dataclass(frozen=True)
class TopicChoice:
    """The streams the user named (None: found automatically)."""

    image: str | None = None
    imu: str | None = None
    pose: str | None = None
    camera_info: str | None = None


@dataclass(frozen=True)
class OrientationSample:
    """A camera's own orientation record of one frame (a GoPro's ``CORI`` or ``IORI``).

    Attributes:
        stamp_ns: the frame's stamp, integer ns.
        which: ``camera`` (the body's orientation since the clip began) or ``image`` (the
            image's rotation relative to the body: the in-camera stabilisation).
        wxyz: (4,) the unit quaternion, w first.
    """

    stamp_ns: int
    which: Literal["camera", "image"]
    wxyz: tuple[float, float, float, float]


@dataclass(frozen=True)
class Event:
    """One sample of a source.

    Attributes:
        kind: ``image``, ``imu``, ``pose`` or ``orientation``.
        log_time_ns: its receive time (a bag's record time), integer ns.
        stamp_ns: its own stamp (header), integer ns.
        topic: the source stream it came from.
        sample: the decoded sample.
        exposure_s: a frame's exposure as the source states it (None: the source states none).
    """

    kind: Literal["image", "imu", "pose", "orientation"]
    log_time_ns: int
    stamp_ns: int
    topic: str
    sample: Pixels | ImuSample | PoseSample | OrientationSample
    exposure_s: float | None = None


class Source(Protocol):
    """An opened import source (module docstring)."""

    kind: str
    #: role → the chosen source stream (topic or folder).
    topics: dict[str, str]
    #: The calibration record the source itself holds (CameraInfo, sensor.yaml), maybe empty;
    #: complete only once :meth:`events` is exhausted.
    calibration: dict[str, Any]
    #: Why the source's own camera calibration is unusable (a zero ``CameraInfo``, a lens lbds
    #: has none for), None when it is usable or absent: raised unless a calibration file's
    #: camera fields take its place; complete only once :meth:`events` is exhausted.
    calibration_problem: InputError | None
    frame_rate_hz: float
    body: str
    time_origin_ns: int
    #: Samples :meth:`events` will yield (for progress; a video's frame count is the
    #: container's estimate).
    total: int
    #: What the user should know about the source (rows left out, ...); complete once
    #: :meth:`events` is exhausted.
    notes: list[str]

    def events(self) -> Iterator[Event]: ...

    def __enter__(self) -> Self: ...

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None: ...
