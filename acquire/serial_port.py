"""Serial byte streams: the port itself, and the framing helpers the serial codecs share.

:class:`SerialPort` is the transport of the FOG and 3DM-GX1 backends: a thin wrapper over pyserial
that reads whatever arrived within a timeout and stamps it with the host clock when the read returns
(docs/architecture.md, "Time": the read return is as close to the wire as a serial port lets user
space get). It works on real ports (``/dev/ttyUSB0``) and on pseudo-terminal slaves (``/dev/pts/N``)
such as the emulators in :mod:`lbds.acquire.serial_emulators` hand out. Bytes the host receives
but the recorder does not read in time overrun the driver's buffers: where the driver exposes its
counters (Linux ``TIOCGICOUNT``: UART FIFO overruns and tty buffer overruns), the port adds them
to its device's ``driver_overruns`` (the recorder's loss) about once a second; pseudo-terminals
and some drivers do not, and the port then reports them as not exposed.

:class:`FrameScanner` cuts fixed-length frames out of a byte stream that may contain garbage,
truncated frames and corrupted frames, and resynchronises on the frame's sync (or header) bytes.
:class:`Unwrapper` turns a wrapping device counter into a monotonic one. Neither knows anything
about ports: the codecs in :mod:`lbds.acquire.fog` and :mod:`lbds.acquire.gx1` use them on bytes.
"""

import errno
import fcntl
import logging
import struct
import termios
import time
from collections.abc import Callable
from typing import Literal

import serial

from lbds.acquire.device import DeviceCounters, host_now_ns
from lbds.schemas.errors import DeviceError

log = logging.getLogger(__name__)

TIOCGICOUNT = getattr(termios, "TIOCGICOUNT", 0x545D)  # Linux
#: struct serial_icounter_struct: cts dsr rng dcd rx tx frame overrun parity brk buf_overrun
#: reserved[9], all int.
ICOUNTER = struct.Struct("@20i")
ICOUNT_OVERRUN, ICOUNT_BUF_OVERRUN = 7, 10
#: errors of a port whose driver has no interrupt counters (ptys: ENOTTY).
NOT_EXPOSED = {errno.ENOTTY, errno.EINVAL, errno.ENOSYS, errno.EOPNOTSUPP, 515}  # 515 ENOIOCTLCMD
OVERRUN_POLL_S = 1.0


def driver_overruns(fd: int) -> int | None:
    """The driver's overrun count of a serial port (UART FIFO + tty buffer), cumulative.

    Returns:
        The count, or None when the driver does not expose it (a pseudo-terminal).

    Raises:
        OSError: any other failure of the ioctl (the port vanished).
    """
    buffer = bytearray(ICOUNTER.size)
    try:
        fcntl.ioctl(fd, TIOCGICOUNT, buffer)
    except OSError as err:
        if err.errno in NOT_EXPOSED:
            return None
        raise
    counts = ICOUNTER.unpack(buffer)
    return int(counts[ICOUNT_OVERRUN]) + int(counts[ICOUNT_BUF_OVERRUN])


class SerialPort:
    """An open serial port (or pty slave), 8N1, no flow control.

    Args:
        path: the device path, e.g. ``/dev/ttyUSB0`` or ``/dev/pts/3``.
        baud: line speed in bit/s.
        exclusive: take an advisory lock so that a second recorder cannot open the same port.
        counters: where to add the driver's overruns since this open (``driver_overruns``) and
            say whether it exposes them (``host_drops``); none counted if None.

    Raises:
        DeviceError: the port does not exist, is busy, or rejects the settings.
    """

    def __init__(
        self,
        path: str,
        *,
        baud: int,
        exclusive: bool = True,
        counters: DeviceCounters | None = None,
    ) -> None:
        self.path = path
        self.baud = baud
        self.counters = counters
        self._overruns: int | None = None  # the driver's count at the last poll
        self._next_poll = 0.0
        self._timeout_s: float | None = 0.0
        try:
            self._serial = serial.Serial(
                path, baudrate=baud, timeout=self._timeout_s, exclusive=exclusive
            )
        except (serial.SerialException, OSError, ValueError) as err:
            raise DeviceError(
                f"{path}: cannot open the serial port at {baud} baud ({err}): check that the "
                "device is connected and the path is right"
            ) from err
        log.debug("opened %s at %d baud", path, baud)
        if counters is not None:
            try:
                self._overruns = driver_overruns(self._serial.fileno())
            except OSError as err:
                log.debug("%s: no overrun counters (%s)", path, err)
            counters.host_drops = "TIOCGICOUNT" if self._overruns is not None else "not exposed"
            self._next_poll = time.monotonic() + OVERRUN_POLL_S

    def poll_overruns(self) -> None:
        """Add the driver's overruns since the last poll to the counters (if it exposes them)."""
        if self._overruns is None or self.counters is None:
            return
        try:
            count = driver_overruns(self._serial.fileno())
        except (OSError, ValueError) as err:
            raise self._lost(err) from err
        if count is None:
            return
        self.counters.driver_overruns += max(0, count - self._overruns)  # 0 after a reset
        self._overruns = count

    @property
    def is_open(self) -> bool:
        return bool(self._serial.is_open)

    def _lost(self, err: Exception) -> DeviceError:
        return DeviceError(f"{self.path}: serial port lost ({err}): check the cable and the device")

    def read_available(self, timeout_s: float) -> tuple[bytes, int]:
        """Wait up to ``timeout_s`` for data, then take everything that has arrived.

        Args:
            timeout_s: the longest wait for the first byte; 0 polls.

        Returns:
            The bytes (maybe empty) and the host time in ns at which the read returned.

        Raises:
            DeviceError: the port vanished (unplugged adapter, closed pty master).
        """
        timeout = max(0.0, float(timeout_s))
        try:
            if timeout != self._timeout_s:  # pyserial reconfigures the port on every change
                self._serial.timeout = timeout
                self._timeout_s = timeout
            data = self._serial.read(max(1, self._serial.in_waiting))
            if data:
                more = self._serial.in_waiting
                if more:
                    data += self._serial.read(more)
        except (serial.SerialException, OSError) as err:
            raise self._lost(err) from err
        host_ns = host_now_ns()
        if self._overruns is not None and (now := time.monotonic()) >= self._next_poll:
            self._next_poll = now + OVERRUN_POLL_S
            self.poll_overruns()
        return data, host_ns

    def write(self, data: bytes) -> None:
        """Send ``data`` and wait until the OS has handed it to the line.

        Raises:
            DeviceError: the port vanished.
        """
        try:
            self._serial.write(data)
            self._serial.flush()
        except (serial.SerialException, OSError) as err:
            raise self._lost(err) from err

    def discard_input(self, *, quiet_s: float, max_s: float) -> int:
        """Read and drop bytes until the line has been quiet for ``quiet_s`` (at most ``max_s``).

        Returns:
            How many bytes were dropped.
        """
        dropped = 0
        deadline = time.monotonic() + max_s
        while time.monotonic() < deadline:
            data, _ = self.read_available(min(quiet_s, max(0.0, deadline - time.monotonic())))
            if not data:
                break
            dropped += len(data)
        return dropped

    def close(self) -> None:
        """Release the port (counting its last overruns); safe to call twice."""
        if self._overruns is not None and self._serial.is_open:
            try:
                self.poll_overruns()
            except DeviceError as err:
                log.debug("%s: last overrun count: %s", self.path, err)
        try:
            self._serial.close()
        except (serial.SerialException, OSError) as err:
            log.debug("closing %s: %s", self.path, err)


class FrameScanner:
    """Cuts fixed-length frames out of a byte stream and resynchronises after damage.

    A frame starts with ``sync`` (the FOG's sync bytes, or a GX1 reply's header byte) and is
    ``length`` bytes long; ``is_valid`` checks it (its checksum). The scanner tries every position
    where ``sync`` occurs and takes a candidate that passes the check as soon as its last byte
    arrives, unless ``sync`` occurs inside it: then it waits for the bytes that decide whether a
    valid frame starts there, and if one does, drops the candidate for it (unless only the
    candidate is followed by a next frame's sync). That check keeps a frame cut short (bytes
    lost on the line) from swallowing the next frame when the stub and the next frame's head
    pass an 8-bit checksum together (1 in 256). ``confirm`` says when to
    check: ``"always"`` (weak checksums, rare sync bytes: the FOG), ``"resync"`` (only after
    garbage or damage: a 1-byte header that data often contains, under a 16-bit checksum: the
    GX1 stream), ``"never"`` (one reply to a command, which nothing follows). So no valid frame
    is lost to garbage, truncation or corruption; garbage that passes the check adds a spurious
    frame (which, unchecked, could hide a real frame it overlaps).

    Bytes that are not part of a valid frame are classified once they are known:

    * ``garbage_bytes``: every byte outside valid frames (including those of damaged frames),
      so ``bytes fed = frames × length + garbage_bytes + pending``;
    * ``bad_checksums``: a sync-started, full-length stretch that failed the check and contains
      no start of a valid frame (a frame corrupted in place);
    * ``incomplete_frames``: a sync-started stretch cut short by the next valid frame (bytes
      lost on the line).

    Args:
        sync: the bytes every frame starts with.
        length: the frame length in bytes, sync included.
        is_valid: whether a ``length``-byte candidate is a good frame.
        counters: where to count (a backend passes its ``DeviceCounters``); new ones if None.
        confirm: when to look for a valid frame inside a valid candidate (see above).
    """

    def __init__(
        self,
        *,
        sync: bytes,
        length: int,
        is_valid: Callable[[bytes], bool],
        counters: DeviceCounters | None = None,
        confirm: Literal["always", "resync", "never"] = "always",
    ) -> None:
        if not sync or length < len(sync):
            raise ValueError(f"frame of {length} bytes cannot start with {len(sync)} sync bytes")
        self.sync = bytes(sync)
        self.length = length
        self.is_valid = is_valid
        self.confirm = confirm
        self.counters = counters if counters is not None else DeviceCounters()
        self.frames = 0
        self._buf = bytearray()  # starts at the first byte not yet classified
        self._scan = 0  # positions before this cannot start a valid frame
        self._locked = False  # the buffer starts right after a valid frame

    @property
    def pending(self) -> int:
        """Bytes held back: a possible frame still arriving, or bytes not yet classified."""
        return len(self._buf)

    def feed(self, data: bytes, *, limit: int | None = None) -> list[bytes]:
        """Add bytes; return the valid frames completed by them, in stream order.

        Args:
            data: the next bytes of the stream.
            limit: stop after this many frames; the rest stays buffered (see :meth:`remainder`).

        Returns:
            The frames, each ``length`` bytes with sync and checksum.
        """
        buf = self._buf
        buf += data
        out: list[bytes] = []
        while limit is None or len(out) < limit:
            i = buf.find(self.sync, self._scan)
            if i < 0:
                self._scan = max(self._scan, len(buf) - len(self.sync) + 1)
                if self._scan > 0:
                    self._locked = False
                break
            if i > 0:
                self._locked = False
            if i + self.length > len(buf):
                self._scan = i
                break
            frame = bytes(buf[i : i + self.length])
            verdict = self.is_valid(frame)
            if verdict and (
                self.confirm == "always" or (self.confirm == "resync" and not self._locked)
            ):
                overlap = self._valid_overlap(i)
                if overlap is None:  # a sync inside the candidate still arriving: wait
                    self._scan = i
                    break
                verdict = not overlap
            if not verdict:
                self._locked = False
                self._scan = i + 1
                continue
            self._classify(i, frame_follows=True)
            del buf[: self.length]
            self._scan = 0
            self._locked = True
            self.frames += 1
            out.append(frame)
        self._classify(self._scan, frame_follows=False)
        return out

    def _valid_overlap(self, i: int) -> bool | None:
        """Whether a valid frame starting inside the valid candidate at ``i`` beats it.

        The inner frame wins unless the candidate, and not the inner frame, is followed by the
        sync of a next frame (a real frame with sync-like data inside it). None: not known yet.
        """
        buf, end, n_sync = self._buf, i + self.length, len(self.sync)
        j = buf.find(self.sync, i + 1, end + n_sync - 1)
        while j >= 0:
            if j + self.length > len(buf):
                return None
            if self.is_valid(bytes(buf[j : j + self.length])):
                break
            j = buf.find(self.sync, j + 1, end + n_sync - 1)
        else:
            return False
        if j + self.length + n_sync > len(buf):
            return None
        candidate_continues = buf[end : end + n_sync] == self.sync
        inner_continues = buf[j + self.length : j + self.length + n_sync] == self.sync
        return not (candidate_continues and not inner_continues)

    def remainder(self) -> bytes:
        """Hand over the buffered bytes (e.g. to a scanner for another reply) and forget them."""
        rest = bytes(self._buf)
        self._buf.clear()
        self._scan = 0
        self._locked = False
        return rest

    def _classify(self, limit: int, *, frame_follows: bool) -> None:
        """Classify and drop the bytes before ``limit``, none of which starts a valid frame.

        With ``frame_follows`` a valid frame starts at ``limit``, so a sync-started stretch that
        reaches into it was a frame cut short; otherwise such a stretch waits for more scanning.
        """
        buf, c, n_sync = self._buf, self.counters, len(self.sync)
        p = 0
        while p < limit:
            q = buf.find(self.sync, p, limit + n_sync - 1)
            if q < 0 or q >= limit:
                c.garbage_bytes += limit - p
                p = limit
            elif q > p:
                c.garbage_bytes += q - p
                p = q
            elif p + self.length <= limit:
                c.bad_checksums += 1
                c.garbage_bytes += self.length
                p += self.length
            elif frame_follows:
                c.incomplete_frames += 1
                c.garbage_bytes += limit - p
                p = limit
            else:
                break
        del buf[:p]
        self._scan -= p


class Unwrapper:
    """Makes a wrapping counter (a u16 sample counter or timer) monotonic.

    The unwrapped value starts at the first raw value and then advances by the forward distance
    modulo ``2**bits`` between consecutive raw values, so a device that skipped values or wrapped
    keeps counting up. (A gap longer than one full period cannot be seen.)

    Args:
        bits: the counter's width.
    """

    def __init__(self, bits: int = 16) -> None:
        self.modulus = 1 << bits
        self._last: int | None = None
        self.value = 0

    def update(self, raw: int) -> tuple[int, int | None]:
        """Feed the next raw value.

        Returns:
            The unwrapped value and the step from the previous one (None for the first value;
            1 for consecutive samples, 0 for a repeated value).
        """
        raw %= self.modulus
        if self._last is None:
            self._last = raw
            self.value = raw
            return raw, None
        step = (raw - self._last) % self.modulus
        self._last = raw
        self.value += step
        return self.value, step
