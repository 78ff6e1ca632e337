"""Recordings as others read them: rosbags (not lbds) opens what lbds writes."""

from pathlib import Path

import numpy as np
import pytest
from rosbags.highlevel import AnyReader

from lbds.schemas.errors import RecordingError
from lbds.schemas.recording.reader import Recording, describe

EXPECTED_TYPES = {
    "/camera/image_raw": "sensor_msgs/msg/Image",
    "/camera/frame_info": "lbds_msgs/msg/CameraFrameInfo",
    "/fog": "lbds_msgs/msg/FogSample",
    "/imu/raw": "lbds_msgs/msg/Gx1RawSample",
    "/mocap/frame": "lbds_msgs/msg/NatNetFrame",
    "/mocap/SensoRHex/pose": "geometry_msgs/msg/PoseStamped",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
}


def _read_with_rosbags(path: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    with AnyReader([path]) as reader:
        for connection, log_time, raw in reader.messages():
            message = reader.deserialize(raw, connection.msgtype)
            out.setdefault(connection.topic, []).append((connection.msgtype, log_time, message))
    return out


def test_rosbags_reads_every_topic_with_its_type_and_values(robot_run) -> None:
    streams = _read_with_rosbags(robot_run.recording)
    assert {topic: items[0][0] for topic, items in streams.items()} == EXPECTED_TYPES

    images = [m for _, _, m in streams["/camera/image_raw"]]
    assert all(
        (m.width, m.height, m.encoding, m.step) == (1280, 960, "mono8", 1280) for m in images
    )
    assert all(m.data.size == 1280 * 960 for m in images)
    assert len(images) == len(robot_run.truth["frames"])

    fog = [m for _, _, m in streams["/fog"]]
    counts = np.array([m.angle_counts for m in fog])
    assert np.allclose(np.array([m.angle_rad for m in fog]), counts * 1e-7)
    assert np.all(np.diff([m.counter_unwrapped for m in fog]) == 1)

    # header.stamp is the host receive time, the same as MCAP log_time
    for _, log_time, m in streams["/imu/raw"][:50]:
        assert m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec == log_time

    frames = [m for _, _, m in streams["/mocap/frame"]]
    numbers = np.array([m.frame_number for m in frames])
    assert np.all(np.diff(numbers) >= 1)
    mocap_truth = robot_run.truth["mocap"]
    assert len(frames) == mocap_truth["frames_sent"] - mocap_truth["frames_dropped"]
    body = frames[0].rigid_bodies[0]
    assert (body.name, body.tracking_valid, len(frames[0].labeled_markers)) == (
        "SensoRHex",
        True,
        11,
    )
    assert frames[0].hires_clock_hz == 3_312_787


def test_lbds_reader_agrees_with_rosbags_on_counts(robot_run) -> None:
    streams = _read_with_rosbags(robot_run.recording)
    with Recording(robot_run.recording) as recording:
        info = describe(recording)
    assert {t["topic"]: t["messages"] for t in info["topics"]} == {
        topic: len(items) for topic, items in streams.items()
    }
    assert info["metadata"]["lbds.run"]["source"] == "simulated"
    gains = info["metadata"]["lbds.rig"]["devices"]["imu"]["gain_scales"]
    assert set(gains) == {"gyro", "accel", "mag"}


def test_truncated_recording_is_refused_with_a_clear_error(robot_run, tmp_path: Path) -> None:
    data = robot_run.recording.read_bytes()
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(data[: len(data) // 2])
    with pytest.raises(RecordingError, match=r"broken\.mcap: truncated .*lbds recover"):
        Recording(broken)


def test_foreign_file_is_refused(tmp_path: Path) -> None:
    other = tmp_path / "photo.mcap"
    other.write_bytes(b"\x89PNG\r\n\x1a\n" + bytes(100))
    with pytest.raises(RecordingError, match="not an MCAP file"):
        Recording(other)
    with pytest.raises(RecordingError, match="cannot open"):
        Recording(tmp_path / "missing.mcap")
