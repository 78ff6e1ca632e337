"""Backend ``harvesters``: a GenICam camera through a GenTL producer (``.cti``) and Harvesters.

For cameras whose vendor ships a GenTL producer rather than an Aravis-supported protocol (or for
a vendor's own GigE Vision / USB3 Vision filter driver). Rig-file settings (all optional but a
producer)::

    camera:
      backend: harvesters
      cti: /opt/vendor/lib/producer.cti   # or a list; default: every *.cti on GENICAM_GENTL64_PATH
      device: "21345678"                  # serial number, id, user name or index; null: the first
      pixel_format: Mono8
      roi: [0, 0, 1280, 960]
      exposure_s: 0.030
      gain_db: 0.0
      frame_rate_hz: 15.0
      trigger: free_run                   # or hardware (FrameStart on trigger_source)
      trigger_source: Line0
      buffers: 16
      lost_after_s: 2.0
      exposure_latency_frames: 2          # the adaptive exposure's: see below

Harvesters is imported on first use (``pip install 'lbds[harvesters]'``). Time: GenTL gives no
system timestamp, so the host stamp is taken when the fetch returns (the buffer was complete
then, a little after the producer finished it). The device stamp is the buffer's
``BUFFER_INFO_TIMESTAMP_NS`` (tick rate 1e9), else its ``BUFFER_INFO_TIMESTAMP`` with the
device's tick frequency; a producer with neither records ``timestamp_tick_hz = 0`` and device
time = host time. Harvesters discards incomplete buffers itself; its ``INCOMPLETE_BUFFER`` event
counts them in ``counters.incomplete_frames``, and they leave frame-id gaps that are not counted
as device loss.

Exposure changes (``set_exposure``, the recorder's adaptive exposure) write the node map's
``ExposureTime`` (``ExposureTimeAbs``) and ``Gain`` within their ``min``/``max``, with
``ExposureAuto``/``GainAuto`` off, and read back what the camera took; each frame's exposure and
gain in frame info follow :class:`lbds.acquire.camera_common.ExposureSchedule` (a change applies
from the ``exposure_latency_frames``-th frame delivered after it). ``describe()`` reports
``exposure_range_s`` and ``gain_range_db`` (None where the camera lacks the feature).
"""

import glob
import logging
import os
import time
from typing import Any

from lbds.acquire.camera_common import (
    NS_PER_S,
    PIXEL_FORMATS,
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
from lbds.acquire.device import Device, Sample, host_now_ns, register
from lbds.schemas.errors import ConfigError, DeviceError

log = logging.getLogger(__name__)

INSTALL_HINT = "pip install 'lbds[harvesters]'"
#: Feature names, in order of preference (SFNC first, then older GigE Vision names).
EXPOSURE_FEATURES = ("ExposureTime", "ExposureTimeAbs")
FRAME_RATE_FEATURES = ("AcquisitionFrameRate", "AcquisitionFrameRateAbs")
GAIN_FEATURES = ("Gain",)


def load_harvester() -> Any:
    """``harvesters.core``, imported on first use.

    Raises:
        DeviceError: Harvesters (or its ``genicam`` package) is not installed.
    """
    try:
        from harvesters import core
    except ImportError as err:
        raise DeviceError(f"Harvesters is not available ({err}): {INSTALL_HINT}") from err
    return core


def producer_files(cti: str | list[str] | None) -> list[str]:
    """The GenTL producers to load: the ``cti`` setting, else every ``*.cti`` on the GenTL path."""
    if cti:
        return [cti] if isinstance(cti, str) else [str(path) for path in cti]
    found: list[str] = []
    for directory in os.environ.get("GENICAM_GENTL64_PATH", "").split(os.pathsep):
        if directory:
            found += sorted(glob.glob(os.path.join(directory, "*.cti")))
    return found


def _node(node_map: Any, names: tuple[str, ...]) -> Any:
    """The first of ``names`` that the node map has, or None."""
    for name in names:
        try:
            return getattr(node_map, name)
        except AttributeError:
            continue
    return None


@register("harvesters")
class HarvestersCamera(Device):
    """A GenICam camera behind a GenTL producer; see the module docstring for its settings."""

    def __init__(self, name: str, config: dict[str, Any]) -> None:
        super().__init__(name, config)
        self.cti = producer_files(config.get("cti"))
        self.device: str | int | None = config.get("device")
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
        self.buffers = option_int(name, config, "buffers", 16, minimum=1)
        self.lost_after_s = option_float(name, config, "lost_after_s", 2.0, positive=True) or 2.0
        self.exposure_latency_frames = option_int(
            name, config, "exposure_latency_frames", 2, minimum=1
        )
        self._schedule: ExposureSchedule | None = None
        self._gain_now = 0.0
        self._harvester: Any = None
        self._acquirer: Any = None
        self._frame_ids = FrameIdTracker(bits=64)
        self._incomplete_since_last = 0
        self._last_buffer_s = 0.0
        self._state: dict[str, Any] = {}

    # --- open / close ---------------------------------------------------------------------------

    def open(self) -> None:
        """Load the producers, find and configure the device, start acquisition."""
        if self._acquirer is not None:
            return
        core = load_harvester()
        if not self.cti:
            raise DeviceError(
                f"camera {self.name!r}: no GenTL producer: set cti: in the rig file or put the "
                "vendor's .cti directory on GENICAM_GENTL64_PATH"
            )
        harvester = self._harvester = core.Harvester()
        try:
            for path in self.cti:
                harvester.add_file(path, check_existence=True, check_validity=True)
            harvester.update()
            self._acquirer = harvester.create(self._search_key(harvester))
            self._configure(self._acquirer.remote_device.node_map)
            self._start(core)
        except (ConfigError, DeviceError):
            self.close()
            raise
        except Exception as err:  # GenTL and GenApi raise their own (unrelated) classes
            self.close()
            raise DeviceError(f"camera {self.name!r}: GenTL: {type(err).__name__}: {err}") from err
        log.info("camera %s: %s %s via %s", self.name, *self._identity(), ", ".join(self.cti))

    def _search_key(self, harvester: Any) -> int:
        infos = list(harvester.device_info_list)
        if not infos:
            raise DeviceError(
                f"camera {self.name!r}: no device behind the GenTL producer(s) {self.cti}"
            )
        if self.device is None:
            return 0
        if isinstance(self.device, int) and not isinstance(self.device, bool):
            if 0 <= self.device < len(infos):
                return self.device
        else:
            wanted = str(self.device)
            for index, info in enumerate(infos):
                names = (
                    _attribute(info, key)
                    for key in ("serial_number", "id_", "user_defined_name", "display_name")
                )
                if wanted in {str(name) for name in names if name}:
                    return index
        found = ", ".join(
            f"{_attribute(info, 'id_')} (serial {_attribute(info, 'serial_number')})"
            for info in infos
        )
        raise DeviceError(f"camera {self.name!r}: no device {self.device!r}; found: {found}")

    def _configure(self, node_map: Any) -> None:
        pixel_format = _node(node_map, ("PixelFormat",))
        if pixel_format is not None:
            offered = tuple(pixel_format.symbolics)
            if self.pixel_format not in offered:
                raise ConfigError(
                    f"device {self.name!r}: the camera has no pixel format {self.pixel_format!r} "
                    f"(it offers {', '.join(offered)})"
                )
            pixel_format.value = self.pixel_format
        if self.roi is not None:
            x, y, width, height = self.roi
            for name, value in (("OffsetX", 0), ("OffsetY", 0)):  # room for the new size first
                self._set(node_map, (name,), value, required=False)
            self._set(node_map, ("Width",), width)
            self._set(node_map, ("Height",), height)
            self._set(node_map, ("OffsetX",), x, required=x != 0)
            self._set(node_map, ("OffsetY",), y, required=y != 0)
        self._set(node_map, ("TriggerSelector",), "FrameStart", required=False)
        if self.trigger_mode == "free_run":
            self._set(node_map, ("TriggerMode",), "Off", required=False)
            if self.frame_rate_hz is not None:
                self._set(node_map, ("AcquisitionFrameRateEnable",), True, required=False)
                self._set(node_map, FRAME_RATE_FEATURES, self.frame_rate_hz)
        else:
            self._set(node_map, ("TriggerMode",), "On")
            self._set(node_map, ("TriggerSource",), self.trigger_source)
        if self.exposure_s is not None:
            self._set(node_map, ("ExposureAuto",), "Off", required=False)
            self._set(node_map, EXPOSURE_FEATURES, self.exposure_s * 1e6)
        if self.gain_db is not None:
            self._set(node_map, ("GainAuto",), "Off", required=False)
            self._set(node_map, GAIN_FEATURES, self.gain_db)

    def _set(
        self, node_map: Any, names: tuple[str, ...], value: Any, *, required: bool = True
    ) -> None:
        node = _node(node_map, names)
        if node is None:
            if required:
                raise ConfigError(f"device {self.name!r}: the camera has no {' / '.join(names)}")
            return
        node.value = value

    def _start(self, core: Any) -> None:
        acquirer = self._acquirer
        acquirer.num_buffers = max(self.buffers, acquirer.min_num_buffers)
        owner = self

        class Incomplete(core.Callback):
            def emit(self, context: object | None = None) -> None:
                owner.counters.incomplete_frames += 1
                owner._incomplete_since_last += 1

        acquirer.add_callback(core.ImageAcquirer.Events.INCOMPLETE_BUFFER, Incomplete())
        self._state = self._read_state(acquirer.remote_device.node_map)
        self._gain_now = self._state["gain_db"]
        self._schedule = ExposureSchedule(
            self._state["exposure_s"], self._gain_now, latency_frames=self.exposure_latency_frames
        )
        self._frame_ids.reset()
        acquirer.start()
        self._last_buffer_s = time.monotonic()

    def _read_state(self, node_map: Any) -> dict[str, Any]:
        def value(names: tuple[str, ...]) -> Any:
            node = _node(node_map, names)
            try:
                return None if node is None else node.value
            except Exception:  # a feature that is not readable now
                return None

        def bounds(names: tuple[str, ...], scale: float) -> list[float] | None:
            node = _node(node_map, names)
            try:
                return None if node is None else [node.min * scale, node.max * scale]
            except Exception:  # a feature without readable limits
                return None

        exposure_us = value(EXPOSURE_FEATURES)
        triggered = self.trigger_mode == "hardware"
        rate = value(FRAME_RATE_FEATURES)
        width, height = value(("Width",)), value(("Height",))
        return {
            "pixel_format": value(("PixelFormat",)) or self.pixel_format,
            "roi": [value(("OffsetX",)) or 0, value(("OffsetY",)) or 0, width, height],
            "width": width,
            "height": height,
            "exposure_s": exposure_us / 1e6 if exposure_us is not None else 0.0,
            "gain_db": float(value(GAIN_FEATURES) or 0.0),
            "exposure_range_s": bounds(EXPOSURE_FEATURES, 1e-6),
            "gain_range_db": bounds(GAIN_FEATURES, 1.0),
            "frame_rate_hz": 0.0 if triggered else float(rate or 0.0),
            "firmware": value(("DeviceFirmwareVersion", "DeviceVersion")),
        }

    def _identity(self) -> tuple[str, str]:
        info = self._acquirer.device if self._acquirer is not None else None
        vendor = getattr(getattr(info, "node_map", None), "DeviceVendorName", None)
        model = getattr(getattr(info, "node_map", None), "DeviceModelName", None)
        return (
            str(vendor.value) if vendor is not None else "?",
            str(model.value) if model is not None else "?",
        )

    def close(self) -> None:
        """Stop acquisition, release the device and the producers; safe to call twice."""
        acquirer, self._acquirer = self._acquirer, None
        harvester, self._harvester = self._harvester, None
        for step, action in (
            ("stop", lambda: acquirer.stop()),
            ("destroy", lambda: acquirer.destroy()),
        ):
            if acquirer is None:
                break
            try:
                action()
            except Exception as err:  # the device may be gone
                log.warning("camera %s: %s failed: %s", self.name, step, err)
        if harvester is not None:
            try:
                harvester.reset()
            except Exception as err:
                log.warning("camera %s: releasing the producers failed: %s", self.name, err)

    # --- reading ----------------------------------------------------------------------------------

    def read(self, timeout_s: float) -> list[Sample]:
        """Every buffer ready within ``timeout_s``, two samples each."""
        acquirer = self._acquirer
        if acquirer is None:
            raise DeviceError(f"camera {self.name!r} is not open")
        samples: list[Sample] = []
        wait = max(timeout_s, 1e-3)  # Harvesters waits forever on a timeout of 0
        while True:
            try:
                buffer = acquirer.try_fetch(timeout=wait)
            except Exception as err:
                raise DeviceError(f"camera {self.name!r}: fetch failed: {err}") from err
            if buffer is None:
                break
            host_ns = host_now_ns()
            try:
                samples.extend(self._take(buffer, host_ns))
            finally:
                buffer.queue()
            wait = 1e-3
        now = time.monotonic()
        if samples:
            self._last_buffer_s = now
        elif self.trigger_mode == "free_run" and now - self._last_buffer_s > self._silence_s:
            raise DeviceError(
                f"camera {self.name!r}: lost (no buffer for {now - self._last_buffer_s:.1f} s)"
            )
        return samples

    @property
    def _silence_s(self) -> float:
        rate = self._state.get("frame_rate_hz") or 0.0
        return max(self.lost_after_s, 3.0 / rate if rate > 0 else 0.0)

    def _take(self, buffer: Any, host_ns: int) -> list[Sample]:
        module = buffer.module
        frame_id = int(module.frame_id)
        gap = self._frame_ids.update(frame_id)
        # Harvesters dropped the incomplete ones: their ids are missing, but not lost.
        self.counters.device_lost += gap - min(gap, self._incomplete_since_last)
        self._incomplete_since_last = 0
        timestamp, tick_hz = _device_timestamp(module)
        components = buffer.payload.components
        if not components:
            self.counters.malformed += 1
            return []
        component = components[0]
        pixel_format = str(component.data_format)
        if pixel_format not in PIXEL_FORMATS:
            self.counters.malformed += 1
            log.warning(
                "camera %s: frame %d in %s, not recorded", self.name, frame_id, pixel_format
            )
            return []
        width, height = int(component.width), int(component.height)
        data = component.data.tobytes()
        expected = width * height * bytes_per_pixel(pixel_format)
        if len(data) < expected:
            self.counters.malformed += 1
            return []
        state = self._state
        self.counters.samples += 1
        exposure_s, gain_db = (
            (state["exposure_s"], state["gain_db"])
            if self._schedule is None
            else self._schedule.next_frame(skipped=gap)
        )
        return frame_samples(
            CameraFrame(
                host_ns=host_ns,
                frame_id=frame_id,
                device_timestamp=timestamp,
                tick_hz=tick_hz,
                width=width,
                height=height,
                pixel_format=pixel_format,
                data=data[:expected],
                exposure_s=exposure_s,
                gain_db=gain_db,
                frame_rate_hz=state["frame_rate_hz"],
                trigger_mode=self.trigger_mode,
            )
        )

    # --- exposure control -------------------------------------------------------------------------

    def set_exposure(
        self, exposure_s: float, *, gain_db: float | None = None
    ) -> tuple[float, float | None]:
        """Write ``ExposureTime`` (and ``Gain``) within their limits; read back what it took.

        Raises:
            ConfigError: the camera has no exposure feature.
            DeviceError: the camera is not open, or refused the write.
        """
        acquirer, schedule = self._acquirer, self._schedule
        if acquirer is None or schedule is None:
            raise DeviceError(f"camera {self.name!r} is not open")
        node_map = acquirer.remote_device.node_map
        exposure = _node(node_map, EXPOSURE_FEATURES)
        if exposure is None:
            raise ConfigError(f"device {self.name!r}: the camera has no ExposureTime to set")
        exposure_range = self._state.get("exposure_range_s")
        gain_range = self._state.get("gain_range_db")
        if exposure_range:
            exposure_s = min(max(exposure_s, exposure_range[0]), exposure_range[1])
        try:
            self._set(node_map, ("ExposureAuto",), "Off", required=False)
            exposure.value = exposure_s * 1e6
            applied = float(exposure.value) / 1e6
            gain = None
            node = _node(node_map, GAIN_FEATURES)
            if gain_db is not None and gain_range and node is not None:
                self._set(node_map, ("GainAuto",), "Off", required=False)
                node.value = min(max(gain_db, gain_range[0]), gain_range[1])
                gain = self._gain_now = float(node.value)
        except Exception as err:  # GenApi raises its own exception types
            raise DeviceError(f"camera {self.name!r}: cannot set the exposure ({err})") from err
        schedule.change(applied, self._gain_now)
        return applied, gain

    # --- the rig record ---------------------------------------------------------------------------

    def describe(self) -> dict[str, Any]:
        """Producer, vendor, model, serial, firmware, interface, format, ROI, exposure, rate."""
        record: dict[str, Any] = {"backend": self.backend, **self.config, "cti": self.cti}
        acquirer = self._acquirer
        if acquirer is None or not self._state:
            return record
        device = acquirer.device
        vendor, model = self._identity()
        record |= {
            "vendor": vendor,
            "model": model,
            "serial_number": _info(device, "DeviceSerialNumber"),
            "device_id": _info(device, "DeviceID"),
            "interface": _info(device, "DeviceType") or getattr(device, "tl_type", None),
            "firmware": self._state["firmware"],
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
            "trigger_mode": self.trigger_mode,
            "trigger_source": self.trigger_source if self.trigger_mode == "hardware" else None,
            "buffers": self.buffers,
        }
        return record


def _attribute(obj: Any, name: str) -> Any:
    """An attribute that a GenTL producer may not support (it raises its own exceptions)."""
    try:
        return getattr(obj, name)
    except Exception:
        return None


def _info(device: Any, feature: str) -> str | None:
    """A feature of the GenTL device module (the producer's view of the device), or None."""
    try:
        return str(getattr(device.node_map, feature).value)
    except Exception:
        return None


def _device_timestamp(module: Any) -> tuple[int, int]:
    """(ticks, tick_hz) of a GenTL buffer; (0, 0) when the producer has no timestamp."""
    try:
        return int(module.timestamp_ns), NS_PER_S
    except Exception:
        pass
    try:
        ticks = int(module.timestamp)
    except Exception:
        return 0, 0
    try:
        tick_hz = int(module.parent.parent.timestamp_frequency)
    except Exception:
        tick_hz = 0
    return (ticks, tick_hz) if tick_hz > 0 else (0, 0)
