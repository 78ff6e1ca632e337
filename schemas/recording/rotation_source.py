"""The one rule that chooses a recording's rotation source, for sync, export and calibrate.

The FOG when it is recorded, else the 3DM-GX1, else the recording's only ``sensor_msgs/msg/Imu``
topic; a recording with several such topics and no FOG or GX1 is refused with one line listing
them (the caller names one: ``topic``). Its rates (or the FOG's angles) turn into camera axes by
the calibration's ``R_camera_<stream>`` (:func:`camera_rotation`); a missing rotation is refused
alike by every stage.
"""

import re
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from lbds.schemas.arrays import FloatArray
from lbds.schemas.errors import CalibrationMissing, InputError
from lbds.schemas.recording.reader import TopicSummary
from lbds.schemas.recording.streams import IMU_MESSAGE_TYPE
from lbds.schemas.topics import FOG, IMU


def stream_name(topic: str) -> str:
    """A gyro topic's name in the calibration (``R_camera_<name>``) and the split's motion:
    ``fog``, ``imu`` (the 3DM-GX1), else the topic with every run of other characters than
    letters and digits as ``_`` (``/imu/data`` → ``imu_data``)."""
    if topic == FOG.name:
        return "fog"
    if topic == IMU.name:
        return "imu"
    return re.sub(r"[^0-9A-Za-z]+", "_", topic).strip("_") or "gyro"


@dataclass(frozen=True)
class RotationSource:
    """The gyro whose rotation a stage uses.

    Attributes:
        topic: its topic.
        kind: ``fog``, ``gx1`` or ``imu_message`` (a ``sensor_msgs/msg/Imu`` topic).
        label: for messages (``FOG``, ``IMU``, the topic).
        stream: :func:`stream_name` of the topic.
    """

    topic: str
    kind: str
    label: str
    stream: str

    @property
    def rotation_key(self) -> str:
        """The calibration field of its axes: ``R_camera_<stream>``."""
        return f"R_camera_{self.stream}"

    @property
    def generic(self) -> bool:
        """A ``sensor_msgs/msg/Imu`` topic (not one of lbds's own)."""
        return self.kind == "imu_message"

    @property
    def rotation_keys(self) -> tuple[str, ...]:
        """The calibration fields that may hold its rotation, in order: a generic IMU topic's
        own, else the 3DM-GX1's ``R_camera_imu`` (an IMU is an IMU to a rig file)."""
        return (self.rotation_key, "R_camera_imu") if self.generic else (self.rotation_key,)

    def to_json(self) -> dict[str, str]:
        return {"topic": self.topic, "kind": self.kind}


FOG_SOURCE = RotationSource(FOG.name, "fog", "FOG", "fog")
GX1_SOURCE = RotationSource(IMU.name, "gx1", "IMU", "imu")


def source_of_topic(topic: str) -> RotationSource:
    """The rotation source of a topic known to be a gyro (its kind from its name)."""
    if topic == FOG.name:
        return FOG_SOURCE
    if topic == IMU.name:
        return GX1_SOURCE
    return RotationSource(topic, "imu_message", topic, stream_name(topic))


def choose_rotation_source(
    topics: Mapping[str, TopicSummary], *, topic: str | None = None, source: str = "recording"
) -> RotationSource | None:
    """The rotation source of a recording (module docstring); None when it has no gyro.

    Args:
        topics: the recording's topics (:attr:`Recording.topics`).
        topic: the gyro the caller named; None: the rule's choice.
        source: the recording, for messages.

    Raises:
        InputError: ``topic`` is not a topic of the recording, not a gyro, or has fewer than
            two messages; or there are several ``sensor_msgs/msg/Imu`` topics to choose from
            (naming them; :attr:`~lbds.schemas.errors.LbdsError.missing` is ``"gyro"``).
    """
    counts = {name: t.message_count for name, t in topics.items()}
    if topic is not None:
        if topic not in topics:
            raise InputError(
                f"{topic}: no such topic in {source}; it has {', '.join(topics)}",
                parameter="gyro_topic",
            )
        if topic not in (FOG.name, IMU.name) and topics[topic].type_name != IMU_MESSAGE_TYPE:
            raise InputError(
                f"{topic}: is a {topics[topic].type_name}, not a gyro; give {FOG.name}, "
                f"{IMU.name} or a {IMU_MESSAGE_TYPE} topic",
                parameter="gyro_topic",
            )
        if counts.get(topic, 0) < 2:
            raise InputError(
                f"{topic}: has {counts.get(topic, 0)} message(s) in {source}; at least two "
                "are needed",
                parameter="gyro_topic",
            )
        return source_of_topic(topic)
    for own in (FOG.name, IMU.name):
        if counts.get(own, 0) >= 2:
            return source_of_topic(own)
    imus = [n for n, t in topics.items() if t.type_name == IMU_MESSAGE_TYPE and counts[n] >= 2]
    if len(imus) == 1:
        return source_of_topic(imus[0])
    if imus:
        raise InputError(
            f"{source}: no FOG or 3DM-GX1 and several {IMU_MESSAGE_TYPE} topics "
            f"({', '.join(imus)}); name the one to use",
            remedy="gyro_topic",
        )
    return None


def camera_rotation(
    calibration: Mapping[str, Any], gyro: RotationSource, *, source: str = "recording"
) -> FloatArray:
    """(3, 3) the rotation from the gyro's axes into the camera's (:attr:`RotationSource.
    rotation_keys`).

    Raises:
        CalibrationMissing: the calibration has none of them.
    """
    for key in gyro.rotation_keys:
        if key in calibration:
            return np.asarray(calibration[key], dtype=np.float64)
    raise CalibrationMissing(
        f"{source}: the calibration has no {' or '.join(gyro.rotation_keys)}, without which "
        f"the {gyro.label}'s rotation is not known in camera axes; add it to the calibration"
    )
