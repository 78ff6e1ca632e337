"""CDR encoding of lbds messages (plain dicts shaped like the ``.msg`` definitions).

The encoder is rosbags' generated serializer over a type store built from ``schemas/ros2``: about
ten times faster than a dynamic encoder, which matters at 600 FOG samples and 120 NatNet frames a
second. Reading uses an independent decoder (mcap-ros2-support), so the two check each other.
"""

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
_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4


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


def encode(type_name: str, message: dict[str, Any]) -> bytes:
    """CDR bytes (little-endian, with the 4-byte encapsulation header) of one message."""
    store = typestore()
    return bytes(store.serialize_cdr(_build(store, type_name, message), type_name))
