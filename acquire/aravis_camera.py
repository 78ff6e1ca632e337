"""Backend ``aravis``: a GenICam camera (GigE Vision, USB3 Vision) through Aravis 0.8 (PyGObject).

Rig-file settings (all optional)::

    camera:
      backend: aravis
      device: "192.168.1.20"   # Aravis device id ("Vendor-Model-Serial"), an IP address, or null
      pixel_format: Mono8      # PFNC name; 8-bit formats only (camera_common.PIXEL_FORMATS)
      roi: [0, 0, 1280, 960]   # x, y, width, height; default: the camera's current region
      exposure_s: 0.030
      gain_db: 0.0
      frame_rate_hz: 15.0      # free_run only
      trigger: free_run        # or hardware (FrameStart on trigger_source)
      trigger_source: Line0
      buffers: 16              # buffers queued on the stream
      packet_resend: true      # GigE Vision: ask the camera to resend lost packets
      lost_after_s: 2.0        # free_run: no buffer for this long → the camera vanished
      exposure_latency_frames: 2  # the adaptive exposure's: see below

Time (docs/architecture.md, "Time"): the host stamp is the buffer's system timestamp, which Aravis
takes with ``g_get_real_time`` (CLOCK_REALTIME, µs resolution) when the buffer completes. The device
stamp is ``arv_buffer_get_timestamp``: Aravis converts GigE Vision ticks to ns with the device's
``GevTimestampTickFrequency`` (bootstrap register 0x093C/0x0940), and USB3 Vision stamps are ns, so
frame info always carries ``timestamp_tick_hz = 1e9``; the device's own tick frequency is in
:meth:`AravisCamera.describe`.

Incomplete buffers (status other than SUCCESS: missing packets, timeout …) are counted in
``counters.incomplete_frames``. One that still carries a device timestamp and a full payload is
recorded with ``incomplete = True`` (its lost packets hold stale pixels of an earlier frame: never
use it as a measurement); one without (its leader packet lost, it still holds the frame id and
stamp of its previous use) is dropped, and the frame-id gap it leaves is not counted as device
loss. ``missing_packets`` of a buffer is
the increase of the stream's ``n_missing_packets`` counter since the previous buffer, at least 1:
exact over a recording, approximate per frame. Frame-id gaps (GigE Vision block ids are 16-bit
and skip 0 at the wrap) go to ``counters.device_lost``.

Opening by id relies on discovery, and Aravis streams to the host interface the discovery answer
came in on: on a machine with several interfaces (the fake camera on 127.0.0.1 beside an
Ethernet port) that may be the wrong one, and no buffer ever arrives. Give the camera's IP address
as ``device`` to be sure.

Exposure changes (``set_exposure``, the recorder's adaptive exposure) write ``ExposureTime``
(``ExposureTimeAbs`` on older cameras) and ``Gain`` (``GainRaw``) through Aravis, with their auto
modes off, and read back what the camera took (it rounds to its own steps). Buffers carry no
exposure without chunk data, so each frame's ``exposure_s``/``gain_db`` in frame info follow
:class:`lbds.acquire.camera_common.ExposureSchedule`: a change applies from the
``exposure_latency_frames``-th frame delivered after it. ``describe()`` reports the camera's
``exposure_range_s`` and ``gain_range_db`` (None without a gain feature).

The camera has vanished (``DeviceError``, so the recorder reopens it) when Aravis reports the
control channel lost (no heartbeat answer), when a control call fails, or, free-running, when no
buffer arrived for ``lost_after_s``. A triggered camera may be silent for as long as its triggers
are, so only the heartbeat tells that it is gone.
"""

import contextlib
import logging
import threading
import time
from typing import Any

from lbds.acquire.camera_common import (
    NS_PER_S,
    CameraFrame,
    ExposureSchedule,
    FrameIdTracker,
    bytes_per_pixel,
    frame_samples,
    option_float,
    option_int,
    option_roi,
    option_trigger,
    ros_encoding,
)
from lbds.acquire.device import Device, Sample, register
from lbds.schemas.errors import ConfigError, DeviceError

log = logging.getLogger(__name__)

INSTALL_HINT = "run .ci/install-system-packages (as root), then pip install 'lbds[aravis]'"
#: GigE Vision bootstrap registers of the timestamp tick frequency (high and low 32 bits).
GEV_TICK_FREQUENCY_HIGH = 0x093C
GEV_TICK_FREQUENCY_LOW = 0x0940


def load_aravis() -> Any:
    """``gi.repository.Aravis`` 0.8, imported on first use so that lbds imports without it.

    Raises:
        DeviceError: PyGObject or the Aravis 0.8 typelib is missing, with what to install.
    """
    try:
        import gi

        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis
    except (ImportError, ValueError) as err:
        raise DeviceError(f"Aravis 0.8 is not available ({err}): {INSTALL_HINT}") from err
    return Aravis


def _glib_error() -> type[Exception]:
    from gi.repository import GLib

    error: type[Exception] = GLib.Error
    return error


def list_devices() -> list[str]:
    """Ids of the GenICam devices Aravis finds now (``Vendor-Model-Serial``)."""
    aravis = load_aravis()
    aravis.update_device_list()
    return [aravis.get_device_id(i) for i in range(aravis.get_n_devices())]


@register("aravis")
class AravisCamera(Device):
    """A GenICam camera driven through Aravis; see the module docstring for its settings."""

    def __init__(self, name: str, config: dict[str, Any]) -> None:
        super().__init__(name, config)
        device = config.get("device")
        self.device_id: str | None = None if device is None else str(device)
        self.pixel_format = str(config.get("pixel_format") or "Mono8")
        try:
            ros_encoding(self.pixel_format)
        except ConfigError as err:
            raise ConfigError(f"device {name!r}: {err}") from err
        self.roi = option_roi(name, config)
        self.exposure_s = option_float(name, config, "exposure_s", None, positive=True)
        self.gain_db = option_float(name, config, "gain_db", None)
        self.frame_rate_hz = option_float(name, config, "frame_rate_hz", None, positive=True)
        self.trigger_mode = option_trigger(name, config)
        self.trigger_source = str(config.get("trigger_source") or "Line0")
        self.buffers = option_int(name, config, "buffers", 16, minimum=2)
        self.packet_resend = bool(config.get("packet_resend", True))
        self.lost_after_s = option_float(name, config, "lost_after_s", 2.0, positive=True) or 2.0
        self.exposure_latency_frames = option_int(
            name, config, "exposure_latency_frames", 2, minimum=1
        )
        self._schedule: ExposureSchedule | None = None
        self._gain_now = 0.0
        self._manual = False  # exposure and gain auto modes switched off
        self._aravis: Any = None
        self._camera: Any = None
        self._stream: Any = None
        self._control_lost = threading.Event()
        self._lost_handler: int | None = None
        self._acquiring = False
        self._vanished = False  # read() found the camera gone: close() skips stopping it
        self._last_buffer_s = 0.0
        self._missing_packets_seen = 0
        self._frame_ids = FrameIdTracker(bits=64)
        self._unidentified = 0  # incomplete buffers since the last frame id that could be placed
        self._last_timestamp = 0
        self._state: dict[str, Any] = {}

    # --- open / close ---------------------------------------------------------------------------

    def open(self) -> None:
        """Connect, configure (format, region, trigger, rate, exposure, gain), start streaming."""
        if self._camera is not None:
            return
        aravis = self._aravis = load_aravis()
        glib_error = _glib_error()
        try:
            camera = aravis.Camera.new(self.device_id)
        except (glib_error, TypeError) as err:
            raise DeviceError(self._not_found_message(err)) from err
        self._camera = camera
        try:
            self._configure(camera)
            self._start(camera)
        except glib_error as err:
            self.close()
            raise DeviceError(f"camera {self.name!r}: cannot configure: {_message(err)}") from err
        except (ConfigError, DeviceError):
            self.close()
            raise
        log.info(
            "camera %s: %s %s (%s) streaming %s %dx%d",
            self.name,
            self._state["vendor"],
            self._state["model"],
            self._state["interface"],
            self._state["pixel_format"],
            self._state["roi"][2],
            self._state["roi"][3],
        )

    def _not_found_message(self, err: Exception) -> str:
        wanted = "the first camera" if self.device_id is None else f"{self.device_id!r}"
        try:
            found = list_devices()
        except Exception:  # the listing is only a hint in an error message
            found = []
        listing = ", ".join(found) if found else "none"
        return (
            f"camera {self.name!r}: cannot open {wanted} through Aravis ({_message(err)}); "
            f"devices found: {listing}"
        )

    def _configure(self, camera: Any) -> None:
        aravis = self._aravis
        available = list(camera.dup_available_pixel_formats_as_strings() or [])
        if available and self.pixel_format not in available:
            raise ConfigError(
                f"device {self.name!r}: the camera has no pixel format {self.pixel_format!r} "
                f"(it offers {', '.join(available)})"
            )
        camera.set_pixel_format_from_string(self.pixel_format)
        if self.roi is not None:
            camera.set_region(*self.roi)
        if self.trigger_mode == "free_run":
            camera.clear_triggers()
            if self.frame_rate_hz is not None:
                camera.set_frame_rate(self.frame_rate_hz)
        else:
            sources = list(camera.dup_available_trigger_sources() or [])
            if sources and self.trigger_source not in sources:
                raise ConfigError(
                    f"device {self.name!r}: no trigger source {self.trigger_source!r} "
                    f"(the camera offers {', '.join(sources)})"
                )
            camera.set_trigger(self.trigger_source)
        self._manual = False
        if self.exposure_s is not None:
            if camera.is_exposure_auto_available():
                camera.set_exposure_time_auto(aravis.Auto.OFF)
            camera.set_exposure_time(self.exposure_s * 1e6)
        if self.gain_db is not None:
            if camera.is_gain_auto_available():
                camera.set_gain_auto(aravis.Auto.OFF)
            camera.set_gain(self.gain_db)
        self._state = self._read_state(camera)

    def _ranges(self, camera: Any) -> tuple[list[float] | None, list[float] | None]:
        """The camera's exposure range (s) and gain range (dB; None without gain)."""
        glib_error = _glib_error()
        exposure = gain = None
        try:
            if camera.is_exposure_time_available():
                lo, hi = camera.get_exposure_time_bounds()
                exposure = [float(lo) / 1e6, float(hi) / 1e6]
        except glib_error:
            pass
        try:
            if camera.is_gain_available():
                lo, hi = camera.get_gain_bounds()
                gain = [float(lo), float(hi)]
        except glib_error:
            pass
        return exposure, gain

    def _read_state(self, camera: Any) -> dict[str, Any]:
        """What the camera reports after configuration (recorded in frame info and the rig)."""
        region = camera.get_region()
        x, y, width, height = (int(v) for v in region)
        triggered = self.trigger_mode == "hardware"
        pixel_format = camera.get_pixel_format_as_string()
        exposure_range, gain_range = self._ranges(camera)
        if camera.is_gv_device():
            interface = "GigE Vision"
        elif camera.is_uv_device():
            interface = "USB3 Vision"
        else:
            interface = type(camera.get_device()).__name__
        return {
            "vendor": camera.get_vendor_name(),
            "model": camera.get_model_name(),
            "serial_number": camera.get_device_serial_number(),
            "device_id": camera.get_device_id(),
            "firmware": self._firmware(camera),
            "interface": interface,
            "address": self._address(camera),
            "pixel_format": pixel_format,
            "roi": [x, y, width, height],
            "width": width,
            "height": height,
            "exposure_s": camera.get_exposure_time() / 1e6,
            "gain_db": float(camera.get_gain()),
            "exposure_range_s": exposure_range,
            "gain_range_db": gain_range,
            "frame_rate_hz": 0.0 if triggered else float(camera.get_frame_rate()),
            "trigger_mode": self.trigger_mode,
            "trigger_source": self.trigger_source if triggered else None,
            "timestamp_tick_hz": NS_PER_S,
            "device_timestamp_tick_hz": self._device_tick_hz(camera),
            "payload_bytes": int(camera.get_payload()),
        }

    def _firmware(self, camera: Any) -> str | None:
        for feature in ("DeviceFirmwareVersion", "DeviceVersion"):
            if camera.is_feature_available(feature):
                try:
                    return str(camera.get_string(feature))
                except _glib_error():
                    continue
        return None

    def _address(self, camera: Any) -> str | None:
        device = camera.get_device()
        if camera.is_gv_device():
            return str(device.get_device_address().get_address().to_string())
        return None

    def _device_tick_hz(self, camera: Any) -> int | None:
        """The device's own timestamp tick frequency (Aravis already converts stamps to ns)."""
        glib_error = _glib_error()
        for feature in ("GevTimestampTickFrequency", "TimestampTickFrequency"):
            if camera.is_feature_available(feature):
                try:
                    return int(camera.get_integer(feature))
                except glib_error:
                    pass
        if camera.is_gv_device():
            device = camera.get_device()
            try:
                high = int(device.read_register(GEV_TICK_FREQUENCY_HIGH))
                low = int(device.read_register(GEV_TICK_FREQUENCY_LOW))
            except glib_error:
                return None
            return (high << 32) | low
        if camera.is_uv_device():
            return NS_PER_S  # USB3 Vision timestamps are ns by the standard
        return None

    def _start(self, camera: Any) -> None:
        aravis = self._aravis
        stream = camera.create_stream(None, None)
        if stream is None:
            raise DeviceError(f"camera {self.name!r}: Aravis could not create a stream")
        gv = isinstance(stream, aravis.GvStream)
        if gv:
            resend = aravis.GvStreamPacketResend
            stream.set_property(
                "packet-resend", resend.ALWAYS if self.packet_resend else resend.NEVER
            )
        payload = int(camera.get_payload())
        for _ in range(self.buffers):
            stream.push_buffer(aravis.Buffer.new_allocate(payload))
        self._stream = stream
        self._frame_ids = FrameIdTracker(bits=16 if gv else 64, zero_invalid=gv)
        self._gain_now = self._state["gain_db"]
        self._schedule = ExposureSchedule(
            self._state["exposure_s"], self._gain_now, latency_frames=self.exposure_latency_frames
        )
        self._unidentified = 0
        self._last_timestamp = 0
        self._missing_packets_seen = self._stream_counter("n_missing_packets")
        self._control_lost.clear()
        self._lost_handler = camera.get_device().connect("control-lost", self._on_control_lost)
        camera.start_acquisition()
        self._acquiring = True
        self._last_buffer_s = time.monotonic()

    def _on_control_lost(self, _device: Any) -> None:
        """Aravis's heartbeat thread: the camera stopped answering on the control channel."""
        log.warning("camera %s: control channel lost", self.name)
        self._control_lost.set()

    def close(self) -> None:
        """Stop acquisition and release camera and stream; safe to call twice."""
        camera, self._camera = self._camera, None
        stream, self._stream = self._stream, None
        if camera is None:
            return
        glib_error = _glib_error()
        if self._lost_handler is not None:
            with contextlib.suppress(glib_error, TypeError):
                camera.get_device().disconnect(self._lost_handler)
            self._lost_handler = None
        vanished, self._vanished = self._vanished, False
        if self._acquiring and not vanished:
            try:
                camera.stop_acquisition()
            except glib_error as err:
                log.warning("camera %s: stop acquisition failed: %s", self.name, _message(err))
        self._acquiring = False
        if vanished:
            # Finalising the stream and the device talks to the camera (about 5 s of timeouts
            # each when it is gone); Aravis releases the GIL meanwhile, so let a thread wait.
            references = [stream, camera]
            del stream, camera
            threading.Thread(
                target=references.clear, name=f"aravis-release-{self.name}", daemon=True
            ).start()
        else:
            del stream, camera  # the last references: Aravis releases the device

    # --- reading ----------------------------------------------------------------------------------

    def read(self, timeout_s: float) -> list[Sample]:
        """Every buffer that is ready within ``timeout_s``, two samples each."""
        stream = self._stream
        if stream is None:
            raise DeviceError(f"camera {self.name!r} is not open")
        if self._control_lost.is_set():
            self._vanished = True
            raise DeviceError(f"camera {self.name!r}: lost (no answer on the control channel)")
        samples: list[Sample] = []
        buffer = stream.timeout_pop_buffer(max(int(timeout_s * 1e6), 0))
        now = time.monotonic()
        if buffer is not None:
            self._last_buffer_s = now
        elif self.trigger_mode == "free_run" and now - self._last_buffer_s > self._silence_s:
            self._vanished = True
            raise DeviceError(
                f"camera {self.name!r}: lost (no buffer for {now - self._last_buffer_s:.1f} s)"
            )
        while buffer is not None:
            try:
                samples.extend(self._take(buffer))
            finally:
                stream.push_buffer(buffer)
            buffer = stream.try_pop_buffer()
        return samples

    @property
    def _silence_s(self) -> float:
        """How long a free-running camera may stay silent: ``lost_after_s`` or 3 frame periods."""
        rate = self._state.get("frame_rate_hz") or 0.0
        return max(self.lost_after_s, 3.0 / rate if rate > 0 else 0.0)

    def _stream_counter(self, name: str) -> int:
        try:
            return int(self._stream.get_info_uint64_by_name(name))
        except (_glib_error(), TypeError, AttributeError):
            return 0

    def _take(self, buffer: Any) -> list[Sample]:
        """One popped buffer → its two samples (none for a buffer that carries no image)."""
        aravis = self._aravis
        frame_id = int(buffer.get_frame_id())
        timestamp = int(buffer.get_timestamp())
        status = buffer.get_status()
        complete = status == aravis.BufferStatus.SUCCESS
        missing = 0
        if not complete:
            self.counters.incomplete_frames += 1
            seen = self._stream_counter("n_missing_packets")
            missing = max(seen - self._missing_packets_seen, 1)
            self._missing_packets_seen = max(seen, self._missing_packets_seen)
            # A buffer whose leader packet was lost keeps the frame id and timestamp of its
            # previous use: it cannot be placed in the sequence.
            if not (
                frame_id and self._frame_ids.ahead(frame_id) and timestamp > self._last_timestamp
            ):
                self._unidentified += 1
                log.debug("camera %s: incomplete buffer without its leader dropped", self.name)
                return []
        gap = 0
        if frame_id:
            gap = self._frame_ids.update(frame_id)
            # Frames whose buffers arrived without their leader are incomplete, not lost.
            self.counters.device_lost += gap - min(gap, self._unidentified)
            self._unidentified = 0
        exposure_s, gain_db = self._exposure_of_frame(gap)
        self._last_timestamp = max(self._last_timestamp, timestamp)
        if buffer.get_payload_type() != aravis.BufferPayloadType.IMAGE and complete:
            self.counters.malformed += 1
            return []
        state = self._state
        if complete:
            width, height = int(buffer.get_image_width()), int(buffer.get_image_height())
        else:  # the leader (image size) may be lost; the region is fixed while acquiring
            width, height = state["width"], state["height"]
        pixel_format = state["pixel_format"]
        data = buffer.get_data() or b""
        expected = width * height * bytes_per_pixel(pixel_format)
        if len(data) < expected or timestamp == 0:
            if complete:
                self.counters.malformed += 1
            log.debug(
                "camera %s: frame %d (%s) dropped: %d of %d bytes, timestamp %d",
                self.name,
                frame_id,
                status.value_nick,
                len(data),
                expected,
                timestamp,
            )
            return []
        frame = CameraFrame(
            host_ns=int(buffer.get_system_timestamp()),
            frame_id=frame_id,
            device_timestamp=timestamp,
            tick_hz=NS_PER_S,
            width=width,
            height=height,
            pixel_format=pixel_format,
            data=data if len(data) == expected else data[:expected],  # no copy of a whole frame
            exposure_s=exposure_s,
            gain_db=gain_db,
            frame_rate_hz=state["frame_rate_hz"],
            trigger_mode=state["trigger_mode"],
            incomplete=not complete,
            missing_packets=missing,
        )
        self.counters.samples += 1
        return frame_samples(frame)

    def _exposure_of_frame(self, skipped: int) -> tuple[float, float]:
        if self._schedule is None:
            return self._state["exposure_s"], self._state["gain_db"]
        return self._schedule.next_frame(skipped=skipped)

    # --- exposure control -------------------------------------------------------------------------

    def set_exposure(
        self, exposure_s: float, *, gain_db: float | None = None
    ) -> tuple[float, float | None]:
        """Write ``ExposureTime`` (and ``Gain``) within the camera's ranges; read back what it took.

        Raises:
            DeviceError: the camera is not open, or refused the write.
        """
        camera, schedule = self._camera, self._schedule
        if camera is None or schedule is None:
            raise DeviceError(f"camera {self.name!r} is not open")
        aravis = self._aravis
        exposure_range = self._state.get("exposure_range_s")
        gain_range = self._state.get("gain_range_db")
        if exposure_range:
            exposure_s = min(max(exposure_s, exposure_range[0]), exposure_range[1])
        try:
            if not self._manual:
                if camera.is_exposure_auto_available():
                    camera.set_exposure_time_auto(aravis.Auto.OFF)
                if gain_range and camera.is_gain_auto_available():
                    camera.set_gain_auto(aravis.Auto.OFF)
                self._manual = True
            camera.set_exposure_time(exposure_s * 1e6)
            applied = float(camera.get_exposure_time()) / 1e6
            gain = None
            if gain_db is not None and gain_range:
                camera.set_gain(min(max(gain_db, gain_range[0]), gain_range[1]))
                gain = self._gain_now = float(camera.get_gain())
        except _glib_error() as err:
            raise DeviceError(
                f"camera {self.name!r}: cannot set the exposure ({_message(err)})"
            ) from err
        schedule.change(applied, self._gain_now)
        return applied, gain

    # --- the rig record ---------------------------------------------------------------------------

    def describe(self) -> dict[str, Any]:
        """Vendor, model, serial, firmware, interface, format, ROI, exposure, gain, rate, ticks."""
        record: dict[str, Any] = {"backend": self.backend, **self.config}
        if self._state:
            record |= {
                "vendor": self._state["vendor"],
                "model": self._state["model"],
                "serial_number": self._state["serial_number"],
                "firmware": self._state["firmware"],
                "device_id": self._state["device_id"],
                "interface": self._state["interface"],
                "address": self._state["address"],
                "pixel_format": self._state["pixel_format"],
                "roi": self._state["roi"],
                "width": self._state["width"],
                "height": self._state["height"],
                "exposure_s": self._state["exposure_s"],
                "gain_db": self._state["gain_db"],
                "exposure_range_s": self._state["exposure_range_s"],
                "gain_range_db": self._state["gain_range_db"],
                "exposure_latency_frames": self.exposure_latency_frames,
                "nominal_frame_rate_hz": self._state["frame_rate_hz"],
                "trigger_mode": self._state["trigger_mode"],
                "trigger_source": self._state["trigger_source"],
                "timestamp_tick_hz": self._state["timestamp_tick_hz"],
                "device_timestamp_tick_hz": self._state["device_timestamp_tick_hz"],
                "packet_resend": self.packet_resend,
                "buffers": self.buffers,
            }
        return record


def _message(err: Exception) -> str:
    """A GLib.Error's own message (without the quark prefix), else the exception's text."""
    return str(getattr(err, "message", None) or err)
