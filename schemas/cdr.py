"""CDR encoding of lbds messages (plain dicts shaped like the ``.msg`` definitions).

:func:`encode` runs one function compiled per message type from its ``.msg`` definition: the
fixed-size fields between two variable-size ones (strings, sequences) are packed by one
precompiled :class:`struct.Struct`, chosen among eight by the byte offset modulo 8 at which they
start (CDR aligns each primitive to its size, counted from the end of the encapsulation header,
so a run's padding depends only on that residue). It gives the same bytes as rosbags' generic
serializer (:func:`rosbags_encode`, kept as the reference the tests compare against) at a
fraction of its cost: the recorder encodes each sample where it is made, at up to thousands a
second. Reading uses an independent decoder (mcap-ros2-support), so the two check each other.
"""

import struct
from collections.abc import Callable
from functools import cache
from typing import Any, cast

import numpy as np
from rosbags.typesys import Stores, get_types_from_msg, get_typestore
from rosbags.typesys.store import Typestore

from lbds.schemas import MSG_DIR

_NUMPY_TYPES = {
    "bool": np.bool_, "byte": np.uint8, "char": np.uint8, "int8": np.int8, "uint8": np.uint8,
    "int16": np.int16, "uint16": np.uint16, "int32": np.int32, "uint32": np.uint32,
    "int64": np.int64, "uint64": np.uint64, "float32": np.float32, "float64": np.float64,
}  # fmt: skip
_STRUCT_CODES = {  # as rosbags packs them (a `byte` signed)
    "bool": "?", "byte": "b", "char": "B", "int8": "b", "uint8": "B", "int16": "h",
    "uint16": "H", "int32": "i", "uint32": "I", "int64": "q", "uint64": "Q", "float32": "f",
    "float64": "d",
}  # fmt: skip
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4
_ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR, little-endian
_COUNT = struct.Struct("<I")

Encoder = Callable[[Any, list[Any], int], int]


@cache
def typestore() -> Typestore:
    """A type store holding every message definition under ``schemas/ros2``."""
    store = get_typestore(Stores.EMPTY)
    types: dict[str, Any] = {}
    for path in sorted(MSG_DIR.glob("*/msg/*.msg")):
        name = f"{path.parent.parent.name}/msg/{path.stem}"
        types.update(get_types_from_msg(path.read_text(), name))
    store.register(types)
    return store


def encode(type_name: str, message: dict[str, Any]) -> bytes:
    """CDR bytes (little-endian, with the 4-byte encapsulation header) of one message.

    Raises:
        KeyError: a field is missing, or ``type_name`` is not an lbds message type.
        struct.error: a value does not fit its field (or a fixed array has the wrong length).
    """
    parts: list[Any] = [_ENCAPSULATION]
    _compiled(type_name)(message, parts, 0)
    return b"".join(parts)


def rosbags_encode(type_name: str, message: dict[str, Any]) -> bytes:
    """The same bytes through rosbags' generic serializer: the reference :func:`encode` meets."""
    store = typestore()
    return bytes(store.serialize_cdr(_build(store, type_name, message), type_name))


# --- the compiler -------------------------------------------------------------------------------


class _Run:
    """Consecutive fixed-size primitives: their struct codes, sizes and value expressions."""

    def __init__(self) -> None:
        self.fields: list[tuple[str, int]] = []  # (struct code, size) per primitive
        self.values: list[str] = []  # Python expressions, in order (``*x`` for an array)

    def structs(self) -> tuple[struct.Struct, ...]:
        """One struct per start offset modulo 8, with CDR's padding before each primitive."""
        out = []
        for start in range(8):
            offset, codes = start, ["<"]
            for code, size in self.fields:
                pad = -offset % size
                codes.append("x" * pad + code)
                offset += pad + size
            out.append(struct.Struct("".join(codes)))
        return tuple(out)


@cache
def _compiled(type_name: str) -> Encoder:
    """The encoder of ``type_name``: ``f(message, parts, pos) -> pos`` appending to ``parts``."""
    store = typestore()
    lines = ["def encode(m, parts, pos):"]
    namespace: dict[str, Any] = {"_COUNT": _COUNT, "np": np}
    run = _Run()

    def close_run() -> None:
        nonlocal run
        if run.fields:
            name = f"_RUN{len(namespace)}"
            namespace[name] = run.structs()
            lines.append(f"    s = {name}[pos & 7]")
            lines.append(f"    parts.append(s.pack({', '.join(run.values)}))")
            lines.append("    pos += s.size")
        run = _Run()

    def count(expression: str, *, align: int = 4) -> None:
        """A uint32 (string length or sequence count), aligned to 4."""
        lines.append(f"    pad = -pos % {align}")
        lines.append(f"    parts.append(bytes(pad) + _COUNT.pack({expression}))")
        lines.append("    pos += pad + 4")

    def string(expression: str) -> None:
        lines.append(f"    b = {expression}.encode() + b'\\0'")
        count("len(b)")
        lines.append("    parts.append(b)")
        lines.append("    pos += len(b)")

    def nested(sub: str, expression: str) -> None:
        name = f"_ENC{len(namespace)}"
        namespace[name] = _Deferred(sub)
        lines.append(f"    pos = {name}({expression}, parts, pos)")

    def field(node: int, detail: Any, expression: str) -> None:
        if node == _BASE:
            if detail[0] == "string":
                close_run()
                string(expression)
            else:
                code = _STRUCT_CODES[detail[0]]
                run.fields.append((code, struct.calcsize(code)))
                run.values.append(expression)
        elif node == _NAME:
            if _is_fixed(store, detail):
                for name, (sub_node, sub_detail) in store.fielddefs[detail][1]:
                    field(sub_node, sub_detail, f"{expression}[{name!r}]")
            else:
                close_run()
                nested(detail, expression)
        elif node == _ARRAY:
            (inner_node, inner), length = detail
            if inner_node == _BASE and inner[0] != "string":
                code = _STRUCT_CODES[inner[0]]
                run.fields.extend([(code, struct.calcsize(code))] * length)
                run.values.append(f"*_fixed({expression}, {length})")
            else:
                for index in range(length):
                    field(inner_node, inner, f"{expression}[{index}]")
        else:  # a sequence
            (inner_node, inner), _ = detail
            close_run()
            lines.append(f"    v = {expression}")
            if inner_node == _BASE and inner[0] != "string":  # one flat buffer, no copy of bytes
                dtype = np.dtype(_NUMPY_TYPES[inner[0]]).newbyteorder("<")
                lines.append(f"    v = _flat(v, {dtype.str!r})")
            count("len(v)")
            if inner_node == _BASE and inner[0] == "string":
                lines.append("    for item in v:")
                lines.append("        pos = _STRING(item, parts, pos)")
            elif inner_node == _BASE:
                size = np.dtype(_NUMPY_TYPES[inner[0]]).itemsize
                if size > 1:
                    lines.append(f"    if len(v) and pos % {size}:")
                    lines.append(f"        parts.append(bytes(-pos % {size}))")
                    lines.append(f"        pos += -pos % {size}")
                lines.append("    parts.append(v)")
                lines.append(f"    pos += len(v) * {size}")
            else:
                name = f"_ENC{len(namespace)}"
                namespace[name] = _Deferred(inner)
                lines.append("    for item in v:")
                lines.append(f"        pos = {name}(item, parts, pos)")

    for name, (node, detail) in store.fielddefs[type_name][1]:
        field(node, cast(Any, detail), f"m[{name!r}]")
    close_run()
    lines.append("    return pos")
    namespace["_fixed"] = _fixed
    namespace["_flat"] = _flat
    namespace["_STRING"] = _string
    exec("\n".join(lines), namespace)  # the source is built above from .msg definitions
    return cast(Encoder, namespace["encode"])


class _Deferred:
    """A nested type's encoder, compiled at its first use (types may refer to each other)."""

    def __init__(self, type_name: str) -> None:
        self.type_name = type_name

    def __call__(self, message: Any, parts: list[Any], pos: int) -> int:
        return _compiled(self.type_name)(message, parts, pos)


def _string(value: str, parts: list[Any], pos: int) -> int:
    data = value.encode() + b"\0"
    pad = -pos % 4
    parts.append(bytes(pad) + _COUNT.pack(len(data)))
    parts.append(data)
    return pos + pad + 4 + len(data)


def _fixed(values: Any, length: int) -> Any:
    if len(values) != length:
        raise struct.error(f"expected an array of {length} values, got {len(values)}")
    return values


def _flat(values: Any, dtype: str) -> Any:
    """A sequence's values as one flat buffer: bytes as they are, anything else through numpy."""
    if dtype == "|u1" and isinstance(values, bytes | bytearray):
        return values
    return np.ascontiguousarray(values, dtype=dtype).reshape(-1)


def _is_fixed(store: Typestore, type_name: str) -> bool:
    """True when every field of ``type_name`` has a fixed size (no string, no sequence)."""
    for _, (node, detail) in store.fielddefs[type_name][1]:
        detail = cast(Any, detail)
        if (node == _BASE and detail[0] == "string") or node == _SEQUENCE:
            return False
        if node == _NAME and not _is_fixed(store, detail):
            return False
        if node == _ARRAY:
            (inner_node, inner), _ = detail
            if inner_node == _BASE and inner[0] == "string":
                return False
            if inner_node == _NAME and not _is_fixed(store, inner):
                return False
    return True


def _build(store: Typestore, type_name: str, value: dict[str, Any]) -> Any:
    _, fields = store.fielddefs[type_name]
    kwargs: dict[str, Any] = {}
    for name, (node, detail) in fields:
        detail = cast(Any, detail)  # rosbags' field descriptors are a union of tuple shapes
        item = value[name]
        if node == _BASE:
            kwargs[name] = item
        elif node == _NAME:
            kwargs[name] = _build(store, detail, item)
        else:
            (inner_node, inner), _length = detail
            if inner_node == _NAME:
                kwargs[name] = [_build(store, inner, x) for x in item]
            elif inner[0] == "string":
                kwargs[name] = list(item)
            elif isinstance(item, bytes | bytearray):
                kwargs[name] = np.frombuffer(item, dtype=_NUMPY_TYPES[inner[0]])
            else:
                kwargs[name] = np.asarray(item, dtype=_NUMPY_TYPES[inner[0]])
    return store.types[type_name](**kwargs)
