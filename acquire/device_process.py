"""A device read in a process of its own, so that its receiving never waits on the recorder.

In one Python process every thread takes turns on one interpreter lock: a reader thread woken
by a datagram waits for the writer thread (CDR encoding, compression) to let go of it, and each
system call it makes (``recvmsg``, ``select``, a serial ``read``) lets go and waits again. At a
few thousand samples a second the socket's receive buffer, or the pty's, fills meanwhile and
the kernel drops what does not fit. :class:`ProcessDevice` runs a backend (the NatNet client,
the FOG and GX1 serial backends: those whose class sets ``own_process``) in a child process
that only receives, decodes and encodes each sample's CDR bytes, and hands the samples to the
recorder in batches (every ``BATCH_S`` or ``BATCH_SAMPLES``, whichever comes first) over a
pipe: the recorder's reader thread wakes a hundred times a second instead of once a datagram.

The child is a new interpreter (``python -m lbds.acquire.device_process``: no fork of a
recorder that has camera threads, and it imports only its backend's module), started at the
first :meth:`ProcessDevice.open`; it lives until :meth:`ProcessDevice.shutdown` or the
recorder's end, however it ends (it notices its end of the socket pair closing). It ignores
Ctrl-C, which the terminal sends to both: the recorder closes it. It creates the backend from
the same rig-file entry; what the backend raises reaches the recorder as a
:class:`~lbds.schemas.errors.DeviceError` with the same text, and its counters come with every
batch.
"""

import contextlib
import importlib
import logging
import multiprocessing.connection
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from dataclasses import fields
from typing import Any

from lbds.acquire.device import Device, DeviceCounters, Sample
from lbds.schemas.errors import DeviceError, LbdsError

log = logging.getLogger(__name__)

#: The child sends what it has after this long, or this many samples.
BATCH_S = 0.01
BATCH_SAMPLES = 2000
MAX_PENDING = 20_000  # batches waiting for the recorder (minutes of a device's samples)
READ_S = 0.05
START_TIMEOUT_S = 60.0  # spawning a Python that imports numpy on a loaded machine
REPLY_MARGIN_S = 30.0  # beyond the backend's own time for open() and close()

_COUNTER_FIELDS = tuple(f.name for f in fields(DeviceCounters))


def _counters(counters: DeviceCounters) -> tuple[Any, ...]:
    return tuple(getattr(counters, name) for name in _COUNTER_FIELDS)


class _Sender(threading.Thread):
    """Sends the child's messages in order, so that receiving never waits on the pipe.

    The recorder may fall behind for a while (a loaded machine); its batches then wait here,
    up to ``MAX_PENDING``, after which receiving waits and the kernel's buffers fill (and
    count what they drop).
    """

    def __init__(self, conn: multiprocessing.connection.Connection) -> None:
        super().__init__(name="lbds-device-sender", daemon=True)
        self.conn = conn
        self.pending: queue.Queue[Any] = queue.Queue(maxsize=MAX_PENDING)
        self.broken = False

    def send(self, message: Any) -> None:
        if not self.broken:
            self.pending.put(message)

    def run(self) -> None:
        while (message := self.pending.get()) is not None:
            try:
                self.conn.send(message)
            except (EOFError, OSError):  # the recorder has gone
                self.broken = True
                return

    def finish(self) -> None:
        self.send(None)
        self.join(timeout=5.0)


def _serve(conn: multiprocessing.connection.Connection) -> None:
    """The child: open, read and close the device as the parent asks; send batches of samples."""
    from lbds.acquire.device import create

    module, backend, name, config = conn.recv()
    importlib.import_module(module)  # registers the backend
    device = create(name, {"backend": backend, **config})
    sender = _Sender(conn)
    sender.start()
    is_open = False
    keep_messages = False
    batch: list[Sample] = []
    batch_start = 0.0
    while not sender.broken:
        try:
            command = conn.recv() if conn.poll(0.0 if is_open else READ_S) else None
        except (EOFError, OSError):  # the recorder has gone
            break
        if command in ("open", "open-keep-messages"):
            keep_messages = command == "open-keep-messages"
            device.close()
            try:
                device.open()
            except Exception as err:  # the parent decides what to do with it
                sender.send(("error", _text(err), _counters(device.counters)))
                continue
            is_open = True
            sender.send(("opened", device.describe(), _counters(device.counters)))
        elif command in ("close", "exit"):
            if batch:
                sender.send(("samples", batch, _counters(device.counters)))
                batch = []
            is_open = False
            device.close()
            sender.send(("closed", device.describe(), _counters(device.counters)))
            if command == "exit":
                break
        if not is_open:
            continue
        try:
            got = device.read(READ_S if not batch else BATCH_S)
        except Exception as err:
            if batch:
                sender.send(("samples", batch, _counters(device.counters)))
                batch = []
            sender.send(("error", _text(err), _counters(device.counters)))
            is_open = False
            device.close()
            continue
        if got:
            if not batch:
                batch_start = time.monotonic()
            try:  # encoded here, where the sample is made: the recorder's writer only appends
                batch += [sample.encoded(keep_message=keep_messages) for sample in got]
            except DeviceError as err:
                sender.send(("error", _text(err), _counters(device.counters)))
                is_open = False
                device.close()
                continue
        if batch and (len(batch) >= BATCH_SAMPLES or time.monotonic() - batch_start >= BATCH_S):
            sender.send(("samples", batch, _counters(device.counters)))
            batch = []
    device.close()
    sender.finish()


def _text(err: BaseException) -> str:
    return str(err) if isinstance(err, LbdsError | OSError) else f"{type(err).__name__}: {err}"


class ProcessDevice(Device):
    """``inner``'s backend, run in a child process; behaves as ``inner`` (same name, backend).

    Args:
        inner: the backend as created from the rig file (the parent keeps it for ``describe``
            before the first open; the child creates its own from the same settings).
        start: start the child now (else at the first :meth:`open`), so that it has started
            and imported its backend by the time the recorder opens the device.
    """

    own_process = True  # read in a process of its own
    #: the samples keep their message dicts beside their CDR bytes (for a tap that reads them)
    keep_messages = False

    def __init__(self, inner: Device, *, start: bool = True) -> None:
        super().__init__(inner.name, inner.config)
        setattr(self, "backend", inner.backend)  # noqa: B010 (an instance's, not the class's)
        self.inner = inner
        self._process: Any = None
        self._conn: multiprocessing.connection.Connection | None = None
        self._described: dict[str, Any] = inner.describe()
        self._open = False
        self._pending_error: str | None = None
        if start:  # the interpreter starts and imports while the recorder sets up the rest
            self._start()

    def _start(self) -> multiprocessing.connection.Connection:
        if self._conn is not None and self._process is not None and self._process.poll() is None:
            return self._conn
        ours, theirs = socket.socketpair()
        try:
            process = subprocess.Popen(
                [sys.executable, "-m", __name__, str(theirs.fileno())],
                pass_fds=(theirs.fileno(),),
                stdin=subprocess.DEVNULL,
            )
        except OSError as err:
            ours.close()
            raise DeviceError(f"{self.name}: cannot start its reading process ({err})") from err
        finally:
            theirs.close()
        conn = multiprocessing.connection.Connection(ours.detach())
        conn.send((type(self.inner).__module__, self.backend, self.name, self.config))
        self._process, self._conn = process, conn
        log.debug("%s: reading in process %d", self.name, process.pid)
        return conn

    def _update(self, counters: tuple[Any, ...]) -> None:
        for name, value in zip(_COUNTER_FIELDS, counters, strict=True):
            setattr(self.counters, name, value)

    def _reply(self, wanted: str, timeout_s: float, *, samples: list[Sample] | None = None) -> Any:
        """The child's next reply of kind ``wanted``; samples on the way go to ``samples``."""
        conn = self._conn
        assert conn is not None
        deadline = time.monotonic() + timeout_s
        while True:
            left = deadline - time.monotonic()
            try:
                if left <= 0 or not conn.poll(left):
                    raise DeviceError(f"{self.name}: its reading process does not answer")
                kind, payload, counters = conn.recv()
            except (EOFError, OSError) as err:
                self._conn = None
                raise DeviceError(f"{self.name}: its reading process ended ({err})") from err
            self._update(counters)
            if kind == "error":
                raise DeviceError(payload)
            if kind == wanted:
                return payload
            if kind == "samples" and samples is not None:
                samples += payload

    def open(self) -> None:
        """Start the child (first time) and open the device there.

        Raises:
            DeviceError: what the backend's open raised, or the child did not start.
        """
        self._pending_error = None
        conn = self._start()
        conn.send("open-keep-messages" if self.keep_messages else "open")
        self._described = self._reply("opened", START_TIMEOUT_S + REPLY_MARGIN_S)
        self._open = True

    def read(self, timeout_s: float) -> list[Sample]:
        """The batches the child has sent within ``timeout_s``.

        Raises:
            DeviceError: not open, or the backend raised it (the device vanished).
        """
        if self._pending_error is not None:
            error, self._pending_error = self._pending_error, None
            raise DeviceError(error)
        conn = self._conn
        if conn is None or not self._open:
            raise DeviceError(f"{self.name}: read before open")
        out: list[Sample] = []
        wait = max(0.0, timeout_s)
        try:
            while conn.poll(wait):
                kind, payload, counters = conn.recv()
                self._update(counters)
                if kind == "samples":
                    out += payload
                elif kind == "error":
                    self._open = False
                    if out:  # deliver what came first; the error is raised on the next read
                        self._pending_error = payload
                        return out
                    raise DeviceError(payload)
                wait = 0.0
        except (EOFError, OSError) as err:
            self._open, self._conn = False, None
            raise DeviceError(f"{self.name}: its reading process ended ({err})") from err
        return out

    def close(self) -> None:
        """Close the device in the child (the child stays for a reopen); safe to call twice.

        Samples still on their way are dropped: :meth:`drain` returns them.
        """
        self.drain()

    def drain(self) -> list[Sample]:
        """Close the device in the child; the samples it had received and not handed over yet."""
        if self._conn is None or not self._open:
            return []
        self._open = False
        tail: list[Sample] = []
        try:
            self._conn.send("close")
            self._reply("closed", REPLY_MARGIN_S, samples=tail)
        except (DeviceError, OSError) as err:
            log.debug("%s: closing in its process: %s", self.name, err)
        return tail

    def shutdown(self) -> None:
        """Close the device and end the child."""
        self.close()
        if self._conn is not None:
            with contextlib.suppress(OSError):
                self._conn.send("exit")
            self._conn.close()
            self._conn = None
        if self._process is not None:
            try:
                self._process.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self._process.kill()
                self._process.wait()
            self._process = None

    def describe(self) -> dict[str, Any]:
        """What the backend in the child reported when it opened (before: its settings)."""
        return {**self._described, "own_process": True}


def main() -> None:
    """``python -m lbds.acquire.device_process FD``: serve one device over the socket ``FD``."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the recorder's to handle
    logging.basicConfig(level=logging.WARNING, format="%(name)s: %(message)s")
    conn = multiprocessing.connection.Connection(int(sys.argv[1]))
    with contextlib.suppress(EOFError, OSError):  # the recorder has gone
        _serve(conn)


if __name__ == "__main__":
    main()
