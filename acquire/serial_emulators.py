"""A FOG and a 3DM-GX1 emulated on pseudo-terminals, for ``lbds emulate`` and the tests.

Each emulator opens a pty pair, serves the device's side on the master in a daemon thread and
hands out the slave path (``/dev/pts/N``), which a backend opens like any serial port. Both
replay :class:`~lbds.acquire.virtual_rig.sensors.SensorSamples` from the virtual rig in real
time: the FOG writes frame k at ``t0 + device_s[k] - device_s[0]``; the GX1 samples every
``model.period_s`` (its own 333 Hz, finer than its 6.5536 ms timer) and, in continuous mode,
writes sample k at ``t0 + k · period_s``.

Behaviour worth knowing:

* **Power-up.** With ``start_on_open`` (the default) the device's clock ``t0`` starts when a
  reader first opens the slave (plus 20 ms, so that pyserial's input flush on open is over), so
  a recorder started later still sees the stream from its first sample. Otherwise ``t0`` is
  :meth:`start`. Frames written while no reader has the slave open are lost, as on a real line.
* **Baud rate.** A pty carries bytes at any speed, so the emulator enforces its ``baud``: before
  each write and on each command it compares the line speed the reader set (``tcgetattr`` on the
  master shows the slave's settings). On a mismatch it writes random bytes in place of each frame
  (as many as the reader's UART would assemble from it; counted in ``garbled``) and ignores what
  the reader sends (a GX1 then never answers).
* **A slow reader.** Writes are non-blocking. If the pty buffer (about 20 KiB on Linux) is full,
  the bytes that do not fit are discarded, like a UART overrun: the frame counts in
  ``overflowed`` (not ``sent``) and the reader may see it truncated. Nothing is lost silently.
* **Replugging.** With ``link`` the port is also reachable at that path, a symbolic link to the
  slave (as udev's ``/dev/serial/by-id/…`` names follow a USB adapter). :meth:`replug` pulls
  the adapter out: the pty closes (a reader sees the port vanish), the link goes, and after
  ``down_s`` a new pty appears behind the same link. The device never loses power: its clock
  and counters run on, and the frames it produced while unplugged count in ``unplugged``.
* **Counters.** ``sent``: stream frames written whole (for the GX1 its continuous-mode
  replies; its answers to commands count in ``replies``); ``dropped``: frames skipped on
  purpose (``loss``; their sample indices in ``dropped_indices``); ``garbage_bytes``: random
  bytes inserted on purpose (``garbage_every``); ``garbled``, ``overflowed`` and ``unplugged``
  as above. ``finished`` is set once the last sample's time has passed.
"""

import errno
import logging
import math
import os
import select
import termios
import threading
import time
import tty
from collections.abc import Mapping
from typing import Any, Self

import numpy as np

from lbds.acquire import gx1
from lbds.acquire.fog import DEFAULT_SPEC, FrameCodec, FrameSpec, encode_fog_frame
from lbds.acquire.virtual_rig.sensors import Gx1Model, SensorSamples

log = logging.getLogger(__name__)

DEFAULT_GX1 = Gx1Model()

_BAUDS = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600, 1_000_000, 1_500_000)
SPEED_BAUD = {getattr(termios, f"B{b}"): b for b in _BAUDS if hasattr(termios, f"B{b}")}
SETTLE_S = 0.02  # after a reader opens the slave, before the device starts talking


class PtyEmulator:
    """The pty, the thread, the counters and the line checks shared by both emulators.

    Args:
        baud: the device's line speed, enforced as described in the module docs.
        seed: seeds the losses and the garbage.
        start_on_open: start the device clock when a reader first opens the slave.
        link: also reach the port at this path (a symbolic link; see :meth:`replug`).
    """

    def __init__(
        self, *, baud: int, seed: int, start_on_open: bool, link: str | None = None
    ) -> None:
        self.baud = baud
        self.start_on_open = start_on_open
        self.link = link
        self.rng = np.random.default_rng(seed)
        self.sent = 0
        self.dropped = 0
        self.dropped_indices: list[int] = []
        self.garbage_bytes = 0
        self.garbled = 0
        self.overflowed = 0
        self.unplugged = 0
        self.replugs = 0
        self.path: str | None = None
        self.started = threading.Event()  # the device clock runs
        self.finished = threading.Event()  # the last sample's time has passed
        self._stop = threading.Event()
        self._master = -1
        self._line = threading.Lock()  # held while the pty is written or swapped
        self._thread: threading.Thread | None = None
        self._speed = getattr(termios, f"B{baud}", None)
        if self._speed is None:
            log.warning("baud %d has no termios constant: the emulator will not check it", baud)
        self.t0 = 0.0
        self.early_input = bytearray()

    # --- lifecycle --------------------------------------------------------------------------

    def start(self) -> str:
        """Open the pty and start the device thread.

        Returns:
            The path to give to the backend: ``link`` if given, else the slave's, e.g.
            ``/dev/pts/4``.
        """
        if self._thread is not None:
            raise RuntimeError("emulator already started")
        self._plug_in()
        self._thread = threading.Thread(
            target=self._main, name=f"{type(self).__name__} {self.path}", daemon=True
        )
        self._thread.start()
        log.info("%s on %s at %d baud", type(self).__name__, self.path, self.baud)
        return self.link or str(self.path)

    def _plug_in(self) -> None:
        """A new pty (and the link to it): the port appears."""
        master, slave = os.openpty()
        tty.setraw(slave)
        if self._speed is not None:
            attrs = termios.tcgetattr(slave)
            attrs[4] = attrs[5] = self._speed
            termios.tcsetattr(slave, termios.TCSANOW, attrs)
        self.path = os.ttyname(slave)
        os.close(slave)  # the reader opens it by path; until then nobody listens
        os.set_blocking(master, False)
        if self.link is not None:
            staged = f"{self.link}.{os.getpid()}.new"
            os.symlink(self.path, staged)
            os.replace(staged, self.link)
        with self._line:
            self._master = master

    def _pull_out(self) -> None:
        """Close the pty and remove the link: the port vanishes."""
        with self._line:
            master, self._master = self._master, -1
        if self.link is not None and os.path.islink(self.link):
            os.unlink(self.link)
        if master >= 0:
            os.close(master)

    def replug(self, *, down_s: float) -> None:
        """Unplug the port, wait ``down_s``, plug a new one in behind ``link`` (module docs)."""
        if self.link is None:
            raise RuntimeError("replug needs the emulator's link path")
        self._pull_out()
        self._stop.wait(down_s)
        if not self._stop.is_set():
            self._plug_in()
            self.replugs += 1
            log.info("%s replugged on %s (%s)", type(self).__name__, self.link, self.path)

    def stop(self) -> None:
        """Stop the thread and close the pty (a reader then sees the port vanish)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        self._pull_out()

    def __enter__(self) -> Self:
        self.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _main(self) -> None:
        try:
            if self.start_on_open and not self._wait_for_reader():
                return
            self.t0 = time.monotonic()
            self.started.set()
            self._run()
        except Exception:  # a dying emulator must say why; the reader just sees silence
            log.exception("%s on %s failed", type(self).__name__, self.path)
        finally:
            self.finished.set()

    def _run(self) -> None:
        raise NotImplementedError

    # --- the line ---------------------------------------------------------------------------

    def reader_baud(self) -> int | None:
        """The line speed the reader has set on the slave (None if not a standard one, or
        unplugged)."""
        try:
            return SPEED_BAUD.get(termios.tcgetattr(self._master)[5])
        except termios.error:
            return None

    def baud_matches(self) -> bool:
        if self._speed is None:
            return True
        return bool(termios.tcgetattr(self._master)[5] == self._speed)

    def _poll_input(self) -> bytes | None:
        """What the reader wrote (maybe b""), or None while no reader has the slave open."""
        with self._line:
            if self._master < 0:  # unplugged
                return None
            try:
                return os.read(self._master, 4096)
            except BlockingIOError:
                return b""
            except OSError as err:
                if err.errno == errno.EIO:
                    return None
                raise

    def _wait_for_reader(self) -> bool:
        """Wait until a reader opens the slave; keep what it wrote meanwhile in ``early_input``."""
        while not self._stop.is_set():
            data = self._poll_input()
            if data is not None:
                time.sleep(SETTLE_S)
                self.early_input += data
                return True
            time.sleep(0.002)
        return False

    def _write(self, data: bytes) -> int:
        """Write without blocking; how many bytes the pty took (none while unplugged)."""
        with self._line:
            if self._master < 0:
                return 0
            try:
                return os.write(self._master, data)
            except BlockingIOError:
                return 0

    def _garble(self, n_bytes: int) -> bytes:
        """What a reader at the wrong speed assembles from ``n_bytes`` of the device's bytes."""
        reader = self.reader_baud() or self.baud
        n = max(1, round(n_bytes * reader / self.baud))
        return bytes(self.rng.integers(0, 256, n, dtype=np.uint8))

    def _send_frame(self, frame: bytes) -> bool:
        """Put one frame on the line, honouring the baud check; True if it went out whole."""
        with self._line:
            if self._master < 0:
                self.unplugged += 1
                return False
            matches = self.baud_matches()
        if not matches:
            self._write(self._garble(len(frame)))
            self.garbled += 1
            return False
        if self._write(frame) == len(frame):
            return True
        self.overflowed += 1
        return False

    def _drop(self, index: int, loss: float) -> bool:
        if loss > 0 and self.rng.random() < loss:
            self.dropped += 1
            self.dropped_indices.append(index)
            return True
        return False


class FogEmulator(PtyEmulator):
    """The VG941-3MD: streams its frames from power-up, never reads anything.

    Args:
        samples: FOG samples of the virtual rig (fields ``counter``, ``angle_counts`` (N, 3)).
        spec: the frame declaration to encode with.
        loss: probability that a frame is skipped on purpose (a sample-counter gap).
        garbage_every: if > 0, every n-th frame is preceded by 1 … length-1 random bytes.
        seed: seeds the losses and the garbage.
        baud: the line speed (default: the spec's).
        start_on_open: see the module docs.
        link: also reach the port at this path (module docs, "Replugging").
    """

    def __init__(
        self,
        samples: SensorSamples,
        *,
        spec: "str | Mapping[str, Any] | FrameSpec" = DEFAULT_SPEC,
        loss: float = 0.0,
        garbage_every: int = 0,
        seed: int = 0,
        baud: int | None = None,
        start_on_open: bool = True,
        link: str | None = None,
    ) -> None:
        self.spec = FrameSpec.load(spec)
        super().__init__(
            baud=self.spec.baud if baud is None else baud,
            seed=seed,
            start_on_open=start_on_open,
            link=link,
        )
        self.samples = samples
        self.loss = loss
        self.garbage_every = garbage_every
        codec = FrameCodec(self.spec)
        counters = samples.fields["counter"].tolist()
        angles = samples.fields["angle_counts"].tolist()
        self.frames = [
            encode_fog_frame(codec, counter=c, angle_counts=a)
            for c, a in zip(counters, angles, strict=True)
        ]
        self.offsets_s = (samples.device_s - samples.device_s[0]).tolist()

    def _run(self) -> None:
        for i, frame in enumerate(self.frames):
            delay = self.t0 + self.offsets_s[i] - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if self._stop.is_set():
                return
            if self._drop(i, self.loss):
                continue
            if self.garbage_every > 0 and (i + 1) % self.garbage_every == 0:
                n = int(self.rng.integers(1, self.spec.length))
                self.garbage_bytes += self._write(bytes(self.rng.integers(0, 256, n, np.uint8)))
            if self._send_frame(frame):
                self.sent += 1


class Gx1Emulator(PtyEmulator):
    """The 3DM-GX1: answers its protocol and streams in continuous mode.

    Answers firmware version (0xF0), serial number (0xF1), EEPROM reads (0x28; the gain scales
    of ``model`` at 130, 230, 232, other addresses read 0), single-shot vectors 0x01 / 0x02 /
    0x03 (the current sample's counts, the same words for all three) and continuous mode
    ``10 00 <cmd>`` (confirmed by a 7-byte reply; ``cmd`` = 0 stops). Replies carry the current
    sample's timer ticks. Everything else is ignored, like the device (an EEPROM write ``29 …``
    is consumed whole). After the last sample it still answers, with the last sample, but
    streams nothing more.

    Args:
        samples: GX1 samples of the virtual rig (``timer_ticks``, ``mag_counts``,
            ``accel_counts``, ``gyro_counts``).
        model: firmware, serial number, gain scales and sampling period.
        seed: seeds the losses.
        loss: probability that a streamed reply is skipped on purpose.
        baud: the line speed (default 115200, the rig's).
        start_on_open: see the module docs.
        link: also reach the port at this path (module docs, "Replugging").

    Attributes:
        commands: every command received, as bytes, in order.
        continuous: the command being streamed, 0 when continuous mode is off.
        sent: streamed replies written whole (continuous mode); ``replies``: answers to
            commands written whole.
    """

    def __init__(
        self,
        samples: SensorSamples,
        *,
        model: Gx1Model = DEFAULT_GX1,
        seed: int = 0,
        loss: float = 0.0,
        baud: int = gx1.DEFAULT_BAUD,
        start_on_open: bool = True,
        link: str | None = None,
    ) -> None:
        super().__init__(baud=baud, seed=seed, start_on_open=start_on_open, link=link)
        self.samples = samples
        self.model = model
        self.loss = loss
        self.eeprom = {
            gx1.EEPROM_GAIN_GYRO: model.gain_scale_gyro,
            gx1.EEPROM_GAIN_ACCEL: model.gain_scale_accel,
            gx1.EEPROM_GAIN_MAG: model.gain_scale_mag,
        }
        self.commands: list[bytes] = []
        self.replies = 0
        self.ignored_bytes = 0
        self.continuous = 0
        f = samples.fields
        self._ticks = f["timer_ticks"].tolist()
        self._words = [
            [*m, *a, *g]
            for m, a, g in zip(
                f["mag_counts"].tolist(),
                f["accel_counts"].tolist(),
                f["gyro_counts"].tolist(),
                strict=True,
            )
        ]
        self._next = 0  # next sample to stream

    def _index_now(self) -> int:
        k = math.floor((time.monotonic() - self.t0) / self.model.period_s)
        return min(max(k, 0), len(self._ticks) - 1)

    def _reply(self, header: int, words: list[int]) -> None:
        if self._send_frame(gx1.encode_reply(header, words)):
            self.replies += 1

    def _handle(self, command: bytes) -> None:
        self.commands.append(command)
        head, k = command[0], self._index_now()
        ticks = self._ticks[k]
        if head == gx1.CMD_FIRMWARE_VERSION:
            self._reply(head, [gx1.firmware_number(self.model.firmware)])
        elif head == gx1.CMD_SERIAL_NUMBER:
            self._reply(head, [self.model.serial_number])
        elif head == gx1.CMD_READ_EEPROM:
            self._reply(head, [self.eeprom.get((command[1] << 8) | command[2], 0), ticks])
        elif head in gx1.VECTOR_COMMANDS:
            self._reply(head, [*self._words[k], ticks])
        elif head == gx1.CMD_CONTINUOUS and command[1] == 0x00:
            streamed = command[2]
            if streamed != 0 and streamed not in gx1.VECTOR_COMMANDS:
                log.debug("GX1 emulator: no continuous mode for 0x%02X", streamed)
                return
            self.continuous = streamed
            self._next = k + 1
            self._reply(head, [streamed, ticks])
        else:
            log.debug("GX1 emulator ignores %s", command.hex(" "))

    def _take_commands(self, inbox: bytearray) -> None:
        sizes = {gx1.CMD_CONTINUOUS: 3, gx1.CMD_READ_EEPROM: 3, 0x29: 8}
        while inbox:
            size = sizes.get(inbox[0], 1)
            if len(inbox) < size:
                return
            command = bytes(inbox[:size])
            del inbox[:size]
            self._handle(command)

    def _stream_due(self) -> None:
        now = time.monotonic() - self.t0
        period = self.model.period_s
        while self.continuous and self._next < len(self._ticks) and self._next * period <= now:
            i = self._next
            self._next += 1
            if self._drop(i, self.loss):
                continue
            reply = gx1.encode_reply(self.continuous, [*self._words[i], self._ticks[i]])
            if self._send_frame(reply):
                self.sent += 1

    def _run(self) -> None:
        inbox = bytearray(self.early_input)
        period = self.model.period_s
        end_s = len(self._ticks) * period
        while not self._stop.is_set():
            data = self._poll_input()
            if data:
                if self.baud_matches():
                    inbox += data
                else:
                    self.ignored_bytes += len(data)
            self._take_commands(inbox)
            self._stream_due()
            now = time.monotonic() - self.t0
            if now >= end_s:
                self.finished.set()
            if data is None:  # no reader: the master reads EIO at once, so do not select()
                time.sleep(0.002)
                continue
            wait = 0.005
            if self.continuous and self._next < len(self._ticks):
                wait = min(wait, max(0.0, self._next * period - now))
            with self._line:
                master = self._master
            if master < 0:  # unplugged
                time.sleep(wait)
                continue
            try:
                select.select([master], [], [], wait)
            except (OSError, ValueError):  # unplugged meanwhile
                continue
