"""The lbds recording an import writes: the topics and metadata of ``lbds record``.

Whatever the source (a ROS bag, an ASL folder, a video and its gyro log), :class:`ImportWriter`
writes:

* ``/camera/image_raw`` (``sensor_msgs/msg/Image``, MCAP sequence = frame id, numbered 1, 2, …
  in the source's order) and ``/camera/frame_info`` (``lbds_msgs/msg/CameraFrameInfo``) per
  frame: ``device_timestamp`` = the source's stamp in ns (``timestamp_tick_hz`` 10⁹), the
  exposure given to the import, the nominal frame rate where the source states one (else 0);
* :data:`IMU_TOPIC` (``sensor_msgs/msg/Imu``) per IMU sample, its ``header.stamp`` the source's
  own stamp (a sync with ``/imu/data`` as its rotation source reads the stamps there);
* a camera's own per-frame orientation records (a GoPro's ``CORI``, ``IORI``) on
  ``/camera/orientation`` and ``/camera/image_orientation``
  (``geometry_msgs/msg/QuaternionStamped``, stamped as their frame);
* the pose stream as a mocap rigid body: ``/mocap/frame`` (``lbds_msgs/msg/NatNetFrame``, its
  stamps the source's in ns, ``hires_clock_hz`` 10⁹) and ``/mocap/<body>/pose``;
* metadata ``lbds.run`` (``source: imported``, the source's path, kind and sha256,
  ``time_origin_ns``), ``lbds.rig`` (the devices as topics of the source) and
  ``lbds.calibration``.

Times (docs/architecture.md, "Time"): MCAP ``log_time`` is the source's receive time (a bag's
record time), ``publish_time`` the source's stamp (device time).
"""

import hashlib
import logging
import queue
import threading
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lbds.acquire import messages
from lbds.dataset.importers.codecs import ImuSample, Pixels, PoseSample
from lbds.dataset.importers.sources import OrientationSample
from lbds.schemas import lbds_version, software_versions
from lbds.schemas.calibration import check_calibration
from lbds.schemas.errors import InputError
from lbds.schemas.recording.compression import DEFAULT_COMPRESSION, ChunkCompression
from lbds.schemas.recording.writer import RecordingWriter, header
from lbds.schemas.topics import (
    CAMERA_IMAGE,
    CAMERA_INFO,
    CAMERA_ORIENTATION,
    IMAGE_ORIENTATION,
    META_CALIBRATION,
    META_RIG,
    META_RUN,
    MOCAP_FRAME,
    Topic,
    mocap_pose,
)

log = logging.getLogger(__name__)

#: The topic of an imported IMU.
IMU_TOPIC = Topic(
    "/imu/data",
    "sensor_msgs/msg/Imu",
    "imported IMU samples; header.stamp is the sample's own stamp (device time)",
)
#: The rigid body an imported pose stream becomes (its topic's body when it names none).
DEFAULT_BODY = "body"
_HASH_BLOCK = 1 << 20
#: Messages waiting for the writer thread (bounds memory: a few frames).
_QUEUE_DEPTH = 8


def sha256_of_source(path: Path, *, stop: threading.Event | None = None) -> str:
    """sha256 hex of a file, or of a folder's files (sorted by relative path, each path's UTF-8
    bytes then its contents), read 1 MiB at a time (given up, returning "", once ``stop`` is
    set)."""
    digest = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for file in files:
        if file != path:
            digest.update(file.relative_to(path).as_posix().encode())
        with file.open("rb") as f:
            while block := f.read(_HASH_BLOCK):
                if stop is not None and stop.is_set():
                    return ""
                digest.update(block)
    return digest.hexdigest()


class SourceDigests:
    """The sha256 of each of a source's files, hashed on a thread while the import runs (reading
    and hashing release the GIL, so on a second core this costs the import no time).

    Args:
        paths: the files or folders to hash.
    """

    def __init__(self, paths: list[Path]) -> None:
        self._stop = threading.Event()
        self._digests: dict[Path, str] = {}
        self._failure: OSError | None = None
        self._thread = threading.Thread(
            target=self._run, args=(paths,), name="lbds-import-sha256", daemon=True
        )
        self._thread.start()

    def _run(self, paths: list[Path]) -> None:
        try:
            for path in paths:
                self._digests[path] = sha256_of_source(path, stop=self._stop)
        except OSError as err:
            self._failure = err

    def result(self) -> dict[Path, str]:
        """Every path's sha256 hex (waits for the thread).

        Raises:
            InputError: a file could not be read.
        """
        self._thread.join()
        if self._failure is not None:
            name = self._failure.filename or "the source"
            raise InputError(f"{name}: cannot read it ({self._failure.strerror})") from (
                self._failure
            )
        return dict(self._digests)

    def cancel(self) -> None:
        """Stop hashing (after a failed import) and wait for the thread."""
        self._stop.set()
        self._thread.join()


@dataclass
class StreamInfo:
    """What the import learnt of one stream: its source topic, count and stamp range (ns)."""

    topic: str
    count: int = 0
    first_ns: int = 0
    last_ns: int = 0

    def add(self, stamp: int) -> None:
        if self.count == 0:
            self.first_ns = stamp
        self.last_ns = stamp
        self.count += 1

    @property
    def rate_hz(self) -> float:
        """Mean rate from the stamps (0 with fewer than two)."""
        span = self.last_ns - self.first_ns
        return (self.count - 1) * 1e9 / span if self.count > 1 and span > 0 else 0.0


@dataclass
class ImportWriter:
    """Writes one imported recording (module docstring); :meth:`finish` adds the metadata.

    Messages are encoded, compressed and written on a thread of their own, in the order they
    were given (the zstd compression of the chunks releases the GIL, so it runs while the source
    is read); a failure there is raised by the next call.

    Args:
        path: the ``.mcap`` to write (a temporary file: :func:`lbds.schemas.outputs.atomic_output`).
        exposure_s: the camera's exposure time, stored in every frame info.
        frame_rate_hz: the camera's nominal frame rate, 0 when the source states none.
        body: the mocap rigid body's name.
        compression: how the chunks are compressed (the recorder's choice too).
    """

    path: Path
    exposure_s: float
    frame_rate_hz: float = 0.0
    body: str = DEFAULT_BODY
    compression: ChunkCompression = DEFAULT_COMPRESSION
    streams: dict[str, StreamInfo] = field(default_factory=dict)
    pixel_format: str = ""
    size: tuple[int, int] = (0, 0)
    _writer: RecordingWriter | None = None
    _queue: "queue.Queue[tuple[Topic, dict[str, Any], int, int, int] | None]" = field(
        default_factory=lambda: queue.Queue(maxsize=_QUEUE_DEPTH)
    )
    _failure: BaseException | None = None
    _thread: threading.Thread | None = None

    def __post_init__(self) -> None:
        self._writer = RecordingWriter(self.path, compression=self.compression)
        self._thread = threading.Thread(target=self._drain, name="lbds-import-writer", daemon=True)
        self._thread.start()

    def _drain(self) -> None:
        while (item := self._queue.get()) is not None:
            if self._failure is not None:
                continue  # keep taking messages so that the caller never blocks
            topic, message, log_time_ns, publish_time_ns, sequence = item
            try:
                self.writer.write(
                    topic, message, log_time_ns=log_time_ns, publish_time_ns=publish_time_ns,
                    sequence=sequence,
                )  # fmt: skip
            except BaseException as err:  # raised in the caller's thread by _send or drain
                self._failure = err

    def _send(
        self, topic: Topic, message: dict[str, Any], *, log_time_ns: int, publish_time_ns: int,
        sequence: int,
    ) -> None:  # fmt: skip
        if self._failure is not None:
            raise self._failure
        self._queue.put((topic, message, log_time_ns, publish_time_ns, sequence))

    def drain(self) -> None:
        """Wait until every message given so far is written; the writer thread ends.

        Raises:
            the writer thread's error (OutputError: disk full, ...).
        """
        if self._thread is not None and self._thread.is_alive():
            self._queue.put(None)
            self._thread.join()
        if self._failure is not None:
            raise self._failure

    @property
    def writer(self) -> RecordingWriter:
        assert self._writer is not None
        return self._writer

    def _stream(self, role: str, topic: str, stamp: int) -> int:
        info = self.streams.setdefault(role, StreamInfo(topic))
        info.add(stamp)
        return info.count

    def image(
        self, pixels: Pixels, *, log_time_ns: int, stamp_ns: int, topic: str,
        exposure_s: float | None = None,
    ) -> None:  # fmt: skip
        """One camera frame: its image and its frame info, frame id 1, 2, …; its exposure is
        ``exposure_s`` where the source states the frame's own (a GoPro's ``SHUT``), else the
        import's."""
        frame_id = self._stream("camera", topic, stamp_ns)
        self.pixel_format = self.pixel_format or pixels.encoding
        self.size = (pixels.width, pixels.height)
        image = messages.image(
            host_ns=log_time_ns, width=pixels.width, height=pixels.height,
            encoding=pixels.encoding, data=pixels.data, frame_id="camera_optical",
        )  # fmt: skip
        image["step"] = len(pixels.data) // max(pixels.height, 1)  # rgba8: 4 bytes a pixel
        self._send(
            CAMERA_IMAGE, image, log_time_ns=log_time_ns, publish_time_ns=stamp_ns,
            sequence=frame_id,
        )  # fmt: skip
        self._send(
            CAMERA_INFO,
            messages.camera_frame_info(
                host_ns=log_time_ns, frame_id=frame_id, device_timestamp=stamp_ns,
                timestamp_tick_hz=1_000_000_000,
                exposure_s=self.exposure_s if exposure_s is None else exposure_s, gain_db=0.0,
                frame_rate_hz=self.frame_rate_hz, trigger_mode="free_run",
                pixel_format=pixels.encoding,
            ),
            log_time_ns=log_time_ns, publish_time_ns=stamp_ns, sequence=frame_id,
        )  # fmt: skip

    def imu(self, sample: ImuSample, *, log_time_ns: int, topic: str) -> None:
        """One IMU sample on :data:`IMU_TOPIC`."""
        count = self._stream("imu", topic, sample.stamp_ns)
        w, a = sample.angular_velocity, sample.linear_acceleration
        message = {
            "header": header(sample.stamp_ns, "imu"),
            "orientation": messages.quaternion(sample.orientation_xyzw),
            "orientation_covariance": [-1.0] + [0.0] * 8,  # ROS: -1 = no orientation estimate
            "angular_velocity": messages.point(w),
            "angular_velocity_covariance": [0.0] * 9,
            "linear_acceleration": messages.point(a),
            # ROS: -1 = no such estimate (a gyro-only source)
            "linear_acceleration_covariance": [0.0 if sample.has_acceleration else -1.0]
            + [0.0] * 8,
        }
        self._send(
            IMU_TOPIC, message, log_time_ns=log_time_ns, publish_time_ns=sample.stamp_ns,
            sequence=count,
        )  # fmt: skip

    def orientation(self, sample: OrientationSample, *, log_time_ns: int, topic: str) -> None:
        """One frame's orientation record on :data:`~lbds.schemas.topics.CAMERA_ORIENTATION`
        (``camera``) or :data:`~lbds.schemas.topics.IMAGE_ORIENTATION` (``image``)."""
        out = CAMERA_ORIENTATION if sample.which == "camera" else IMAGE_ORIENTATION
        count = self._stream(f"{sample.which} orientation", topic, sample.stamp_ns)
        w, x, y, z = sample.wxyz
        message = {
            "header": header(sample.stamp_ns, "camera_body"),
            "quaternion": messages.quaternion((x, y, z, w)),
        }
        self._send(
            out, message, log_time_ns=log_time_ns, publish_time_ns=sample.stamp_ns,
            sequence=count,
        )  # fmt: skip

    def pose(self, sample: PoseSample, *, log_time_ns: int, topic: str) -> None:
        """One pose as a mocap frame of one rigid body, and its ``PoseStamped`` copy."""
        number = self._stream("mocap", topic, sample.stamp_ns)
        body = messages.natnet_rigid_body(
            body_id=1, name=self.body, position=sample.position,
            orientation_xyzw=sample.orientation_xyzw, mean_error=0.0, tracking_valid=True,
        )  # fmt: skip
        frame = messages.natnet_frame(
            host_ns=log_time_ns, natnet_version="", frame_number=number,
            timestamp_s=sample.stamp_ns / 1e9, stamp_camera_mid_exposure=sample.stamp_ns,
            stamp_data_received=sample.stamp_ns, stamp_transmit=sample.stamp_ns,
            hires_clock_hz=1_000_000_000, rigid_bodies=[body], labeled_markers=[],
        )  # fmt: skip
        self._send(
            MOCAP_FRAME, frame, log_time_ns=log_time_ns, publish_time_ns=sample.stamp_ns,
            sequence=number,
        )  # fmt: skip
        pose = messages.pose_stamped(
            host_ns=log_time_ns, position=sample.position, orientation_xyzw=sample.orientation_xyzw
        )
        self._send(
            mocap_pose(self.body), pose, log_time_ns=log_time_ns,
            publish_time_ns=sample.stamp_ns, sequence=number,
        )  # fmt: skip

    def rig(self, kind: str) -> dict[str, Any]:
        """The ``lbds.rig`` record: each stream as a device of backend ``imported``."""
        devices: dict[str, Any] = {}
        camera = self.streams.get("camera")
        if camera is not None:
            devices["camera"] = {
                "backend": "imported", "model": f"imported {kind} stream {camera.topic}",
                "width": self.size[0], "height": self.size[1], "pixel_format": self.pixel_format,
                "exposure_s": self.exposure_s, "gain_db": 0.0,
                "nominal_frame_rate_hz": self.frame_rate_hz, "trigger_mode": "free_run",
                "timestamp_tick_hz": 1_000_000_000,
            }  # fmt: skip
        imu = self.streams.get("imu")
        if imu is not None:
            devices["imu_data"] = {
                "backend": "imported", "model": f"imported {kind} stream {imu.topic}",
                "topic": IMU_TOPIC.name, "rate_hz": round(imu.rate_hz, 3),
            }  # fmt: skip
        mocap = self.streams.get("mocap")
        if mocap is not None:
            devices["mocap"] = {
                "backend": "imported", "model": f"imported {kind} stream {mocap.topic}",
                "rate_hz": round(mocap.rate_hz, 3), "hires_clock_hz": 1_000_000_000,
                "rigid_bodies": [{"id": 1, "name": self.body}],
            }  # fmt: skip
        return {"devices": devices}

    def finish(
        self,
        *,
        source: Path,
        kind: str,
        time_origin_ns: int,
        calibration: dict[str, Any],
        checksum: str,
        topics: dict[str, str],
        companions: dict[str, Any] | None = None,
    ) -> dict[str, int]:
        """Write the metadata records and close the file; returns the message counts per topic.

        Args:
            source: the imported file or folder.
            kind: ``ros1``, ``ros2``, ``asl`` or ``video``.
            time_origin_ns: host ns of the run's time 0 (the source's first receive time).
            calibration: the calibration record (checked here).
            checksum: sha256 of the source (:func:`sha256_of_source`).
            topics: role → the source topic (or file) each stream came from.
            companions: more ``lbds.run`` fields naming the source's other files (a video's
                ``imported_gyro_log`` and its ``imported_gyro_log_sha256``).
        """
        record = check_calibration(calibration, source=str(source))
        self.drain()
        self.writer.add_metadata(
            META_RUN,
            {
                "source": "imported",
                "imported_from": str(source.resolve()),
                "imported_kind": kind,
                "imported_sha256": checksum,
                "imported_topics": topics,
                **(companions or {}),
                "scene": "unknown",
                "time_origin_ns": int(time_origin_ns),
                "lbds_version": lbds_version(),
                "software": software_versions(),
                "chunk_compression": str(self.compression),
            },
        )
        self.writer.add_metadata(META_RIG, self.rig(kind))
        self.writer.add_metadata(META_CALIBRATION, record)
        self.writer.close()
        return dict(self.writer.message_counts)

    def abort(self) -> None:
        """Close the file after a failure (the caller removes it)."""
        try:
            self.drain()
        except BaseException as err:  # the error that ended the import is the one to report
            log.debug("%s: the writer thread failed too (%s)", self.path, err)
        try:
            self.writer.close()
        except OSError as err:  # the error that ended the import is the one to report
            log.debug("%s: not closed cleanly (%s)", self.path, err)
