"""Others' ROS messages → lbds samples (pure functions, no I/O).

Each function takes one decoded message (a rosbags message object, ROS 1 or ROS 2 field names)
and returns what :class:`lbds.dataset.importers.output.ImportWriter` writes: image pixels in an
encoding lbds reads, an IMU sample, a pose, or the calibration record of a ``CameraInfo``.

Images: ``mono8``/``8UC1`` and 8-bit colour (``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``) pass as
they are; ``mono16``/``16UC1`` become ``mono8`` by keeping the high byte (a fixed scale, the same
for every frame, so brightness is comparable across a sequence); the 8-bit Bayer encodings are
demosaiced to ``rgb8`` (OpenCV's bilinear demosaicing, ``cv2.COLOR_Bayer<pattern>2RGB``);
``CompressedImage`` (JPEG, PNG) is decoded by OpenCV to ``mono8`` or ``rgb8``.
"""

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lbds.schemas.errors import InputError

#: The message types an importer reads, by role.
IMAGE_TYPES = ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage")
IMU_TYPES = ("sensor_msgs/msg/Imu",)
POSE_TYPES = (
    "geometry_msgs/msg/PoseStamped",
    "geometry_msgs/msg/TransformStamped",
    "nav_msgs/msg/Odometry",
)
CAMERA_INFO_TYPES = ("sensor_msgs/msg/CameraInfo",)

#: Encodings that pass unchanged (lbds's own Image decoder reads them).
PASS_THROUGH = ("mono8", "8uc1", "rgb8", "bgr8", "rgba8", "bgra8")
#: 16-bit grey encodings, turned into mono8.
GREY16 = ("mono16", "16uc1")
#: 8-bit Bayer encodings → the OpenCV conversion to RGB.
BAYER: dict[str, int] = {
    "bayer_rggb8": cv2.COLOR_BayerRGGB2RGB,
    "bayer_bggr8": cv2.COLOR_BayerBGGR2RGB,
    "bayer_gbrg8": cv2.COLOR_BayerGBRG2RGB,
    "bayer_grbg8": cv2.COLOR_BayerGRBG2RGB,
}
#: Every encoding :func:`convert_image` reads.
ENCODINGS: tuple[str, ...] = (*PASS_THROUGH, *GREY16, *BAYER)


@dataclass(frozen=True)
class Pixels:
    """An image as lbds writes it.

    Attributes:
        encoding: ``mono8``, ``rgb8`` or another of :data:`PASS_THROUGH`.
        width: pixels per row.
        height: rows.
        data: ``height`` rows of ``width`` × bytes-per-pixel bytes, no row padding.
    """

    encoding: str
    width: int
    height: int
    data: bytes


@dataclass(frozen=True)
class ImuSample:
    """One ``sensor_msgs/Imu`` sample.

    Attributes:
        stamp_ns: the header stamp, integer ns.
        angular_velocity: (3,) rad/s in the IMU's axes.
        linear_acceleration: (3,) m/s² in the IMU's axes.
        orientation_xyzw: (4,) as the driver gave it (all zero: none).
        has_acceleration: False for a gyro-only source (``linear_acceleration`` is then zero and
            the message's acceleration covariance says so: -1).
    """

    stamp_ns: int
    angular_velocity: tuple[float, float, float]
    linear_acceleration: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float]
    has_acceleration: bool = True


@dataclass(frozen=True)
class PoseSample:
    """One pose of a tracked body.

    Attributes:
        stamp_ns: the header stamp, integer ns.
        position: (3,) metres in the parent frame.
        orientation_xyzw: (4,) unit quaternion, body → parent frame.
        frame: the parent frame's name (``header.frame_id``).
        body: the body's name (``child_frame_id`` where the message has one, else "").
    """

    stamp_ns: int
    position: tuple[float, float, float]
    orientation_xyzw: tuple[float, float, float, float]
    frame: str
    body: str


def stamp_ns(header: Any) -> int:
    """Integer ns of a ``std_msgs/Header``'s stamp (ROS 1 and ROS 2 alike)."""
    return int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)


def _rows(data: NDArray[np.uint8], height: int, step: int, row_bytes: int) -> NDArray[np.uint8]:
    if step < row_bytes or data.size < height * step:
        raise InputError(
            f"image of {height} rows with step {step} holds {data.size} bytes; needs "
            f"{height * max(step, row_bytes)}"
        )
    return data[: height * step].reshape(height, step)[:, :row_bytes]


def convert_image(
    *, encoding: str, width: int, height: int, step: int, data: bytes, big_endian: bool = False
) -> Pixels:
    """The pixels of a ``sensor_msgs/Image`` in an encoding lbds reads (module docstring).

    Args:
        encoding: the message's ``encoding`` (any case).
        width, height, step: its size and row length in bytes.
        data: its ``data``.
        big_endian: its ``is_bigendian`` (16-bit encodings only).

    Raises:
        InputError: an encoding outside :data:`ENCODINGS`, or fewer bytes than the size says.
    """
    name = encoding.lower()
    raw = np.frombuffer(bytes(data), dtype=np.uint8)
    if name in PASS_THROUGH:
        per_pixel = 1 if name in ("mono8", "8uc1") else len(name) - 1  # rgb8 → 3, rgba8 → 4
        rows = _rows(raw, height, step, width * per_pixel)
        return Pixels("mono8" if per_pixel == 1 else name, width, height, rows.tobytes())
    if name in GREY16:
        rows = _rows(raw, height, step, width * 2)
        words = np.ascontiguousarray(rows).view(">u2" if big_endian else "<u2").astype(np.uint16)
        return Pixels("mono8", width, height, np.right_shift(words, 8).astype(np.uint8).tobytes())
    if name in BAYER:
        rows = np.ascontiguousarray(_rows(raw, height, step, width))
        rgb = cv2.cvtColor(rows, BAYER[name])
        return Pixels("rgb8", width, height, np.ascontiguousarray(rgb).tobytes())
    raise InputError(
        f"image encoding {encoding!r} is not one lbds import reads ({', '.join(ENCODINGS)})"
    )


def decode_compressed(*, format_name: str, data: bytes) -> Pixels:
    """The pixels of a ``sensor_msgs/CompressedImage`` (JPEG or PNG, 8 or 16 bits).

    Raises:
        InputError: OpenCV cannot decode the bytes (the format is named in the message).
    """
    buffer = np.frombuffer(bytes(data), dtype=np.uint8)
    decoded = cv2.imdecode(buffer, cv2.IMREAD_UNCHANGED) if buffer.size else None
    if decoded is None:
        raise InputError(f"compressed image of format {format_name!r} does not decode")
    image: NDArray[Any] = np.asarray(decoded)
    if image.dtype == np.uint16:
        image = np.right_shift(image, 8).astype(np.uint8)
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    height, width = image.shape[:2]
    if image.ndim == 2:
        return Pixels("mono8", width, height, np.ascontiguousarray(image).tobytes())
    rgb = cv2.cvtColor(image, cv2.COLOR_BGR2RGB)
    return Pixels("rgb8", width, height, np.ascontiguousarray(rgb).tobytes())


def image_pixels(message: Any, type_name: str) -> Pixels:
    """:func:`convert_image` or :func:`decode_compressed` of an image message of ``type_name``."""
    if type_name.endswith("CompressedImage"):
        return decode_compressed(format_name=str(message.format), data=bytes(message.data))
    return convert_image(
        encoding=str(message.encoding),
        width=int(message.width),
        height=int(message.height),
        step=int(message.step),
        data=bytes(message.data),
        big_endian=bool(message.is_bigendian),
    )


def _xyz(v: Any) -> tuple[float, float, float]:
    return float(v.x), float(v.y), float(v.z)


def _xyzw(q: Any) -> tuple[float, float, float, float]:
    return float(q.x), float(q.y), float(q.z), float(q.w)


def imu_sample(message: Any) -> ImuSample:
    """The sample of a ``sensor_msgs/Imu`` message."""
    return ImuSample(
        stamp_ns=stamp_ns(message.header),
        angular_velocity=_xyz(message.angular_velocity),
        linear_acceleration=_xyz(message.linear_acceleration),
        orientation_xyzw=_xyzw(message.orientation),
    )


def pose_sample(message: Any, type_name: str) -> PoseSample:
    """The pose of a ``PoseStamped``, ``TransformStamped`` or ``Odometry`` message.

    A NaN or infinite value is kept as it is (the import drops and counts such poses).

    Raises:
        InputError: another type, or a finite quaternion that is not of unit length.
    """
    if type_name.endswith("PoseStamped"):
        pose, body = message.pose, ""
        position, orientation = pose.position, pose.orientation
    elif type_name.endswith("TransformStamped"):
        position, orientation = message.transform.translation, message.transform.rotation
        body = str(message.child_frame_id)
    elif type_name.endswith("Odometry"):
        position, orientation = message.pose.pose.position, message.pose.pose.orientation
        body = str(message.child_frame_id)
    else:
        raise InputError(f"{type_name} is not a pose type ({', '.join(POSE_TYPES)})")
    q = _xyzw(orientation)
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])  # np.linalg: 70 µs
    if not math.isfinite(norm):
        norm = 1.0
    elif not 0.99 < norm < 1.01:
        raise InputError(f"a {type_name} orientation has length {norm:.3f}, not 1")
    return PoseSample(
        stamp_ns=stamp_ns(message.header),
        position=_xyz(position),
        orientation_xyzw=(q[0] / norm, q[1] / norm, q[2] / norm, q[3] / norm),
        frame=str(message.header.frame_id),
        body=body,
    )


def _field(message: Any, name: str) -> Any:
    """A CameraInfo field by its ROS 2 name (``k``) or its ROS 1 one (``K``)."""
    return getattr(message, name) if hasattr(message, name) else getattr(message, name.upper())


def camera_info_calibration(message: Any) -> dict[str, Any]:
    """The calibration record's camera fields of a ``sensor_msgs/CameraInfo``.

    ``plumb_bob`` (5 coefficients) → ``radtan``; ``rational_polynomial`` → ``radtan`` when its
    last three coefficients are 0 (lbds's radial-tangential model has five); ``equidistant`` →
    ``fisheye``; no coefficients at all → ``pinhole``.

    Raises:
        InputError: a model lbds has no lens for, an unset camera matrix, or no image size.
    """
    k = np.asarray(_field(message, "k"), dtype=np.float64).reshape(3, 3)
    width, height = int(message.width), int(message.height)
    if not (k[0, 0] > 0 and k[1, 1] > 0) or width <= 0 or height <= 0:
        raise InputError(
            f"CameraInfo holds no calibration (K {k.ravel().tolist()}, {width}×{height}); "
            "give a calibration file",
            remedy="calibration",
        )
    d = [float(x) for x in _field(message, "d")]
    model = str(message.distortion_model).lower()
    lens = _lens(model, d)
    return {
        "camera_matrix": k.tolist(),
        "distortion": d[:5] if lens == "radtan" else d,
        "lens_model": lens,
        "line_delay_s": 0.0,
        "image_size": [width, height],
    }


def _lens(model: str, d: Sequence[float]) -> str:
    if not any(d):
        return "pinhole"
    if model == "plumb_bob" and len(d) in (4, 5):
        return "radtan"
    if model == "rational_polynomial" and len(d) >= 5 and not any(d[5:]):
        return "radtan"
    if model in ("equidistant", "fisheye") and len(d) == 4:
        return "fisheye"
    raise InputError(
        f"CameraInfo distortion model {model!r} with {len(d)} coefficients has no lbds lens "
        "(plumb_bob, equidistant); give a calibration file",
        remedy="calibration",
    )
