"""NatNet datagrams → messages: :func:`decode` (:class:`.receiver.PacketDecoder` wraps it).

Bytes in, dataclasses out; no sockets. Every count is checked against the bytes left before
anything is allocated, and whatever does not fit raises :class:`MalformedPacketError` (or
:class:`UnknownVersionError`), both :class:`NatNetError`: nothing else.
"""

import functools
import struct
from collections.abc import Callable, Sequence
from typing import Any, TypeVar

from lbds.acquire.natnet.errors import MalformedPacketError, NatNetError, UnknownVersionError
from lbds.acquire.natnet.layouts import (
    BODY_HEAD,
    CONNECTION,
    HEADER,
    I32,
    SENDER,
    U32,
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

T = TypeVar("T")
C = TypeVar("C", bound=Connect)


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
        return int(self.unpack(I32)[0])

    def u32(self) -> int:
        return int(self.unpack(U32)[0])

    def vec3(self) -> Vec3:
        x, y, z = self.unpack(VEC3)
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

    def fits(self, what: str, n: int, min_item_bytes: int) -> int:
        """``n`` (a count just read), checked against what is left (so garbage cannot allocate)."""
        if n < 0 or n * min_item_bytes > self.left:
            raise self.fail(f"{what} count {n} does not fit the {self.left} bytes left")
        return n

    def count(self, what: str, min_item_bytes: int) -> int:
        """A count field, checked against what is left."""
        return self.fits(what, self.i32(), min_item_bytes)

    def record(self, fields: Sequence[Field]) -> dict[str, Any]:
        """The fields, by name (the keyword arguments of their dataclass)."""
        values: dict[str, Any] = {}
        for f in fields:
            got = self.unpack(f.st)
            values[f.name] = got[0] if f.width == 1 else got
        return values

    def records(self, fields: tuple[Field, ...], n: int) -> list[dict[str, Any]]:
        """``n`` records of the same fields in a row, unpacked at once (what :meth:`record`
        returns for each)."""
        st, spans = _packed(fields)
        size = st.size * n
        if size > self.left:
            raise self.fail(f"truncated, {size} more bytes needed")
        view = memoryview(self.data)[self.pos : self.pos + size]
        self.pos += size
        return [
            {name: values[a] if b is None else values[a:b] for name, a, b in spans}
            for values in st.iter_unpack(view)
        ]

    def check_size(self, start: int, size: int | None, what: str) -> None:
        """Raise unless ``size`` (4.1; ``None`` below) is what was read from ``start`` on."""
        if size is not None and self.pos - start != size:
            raise self.fail(f"{what} declares {size} bytes but holds {self.pos - start}")


@functools.cache
def _packed(
    fields: tuple[Field, ...],
) -> tuple[struct.Struct, tuple[tuple[str, int, int | None], ...]]:
    """One struct for a record's fields, and where each field's values are in its tuple."""
    spans = []
    at = 0
    for f in fields:
        spans.append((f.name, at, None if f.width == 1 else at + f.width))
        at += f.width
    return struct.Struct("<" + "".join(f.st.format.lstrip("<=") for f in fields)), tuple(spans)


def _labeled_markers(r: _Reader, lay: Layout, *, sized: bool) -> tuple[LabeledMarker, ...]:
    """The labeled-marker section (count, 4.1's byte size, the records): all at once."""
    n = r.i32()
    size = r.u32() if sized else None
    r.fits("labeled marker", n, lay.labeled_marker_bytes)
    start = r.pos
    markers = tuple(LabeledMarker(**values) for values in r.records(lay.labeled_marker_fields, n))
    r.check_size(start, size, "labeled marker section")
    return markers


def _other_markers(r: _Reader, *, sized: bool) -> tuple[Vec3, ...]:
    """The unlabeled-marker section (count, 4.1's byte size, the positions): all at once."""
    n = r.i32()
    size = r.u32() if sized else None
    r.fits("other marker", n, 12)
    start = r.pos
    positions = r.vec3s(n)
    r.check_size(start, size, "other marker section")
    return positions


def _items(
    r: _Reader,
    lay: Layout,
    what: str,
    min_item_bytes: int,
    read: Callable[[_Reader, Layout], T],
    *,
    sized: bool = False,
) -> tuple[T, ...]:
    """A count, with ``sized`` the items' byte size (NatNet 4.1 sections), and the items."""
    n = r.i32()
    size = r.u32() if sized else None
    r.fits(what, n, min_item_bytes)
    start = r.pos
    items = tuple(read(r, lay) for _ in range(n))
    r.check_size(start, size, f"{what} section")
    return items


def _read_name(r: _Reader, _: Layout) -> str:
    return r.cstr()


def _cstr_field(raw: bytes) -> str:
    return raw.split(b"\0", 1)[0].decode("utf-8", "replace")


def split_packet(
    datagram: bytes | bytearray | memoryview, *, strict: bool = True
) -> tuple[int, bytes]:
    """The message id and payload of a datagram, checking the header's size field.

    Args:
        datagram: the UDP payload, header included.
        strict: also reject bytes after the declared payload (``False`` ignores them: the
            NatNet 4 SDK's Python client pads empty requests with a NUL).

    Raises:
        MalformedPacketError: shorter than the header, or its size field disagrees with its length.
    """
    data = bytes(datagram)
    if len(data) < HEADER.size:
        raise MalformedPacketError(
            f"datagram of {len(data)} bytes is shorter than the 4-byte header"
        )
    message_id, size = HEADER.unpack_from(data)
    body = len(data) - HEADER.size
    if body < size:
        raise MalformedPacketError(
            f"message {message_id}: truncated, header says {size} payload bytes, "
            f"datagram has {body}"
        )
    if body > size and strict:
        raise MalformedPacketError(
            f"message {message_id}: oversized, {body - size} bytes after the {size}-byte payload"
        )
    return message_id, data[HEADER.size : HEADER.size + size]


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


# --- the messages without a version ---------------------------------------------------------


def _decode_sender(payload: bytes) -> tuple[str, Version, Version, bytes]:
    """``sSender`` (name, application and NatNet versions), and the bytes after it."""
    name, *versions = SENDER.unpack_from(payload)
    return (
        _cstr_field(name),
        Version(*versions[:4]),
        Version(*versions[4:]),
        payload[SENDER.size :],
    )


def _connect_decoder(cls: type[C]) -> Callable[[bytes, Layout | None], C]:
    """The decoder of NAT_CONNECT or NAT_DISCOVERY (the same payload)."""

    def decode_connect(payload: bytes, _: Layout | None) -> C:
        if len(payload) < SENDER.size:
            # Older clients (and the SDK's PacketClient) send an empty or short NAT_CONNECT.
            return cls(_cstr_field(payload), Version(0), Version(0))
        name, app, natnet, rest = _decode_sender(payload)
        if len(rest) < 5:
            return cls(name, app, natnet)
        # NatNet 4 sConnectionOptions: bool subscribedDataOnly, u8 Bitstream[4]
        return cls(name, app, natnet, Version(*rest[1:5]), bool(rest[0]))

    return decode_connect


def _decode_server_info(payload: bytes, _: Layout | None) -> ServerInfo:
    if len(payload) < SENDER.size:
        raise MalformedPacketError(
            f"server info: undersized, {len(payload)} bytes where {SENDER.size} are the minimum"
        )
    name, app, natnet, rest = _decode_sender(payload)
    if len(rest) < CONNECTION.size:  # NatNet 2.x: sSender only
        return ServerInfo(name, app, natnet, has_connection_info=False)
    clock, port, multicast, *group = CONNECTION.unpack_from(rest)
    return ServerInfo(name, app, natnet, clock, port, multicast, ".".join(str(g) for g in group))


def _text_decoder(cls: Callable[[str], T]) -> Callable[[bytes, Layout | None], T]:
    """The decoder of a message holding one NUL-terminated string."""
    return lambda payload, _: cls(_cstr_field(payload))


def _raw_decoder(cls: Callable[[bytes], T]) -> Callable[[bytes, Layout | None], T]:
    """The decoder of a message that keeps its payload as it is."""
    return lambda payload, _: cls(payload)


def _empty_decoder(cls: Callable[[], T]) -> Callable[[bytes, Layout | None], T]:
    """The decoder of a message without content."""
    return lambda payload, _: cls()


def _stamps_decoder(
    cls: Callable[..., T], what: str, n: int
) -> Callable[[bytes, Layout | None], T]:
    """The decoder of a message holding ``n`` ``u64`` stamps."""
    st = struct.Struct(f"<{n}Q")

    def decode_stamps(payload: bytes, _: Layout | None) -> T:
        if len(payload) < st.size:
            raise MalformedPacketError(f"{what}: undersized, {len(payload)} of {st.size} bytes")
        return cls(*st.unpack_from(payload))

    return decode_stamps


# --- frames ---------------------------------------------------------------------------------


def _read_marker_set(r: _Reader, _: Layout) -> MarkerSet:
    name = r.cstr()
    return MarkerSet(name, r.vec3s(r.count("marker", 12)))


def _read_vec3(r: _Reader, _: Layout) -> Vec3:
    return r.vec3()


def _read_rigid_body(r: _Reader, lay: Layout) -> RigidBody:
    body_id, x, y, z, qx, qy, qz, qw = r.unpack(BODY_HEAD)
    markers: tuple[RigidBodyMarker, ...] = ()
    if lay.rigid_body_markers:
        n = r.count("rigid body marker", 20)
        positions, ids, sizes = r.vec3s(n), r.many("i", n), r.many("f", n)
        markers = tuple(map(RigidBodyMarker, positions, ids, sizes))
    tail = r.record(lay.rigid_body_tail)  # mean error; params from 2.6 (else 1: valid)
    return RigidBody(body_id, (x, y, z), (qx, qy, qz, qw), markers=markers, **tail)


def _read_skeleton(r: _Reader, lay: Layout) -> Skeleton:
    skeleton_id = r.i32()
    return Skeleton(
        skeleton_id, _items(r, lay, "skeleton bone", lay.rigid_body_bytes, _read_rigid_body)
    )


def _read_labeled_marker(r: _Reader, lay: Layout) -> LabeledMarker:
    return LabeledMarker(**r.record(lay.labeled_marker_fields))


def _read_asset(r: _Reader, lay: Layout) -> Asset:
    asset_id = r.i32()
    bodies = _items(r, lay, "asset rigid body", lay.rigid_body_bytes, _read_rigid_body)
    markers = _items(r, lay, "asset marker", lay.labeled_marker_bytes, _read_labeled_marker)
    return Asset(asset_id, bodies, markers)


def _read_channel(r: _Reader, _: Layout) -> tuple[float, ...]:
    return r.many("f", r.count("analog sample", 4))


def _read_analog(r: _Reader, lay: Layout) -> AnalogData:
    device_id = r.i32()
    return AnalogData(device_id, _items(r, lay, "analog channel", 4, _read_channel))


#: Per frame section: its name in errors, the least bytes an item takes, the item's reader.
_SECTIONS: dict[str, tuple[str, Callable[[Layout], int], Callable[[_Reader, Layout], Any]]] = {
    "marker_sets": ("marker set", lambda _: 5, _read_marker_set),
    "other_markers": ("other marker", lambda _: 12, _read_vec3),
    "rigid_bodies": ("rigid body", lambda lay: lay.rigid_body_bytes, _read_rigid_body),
    "skeletons": ("skeleton", lambda _: 8, _read_skeleton),
    "assets": ("asset", lambda _: 12, _read_asset),
    "labeled_markers": (
        "labeled marker",
        lambda lay: lay.labeled_marker_bytes,
        _read_labeled_marker,
    ),
    "force_plates": ("force plate", lambda _: 8, _read_analog),
    "devices": ("device", lambda _: 8, _read_analog),
}


def _decode_frame(payload: bytes, lay: Layout | None) -> Frame:
    assert lay is not None
    r = _Reader(payload, f"frame (NatNet {lay.version})")
    frame_number = r.u32()
    sections: dict[str, Any] = {}
    for name in lay.frame_sections:
        if name == "labeled_markers":  # the frame's most numerous records, all at once
            sections[name] = _labeled_markers(r, lay, sized=lay.sizes)
            continue
        if name == "other_markers":
            sections[name] = _other_markers(r, sized=lay.sizes)
            continue
        what, min_item_bytes, read = _SECTIONS[name]
        sections[name] = _items(r, lay, what, min_item_bytes(lay), read, sized=lay.sizes)
    tail = r.record(lay.frame_tail)
    if r.left == 4:
        eod = r.i32()
        if eod != 0:
            raise r.fail(f"end-of-data tag is {eod}, not 0")
    elif r.left:
        raise r.fail(f"{r.left} bytes left over after the frame (another NatNet version?)")
    return Frame(frame_number, **sections, **tail)


# --- model definitions ----------------------------------------------------------------------


def _read_marker_set_description(r: _Reader, lay: Layout) -> MarkerSetDescription:
    name = r.cstr()
    return MarkerSetDescription(name, _items(r, lay, "markerset marker name", 1, _read_name))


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
    bones = _items(r, lay, "skeleton bone description", 21, _read_rigid_body_description)
    return SkeletonDescription(name, skeleton_id, bones)


_DESCRIPTION_READERS: dict[int, Callable[[_Reader, Layout], Description]] = {
    0: _read_marker_set_description,
    1: _read_rigid_body_description,
    2: _read_skeleton_description,
}

_STRING = "string"

#: What the descriptions lbds does not use hold, to skip them below 4.1 (which gives their size):
#: byte counts, ``_STRING`` for a string, any other text for a count and that many strings.
_SKIPPED: dict[int, tuple[int | str, ...]] = {
    # force plate: id, serial number; width, length, origin, 12×12 calibration, 4 corners;
    # plate type, channel data type; channel names
    3: (4, _STRING, 4 * (2 + 3 + 144 + 12), 8, "force plate channel name"),
    # device: id, name, serial number; device type, channel data type; channel names
    4: (4, _STRING, _STRING, 8, "device channel name"),
    # camera: name; position, orientation
    5: (_STRING, 28),
}


def _skip(r: _Reader, lay: Layout, parts: tuple[int | str, ...]) -> None:
    for part in parts:
        if isinstance(part, int):
            r.take(part)
        elif part == _STRING:
            r.cstr()
        else:
            _items(r, lay, part, 1, _read_name)


def _read_description(r: _Reader, lay: Layout) -> Description:
    kind = r.i32()
    size = r.u32() if lay.sizes else None
    start = r.pos
    read = _DESCRIPTION_READERS.get(kind)
    description: Description
    if read is not None:
        description = read(r, lay)
    elif size is not None:
        description = OpaqueDescription(kind, r.take(size))
    elif kind in _SKIPPED:
        _skip(r, lay, _SKIPPED[kind])
        description = OpaqueDescription(kind, r.data[start : r.pos])
    else:
        raise r.fail(f"unknown description type {kind}, and NatNet {lay.version} gives no size")
    r.check_size(start, size, f"description type {kind}")
    return description


def _decode_model_definitions(payload: bytes, lay: Layout | None) -> ModelDefinitions:
    assert lay is not None
    r = _Reader(payload, f"model definitions (NatNet {lay.version})")
    descriptions = _items(r, lay, "description", 4 + 4 * lay.sizes + 1, _read_description)
    if r.left:
        raise r.fail(f"{r.left} bytes left over after the descriptions")
    return ModelDefinitions(descriptions)


_DECODERS: dict[int, Callable[[bytes, Layout | None], Message]] = {
    MessageId.CONNECT: _connect_decoder(Connect),
    MessageId.SERVERINFO: _decode_server_info,
    MessageId.REQUEST: _text_decoder(Request),
    MessageId.RESPONSE: _raw_decoder(Response),
    MessageId.REQUEST_MODELDEF: _empty_decoder(RequestModelDef),
    MessageId.MODELDEF: _decode_model_definitions,
    MessageId.REQUEST_FRAMEOFDATA: _empty_decoder(RequestFrameOfData),
    MessageId.FRAMEOFDATA: _decode_frame,
    MessageId.MESSAGESTRING: _text_decoder(MessageString),
    MessageId.DISCONNECT: _empty_decoder(Disconnect),
    MessageId.KEEPALIVE: _empty_decoder(KeepAlive),
    MessageId.ECHO_REQUEST: _stamps_decoder(EchoRequest, "echo request", 1),
    MessageId.ECHO_RESPONSE: _stamps_decoder(EchoResponse, "echo response", 2),
    MessageId.DISCOVERY: _connect_decoder(Discovery),
    MessageId.UNRECOGNIZED_REQUEST: _raw_decoder(UnrecognizedRequest),
}
