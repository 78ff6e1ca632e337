"""The MicroStrain 3DM-GX1: its command/reply codec and the ``gx1`` backend.

Protocol (docs/architecture.md, "Devices", checked against MicroStrain's 3DM-G/3DM-GX1 interface
code and the ROS ``microstrain_3dmgx1_imu`` driver, since the GX1 manual itself was not at hand):

* Commands are single bytes, some followed by arguments: continuous mode ``10 00 <cmd>`` (the
  ``00`` confirms intent; ``<cmd>`` = 0 stops it), EEPROM read ``28 <addr hi> <addr lo>``.
* Every reply starts with a header byte that echoes the command, followed by big-endian 16-bit
  words and a u16 checksum = header byte + the sum of all the words, modulo 65536 (the timer
  word included). Replies to measurement, EEPROM and continuous-mode commands end their words
  with the timer ticks (u16, 6.5536 ms); the firmware-version and serial-number replies have no
  timer word.
* Lengths: raw sensor 0x01, gyro-stabilised vectors 0x02, instantaneous vectors 0x03: 23 bytes
  (mag xyz, accel xyz, gyro xyz, timer); Euler 0x0D / 0x0E: 11; temperature 0x07: 7; EEPROM read
  0x28: 7 (value, timer); continuous mode 0x10: 7 (the command echoed as a word, timer);
  firmware version 0xF0 and serial number 0xF1: 5 (value).
* Gain scales live in EEPROM: 130 gyro, 230 accel, 232 mag; physical = counts ÷ (32768000 /
  scale) in rad/s, g and gauss. The firmware number reads as ``#.#.##`` (3103 → "3.1.03").

The default line speed is 38400 baud; 333 raw replies a second need 115200.
"""

import logging
import struct
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from lbds.acquire import messages
from lbds.acquire.device import Device, DeviceCounters, Sample, register
from lbds.acquire.serial_port import FrameScanner, SerialPort, Unwrapper
from lbds.schemas.devices import GX1_TICK_NS, gx1_counts_per_unit
from lbds.schemas.errors import ConfigError, DeviceError
from lbds.schemas.recording.rig_devices import Gx1Description
from lbds.schemas.topics import IMU

log = logging.getLogger(__name__)

CMD_RAW_SENSOR = 0x01
CMD_GYRO_VECTORS = 0x02
CMD_INSTANT_VECTORS = 0x03
CMD_TEMPERATURE = 0x07
CMD_INSTANT_EULER = 0x0D
CMD_GYRO_EULER = 0x0E
CMD_CONTINUOUS = 0x10
CMD_READ_EEPROM = 0x28
CMD_FIRMWARE_VERSION = 0xF0
CMD_SERIAL_NUMBER = 0xF1

#: reply length in bytes (header and checksum included) per command byte.
REPLY_LENGTH = {
    CMD_RAW_SENSOR: 23,
    CMD_GYRO_VECTORS: 23,
    CMD_INSTANT_VECTORS: 23,
    CMD_TEMPERATURE: 7,
    CMD_INSTANT_EULER: 11,
    CMD_GYRO_EULER: 11,
    CMD_CONTINUOUS: 7,
    CMD_READ_EEPROM: 7,
    CMD_FIRMWARE_VERSION: 5,
    CMD_SERIAL_NUMBER: 5,
}
#: replies without a timer word.
NO_TIMER = frozenset({CMD_FIRMWARE_VERSION, CMD_SERIAL_NUMBER})
#: commands whose 23-byte reply is mag, accel, gyro vectors + timer (what the backend streams).
VECTOR_COMMANDS = (CMD_RAW_SENSOR, CMD_GYRO_VECTORS, CMD_INSTANT_VECTORS)

EEPROM_GAIN_GYRO = 130
EEPROM_GAIN_ACCEL = 230
EEPROM_GAIN_MAG = 232
TICK_NS = GX1_TICK_NS  # one timer tick, 6.5536 ms
STOP_CONTINUOUS = bytes([CMD_CONTINUOUS, 0x00, 0x00])
DEFAULT_BAUD = 115_200
SILENCE_S = 1.0


def checksum(body: bytes) -> int:
    """The GX1 checksum of a reply without its last two bytes: header + Σ BE words, mod 65536."""
    words = struct.unpack(f">{(len(body) - 1) // 2}H", body[1 : 1 + 2 * ((len(body) - 1) // 2)])
    return (body[0] + sum(words)) & 0xFFFF


def encode_reply(header: int, words: Sequence[int]) -> bytes:
    """A reply: header byte, the words (signed or unsigned, taken mod 65536) and the checksum.

    Args:
        header: the command byte it answers.
        words: every 16-bit word after the header, the timer ticks last where the reply has them.
    """
    body = bytes([header]) + struct.pack(f">{len(words)}H", *(int(w) & 0xFFFF for w in words))
    return body + struct.pack(">H", checksum(body))


def reply_ok(frame: bytes) -> bool:
    """Whether a whole reply's stored checksum matches its contents."""
    if len(frame) < 3 or len(frame) % 2 == 0:
        return False
    (stored,) = struct.unpack_from(">H", frame, len(frame) - 2)
    return bool(stored == checksum(frame[:-2]))


@dataclass(frozen=True)
class Reply:
    """A decoded reply.

    Attributes:
        command: the header byte.
        words: the data words as signed int16, without the timer.
        timer_ticks: the u16 timer, or None for replies without one.
    """

    command: int
    words: tuple[int, ...]
    timer_ticks: int | None


def decode_reply(frame: bytes) -> Reply:
    """Split a reply (checksum not checked; see :func:`reply_ok`).

    Raises:
        ValueError: the length is not 1 + 2·n + 2.
    """
    if len(frame) < 3 or len(frame) % 2 == 0:
        raise ValueError(f"a {len(frame)}-byte GX1 reply cannot hold whole words")
    n = (len(frame) - 3) // 2
    unsigned = struct.unpack_from(f">{n}H", frame, 1)
    if frame[0] in NO_TIMER or n == 0:
        data, timer = unsigned, None
    else:
        data, timer = unsigned[:-1], unsigned[-1]
    signed = tuple(w - 0x10000 if w >= 0x8000 else w for w in data)
    return Reply(command=frame[0], words=signed, timer_ticks=timer)


@dataclass(frozen=True)
class Vectors:
    """A 23-byte vectors reply (raw sensor 0x01, or 0x02/0x03): int16 counts per axis."""

    command: int
    mag: tuple[int, int, int]
    accel: tuple[int, int, int]
    gyro: tuple[int, int, int]
    timer_ticks: int


def encode_vectors(
    *,
    mag: Sequence[int],
    accel: Sequence[int],
    gyro: Sequence[int],
    timer_ticks: int,
    command: int = CMD_RAW_SENSOR,
) -> bytes:
    """The 23-byte reply to 0x01 / 0x02 / 0x03."""
    return encode_reply(command, [*mag, *accel, *gyro, timer_ticks])


def decode_vectors(frame: bytes) -> Vectors:
    """The counts of a 23-byte vectors reply (checksum not checked).

    Raises:
        ValueError: not a 23-byte reply.
    """
    if len(frame) != 23:
        raise ValueError(f"a vectors reply has 23 bytes, not {len(frame)}")
    reply = decode_reply(frame)
    w = reply.words
    assert reply.timer_ticks is not None
    return Vectors(reply.command, w[0:3], w[3:6], w[6:9], reply.timer_ticks)  # type: ignore[arg-type]


def continuous_command(command: int) -> bytes:
    """``10 00 <command>``: stream ``command``'s reply continuously (0 stops)."""
    return bytes([CMD_CONTINUOUS, 0x00, command & 0xFF])


def read_eeprom_command(address: int) -> bytes:
    """``28 <hi> <lo>``: read the 16-bit EEPROM word at ``address``."""
    return bytes([CMD_READ_EEPROM, (address >> 8) & 0xFF, address & 0xFF])


def firmware_string(number: int) -> str:
    """The firmware number as the GX1 tools print it: 3103 → "3.1.03"."""
    return f"{number // 1000}.{(number % 1000) // 100}.{number % 100:02d}"


def firmware_number(text: str) -> int:
    """The inverse of :func:`firmware_string`: "3.1.03" → 3103.

    Raises:
        ValueError: not ``major.minor.build``.
    """
    major, minor, build = (int(part) for part in text.split("."))
    return major * 1000 + minor * 100 + build


@dataclass(frozen=True)
class GainScales:
    """The three EEPROM gain scales (130 gyro, 230 accel, 232 mag)."""

    gyro: int
    accel: int
    mag: int

    def physical(self, v: Vectors) -> tuple[list[float], list[float], list[float]]:
        """(gauss, g, rad/s), each (3,), of a vectors reply."""
        return (
            [c / gx1_counts_per_unit(self.mag) for c in v.mag],
            [c / gx1_counts_per_unit(self.accel) for c in v.accel],
            [c / gx1_counts_per_unit(self.gyro) for c in v.gyro],
        )

    def as_dict(self) -> dict[str, int]:
        return {"gyro": self.gyro, "accel": self.accel, "mag": self.mag}


@dataclass(frozen=True)
class Gx1Frame:
    """One streamed vectors reply with its unwrapped timer."""

    vectors: Vectors
    timer_ticks_unwrapped: int


class Gx1Stream:
    """Continuous-mode bytes → :class:`Gx1Frame` objects.

    Resynchronises by scanning for the header byte and validating the checksum (on failure it
    moves on by one byte); counts garbage bytes, bad checksums and incomplete replies. The timer
    unwraps from its first value. A reopen keeps the unwrapper (pass ``unwrapper``).

    Args:
        command: the streamed command (its byte is the header).
        counters: where to count; new ones if None.
        unwrapper: carry the timer unwrapping over from an earlier stream.
    """

    def __init__(
        self,
        command: int = CMD_RAW_SENSOR,
        *,
        counters: DeviceCounters | None = None,
        unwrapper: Unwrapper | None = None,
    ) -> None:
        if command not in VECTOR_COMMANDS:
            raise ConfigError(f"3DM-GX1 command 0x{command:02X} is not a vectors command")
        self.command = command
        self.counters = counters if counters is not None else DeviceCounters()
        self.scanner = FrameScanner(
            sync=bytes([command]),
            length=REPLY_LENGTH[command],
            is_valid=reply_ok,
            counters=self.counters,
            confirm="resync",
        )
        self.unwrapper = unwrapper if unwrapper is not None else Unwrapper(16)

    def feed(self, data: bytes) -> list[Gx1Frame]:
        out = []
        for raw in self.scanner.feed(data):
            v = decode_vectors(raw)
            unwrapped, _ = self.unwrapper.update(v.timer_ticks)
            out.append(Gx1Frame(v, unwrapped))
        return out


def _parse_command(value: Any) -> int:
    try:
        command = int(value, 0) if isinstance(value, str) else int(value)
    except (TypeError, ValueError) as err:
        raise ConfigError(f"gx1 command {value!r}: give a number such as 0x01") from err
    if command not in VECTOR_COMMANDS:
        known = ", ".join(f"0x{c:02X}" for c in VECTOR_COMMANDS)
        raise ConfigError(f"gx1 command 0x{command:02X}: the backend streams {known}")
    return command


@register("gx1")
class Gx1Device(Device):
    """A 3DM-GX1 in continuous mode.

    Config keys: ``port`` (required), ``baud`` (default 115200), ``command`` (default 0x01, raw
    sensor; 0x02 / 0x03 stream the stabilised / instantaneous vectors in the same message).

    ``open`` stops any running stream, reads the firmware version, the serial number and the
    three gain scales from EEPROM, then starts continuous mode. Each sample's host time is the
    read return of the bytes that completed it, its device time the unwrapped timer × 6.5536 ms,
    its MCAP sequence the raw timer. ``read`` raises DeviceError once no reply has come for 1 s.
    """

    own_process = True  # the recorder reads it in a process of its own

    QUERY_TIMEOUT_S = 0.25
    QUERY_TRIES = 2

    def __init__(self, name: str, config: dict[str, Any]) -> None:
        super().__init__(name, config)
        if "port" not in config:
            raise ConfigError(f"device {name!r}: the gx1 backend needs a 'port'")
        self.port_path = str(config["port"])
        self.baud = int(config.get("baud", DEFAULT_BAUD))
        self.command = _parse_command(config.get("command", CMD_RAW_SENSOR))
        self.firmware: str | None = None
        self.serial_number: int | None = None
        self.gain_scales: GainScales | None = None
        self._port: SerialPort | None = None
        self._stream: Gx1Stream | None = None
        self._unwrapper = Unwrapper(16)
        self._held: list[Sample] = []
        self._last_reply_s = 0.0

    def _no_reply(self) -> DeviceError:
        return DeviceError(
            f"no valid reply from the 3DM-GX1 on {self.port_path} at {self.baud} baud: "
            "check the port and baud rate"
        )

    def _query(self, port: SerialPort, command: bytes) -> Reply:
        """Send a command and wait for its checksummed reply (retrying once)."""
        header = command[0]
        for _ in range(self.QUERY_TRIES):
            port.write(command)
            scanner = FrameScanner(
                sync=bytes([header]),
                length=REPLY_LENGTH[header],
                is_valid=reply_ok,
                confirm="never",
            )
            deadline = time.monotonic() + self.QUERY_TIMEOUT_S
            while (left := deadline - time.monotonic()) > 0:
                data, _ = port.read_available(left)
                frames = scanner.feed(data, limit=1)
                if frames:
                    return decode_reply(frames[0])
            log.debug("%s: no reply to %s", self.port_path, command.hex(" "))
        raise self._no_reply()

    def _start_stream(self, port: SerialPort) -> None:
        """Start continuous mode; wait for its confirmation (or, failing that, the stream)."""
        port.write(continuous_command(self.command))
        ack = FrameScanner(
            sync=bytes([CMD_CONTINUOUS]), length=7, is_valid=reply_ok, confirm="never"
        )
        probe = Gx1Stream(self.command)
        deadline = time.monotonic() + self.QUERY_TIMEOUT_S * self.QUERY_TRIES
        while (left := deadline - time.monotonic()) > 0:
            data, host_ns = port.read_available(left)
            probe.feed(data)
            frames = ack.feed(data, limit=1)
            while frames:
                if decode_reply(frames[0]).words[:1] == (self.command,):
                    self._stream = Gx1Stream(
                        self.command, counters=self.counters, unwrapper=self._unwrapper
                    )
                    self._held = self._samples(self._stream.feed(ack.remainder()), host_ns)
                    return
                frames = ack.feed(b"", limit=1)
            if probe.scanner.frames >= 3:
                log.warning("%s: streaming without a continuous-mode reply", self.port_path)
                self._stream = Gx1Stream(
                    self.command, counters=self.counters, unwrapper=self._unwrapper
                )
                return
        raise DeviceError(
            f"the 3DM-GX1 on {self.port_path} did not start continuous mode 0x{self.command:02X}:"
            " check its firmware supports it"
        )

    def open(self) -> None:
        """Connect, identify the unit, read its gain scales and start continuous mode.

        Raises:
            DeviceError: the port cannot be opened or the unit does not answer.
        """
        self.close()
        port = SerialPort(self.port_path, baud=self.baud, counters=self.counters)
        self._port = port
        try:
            port.write(STOP_CONTINUOUS)
            port.discard_input(quiet_s=0.03, max_s=0.5)
            firmware = self._query(port, bytes([CMD_FIRMWARE_VERSION])).words[0] & 0xFFFF
            serial_number = self._query(port, bytes([CMD_SERIAL_NUMBER])).words[0] & 0xFFFF
            scales = [
                self._query(port, read_eeprom_command(address)).words[0]
                for address in (EEPROM_GAIN_GYRO, EEPROM_GAIN_ACCEL, EEPROM_GAIN_MAG)
            ]
            if min(scales) <= 0:
                raise DeviceError(
                    f"the 3DM-GX1 on {self.port_path} reports gain scales {scales} (EEPROM 130, "
                    "230, 232): they must be positive; restore its EEPROM"
                )
            self.firmware = firmware_string(firmware)
            self.serial_number = serial_number
            self.gain_scales = GainScales(gyro=scales[0], accel=scales[1], mag=scales[2])
            self._start_stream(port)
        except DeviceError:
            self.close()
            raise
        self._last_reply_s = time.monotonic()
        log.info(
            "%s: 3DM-GX1 %s firmware %s on %s, gain scales %s",
            self.name,
            self.serial_number,
            self.firmware,
            self.port_path,
            self.gain_scales,
        )

    def _samples(self, frames: list[Gx1Frame], host_ns: int) -> list[Sample]:
        assert self.gain_scales is not None
        self.counters.samples += len(frames)
        out = []
        for f in frames:
            v = f.vectors
            mag, accel, gyro = self.gain_scales.physical(v)
            message = messages.gx1_raw_sample(
                host_ns=host_ns,
                timer_ticks=v.timer_ticks,
                timer_ticks_unwrapped=f.timer_ticks_unwrapped,
                mag_counts=v.mag,
                accel_counts=v.accel,
                gyro_counts=v.gyro,
                magnetic_field_gauss=mag,
                acceleration_g=accel,
                angular_velocity_rad_s=gyro,
                command=v.command,
                checksum_ok=True,
            )
            out.append(
                Sample(
                    topic=IMU,
                    message=message,
                    host_ns=host_ns,
                    device_ns=f.timer_ticks_unwrapped * TICK_NS,
                    sequence=v.timer_ticks,
                )
            )
        return out

    def read(self, timeout_s: float) -> list[Sample]:
        """Samples that arrived within ``timeout_s``.

        Raises:
            DeviceError: the port vanished, or no reply for 1 s.
        """
        if self._port is None or self._stream is None:
            raise DeviceError(f"{self.name} on {self.port_path}: read before open")
        if self._held:
            held, self._held = self._held, []
            self._last_reply_s = time.monotonic()
            return held
        data, host_ns = self._port.read_available(timeout_s)
        samples = self._samples(self._stream.feed(data), host_ns) if data else []
        now = time.monotonic()
        if samples:
            self._last_reply_s = now
        elif now - self._last_reply_s > SILENCE_S:
            raise DeviceError(f"{self.name} on {self.port_path}: no replies for {SILENCE_S} s")
        return samples

    def close(self) -> None:
        """Stop continuous mode and release the port; safe to call twice."""
        port, self._port, self._stream = self._port, None, None
        if port is None:
            return
        try:
            port.write(STOP_CONTINUOUS)
            port.discard_input(quiet_s=0.02, max_s=0.2)
        except DeviceError as err:
            log.debug("%s: stopping continuous mode: %s", self.port_path, err)
        port.close()

    def describe(self) -> dict[str, Any]:
        """Its :class:`~lbds.schemas.recording.rig_devices.Gx1Description`."""
        return Gx1Description(
            backend=self.backend,
            model="MicroStrain 3DM-GX1",
            port=self.port_path,
            baud=self.baud,
            timer_tick_s=TICK_NS / 1e9,
            gain_scales=None if self.gain_scales is None else self.gain_scales.as_dict(),
            extra={
                "command": self.command,
                "firmware": self.firmware,
                "serial_number": self.serial_number,
            },
        ).to_json()
