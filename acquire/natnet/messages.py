"""The NatNet messages as dataclasses: what :mod:`.decode` returns and :mod:`.encode` takes.

Every message class has a ``message_id`` (its :class:`MessageId`); :data:`Message` is their
union. Frames and model definitions hold what their NatNet version carries and leave the rest 0
or empty (the table in the package docstring says which version carries what).
"""

import enum
import struct
from dataclasses import dataclass
from typing import ClassVar

from lbds.acquire.natnet.layouts import CLIENT_NATNET_VERSION, CLIENT_VERSION, Version

Vec3 = tuple[float, float, float]
Quat = tuple[float, float, float, float]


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
        """The payload as a NUL-terminated string."""
        return self.payload.split(b"\0", 1)[0].decode("utf-8", "replace")

    def as_int(self) -> int:
        """The payload's first 4 bytes as an ``i32``."""
        return int.from_bytes(self.payload[:4], "little", signed=True)

    def as_float(self) -> float:
        """The payload's first 4 bytes as an ``f32`` (zero-padded when shorter)."""
        return float(struct.unpack("<f", self.payload[:4].ljust(4, b"\0"))[0])


@dataclass(frozen=True)
class MessageString:
    """NAT_MESSAGESTRING: free text from the server."""

    message_id: ClassVar[int] = MessageId.MESSAGESTRING
    text: str


@dataclass(frozen=True)
class RequestModelDef:
    """NAT_REQUEST_MODELDEF: asks the server for its model definitions."""

    message_id: ClassVar[int] = MessageId.REQUEST_MODELDEF


@dataclass(frozen=True)
class RequestFrameOfData:
    """NAT_REQUEST_FRAMEOFDATA: asks the server for its current frame."""

    message_id: ClassVar[int] = MessageId.REQUEST_FRAMEOFDATA


@dataclass(frozen=True)
class KeepAlive:
    """NAT_KEEPALIVE: keeps a unicast subscription alive."""

    message_id: ClassVar[int] = MessageId.KEEPALIVE


@dataclass(frozen=True)
class Disconnect:
    """NAT_DISCONNECT: the client leaves."""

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
    """A named marker set of a frame: its markers' positions."""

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
        """Bit 0 of ``params``: Motive tracks the body in this frame."""
        return bool(self.params & 0x01)


@dataclass(frozen=True)
class Skeleton:
    """A skeleton of a frame: its bones, laid out as rigid bodies."""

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
        """The marker ``marker_id`` of model ``model_id`` (each masked to 16 bits)."""
        return cls(
            (model_id & 0xFFFF) << 16 | (marker_id & 0xFFFF), position, size, params, residual
        )

    @property
    def model_id(self) -> int:
        """The model (rigid body, skeleton …) the marker belongs to; 0 if unlabeled."""
        return self.label >> 16 & 0xFFFF

    @property
    def marker_id(self) -> int:
        """The marker's number within its model."""
        return self.label & 0xFFFF

    @property
    def occluded(self) -> bool:
        """Bit 0 of ``params``: the marker was not seen in this frame."""
        return bool(self.params & 0x01)

    @property
    def point_cloud_solved(self) -> bool:
        """Bit 1 of ``params``: its position comes from the point cloud."""
        return bool(self.params & 0x02)

    @property
    def model_solved(self) -> bool:
        """Bit 2 of ``params``: its position comes from the model."""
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

    Fields a version does not carry are 0 / empty (see the layout table of
    :mod:`lbds.acquire.natnet`).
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
        """Bit 0 of ``params``: Motive is recording."""
        return bool(self.params & 0x01)

    @property
    def tracked_models_changed(self) -> bool:
        """Bit 1 of ``params``: the tracked models changed (ask for MODELDEF)."""
        return bool(self.params & 0x02)


# --- model definitions --------------------------------------------------------------------------


@dataclass(frozen=True)
class MarkerSetDescription:
    """A marker set's definition: its markers' names."""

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
    """A skeleton's definition: its bones, described as rigid bodies."""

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
        """The rigid-body descriptions, in order."""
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
