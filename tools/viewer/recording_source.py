"""A recording (MCAP) for the viewer: its motion indexed once, its frames decoded on request.

Opening reads every non-image message once (FOG, IMU, mocap, camera frame info) and only the log
times of the images; a frame is decoded when the page asks for it, by seeking to the chunks that
hold its log time. With the ``RUN.sync.json`` of ``lbds sync`` beside the file every stream is
put on the rig timeline through its clock map and the exposure windows are the synchronised
ones; without it the host receive times are used and a frame's exposure is taken to end when it
was received.

Motion is shown in the camera's axes (the calibration's ``R_camera_*``): the FOG's integrated
angles and their derivative, the IMU's rates (raw counts × the gain scales read from the device)
and their integral, the mocap body's rotation from its first pose and its rates.
"""

import json
import logging
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbds.dataset.psf import blur_extent_px, psf_grid, rotations_from_rates, tile_paths
from lbds.dataset.timeline import exposure_lengths
from lbds.schemas.camera import Camera
from lbds.schemas.clock import ClockMap
from lbds.schemas.devices import FOG_RATE_HZ, GX1_TICK_S, gx1_counts_per_unit
from lbds.schemas.errors import RecordingError
from lbds.schemas.images import image_array
from lbds.schemas.recording.parts import recording_stem
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import (
    CAMERA_IMAGE,
    CAMERA_INFO,
    FOG,
    IMU,
    META_CALIBRATION,
    META_RIG,
    META_RUN,
    MOCAP_FRAME,
)
from lbds.tools.viewer.model import Chart, ChartEntry, Psf, SequenceData, Source, ViewerError, Which
from lbds.tools.viewer.series import (
    FloatArray,
    Stream,
    body_rates,
    derivative,
    integral,
    relative_rotations,
    spread_duplicates,
)

log = logging.getLogger(__name__)

PSF_GRID = (3, 3)
PSF_SUBSTEPS = 33
AXES = ("x", "y", "z")
DEG = 180.0 / np.pi
_FRAME_CACHE = 8


def sync_path_for(recording: Path) -> Path:
    """Where ``lbds sync`` results of a recording are looked for: ``RUN.sync.json`` beside it
    (beside ``RUN.mcap`` or the ``RUN.parts.json`` of a recording in parts)."""
    return recording.with_name(f"{recording_stem(recording)}.sync.json")


def load_sync(path: Path, recording: Path) -> dict[str, Any]:
    """A ``lbds sync`` result, checked for what the viewer uses.

    Raises:
        RecordingError: unreadable, not JSON, or without the camera's clock and exposure.
    """
    redo = f"make it with `lbds sync {recording} --out {sync_path_for(recording)}`"
    try:
        document = json.loads(path.read_text())
    except OSError as err:
        raise RecordingError(
            f"{path}: cannot read the sync result ({err.strerror}); {redo}"
        ) from err
    except ValueError as err:
        raise RecordingError(f"{path}: not JSON ({err}); {redo}") from err
    try:
        clocks = {
            name: (float(c["rate"]), float(c["offset_s"]))
            for name, c in dict(document["clocks"]).items()
        }
        float(document["camera"]["exposure_s"])
        float(document["camera"].get("exposure_start_offset_s", 0.0))
        int(document["time_origin_ns"])
    except (KeyError, TypeError, ValueError, AttributeError) as err:
        raise RecordingError(f"{path}: not a sync result (missing or bad {err}); {redo}") from err
    if "camera" not in clocks:
        raise RecordingError(f"{path}: sync result without a camera clock; {redo}")
    return dict(document)


def _host_time(clock: dict[str, Any] | None, device_s: FloatArray) -> FloatArray | None:
    return None if clock is None else ClockMap.from_json(clock).host_time(device_s)


def _rotation(calibration: dict[str, Any], key: str) -> tuple[FloatArray, bool]:
    value = calibration.get(key)
    if value is None:
        return np.eye(3), False
    r = np.asarray(value, dtype=float)
    return (r, True) if r.shape == (3, 3) else (np.eye(3), False)


class RecordingSource(Source):
    """An MCAP recording, indexed (see the module docstring).

    Args:
        path: the ``.mcap``.
        sync_path: its ``lbds sync`` result; None looks for ``RUN.sync.json`` beside it.

    Raises:
        RecordingError: the recording (or the sync result) is missing, truncated or not one.
    """

    kind = "recording"

    def __init__(self, path: str | Path, *, sync_path: str | Path | None = None) -> None:
        self.path = Path(path)
        self.notes: list[str] = []
        self._recording = Recording(self.path)
        chosen = Path(sync_path) if sync_path is not None else sync_path_for(self.path)
        if sync_path is not None and not chosen.is_file():
            self._recording.close()
            raise RecordingError(f"{chosen}: no such sync result; make it with `lbds sync`")
        self.sync_path = chosen if chosen.is_file() else None
        try:
            self.sync = load_sync(chosen, self.path) if self.sync_path else None
            self._meta = self._recording.metadata()
            self._lock = threading.Lock()
            self._frames: OrderedDict[int, NDArray[np.uint8]] = OrderedDict()
            self._sequence = self._index()
        except BaseException:
            self._recording.close()
            raise

    # --- the index ----------------------------------------------------------------------------

    def _origin_ns(self) -> int:
        if self.sync is not None:
            return int(self.sync["time_origin_ns"])
        return int(self._meta.get(META_RUN, {}).get("time_origin_ns", self._recording.start_ns))

    def _read(self) -> tuple[dict[str, dict[str, list[Any]]], list[tuple[int, int]]]:
        """One pass: the wanted fields of the motion topics and the images' (log time, sequence)."""
        fields: dict[str, tuple[str, ...]] = {
            FOG.name: ("counter_unwrapped", "angle_rad"),
            IMU.name: ("timer_ticks_unwrapped", "gyro_counts", "angular_velocity_rad_s"),
            MOCAP_FRAME.name: ("stamp_camera_mid_exposure", "hires_clock_hz", "rigid_bodies"),
            CAMERA_INFO.name: ("device_timestamp", "timestamp_tick_hz", "exposure_s"),
        }
        present = set(self._recording.topics)
        wanted = [name for name in fields if name in present]
        columns: dict[str, dict[str, list[Any]]] = {
            name: {key: [] for key in ("log_time_ns", "sequence", *fields[name])} for name in wanted
        }
        images: list[tuple[int, int]] = []
        for item in self._recording.messages(wanted):
            col = columns[item.topic]
            col["log_time_ns"].append(item.log_time_ns)
            col["sequence"].append(item.sequence)
            for key in fields[item.topic]:
                col[key].append(getattr(item.message, key))
        if CAMERA_IMAGE.name in present:
            with self._lock:
                for stamp in self._recording.stamps([CAMERA_IMAGE.name]):
                    images.append((stamp.log_time_ns, stamp.sequence))
        return columns, images

    def _seconds(self, ns: list[int] | NDArray[Any]) -> FloatArray:
        return (np.asarray(ns, dtype=np.int64) - np.int64(self._origin_ns())).astype(float) / 1e9

    def _index(self) -> SequenceData:
        columns, images = self._read()
        if not images:
            raise RecordingError(
                f"{self.path}: no camera frames ({CAMERA_IMAGE.name}); the viewer needs images"
            )
        devices: dict[str, Any] = self._meta.get(META_RIG, {}).get("devices", {})
        calibration: dict[str, Any] = self._meta.get(META_CALIBRATION, {})
        clocks: dict[str, Any] = self.sync["clocks"] if self.sync else {}
        if self.sync is None:
            self.notes.append(
                f"no {sync_path_for(self.path).name}: host receive times; run `lbds sync` for "
                f"the synchronised timeline, exposure windows and PSFs"
            )
        streams: dict[str, Stream] = {}
        fog = columns.get(FOG.name)
        if fog and fog["log_time_ns"]:
            streams["fog"] = self._fog(fog, devices.get("fog", {}), clocks.get("fog"), calibration)
        imu = columns.get(IMU.name)
        if imu and imu["log_time_ns"]:
            streams["imu"] = self._imu(imu, devices.get("imu", {}), clocks.get("imu"), calibration)
        mocap = columns.get(MOCAP_FRAME.name)
        if mocap and mocap["log_time_ns"]:
            body = self._mocap(mocap, clocks.get("mocap"), calibration)
            if body is not None:
                streams["mocap"] = body
        for name in ("fog", "imu", "mocap"):
            if name not in streams:
                self.notes.append(f"no {name} data in the recording")
        self._image_times = np.asarray([t for t, _ in images], dtype=np.int64)
        self._image_sequences = np.asarray([s for _, s in images], dtype=np.int64)
        exposure, exposure_source = self._exposure(columns.get(CAMERA_INFO.name), devices)
        camera = devices.get("camera", {})
        size = calibration.get("image_size") or [camera.get("width", 0), camera.get("height", 0)]
        self._calibration = calibration
        charts = [
            Chart("angle", "rotation (camera axes)", "deg", self._entries(streams, "angle"), DEG),
            Chart(
                "rate", "angular rate (camera axes)", "deg/s", self._entries(streams, "rate"), DEG
            ),
        ]
        sequence = SequenceData(
            name=recording_stem(self.path),
            exposure=exposure,
            streams=streams,
            charts=charts,
            exposure_charts=charts,
            image_size=(int(size[0]), int(size[1])),
            attrs=self._run_attrs(exposure),
            exposure_source=exposure_source,
        )
        log.info("indexed %s: %d frames, streams %s", self.path, sequence.frames, list(streams))
        return sequence

    @staticmethod
    def _entries(streams: dict[str, Stream], column: str) -> tuple[ChartEntry, ...]:
        return tuple(
            ChartEntry(name, column, tuple(f"{name} {axis}" for axis in AXES))
            for name in streams
            if column in streams[name].columns
        )

    def _run_attrs(self, exposure: FloatArray) -> dict[str, Any]:
        run = self._meta.get(META_RUN, {})
        attrs = {k: run[k] for k in ("scenario", "source", "scene", "speed_m_s") if k in run}
        attrs["frames"] = int(exposure.shape[0])
        attrs["exposure_ms"] = round(float(np.median(exposure[:, 1] - exposure[:, 0])) * 1e3, 3)
        attrs["synchronised"] = self.sync is not None
        return attrs

    def _fog(
        self,
        col: dict[str, list[Any]],
        device: dict[str, Any],
        clock: dict[str, Any] | None,
        calibration: dict[str, Any],
    ) -> Stream:
        device_s = np.asarray(col["counter_unwrapped"], float) / float(
            device.get("rate_hz", FOG_RATE_HZ)
        )
        t = _host_time(clock, device_s)
        t = self._seconds(col["log_time_ns"]) if t is None else t
        r, _ = _rotation(calibration, "R_camera_fog")
        angle = np.asarray(col["angle_rad"], dtype=float).reshape(-1, 3)
        order = np.argsort(t, kind="stable")
        t, angle = spread_duplicates(t[order]), (angle[order] - angle[order][0]) @ r.T
        return Stream("fog", t, {"angle": angle, "rate": derivative(t, angle)})

    def _imu(
        self,
        col: dict[str, list[Any]],
        device: dict[str, Any],
        clock: dict[str, Any] | None,
        calibration: dict[str, Any],
    ) -> Stream:
        tick_s = float(device.get("timer_tick_s", GX1_TICK_S))
        t = _host_time(clock, np.asarray(col["timer_ticks_unwrapped"], float) * tick_s)
        t = self._seconds(col["log_time_ns"]) if t is None else t
        gain = float(device.get("gain_scales", {}).get("gyro", 0) or 0)
        if gain > 0:
            rates = np.asarray(col["gyro_counts"], float).reshape(-1, 3) / gx1_counts_per_unit(gain)
        else:
            rates = np.asarray(col["angular_velocity_rad_s"], float).reshape(-1, 3)
        r, _ = _rotation(calibration, "R_camera_imu")
        order = np.argsort(t, kind="stable")
        t, rates = spread_duplicates(t[order]), rates[order] @ r.T
        return Stream("imu", t, {"angle": integral(t, rates), "rate": rates})

    def _mocap(
        self, col: dict[str, list[Any]], clock: dict[str, Any] | None, calibration: dict[str, Any]
    ) -> Stream | None:
        body_id: int | None = None
        times: list[float] = []
        quats: list[list[float]] = []
        host = self._seconds(col["log_time_ns"])
        for k, bodies in enumerate(col["rigid_bodies"]):
            if body_id is None and bodies:
                body_id = int(bodies[0].id)
            for body in bodies:
                if int(body.id) != body_id or not body.tracking_valid:
                    continue
                q = body.orientation
                hz = float(col["hires_clock_hz"][k])
                stamp = float(col["stamp_camera_mid_exposure"][k])
                mapped = _host_time(clock, np.array([stamp / hz])) if hz > 0 and stamp > 0 else None
                times.append(float(host[k] if mapped is None else mapped[0]))
                quats.append([q.x, q.y, q.z, q.w])
        if len(times) < 2:
            self.notes.append("mocap: fewer than two tracked poses")
            return None
        t = np.asarray(times)
        order = np.argsort(t, kind="stable")
        t, q_arr = t[order], np.asarray(quats)[order]
        keep = np.r_[True, np.diff(t) > 0]
        t, q_arr = t[keep], q_arr[keep]
        r, _ = _rotation(calibration, "R_camera_body")
        angle = relative_rotations(q_arr) @ r.T
        t_mid, rates = body_rates(t, q_arr)
        rates = rates @ r.T
        on_samples = np.stack([np.interp(t, t_mid, rates[:, i]) for i in range(3)], axis=1)
        return Stream("mocap", t, {"angle": angle, "rate": on_samples})

    def _exposure(
        self, info: dict[str, list[Any]] | None, devices: dict[str, Any]
    ) -> tuple[FloatArray, str]:
        """(N, 2) exposure windows of the images and what they are based on."""
        received = self._seconds(self._image_times)
        fallback = float(devices.get("camera", {}).get("exposure_s", 0.0) or 0.0)
        by_sequence: dict[int, tuple[int, int, float]] = {}
        if info:
            for seq, stamp, hz, exp in zip(
                info["sequence"],
                info["device_timestamp"],
                info["timestamp_tick_hz"],
                info["exposure_s"],
                strict=True,
            ):
                by_sequence[int(seq)] = (int(stamp), int(hz), float(exp))
        reported = np.array(
            [by_sequence.get(int(s), (0, 0, fallback))[2] for s in self._image_sequences]
        )
        if self.sync is not None:
            cam = self.sync["camera"]
            clock = ClockMap.from_json(self.sync["clocks"]["camera"])
            length = exposure_lengths(reported, cam)  # each frame's, when the exposure changes
            delay = float(cam.get("exposure_start_offset_s", 0.0))
            starts = received - length  # frames without frame info: received at exposure end
            synced = 0
            for i, s in enumerate(self._image_sequences.tolist()):
                stamp, hz, _ = by_sequence.get(int(s), (0, 0, 0.0))
                if hz > 0:
                    starts[i] = float(clock.host_time(stamp / hz)) + delay
                    synced += 1
            if synced < starts.size:
                self.notes.append(f"{starts.size - synced} frames without frame info")
            return np.stack([starts, starts + length], axis=1), (
                f"synchronised ({self.sync_path.name if self.sync_path else 'sync'})"
            )
        return (
            np.stack([received - reported, received], axis=1),
            "camera stamps: each exposure ends when its frame is received",
        )

    # --- Source -------------------------------------------------------------------------------

    def sequence_names(self) -> list[str]:
        return [self._sequence.name]

    def sequence(self, name: str) -> SequenceData:
        if name not in ("", self._sequence.name):
            raise ViewerError(f"{self.path}: no sequence {name!r}; a recording has one")
        return self._sequence

    def image(self, name: str, index: int, which: Which) -> NDArray[np.uint8]:
        sequence = self.sequence(name)
        sequence.check_index(index)
        if which != "blurred":
            raise ViewerError(f"{self.path}: a recording has no sharp reference frames")
        with self._lock:
            cached = self._frames.get(index)
            if cached is not None:
                self._frames.move_to_end(index)
                return cached
            t = int(self._image_times[index])
            wanted = int(self._image_sequences[index])
            image = None
            for item in self._recording.messages([CAMERA_IMAGE.name], start_ns=t, end_ns=t + 1):
                if item.sequence == wanted or image is None:
                    image = image_array(item.message)
            if image is None:
                raise RecordingError(f"{self.path}: frame {index} is no longer readable")
            self._frames[index] = image
            while len(self._frames) > _FRAME_CACHE:
                self._frames.popitem(last=False)
            return image

    def psf(self, name: str, index: int) -> Psf | None:
        """PSF grid from the synchronised FOG over the frame's exposure (rotation only), through
        the calibration's lens; with a rolling shutter each grid row over its own window."""
        sequence = self.sequence(name)
        sequence.check_index(index)
        fog = sequence.streams.get("fog")
        if self.sync is None or fog is None or "camera_matrix" not in self._calibration:
            return None
        _, known = _rotation(self._calibration, "R_camera_fog")
        if not known:
            return None
        try:
            camera = Camera.from_calibration(self._calibration, source=str(self.path))
        except RecordingError as err:
            log.info("no PSF for frame %d: %s", index, err)
            return None
        start, end = (float(v) for v in sequence.exposure[index])
        centers_y = (np.arange(PSF_GRID[0]) + 0.5) * sequence.image_size[1] / PSF_GRID[0] - 0.5
        delays = camera.row_delay_s(centers_y) if camera.is_rolling_shutter else np.zeros(1)
        try:
            rows = [
                rotations_from_rates(
                    fog.t,
                    fog.columns["rate"],
                    0.5 * (start + end) + float(delay),
                    np.linspace(start, end, PSF_SUBSTEPS) + float(delay),
                )
                for delay in delays
            ]
            rotations = np.stack(rows) if camera.is_rolling_shutter else rows[0]
            kernels, centers = psf_grid(camera, sequence.image_size, rotations, grid=PSF_GRID)
            paths = tile_paths(camera, centers, rotations)
        except ValueError as err:
            log.info("no PSF for frame %d: %s", index, err)
            return None
        blur = float(np.max(blur_extent_px(paths)))
        parts = ["rotation only"]
        if camera.is_distorted or camera.lens_model == "fisheye":
            parts.append(f"{camera.lens_model} lens")
        if camera.is_rolling_shutter:
            parts.append("rolling shutter")
        return Psf(kernels, centers, f"computed from the synchronised FOG ({', '.join(parts)})",
                   blur)  # fmt: skip

    def truth_corners(self, name: str, index: int) -> NDArray[np.float64] | None:
        self.sequence(name).check_index(index)
        return None

    def attrs(self) -> dict[str, Any]:
        return {
            "sync": str(self.sync_path) if self.sync_path else None,
            "topics": {name: t.message_count for name, t in self._recording.topics.items()},
        }

    def close(self) -> None:
        self._recording.close()
