"""Backend ``virtual_camera``: the client of the virtual rig's camera, streamed over TCP.

The server (:class:`lbds.acquire.virtual_camera_server.VirtualCameraServer`, started by
``lbds emulate``) renders a virtual run's frames and sends each one when a real camera would
deliver it. This backend connects to it and turns each frame into the same two samples as the
GenICam backends; its host stamp is the time the frame's last byte was received. Its exposure and
gain are set like a GenICam camera's ``ExposureTime``/``Gain`` (:meth:`VirtualCamera.set_exposure`,
a control message on the same connection: :mod:`lbds.acquire.virtual_camera_wire`), and each
frame's header, hence its ``/camera/frame_info``, carries the exposure and gain it was rendered
with.

Rig-file settings::

    camera:
      backend: virtual_camera
      address: 127.0.0.1
      port: 50123
      connect_timeout_s: 5.0
      exposure_range_s: [1.0e-5, 0.0627]   # the server's (lbds emulate writes them)
      gain_range_db: [0.0, 24.0]

After the last frame the server sends an end message and closes; the backend then returns no
more samples (``finished``) instead of raising.
"""

import contextlib
import logging
import math
import select
import socket
import time
from typing import Any

from lbds.acquire.camera_common import (
    CameraFrame,
    FrameIdTracker,
    bytes_per_pixel,
    frame_samples,
    option_float,
    option_int,
)
from lbds.acquire.device import Device, Sample, host_now_ns, register
from lbds.acquire.virtual_camera_server import (
    GAIN_RANGE_DB,
    MIN_EXPOSURE_S,
    VirtualCameraServer,
    frame_headers,
)
from lbds.acquire.virtual_camera_wire import (
    HEADER,
    KIND_END,
    ExposureRequest,
    FrameHeader,
)
from lbds.schemas.errors import ConfigError, DeviceError

__all__ = ["HEADER", "FrameHeader", "VirtualCamera", "VirtualCameraServer", "frame_headers"]

log = logging.getLogger(__name__)

_RECV_BYTES = 1 << 22
#: The exposure range when the rig file gives none: the virtual Flea2's at 15 fps.
DEFAULT_EXPOSURE_RANGE_S = (MIN_EXPOSURE_S, 0.0627)


def _range(
    name: str, config: dict[str, Any], key: str, default: tuple[float, float]
) -> tuple[float, float]:
    value = config.get(key)
    if value is None:
        return default
    if (
        not isinstance(value, list | tuple)
        or len(value) != 2
        or not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value)
        or not all(math.isfinite(v) for v in value)
        or not value[0] <= value[1]
    ):
        raise ConfigError(f"device {name!r}: {key} must be [lowest, highest], got {value!r}")
    return float(value[0]), float(value[1])


@register("virtual_camera")
class VirtualCamera(Device):
    """Backend ``virtual_camera``: the client of a :class:`VirtualCameraServer`."""

    def __init__(self, name: str, config: dict[str, Any]) -> None:
        super().__init__(name, config)
        self.address = str(config.get("address") or "127.0.0.1")
        self.port = option_int(name, config, "port", 0, minimum=1)
        if not self.port:
            raise ConfigError(f"device {name!r}: port is required (the virtual camera's TCP port)")
        self.connect_timeout_s = (
            option_float(name, config, "connect_timeout_s", 5.0, positive=True) or 5.0
        )
        self._socket: socket.socket | None = None
        self._buffer = bytearray()
        self._header: FrameHeader | None = None
        #: Kept across reopening: the server's ids never restart, so a gap is frames lost.
        self._frame_ids = FrameIdTracker(bits=64)
        self.finished = False
        self._last: FrameHeader | None = None
        self._first: FrameHeader | None = None
        self.exposure_range_s = _range(name, config, "exposure_range_s", DEFAULT_EXPOSURE_RANGE_S)
        if self.exposure_range_s[0] <= 0:
            raise ConfigError(f"device {name!r}: exposure_range_s must be above 0 s")
        self.gain_range_db = _range(name, config, "gain_range_db", GAIN_RANGE_DB)

    def open(self) -> None:
        """Connect to the server."""
        if self._socket is not None:
            return
        try:
            sock = socket.create_connection(
                (self.address, self.port), timeout=self.connect_timeout_s
            )
        except OSError as err:
            raise DeviceError(
                f"camera {self.name!r}: no virtual camera at {self.address}:{self.port} ({err})"
            ) from err
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _RECV_BYTES)
        sock.setblocking(False)
        self._socket = sock
        self._buffer.clear()
        self._header = None
        self.finished = False

    def close(self) -> None:
        """Disconnect; safe to call twice."""
        sock, self._socket = self._socket, None
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.close()

    def read(self, timeout_s: float) -> list[Sample]:
        """The frames received within ``timeout_s``, two samples each."""
        sock = self._socket
        if sock is None:
            raise DeviceError(f"camera {self.name!r} is not open")
        if self.finished:
            time.sleep(max(timeout_s, 0.0))  # the run is over: nothing will come
            return []
        samples: list[Sample] = []
        deadline = time.monotonic() + timeout_s
        while not self.finished:
            wait = 0.0 if samples else max(deadline - time.monotonic(), 0.0)
            ready, _, _ = select.select([sock], [], [], wait)
            if not ready:
                break
            try:
                chunk = sock.recv(_RECV_BYTES)
            except BlockingIOError:
                continue
            except OSError as err:
                raise DeviceError(f"camera {self.name!r}: connection lost ({err})") from err
            host_ns = host_now_ns()
            if not chunk:
                raise DeviceError(
                    f"camera {self.name!r}: the virtual camera at {self.address}:{self.port} "
                    "closed the connection"
                )
            self._buffer += chunk
            samples.extend(self._parse(host_ns))
        return samples

    def _parse(self, host_ns: int) -> list[Sample]:
        """The frames completed by the bytes received at ``host_ns``."""
        samples: list[Sample] = []
        buffer = self._buffer
        while True:
            if self._header is None:
                if len(buffer) < HEADER.size:
                    break
                try:
                    header = FrameHeader.unpack(bytes(buffer[: HEADER.size]))
                except ValueError as err:
                    self.counters.malformed += 1
                    raise DeviceError(f"camera {self.name!r}: stream out of step ({err})") from err
                del buffer[: HEADER.size]
                if header.kind == KIND_END:
                    log.info("camera %s: the virtual run is over", self.name)
                    self.finished = True
                    break
                self._header = header
            header = self._header
            if len(buffer) < header.payload_size:
                break
            data = bytes(buffer[: header.payload_size])
            del buffer[: header.payload_size]
            self._header = None
            samples.extend(self._frame(header, data, host_ns))
        return samples

    def _frame(self, header: FrameHeader, data: bytes, host_ns: int) -> list[Sample]:
        expected = header.width * header.height * bytes_per_pixel(header.pixel_format)
        if len(data) != expected:
            self.counters.malformed += 1
            log.warning("camera %s: frame %d has %d bytes", self.name, header.frame_id, len(data))
            return []
        self.counters.device_lost += self._frame_ids.update(header.frame_id)
        self.counters.samples += 1
        self._last = header
        if self._first is None:
            self._first = header
        return frame_samples(
            CameraFrame(
                host_ns=host_ns,
                frame_id=header.frame_id,
                device_timestamp=header.device_timestamp,
                tick_hz=header.tick_hz,
                width=header.width,
                height=header.height,
                pixel_format=header.pixel_format,
                data=data,
                exposure_s=header.exposure_s,
                gain_db=header.gain_db,
                frame_rate_hz=header.frame_rate_hz,
                trigger_mode=header.trigger_mode,
            )
        )

    def set_exposure(
        self, exposure_s: float, *, gain_db: float | None = None
    ) -> tuple[float, float | None]:
        """Ask the server for an exposure (and gain) within the ranges; frames rendered after it
        arrives take it (:mod:`lbds.acquire.virtual_camera_server`: the control latency)."""
        sock = self._socket
        if sock is None:
            raise DeviceError(f"camera {self.name!r} is not open")
        lo, hi = self.exposure_range_s
        exposure = float(min(max(exposure_s, lo), hi))
        gain = None
        if gain_db is not None:
            gain = float(min(max(gain_db, self.gain_range_db[0]), self.gain_range_db[1]))
        message = ExposureRequest(exposure, gain).pack()
        try:
            sent = sock.send(message)  # non-blocking; 28 bytes fit any free socket buffer
        except OSError as err:
            raise DeviceError(f"camera {self.name!r}: cannot set the exposure ({err})") from err
        if sent != len(message):
            raise DeviceError(f"camera {self.name!r}: the exposure setting was cut short")
        return exposure, gain

    def describe(self) -> dict[str, Any]:
        """The server's address and ranges and, once a frame arrived, the camera's format and
        timing (the exposure and gain of the first frame: the configured ones)."""
        record: dict[str, Any] = {
            "backend": self.backend,
            **self.config,
            "model": "Point Grey Flea2 (virtual, GenICam view)",
            "interface": "TCP (virtual rig)",
            "exposure_range_s": list(self.exposure_range_s),
            "gain_range_db": list(self.gain_range_db),
        }
        last, first = self._last, self._first
        if last is not None and first is not None:
            record |= {
                "width": last.width,
                "height": last.height,
                "pixel_format": last.pixel_format,
                "exposure_s": first.exposure_s,
                "gain_db": first.gain_db,
                "nominal_frame_rate_hz": last.frame_rate_hz,
                "trigger_mode": last.trigger_mode,
                "timestamp_tick_hz": last.tick_hz,
            }
        return record
