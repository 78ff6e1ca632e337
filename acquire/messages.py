"""Build the ROS 2 messages of an lbds recording from device samples.

The recorder's backends and the virtual rig both call these, so a simulated recording and a real
one are the same bytes for the same samples. Messages are plain dicts in the shape of the
``.msg`` definitions in ``schemas/ros2``.
"""

from collections.abc import Sequence
from typing import Any

from lbds.schemas.recording.writer import header

Vector3 = Sequence[float]


def image(
    *, host_ns: int, width: int, height: int, encoding: str, data: bytes, frame_id: str
) -> dict[str, Any]:
    """``sensor_msgs/msg/Image`` (8-bit encodings: mono8, rgb8, bayer_rggb8)."""
    channels = 3 if encoding in ("rgb8", "bgr8") else 1
    return {
        "header": header(host_ns, frame_id),
        "height": height,
        "width": width,
        "encoding": encoding,
        "is_bigendian": 0,
        "step": width * channels,
        "data": data,
    }


def camera_frame_info(
    *,
    host_ns: int,
    frame_id: int,
    device_timestamp: int,
    timestamp_tick_hz: int,
    exposure_s: float,
    gain_db: float,
    frame_rate_hz: float,
    trigger_mode: str,
    pixel_format: str,
    incomplete: bool = False,
    missing_packets: int = 0,
) -> dict[str, Any]:
    """``lbds_msgs/msg/CameraFrameInfo``; the system timestamp is the host receive time."""
    return {
        "header": header(host_ns, "camera_optical"),
        "frame_id": frame_id,
        "device_timestamp": device_timestamp,
        "timestamp_tick_hz": timestamp_tick_hz,
        "system_timestamp_ns": host_ns,
        "exposure_s": exposure_s,
        "gain_db": gain_db,
        "frame_rate_hz": frame_rate_hz,
        "trigger_mode": trigger_mode,
        "pixel_format": pixel_format,
        "incomplete": incomplete,
        "missing_packets": missing_packets,
    }


def fog_sample(
    *,
    host_ns: int,
    counter: int,
    counter_unwrapped: int,
    angle_counts: Sequence[int],
    angle_rad: Vector3,
    checksum_ok: bool = True,
) -> dict[str, Any]:
    """``lbds_msgs/msg/FogSample``."""
    return {
        "header": header(host_ns, "fog"),
        "counter": counter,
        "counter_unwrapped": counter_unwrapped,
        "angle_counts": list(angle_counts),
        "angle_rad": list(angle_rad),
        "checksum_ok": checksum_ok,
    }


def gx1_raw_sample(
    *,
    host_ns: int,
    timer_ticks: int,
    timer_ticks_unwrapped: int,
    mag_counts: Sequence[int],
    accel_counts: Sequence[int],
    gyro_counts: Sequence[int],
    magnetic_field_gauss: Vector3,
    acceleration_g: Vector3,
    angular_velocity_rad_s: Vector3,
    command: int = 0x01,
    checksum_ok: bool = True,
) -> dict[str, Any]:
    """``lbds_msgs/msg/Gx1RawSample``."""
    return {
        "header": header(host_ns, "imu"),
        "command": command,
        "timer_ticks": timer_ticks,
        "timer_ticks_unwrapped": timer_ticks_unwrapped,
        "mag_counts": list(mag_counts),
        "accel_counts": list(accel_counts),
        "gyro_counts": list(gyro_counts),
        "magnetic_field_gauss": list(magnetic_field_gauss),
        "acceleration_g": list(acceleration_g),
        "angular_velocity_rad_s": list(angular_velocity_rad_s),
        "checksum_ok": checksum_ok,
    }


def point(xyz: Vector3) -> dict[str, float]:
    return {"x": float(xyz[0]), "y": float(xyz[1]), "z": float(xyz[2])}


def quaternion(xyzw: Sequence[float]) -> dict[str, float]:
    return {"x": float(xyzw[0]), "y": float(xyzw[1]), "z": float(xyzw[2]), "w": float(xyzw[3])}


def natnet_rigid_body(
    *,
    body_id: int,
    name: str,
    position: Vector3,
    orientation_xyzw: Sequence[float],
    mean_error: float,
    tracking_valid: bool,
) -> dict[str, Any]:
    """``lbds_msgs/msg/NatNetRigidBody``."""
    return {
        "id": body_id,
        "name": name,
        "position": point(position),
        "orientation": quaternion(orientation_xyzw),
        "mean_error": mean_error,
        "tracking_valid": tracking_valid,
    }


def natnet_marker(
    *,
    model_id: int,
    marker_id: int,
    position: Vector3,
    size: float,
    params: int = 0,
    residual: float = 0.0,
) -> dict[str, Any]:
    """``lbds_msgs/msg/NatNetMarker``."""
    return {
        "model_id": model_id,
        "marker_id": marker_id,
        "position": point(position),
        "size": size,
        "params": params,
        "residual": residual,
    }


def natnet_frame(
    *,
    host_ns: int,
    natnet_version: str,
    frame_number: int,
    timestamp_s: float,
    stamp_camera_mid_exposure: int,
    stamp_data_received: int,
    stamp_transmit: int,
    hires_clock_hz: int,
    rigid_bodies: list[dict[str, Any]],
    labeled_markers: list[dict[str, Any]],
    timecode: int = 0,
    timecode_subframe: int = 0,
    params: int = 0,
) -> dict[str, Any]:
    """``lbds_msgs/msg/NatNetFrame``."""
    return {
        "header": header(host_ns, "mocap_world"),
        "natnet_version": natnet_version,
        "frame_number": frame_number,
        "timecode": timecode,
        "timecode_subframe": timecode_subframe,
        "timestamp_s": timestamp_s,
        "stamp_camera_mid_exposure": stamp_camera_mid_exposure,
        "stamp_data_received": stamp_data_received,
        "stamp_transmit": stamp_transmit,
        "hires_clock_hz": hires_clock_hz,
        "params": params,
        "rigid_bodies": rigid_bodies,
        "labeled_markers": labeled_markers,
    }


def pose_stamped(
    *, host_ns: int, position: Vector3, orientation_xyzw: Sequence[float]
) -> dict[str, Any]:
    """``geometry_msgs/msg/PoseStamped`` in Motive's world frame."""
    return {
        "header": header(host_ns, "mocap_world"),
        "pose": {"position": point(position), "orientation": quaternion(orientation_xyzw)},
    }


def rail_encoder_sample(
    *,
    host_ns: int,
    sample_index: int,
    counts: int,
    position_m: float,
    velocity_setpoint_m_s: float,
    trigger_count: int,
) -> dict[str, Any]:
    """``lbds_msgs/msg/RailEncoderSample``."""
    return {
        "header": header(host_ns, "rail"),
        "sample_index": sample_index,
        "counts": counts,
        "position_m": position_m,
        "velocity_setpoint_m_s": velocity_setpoint_m_s,
        "trigger_count": trigger_count,
    }


def diagnostic_array(*, host_ns: int, statuses: list[dict[str, Any]]) -> dict[str, Any]:
    """``diagnostic_msgs/msg/DiagnosticArray``."""
    return {"header": header(host_ns, ""), "status": statuses}


def diagnostic_status(
    *, name: str, hardware_id: str, values: dict[str, Any], level: int = 0, message: str = "OK"
) -> dict[str, Any]:
    """``diagnostic_msgs/msg/DiagnosticStatus`` with its values as strings."""
    return {
        "level": level,
        "name": name,
        "message": message,
        "hardware_id": hardware_id,
        "values": [{"key": k, "value": str(v)} for k, v in values.items()],
    }
