"""ROS 1 bags and ROS 2 bags (sqlite3 or MCAP storage) as an import source, through rosbags.

:class:`BagSource` opens the bag with :class:`rosbags.highlevel.AnyReader` (its index only), picks
the image, IMU, pose and camera-info topics (:mod:`lbds.dataset.importers.topics`) and then
streams their messages in record-time order, deserialising one at a time. A bag without message
definitions (ROS 2 before Iron) is read with the ROS 2 Humble type store.

Times: a message's header stamp is its device time; the bag's record time (when the recorder
received it) its host receive time. The first ``CameraInfo`` message gives the camera's
calibration fields (:func:`lbds.dataset.importers.codecs.camera_info_calibration`).
"""

import logging
import re
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Self

from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.typesys import Stores, get_typestore

from lbds.dataset.importers.codecs import (
    camera_info_calibration,
    image_pixels,
    imu_sample,
    pose_sample,
    stamp_ns,
)
from lbds.dataset.importers.output import DEFAULT_BODY
from lbds.dataset.importers.sources import CAMERA_INFO, IMAGE, IMU, POSE, Event, TopicChoice
from lbds.dataset.importers.topics import choose
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

#: Errors rosbags raises on a file that is not a readable bag.
_BAG_ERRORS: tuple[type[Exception], ...] = (AnyReaderError, OSError, ValueError, KeyError)
#: Topic-name parts that name the message, not the body (``/vicon/robot/pose`` → ``robot``).
_NOT_BODY = {"pose", "poses", "odom", "odometry", "transform", "tf", "state", "ground_truth"}


def bag_kind(path: Path) -> str | None:
    """``ros1`` for a ``.bag`` file, ``ros2`` for a folder with ``metadata.yaml`` or a bare
    ``.mcap`` file (ROS 2 profile), else None."""
    if path.is_file() and path.suffix == ".bag":
        return "ros1"
    if path.is_dir() and (path / "metadata.yaml").is_file():
        return "ros2"
    if path.is_file() and path.suffix == ".mcap":
        return "ros2"
    return None


def body_name(topic: str) -> str:
    """The rigid body a pose topic names: its last part that is not a message word."""
    parts = [p for p in topic.strip("/").split("/") if p and p.lower() not in _NOT_BODY]
    name = re.sub(r"[^A-Za-z0-9_]", "_", parts[-1]) if parts else ""
    return name or DEFAULT_BODY


class BagSource:
    """An opened bag (module docstring); see :class:`lbds.dataset.importers.sources.Source`.

    Args:
        path: the ``.bag`` file or the ROS 2 bag folder.
        choice: the topics the user named.

    Raises:
        InputError: not a readable bag, or no image topic.
        ConfigError: a named topic is missing or of another type, or a role has several
            candidates and none was named.
    """

    def __init__(self, path: Path, choice: TopicChoice) -> None:
        self.path = path
        self.kind = bag_kind(path) or "ros2"
        self.calibration: dict[str, Any] = {}
        self.calibration_problem: InputError | None = None
        self.notes: list[str] = []
        self.frame_rate_hz = 0.0
        try:
            self._reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            self._reader.open()
        except _BAG_ERRORS as err:
            raise InputError(f"{path}: not a readable ROS bag ({err})") from err
        try:
            available = {
                name: info.msgtype
                for name, info in self._reader.topics.items()
                if info.msgtype is not None
            }
            source = str(path)
            chosen = {
                "image": choose(source, available, IMAGE, choice.image),
                "imu": choose(source, available, IMU, choice.imu),
                "pose": choose(source, available, POSE, choice.pose),
                "camera_info": choose(source, available, CAMERA_INFO, choice.camera_info),
            }
        except BaseException:
            self._reader.close()
            raise
        self.topics = {role: topic for role, topic in chosen.items() if topic is not None}
        self.types = {topic: available[topic] for topic in self.topics.values()}
        self.body = body_name(self.topics["pose"]) if "pose" in self.topics else DEFAULT_BODY
        self._connections = [c for c in self._reader.connections if c.topic in self.types]
        self.total = sum(c.msgcount for c in self._connections)
        self.time_origin_ns = int(self._reader.start_time) if self._reader.message_count else 0
        log.info("%s: importing %s", path, self.topics)

    def events(self) -> Iterator[Event]:
        """Every sample of the chosen topics, in record-time order (module docstring).

        Raises:
            InputError: a message that does not decode, or an image lbds cannot convert.
        """
        role_of = {topic: role for role, topic in self.topics.items()}
        for connection, log_time_ns, raw in self._reader.messages(connections=self._connections):
            topic = connection.topic
            role = role_of[topic]
            try:
                message: Any = self._reader.deserialize(raw, connection.msgtype)
                if role == "camera_info":
                    if not self.calibration:
                        self._camera_info(message, topic)
                    continue
                stamp = stamp_ns(message.header)
                if role == "image":
                    pixels = image_pixels(message, self.types[topic])
                    yield Event("image", int(log_time_ns), stamp, topic, pixels)
                elif role == "imu":
                    yield Event("imu", int(log_time_ns), stamp, topic, imu_sample(message))
                else:
                    pose = pose_sample(message, self.types[topic])
                    yield Event("pose", int(log_time_ns), stamp, topic, pose)
            except InputError as err:  # still ends with its remedy (a calibration file, say)
                raise InputError(f"{self.path}: {topic}: {err}", remedy=err.remedy) from err
            except AnyReaderError as err:
                raise InputError(
                    f"{self.path}: {topic}: a message does not decode ({err})"
                ) from err

    def _camera_info(self, message: Any, topic: str) -> None:
        """The calibration of the first usable ``CameraInfo``; an unusable one is kept as
        :attr:`calibration_problem` (a calibration file's camera fields may take its place)."""
        try:
            self.calibration = camera_info_calibration(message)
            self.calibration_problem = None
        except InputError as err:
            if err.remedy != "calibration":
                raise
            if self.calibration_problem is None:
                self.calibration_problem = InputError(
                    f"{self.path}: {topic}: {err}", remedy=err.remedy
                )

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._reader.close()
