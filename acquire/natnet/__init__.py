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
in ``tests/data/fixtures/natnet-3.0``, which decodes exactly to OptiTrack's SampleClient output.
Skeleton bones below 3.0 follow the official Python client (the same layout as rigid bodies); no
real capture with skeletons or force plates was available.

Anything the decoder cannot read raises :class:`MalformedPacketError` (or
:class:`UnknownVersionError`), both :class:`NatNetError`; it never raises anything else and never
allocates more than the datagram holds. :class:`PacketDecoder` wraps that for a receiver: it
counts and logs instead.

The package, by job: :mod:`.layouts` (versions, what each carries, the fixed-size fields),
:mod:`.messages` (the message dataclasses and :class:`MessageId`), :mod:`.decoding` (bytes →
messages), :mod:`.encoding` (messages → bytes), :mod:`.receiver` (:class:`PacketDecoder`) and
:mod:`.errors`. Everything public is importable from ``lbds.acquire.natnet`` itself.
"""

from lbds.acquire.natnet.decoding import T as T
from lbds.acquire.natnet.decoding import decode, split_packet
from lbds.acquire.natnet.encoding import encode, encode_packet
from lbds.acquire.natnet.errors import MalformedPacketError, NatNetError, UnknownVersionError
from lbds.acquire.natnet.layouts import (
    CLIENT_NATNET_VERSION,
    CLIENT_VERSION,
    COMMAND_PORT,
    DATA_PORT,
    KNOWN_VERSIONS,
    MAX_PAYLOAD,
    MULTICAST_GROUP,
    NAME_BYTES,
    Layout,
    Version,
    layout,
)
from lbds.acquire.natnet.messages import (
    AnalogData,
    Asset,
    Connect,
    Description,
    Disconnect,
    Discovery,
    EchoRequest,
    EchoResponse,
    Frame,
    KeepAlive,
    LabeledMarker,
    MarkerSet,
    MarkerSetDescription,
    Message,
    MessageId,
    MessageString,
    ModelDefinitions,
    OpaqueDescription,
    Quat,
    Request,
    RequestFrameOfData,
    RequestModelDef,
    Response,
    RigidBody,
    RigidBodyDescription,
    RigidBodyMarker,
    ServerInfo,
    Skeleton,
    SkeletonDescription,
    UnknownMessage,
    UnrecognizedRequest,
    Vec3,
)
from lbds.acquire.natnet.receiver import PacketDecoder
from lbds.acquire.natnet.receiver import log as log

__all__ = [
    "CLIENT_NATNET_VERSION",
    "CLIENT_VERSION",
    "COMMAND_PORT",
    "DATA_PORT",
    "KNOWN_VERSIONS",
    "MAX_PAYLOAD",
    "MULTICAST_GROUP",
    "NAME_BYTES",
    "AnalogData",
    "Asset",
    "Connect",
    "Description",
    "Disconnect",
    "Discovery",
    "EchoRequest",
    "EchoResponse",
    "Frame",
    "KeepAlive",
    "LabeledMarker",
    "Layout",
    "MalformedPacketError",
    "MarkerSet",
    "MarkerSetDescription",
    "Message",
    "MessageId",
    "MessageString",
    "ModelDefinitions",
    "NatNetError",
    "OpaqueDescription",
    "PacketDecoder",
    "Quat",
    "Request",
    "RequestFrameOfData",
    "RequestModelDef",
    "Response",
    "RigidBody",
    "RigidBodyDescription",
    "RigidBodyMarker",
    "ServerInfo",
    "Skeleton",
    "SkeletonDescription",
    "UnknownMessage",
    "UnknownVersionError",
    "UnrecognizedRequest",
    "Vec3",
    "Version",
    "decode",
    "encode",
    "encode_packet",
    "layout",
    "split_packet",
]
