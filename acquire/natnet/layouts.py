"""NatNet versions and what each one carries on the wire (the package docstring has the table).

:func:`layout` gives a version's :class:`Layout`: which parts its frames and model descriptions
carry. The layout also lists its fixed-size fields as :class:`Field` tables (a frame's tail, a
rigid body's tail, a labeled marker), which the decoder reads and the encoder writes in the same
order, so that the two directions cannot disagree about a version.
"""

import functools
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import NamedTuple

from lbds.acquire.natnet.errors import UnknownVersionError

MAX_PAYLOAD = 0xFFFF
NAME_BYTES = 256  # sSender.szName
MULTICAST_GROUP = "239.255.42.99"
COMMAND_PORT = 1510
DATA_PORT = 1511

# The fixed-size wire fields, little endian.
HEADER = struct.Struct("<HH")  # message id, payload size
I32 = struct.Struct("<i")
U32 = struct.Struct("<I")
U16 = struct.Struct("<H")
U64 = struct.Struct("<Q")
F32 = struct.Struct("<f")
F64 = struct.Struct("<d")
VEC3 = struct.Struct("<3f")
BODY_HEAD = struct.Struct("<i3f4f")  # rigid body id, position, orientation
SENDER = struct.Struct("<256s4B4B")  # sSender: name, application version, NatNet version
CONNECTION = struct.Struct("<QH?4B")  # hi-res clock Hz, data port, multicast, group (3.0+)


class Version(NamedTuple):
    """A NatNet (or application) version: major.minor.build.revision."""

    major: int
    minor: int = 0
    build: int = 0
    revision: int = 0

    def __str__(self) -> str:
        return ".".join(str(part) for part in self)

    @classmethod
    def of(cls, value: "str | Sequence[int]") -> "Version":
        """A version from ``"3.0"``, ``"3.0.0.0"`` or ``(3, 0, 0, 0)``.

        Raises:
            ValueError: not 1 to 4 integers in 0…255.
        """
        parts = value.split(".") if isinstance(value, str) else list(value)
        try:
            numbers = [int(part) for part in parts]
        except (TypeError, ValueError) as err:
            raise ValueError(f"version {value!r} is not numbers separated by dots") from err
        if not 1 <= len(numbers) <= 4 or any(not 0 <= n <= 255 for n in numbers):
            raise ValueError(f"version {value!r} needs 1 to 4 numbers in 0…255")
        return cls(*numbers)


#: What lbds says it is in NAT_CONNECT: its own version and the newest NatNet it decodes.
CLIENT_VERSION = Version(0, 1, 0, 0)
CLIENT_NATNET_VERSION = Version(4, 1, 0, 0)

#: The NatNet versions Motive has shipped that this codec decodes (major, minor).
KNOWN_VERSIONS: tuple[tuple[int, int], ...] = (
    (2, 5), (2, 6), (2, 7), (2, 8), (2, 9), (2, 10), (3, 0), (3, 1), (4, 0), (4, 1),
)  # fmt: skip

#: The frame's counted sections, in wire order (attributes of ``Frame``).
FRAME_SECTIONS = (
    "marker_sets",
    "other_markers",
    "rigid_bodies",
    "skeletons",
    "assets",
    "labeled_markers",
    "force_plates",
    "devices",
)


class Field(NamedTuple):
    """One fixed-size field of a record: the dataclass attribute and its wire struct.

    Attributes:
        name: the attribute of the message dataclass.
        st: how the field is packed.
        width: how many values ``st`` packs (1 for a number, 3 for a position).
    """

    name: str
    st: struct.Struct
    width: int


def _fields(*parts: tuple[bool, str, struct.Struct]) -> tuple[Field, ...]:
    """The fields whose flag is set, in order: ``(present, name, struct)`` each."""
    return tuple(
        Field(name, st, len(st.unpack(bytes(st.size)))) for present, name, st in parts if present
    )


def record_size(fields: Sequence[Field]) -> int:
    """The bytes a record of these fields takes."""
    return sum(f.st.size for f in fields)


@dataclass(frozen=True)
class Layout:
    """Which parts a frame and a model description carry in one NatNet version."""

    version: Version
    rigid_body_markers: bool  # marker positions, ids, sizes inside each rigid body (below 3.0)
    rigid_body_params: bool  # tracking-valid flags (2.6+)
    marker_params: bool  # labeled-marker flags (2.6+)
    residual: bool  # labeled-marker residual (3.0+)
    force_plates: bool  # 2.9+
    devices: bool  # 2.11+
    latency: bool  # the f32 "latency" before the timecode (below 3.0): Motive's timestamp
    timestamp: str  # "none" (2.5), "f32" (2.6), "f64" (2.7+)
    frame_params: bool  # 2.6+
    hires_stamps: bool  # 3.0+
    precision_stamp: bool  # 4.1+
    assets: bool  # 4.1+
    sizes: bool  # byte size after each section count and model description (4.1+)
    description_markers: bool  # rigid-body descriptions list their markers (3.0+)
    description_marker_names: bool  # … and name them (4.0+)

    @cached_property
    def frame_sections(self) -> tuple[str, ...]:
        """The frame's sections this version sends, in wire order."""
        optional = {
            "assets": self.assets,
            "force_plates": self.force_plates,
            "devices": self.devices,
        }
        return tuple(name for name in FRAME_SECTIONS if optional.get(name, True))

    @cached_property
    def frame_tail(self) -> tuple[Field, ...]:
        """The frame's fields after its sections (before the end-of-data tag)."""
        return _fields(
            (self.latency, "legacy_timestamp_s", F32),
            (True, "timecode", U32),
            (True, "timecode_subframe", U32),
            (self.timestamp == "f32", "timestamp_s", F32),
            (self.timestamp == "f64", "timestamp_s", F64),
            (self.hires_stamps, "stamp_camera_mid_exposure", U64),
            (self.hires_stamps, "stamp_data_received", U64),
            (self.hires_stamps, "stamp_transmit", U64),
            (self.precision_stamp, "precision_timestamp_s", U32),
            (self.precision_stamp, "precision_timestamp_frac", U32),
            (self.frame_params, "params", U16),
        )

    @cached_property
    def rigid_body_tail(self) -> tuple[Field, ...]:
        """A rigid body's fields after its pose (and, below 3.0, its markers)."""
        return _fields((True, "mean_error", F32), (self.rigid_body_params, "params", U16))

    @cached_property
    def labeled_marker_fields(self) -> tuple[Field, ...]:
        """A labeled marker's fields."""
        return _fields(
            (True, "label", U32),
            (True, "position", VEC3),
            (True, "size", F32),
            (self.marker_params, "params", U16),
            (self.residual, "residual", F32),
        )

    @cached_property
    def rigid_body_bytes(self) -> int:
        """The least a rigid body takes (no markers)."""
        return BODY_HEAD.size + 4 * self.rigid_body_markers + record_size(self.rigid_body_tail)

    @cached_property
    def labeled_marker_bytes(self) -> int:
        """What a labeled marker takes."""
        return record_size(self.labeled_marker_fields)


def layout(version: "Version | Sequence[int]") -> Layout:
    """The layout of a NatNet version.

    Raises:
        UnknownVersionError: a version this codec does not know.
    """
    v = Version.of(version)
    if (v.major, v.minor) not in KNOWN_VERSIONS:
        raise UnknownVersionError(
            f"NatNet {v} is not a version lbds decodes (it knows 2.5 to 4.1); set Motive's "
            "streaming bitstream version to 4.1 or older"
        )
    return _layout(v)


@functools.lru_cache(maxsize=64)
def _layout(v: Version) -> Layout:
    """The layout of a known version (one instance a version: its tables are computed once)."""
    mm = (v.major, v.minor)
    return Layout(
        version=v,
        rigid_body_markers=mm < (3, 0),
        rigid_body_params=mm >= (2, 6),
        marker_params=mm >= (2, 6),
        residual=mm >= (3, 0),
        force_plates=mm >= (2, 9),
        devices=mm >= (2, 11),
        latency=mm < (3, 0),
        timestamp="none" if mm < (2, 6) else "f32" if mm < (2, 7) else "f64",
        frame_params=mm >= (2, 6),
        hires_stamps=mm >= (3, 0),
        precision_stamp=mm >= (4, 1),
        assets=mm >= (4, 1),
        sizes=mm >= (4, 1),
        description_markers=mm >= (3, 0),
        description_marker_names=mm >= (4, 0),
    )
