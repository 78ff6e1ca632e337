"""The one decoder of ``sensor_msgs/msg/Image`` messages: bytes → pixel arrays.

A ROS image stores ``height`` rows of ``step`` bytes each (``step`` may exceed the pixels' bytes:
row padding) in the named ``encoding``. lbds reads 8-bit grey (``mono8``, ``8UC1``) and 8-bit
colour (``rgb8``, ``bgr8``, ``rgba8``, ``bgra8``; colour comes back as RGB, alpha dropped); every
stage that needs grey (sync, corners, the detectors) converts with :func:`grey` (ITU-R BT.601
weights, as OpenCV's ``COLOR_RGB2GRAY``).
"""

from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lbds.schemas.errors import RecordingError

#: Encodings :func:`image_array` reads, with their bytes per pixel.
ENCODINGS: dict[str, int] = {"mono8": 1, "8uc1": 1, "rgb8": 3, "bgr8": 3, "rgba8": 4, "bgra8": 4}


def image_array(message: Any) -> NDArray[np.uint8]:
    """A ``sensor_msgs/Image`` as (H, W) grey or (H, W, 3) RGB uint8, row padding removed.

    Raises:
        RecordingError: an encoding lbds does not read, or fewer bytes than the size says.
    """
    encoding = str(message.encoding).lower()
    if encoding not in ENCODINGS:
        raise RecordingError(
            f"image encoding {message.encoding!r} is not supported; record one of "
            f"{', '.join(sorted(ENCODINGS))}"
        )
    height, width, step = int(message.height), int(message.width), int(message.step)
    pixel_bytes = ENCODINGS[encoding]
    data = np.frombuffer(bytes(message.data), dtype=np.uint8)
    if step < width * pixel_bytes or data.size < height * step:
        raise RecordingError(
            f"image of {width}×{height} {encoding} with step {step} holds {data.size} bytes; "
            f"needs {height * max(step, width * pixel_bytes)}"
        )
    rows = data[: height * step].reshape(height, step)[:, : width * pixel_bytes]
    if pixel_bytes == 1:
        return rows
    pixels = rows.reshape(height, width, pixel_bytes)[..., :3]
    return np.ascontiguousarray(pixels[..., ::-1] if encoding.startswith("bgr") else pixels)


def grey(image: NDArray[np.uint8]) -> NDArray[np.uint8]:
    """(H, W) grey of an (H, W) grey or (H, W, 3) RGB uint8 image (returned as it is if grey)."""
    if image.ndim == 2:
        return image
    return np.asarray(cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))
