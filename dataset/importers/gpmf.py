"""GoPro's GPMF telemetry: KLV bytes → keys, values and streams (pure functions, no I/O).

The format (GoPro's gpmf-parser, ``docs/README.md``): every item is a KLV triple, all big-endian:
a four-character key (FourCC), one type character, one byte of structure size (bytes per
sample), a u16 repeat (samples), then ``size × repeat`` bytes of value padded to a multiple of
4 bytes. Type 0 nests: the value is itself KLV items (``DEVC`` a device, ``STRM`` one of its
streams). The types:

====  ============================  ====  ====================================
b     int8                          B     uint8
s     int16                         S     uint16
l     int32                         L     uint32
j     int64                         J     uint64
f     float32                       d     float64
q     Q15.16 fixed point (32-bit)   Q     Q31.32 fixed point (64-bit)
c     ASCII text                    U     UTC date ``yymmddhhmmss.sss`` (16 bytes)
F     FourCC                        G     128-bit id (16 bytes)
?     a struct laid out by the stream's ``TYPE`` (e.g. ``"SSffff"``, ``"f[8]L"``)
====  ============================  ====  ====================================

A sample of ``size`` bytes holds ``size / sizeof(type)`` elements (``GYRO 's' 6 n``: n samples of
3 int16). Inside a ``STRM``, the items before the data modify it ("sticky" properties, repeated
in every payload): ``STNM`` its name, ``SCAL`` the divisor (one, or one per element), ``SIUN`` /
``UNIT`` its units, ``TYPE`` a struct's layout, ``STMP`` the first sample's time in µs,
``TSMP`` the samples delivered since the recording began, ``ORIN`` / ``ORIO`` / ``MTRX`` the
axes (:mod:`lbds.dataset.importers.gopro`). :func:`payload_streams` returns each stream's data
item with its properties and its values divided by ``SCAL``.
"""

import logging
import re
import struct
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

#: Type character → (numpy big-endian dtype, element bytes) of the numeric types.
NUMERIC: dict[str, tuple[str, int]] = {
    "b": (">i1", 1), "B": ("u1", 1), "s": (">i2", 2), "S": (">u2", 2), "l": (">i4", 4),
    "L": (">u4", 4), "j": (">i8", 8), "J": (">u8", 8), "f": (">f4", 4), "d": (">f8", 8),
    "q": (">i4", 4), "Q": (">i8", 8),
}  # fmt: skip
#: Fixed-point types → their divisor.
FIXED_POINT = {"q": 65536.0, "Q": 4294967296.0}
#: Element bytes of the non-numeric types.
OTHER_SIZES = {"c": 1, "U": 16, "F": 4, "G": 16}
#: Keys that describe a stream's data rather than being it (module docstring).
PROPERTIES = frozenset(
    {"STNM", "RMRK", "SCAL", "SIUN", "UNIT", "TYPE", "TSMP", "TIMO", "EMPT", "STMP", "ORIN",
     "ORIO", "MTRX", "TMPC", "TICK", "TOCK", "QUAN", "DVID", "DVNM"}
)  # fmt: skip
#: A nested item's type character.
NESTED = "\0"


@dataclass(frozen=True)
class Klv:
    """One KLV item (module docstring).

    Attributes:
        key: the FourCC (``DEVC``, ``GYRO``, …).
        type: the type character (:data:`NESTED` for a container).
        size: bytes per sample.
        repeat: samples.
        value: the ``size × repeat`` value bytes, without the padding.
        children: a container's items (empty for any other type).
    """

    key: str
    type: str
    size: int
    repeat: int
    value: bytes = field(repr=False)
    children: tuple["Klv", ...] = field(default=(), repr=False)


def parse(data: bytes, *, depth: int = 0) -> tuple[Klv, ...]:
    """The KLV items in ``data``, containers parsed into their children.

    Args:
        data: whole KLV items (a GPMF payload, or a container's value).
        depth: the nesting level (for the error messages).

    Raises:
        InputError: an item whose header or value does not fit the bytes left, a key that is
            not four printable characters, or nesting deeper than 8 levels (garbage).
    """
    if depth > 8:
        raise InputError("GPMF nested more than 8 levels deep (not GPMF data)")
    items: list[Klv] = []
    position = 0
    while position < len(data):
        if len(data) - position < 8:
            if not any(data[position:]):  # trailing zero padding
                break
            raise InputError(
                f"GPMF truncated at byte {position}: {len(data) - position} bytes where an "
                "8-byte item header should be"
            )
        key_bytes, type_byte, size, repeat = struct.unpack_from(">4scBH", data, position)
        if key_bytes == b"\0\0\0\0":  # a writer's zero padding up to the payload's end
            break
        if not all(32 <= byte < 127 for byte in key_bytes):
            raise InputError(f"GPMF garbled at byte {position}: key {key_bytes!r} is not a FourCC")
        key, kind = key_bytes.decode("ascii"), type_byte.decode("latin-1")
        length = size * repeat
        padded = (length + 3) & ~3
        start = position + 8
        if start + length > len(data):
            raise InputError(
                f"GPMF {key} at byte {position}: its value of {size} × {repeat} bytes runs past "
                f"the end of the data ({len(data) - start} bytes left; truncated)"
            )
        value = bytes(data[start : start + length])
        children = parse(value, depth=depth + 1) if kind == NESTED else ()
        items.append(Klv(key, kind, size, repeat, value, children))
        position = start + padded
    return tuple(items)


def _element_size(item: Klv) -> int:
    if item.type in NUMERIC:
        return NUMERIC[item.type][1]
    if item.type in OTHER_SIZES:
        return OTHER_SIZES[item.type]
    raise InputError(f"GPMF {item.key}: type {item.type!r} is not a GPMF value type")


def numbers(item: Klv) -> NDArray[np.float64]:
    """(repeat, elements) the values of a numeric item as floats (fixed point divided out).

    Raises:
        InputError: not a numeric type, or a sample size that is not whole elements.
    """
    if item.type not in NUMERIC:
        raise InputError(f"GPMF {item.key}: type {item.type!r} is not numeric")
    dtype, width = NUMERIC[item.type]
    if item.size == 0 or item.size % width:
        raise InputError(
            f"GPMF {item.key}: a {item.size}-byte sample is not whole {width}-byte elements "
            f"of type {item.type!r}"
        )
    values = np.frombuffer(item.value, dtype=dtype).astype(np.float64)
    values = values.reshape(item.repeat, item.size // width)
    return values / FIXED_POINT[item.type] if item.type in FIXED_POINT else values


def integers(item: Klv) -> NDArray[np.int64]:
    """(repeat, elements) the values of an integer item (``b B s S l L j J``), exact.

    Raises:
        InputError: not an integer type, or a sample size that is not whole elements.
    """
    if item.type not in "bBsSlLjJ":
        raise InputError(f"GPMF {item.key}: type {item.type!r} is not an integer type")
    dtype, width = NUMERIC[item.type]
    if item.size == 0 or item.size % width:
        raise InputError(f"GPMF {item.key}: a {item.size}-byte sample is not whole elements")
    values = np.frombuffer(item.value, dtype=dtype).astype(np.int64)
    return values.reshape(item.repeat, item.size // width)


def text(item: Klv) -> list[str]:
    """The strings of a text item: ``c`` (one string when the size is 1, else one per sample),
    ``U`` dates, ``F`` FourCCs; NUL padding stripped.

    Raises:
        InputError: another type.
    """
    if item.type == "c" and item.size == 1:
        return [item.value.split(b"\0", 1)[0].decode("latin-1")]
    if item.type in ("c", "U", "F"):
        width = item.size if item.type == "c" else _element_size(item)
        chunks = [item.value[k : k + width] for k in range(0, len(item.value), width)]
        return [chunk.split(b"\0", 1)[0].decode("latin-1") for chunk in chunks]
    raise InputError(f"GPMF {item.key}: type {item.type!r} is not text")


def struct_layout(type_string: str) -> list[str]:
    """The element types of a ``TYPE`` string, arrays expanded (``"f[2]L"`` → ``f f L``).

    Raises:
        InputError: a character that is not a GPMF type, or a bad ``[n]``.
    """
    layout: list[str] = []
    for match in re.finditer(r"(.)(?:\[(\d*)\])?", type_string.rstrip("\0")):
        kind, count = match.group(1), match.group(2)
        if kind not in NUMERIC and kind not in OTHER_SIZES:
            raise InputError(f"GPMF TYPE {type_string!r}: {kind!r} is not a GPMF value type")
        if count == "":
            raise InputError(f"GPMF TYPE {type_string!r}: an array without a length")
        layout.extend([kind] * (int(count) if count else 1))
    return layout


def structs(item: Klv, type_string: str) -> list[tuple[float | str, ...]]:
    """The samples of a complex (``?``) item laid out by its ``TYPE`` string: per sample, one
    value per element (numbers as floats, fixed point divided out; ``c``/``F``/``U`` as text).

    Raises:
        InputError: the layout's size is not the item's sample size.
    """
    layout = struct_layout(type_string)
    sizes = [NUMERIC[k][1] if k in NUMERIC else OTHER_SIZES[k] for k in layout]
    if sum(sizes) != item.size:
        raise InputError(
            f"GPMF {item.key}: TYPE {type_string!r} lays out {sum(sizes)} bytes, its samples "
            f"are {item.size}"
        )
    samples: list[tuple[float | str, ...]] = []
    for sample in range(item.repeat):
        position = sample * item.size
        values: list[float | str] = []
        for kind, width in zip(layout, sizes, strict=True):
            raw = item.value[position : position + width]
            if kind in NUMERIC:
                number = float(np.frombuffer(raw, dtype=NUMERIC[kind][0])[0])
                values.append(number / FIXED_POINT[kind] if kind in FIXED_POINT else number)
            else:
                values.append(raw.split(b"\0", 1)[0].decode("latin-1"))
            position += width
        samples.append(tuple(values))
    return samples


@dataclass(frozen=True)
class Stream:
    """One ``STRM`` of one payload: its data item, its properties and its scaled values.

    Attributes:
        device: the enclosing ``DEVC``'s ``DVNM`` ("" without one).
        key: the data items' FourCC (``GYRO``, ``SHUT``, ``CORI``): the stream's last key that
            is not one of :data:`PROPERTIES`.
        name: ``STNM`` ("" without one).
        items: the data items (one, or one per sample time where a stream repeats its key:
            ``SCEN``, ``FACE``).
        properties: the stream's other items by key (``SCAL``, ``ORIN``, ``MTRX``, …).
        values: (samples, elements) numeric data divided by ``SCAL`` (float64), the items'
            samples one after the other; (0, 0) for text or struct data.
        stamp_us: ``STMP``, the first sample's time in µs (None without one).
        total: ``TSMP``, samples delivered since the recording began (None without one).
    """

    device: str
    key: str
    name: str
    items: tuple[Klv, ...] = field(repr=False)
    properties: dict[str, Klv] = field(repr=False)
    values: NDArray[np.float64] = field(repr=False)
    stamp_us: int | None
    total: int | None

    def property_text(self, key: str) -> str | None:
        """A text property (``ORIN``, ``SIUN``), None when the stream has none."""
        item = self.properties.get(key)
        return None if item is None else "".join(text(item))


def _scaled(item: Klv, scale: Klv | None) -> NDArray[np.float64]:
    if item.type not in NUMERIC:
        return np.zeros((0, 0))
    values = numbers(item)
    if scale is None:
        return values
    divisor = numbers(scale).reshape(-1)
    if divisor.size not in (1, values.shape[1]) or not np.all(divisor != 0):
        raise InputError(
            f"GPMF {item.key}: SCAL of {divisor.size} values (zero or not one per element of "
            f"{values.shape[1]})"
        )
    return values / divisor


def _first_integer(item: Klv) -> int:
    values = integers(item)
    if values.size == 0:
        raise InputError(f"GPMF {item.key}: no value")
    return int(values[0, 0])


def _stream(device: str, strm: Klv) -> Stream | None:
    children = strm.children
    data = [child for child in children if child.key not in PROPERTIES]
    if not data:
        return None
    key = data[-1].key
    items = tuple(child for child in children if child.key == key)
    properties = {child.key: child for child in children if child.key != key}
    scale = properties.get("SCAL")
    scaled = [_scaled(item, scale) for item in items]
    if len({values.shape[1] for values in scaled}) > 1:
        raise InputError(f"GPMF {key}: its items have different numbers of elements")
    values = scaled[0] if len(scaled) == 1 else np.concatenate(scaled)
    stamp = properties.get("STMP")
    total = properties.get("TSMP")
    name = properties.get("STNM")
    return Stream(
        device=device, key=key, name="" if name is None else "".join(text(name)),
        items=items, properties=properties, values=values,
        stamp_us=None if stamp is None else _first_integer(stamp),
        total=None if total is None else _first_integer(total),
    )  # fmt: skip


def payload_streams(payload: bytes) -> list[Stream]:
    """Every stream of one GPMF payload (one MP4 sample of the ``gpmd`` track), in file order.

    Raises:
        InputError: the payload is not GPMF (truncated, garbled, an item of a bad type or size).
    """
    streams: list[Stream] = []
    for top in parse(payload):
        if top.key != "DEVC" or top.type != NESTED:
            continue
        names = [child for child in top.children if child.key == "DVNM"]
        device = "".join(text(names[0])) if names else ""
        for strm in top.children:
            if strm.key == "STRM" and strm.type == NESTED:
                stream = _stream(device, strm)
                if stream is not None:
                    streams.append(stream)
    return streams
