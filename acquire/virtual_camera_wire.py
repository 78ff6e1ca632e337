"""The virtual camera's wire format (bytes ⇄ messages), apart from its TCP transport.

Server → client, one message per frame (little-endian; :data:`HEADER`)::

    magic "LBVC", version u16, kind u16 (1 = frame, 2 = end of run),
    frame_id u64, device_timestamp u64 (ticks), tick_hz u64, width u32, height u32,
    exposure_s f64, gain_db f64, frame_rate_hz f64 (0 when triggered),
    trigger u8 (0 free_run, 1 hardware), pixel_format 16 bytes (PFNC name, NUL-padded),
    payload_size u32, then payload_size bytes of pixels.

``exposure_s`` and ``gain_db`` are those the frame was rendered with.

Client → server, the camera's control (:data:`CONTROL`; GenICam's ``ExposureTime``/``Gain``)::

    magic "LBVC", version u16, kind u16 (3 = set exposure), exposure_s f64, gain_db f64 (NaN:
    leave the gain)
"""

import math
import struct
from dataclasses import dataclass

MAGIC = b"LBVC"
VERSION = 1
KIND_FRAME = 1
KIND_END = 2
KIND_SET_EXPOSURE = 3
HEADER = struct.Struct("<4sHHQQQIIdddB16sI")
CONTROL = struct.Struct("<4sHHdd")
TRIGGERS = ("free_run", "hardware")


@dataclass(frozen=True)
class FrameHeader:
    """The header of one frame on the wire (what the server sent, for tests and logs)."""

    frame_id: int
    device_timestamp: int
    tick_hz: int
    width: int
    height: int
    exposure_s: float
    gain_db: float
    frame_rate_hz: float
    trigger_mode: str
    pixel_format: str
    payload_size: int
    kind: int = KIND_FRAME

    def pack(self) -> bytes:
        return HEADER.pack(
            MAGIC,
            VERSION,
            self.kind,
            self.frame_id,
            self.device_timestamp,
            self.tick_hz,
            self.width,
            self.height,
            self.exposure_s,
            self.gain_db,
            self.frame_rate_hz,
            TRIGGERS.index(self.trigger_mode),
            self.pixel_format.encode("ascii"),
            self.payload_size,
        )

    @classmethod
    def unpack(cls, data: bytes | bytearray | memoryview) -> "FrameHeader":
        """Parse a header; ``ValueError`` when it is not one."""
        fields = HEADER.unpack(data)
        magic, version, kind = fields[:3]
        if magic != MAGIC or version != VERSION or kind not in (KIND_FRAME, KIND_END):
            raise ValueError(f"not a virtual-camera header (magic {magic!r}, version {version})")
        trigger = fields[11]
        if trigger >= len(TRIGGERS):
            raise ValueError(f"unknown trigger mode {trigger}")
        return cls(
            frame_id=fields[3],
            device_timestamp=fields[4],
            tick_hz=fields[5],
            width=fields[6],
            height=fields[7],
            exposure_s=fields[8],
            gain_db=fields[9],
            frame_rate_hz=fields[10],
            trigger_mode=TRIGGERS[trigger],
            pixel_format=fields[12].rstrip(b"\0").decode("ascii"),
            payload_size=fields[13],
            kind=kind,
        )


def end_header() -> FrameHeader:
    """The message that ends a run."""
    return FrameHeader(0, 0, 0, 0, 0, 0.0, 0.0, 0.0, "free_run", "", 0, kind=KIND_END)


@dataclass(frozen=True)
class ExposureRequest:
    """A client's setting of the camera's exposure (and gain: None leaves it)."""

    exposure_s: float
    gain_db: float | None = None

    def pack(self) -> bytes:
        gain = math.nan if self.gain_db is None else self.gain_db
        return CONTROL.pack(MAGIC, VERSION, KIND_SET_EXPOSURE, self.exposure_s, gain)

    @classmethod
    def unpack(cls, data: bytes | bytearray | memoryview) -> "ExposureRequest":
        """Parse a control message; ``ValueError`` when it is not one or its values are not."""
        magic, version, kind, exposure, gain = CONTROL.unpack(data)
        if magic != MAGIC or version != VERSION or kind != KIND_SET_EXPOSURE:
            raise ValueError(f"not a virtual-camera control message (magic {magic!r}, kind {kind})")
        if not (math.isfinite(exposure) and exposure > 0.0) or math.isinf(gain):
            raise ValueError(f"exposure {exposure} s / gain {gain} dB is not a setting")
        return cls(exposure, None if math.isnan(gain) else gain)
