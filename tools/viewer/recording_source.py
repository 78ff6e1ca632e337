"""A recording (MCAP) for the viewer: its motion indexed once, its frames decoded on request.

Opening reads every non-image message once (FOG, IMU, mocap, camera frame info) and only the log
times of the images; a frame is decoded when the page asks for it, by seeking to the chunks that
hold its log time. With the ``RUN.sync.json`` of ``lbds sync`` beside the file every stream is
put on the rig timeline through its clock map and the exposure windows are the synchronised
ones; without it the host receive times are used and a frame's exposure is taken to end when it
was received.

Motion is shown in the camera's axes (the calibration's ``R_camera_*``): the FOG's integrated
angles and their derivative, the IMU's rates (raw counts × the gain scales read from the device)
and their integral, each ``sensor_msgs/msg/Imu`` topic's rates (an imported recording's IMU,
placed as sync and export place it: :func:`lbds.dataset.sync_streams.imu_message_seconds`) and
their integral, the mocap body's rotation from its first pose and its rates. A frame's PSF comes
from the gyro the sync aligned the images with, else the one rule's (FOG, 3DM-GX1, an Imu topic).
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
from lbds.dataset.sync_result import SyncResult
from lbds.dataset.sync_streams import imu_message_seconds
from lbds.dataset.timeline import exposure_lengths
from lbds.schemas.camera import Camera
from lbds.schemas.clock import ClockMap
from lbds.schemas.devices import gx1_counts_per_unit
from lbds.schemas.errors import RecordingError, SyncMismatch
from lbds.schemas.images import image_array
from lbds.schemas.recording.parts import recording_stem
from lbds.schemas.recording.reader import Recording, recording_identity
from lbds.schemas.recording.rotation_source import RotationSource, source_of_topic, stream_name
from lbds.schemas.recording.streams import (
    CameraInfoStream,
    FogStream,
    Gx1Stream,
    ImuMessageStream,
    MocapStream,
    read_sensor_streams,
)
from lbds.schemas.topics import (
    CAMERA_IMAGE,
    FOG,
    IMU,
    META_CALIBRATION,
    META_RUN,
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
    """A ``lbds sync`` result of ``recording``, validated
    (:meth:`~lbds.dataset.sync_result.SyncResult.from_json`) and checked to be of that
    recording (:func:`~lbds.schemas.recording.reader.recording_identity`).

    Returns:
        Its JSON form.

    Raises:
        RecordingError: unreadable, not JSON, not a sync result, or one of another recording.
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
    result = SyncResult.from_json(document, source=str(path))
    with Recording(recording) as rec:
        identity = recording_identity(rec)
    if result.recording_id and result.recording_id != identity:
        raise SyncMismatch(f"{path}: made of another recording than {recording}; {redo}")
    return result.to_json()


def _host_time(clock: dict[str, Any] | None, device_s: FloatArray) -> FloatArray | None:
    return None if clock is None else ClockMap.from_json(clock).host_time(device_s)


def _rotation(calibration: dict[str, Any], key: str) -> tuple[FloatArray, bool]:
    value = calibration.get(key)
    if value is None:
        return np.eye(3), False
    r = np.asarray(value, dtype=float)
    return (r, True) if r.shape == (3, 3) else (np.eye(3), False)


def _gyro_rotation(calibration: dict[str, Any], gyro: RotationSource) -> tuple[FloatArray, bool]:
    """The gyro's rotation into camera axes (its first :attr:`RotationSource.rotation_keys` the
    calibration holds) and whether it held one (else the identity)."""
    for key in gyro.rotation_keys:
        r, known = _rotation(calibration, key)
        if known:
            return r, True
    return np.eye(3), False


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

    def _seconds(self, ns: list[int] | NDArray[Any]) -> FloatArray:
        return (np.asarray(ns, dtype=np.int64) - np.int64(self._origin_ns())).astype(float) / 1e9

    def _index(self) -> SequenceData:
        streams_read = read_sensor_streams(self._recording)  # every sensor_msgs/msg/Imu topic
        images = streams_read.images
        if images is None or images.frame_id.size == 0:
            raise RecordingError(
                f"{self.path}: no camera frames ({CAMERA_IMAGE.name}); the viewer needs images"
            )
        calibration: dict[str, Any] = self._meta.get(META_CALIBRATION, {})
        clocks: dict[str, Any] = self.sync["clocks"] if self.sync else {}
        if self.sync is None:
            self.notes.append(
                f"no {sync_path_for(self.path).name}: host receive times; run `lbds sync` for "
                f"the synchronised timeline, exposure windows and PSFs"
            )
        streams: dict[str, Stream] = {}
        #: stream name → the gyro it shows (the PSF's choice, :meth:`_psf_gyro`)
        self._gyros: dict[str, RotationSource] = {}
        if streams_read.fog is not None and streams_read.fog.log_time_ns.size:
            streams["fog"] = self._fog(streams_read.fog, clocks.get("fog"), calibration)
            self._gyros["fog"] = source_of_topic(FOG.name)
        if streams_read.gx1 is not None and streams_read.gx1.log_time_ns.size:
            streams["imu"] = self._imu(streams_read.gx1, clocks.get("imu"), calibration)
            self._gyros["imu"] = source_of_topic(IMU.name)
        for topic, messages in streams_read.imu_messages.items():
            if messages.log_time_ns.size < 2:
                continue
            gyro = source_of_topic(topic)
            name = stream_name(topic)
            name = name if name not in streams else f"{name}_{len(streams)}"
            streams[name] = self._imu_message(name, messages, gyro, calibration)
            self._gyros[name] = gyro
        if streams_read.mocap is not None and streams_read.mocap.log_time_ns.size:
            body = self._mocap(streams_read.mocap, clocks.get("mocap"), calibration)
            if body is not None:
                streams["mocap"] = body
        if not self._gyros:
            self.notes.append(
                "no gyro data in the recording (no FOG, 3DM-GX1 or sensor_msgs/msg/Imu topic)"
            )
        if "mocap" not in streams:
            self.notes.append("no mocap data in the recording")
        self._image_times = images.log_time_ns
        self._image_sequences = images.frame_id
        camera = streams_read.devices.camera.extra
        exposure, exposure_source = self._exposure(
            streams_read.camera, float(camera.get("exposure_s", 0.0) or 0.0)
        )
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
        if self.sync is not None:
            attrs["timing_model"] = str(self.sync.get("timing_model", ""))
        return attrs

    def _fog(
        self, fog: FogStream, clock: dict[str, Any] | None, calibration: dict[str, Any]
    ) -> Stream:
        t = _host_time(clock, fog.device_s)
        t = self._seconds(fog.log_time_ns) if t is None else t
        r, _ = _rotation(calibration, "R_camera_fog")
        angle = fog.angle_rad
        order = np.argsort(t, kind="stable")
        t, angle = spread_duplicates(t[order]), (angle[order] - angle[order][0]) @ r.T
        return Stream("fog", t, {"angle": angle, "rate": derivative(t, angle)})

    def _imu(
        self, imu: Gx1Stream, clock: dict[str, Any] | None, calibration: dict[str, Any]
    ) -> Stream:
        t = _host_time(clock, imu.sample_s)  # as sync and export place its samples
        t = self._seconds(imu.log_time_ns) if t is None else t
        gain = float((imu.gain_scales or {}).get("gyro", 0) or 0)
        if gain > 0:
            rates = imu.gyro_counts / gx1_counts_per_unit(gain)
        else:
            rates = imu.angular_velocity_rad_s
        r, _ = _rotation(calibration, "R_camera_imu")
        order = np.argsort(t, kind="stable")
        t, rates = spread_duplicates(t[order]), rates[order] @ r.T
        return Stream("imu", t, {"angle": integral(t, rates), "rate": rates})

    def _imu_message(
        self,
        name: str,
        messages: ImuMessageStream,
        gyro: RotationSource,
        calibration: dict[str, Any],
    ) -> Stream:
        """A ``sensor_msgs/msg/Imu`` topic's rates in camera axes (``R_camera_<stream>``, else
        ``R_camera_imu``) on the timeline as sync and export place them."""
        t = imu_message_seconds(messages, self._origin_ns(), label=f"{self.path}: {gyro.topic}")
        r = _gyro_rotation(calibration, gyro)[0]
        order = np.argsort(t, kind="stable")
        t = spread_duplicates(t[order])
        rates = messages.angular_velocity_rad_s[order] @ r.T
        return Stream(name, t, {"angle": integral(t, rates), "rate": rates})

    def _mocap(
        self, mocap: MocapStream, clock: dict[str, Any] | None, calibration: dict[str, Any]
    ) -> Stream | None:
        host = self._seconds(mocap.log_time_ns)
        stamp = mocap.stamp_mid_exposure
        hz = mocap.hires_clock_hz
        ok = (hz > 0) & (stamp > 0)
        mapped = _host_time(clock, np.where(ok, stamp / np.where(ok, hz, 1.0), 0.0))
        t_all = host if mapped is None else np.where(ok, mapped, host)
        valid = mocap.tracking_valid
        if int(np.count_nonzero(valid)) < 2:
            self.notes.append("mocap: fewer than two tracked poses")
            return None
        t = t_all[valid]
        order = np.argsort(t, kind="stable")
        t, q_arr = t[order], mocap.orientation_xyzw[valid][order]
        keep = np.r_[True, np.diff(t) > 0]
        t, q_arr = t[keep], q_arr[keep]
        r, _ = _rotation(calibration, "R_camera_body")
        angle = relative_rotations(q_arr) @ r.T
        t_mid, rates = body_rates(t, q_arr)
        rates = rates @ r.T
        on_samples = np.stack([np.interp(t, t_mid, rates[:, i]) for i in range(3)], axis=1)
        return Stream("mocap", t, {"angle": angle, "rate": on_samples})

    def _exposure(self, info: CameraInfoStream | None, fallback: float) -> tuple[FloatArray, str]:
        """(N, 2) exposure windows of the images and what they are based on."""
        received = self._seconds(self._image_times)
        by_sequence: dict[int, tuple[int, float, float]] = {}
        if info is not None:
            for frame, stamp, hz, exp in zip(
                info.frame_id.tolist(),
                info.device_timestamp.tolist(),
                info.tick_hz.tolist(),
                info.exposure_s.tolist(),
                strict=True,
            ):
                by_sequence[int(frame)] = (int(stamp), float(hz), float(exp))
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

    def _psf_gyro(self, sequence: SequenceData) -> tuple[Stream, RotationSource] | None:
        """The stream a PSF is computed from: the gyro the sync aligned the images with, else the
        first of the FOG, the 3DM-GX1 and the Imu topics whose rotation the calibration holds."""
        aligned = str((self.sync or {}).get("quality", {}).get("rotation_source", "") or "")
        ordered = sorted(self._gyros.items(), key=lambda item: item[1].topic != aligned)
        for stream, gyro in ordered:
            if stream in sequence.streams and _gyro_rotation(self._calibration, gyro)[1]:
                return sequence.streams[stream], gyro
        return None

    def psf(self, name: str, index: int) -> Psf | None:
        """PSF grid from the synchronised gyro (:meth:`_psf_gyro`) over the frame's exposure
        (rotation only), through the calibration's lens; with a rolling shutter each grid row
        over its own window."""
        sequence = self.sequence(name)
        sequence.check_index(index)
        chosen = self._psf_gyro(sequence)
        if self.sync is None or chosen is None or "camera_matrix" not in self._calibration:
            return None
        gyro_stream, gyro = chosen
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
                    gyro_stream.t,
                    gyro_stream.columns["rate"],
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
        what = f"computed from the synchronised {gyro.label} ({', '.join(parts)})"
        return Psf(kernels, centers, what, blur)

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
