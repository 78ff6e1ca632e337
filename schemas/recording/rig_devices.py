"""The devices of a recording's ``lbds.rig`` record, as one typed description per kind.

The recorder stores what each backend's ``describe()`` returns under the device's rig-file name
(``devices: {<name>: {...}}``), and the virtual rig writes the same descriptions. The name is the
rig owner's choice (a FOG may be called ``gyro``), so no stage looks a device up by it: a device
is found by the topic it records (:meth:`RigDevices.for_topic`), which its description states
(``topics``), or, in a recording written before descriptions said so, which its backend (or, for
the virtual rig's ``simulated`` backend, its model) implies.

Each description is a frozen dataclass with ``to_json``/``from_json``: the keys ``describe()``
writes, the virtual rig writes and every reader reads are these classes' fields (other keys a
backend reports are kept in ``extra`` and written back unchanged). ``from_json`` validates the
fields the pipeline computes with (rates, ticks, baud) and accepts the one older spelling,
``frame_spec`` for the FOG's ``spec``.
"""

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Any, ClassVar, Self, TypeVar

from lbds.schemas.devices import FOG_RATE_HZ, GX1_RAW_REPLY_BYTES, GX1_TICK_S
from lbds.schemas.errors import RecordingError
from lbds.schemas.topics import CAMERA_IMAGE, CAMERA_INFO, FOG, IMU, MOCAP_FRAME, RAIL

log = logging.getLogger(__name__)

#: The FOG frame format a description without one has (the thesis's unit).
DEFAULT_FOG_SPEC = "fog_vg941_3md"


def _number(value: Any, *, key: str, source: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise RecordingError(f"{source}: device field {key} is {value!r}, not a finite number")
    if positive and value <= 0:
        raise RecordingError(f"{source}: device field {key} is {value!r}, not > 0")
    if value < 0:
        raise RecordingError(f"{source}: device field {key} is {value!r}, negative")
    return float(value)


@dataclass(frozen=True)
class DeviceDescription:
    """What every device's description holds.

    Attributes:
        backend: the backend that recorded it (``fog_vg941``, ``gx1``, ``natnet``, ``aravis``,
            ``simulated`` …).
        model: the device's model, as the backend reports it.
        topics: the topics it records.
        extra: every other key the backend reported, unchanged.
    """

    #: The kind's topics, when a description does not state them.
    TOPICS: ClassVar[tuple[str, ...]] = ()
    #: Its numeric fields: name → (default, must be > 0).
    NUMBERS: ClassVar[dict[str, tuple[float, bool]]] = {}

    backend: str = ""
    model: str = ""
    topics: tuple[str, ...] = ()
    extra: Mapping[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        """The description as the ``lbds.rig`` record stores it."""
        out: dict[str, Any] = {"backend": self.backend, "model": self.model}
        for f in fields(self):
            if f.name not in ("backend", "model", "topics", "extra"):
                out[f.name] = getattr(self, f.name)
        out["topics"] = list(self.topics or self.TOPICS)
        return {**out, **dict(self.extra)}

    @classmethod
    def from_json(cls, record: Mapping[str, Any], *, source: str = "lbds.rig") -> Self:
        """Read and validate one device's description.

        Raises:
            RecordingError: a field the pipeline uses is not a finite number in its range.
        """
        if not isinstance(record, Mapping):
            raise RecordingError(f"{source}: a device description is a mapping, not {record!r}")
        values = dict(record)
        if "frame_spec" in values and "spec" not in values:  # written by lbds before 2026-12-25
            values["spec"] = values.pop("frame_spec")
        own = {f.name for f in fields(cls)} - {"extra"}
        kwargs: dict[str, Any] = {
            "backend": str(values.get("backend", "")),
            "model": str(values.get("model", "")),
            "topics": tuple(str(t) for t in values.get("topics", cls.TOPICS) or cls.TOPICS),
        }
        for name, (default, positive) in cls.NUMBERS.items():
            value = values.get(name)
            kwargs[name] = (
                default
                if value is None
                else _number(value, key=name, source=source, positive=positive)
            )
        for name in own - set(kwargs):
            if name in values:
                kwargs[name] = values[name]
        kwargs["extra"] = {k: v for k, v in values.items() if k not in own}
        described = cls(**kwargs)
        described.check(source)
        return described

    def check(self, source: str) -> None:
        """Checks beyond the numbers' (none by default)."""


@dataclass(frozen=True)
class FogDescription(DeviceDescription):
    """A fibre-optic gyro (``FogDevice.describe()``, the virtual rig's FOG).

    Attributes:
        port: its serial port.
        baud: the line's baud rate (0: unknown; its frames' transmission time is then not
            removed from the receive stamps).
        rate_hz: its output rate: ``counter_unwrapped / rate_hz`` are device seconds.
        spec: the frame format's name (:func:`lbds.schemas.frame_spec`), or the declaration a
            rig file gave inline (a device that did not open stores its settings).
        frame_bytes: bytes per frame on the wire.
    """

    TOPICS: ClassVar[tuple[str, ...]] = (FOG.name,)
    NUMBERS: ClassVar[dict[str, tuple[float, bool]]] = {
        "baud": (0.0, False),
        "rate_hz": (FOG_RATE_HZ, True),
        "frame_bytes": (0.0, False),
    }

    port: str = ""
    baud: float = 0.0
    rate_hz: float = FOG_RATE_HZ
    spec: str = DEFAULT_FOG_SPEC
    frame_bytes: float = 0.0

    @classmethod
    def from_json(cls, record: Mapping[str, Any], *, source: str = "lbds.rig") -> Self:
        described = super().from_json(record, source=source)
        if described.frame_bytes > 0:
            return described
        from lbds.schemas import frame_spec  # the frame formats live beside the package

        spec: Any = described.spec  # a name, or a rig file's inline declaration
        try:
            declared = spec if isinstance(spec, Mapping) else frame_spec(str(spec))
            length = float(declared["length"])
        except Exception as err:
            raise RecordingError(
                f"{source}: FOG frame spec {described.spec!r} is unknown and the description "
                "states no frame_bytes; add frame_bytes to the device's description"
            ) from err
        return cls(**{**described.__dict__, "frame_bytes": length})


@dataclass(frozen=True)
class Gx1Description(DeviceDescription):
    """A MicroStrain 3DM-GX1 (``Gx1Device.describe()``, the virtual rig's IMU).

    Attributes:
        port, baud: its serial line (baud 0: unknown).
        timer_tick_s: its timer's tick: ``timer_ticks_unwrapped × timer_tick_s`` are device s.
        reply_bytes: bytes per reply on the wire.
        gain_scales: ``gyro``, ``accel``, ``mag`` read from its EEPROM (None: not read).
    """

    TOPICS: ClassVar[tuple[str, ...]] = (IMU.name,)
    NUMBERS: ClassVar[dict[str, tuple[float, bool]]] = {
        "baud": (0.0, False),
        "timer_tick_s": (GX1_TICK_S, True),
        "reply_bytes": (float(GX1_RAW_REPLY_BYTES), True),
    }

    port: str = ""
    baud: float = 0.0
    timer_tick_s: float = GX1_TICK_S
    reply_bytes: float = float(GX1_RAW_REPLY_BYTES)
    gain_scales: Mapping[str, float] | None = None


@dataclass(frozen=True)
class MocapDescription(DeviceDescription):
    """A motion-capture system (NatNet): its rate and rigid bodies stay in ``extra``."""

    TOPICS: ClassVar[tuple[str, ...]] = (MOCAP_FRAME.name,)


@dataclass(frozen=True)
class RailDescription(DeviceDescription):
    """The rail's cart controller.

    Attributes:
        rate_hz: its control rate: ``sample_index / rate_hz`` are device seconds (0: unknown).
    """

    TOPICS: ClassVar[tuple[str, ...]] = (RAIL.name,)
    NUMBERS: ClassVar[dict[str, tuple[float, bool]]] = {"rate_hz": (0.0, False)}

    rate_hz: float = 0.0


@dataclass(frozen=True)
class CameraDescription(DeviceDescription):
    """A camera: its settings stay in ``extra`` (``exposure_s``, ``width``, …)."""

    TOPICS: ClassVar[tuple[str, ...]] = (CAMERA_IMAGE.name, CAMERA_INFO.name)


#: The kinds a description can be, by the backend that wrote it.
BACKEND_KINDS: dict[str, type[DeviceDescription]] = {
    "fog_vg941": FogDescription,
    "gx1": Gx1Description,
    "natnet": MocapDescription,
    "aravis": CameraDescription,
    "harvesters": CameraDescription,
    "virtual_camera": CameraDescription,
}
#: A backend that records several kinds (the virtual rig's ``simulated``): by model.
MODEL_KINDS: tuple[tuple[str, type[DeviceDescription]], ...] = (
    ("VG941", FogDescription),
    ("3DM-GX1", Gx1Description),
    ("OptiTrack", MocapDescription),
    ("cart", RailDescription),
    ("Flea2", CameraDescription),
)
#: Else (an imported recording's streams): by a field only that kind states.
FIELD_KINDS: tuple[tuple[str, type[DeviceDescription]], ...] = (
    ("timestamp_tick_hz", CameraDescription),
    ("pixel_format", CameraDescription),
    ("hires_clock_hz", MocapDescription),
    ("rigid_bodies", MocapDescription),
)
KINDS: tuple[type[DeviceDescription], ...] = (
    FogDescription,
    Gx1Description,
    MocapDescription,
    RailDescription,
    CameraDescription,
)


def _kind(record: Mapping[str, Any]) -> type[DeviceDescription] | None:
    topics = record.get("topics")
    if topics:
        for kind in KINDS:
            if set(kind.TOPICS) & {str(t) for t in topics}:
                return kind
        return None
    by_backend = BACKEND_KINDS.get(str(record.get("backend", "")))
    if by_backend is not None:
        return by_backend
    model = str(record.get("model", ""))
    by_model = next((k for word, k in MODEL_KINDS if word in model), None)
    if by_model is not None:
        return by_model
    # an imported stream (backend ``imported``): by the fields only that kind states
    return next((k for key, k in FIELD_KINDS if key in record), None)


D = TypeVar("D", bound=DeviceDescription)


@dataclass(frozen=True)
class RigDevices:
    """A recording's device descriptions, found by topic (module docstring).

    Attributes:
        by_topic: each recorded topic's description.
        names: each description's rig-file name (for messages only).
    """

    by_topic: Mapping[str, DeviceDescription] = field(default_factory=dict)
    names: Mapping[str, str] = field(default_factory=dict)

    @classmethod
    def from_record(cls, rig: Mapping[str, Any] | None, *, source: str = "lbds.rig") -> Self:
        """The ``lbds.rig`` record's devices (an empty record: none).

        Raises:
            RecordingError: a description is unsound, or two devices record the same topic.
        """
        devices = (rig or {}).get("devices", {}) or {}
        if not isinstance(devices, Mapping):
            raise RecordingError(f"{source}: lbds.rig devices is not a mapping of devices")
        by_topic: dict[str, DeviceDescription] = {}
        names: dict[str, str] = {}
        for name, record in devices.items():
            if not isinstance(record, Mapping):
                raise RecordingError(f"{source}: device {name!r} is not a description")
            kind = _kind(record)
            if kind is None:
                continue
            described = kind.from_json(record, source=f"{source} device {name!r}")
            for topic in described.topics:
                if topic in by_topic:
                    raise RecordingError(
                        f"{source}: devices {names[topic]!r} and {name!r} both record {topic}"
                    )
                by_topic[topic] = described
                names[topic] = str(name)
        return cls(by_topic, names)

    def for_topic(self, topic: str, kind: type[D]) -> D:
        """The description of the device recording ``topic``, or the kind's defaults (a
        recording without one: a warning says so).

        Raises:
            RecordingError: the device recording it is of another kind.
        """
        found = self.by_topic.get(topic)
        if found is None:
            log.warning(
                "%s: no device in lbds.rig records it; the defaults of a %s are used",
                topic, kind.__name__,
            )  # fmt: skip
            return kind()
        if not isinstance(found, kind):
            raise RecordingError(
                f"device {self.names[topic]!r} records {topic} but is a "
                f"{type(found).__name__}, not a {kind.__name__}"
            )
        return found

    @property
    def fog(self) -> FogDescription:
        return self.for_topic(FOG.name, FogDescription)

    @property
    def gx1(self) -> Gx1Description:
        return self.for_topic(IMU.name, Gx1Description)

    @property
    def rail(self) -> RailDescription:
        return self.for_topic(RAIL.name, RailDescription)

    @property
    def camera(self) -> CameraDescription:
        return self.for_topic(CAMERA_INFO.name, CameraDescription)
