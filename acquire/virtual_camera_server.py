"""The virtual rig's camera as a server: a virtual run's frames over TCP, paced in real time.

The demo records the virtual rig through the same recorder as a real rig. Its camera is a
:class:`VirtualCameraServer` on 127.0.0.1: it renders the run's frames ahead in the background
(up to ``prefetch`` frames) and sends each one when a real camera would deliver it, at its
exposure end plus the camera model's ``transfer_s``, counted from the moment the first client has
connected and the first frame is rendered. A frame rendering could not ready in time goes out
late (by :attr:`VirtualCameraServer.late_limit_s` at most) or, later still, is dropped: its
frame-id gap shows it, as a real camera's lost frames do, and the device timestamps of the others
stay exact. Frames that come due while no client is connected are dropped, as a real camera's
frames are while its host is away. After the last frame the server sends an end message and
closes. The wire format is :mod:`lbds.acquire.virtual_camera_wire`.

**Exposure and gain** (GenICam's ``ExposureTime``/``Gain``): a client sets them with a control
message on the same connection (the recorder's adaptive exposure). Every frame is rendered with
the setting in force when its rendering started, and its header carries that exposure and gain.
The exposure starts at the run's exposure start (the camera's timestamp plus its delay) and lasts
the set time, so the frame comes due earlier when it is shorter.

Control latency: until a client sets the exposure, frames are rendered up to ``prefetch`` ahead
(the start-up buffer that absorbs a renderer falling behind on a loaded machine). Once a client
has set it, new frames are rendered only ``refresh_ahead`` (default 4) ahead of the next one to
send, and the frames of the start-up buffer are rendered again, once each, in order, with the
setting in force then (where a render can still be ready by the frame's due time). Past the
start-up buffer, a setting therefore reaches the frames from about ``refresh_ahead`` after the
one being sent when it arrived (4–5 frames, 0.3 s at 15 fps; a real GenICam camera's is one or
two frames); the start-up buffer's frames carry the setting of their second render, which runs
ahead of the frames being sent by as much as the renderer's spare speed allows (8–12 frames in
a traced sensorhex-48 run on two cores). A frame that no render
reached in time goes out with the setting it was rendered with, and its header says which.
:attr:`VirtualCameraServer.settings` logs when each setting arrived and which frame was next to
send; :attr:`VirtualCameraServer.sent` holds the header of each frame sent (its exposure) and
:attr:`VirtualCameraServer.sent_blur_px` its true blur (the ground truth of a live run).
"""

import contextlib
import functools
import logging
import math
import multiprocessing
import select
import socket
import threading
import time
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np

from lbds.acquire.camera_common import bytes_per_pixel
from lbds.acquire.virtual_camera_wire import CONTROL, ExposureRequest, FrameHeader, end_header

if TYPE_CHECKING:  # the backend (client) needs none of the virtual rig
    from lbds.acquire.virtual_rig.runs import VirtualRun
    from lbds.acquire.virtual_rig.scenarios import CameraModel

log = logging.getLogger(__name__)

#: The virtual Flea2's gain range (the real one's: 0 … 24 dB) and shortest exposure.
GAIN_RANGE_DB = (0.0, 24.0)
MIN_EXPOSURE_S = 1e-5


def exposure_range_s(camera: "CameraModel") -> tuple[float, float]:
    """The exposures the virtual camera takes: 10 µs up to what fits in a frame period.

    A free-running frame must be exposed and read out before the next one starts: the period
    less the exposure delay, the readout and a millisecond (never shorter than the model's own).
    """
    if camera.nominal_fps <= 0.0:  # triggered: as long as the model's
        return MIN_EXPOSURE_S, max(camera.exposure_s, MIN_EXPOSURE_S)
    fits = 1.0 / camera.nominal_fps - camera.exposure_delay_s - camera.readout_s - 0.001
    return MIN_EXPOSURE_S, max(fits, camera.exposure_s)


def frame_headers(run: "VirtualRun") -> list[FrameHeader]:
    """Every frame's header at the model's exposure, with the simulated recording's timestamps.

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


def render_timed(
    index: int, exposure_s: float, gain_db: float
) -> tuple[tuple[bytes, float, bytes | None], float]:
    """``simulate.render_frame`` in a render worker, and how long it took there (wall s)."""
    from lbds.acquire.virtual_rig import simulate

    started = time.perf_counter()
    result = simulate.render_frame(index, exposure_s, gain_db)
    return result, time.perf_counter() - started


@dataclass(frozen=True)
class _Rendered:
    """A frame ready to send (``data`` None: not rendered in time, to be dropped)."""

    data: bytes | None
    exposure_s: float
    gain_db: float
    blur_px: float = math.nan
    early: bool = False  # rendered before any client setting, or far ahead of sending


class VirtualCameraServer:
    """Serves a virtual run's frames over TCP, paced in real time, to one client at a time.

    Args:
        run: the run (``simulate.build_run``) whose camera to serve.
        address: where to listen (keep it on the loopback).
        port: TCP port; 0 picks a free one (see :attr:`port` after :meth:`start`).
        workers: processes that render frames (1: in a thread of this process).
        prefetch: frames rendered ahead at most (each is width × height bytes).
        refresh_ahead: frames rendered ahead once a client controls the exposure (module
            docstring: the control latency).

    Attributes:
        sent: the header of every frame sent, in order (with the exposure it was rendered with).
        sent_blur_px: the true blur of each frame sent (largest extent over the image, px).
        dropped: frames not delivered: due while no client was connected, failed to send, or
            not rendered by their due time plus :attr:`late_limit_s` (rendering skips frames
            already overdue, so it catches up the way a real camera's host loses frames).
        late: frames sent after their due time, but within :attr:`late_limit_s`.
        rerendered: frames rendered again for a newer setting.
        settings: each setting taken: (monotonic s, exposure s, gain dB, index of the next frame
            to send when it arrived).
    """

    def __init__(
        self,
        run: "VirtualRun",
        *,
        address: str = "127.0.0.1",
        port: int = 0,
        workers: int = 1,
        prefetch: int = 32,
        refresh_ahead: int = 4,
    ) -> None:
        self.run = run
        self.address = address
        self.port = port
        self.workers = workers
        self.headers = frame_headers(run)
        camera = run.scenario.camera
        self.starts_s = [e.start_s for e in run.exposures]
        self.transfer_s = camera.transfer_s
        #: Due time of each frame at the model's exposure: seconds after the first client
        #: connected and frame 1 was ready (a shorter exposure comes due earlier).
        self.due_s = [e.end_s + camera.transfer_s for e in run.exposures]
        #: A frame later than this (one nominal frame period; 0.1 s when triggered) is dropped.
        self.late_limit_s = 1.0 / camera.nominal_fps if camera.nominal_fps > 0 else 0.1
        self.exposure_range_s = exposure_range_s(camera)
        self.gain_range_db = GAIN_RANGE_DB
        self.sent: list[FrameHeader] = []
        self.sent_blur_px: list[float] = []
        self.dropped = 0
        self.late = 0
        self.rerendered = 0
        self.settings: list[tuple[float, float, float, int]] = []
        self._setting = (camera.exposure_s, camera.gain_db)
        self._prefetch = max(prefetch, 1)
        self._refresh_ahead = max(refresh_ahead, 1)
        self._cv = threading.Condition()
        self._ready: dict[int, _Rendered] = {}
        self._in_flight: set[int] = set()
        self._head = 0  # the next frame to send
        self._render_s = 0.0  # running mean of one frame's render time (wall clock)
        self._render_error: BaseException | None = None
        self._t0: float | None = None  # monotonic time of the run's origin, once serving
        self._rendered = 0
        self._stop = threading.Event()
        self._done = threading.Event()
        self._listener: socket.socket | None = None
        self._client: socket.socket | None = None
        self._threads: list[threading.Thread] = []

    # --- life cycle ------------------------------------------------------------------------------

    def start(self) -> "VirtualCameraServer":
        """Listen, and start rendering, serving and taking settings in background threads."""
        if self._listener is not None:
            return self
        listener = socket.create_server((self.address, self.port))
        listener.settimeout(0.1)
        self._listener = listener
        self.port = listener.getsockname()[1]
        for target, name in ((self._render, "render"), (self._serve, "serve"),
                             (self._control, "control")):  # fmt: skip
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
        with self._cv:
            self._cv.notify_all()
        for thread in self._threads:
            thread.join(timeout=10.0)
        self._threads = []

    def __enter__(self) -> "VirtualCameraServer":
        return self.start()

    def __exit__(self, *_exc: object) -> None:
        self.stop()

    # --- the camera's control ---------------------------------------------------------------------

    def set_exposure(self, exposure_s: float, gain_db: float | None = None) -> tuple[float, float]:
        """Take an exposure (and gain) for the frames rendered from now on, within the ranges.

        Returns:
            The exposure and gain in force.
        """
        lo, hi = self.exposure_range_s
        exposure = float(min(max(exposure_s, lo), hi))
        with self._cv:
            gain = self._setting[1] if gain_db is None else float(gain_db)
            gain = float(min(max(gain, self.gain_range_db[0]), self.gain_range_db[1]))
            self._setting = (exposure, gain)
            self.settings.append((time.monotonic(), exposure, gain, self._head))
            self._cv.notify_all()
        return exposure, gain

    def _control(self) -> None:
        """Read the connected client's control messages and take their settings."""
        buffer = bytearray()
        current: socket.socket | None = None
        while not self._stop.is_set():
            client = self._client
            if client is not current:
                buffer.clear()
                current = client
            if client is None:
                self._stop.wait(0.05)
                continue
            try:
                readable, _, _ = select.select([client], [], [], 0.1)
                chunk = client.recv(4096) if readable else None
            except (OSError, ValueError):  # closed meanwhile by the serving thread
                self._stop.wait(0.05)
                continue
            if chunk is None:
                continue
            if not chunk:  # the client closed its side; sending will notice
                self._stop.wait(0.05)
                continue
            buffer += chunk
            while len(buffer) >= CONTROL.size:
                try:
                    request = ExposureRequest.unpack(bytes(buffer[: CONTROL.size]))
                except ValueError as err:
                    log.warning("virtual camera: control message ignored (%s)", err)
                    buffer.clear()
                    break
                del buffer[: CONTROL.size]
                self.set_exposure(request.exposure_s, request.gain_db)

    # --- rendering -------------------------------------------------------------------------------

    def _overdue(self, index: int) -> bool:
        """Frame ``index`` is already past its due time: rendering it now is wasted."""
        t0 = self._t0
        return t0 is not None and time.monotonic() > t0 + self.due_s[index]

    def _due(self, index: int, exposure_s: float) -> float:
        """Seconds after the origin at which frame ``index`` exposed for ``exposure_s`` is due."""
        return self.starts_s[index] + exposure_s + self.transfer_s

    def _pick(self, slots: int) -> tuple[int, float, float, bool] | None:
        """The next frame to render, its setting and whether it is rendered early (call with
        the lock held); None: none now.

        Before any client setting, frames are rendered in order up to ``prefetch`` ahead of the
        next one to send. Once a client sets the exposure, new frames only up to
        ``refresh_ahead`` ahead, and (when none is due there) the frames rendered early, before
        the first setting, are rendered again once, in order, with the setting then in force,
        where a render after those in flight could still be ready by the frame's due time.
        """
        if len(self._in_flight) >= slots:
            return None
        exposure, gain = self._setting
        controlled = bool(self.settings)
        ahead = self._refresh_ahead if controlled else self._prefetch
        t0, now = self._t0, time.monotonic()
        ready_by = now + self._render_s * (1 + len(self._in_flight) / max(self.workers, 1))
        refresh = None
        for index in range(self._head, min(self._head + self._prefetch, len(self.headers))):
            if index in self._in_flight:
                continue
            entry = self._ready.get(index)
            if entry is None:
                if index - self._head >= ahead:
                    break
                if self._overdue(index):  # a real camera's frame the host could not take
                    self._ready[index] = _Rendered(None, exposure, gain)
                    self._cv.notify_all()
                    continue
                refresh = index  # a frame never rendered comes first
                break
            if (
                refresh is None
                and controlled
                and entry.early
                and entry.data is not None
                and (entry.exposure_s, entry.gain_db) != (exposure, gain)
                and (t0 is None or ready_by < t0 + self._due(index, exposure))
            ):
                refresh = index
        if refresh is None:
            return None
        self._in_flight.add(refresh)
        return refresh, exposure, gain, not controlled

    def _render(self) -> None:
        """Render frames (:meth:`_pick`), ``workers`` at a time, until the run is served."""
        from lbds.acquire.virtual_rig import simulate

        pool: Any = None
        if self.workers > 1:  # spawned, not forked (see simulate.rendered_frames)
            context = multiprocessing.get_context("spawn")
            pool = context.Pool(
                self.workers, initializer=simulate.init_render_worker, initargs=(self.run,)
            )
        else:
            simulate.init_render_worker(self.run)
        slots = 2 * max(self.workers, 1)
        try:
            while not self._stop.is_set() and self._render_error is None:
                with self._cv:
                    if self._head >= len(self.headers):
                        break
                    job = self._pick(slots)
                    if job is None:
                        self._cv.wait(0.05)
                        continue
                index, exposure, gain, early = job
                done = functools.partial(self._on_rendered, index, exposure, gain, early)
                if pool is None:
                    try:
                        done(render_timed(index, exposure, gain))
                    except Exception as err:
                        self._on_failed(err)
                else:
                    pool.apply_async(
                        render_timed,
                        (index, exposure, gain),
                        callback=done,
                        error_callback=self._on_failed,
                    )
        finally:
            if pool is not None:
                pool.terminate()
                pool.join()

    def _on_rendered(
        self, index: int, exposure: float, gain: float, early: bool, result: Any
    ) -> None:
        (data, blur, _sharp), took = result
        with self._cv:
            self._in_flight.discard(index)
            self._render_s = took if self._render_s == 0.0 else 0.8 * self._render_s + 0.2 * took
            if index >= self._head:  # not sent (or dropped) meanwhile
                first = index not in self._ready
                self._ready[index] = _Rendered(data, exposure, gain, float(blur), early)
                if first:
                    self._rendered += 1
                else:
                    self.rerendered += 1
            self._cv.notify_all()

    def _on_failed(self, err: BaseException) -> None:
        log.error("virtual camera: rendering failed: %s: %s", type(err).__name__, err)
        with self._cv:
            self._render_error = err
            self._cv.notify_all()

    # --- serving ---------------------------------------------------------------------------------

    def _await(self, index: int, t0: float) -> _Rendered | None:
        """Frame ``index`` as it stands at its due time (None: stopped, or rendering failed)."""
        with self._cv:
            while not self._stop.is_set():
                entry = self._ready.get(index)
                if entry is None:
                    if self._render_error is not None:
                        return None
                    self._cv.wait(0.1)
                    continue
                wait = t0 + self._due(index, entry.exposure_s) - time.monotonic()
                if wait <= 0.0:
                    return entry
                self._cv.wait(min(wait, 0.1))  # a refresh may bring a newer render meanwhile
        return None

    def _serve(self) -> None:
        if not self._wait_first_client():
            return
        with self._cv:  # the camera "powers up" once it can deliver
            while 0 not in self._ready and not self._stop.is_set() and not self._render_error:
                self._cv.wait(0.1)
        self._t0 = t0 = time.monotonic()
        for index, nominal in enumerate(self.headers):
            entry = self._await(index, t0)
            if entry is None:
                if self._stop.is_set():
                    return
                break  # rendering failed: the run ends here
            header = replace(nominal, exposure_s=entry.exposure_s, gain_db=entry.gain_db)
            late_s = time.monotonic() - (t0 + self._due(index, entry.exposure_s))
            data = entry.data
            if data is not None and late_s > self.late_limit_s:
                data = None  # too late to pass for a real camera's delivery: lost instead
            elif data is not None and late_s > 0.005:
                self.late += 1
            self._accept(block=False)
            if data is None or self._client is None or not self._send(header.pack(), data):
                self.dropped += 1
            else:
                self.sent.append(header)
                self.sent_blur_px.append(entry.blur_px)
            with self._cv:
                self._ready.pop(index, None)
                self._head = index + 1
                self._cv.notify_all()
        if self._stop.is_set():
            return
        self._send(end_header().pack(), b"")
        self._done.set()
        self._close_client()
        log.info(
            "virtual camera: run over (%d sent, %d dropped, %d late, %d rendered again)",
            len(self.sent),
            self.dropped,
            self.late,
            self.rerendered,
        )

    def _wait_first_client(self) -> bool:
        """Block until a client connects (False when stopped first)."""
        while not self._stop.is_set():
            if self._accept(block=True):
                return True
        return False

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
