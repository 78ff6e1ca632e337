"""Backend ``virtual_camera`` and its server: the virtual rig's camera, streamed over TCP.

The demo records the virtual rig through the same recorder as a real rig. Its camera is a
:class:`VirtualCameraServer` on 127.0.0.1: it renders the run's frames ahead in the background
(a bounded queue) and sends each one when a real camera would deliver it, at its exposure end plus
the camera model's ``transfer_s``, counted from the moment the first client has connected and the
first frame is rendered. A frame rendering could not ready in time goes out late (by one frame
period at most) or, later still, is dropped: its frame-id gap shows it, as a real camera's lost
frames do, and the device timestamps of the others stay exact. The
``virtual_camera`` backend connects to it and turns each frame into the same two samples as the
GenICam backends; its host stamp is the time the frame's last byte was received.

Rig-file settings::

    camera:
      backend: virtual_camera
      address: 127.0.0.1
      port: 50123
      connect_timeout_s: 5.0

Wire format, one message per frame (little-endian; :data:`HEADER`)::

    magic "LBVC", version u16, kind u16 (1 = frame, 2 = end of run),
    frame_id u64, device_timestamp u64 (ticks), tick_hz u64, width u32, height u32,
    exposure_s f64, gain_db f64, frame_rate_hz f64 (0 when triggered),
    trigger u8 (0 free_run, 1 hardware), pixel_format 16 bytes (PFNC name, NUL-padded),
    payload_size u32, then payload_size bytes of pixels.

Frames that come due while no client is connected are dropped, as a real camera's frames are while
its host is away: the frame-id gap shows them. After the last frame the server sends an end
message and closes; the backend then returns no more samples (``finished``) instead of raising.
"""

import collections
import contextlib
import logging
import multiprocessing
import queue
import select
import socket
import struct
import threading
import time
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from lbds.acquire.camera_common import (
    CameraFrame,
    FrameIdTracker,
    bytes_per_pixel,
    frame_samples,
    option_float,
    option_int,
)
from lbds.acquire.device import Device, Sample, host_now_ns, register
from lbds.schemas.errors import ConfigError, DeviceError

if TYPE_CHECKING:  # the backend (client) needs none of the virtual rig
    from lbds.acquire.virtual_rig.runs import VirtualRun

log = logging.getLogger(__name__)

MAGIC = b"LBVC"
VERSION = 1
KIND_FRAME = 1
KIND_END = 2
HEADER = struct.Struct("<4sHHQQQIIdddB16sI")
TRIGGERS = ("free_run", "hardware")
_RECV_BYTES = 1 << 22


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


def _end_header() -> FrameHeader:
    return FrameHeader(0, 0, 0, 0, 0, 0.0, 0.0, 0.0, "free_run", "", 0, kind=KIND_END)


def frame_headers(run: "VirtualRun") -> list[FrameHeader]:
    """Every frame's header, with the device timestamps the simulated recording has.

    Same arithmetic as ``lbds simulate``: ticks = the camera clock's device time of the frame's
    stamp × tick rate, rounded; frame ids count from 1.
    """
    camera = run.scenario.camera
    stamps = np.array([e.stamp_s for e in run.exposures])
    device_s = run.camera_clock.device_time(stamps)
    trigger = "hardware" if camera.triggered else "free_run"
    size = camera.width * camera.height * bytes_per_pixel(camera.pixel_format)
    return [
        FrameHeader(
            frame_id=exposure.frame_id + 1,
            device_timestamp=round(float(device_s[i]) * camera.tick_hz),
            tick_hz=camera.tick_hz,
            width=camera.width,
            height=camera.height,
            exposure_s=camera.exposure_s,
            gain_db=camera.gain_db,
            frame_rate_hz=camera.nominal_fps,
            trigger_mode=trigger,
            pixel_format=camera.pixel_format,
            payload_size=size,
        )
        for i, exposure in enumerate(run.exposures)
    ]


class VirtualCameraServer:
    """Serves a virtual run's frames over TCP, paced in real time, to one client at a time.

    Args:
        run: the run (``simulate.build_run``) whose camera to serve.
        address: where to listen (keep it on the loopback).
        port: TCP port; 0 picks a free one (see :attr:`port` after :meth:`start`).
        workers: processes that render frames (1: in a thread of this process).
        prefetch: frames rendered ahead at most (each is width × height bytes).

    Attributes:
        sent: the header of every frame sent, in order.
        dropped: frames not delivered: due while no client was connected, failed to send, or
            not rendered by their due time plus :attr:`late_limit_s` (rendering skips frames
            already overdue, so it catches up the way a real camera's host loses frames).
        late: frames sent after their due time, but within :attr:`late_limit_s`.
    """

    def __init__(
        self,
        run: "VirtualRun",
        *,
        address: str = "127.0.0.1",
        port: int = 0,
        workers: int = 1,
        prefetch: int = 32,
    ) -> None:
        self.run = run
        self.address = address
        self.port = port
        self.workers = workers
        self.headers = frame_headers(run)
        camera = run.scenario.camera
        #: Due time of each frame: seconds after the first client connected and frame 1 was ready.
        self.due_s = [e.end_s + camera.transfer_s for e in run.exposures]
        #: A frame later than this (one nominal frame period; 0.1 s when triggered) is dropped.
        self.late_limit_s = 1.0 / camera.nominal_fps if camera.nominal_fps > 0 else 0.1
        self.sent: list[FrameHeader] = []
        self.dropped = 0
        self.late = 0
        self._frames: queue.Queue[tuple[int, bytes | None] | None] = queue.Queue(
            maxsize=max(prefetch, 1)
        )
        self._t0: float | None = None  # monotonic time of the run's origin, once serving
        self._prefetch = max(prefetch, 1)
        self._rendered = 0
        self._stop = threading.Event()
        self._done = threading.Event()
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._threads: list[threading.Thread] = []

    # --- life cycle ------------------------------------------------------------------------------

    def start(self) -> "VirtualCameraServer":
        """Listen, and start rendering and serving in background threads."""
        if self._listener is not None:
            return self
        listener = socket.create_server((self.address, self.port))
        listener.settimeout(0.1)
        self._listener = listener
        self.port = listener.getsockname()[1]
        for target, name in ((self._render, "render"), (self._serve, "serve")):
            thread = threading.Thread(target=target, name=f"virtual-camera-{name}", daemon=True)
            thread.start()
            self._threads.append(thread)
        log.info(
            "virtual camera: %d frames of %s on %s:%d",
            len(self.headers),
            self.run.scenario.name,
            self.address,
            self.port,
        )
        return self

    def wait_prefetched(self, timeout_s: float, *, frames: int | None = None) -> bool:
        """Block until ``frames`` are rendered ahead (default: the render-ahead queue is full).

        Start a recorder after this returns and the camera streams from its first frame: the
        run's clock starts when a client has connected and the first frame is ready, and spawned
        render workers take a second or two to import.
        """
        deadline = time.monotonic() + timeout_s
        wanted = min(self._prefetch if frames is None else frames, len(self.headers))
        while time.monotonic() < deadline:
            if self._rendered >= wanted or self._stop.is_set():
                return self._rendered >= wanted
            time.sleep(0.01)
        return False

    @property
    def finished(self) -> bool:
        """Every frame has come due (sent or dropped) and the end message went out."""
        return self._done.is_set()

    def stop(self) -> None:
        """Stop serving and rendering, close every socket; safe to call twice."""
        self._stop.set()
        self._close_client()
        if self._listener is not None:
            self._listener.close()
            self._listener = None
        with contextlib.suppress(queue.Empty):
            while True:  # unblock the renderer
                self._frames.get_nowait()
        for thread in self._threads:
            thread.join(timeout=10.0)
        self._threads = []

    def __enter__(self) -> "VirtualCameraServer":
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    # --- threads ---------------------------------------------------------------------------------

    def _overdue(self, index: int) -> bool:
        """Frame ``index`` is already past its due time: rendering it now is wasted."""
        t0 = self._t0
        return t0 is not None and time.monotonic() > t0 + self.due_s[index]

    def _render(self) -> None:
        """Render frames in order, ``workers`` at a time, skipping those already overdue."""
        from lbds.acquire.virtual_rig import simulate

        pool: Any = None
        if self.workers > 1:  # spawned, not forked (see simulate.rendered_frames)
            context = multiprocessing.get_context("spawn")
            pool = context.Pool(
                self.workers, initializer=simulate.init_render_worker, initargs=(self.run,)
            )
        else:
            simulate.init_render_worker(self.run)
        pending: collections.deque[tuple[int, Any]] = collections.deque()
        next_index, total = 0, len(self.headers)
        try:
            while not self._stop.is_set():
                while next_index < total and len(pending) < 2 * max(self.workers, 1):
                    if self._overdue(next_index):
                        job = None  # a real camera's frame the host could not take in time
                    elif pool is None:
                        job = simulate.render_frame(next_index)[0]
                    else:
                        job = pool.apply_async(simulate.render_frame, (next_index,))
                    pending.append((next_index, job))
                    next_index += 1
                if not pending:
                    break
                index, job = pending.popleft()
                data = self._result(job) if pool is not None and job is not None else job
                if self._stop.is_set() or not self._put((index, data)):
                    return
                if data is not None:
                    self._rendered += 1
        except Exception:
            log.exception("virtual camera: rendering failed")
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()
        self._put(None)

    def _result(self, job: Any) -> bytes | None:
        """A worker's frame, waiting for it (None when stopped meanwhile)."""
        while not self._stop.is_set():
            try:
                data: bytes = job.get(timeout=0.1)[0]
                return data
            except multiprocessing.TimeoutError:
                continue
        return None

    def _put(self, item: tuple[int, bytes | None] | None) -> bool:
        """Queue a rendered frame (None: no more), waiting for room; False once stopped."""
        while not self._stop.is_set():
            try:
                self._frames.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _serve(self) -> None:
        if not self._wait_first_client():
            return
        item = self._next_frame()  # the camera "powers up" once it can deliver
        self._t0 = t0 = time.monotonic()
        while item is not None:
            index, data = item
            header = self.headers[index]
            wait = t0 + self.due_s[index] - time.monotonic()
            if wait > 0:
                if self._stop.wait(wait):
                    return
            elif data is not None and -wait > self.late_limit_s:
                data = None  # too late to pass for a real camera's delivery: lost instead
            elif data is not None and wait < -0.005:
                self.late += 1
            self._accept(block=False)
            if data is None or self._client is None or not self._send(header.pack(), data):
                self.dropped += 1
            else:
                self.sent.append(header)
            item = self._next_frame()
        if self._stop.is_set():
            return
        self._send(_end_header().pack(), b"")
        self._done.set()
        self._close_client()
        log.info(
            "virtual camera: run over (%d sent, %d dropped, %d late)",
            len(self.sent),
            self.dropped,
            self.late,
        )

    def _wait_first_client(self) -> bool:
        """Block until a client connects (False when stopped first)."""
        while not self._stop.is_set():
            if self._accept(block=True):
                return True
        return False

    def _next_frame(self) -> tuple[int, bytes | None] | None:
        while not self._stop.is_set():
            try:
                return self._frames.get(timeout=0.1)
            except queue.Empty:
                continue
        return None

    def _accept(self, *, block: bool) -> bool:
        """Take a waiting client if none is connected; True when one is connected."""
        if self._client is not None:
            return True
        listener = self._listener
        if listener is None:
            return False
        try:
            if block:
                client, peer = listener.accept()
            else:
                ready, _, _ = select.select([listener], [], [], 0)
                if not ready:
                    return False
                client, peer = listener.accept()
        except (TimeoutError, BlockingIOError):
            return False
        except (OSError, ValueError):  # the listener was closed by stop() (its fd is then -1)
            return False
        client.settimeout(5.0)
        client.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        self._client = client
        log.info("virtual camera: client %s:%d connected", *peer[:2])
        return True

    def _send(self, header: bytes, payload: bytes) -> bool:
        client = self._client
        if client is None:
            return False
        try:
            client.sendall(header)
            client.sendall(payload)
        except OSError as err:
            log.info("virtual camera: client gone (%s)", err)
            self._close_client()
            return False
        return True

    def _close_client(self) -> None:
        client, self._client = self._client, None
        if client is not None:
            with contextlib.suppress(OSError):
                client.close()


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

    def describe(self) -> dict[str, Any]:
        """The server's address and, once a frame arrived, the camera's format and timing."""
        record: dict[str, Any] = {
            "backend": self.backend,
            **self.config,
            "model": "Point Grey Flea2 (virtual, GenICam view)",
            "interface": "TCP (virtual rig)",
        }
        last = self._last
        if last is not None:
            record |= {
                "width": last.width,
                "height": last.height,
                "pixel_format": last.pixel_format,
                "exposure_s": last.exposure_s,
                "gain_db": last.gain_db,
                "nominal_frame_rate_hz": last.frame_rate_hz,
                "trigger_mode": last.trigger_mode,
                "timestamp_tick_hz": last.tick_hz,
            }
        return record
