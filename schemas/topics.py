"""The topics of an lbds recording: one per stream, each with its ROS 2 message type.

Every message has two stamps (docs/architecture.md, "Time"): MCAP ``log_time`` is the host receive
time in integer nanoseconds on the recorder's one clock (also in ``header.stamp``); MCAP
``publish_time`` is the device's own time converted with its nominal rate, in nanoseconds of device
time. The raw device stamp (ticks, counters, frame numbers) stays in the message itself."""

from dataclasses import dataclass


@dataclass(frozen=True)
class Topic:
    """One stream of a recording."""

    name: str
    type_name: str
    description: str


CAMERA_IMAGE = Topic(
    "/camera/image_raw",
    "sensor_msgs/msg/Image",
    "camera frames; MCAP sequence = camera frame id",
)
CAMERA_INFO = Topic(
    "/camera/frame_info",
    "lbds_msgs/msg/CameraFrameInfo",
    "per frame: device timestamp ticks, system timestamp, frame id, exposure, gain, trigger",
)
FOG = Topic(
    "/fog", "lbds_msgs/msg/FogSample", "FOG integrated angles, raw counts and sample counter"
)
IMU = Topic(
    "/imu/raw",
    "lbds_msgs/msg/Gx1RawSample",
    "3DM-GX1 raw gyro/accel/mag counts, scaled values and timer ticks",
)
MOCAP_FRAME = Topic(
    "/mocap/frame",
    "lbds_msgs/msg/NatNetFrame",
    "NatNet frames: rigid bodies (tracking-valid flag), labeled markers, Motive timing",
)
RAIL = Topic(
    "/rail/encoder",
    "lbds_msgs/msg/RailEncoderSample",
    "rail cart encoder counts, position, speed set-point, camera trigger count",
)
DIAGNOSTICS = Topic(
    "/diagnostics",
    "diagnostic_msgs/msg/DiagnosticArray",
    "once a second per device: rate, device-side and recorder-side losses",
)

STREAMS: tuple[Topic, ...] = (CAMERA_IMAGE, CAMERA_INFO, FOG, IMU, MOCAP_FRAME, RAIL, DIAGNOSTICS)

# A camera's own per-frame orientation records (an imported GoPro clip's CORI and IORI).
CAMERA_ORIENTATION = Topic(
    "/camera/orientation",
    "geometry_msgs/msg/QuaternionStamped",
    "per frame: the camera body's orientation since the clip began, as the camera estimated it "
    "(GoPro CORI); header.stamp = the frame's stamp",
)
IMAGE_ORIENTATION = Topic(
    "/camera/image_orientation",
    "geometry_msgs/msg/QuaternionStamped",
    "per frame: the image's rotation relative to the camera body, the in-camera stabilisation "
    "(GoPro IORI; identity: none); header.stamp = the frame's stamp",
)


def mocap_pose(body: str) -> Topic:
    """The standard-type pose topic of one rigid body, for viewers that know no lbds messages."""
    return Topic(
        f"/mocap/{body}/pose",
        "geometry_msgs/msg/PoseStamped",
        f"pose of rigid body {body!r} (copy of /mocap/frame for standard viewers)",
    )


# Names of the metadata records (MCAP Metadata; every value is JSON text).
META_RIG = "lbds.rig"
META_CALIBRATION = "lbds.calibration"
META_RUN = "lbds.run"
META_PART = "lbds.part"  # a part of a recording in parts: its recording's id and its part number
