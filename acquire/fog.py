"""The Fizoptika VG941-3MD fibre-optic gyro: a spec-driven frame codec and the FOG backend.

Fizoptika does not publish the unit's frame format, so lbds declares it in
``schemas/<spec>.yaml`` (sync bytes, fields with types and scales, byte order, checksum) and
everything here follows that declaration: an owner whose unit differs edits the YAML, not this
code. :class:`FrameSpec` reads and checks a declaration (including that ``rate_hz`` frames a
second fit the baud rate), :class:`FrameCodec` turns field values into bytes and back,
:class:`FogStream` cuts a byte stream into :class:`FogFrame` objects (resynchronising after
garbage, counting bad checksums and sample-counter gaps) and :class:`FogDevice` is the
``fog_vg941`` backend: a stream-only device, nothing is ever sent to it.

Spec keys (see ``schemas/fog_vg941_3md.yaml``): ``name``, ``baud``, ``rate_hz``, ``byte_order``
(``little`` or ``big``), ``sync`` (list of bytes), ``fields`` (list of ``{name, type, scale?,
unit?}``; types ``u8 i8 u16 i16 u32 i32 u64 i64 f32 f64``), ``checksum`` (``{type: u8|u16,
algorithm: sum8|xor8|sum16, covers: fields|frame}``, or absent for none), ``length`` (optional,
checked) and ``bits_per_byte`` (optional, 10 for 8N1). The FOG backend needs an unsigned field
``counter`` and the fields ``angle_x``, ``angle_y``, ``angle_z`` (radians = value × scale); any
other fields are decoded and ignored.
"""

import logging
import struct
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from lbds.acquire import messages
from lbds.acquire.device import Device, DeviceCounters, Sample, register, ticks_to_ns
from lbds.acquire.serial_port import FrameScanner, SerialPort, Unwrapper
from lbds.schemas import frame_spec
from lbds.schemas.errors import ConfigError, DeviceError
from lbds.schemas.recording.rig_devices import FogDescription
from lbds.schemas.topics import FOG

log = logging.getLogger(__name__)

DEFAULT_SPEC = "fog_vg941_3md"
SILENCE_S = 1.0  # a FOG that sends nothing for this long has vanished
ANGLE_FIELDS = ("angle_x", "angle_y", "angle_z")
COUNTER_FIELD = "counter"

#: struct code of each field type (without byte order).
FIELD_TYPES = {
    "u8": "B", "i8": "b", "u16": "H", "i16": "h", "u32": "I", "i32": "i",
    "u64": "Q", "i64": "q", "f32": "f", "f64": "d",
}  # fmt: skip
FIELD_TYPES_SIZE = {name: struct.calcsize("<" + code) for name, code in FIELD_TYPES.items()}


def _sum8(data: bytes) -> int:
    return sum(data) & 0xFF


def _xor8(data: bytes) -> int:
    value = 0
    for byte in data:
        value ^= byte
    return value


def _sum16(data: bytes) -> int:
    return sum(data) & 0xFFFF


#: checksum algorithm → (function of the covered bytes, checksum type it needs).
CHECKSUMS: dict[str, tuple[Callable[[bytes], int], str]] = {
    "sum8": (_sum8, "u8"),  # sum of the bytes mod 256
    "xor8": (_xor8, "u8"),  # exclusive or of the bytes
    "sum16": (_sum16, "u16"),  # sum of the bytes mod 65536, in the spec's byte order
}


@dataclass(frozen=True)
class FieldSpec:
    """One field of a frame, in wire order after the sync bytes."""

    name: str
    type: str
    scale: float | None = None
    unit: str | None = None

    @property
    def is_integer(self) -> bool:
        return self.type[0] in "ui"

    @property
    def size(self) -> int:
        return struct.calcsize("<" + FIELD_TYPES[self.type])


@dataclass(frozen=True)
class FrameSpec:
    """A declared frame format (one ``schemas/<name>.yaml``), checked on construction.

    Raises:
        ConfigError: a key is missing or wrong, the declared length disagrees with the fields,
            or ``rate_hz`` frames a second do not fit ``baud``.
    """

    name: str
    baud: int
    rate_hz: float
    byte_order: str
    sync: bytes
    fields: tuple[FieldSpec, ...]
    checksum_type: str | None
    checksum_algorithm: str | None
    checksum_covers: str
    bits_per_byte: int = 10

    def __post_init__(self) -> None:
        where = f"frame spec {self.name!r}"
        if self.byte_order not in ("little", "big"):
            raise ConfigError(f"{where}: byte_order {self.byte_order!r}: use 'little' or 'big'")
        if not self.sync:
            raise ConfigError(f"{where}: needs at least one sync byte to resynchronise on")
        if not self.fields:
            raise ConfigError(f"{where}: declares no fields")
        names = [f.name for f in self.fields]
        if len(set(names)) != len(names):
            raise ConfigError(f"{where}: field names repeat ({', '.join(names)})")
        for f in self.fields:
            if f.type not in FIELD_TYPES:
                known = ", ".join(FIELD_TYPES)
                raise ConfigError(f"{where}: field {f.name!r} has type {f.type!r} (use {known})")
        if self.checksum_algorithm is None and self.checksum_type is not None:
            raise ConfigError(f"{where}: checksum has a type but no algorithm")
        if self.checksum_algorithm is not None:
            if self.checksum_algorithm not in CHECKSUMS:
                known = ", ".join(CHECKSUMS)
                raise ConfigError(
                    f"{where}: checksum algorithm {self.checksum_algorithm!r} (use {known})"
                )
            needed = CHECKSUMS[self.checksum_algorithm][1]
            if self.checksum_type != needed:
                raise ConfigError(
                    f"{where}: checksum {self.checksum_algorithm} is a {needed}, "
                    f"not a {self.checksum_type}"
                )
            if self.checksum_covers not in ("fields", "frame"):
                raise ConfigError(
                    f"{where}: checksum covers {self.checksum_covers!r}: use 'fields' (the "
                    "bytes after the sync) or 'frame' (sync included)"
                )
        if self.rate_hz <= 0 or self.baud <= 0:
            raise ConfigError(f"{where}: rate_hz and baud must be positive")
        self.check_budget(self.baud)

    @classmethod
    def from_dict(cls, spec: Mapping[str, Any]) -> "FrameSpec":
        """Build from a parsed YAML declaration.

        Raises:
            ConfigError: see the class.
        """
        name = str(spec.get("name", "<unnamed>"))
        where = f"frame spec {name!r}"
        try:
            checksum = spec.get("checksum") or {}
            fields = tuple(
                FieldSpec(
                    name=str(f["name"]),
                    type=str(f["type"]),
                    scale=None if f.get("scale") is None else float(f["scale"]),
                    unit=f.get("unit"),
                )
                for f in spec["fields"]
            )
            built = cls(
                name=name,
                baud=int(spec["baud"]),
                rate_hz=float(spec["rate_hz"]),
                byte_order=str(spec.get("byte_order", "little")),
                sync=bytes(int(b) for b in spec["sync"]),
                fields=fields,
                checksum_type=checksum.get("type"),
                checksum_algorithm=checksum.get("algorithm"),
                checksum_covers=str(checksum.get("covers", "fields")),
                bits_per_byte=int(spec.get("bits_per_byte", 10)),
            )
        except (AttributeError, KeyError, TypeError, ValueError) as err:
            raise ConfigError(
                f"{where}: malformed declaration ({err!r}): see {DEFAULT_SPEC}.yaml"
            ) from err
        declared = spec.get("length")
        if declared is not None and int(declared) != built.length:
            raise ConfigError(
                f"{where}: declares length {declared} but its sync, fields and checksum make "
                f"{built.length} bytes: fix the fields or the length"
            )
        return built

    @classmethod
    def load(cls, spec: "str | Mapping[str, Any] | FrameSpec") -> "FrameSpec":
        """A spec by name (``schemas/<name>.yaml``), from a dict, or as given."""
        if isinstance(spec, FrameSpec):
            return spec
        if isinstance(spec, str):
            return cls.from_dict(frame_spec(spec))
        return cls.from_dict(spec)

    @property
    def checksum_size(self) -> int:
        return 0 if self.checksum_type is None else FIELD_TYPES_SIZE[self.checksum_type]

    @property
    def length(self) -> int:
        """Bytes per frame, sync and checksum included."""
        return len(self.sync) + sum(f.size for f in self.fields) + self.checksum_size

    def bits_per_second(self) -> float:
        """The line rate that ``rate_hz`` frames a second need."""
        return self.length * self.bits_per_byte * self.rate_hz

    def check_budget(self, baud: int) -> None:
        """Raise ConfigError if ``rate_hz`` frames a second do not fit ``baud``."""
        need = self.bits_per_second()
        if need > baud:
            raise ConfigError(
                f"frame spec {self.name!r}: {self.length} bytes × {self.bits_per_byte} bits × "
                f"{self.rate_hz:g} Hz = {need:.0f} bit/s does not fit {baud} baud: raise the "
                "baud rate, lower rate_hz or shorten the frame"
            )

    def field(self, name: str) -> FieldSpec:
        for f in self.fields:
            if f.name == name:
                return f
        raise ConfigError(f"frame spec {self.name!r}: no field {name!r}")


class FrameCodec:
    """Field values ⇄ frame bytes for one :class:`FrameSpec`.

    Values are the raw wire values (integer counts; floats for f32/f64 fields). Integers are
    encoded modulo their width (two's complement for signed types), as a counter would wrap.
    """

    def __init__(self, spec: FrameSpec) -> None:
        self.spec = spec
        order = "<" if spec.byte_order == "little" else ">"
        self._fields = struct.Struct(order + "".join(FIELD_TYPES[f.type] for f in spec.fields))
        self._checksum: struct.Struct | None = None
        self._checksum_fn: Callable[[bytes], int] | None = None
        if spec.checksum_type is not None and spec.checksum_algorithm is not None:
            self._checksum = struct.Struct(order + FIELD_TYPES[spec.checksum_type])
            self._checksum_fn = CHECKSUMS[spec.checksum_algorithm][0]
        self._n_sync = len(spec.sync)
        self._body_end = self._n_sync + self._fields.size

    def _covered(self, frame: bytes) -> bytes:
        start = 0 if self.spec.checksum_covers == "frame" else self._n_sync
        return frame[start : self._body_end]

    def encode(self, values: Mapping[str, int | float]) -> bytes:
        """One frame; a field missing from ``values`` is sent as 0.

        Returns:
            ``spec.length`` bytes.
        """
        raw: list[int | float] = []
        for f in self.spec.fields:
            value = values.get(f.name, 0)
            if f.is_integer:
                bits = 8 * f.size
                wrapped = int(value) % (1 << bits)
                if f.type[0] == "i" and wrapped >= 1 << (bits - 1):
                    wrapped -= 1 << bits
                raw.append(wrapped)
            else:
                raw.append(float(value))
        frame = self.spec.sync + self._fields.pack(*raw)
        if self._checksum is not None and self._checksum_fn is not None:
            frame += self._checksum.pack(self._checksum_fn(self._covered(frame)))
        return frame

    def checksum_ok(self, frame: bytes) -> bool:
        """Whether a ``spec.length``-byte frame starts with the sync and passes its checksum."""
        if len(frame) != self.spec.length or not frame.startswith(self.spec.sync):
            return False
        if self._checksum is None or self._checksum_fn is None:
            return True
        (stored,) = self._checksum.unpack_from(frame, self._body_end)
        return bool(stored == self._checksum_fn(self._covered(frame)))

    def decode(self, frame: bytes) -> dict[str, int | float]:
        """The field values of one frame (checksum not checked; see :meth:`checksum_ok`).

        Raises:
            ValueError: the frame has the wrong length.
        """
        if len(frame) != self.spec.length:
            raise ValueError(
                f"{len(frame)}-byte frame, spec {self.spec.name} has {self.spec.length}"
            )
        values = self._fields.unpack_from(frame, self._n_sync)
        return {f.name: v for f, v in zip(self.spec.fields, values, strict=True)}

    def scanner(self, counters: DeviceCounters | None = None) -> FrameScanner:
        """A resynchronising scanner for this spec's frames."""
        return FrameScanner(
            sync=self.spec.sync,
            length=self.spec.length,
            is_valid=self.checksum_ok,
            counters=counters,
        )


@dataclass(frozen=True)
class FogFrame:
    """One decoded FOG frame.

    Attributes:
        counter: the raw sample counter.
        counter_unwrapped: the counter made monotonic from its first value.
        angle_counts: (3,) raw integrated angles about x, y, z.
        angle_rad: (3,) the same in radians (counts × the spec's scale).
        lost_before: frames the device sent but the link lost just before this one.
    """

    counter: int
    counter_unwrapped: int
    angle_counts: tuple[int, int, int]
    angle_rad: tuple[float, float, float]
    lost_before: int = 0


class FogStream:
    """FOG bytes → :class:`FogFrame` objects, with the link's losses counted.

    Args:
        spec: the frame declaration (name, dict or :class:`FrameSpec`).
        counters: where to count garbage, bad checksums, incomplete frames and ``device_lost``
            (sample-counter gaps, across the counter's wrap); new ones if None.

    Raises:
        ConfigError: the spec lacks an unsigned ``counter`` field or the three angle fields.
    """

    def __init__(
        self,
        spec: "str | Mapping[str, Any] | FrameSpec" = DEFAULT_SPEC,
        *,
        counters: DeviceCounters | None = None,
    ) -> None:
        self.spec = FrameSpec.load(spec)
        counter = self.spec.field(COUNTER_FIELD)
        if counter.type[0] != "u":
            raise ConfigError(
                f"frame spec {self.spec.name!r}: field 'counter' must be unsigned, "
                f"not {counter.type}"
            )
        self._scales = tuple(self.spec.field(name).scale or 1.0 for name in ANGLE_FIELDS)
        self.codec = FrameCodec(self.spec)
        self.counters = counters if counters is not None else DeviceCounters()
        self.scanner = self.codec.scanner(self.counters)
        self.unwrapper = Unwrapper(8 * counter.size)

    def feed(self, data: bytes) -> list[FogFrame]:
        """Frames completed by ``data`` (a repeated counter value counts as malformed)."""
        out: list[FogFrame] = []
        for raw in self.scanner.feed(data):
            values = self.codec.decode(raw)
            counter = int(values[COUNTER_FIELD])
            unwrapped, step = self.unwrapper.update(counter)
            lost = 0
            if step == 0:
                self.counters.malformed += 1
                log.debug("FOG counter %d repeated", counter)
            elif step is not None:
                lost = step - 1
                self.counters.device_lost += lost
            counts = tuple(int(values[name]) for name in ANGLE_FIELDS)
            rad = tuple(c * s for c, s in zip(counts, self._scales, strict=True))
            out.append(FogFrame(counter, unwrapped, counts, rad, lost))  # type: ignore[arg-type]
        return out

    def reset_framing(self) -> None:
        """Forget buffered bytes (after a reopen) but keep unwrapping the counter."""
        self.scanner = self.codec.scanner(self.counters)


def encode_fog_frame(
    codec: FrameCodec, *, counter: int, angle_counts: Sequence[int], **extra: int | float
) -> bytes:
    """A FOG frame from its counter and raw angle counts (other fields from ``extra`` or 0)."""
    values: dict[str, int | float] = dict(extra)
    values[COUNTER_FIELD] = int(counter)
    for name, count in zip(ANGLE_FIELDS, angle_counts, strict=True):
        values[name] = int(count)
    return codec.encode(values)


@register("fog_vg941")
class FogDevice(Device):
    """The Fizoptika VG941-3MD on a serial port: 600 Hz integrated angles, never commanded.

    Config keys: ``port`` (required), ``baud`` (default: the spec's), ``spec`` (default
    ``fog_vg941_3md``: a spec name or an inline declaration).

    ``open`` waits up to 1 s for the first valid frame, so a wrong port or baud rate fails there.
    Each sample's host time is the read return of the bytes that completed it; its device time is
    ``counter_unwrapped / rate_hz``. ``read`` raises DeviceError once no frame has come for 1 s.
    The counter keeps unwrapping across a reopen (valid if the outage was shorter than one
    counter period, 109 s at 600 Hz with a u16 counter); frames missed while the port was closed
    then count as ``device_lost``.
    """

    own_process = True  # the recorder reads it in a process of its own

    def __init__(self, name: str, config: dict[str, Any]) -> None:
        super().__init__(name, config)
        if "port" not in config:
            raise ConfigError(f"device {name!r}: the fog_vg941 backend needs a 'port'")
        self.port_path = str(config["port"])
        spec_cfg = config.get("spec", DEFAULT_SPEC)
        self.stream = FogStream(spec_cfg, counters=self.counters)
        self.spec = self.stream.spec
        self.baud = int(config.get("baud", self.spec.baud))
        self.spec.check_budget(self.baud)
        self._port: SerialPort | None = None
        self._held: list[Sample] = []
        self._last_frame_s = 0.0

    def _samples(self, frames: list[FogFrame], host_ns: int) -> list[Sample]:
        self.counters.samples += len(frames)
        return [
            Sample(
                topic=FOG,
                message=messages.fog_sample(
                    host_ns=host_ns,
                    counter=f.counter,
                    counter_unwrapped=f.counter_unwrapped,
                    angle_counts=f.angle_counts,
                    angle_rad=f.angle_rad,
                    checksum_ok=True,
                ),
                host_ns=host_ns,
                device_ns=ticks_to_ns(f.counter_unwrapped, self.spec.rate_hz),
                sequence=f.counter,
            )
            for f in frames
        ]

    def open(self) -> None:
        """Open the port and wait for the first valid frame.

        Raises:
            DeviceError: the port cannot be opened, or no valid frame came within 1 s.
        """
        self.close()
        self.stream.reset_framing()
        self._port = SerialPort(self.port_path, baud=self.baud, counters=self.counters)
        deadline = time.monotonic() + SILENCE_S
        try:
            while not self._held and time.monotonic() < deadline:
                data, host_ns = self._port.read_available(max(0.0, deadline - time.monotonic()))
                self._held = self._samples(self.stream.feed(data), host_ns)
        except DeviceError:
            self.close()
            raise
        if not self._held:
            self.close()
            raise DeviceError(
                f"no valid frame from the FOG on {self.port_path} at {self.baud} baud within "
                f"{SILENCE_S} s: check the port, the baud rate and the frame spec "
                f"{self.spec.name!r}"
            )
        self._last_frame_s = time.monotonic()
        log.info("%s: FOG on %s at %d baud", self.name, self.port_path, self.baud)

    def read(self, timeout_s: float) -> list[Sample]:
        """Samples that arrived within ``timeout_s``.

        Raises:
            DeviceError: the port vanished, or no frame for 1 s.
        """
        if self._port is None:
            raise DeviceError(f"{self.name} on {self.port_path}: read before open")
        if self._held:
            held, self._held = self._held, []
            return held
        data, host_ns = self._port.read_available(timeout_s)
        samples = self._samples(self.stream.feed(data), host_ns) if data else []
        now = time.monotonic()
        if samples:
            self._last_frame_s = now
        elif now - self._last_frame_s > SILENCE_S:
            raise DeviceError(f"{self.name} on {self.port_path}: no frames for {SILENCE_S} s")
        return samples

    def close(self) -> None:
        if self._port is not None:
            self._port.close()
            self._port = None

    def describe(self) -> dict[str, Any]:
        """Its :class:`~lbds.schemas.recording.rig_devices.FogDescription`, with the frame
        format's declaration."""
        s = self.spec
        return FogDescription(
            backend=self.backend,
            model="Fizoptika VG941-3MD",
            port=self.port_path,
            baud=self.baud,
            rate_hz=s.rate_hz,
            spec=s.name,
            frame_bytes=s.length,
            extra={
                "sync": s.sync.hex(" "),
                "byte_order": s.byte_order,
                "checksum": s.checksum_algorithm,
                "fields": [
                    {"name": f.name, "type": f.type, "scale": f.scale, "unit": f.unit}
                    for f in s.fields
                ],
            },
        ).to_json()
