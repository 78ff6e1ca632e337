"""The OptiTrack NatNet protocol, NatNet 2.5 to 4.1: datagrams ⇄ messages, no sockets.

Every NatNet datagram is a 4-byte header (``u16`` message id, ``u16`` payload size, little
endian) and a payload. :func:`decode` turns one datagram into a message object, :func:`encode`
turns a message object back into a datagram (the emulated Motive server needs that). Frames and
model definitions change their layout with the server's NatNet version, which the client learns
from ``SERVERINFO``; both functions take it.

Frame of data (message 7), in wire order; every number little-endian, positions ``3×f32`` metres,
orientations ``4×f32`` quaternions x, y, z, w:

========================  =====================================================================
section                   layout (versions that have it)
========================  =====================================================================
frame number              ``u32`` (the SDK reads an ``int``; Motive never sends it negative)
marker sets               count ``i32``; each: name (C string), count, positions
other markers             count, positions (the legacy "unidentified" markers)
rigid bodies              count; each: id ``i32``, position, orientation; below 3.0: marker
                          count, positions, ids ``i32``, sizes ``f32``; mean error ``f32``;
                          params ``i16`` (2.6+, bit 0 = tracking valid)
skeletons (2.1+)          count; each: id, bone count, bones laid out as rigid bodies
assets (4.1+)             count; each: id, rigid-body count, rigid bodies (3.0 layout), marker
                          count, markers (labeled-marker layout)
labeled markers (2.3+)    count; each: id ``u32`` (model id << 16 | marker id), position, size
                          ``f32``; params ``i16`` (2.6+: bit 0 occluded, 1 point-cloud solved,
                          2 model solved, 3 has model, 4 unlabeled, 5 active); residual ``f32``
                          (3.0+)
force plates (2.9+)       count; each: id, channel count, per channel: frame count, ``f32`` values
devices (2.11+)           as force plates
"latency" (below 3.0)     ``f32`` seconds: OptiTrack's 2.x samples call it the frame latency, but
                          real Motive 2.5 / 2.7 frames carry Motive's software timestamp there
                          (775 s, 3426 s), so lbds names it ``legacy_timestamp_s``
timecode                  ``u32`` SMPTE timecode, ``u32`` subframe
timestamp (2.6+)          ``f32`` in 2.6, ``f64`` from 2.7: Motive's software clock, seconds
hi-res stamps (3.0+)      ``u64`` camera mid-exposure, data received, transmit (ticks of the
                          clock whose frequency SERVERINFO gives)
precision stamp (4.1+)    ``u32`` seconds, ``u32`` fraction (PTP time, 0 if none)
params (2.6+)             ``i16``: bit 0 recording, bit 1 tracked models changed
end of data               ``i32`` 0 (accepted when absent)
========================  =====================================================================

From 4.1 every section's count is followed by the ``u32`` byte size of the section's items, and
every model description by its byte size; the decoder checks them. Sources: OptiTrack's NatNet
SDK samples (``PacketClient.cpp`` of SDK 2.x and 4.x, ``NatNetClient.py`` of SDK 4.x), the
natnet-decode Rust crate (tested on Motive 1.5 / 1.7 / 1.9 traffic, for the 2.x suffix: latency
before the timecode, no timestamp or params in 2.5) and the real Motive 2.1 (NatNet 3.0) traffic
in ``fixtures/natnet-3.0``, which decodes exactly to OptiTrack's SampleClient output. Skeleton
bones below 3.0 follow the official Python client (the same layout as rigid bodies); no real
capture with skeletons or force plates was available.

Anything the decoder cannot read raises :class:`MalformedPacketError` (or
:class:`UnknownVersionError`), both :class:`NatNetError`; it never raises anything else and never
allocates more than the datagram holds. :class:`PacketDecoder` wraps that for a receiver: it
counts and logs instead.
"""

import enum
import logging
import struct
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, NamedTuple, TypeVar

log = logging.getLogger(__name__)

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]

MAX_PAYLOAD = 0xFFFF
NAME_BYTES = 256  # sSender.szName
MULTICAST_GROUP = "239.255.42.99"
COMMAND_PORT = 1510
DATA_PORT = 1511


class MessageId(enum.IntEnum):
    """NatNet message ids (``NatNetTypes.h``)."""

    CONNECT = 0
    SERVERINFO = 1
    REQUEST = 2
    RESPONSE = 3
    REQUEST_MODELDEF = 4
    MODELDEF = 5
    REQUEST_FRAMEOFDATA = 6
    FRAMEOFDATA = 7
    MESSAGESTRING = 8
    DISCONNECT = 9
    KEEPALIVE = 10
    DISCONNECT_BY_TIMEOUT = 11
    ECHO_REQUEST = 12
    ECHO_RESPONSE = 13
    DISCOVERY = 14
    UNRECOGNIZED_REQUEST = 100


class NatNetError(ValueError):
    """A datagram that cannot be decoded (the message says why)."""


class MalformedPacketError(NatNetError):
    """Truncated, oversized, undersized or inconsistent datagram."""


class UnknownVersionError(NatNetError):
    """A NatNet version whose layout this codec does not know."""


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


# --- messages -----------------------------------------------------------------------------------


@dataclass(frozen=True)
class Connect:
    """NAT_CONNECT (client → server): the client's name and versions (``sSender``).

    NatNet 4 clients append connection options: ``subscribed_data_only`` and the bitstream
    version they ask the server to stream (``None``: send no options, as NatNet 3 clients do).
    """

    message_id: ClassVar[int] = MessageId.CONNECT
    client_name: str = "lbds"
    client_version: Version = CLIENT_VERSION
    natnet_version: Version = CLIENT_NATNET_VERSION
    bitstream_version: Version | None = None
    subscribed_data_only: bool = False


@dataclass(frozen=True)
class Discovery(Connect):
    """NAT_DISCOVERY (broadcast by NatNet 3+ clients looking for servers): as NAT_CONNECT."""

    message_id: ClassVar[int] = MessageId.DISCOVERY


@dataclass(frozen=True)
class ServerInfo:
    """NAT_SERVERINFO (server → client), the answer to NAT_CONNECT.

    The connection fields exist from NatNet 3.0 (``has_connection_info``); before, they are 0.
    """

    message_id: ClassVar[int] = MessageId.SERVERINFO
    app_name: str
    app_version: Version
    natnet_version: Version
    hires_clock_hz: int = 0
    data_port: int = 0
    multicast: bool = False
    multicast_group: str = "0.0.0.0"
    has_connection_info: bool = True


@dataclass(frozen=True)
class Request:
    """NAT_REQUEST: a command string (``"FrameRate"``, ``"TimelinePlay"`` …)."""

    message_id: ClassVar[int] = MessageId.REQUEST
    command: str


@dataclass(frozen=True)
class Response:
    """NAT_RESPONSE: the raw answer to a NAT_REQUEST (a number or a string)."""

    message_id: ClassVar[int] = MessageId.RESPONSE
    payload: bytes = b""

    @property
    def text(self) -> str:
        return self.payload.split(b"\0", 1)[0].decode("utf-8", "replace")

    def as_int(self) -> int:
        return int.from_bytes(self.payload[:4], "little", signed=True)

    def as_float(self) -> float:
        return float(struct.unpack("<f", self.payload[:4].ljust(4, b"\0"))[0])


@dataclass(frozen=True)
class MessageString:
    """NAT_MESSAGESTRING: free text from the server."""

    message_id: ClassVar[int] = MessageId.MESSAGESTRING
    text: str


@dataclass(frozen=True)
class RequestModelDef:
    message_id: ClassVar[int] = MessageId.REQUEST_MODELDEF


@dataclass(frozen=True)
class RequestFrameOfData:
    message_id: ClassVar[int] = MessageId.REQUEST_FRAMEOFDATA


@dataclass(frozen=True)
class KeepAlive:
    message_id: ClassVar[int] = MessageId.KEEPALIVE


@dataclass(frozen=True)
class Disconnect:
    message_id: ClassVar[int] = MessageId.DISCONNECT


@dataclass(frozen=True)
class EchoRequest:
    """NAT_ECHOREQUEST: a client timestamp the server sends back (NatNet 3+ clock sync)."""

    message_id: ClassVar[int] = MessageId.ECHO_REQUEST
    client_stamp: int


@dataclass(frozen=True)
class EchoResponse:
    """NAT_ECHORESPONSE: the client's stamp and the server's hi-res clock when it arrived."""

    message_id: ClassVar[int] = MessageId.ECHO_RESPONSE
    client_stamp: int
    server_stamp: int


@dataclass(frozen=True)
class UnrecognizedRequest:
    """The server's answer (message id 100) to a request it does not know."""

    message_id: ClassVar[int] = MessageId.UNRECOGNIZED_REQUEST
    payload: bytes = b""


@dataclass(frozen=True)
class UnknownMessage:
    """A well-formed datagram with a message id NatNet does not define."""

    message_id: int
    payload: bytes


# --- frame content ------------------------------------------------------------------------------


@dataclass(frozen=True)
class MarkerSet:
    name: str
    positions: tuple[Vec3, ...] = ()


@dataclass(frozen=True)
class RigidBodyMarker:
    """A marker inside a rigid body's data (NatNet below 3.0 only)."""

    position: Vec3
    marker_id: int = 0
    size: float = 0.0


@dataclass(frozen=True)
class RigidBody:
    """One rigid body of a frame.

    ``params`` bit 0 is "tracking valid"; NatNet 2.5 has no flags, so its bodies decode with
    ``params = 1`` (valid).
    """

    body_id: int
    position: Vec3
    orientation_xyzw: Quat
    mean_error: float = 0.0
    params: int = 1
    markers: tuple[RigidBodyMarker, ...] = ()

    @property
    def tracking_valid(self) -> bool:
        return bool(self.params & 0x01)


@dataclass(frozen=True)
class Skeleton:
    skeleton_id: int
    bones: tuple[RigidBody, ...] = ()


@dataclass(frozen=True)
class LabeledMarker:
    """A labeled marker: ``label`` = model id << 16 | marker id (model 0: unlabeled)."""

    label: int
    position: Vec3
    size: float = 0.0
    params: int = 0
    residual: float = 0.0

    @classmethod
    def of(
        cls,
        model_id: int,
        marker_id: int,
        position: Vec3,
        *,
        size: float = 0.0,
        params: int = 0,
        residual: float = 0.0,
    ) -> "LabeledMarker":
        return cls(
            (model_id & 0xFFFF) << 16 | (marker_id & 0xFFFF), position, size, params, residual
        )

    @property
    def model_id(self) -> int:
        return self.label >> 16 & 0xFFFF

    @property
    def marker_id(self) -> int:
        return self.label & 0xFFFF

    @property
    def occluded(self) -> bool:
        return bool(self.params & 0x01)

    @property
    def point_cloud_solved(self) -> bool:
        return bool(self.params & 0x02)

    @property
    def model_solved(self) -> bool:
        return bool(self.params & 0x04)


@dataclass(frozen=True)
class Asset:
    """A NatNet 4.1 asset (e.g. a trained markerset): its rigid bodies and markers."""

    asset_id: int
    rigid_bodies: tuple[RigidBody, ...] = ()
    markers: tuple[LabeledMarker, ...] = ()


@dataclass(frozen=True)
class AnalogData:
    """Force-plate or device samples of one frame: per channel, its sub-frame values."""

    device_id: int
    channels: tuple[tuple[float, ...], ...] = ()


@dataclass(frozen=True)
class Frame:
    """NAT_FRAMEOFDATA: one frame of Motive's data.

    Fields a version does not carry are 0 / empty (see the module's layout table).
    """

    message_id: ClassVar[int] = MessageId.FRAMEOFDATA
    frame_number: int
    marker_sets: tuple[MarkerSet, ...] = ()
    other_markers: tuple[Vec3, ...] = ()
    rigid_bodies: tuple[RigidBody, ...] = ()
    skeletons: tuple[Skeleton, ...] = ()
    assets: tuple[Asset, ...] = ()
    labeled_markers: tuple[LabeledMarker, ...] = ()
    force_plates: tuple[AnalogData, ...] = ()
    devices: tuple[AnalogData, ...] = ()
    #: The ``f32`` before the timecode below NatNet 3.0, "latency" in OptiTrack's 2.x samples;
    #: real Motive 2.5/2.7 frames hold Motive's software timestamp in it (not a latency).
    legacy_timestamp_s: float = 0.0
    timecode: int = 0
    timecode_subframe: int = 0
    timestamp_s: float = 0.0
    stamp_camera_mid_exposure: int = 0
    stamp_data_received: int = 0
    stamp_transmit: int = 0
    precision_timestamp_s: int = 0
    precision_timestamp_frac: int = 0
    params: int = 0

    @property
    def is_recording(self) -> bool:
        return bool(self.params & 0x01)

    @property
    def tracked_models_changed(self) -> bool:
        return bool(self.params & 0x02)


# --- model definitions --------------------------------------------------------------------------


@dataclass(frozen=True)
class MarkerSetDescription:
    kind: ClassVar[int] = 0
    name: str
    marker_names: tuple[str, ...] = ()


@dataclass(frozen=True)
class RigidBodyDescription:
    """A rigid body's definition; markers from NatNet 3.0, their names from 4.0."""

    kind: ClassVar[int] = 1
    name: str
    body_id: int
    parent_id: int = -1
    offset: Vec3 = (0.0, 0.0, 0.0)
    marker_positions: tuple[Vec3, ...] = ()
    marker_labels: tuple[int, ...] = ()
    marker_names: tuple[str, ...] = ()


@dataclass(frozen=True)
class SkeletonDescription:
    kind: ClassVar[int] = 2
    name: str
    skeleton_id: int
    bones: tuple[RigidBodyDescription, ...] = ()


@dataclass(frozen=True)
class OpaqueDescription:
    """A description lbds does not use (force plate 3, device 4, camera 5, asset 6): raw bytes."""

    kind: int
    data: bytes


Description = MarkerSetDescription | RigidBodyDescription | SkeletonDescription | OpaqueDescription


@dataclass(frozen=True)
class ModelDefinitions:
    """NAT_MODELDEF: the data descriptions (what the frames' ids mean)."""

    message_id: ClassVar[int] = MessageId.MODELDEF
    descriptions: tuple[Description, ...] = ()

    @property
    def rigid_bodies(self) -> tuple[RigidBodyDescription, ...]:
        return tuple(d for d in self.descriptions if isinstance(d, RigidBodyDescription))

    def body_names(self) -> dict[int, str]:
        """Rigid body id → name."""
        return {d.body_id: d.name for d in self.rigid_bodies}


Message = (
    Connect
    | Discovery
    | ServerInfo
    | Request
    | Response
    | RequestModelDef
    | ModelDefinitions
    | RequestFrameOfData
    | Frame
    | MessageString
    | Disconnect
    | KeepAlive
    | EchoRequest
    | EchoResponse
    | UnrecognizedRequest
    | UnknownMessage
)

# --- reading ------------------------------------------------------------------------------------

_HEADER = struct.Struct("<HH")
_I32 = struct.Struct("<i")
_U32 = struct.Struct("<I")
_U16 = struct.Struct("<H")
_U64 = struct.Struct("<Q")
_F32 = struct.Struct("<f")
_F64 = struct.Struct("<d")
_VEC3 = struct.Struct("<3f")
_BODY_HEAD = struct.Struct("<i3f4f")
_SENDER = struct.Struct("<256s4B4B")
_CONNECTION = struct.Struct("<QH?4B")

T = TypeVar("T")


class _Reader:
    """Reads little-endian fields from a payload, raising MalformedPacketError when it runs out."""

    __slots__ = ("data", "end", "pos", "what")

    def __init__(self, data: bytes, what: str) -> None:
        self.data = data
        self.pos = 0
        self.end = len(data)
        self.what = what

    @property
    def left(self) -> int:
        return self.end - self.pos

    def fail(self, reason: str) -> MalformedPacketError:
        return MalformedPacketError(f"{self.what}: {reason} (at byte {self.pos} of {self.end})")

    def unpack(self, st: struct.Struct) -> tuple[Any, ...]:
        if st.size > self.left:
            raise self.fail(f"truncated, {st.size} more bytes needed")
        values = st.unpack_from(self.data, self.pos)
        self.pos += st.size
        return values

    def many(self, fmt: str, n: int) -> tuple[Any, ...]:
        return self.unpack(struct.Struct(f"<{n}{fmt}")) if n else ()

    def i32(self) -> int:
        return int(self.unpack(_I32)[0])

    def u32(self) -> int:
        return int(self.unpack(_U32)[0])

    def u16(self) -> int:
        return int(self.unpack(_U16)[0])

    def u64(self) -> int:
        return int(self.unpack(_U64)[0])

    def f32(self) -> float:
        return float(self.unpack(_F32)[0])

    def f64(self) -> float:
        return float(self.unpack(_F64)[0])

    def vec3(self) -> Vec3:
        x, y, z = self.unpack(_VEC3)
        return (x, y, z)

    def vec3s(self, n: int) -> tuple[Vec3, ...]:
        flat = self.many("f", 3 * n)
        return tuple((flat[i], flat[i + 1], flat[i + 2]) for i in range(0, 3 * n, 3))

    def take(self, n: int) -> bytes:
        if n > self.left:
            raise self.fail(f"truncated, {n} more bytes needed")
        chunk = self.data[self.pos : self.pos + n]
        self.pos += n
        return chunk

    def cstr(self) -> str:
        nul = self.data.find(b"\0", self.pos, self.end)
        if nul < 0:
            raise self.fail("string without its terminating NUL")
        text = self.data[self.pos : nul].decode("utf-8", "replace")
        self.pos = nul + 1
        return text

    def count(self, what: str, min_item_bytes: int) -> int:
        """A count field, checked against what is left (so garbage cannot allocate)."""
        n = self.i32()
        if n < 0 or n * min_item_bytes > self.left:
            raise self.fail(f"{what} count {n} does not fit the {self.left} bytes left")
        return n


def _cstr_field(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def split_packet(
    datagram: bytes | bytearray | memoryview, *, strict: bool = True
) -> tuple[int, bytes]:
    """The message id and payload of a datagram, checking the header's size field.

    Args:
        strict: also reject bytes after the declared payload (``False`` ignores them: the
            NatNet 4 SDK's Python client pads empty requests with a NUL).

    Raises:
        MalformedPacketError: shorter than the header, or its size field disagrees with its length.
    """
    data = bytes(datagram)
    if len(data) < _HEADER.size:
        raise MalformedPacketError(
            f"datagram of {len(data)} bytes is shorter than the 4-byte header"
        )
    message_id, size = _HEADER.unpack_from(data)
    body = len(data) - _HEADER.size
    if body < size:
        raise MalformedPacketError(
            f"message {message_id}: truncated, header says {size} payload bytes, "
            f"datagram has {body}"
        )
    if body > size and strict:
        raise MalformedPacketError(
            f"message {message_id}: oversized, {body - size} bytes after the {size}-byte payload"
        )
    return message_id, data[_HEADER.size : _HEADER.size + size]


def decode(
    datagram: bytes | bytearray | memoryview,
    version: "Version | Sequence[int] | None" = None,
    *,
    strict: bool = True,
) -> Message:
    """Decode one NatNet datagram.

    Args:
        datagram: the UDP payload, header included.
        version: the server's NatNet version (from its SERVERINFO); frames and model definitions
            need it, other messages do not.
        strict: see :func:`split_packet`.

    Raises:
        MalformedPacketError: the datagram is truncated, oversized, undersized or inconsistent.
        UnknownVersionError: a frame or model definition in a version this codec does not know.
        NatNetError: a frame or model definition without a version to read it with.
    """
    message_id, payload = split_packet(datagram, strict=strict)
    decoder = _DECODERS.get(message_id)
    if decoder is None:
        return UnknownMessage(message_id, payload)
    needs_version = message_id in (MessageId.FRAMEOFDATA, MessageId.MODELDEF)
    if needs_version:
        if version is None:
            raise NatNetError(f"message {message_id} needs the server's NatNet version to decode")
        try:
            lay = layout(version)
        except ValueError as err:  # a malformed version number
            raise UnknownVersionError(str(err)) from err
    else:
        lay = None
    return decoder(payload, lay)


def _decode_sender(payload: bytes, what: str) -> tuple[str, Version, Version, bytes]:
    if len(payload) < _SENDER.size:
        # Older clients (and the SDK's PacketClient) send an empty or short NAT_CONNECT.
        return _cstr_field(payload), Version(0), Version(0), b""
    name, *versions = _SENDER.unpack_from(payload)
    return (
        _cstr_field(name),
        Version(*versions[:4]),
        Version(*versions[4:]),
        payload[_SENDER.size :],
    )


def _decode_connect(payload: bytes, _: Layout | None) -> Connect:
    name, app, natnet, rest = _decode_sender(payload, "connect")
    bitstream = None
    subscribed = False
    if len(rest) >= 5:  # NatNet 4 sConnectionOptions: bool subscribedDataOnly, u8 Bitstream[4]
        subscribed = bool(rest[0])
        bitstream = Version(*rest[1:5])
    return Connect(name, app, natnet, bitstream, subscribed)


def _decode_discovery(payload: bytes, lay: Layout | None) -> Discovery:
    c = _decode_connect(payload, lay)
    return Discovery(
        c.client_name,
        c.client_version,
        c.natnet_version,
        c.bitstream_version,
        c.subscribed_data_only,
    )


def _decode_server_info(payload: bytes, _: Layout | None) -> ServerInfo:
    if len(payload) < _SENDER.size:
        raise MalformedPacketError(
            f"server info: undersized, {len(payload)} bytes where {_SENDER.size} are the minimum"
        )
    name, *versions = _SENDER.unpack_from(payload)
    app, natnet = Version(*versions[:4]), Version(*versions[4:])
    rest = payload[_SENDER.size :]
    if len(rest) < _CONNECTION.size:  # NatNet 2.x: sSender only
        return ServerInfo(_cstr_field(name), app, natnet, has_connection_info=False)
    clock, port, multicast, *group = _CONNECTION.unpack_from(rest)
    return ServerInfo(
        _cstr_field(name), app, natnet, clock, port, multicast, ".".join(str(g) for g in group)
    )


def _decode_request(payload: bytes, _: Layout | None) -> Request:
    return Request(_cstr_field(payload))


def _decode_response(payload: bytes, _: Layout | None) -> Response:
    return Response(payload)


def _decode_message_string(payload: bytes, _: Layout | None) -> MessageString:
    return MessageString(_cstr_field(payload))


def _decode_echo_request(payload: bytes, _: Layout | None) -> EchoRequest:
    if len(payload) < 8:
        raise MalformedPacketError(f"echo request: undersized, {len(payload)} of 8 bytes")
    return EchoRequest(_U64.unpack_from(payload)[0])


def _decode_echo_response(payload: bytes, _: Layout | None) -> EchoResponse:
    if len(payload) < 16:
        raise MalformedPacketError(f"echo response: undersized, {len(payload)} of 16 bytes")
    return EchoResponse(_U64.unpack_from(payload)[0], _U64.unpack_from(payload, 8)[0])


def _decoder_of_empty(cls: type[T]) -> Callable[[bytes, Layout | None], T]:
    def decode_empty(payload: bytes, _: Layout | None) -> T:
        return cls()

    return decode_empty


def _decode_unrecognized(payload: bytes, _: Layout | None) -> UnrecognizedRequest:
    return UnrecognizedRequest(payload)


# frame sections


def _section(
    r: _Reader, lay: Layout, what: str, min_item: int, read: Callable[[_Reader, Layout], T]
) -> tuple[T, ...]:
    n = r.i32()
    size = r.u32() if lay.sizes else None
    if n < 0 or n * min_item > r.left:
        raise r.fail(f"{what} count {n} does not fit the {r.left} bytes left")
    start = r.pos
    items = tuple(read(r, lay) for _ in range(n))
    if size is not None and r.pos - start != size:
        raise r.fail(f"{what} section declares {size} bytes but holds {r.pos - start}")
    return items


def _read_marker_set(r: _Reader, _: Layout) -> MarkerSet:
    name = r.cstr()
    return MarkerSet(name, r.vec3s(r.count("marker", 12)))


def _read_vec3(r: _Reader, _: Layout) -> Vec3:
    return r.vec3()


def _body_bytes(lay: Layout) -> int:
    return 32 + 4 * lay.rigid_body_markers + 4 + 2 * lay.rigid_body_params


def _read_rigid_body(r: _Reader, lay: Layout) -> RigidBody:
    body_id, x, y, z, qx, qy, qz, qw = r.unpack(_BODY_HEAD)
    markers: tuple[RigidBodyMarker, ...] = ()
    if lay.rigid_body_markers:
        n = r.count("rigid body marker", 20)
        positions = r.vec3s(n)
        ids = r.many("i", n)
        sizes = r.many("f", n)
        markers = tuple(
            RigidBodyMarker(p, i, s) for p, i, s in zip(positions, ids, sizes, strict=True)
        )
    mean_error = r.f32()
    params = r.u16() if lay.rigid_body_params else 1
    return RigidBody(body_id, (x, y, z), (qx, qy, qz, qw), mean_error, params, markers)


def _read_skeleton(r: _Reader, lay: Layout) -> Skeleton:
    skeleton_id = r.i32()
    n = r.count("skeleton bone", _body_bytes(lay))
    return Skeleton(skeleton_id, tuple(_read_rigid_body(r, lay) for _ in range(n)))


def _marker_bytes(lay: Layout) -> int:
    return 20 + 2 * lay.marker_params + 4 * lay.residual


def _read_labeled_marker(r: _Reader, lay: Layout) -> LabeledMarker:
    label = r.u32()
    position = r.vec3()
    size = r.f32()
    params = r.u16() if lay.marker_params else 0
    residual = r.f32() if lay.residual else 0.0
    return LabeledMarker(label, position, size, params, residual)


def _read_asset(r: _Reader, lay: Layout) -> Asset:
    asset_id = r.i32()
    n = r.count("asset rigid body", _body_bytes(lay))
    bodies = tuple(_read_rigid_body(r, lay) for _ in range(n))
    m = r.count("asset marker", _marker_bytes(lay))
    return Asset(asset_id, bodies, tuple(_read_labeled_marker(r, lay) for _ in range(m)))


def _read_analog(r: _Reader, _: Layout) -> AnalogData:
    device_id = r.i32()
    channels = []
    for _i in range(r.count("analog channel", 4)):
        channels.append(r.many("f", r.count("analog sample", 4)))
    return AnalogData(device_id, tuple(channels))


def _decode_frame(payload: bytes, lay: Layout | None) -> Frame:
    assert lay is not None
    r = _Reader(payload, f"frame (NatNet {lay.version})")
    frame_number = r.u32()
    marker_sets = _section(r, lay, "marker set", 5, _read_marker_set)
    other = _section(r, lay, "other marker", 12, _read_vec3)
    bodies = _section(r, lay, "rigid body", _body_bytes(lay), _read_rigid_body)
    skeletons = _section(r, lay, "skeleton", 8, _read_skeleton)
    assets = _section(r, lay, "asset", 12, _read_asset) if lay.assets else ()
    markers = _section(r, lay, "labeled marker", _marker_bytes(lay), _read_labeled_marker)
    plates = _section(r, lay, "force plate", 8, _read_analog) if lay.force_plates else ()
    devices = _section(r, lay, "device", 8, _read_analog) if lay.devices else ()
    legacy_stamp = r.f32() if lay.latency else 0.0
    timecode, subframe = r.u32(), r.u32()
    timestamp = {"none": lambda: 0.0, "f32": r.f32, "f64": r.f64}[lay.timestamp]()
    mid = received = transmit = 0
    if lay.hires_stamps:
        mid, received, transmit = r.u64(), r.u64(), r.u64()
    precision_s = precision_frac = 0
    if lay.precision_stamp:
        precision_s, precision_frac = r.u32(), r.u32()
    params = r.u16() if lay.frame_params else 0
    if r.left == 4:
        eod = r.i32()
        if eod != 0:
            raise r.fail(f"end-of-data tag is {eod}, not 0")
    elif r.left:
        raise r.fail(f"{r.left} bytes left over after the frame (another NatNet version?)")
    return Frame(
        frame_number, marker_sets, other, bodies, skeletons, assets, markers, plates, devices,
        legacy_stamp, timecode, subframe, timestamp, mid, received, transmit, precision_s,
        precision_frac, params,
    )  # fmt: skip


# model definitions


def _read_marker_set_description(r: _Reader, _: Layout) -> MarkerSetDescription:
    name = r.cstr()
    n = r.count("markerset marker name", 1)
    return MarkerSetDescription(name, tuple(r.cstr() for _ in range(n)))


def _read_rigid_body_description(r: _Reader, lay: Layout) -> RigidBodyDescription:
    name = r.cstr()
    body_id, parent_id = r.i32(), r.i32()
    offset = r.vec3()
    if not lay.description_markers:
        return RigidBodyDescription(name, body_id, parent_id, offset)
    n = r.count("rigid body description marker", 16 + lay.description_marker_names)
    positions = r.vec3s(n)
    labels = r.many("i", n)
    names = tuple(r.cstr() for _ in range(n)) if lay.description_marker_names else ()
    return RigidBodyDescription(name, body_id, parent_id, offset, positions, labels, names)


def _read_skeleton_description(r: _Reader, lay: Layout) -> SkeletonDescription:
    name = r.cstr()
    skeleton_id = r.i32()
    n = r.count("skeleton bone description", 21)
    return SkeletonDescription(
        name, skeleton_id, tuple(_read_rigid_body_description(r, lay) for _ in range(n))
    )


def _skip_force_plate_description(r: _Reader) -> None:
    r.i32()
    r.cstr()  # serial number
    r.take(4 * (2 + 3 + 144 + 12))  # width, length, origin, 12×12 calibration, 4 corners
    r.take(8)  # plate type, channel data type
    for _ in range(r.count("force plate channel name", 1)):
        r.cstr()


def _skip_device_description(r: _Reader) -> None:
    r.i32()
    r.cstr()  # name
    r.cstr()  # serial number
    r.take(8)  # device type, channel data type
    for _ in range(r.count("device channel name", 1)):
        r.cstr()


def _skip_camera_description(r: _Reader) -> None:
    r.cstr()
    r.take(28)  # position, orientation


_SKIPPERS = {
    3: _skip_force_plate_description,
    4: _skip_device_description,
    5: _skip_camera_description,
}
_DESCRIPTION_READERS: dict[int, Callable[[_Reader, Layout], Description]] = {
    0: _read_marker_set_description,
    1: _read_rigid_body_description,
    2: _read_skeleton_description,
}


def _decode_model_definitions(payload: bytes, lay: Layout | None) -> ModelDefinitions:
    assert lay is not None
    r = _Reader(payload, f"model definitions (NatNet {lay.version})")
    descriptions: list[Description] = []
    for _ in range(r.count("description", 4 + 4 * lay.sizes + 1)):
        kind = r.i32()
        size = r.u32() if lay.sizes else None
        start = r.pos
        reader = _DESCRIPTION_READERS.get(kind)
        if reader is not None:
            descriptions.append(reader(r, lay))
        elif size is not None:
            descriptions.append(OpaqueDescription(kind, r.take(size)))
        elif kind in _SKIPPERS:
            _SKIPPERS[kind](r)
            descriptions.append(OpaqueDescription(kind, payload[start : r.pos]))
        else:
            raise r.fail(f"unknown description type {kind}, and NatNet {lay.version} gives no size")
        if size is not None and r.pos - start != size:
            raise r.fail(f"description type {kind} declares {size} bytes but holds {r.pos - start}")
    if r.left:
        raise r.fail(f"{r.left} bytes left over after the descriptions")
    return ModelDefinitions(tuple(descriptions))


_DECODERS: dict[int, Callable[[bytes, Layout | None], Message]] = {
    MessageId.CONNECT: _decode_connect,
    MessageId.SERVERINFO: _decode_server_info,
    MessageId.REQUEST: _decode_request,
    MessageId.RESPONSE: _decode_response,
    MessageId.REQUEST_MODELDEF: _decoder_of_empty(RequestModelDef),
    MessageId.MODELDEF: _decode_model_definitions,
    MessageId.REQUEST_FRAMEOFDATA: _decoder_of_empty(RequestFrameOfData),
    MessageId.FRAMEOFDATA: _decode_frame,
    MessageId.MESSAGESTRING: _decode_message_string,
    MessageId.DISCONNECT: _decoder_of_empty(Disconnect),
    MessageId.KEEPALIVE: _decoder_of_empty(KeepAlive),
    MessageId.ECHO_REQUEST: _decode_echo_request,
    MessageId.ECHO_RESPONSE: _decode_echo_response,
    MessageId.DISCOVERY: _decode_discovery,
    MessageId.UNRECOGNIZED_REQUEST: _decode_unrecognized,
}


# --- writing ------------------------------------------------------------------------------------


class _Writer:
    __slots__ = ("out",)

    def __init__(self) -> None:
        self.out = bytearray()

    def pack(self, st: struct.Struct, *values: object) -> None:
        try:
            self.out += st.pack(*values)
        except struct.error as err:
            raise ValueError(f"cannot encode {values!r} as {st.format}: {err}") from err

    def many(self, fmt: str, values: Sequence[float]) -> None:
        if values:
            self.pack(struct.Struct(f"<{len(values)}{fmt}"), *values)

    def i32(self, value: int) -> None:
        self.pack(_I32, value)

    def u32(self, value: int) -> None:
        self.pack(_U32, value)

    def u16(self, value: int) -> None:
        self.pack(_U16, value)

    def u64(self, value: int) -> None:
        self.pack(_U64, value)

    def f32(self, value: float) -> None:
        self.pack(_F32, value)

    def f64(self, value: float) -> None:
        self.pack(_F64, value)

    def vec3(self, value: Sequence[float]) -> None:
        self.pack(_VEC3, *value)

    def vec3s(self, values: Sequence[Sequence[float]]) -> None:
        self.many("f", [c for v in values for c in v])

    def cstr(self, text: str) -> None:
        raw = text.encode("utf-8")
        if b"\0" in raw:
            raise ValueError(f"string {text!r} contains a NUL")
        self.out += raw + b"\0"

    def placeholder(self) -> int:
        self.out += b"\0\0\0\0"
        return len(self.out) - 4

    def patch_size(self, at: int) -> None:
        _U32.pack_into(self.out, at, len(self.out) - at - 4)


def encode_packet(message_id: int, payload: bytes | bytearray = b"") -> bytes:
    """A datagram: the 4-byte header and the payload.

    Raises:
        ValueError: the payload exceeds NatNet's 65535 bytes.
    """
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"NatNet payloads hold at most {MAX_PAYLOAD} bytes, not {len(payload)}")
    return _HEADER.pack(message_id, len(payload)) + bytes(payload)


def _name_field(text: str) -> bytes:
    return text.encode("utf-8")[: NAME_BYTES - 1].ljust(NAME_BYTES, b"\0")


def _encode_sender(name: str, app: Version, natnet: Version) -> bytes:
    return _SENDER.pack(_name_field(name), *Version.of(app), *Version.of(natnet))


def _encode_connect(m: Connect, _: Layout | None) -> bytes:
    payload = _encode_sender(m.client_name, m.client_version, m.natnet_version)
    if m.bitstream_version is not None:
        payload += bytes([m.subscribed_data_only, *Version.of(m.bitstream_version)]) + b"\0"
    return payload


def _encode_server_info(m: ServerInfo, _: Layout | None) -> bytes:
    payload = _encode_sender(m.app_name, m.app_version, m.natnet_version)
    if m.has_connection_info:
        try:
            group = [int(part) for part in m.multicast_group.split(".")]
            payload += _CONNECTION.pack(m.hires_clock_hz, m.data_port, m.multicast, *group)
        except (ValueError, struct.error) as err:
            raise ValueError(f"server info: cannot encode {m!r}: {err}") from err
    return payload


def _text(text: str) -> bytes:
    return text.encode("utf-8") + b"\0"


def _write_rigid_body(w: _Writer, body: RigidBody, lay: Layout) -> None:
    w.pack(_BODY_HEAD, body.body_id, *body.position, *body.orientation_xyzw)
    if lay.rigid_body_markers:
        w.i32(len(body.markers))
        w.vec3s([m.position for m in body.markers])
        w.many("i", [m.marker_id for m in body.markers])
        w.many("f", [m.size for m in body.markers])
    w.f32(body.mean_error)
    if lay.rigid_body_params:
        w.u16(body.params)


def _write_labeled_marker(w: _Writer, marker: LabeledMarker, lay: Layout) -> None:
    w.u32(marker.label)
    w.vec3(marker.position)
    w.f32(marker.size)
    if lay.marker_params:
        w.u16(marker.params)
    if lay.residual:
        w.f32(marker.residual)


def _write_marker_set(w: _Writer, ms: MarkerSet, _: Layout) -> None:
    w.cstr(ms.name)
    w.i32(len(ms.positions))
    w.vec3s(ms.positions)


def _write_vec3(w: _Writer, v: Vec3, _: Layout) -> None:
    w.vec3(v)


def _write_skeleton(w: _Writer, s: Skeleton, lay: Layout) -> None:
    w.i32(s.skeleton_id)
    w.i32(len(s.bones))
    for bone in s.bones:
        _write_rigid_body(w, bone, lay)


def _write_asset(w: _Writer, a: Asset, lay: Layout) -> None:
    w.i32(a.asset_id)
    w.i32(len(a.rigid_bodies))
    for body in a.rigid_bodies:
        _write_rigid_body(w, body, lay)
    w.i32(len(a.markers))
    for marker in a.markers:
        _write_labeled_marker(w, marker, lay)


def _write_analog(w: _Writer, d: AnalogData, _: Layout) -> None:
    w.i32(d.device_id)
    w.i32(len(d.channels))
    for channel in d.channels:
        w.i32(len(channel))
        w.many("f", channel)


def _write_section(
    w: _Writer, lay: Layout, items: Sequence[T], write: Callable[[_Writer, T, Layout], None]
) -> None:
    w.i32(len(items))
    at = w.placeholder() if lay.sizes else None
    for item in items:
        write(w, item, lay)
    if at is not None:
        w.patch_size(at)


def _encode_frame(f: Frame, lay: Layout | None) -> bytes:
    assert lay is not None
    w = _Writer()
    w.u32(f.frame_number)
    _write_section(w, lay, f.marker_sets, _write_marker_set)
    _write_section(w, lay, f.other_markers, _write_vec3)
    _write_section(w, lay, f.rigid_bodies, _write_rigid_body)
    _write_section(w, lay, f.skeletons, _write_skeleton)
    if lay.assets:
        _write_section(w, lay, f.assets, _write_asset)
    _write_section(w, lay, f.labeled_markers, _write_labeled_marker)
    if lay.force_plates:
        _write_section(w, lay, f.force_plates, _write_analog)
    if lay.devices:
        _write_section(w, lay, f.devices, _write_analog)
    if lay.latency:
        w.f32(f.legacy_timestamp_s)
    w.u32(f.timecode)
    w.u32(f.timecode_subframe)
    if lay.timestamp == "f32":
        w.f32(f.timestamp_s)
    elif lay.timestamp == "f64":
        w.f64(f.timestamp_s)
    if lay.hires_stamps:
        w.u64(f.stamp_camera_mid_exposure)
        w.u64(f.stamp_data_received)
        w.u64(f.stamp_transmit)
    if lay.precision_stamp:
        w.u32(f.precision_timestamp_s)
        w.u32(f.precision_timestamp_frac)
    if lay.frame_params:
        w.u16(f.params)
    w.i32(0)  # end of data
    return bytes(w.out)


def _write_rigid_body_description(w: _Writer, d: RigidBodyDescription, lay: Layout) -> None:
    w.cstr(d.name)
    w.i32(d.body_id)
    w.i32(d.parent_id)
    w.vec3(d.offset)
    if lay.description_markers:
        n = len(d.marker_positions)
        labels = list(d.marker_labels) or [0] * n
        names = list(d.marker_names) or [f"Marker{i + 1}" for i in range(n)]
        if len(labels) != n or len(names) != n:
            raise ValueError(f"rigid body {d.name!r}: marker positions, labels, names differ")
        w.i32(n)
        w.vec3s(d.marker_positions)
        w.many("i", labels)
        if lay.description_marker_names:
            for name in names:
                w.cstr(name)


def _write_description(w: _Writer, d: Description, lay: Layout) -> None:
    if isinstance(d, MarkerSetDescription):
        w.cstr(d.name)
        w.i32(len(d.marker_names))
        for name in d.marker_names:
            w.cstr(name)
    elif isinstance(d, RigidBodyDescription):
        _write_rigid_body_description(w, d, lay)
    elif isinstance(d, SkeletonDescription):
        w.cstr(d.name)
        w.i32(d.skeleton_id)
        w.i32(len(d.bones))
        for bone in d.bones:
            _write_rigid_body_description(w, bone, lay)
    else:
        w.out += d.data


def _encode_model_definitions(m: ModelDefinitions, lay: Layout | None) -> bytes:
    assert lay is not None
    w = _Writer()
    w.i32(len(m.descriptions))
    for d in m.descriptions:
        w.i32(d.kind)
        at = w.placeholder() if lay.sizes else None
        _write_description(w, d, lay)
        if at is not None:
            w.patch_size(at)
    return bytes(w.out)


def encode(message: Message, version: "Version | Sequence[int] | None" = None) -> bytes:
    """Encode one message as a datagram (header included).

    Fields a version does not carry are left out (see the module's layout table).

    Args:
        message: any message object of this module.
        version: the NatNet version to write frames and model definitions in.

    Raises:
        ValueError: a frame or model definition without a version, values out of range for
            their fields, or a payload over 65535 bytes.
        UnknownVersionError: a version this codec does not know.
    """
    lay = None
    if isinstance(message, Frame | ModelDefinitions):
        if version is None:
            raise ValueError(f"{type(message).__name__} needs a NatNet version to encode")
        lay = layout(version)
    payload: bytes
    if isinstance(message, Connect):  # also Discovery
        payload = _encode_connect(message, lay)
    elif isinstance(message, ServerInfo):
        payload = _encode_server_info(message, lay)
    elif isinstance(message, Frame):
        payload = _encode_frame(message, lay)
    elif isinstance(message, ModelDefinitions):
        payload = _encode_model_definitions(message, lay)
    elif isinstance(message, Request):
        payload = _text(message.command)
    elif isinstance(message, MessageString):
        payload = _text(message.text)
    elif isinstance(message, Response | UnrecognizedRequest | UnknownMessage):
        payload = message.payload
    elif isinstance(message, EchoRequest):
        payload = _U64.pack(message.client_stamp)
    elif isinstance(message, EchoResponse):
        payload = _U64.pack(message.client_stamp) + _U64.pack(message.server_stamp)
    else:  # the empty requests
        payload = b""
    return encode_packet(message.message_id, payload)


# --- a receiver's decoder -----------------------------------------------------------------------


@dataclass
class PacketDecoder:
    """Decodes one server's datagrams with its NatNet version; never raises.

    What it cannot decode it counts in ``malformed`` and logs in one line (at most one warning a
    second; the rest at debug level, with the number skipped in the next warning).

    Attributes:
        version: the server's NatNet version (``None`` until SERVERINFO has arrived).
        name: prefix of the log lines (the device name).
    """

    version: Version | None = None
    name: str = "natnet"
    malformed: int = 0
    last_error: str = ""
    _last_warning: float = field(default=-1e9, repr=False)
    _quiet: int = field(default=0, repr=False)

    def decode(self, datagram: bytes, *, source: str = "", strict: bool = True) -> Message | None:
        """The message, or ``None`` (counted and logged) if the datagram cannot be decoded."""
        try:
            return decode(datagram, self.version, strict=strict)
        except NatNetError as err:
            self.reject(f"{err}", source=source)
            return None

    def reject(self, reason: str, *, source: str = "") -> None:
        """Count and log one datagram that cannot be used."""
        self.malformed += 1
        self.last_error = reason
        origin = f" from {source}" if source else ""
        now = time.monotonic()
        if now - self._last_warning >= 1.0:
            more = f" ({self._quiet} more since the last report)" if self._quiet else ""
            log.warning("%s: malformed NatNet datagram%s: %s%s", self.name, origin, reason, more)
            self._last_warning, self._quiet = now, 0
        else:
            self._quiet += 1
            log.debug("%s: malformed NatNet datagram%s: %s", self.name, origin, reason)
