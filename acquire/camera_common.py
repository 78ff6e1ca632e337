"""What the camera backends share: settings checks, frame-id gap counting, one buffer's messages.

Every camera backend (``aravis``, ``harvesters``, ``virtual_camera``) turns one buffer into two
samples with the same host time: ``/camera/image_raw`` (``sensor_msgs/msg/Image``) and
``/camera/frame_info`` (``lbds_msgs/msg/CameraFrameInfo``). The device time (MCAP
``publish_time``) is the buffer's device timestamp converted with its tick frequency; the MCAP
sequence number is the camera's frame id.
"""

import logging
import threading
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from lbds.acquire import messages
from lbds.acquire.device import Sample, ticks_to_ns
from lbds.schemas import topics
from lbds.schemas.errors import ConfigError

log = logging.getLogger(__name__)

NS_PER_S = 1_000_000_000
TRIGGER_MODES = ("free_run", "hardware")
CAMERA_FRAME = "camera_optical"

#: GenICam PFNC pixel formats that lbds records, and their ``sensor_msgs/Image`` encodings.
#: Only 8-bit formats: the recording stores what the camera sends, without unpacking.
PIXEL_FORMATS: dict[str, str] = {
    "Mono8": "mono8",
    "RGB8": "rgb8",
    "RGB8Packed": "rgb8",
    "BGR8": "bgr8",
    "BGR8Packed": "bgr8",
    "BayerRG8": "bayer_rggb8",
    "BayerBG8": "bayer_bggr8",
    "BayerGB8": "bayer_gbrg8",
    "BayerGR8": "bayer_grbg8",
}


def ros_encoding(pixel_format: str) -> str:
    """The ``sensor_msgs/Image`` encoding of a PFNC pixel format name.

    Raises:
        ConfigError: for a format lbds does not record.
    """
    if pixel_format not in PIXEL_FORMATS:
        known = ", ".join(PIXEL_FORMATS)
        raise ConfigError(f"pixel format {pixel_format!r} is not recorded; use one of: {known}")
    return PIXEL_FORMATS[pixel_format]


def bytes_per_pixel(pixel_format: str) -> int:
    """Bytes of one pixel of a recorded (8-bit) pixel format."""
    return 3 if ros_encoding(pixel_format) in ("rgb8", "bgr8") else 1


# --- settings from the rig file ------------------------------------------------------------------


def option_float(
    name: str,
    config: Mapping[str, Any],
    key: str,
    default: float | None,
    *,
    minimum: float = 0.0,
    positive: bool = False,
) -> float | None:
    """A numeric setting of a device, checked; ``default`` when absent or null.

    Raises:
        ConfigError: naming the device and the key, when the value is not a number in range.
    """
    value = config.get(key)
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise ConfigError(f"device {name!r}: {key} must be a number, got {value!r}")
    if value < minimum or (positive and value <= 0):
        bound = "> 0" if positive else f">= {minimum:g}"
        raise ConfigError(f"device {name!r}: {key} must be {bound}, got {value!r}")
    return float(value)


def option_int(
    name: str, config: Mapping[str, Any], key: str, default: int, *, minimum: int = 0
) -> int:
    """An integer setting of a device, checked; ``default`` when absent or null."""
    value = config.get(key)
    if value is None:
        return default
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ConfigError(f"device {name!r}: {key} must be an integer >= {minimum}, got {value!r}")
    return value


def option_roi(name: str, config: Mapping[str, Any]) -> tuple[int, int, int, int] | None:
    """The ``roi: [x, y, width, height]`` setting, or None for the camera's current region."""
    value = config.get("roi")
    if value is None:
        return None
    if (
        not isinstance(value, list | tuple)
        or len(value) != 4
        or not all(isinstance(v, int) and not isinstance(v, bool) for v in value)
        or value[0] < 0
        or value[1] < 0
        or value[2] <= 0
        or value[3] <= 0
    ):
        raise ConfigError(
            f"device {name!r}: roi must be [x, y, width, height] in pixels, got {value!r}"
        )
    x, y, w, h = value
    return x, y, w, h


def option_trigger(name: str, config: Mapping[str, Any]) -> str:
    """The ``trigger`` setting: ``free_run`` (default) or ``hardware``."""
    value = config.get("trigger") or "free_run"
    if value not in TRIGGER_MODES:
        raise ConfigError(
            f"device {name!r}: trigger must be one of {', '.join(TRIGGER_MODES)}, got {value!r}"
        )
    return str(value)


# --- frame ids ------------------------------------------------------------------------------------


class FrameIdTracker:
    """Counts the frames a camera's frame-id sequence skipped.

    GigE Vision block ids are 16-bit and skip 0 (…, 65534, 65535, 1, 2, …); USB3 Vision and
    GigE Vision 2 extended ids are 64-bit. A 16-bit tracker widens itself to 64 bits at the first
    id that does not fit. A step backwards (or forwards by more than half the id range) is taken
    as a counter reset, not as loss.

    Args:
        bits: width of the id counter (16 for GigE Vision block ids, 64 otherwise).
        zero_invalid: the counter skips 0 when it wraps (GigE Vision).
    """

    def __init__(self, *, bits: int = 64, zero_invalid: bool = False) -> None:
        self.modulus = 1 << bits
        self.zero_invalid = zero_invalid
        self.last: int | None = None
        self.resets = 0

    def reset(self) -> None:
        """Forget the last id (after reopening a device whose counter may have restarted)."""
        self.last = None

    def _step(self, frame_id: int, last: int) -> int:
        step = (frame_id - last) % self.modulus
        if self.zero_invalid and frame_id < last:
            step -= 1  # the wrap skipped id 0
        return step

    def ahead(self, frame_id: int) -> bool:
        """Whether ``frame_id`` comes after the last id (not a repeat, a stale or an old id)."""
        if self.last is None or frame_id >= self.modulus:
            return True
        step = self._step(frame_id, self.last)
        return 0 < step <= self.modulus // 2

    def update(self, frame_id: int) -> int:
        """Take the next frame id; return how many frames were skipped before it."""
        last, self.last = self.last, frame_id
        if frame_id >= self.modulus:  # extended (64-bit) ids: a new counter
            self.modulus = 1 << 64
            if last is not None:
                self.resets += 1
            return 0
        if last is None:
            return 0
        step = self._step(frame_id, last)
        if not 0 < step <= self.modulus // 2:
            self.resets += 1
            log.debug("frame id went from %d to %d: counter reset or repeat", last, frame_id)
            return 0
        return step - 1


# --- exposure changes ----------------------------------------------------------------------------


class ExposureSchedule:
    """The exposure and gain each delivered frame was taken with, when the camera does not say.

    A GenICam camera takes a new ``ExposureTime`` for the frames it starts after the write; the
    buffers it delivers carry no exposure unless chunk data is on. Counting delivered frames
    (and the frame-id gaps between them), a change made while frame ``n`` was the last delivered
    is taken to apply from frame ``n + latency_frames``: with the default 2, the next frame,
    which at 15 fps was usually already exposing, keeps the old value. A frame in between may in
    truth have the other value (a change that lands just before a frame starts); the recording
    says what this rule assigns.

    Args:
        exposure_s, gain_db: the values in force at the start.
        latency_frames: frames after the last delivered one from which a change applies (≥ 1).
    """

    def __init__(self, exposure_s: float, gain_db: float, *, latency_frames: int = 2) -> None:
        if latency_frames < 1:
            raise ConfigError(f"exposure_latency_frames {latency_frames}: give at least 1")
        self.latency_frames = latency_frames
        self._current = (exposure_s, gain_db)
        self._pending: list[list[Any]] = []  # [frames seen since the change, exposure, gain]
        self._lock = threading.Lock()

    def change(self, exposure_s: float, gain_db: float) -> None:
        """A new exposure and gain were written to the camera now."""
        with self._lock:
            self._pending.append([0, exposure_s, gain_db])

    def next_frame(self, *, skipped: int = 0) -> tuple[float, float]:
        """The exposure and gain of the next delivered frame (``skipped`` frames lost before it)."""
        with self._lock:
            for entry in self._pending:
                entry[0] += 1 + skipped
            while self._pending and self._pending[0][0] >= self.latency_frames:
                _, exposure, gain = self._pending.pop(0)
                self._current = (exposure, gain)
            return self._current


# --- one buffer → two samples --------------------------------------------------------------------


@dataclass(frozen=True)
class CameraFrame:
    """One camera buffer as the backends deliver it to :func:`frame_samples`.

    Attributes:
        host_ns: host receive time (the driver's system timestamp, CLOCK_REALTIME).
        frame_id: the camera's frame counter.
        device_timestamp: the camera's timestamp in ticks of ``tick_hz``.
        tick_hz: tick frequency of ``device_timestamp``; 0 when the device has no timestamp
            (then device time = host time).
        width, height: image size in pixels.
        pixel_format: PFNC name, e.g. ``"Mono8"``.
        data: the pixels, ``height`` rows of ``width × bytes_per_pixel`` bytes.
        exposure_s, gain_db: as the camera reports them.
        frame_rate_hz: nominal frame rate; 0 when triggered.
        trigger_mode: ``"free_run"`` or ``"hardware"``.
        incomplete: the transport lost part of the buffer (its pixels are partly stale).
        missing_packets: packets lost in this buffer.
    """

    host_ns: int
    frame_id: int
    device_timestamp: int
    tick_hz: int
    width: int
    height: int
    pixel_format: str
    data: bytes
    exposure_s: float
    gain_db: float
    frame_rate_hz: float
    trigger_mode: str
    incomplete: bool = False
    missing_packets: int = 0

    @property
    def device_ns(self) -> int:
        """Device time in ns (``publish_time``); the host time for a device without a clock."""
        if self.tick_hz <= 0:
            return self.host_ns
        return ticks_to_ns(self.device_timestamp, self.tick_hz)


def frame_samples(frame: CameraFrame) -> list[Sample]:
    """The image and frame-info samples of one buffer (same host time, device time, sequence)."""
    image = messages.image(
        host_ns=frame.host_ns,
        width=frame.width,
        height=frame.height,
        encoding=ros_encoding(frame.pixel_format),
        data=frame.data,
        frame_id=CAMERA_FRAME,
    )
    info = messages.camera_frame_info(
        host_ns=frame.host_ns,
        frame_id=frame.frame_id,
        device_timestamp=frame.device_timestamp,
        timestamp_tick_hz=frame.tick_hz,
        exposure_s=frame.exposure_s,
        gain_db=frame.gain_db,
        frame_rate_hz=frame.frame_rate_hz,
        trigger_mode=frame.trigger_mode,
        pixel_format=frame.pixel_format,
        incomplete=frame.incomplete,
        missing_packets=frame.missing_packets,
    )
    sequence = frame.frame_id & 0xFFFF_FFFF  # MCAP sequence is uint32
    device_ns = frame.device_ns
    return [
        Sample(topics.CAMERA_IMAGE, image, frame.host_ns, device_ns, sequence),
        Sample(topics.CAMERA_INFO, info, frame.host_ns, device_ns, sequence),
    ]
