"""Message builders: every dict they build encodes as its topic's CDR type and decodes back."""

from typing import Any

import pytest
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory

from lbds.acquire import messages
from lbds.schemas import msg_definition, topics
from lbds.schemas.cdr import encode

CASES: list[tuple[topics.Topic, dict[str, Any]]] = [
    (
        topics.CAMERA_IMAGE,
        messages.image(host_ns=1_500_000_000_123, width=4, height=2, encoding="rgb8",
                       data=bytes(range(24)), frame_id="camera_optical"),
    ),
    (
        topics.CAMERA_INFO,
        messages.camera_frame_info(host_ns=7, frame_id=3, device_timestamp=10**12,
                                   timestamp_tick_hz=10**9, exposure_s=0.03, gain_db=0.0,
                                   frame_rate_hz=15.0, trigger_mode="free_run",
                                   pixel_format="Mono8"),
    ),
    (
        topics.IMU,
        messages.gx1_raw_sample(host_ns=9, timer_ticks=65535, timer_ticks_unwrapped=65536 + 65535,
                                mag_counts=[1, 2, 3], accel_counts=[-4, 5, -6],
                                gyro_counts=[7, -8, 9], magnetic_field_gauss=[0.1, 0.2, 0.3],
                                acceleration_g=[0.0, 0.0, -1.0],
                                angular_velocity_rad_s=[0.01, -0.02, 0.03]),
    ),
]  # fmt: skip


@pytest.mark.parametrize(("topic", "message"), CASES, ids=[t.name for t, _ in CASES])
def test_builders_round_trip_through_cdr(topic: topics.Topic, message: dict[str, Any]) -> None:
    schema = Schema(id=1, name=topic.type_name, encoding="ros2msg",
                    data=msg_definition(topic.type_name).encode())  # fmt: skip
    decoded = DecoderFactory().decoder_for("cdr", schema)(encode(topic.type_name, message))
    for key, value in message.items():
        if key == "header":
            assert (
                decoded.header.stamp.sec * 10**9 + decoded.header.stamp.nanosec
                == value["stamp"]["sec"] * 10**9 + value["stamp"]["nanosec"]
            )
        elif key == "data":
            assert bytes(decoded.data) == value
        else:
            got = getattr(decoded, key)
            assert (list(got) if isinstance(value, list) else got) == pytest.approx(value), key


def test_image_step_counts_the_channels() -> None:
    assert messages.image(host_ns=0, width=5, height=1, encoding="rgb8", data=b"\0" * 15,
                          frame_id="c")["step"] == 15  # fmt: skip
    assert messages.image(host_ns=0, width=5, height=1, encoding="mono8", data=b"\0" * 5,
                          frame_id="c")["step"] == 5  # fmt: skip
