"""The compiled CDR encoder gives rosbags' serializer's bytes, for every lbds message type."""

import struct
from typing import Any

import hypothesis.strategies as st
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings

from lbds.acquire import messages
from lbds.schemas.cdr import encode, rosbags_encode, typestore

_BASE, _NAME, _ARRAY, _SEQUENCE = 1, 2, 3, 4
_INTS = {
    "byte": (-128, 127), "char": (0, 255), "int8": (-128, 127), "uint8": (0, 255),
    "int16": (-(2**15), 2**15 - 1), "uint16": (0, 2**16 - 1), "int32": (-(2**31), 2**31 - 1),
    "uint32": (0, 2**32 - 1), "int64": (-(2**63), 2**63 - 1), "uint64": (0, 2**64 - 1),
}  # fmt: skip
TYPES = sorted(typestore().fielddefs)


def primitive(name: str) -> st.SearchStrategy[Any]:
    if name == "bool":
        return st.booleans()
    if name == "string":
        return st.text(max_size=12)
    if name == "float32":
        return st.floats(width=32)
    if name == "float64":
        return st.floats()
    low, high = _INTS[name]
    return st.integers(low, high)


def value(node: int, detail: Any) -> st.SearchStrategy[Any]:
    if node == _BASE:
        return primitive(detail[0])
    if node == _NAME:
        return message(detail)
    (inner_node, inner), length = detail
    item = value(inner_node, inner)
    if node == _ARRAY:
        return st.lists(item, min_size=length, max_size=length)
    if inner_node == _BASE and inner[0] in ("uint8", "byte"):
        return st.binary(max_size=40) | st.lists(item, max_size=6)
    return st.lists(item, max_size=4)


def message(type_name: str) -> st.SearchStrategy[dict[str, Any]]:
    fields = typestore().fielddefs[type_name][1]
    return st.fixed_dictionaries({name: value(node, detail) for name, (node, detail) in fields})


@pytest.mark.parametrize("type_name", TYPES)
@settings(max_examples=30, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_encode_gives_the_bytes_of_rosbags_serializer(type_name: str, data: st.DataObject) -> None:
    msg = data.draw(message(type_name))
    assert encode(type_name, msg) == rosbags_encode(type_name, msg)


def test_image_data_as_a_numpy_array_is_the_same_bytes() -> None:
    pixels = np.arange(24, dtype=np.uint8).reshape(4, 6)
    as_array = messages.image(host_ns=1, width=6, height=4, encoding="mono8", data=pixels,  # type: ignore[arg-type]
                              frame_id="camera_optical")  # fmt: skip
    as_bytes = {**as_array, "data": pixels.tobytes()}
    assert encode("sensor_msgs/msg/Image", as_array) == rosbags_encode(
        "sensor_msgs/msg/Image", as_bytes
    )


def test_a_fixed_array_of_the_wrong_length_is_refused() -> None:
    sample = messages.fog_sample(host_ns=1, counter=1, counter_unwrapped=1, angle_counts=[1, 2],
                                 angle_rad=[0.0, 0.0, 0.0])  # fmt: skip
    with pytest.raises(struct.error, match="array of 3 values, got 2"):
        encode("lbds_msgs/msg/FogSample", sample)


def test_a_value_out_of_its_fields_range_is_refused() -> None:
    sample = messages.fog_sample(host_ns=1, counter=70_000, counter_unwrapped=1,
                                 angle_counts=[1, 2, 3], angle_rad=[0.0, 0.0, 0.0])  # fmt: skip
    with pytest.raises(struct.error):
        encode("lbds_msgs/msg/FogSample", sample)
