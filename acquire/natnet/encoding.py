"""Messages → NatNet datagrams: :func:`encode` (the emulated Motive server and the tests use it).

Dataclasses in, bytes out; no sockets. Frames and model definitions are written in the layout of
the NatNet version asked for, walking the same field tables as the decoder.
"""

import contextlib
import struct
from collections.abc import Callable, Iterator, Sequence
from typing import Any, TypeVar

from lbds.acquire.natnet.layouts import (
    BODY_HEAD,
    CONNECTION,
    HEADER,
    I32,
    MAX_PAYLOAD,
    NAME_BYTES,
    SENDER,
    U32,
    U64,
    VEC3,
    Field,
    Layout,
    Version,
    layout,
)
from lbds.acquire.natnet.messages import (
    AnalogData,
    Asset,
    Connect,
    Description,
    EchoRequest,
    EchoResponse,
    Frame,
    LabeledMarker,
    MarkerSet,
    MarkerSetDescription,
    Message,
    MessageString,
    ModelDefinitions,
    Request,
    Response,
    RigidBody,
    RigidBodyDescription,
    ServerInfo,
    Skeleton,
    SkeletonDescription,
    UnknownMessage,
    UnrecognizedRequest,
    Vec3,
)

T = TypeVar("T")


class _Writer:
    """Appends little-endian fields to a payload; a value out of its field's range: ValueError."""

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
        self.pack(I32, value)

    def u32(self, value: int) -> None:
        self.pack(U32, value)

    def vec3(self, value: Sequence[float]) -> None:
        self.pack(VEC3, *value)

    def vec3s(self, values: Sequence[Sequence[float]]) -> None:
        self.many("f", [c for v in values for c in v])

    def cstr(self, text: str) -> None:
        raw = text.encode("utf-8")
        if b"\0" in raw:
            raise ValueError(f"string {text!r} contains a NUL")
        self.out += raw + b"\0"

    def record(self, item: object, fields: Sequence[Field]) -> None:
        """The fields' values, taken from the attributes of ``item``."""
        for f in fields:
            value = getattr(item, f.name)
            if f.width == 1:
                self.pack(f.st, value)
            else:
                self.pack(f.st, *value)

    @contextlib.contextmanager
    def sized(self, sized: bool) -> Iterator[None]:
        """With ``sized`` (NatNet 4.1), the ``u32`` byte size of what the block writes, first."""
        at = len(self.out)
        if sized:
            self.out += bytes(U32.size)
        yield
        if sized:
            U32.pack_into(self.out, at, len(self.out) - at - U32.size)


def _write_items(
    w: _Writer,
    lay: Layout,
    items: Sequence[T],
    write: Callable[[_Writer, T, Layout], None],
    *,
    sized: bool = False,
) -> None:
    """The count, with ``sized`` the items' byte size (NatNet 4.1 sections), and the items."""
    w.i32(len(items))
    with w.sized(sized):
        for item in items:
            write(w, item, lay)


def _write_name(w: _Writer, name: str, _: Layout) -> None:
    w.cstr(name)


def encode_packet(message_id: int, payload: bytes | bytearray = b"") -> bytes:
    """A datagram: the 4-byte header and the payload.

    Raises:
        ValueError: the payload exceeds NatNet's 65535 bytes.
    """
    if len(payload) > MAX_PAYLOAD:
        raise ValueError(f"NatNet payloads hold at most {MAX_PAYLOAD} bytes, not {len(payload)}")
    return HEADER.pack(message_id, len(payload)) + bytes(payload)


def encode(message: Message, version: "Version | Sequence[int] | None" = None) -> bytes:
    """Encode one message as a datagram (header included).

    Fields a version does not carry are left out (see the layout table of
    :mod:`lbds.acquire.natnet`).

    Args:
        message: any message object of this package.
        version: the NatNet version to write frames and model definitions in.

    Raises:
        ValueError: a frame or model definition without a version, values out of range for
            their fields, or a payload over 65535 bytes.
        UnknownVersionError: a version this codec does not know.
    """
    payload: bytes
    if isinstance(message, Frame | ModelDefinitions):
        if version is None:
            raise ValueError(f"{type(message).__name__} needs a NatNet version to encode")
        lay = layout(version)
        if isinstance(message, Frame):
            payload = _encode_frame(message, lay)
        else:
            payload = _encode_model_definitions(message, lay)
    elif isinstance(message, Connect):  # also Discovery
        payload = _encode_connect(message)
    elif isinstance(message, ServerInfo):
        payload = _encode_server_info(message)
    elif isinstance(message, Request):
        payload = _text(message.command)
    elif isinstance(message, MessageString):
        payload = _text(message.text)
    elif isinstance(message, Response | UnrecognizedRequest | UnknownMessage):
        payload = message.payload
    elif isinstance(message, EchoRequest):
        payload = U64.pack(message.client_stamp)
    elif isinstance(message, EchoResponse):
        payload = U64.pack(message.client_stamp) + U64.pack(message.server_stamp)
    else:  # the empty requests
        payload = b""
    return encode_packet(message.message_id, payload)


# --- the messages without a version ---------------------------------------------------------


def _text(text: str) -> bytes:
    return text.encode("utf-8") + b"\0"


def _encode_sender(name: str, app: Version, natnet: Version) -> bytes:
    """``sSender``: the name in its 256-byte field (cut to 255 bytes), the two versions."""
    raw = name.encode("utf-8")[: NAME_BYTES - 1].ljust(NAME_BYTES, b"\0")
    return SENDER.pack(raw, *Version.of(app), *Version.of(natnet))


def _encode_connect(m: Connect) -> bytes:
    payload = _encode_sender(m.client_name, m.client_version, m.natnet_version)
    if m.bitstream_version is not None:
        payload += bytes([m.subscribed_data_only, *Version.of(m.bitstream_version)]) + b"\0"
    return payload


def _encode_server_info(m: ServerInfo) -> bytes:
    payload = _encode_sender(m.app_name, m.app_version, m.natnet_version)
    if m.has_connection_info:
        try:
            group = [int(part) for part in m.multicast_group.split(".")]
            payload += CONNECTION.pack(m.hires_clock_hz, m.data_port, m.multicast, *group)
        except (ValueError, struct.error) as err:
            raise ValueError(f"server info: cannot encode {m!r}: {err}") from err
    return payload


# --- frames ---------------------------------------------------------------------------------


def _write_marker_set(w: _Writer, ms: MarkerSet, _: Layout) -> None:
    w.cstr(ms.name)
    w.i32(len(ms.positions))
    w.vec3s(ms.positions)


def _write_vec3(w: _Writer, v: Vec3, _: Layout) -> None:
    w.vec3(v)


def _write_rigid_body(w: _Writer, body: RigidBody, lay: Layout) -> None:
    w.pack(BODY_HEAD, body.body_id, *body.position, *body.orientation_xyzw)
    if lay.rigid_body_markers:
        w.i32(len(body.markers))
        w.vec3s([m.position for m in body.markers])
        w.many("i", [m.marker_id for m in body.markers])
        w.many("f", [m.size for m in body.markers])
    w.record(body, lay.rigid_body_tail)


def _write_skeleton(w: _Writer, s: Skeleton, lay: Layout) -> None:
    w.i32(s.skeleton_id)
    _write_items(w, lay, s.bones, _write_rigid_body)


def _write_labeled_marker(w: _Writer, marker: LabeledMarker, lay: Layout) -> None:
    w.record(marker, lay.labeled_marker_fields)


def _write_asset(w: _Writer, a: Asset, lay: Layout) -> None:
    w.i32(a.asset_id)
    _write_items(w, lay, a.rigid_bodies, _write_rigid_body)
    _write_items(w, lay, a.markers, _write_labeled_marker)


def _write_channel(w: _Writer, channel: Sequence[float], _: Layout) -> None:
    w.i32(len(channel))
    w.many("f", channel)


def _write_analog(w: _Writer, d: AnalogData, lay: Layout) -> None:
    w.i32(d.device_id)
    _write_items(w, lay, d.channels, _write_channel)


#: Per frame section, the item's writer.
_SECTIONS: dict[str, Callable[[_Writer, Any, Layout], None]] = {
    "marker_sets": _write_marker_set,
    "other_markers": _write_vec3,
    "rigid_bodies": _write_rigid_body,
    "skeletons": _write_skeleton,
    "assets": _write_asset,
    "labeled_markers": _write_labeled_marker,
    "force_plates": _write_analog,
    "devices": _write_analog,
}


def _encode_frame(f: Frame, lay: Layout) -> bytes:
    w = _Writer()
    w.u32(f.frame_number)
    for name in lay.frame_sections:
        _write_items(w, lay, getattr(f, name), _SECTIONS[name], sized=lay.sizes)
    w.record(f, lay.frame_tail)
    w.i32(0)  # end of data
    return bytes(w.out)


# --- model definitions ----------------------------------------------------------------------


def _write_marker_set_description(w: _Writer, d: MarkerSetDescription, lay: Layout) -> None:
    w.cstr(d.name)
    _write_items(w, lay, d.marker_names, _write_name)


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


def _write_skeleton_description(w: _Writer, d: SkeletonDescription, lay: Layout) -> None:
    w.cstr(d.name)
    w.i32(d.skeleton_id)
    _write_items(w, lay, d.bones, _write_rigid_body_description)


def _write_description(w: _Writer, d: Description, lay: Layout) -> None:
    w.i32(d.kind)
    with w.sized(lay.sizes):
        if isinstance(d, MarkerSetDescription):
            _write_marker_set_description(w, d, lay)
        elif isinstance(d, RigidBodyDescription):
            _write_rigid_body_description(w, d, lay)
        elif isinstance(d, SkeletonDescription):
            _write_skeleton_description(w, d, lay)
        else:
            w.out += d.data


def _encode_model_definitions(m: ModelDefinitions, lay: Layout) -> bytes:
    w = _Writer()
    _write_items(w, lay, m.descriptions, _write_description)
    return bytes(w.out)
