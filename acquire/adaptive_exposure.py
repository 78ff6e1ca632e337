"""The recorder's side of the adaptive exposure (the Recorder's ``adaptive_exposure``).

:class:`AdaptiveExposure` sees every gyro sample the recorder receives (:meth:`observe`, called
by the gyros' reader threads as samples arrive: an append under a lock), and a thread of its own,
once per control period (a nominal frame period), turns the last ``window_s`` of them into camera
axes, asks the control law (:func:`lbds.acquire.exposure_control.exposure_for_rates`) for the
exposure and gain of the next frames and applies them through the camera backend's one setter
(:meth:`lbds.acquire.device.Device.set_exposure`). Each frame's exposure and gain as the camera
applied them are in its ``/camera/frame_info``.

The rotation source is the FOG (``/fog``: rates from its integrated angles, by differences over
``fog_span`` samples, turned by the calibration's ``R_camera_fog``) when it delivers, else the
3DM-GX1 (``/imu/raw``: its angular velocity, turned by ``R_camera_imu``). The camera model is the
calibration's (``camera_matrix``, lens, ``image_size`` or the camera's own width and height).

A setting is sent when it differs from the last one sent by more than ``deadband`` (relative
exposure), and again every ``refresh_s`` (a camera reopened after a loss starts from the rig
file's exposure). A failed set (the camera is away) is logged and retried at the next period.
"""

import collections
import logging
import math
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np

from lbds.acquire.device import Device, Sample, host_now_ns
from lbds.acquire.exposure_control import (
    DEFAULT_HEADROOM,
    ExposureLimits,
    ExposureSetting,
    exposure_for_rates,
    rates_from_angles,
)
from lbds.schemas.camera import Camera
from lbds.schemas.devices import FOG_RATE_HZ
from lbds.schemas.errors import ConfigError, LbdsError, RecordingError
from lbds.schemas.topics import FOG, IMU

log = logging.getLogger(__name__)

#: FOG samples kept per second of window (its 600 Hz with room for bursts).
_FOG_PER_S = 2 * round(FOG_RATE_HZ)
_IMU_PER_S = 2000


def controllable_camera(devices: Mapping[str, Device]) -> Device:
    """The one device of a rig whose exposure lbds can set.

    Raises:
        ConfigError: none, or more than one.
    """
    cameras = [d for d in devices.values() if type(d).set_exposure is not Device.set_exposure]
    if not cameras:
        raise ConfigError(
            "adaptive_exposure: the rig has no camera whose exposure lbds sets (backends "
            "aravis, harvesters, virtual_camera)",
            parameter="adaptive_exposure",
        )
    if len(cameras) > 1:
        names = ", ".join(d.name for d in cameras)
        raise ConfigError(
            f"adaptive_exposure drives one camera; the rig has several ({names})",
            parameter="adaptive_exposure",
        )
    return cameras[0]


def gyro_rotations(calibration: Mapping[str, Any], devices: Mapping[str, Device]) -> dict[str, Any]:
    """The gyro topics the controller can use, with the rotation of each into camera axes.

    Raises:
        ConfigError: the rig has no FOG or 3DM-GX1 with its ``R_camera_*`` in the calibration, or
            the calibration has no camera matrix.
    """
    if "camera_matrix" not in calibration:
        raise ConfigError(
            "adaptive_exposure: the rig file's calibration has no camera_matrix (the focal "
            "length turns angular rate into image speed); add it, or lbds calibrate's camera.yaml",
            parameter="adaptive_exposure",
        )
    backends = {d.backend for d in devices.values()}
    found: dict[str, Any] = {}
    for topic, backend, key in ((FOG.name, "fog_vg941", "R_camera_fog"),
                                (IMU.name, "gx1", "R_camera_imu")):  # fmt: skip
        if backend in backends and key in calibration:
            found[topic] = np.asarray(calibration[key], dtype=np.float64)
    if not found:
        raise ConfigError(
            "adaptive_exposure needs a gyro: a fog_vg941 device with R_camera_fog or a gx1 "
            "with R_camera_imu in the rig file's calibration",
            parameter="adaptive_exposure",
        )
    return found


def limits_of(description: Mapping[str, Any]) -> ExposureLimits | None:
    """The exposure limits a camera backend reports in its ``describe()`` (None: not yet open)."""
    span = description.get("exposure_range_s")
    nominal = description.get("exposure_s")
    if not span or not nominal:
        return None
    gain_span = description.get("gain_range_db")
    return ExposureLimits(
        nominal_s=float(nominal),
        min_s=float(span[0]),
        max_s=float(span[1]),
        nominal_gain_db=float(description.get("gain_db") or 0.0),
        gain_range_db=None if not gain_span else (float(gain_span[0]), float(gain_span[1])),
    )


class AdaptiveExposure:
    """Sets a camera's exposure from the recorder's gyro samples (module docstring).

    Args:
        camera: the camera device (:func:`controllable_camera`).
        max_blur_px: the predicted blur to stay under, px.
        calibration: the rig's calibration record (camera model, ``R_camera_fog``/``_imu``).
        rotations: per gyro topic its rotation into camera axes (:func:`gyro_rotations`).
        describe: the camera's ``describe()`` as the recorder took it at open (None before).
        window_s: how far back the rates count.
        period_s: control period (None: one nominal frame period, 1/15 s without one).
        headroom: the fraction of ``max_blur_px`` aimed at (neglected translation and latency).
        deadband: relative exposure change below which nothing is sent.
        refresh_s: the setting is sent again at least this often.
        fog_span: FOG samples per rate difference.

    Attributes:
        applied: every setting the camera took, as (host ns, requested, applied exposure s,
            applied gain dB or None).
    """

    def __init__(
        self,
        camera: Device,
        *,
        max_blur_px: float,
        calibration: Mapping[str, Any],
        rotations: Mapping[str, Any],
        describe: Callable[[], Mapping[str, Any] | None],
        window_s: float = 0.3,
        period_s: float | None = None,
        headroom: float = DEFAULT_HEADROOM,
        deadband: float = 0.05,
        refresh_s: float = 1.0,
        fog_span: int = 6,
    ) -> None:
        if not (math.isfinite(max_blur_px) and max_blur_px > 0):
            raise ConfigError(
                f"adaptive_exposure={max_blur_px}: give a blur limit in px (> 0)",
                parameter="adaptive_exposure",
            )
        self.camera = camera
        self.max_blur_px = float(max_blur_px)
        self.calibration = dict(calibration)
        self.rotations = {topic: np.asarray(r, dtype=np.float64) for topic, r in rotations.items()}
        self.describe = describe
        self.window_ns = int(window_s * 1e9)
        self.period_s = period_s
        self.headroom = headroom
        self.deadband = deadband
        self.refresh_ns = int(refresh_s * 1e9)
        self.fog_span = fog_span
        self.applied: list[tuple[int, float, float, float | None]] = []
        self.failures = 0
        self._failing = 0  # failures in a row
        self._lock = threading.Lock()
        self._fog: collections.deque[tuple[int, float, tuple[float, float, float]]] = (
            collections.deque(maxlen=max(int(window_s * _FOG_PER_S), 4 * fog_span))
        )
        self._imu: collections.deque[tuple[int, tuple[float, float, float]]] = collections.deque(
            maxlen=max(int(window_s * _IMU_PER_S), 8)
        )
        self._model: Camera | None = None
        self._limits: ExposureLimits | None = None
        self._last_sent: tuple[int, float] | None = None  # host ns, exposure
        self._warned = False
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # --- fed by the recorder's gyro readers ------------------------------------------------------

    def gyro_devices(self, devices: Mapping[str, Device]) -> set[str]:
        """The names of the devices whose samples :meth:`observe` takes (the FOG, the GX1)."""
        wanted = {FOG.name: "fog_vg941", IMU.name: "gx1"}
        backends = {wanted[topic] for topic in self.rotations if topic in wanted}
        return {name for name, device in devices.items() if device.backend in backends}

    def observe(self, sample: Sample) -> None:
        """Keep a gyro sample (any other sample is ignored)."""
        topic = sample.topic.name
        if topic not in self.rotations:
            return
        message = sample.message
        if message is None:  # the recorder keeps the messages of the devices it taps
            raise ValueError(f"{topic}: a sample without its message reached the exposure control")
        with self._lock:
            if topic == FOG.name:
                counter = message["counter_unwrapped"]
                self._fog.append(
                    (sample.host_ns, counter / FOG_RATE_HZ, tuple(message["angle_rad"]))
                )
            else:
                self._imu.append((sample.host_ns, tuple(message["angular_velocity_rad_s"])))

    def rates(self, now_ns: int) -> tuple[str, Any]:
        """The window's angular rates in camera axes (N, 3) and the topic they came from."""
        since = now_ns - self.window_ns
        with self._lock:
            fog = [s for s in self._fog if s[0] >= since]
            imu = [s for s in self._imu if s[0] >= since]
        if FOG.name in self.rotations and len(fog) > self.fog_span:
            t = np.array([s[1] for s in fog])
            angles = np.array([s[2] for s in fog])
            order = np.argsort(t, kind="stable")
            rates = rates_from_angles(t[order], angles[order], span=self.fog_span)
            return FOG.name, rates @ self.rotations[FOG.name].T
        if IMU.name in self.rotations and imu:
            return IMU.name, np.array([s[1] for s in imu]) @ self.rotations[IMU.name].T
        return "", np.zeros((0, 3))

    # --- the control thread -----------------------------------------------------------------------

    def _ready(self) -> bool:
        """Whether the camera has reported its limits (it opened); builds the camera model."""
        if self._limits is not None and self._model is not None:
            return True
        description = self.describe() or {}
        limits = limits_of(description)
        if limits is None:
            if "exposure_s" in description and not self._warned:
                self._warned = True  # open, but no range: the camera lacks ExposureTime
                log.warning(
                    "adaptive exposure: camera %s reports no exposure range; the exposure stays "
                    "as the rig file sets it",
                    self.camera.name,
                )
            return False
        record = dict(self.calibration)
        if "image_size" not in record and description.get("width") and description.get("height"):
            record["image_size"] = [int(description["width"]), int(description["height"])]
        try:
            model = Camera.from_calibration(record, source="rig file calibration")
        except RecordingError as err:
            raise ConfigError(f"adaptive_exposure: {err}", parameter="adaptive_exposure") from err
        if model.image_size is None:
            raise ConfigError(
                "adaptive_exposure: the calibration has no image_size and the camera reports "
                "no width and height",
                parameter="adaptive_exposure",
            )
        self._model, self._limits = model, limits
        if self.period_s is None:
            rate = float(description.get("nominal_frame_rate_hz") or 0.0)
            self.period_s = 1.0 / rate if rate > 0 else 1.0 / 15.0
        log.info(
            "adaptive exposure: at most %.1f px, exposure %.3g … %.3g s (nominal %.3g s), gain %s",
            self.max_blur_px, limits.min_s, limits.longest_s, limits.nominal_s,
            "none" if limits.gain_range_db is None else f"{limits.gain_range_db} dB",
        )  # fmt: skip
        return True

    def step(self, now_ns: int | None = None) -> ExposureSetting | None:
        """One control period: the setting for the window ending now, sent when it changed.

        Returns:
            The setting computed (None while the camera has not opened or no gyro sample came).
        """
        if not self._ready():
            return None
        assert self._model is not None and self._limits is not None
        now = host_now_ns() if now_ns is None else now_ns
        source, rates = self.rates(now)
        if not source:
            return None
        setting = exposure_for_rates(
            rates,
            camera=self._model,
            max_blur_px=self.max_blur_px,
            limits=self._limits,
            headroom=self.headroom,
        )
        last = self._last_sent
        if (
            last is None
            or abs(setting.exposure_s / last[1] - 1.0) > self.deadband
            or now - last[0] >= self.refresh_ns
        ):
            self._send(setting, now)
        return setting

    def _send(self, setting: ExposureSetting, now_ns: int) -> None:
        try:
            exposure, gain = self.camera.set_exposure(setting.exposure_s, gain_db=setting.gain_db)
        except (LbdsError, OSError) as err:
            self.failures += 1
            self._failing += 1
            level = logging.WARNING if self._failing == 1 else logging.DEBUG  # once per outage
            log.log(level, "adaptive exposure: camera %s: %s (retrying)", self.camera.name, err)
            return
        self._failing = 0
        self._last_sent = (now_ns, setting.exposure_s)
        self.applied.append((now_ns, setting.exposure_s, exposure, gain))
        log.debug(
            "adaptive exposure: %.2f ms (gain %s) for %.0f px/s", exposure * 1e3,
            "-" if gain is None else f"{gain:.1f} dB", setting.speed_px_s,
        )  # fmt: skip

    def start(self) -> "AdaptiveExposure":
        """Run :meth:`step` once per control period in a thread until :meth:`stop`."""
        if self._thread is None:
            self._stop.clear()
            self._thread = threading.Thread(target=self._run, name="lbds-exposure", daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        """Stop the control thread; safe to call twice."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def _run(self) -> None:
        next_s = time.monotonic()
        while not self._stop.is_set():
            try:
                self.step()
            except LbdsError as err:  # a camera model that cannot be built: say so once, stop
                log.error("adaptive exposure stopped: %s", err)
                return
            except Exception:  # a bug must not end the recording
                log.exception("adaptive exposure: unexpected error; the exposure stays as it is")
                return
            next_s += self.period_s or 1.0 / 15.0
            self._stop.wait(max(next_s - time.monotonic(), 0.0))
