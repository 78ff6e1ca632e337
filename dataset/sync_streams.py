"""What synchronising reads of a recording: one pass over its streams, and their clock fits.

:func:`read_streams` reads the device and host stamps of every stream the sync uses (and feeds
each image to a callback, so a recording never has to be in memory); :func:`fit_sensor_clocks`
fits the FOG's, IMU's and mocap's clocks as lower envelopes (:mod:`lbds.dataset.clock_fit`), the
serial frames' transmission time removed.
"""

import logging
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbds.dataset.clock_fit import ClockFit, fit_clock
from lbds.schemas.arrays import FloatArray
from lbds.schemas.devices import (
    FOG_RATE_HZ,
    GX1_RAW_REPLY_BYTES,
    GX1_TICK_S,
    SERIAL_BITS_PER_BYTE,
)
from lbds.schemas.images import grey, image_array
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import CAMERA_IMAGE, CAMERA_INFO, FOG, IMU, MOCAP_FRAME, RAIL

log = logging.getLogger(__name__)


def seconds_since(ns: NDArray[Any], origin_ns: int) -> FloatArray:
    """Host seconds of integer-ns stamps, counted from ``origin_ns``, (N,)."""
    return (np.asarray(ns, dtype=np.int64) - np.int64(origin_ns)).astype(float) / 1e9


#: Fields read of each topic in the one pass over a recording.
_FIELDS: dict[str, tuple[str, ...]] = {
    FOG.name: ("counter_unwrapped", "angle_rad"),
    IMU.name: ("timer_ticks_unwrapped",),
    MOCAP_FRAME.name: ("stamp_transmit", "stamp_camera_mid_exposure", "hires_clock_hz"),
    CAMERA_INFO.name: (
        "frame_id",
        "device_timestamp",
        "timestamp_tick_hz",
        "exposure_s",
        "frame_rate_hz",
    ),
    RAIL.name: ("sample_index", "position_m", "velocity_setpoint_m_s", "trigger_count"),
}


def read_streams(
    recording: Recording, on_image: Callable[[NDArray[Any], int], None] | None
) -> dict[str, dict[str, NDArray[Any]]]:
    """One pass over a recording: the columns of :data:`_FIELDS`, images fed to ``on_image``.

    Args:
        recording: the open recording.
        on_image: called as ``on_image(image, frame_id)`` with each (H, W) uint8 image and its
            MCAP sequence (the camera's frame id), in log-time order; None: images not read.

    Returns:
        Per topic present, ``log_time_ns`` (N,) and each field (N, ...), in log-time order; with
        ``on_image``, also the images' ``log_time_ns`` and ``frame_id`` (M,).
    """
    present = [name for name in _FIELDS if name in recording.topics]
    with_images = on_image is not None and CAMERA_IMAGE.name in recording.topics
    wanted = present + ([CAMERA_IMAGE.name] if with_images else [])
    columns: dict[str, dict[str, list[Any]]] = {
        name: {key: [] for key in ("log_time_ns", *_FIELDS[name])} for name in present
    }
    if with_images:
        columns[CAMERA_IMAGE.name] = {"log_time_ns": [], "frame_id": []}
    for item in recording.messages(wanted):
        col = columns[item.topic]
        col["log_time_ns"].append(item.log_time_ns)
        if item.topic == CAMERA_IMAGE.name:
            assert on_image is not None
            col["frame_id"].append(item.sequence)
            on_image(grey(image_array(item.message)), int(item.sequence))
            continue
        for key in _FIELDS[item.topic]:
            col[key].append(getattr(item.message, key))
    return {
        name: {key: np.asarray(values) for key, values in col.items()}
        for name, col in columns.items()
    }


def _serial_latency_s(device: dict[str, Any], frame_bytes: int) -> float:
    baud = float(device.get("baud", 0) or 0)
    return frame_bytes * SERIAL_BITS_PER_BYTE / baud if baud > 0 else 0.0


def _fog_frame_bytes(device: dict[str, Any]) -> int:
    try:
        from lbds.schemas import frame_spec

        return int(frame_spec(str(device.get("frame_spec", "fog_vg941_3md")))["length"])
    except Exception:  # an unknown spec only costs the latency floor
        log.warning("FOG frame spec unknown; its transmission time is not removed")
        return 0


def fit_sensor_clocks(
    streams: dict[str, dict[str, NDArray[Any]]],
    devices: dict[str, Any],
    origin_ns: int,
    notes: list[str],
) -> dict[str, ClockFit]:
    """Envelope fits of the FOG, IMU and mocap streams that are present (module docstring)."""
    fits: dict[str, ClockFit] = {}
    fog = streams.get(FOG.name)
    if fog is not None and fog["log_time_ns"].size > 1:
        device = devices.get("fog", {})
        fits["fog"] = fit_clock(
            fog["counter_unwrapped"].astype(float) / float(device.get("rate_hz", FOG_RATE_HZ)),
            seconds_since(fog["log_time_ns"], origin_ns),
            min_latency_s=_serial_latency_s(device, _fog_frame_bytes(device)),
        )
    imu = streams.get(IMU.name)
    if imu is not None and imu["log_time_ns"].size > 1:
        device = devices.get("imu", {})
        fits["imu"] = fit_clock(
            imu["timer_ticks_unwrapped"].astype(float)
            * float(device.get("timer_tick_s", GX1_TICK_S)),
            seconds_since(imu["log_time_ns"], origin_ns),
            min_latency_s=_serial_latency_s(device, GX1_RAW_REPLY_BYTES),
        )
    mocap = streams.get(MOCAP_FRAME.name)
    if mocap is not None and mocap["log_time_ns"].size > 1:
        hz = mocap["hires_clock_hz"].astype(float)
        ticks = mocap["stamp_transmit"].astype(float)
        if np.any(ticks <= 0):
            ticks = mocap["stamp_camera_mid_exposure"].astype(float)
            notes.append("mocap: no transmit stamps; fitted on mid-exposure stamps")
        ok = hz > 0
        fits["mocap"] = fit_clock(
            ticks[ok] / hz[ok], seconds_since(mocap["log_time_ns"][ok], origin_ns)
        )
    return fits
