"""``lbds import``: one loop over a source's samples into an lbds recording.

:func:`import_recording` tells the source's kind (a ``.bag`` file: ROS 1; a folder with
``metadata.yaml`` or a ``.mcap`` file: ROS 2, sqlite3 or MCAP; a folder of sensor folders: ASL;
a video file: a video with its Gyroflow ``.gcsv`` gyro log, or without one a GoPro clip with its
own GPMF telemetry, :mod:`lbds.dataset.importers.gopro_video`), opens it (which picks its streams),
checks every sample (:mod:`lbds.dataset.importers.checks`: refused, or dropped and counted in the
summary's notes and ``lbds.run``'s ``imported_dropped``), streams those kept into
:class:`lbds.dataset.importers.output.ImportWriter` on a temporary file beside ``out`` and
renames it on success. The calibration record is the source's own (a bag's ``CameraInfo``, an
ASL camera's ``sensor.yaml``, a gyro log's rolling-shutter readout) with a calibration file laid
over it (:func:`lbds.schemas.calibration.with_overrides`); the file's camera fields take the
place of the source's where that is unusable (a ``CameraInfo`` with K zero).
"""

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from lbds.dataset.importers.asl import AslSource, asl_root
from lbds.dataset.importers.bags import BagSource, bag_kind
from lbds.dataset.importers.checks import SampleChecks
from lbds.dataset.importers.codecs import ImuSample, Pixels, PoseSample
from lbds.dataset.importers.gopro_video import GoproSource, gpmf_track
from lbds.dataset.importers.output import IMU_TOPIC, ImportWriter, SourceDigests
from lbds.dataset.importers.sources import OrientationSample, Source, TopicChoice
from lbds.dataset.importers.video import VIDEO_SUFFIXES, VideoSource, is_video, video_container
from lbds.schemas.calibration import read_calibration_file, with_overrides
from lbds.schemas.errors import ConfigError, InputError, OutputError
from lbds.schemas.outputs import atomic_output
from lbds.schemas.recording.compression import DEFAULT_COMPRESSION, ChunkCompression

log = logging.getLogger(__name__)

#: ``progress(what, done, total)``
Progress = Callable[[str, int, int], None]
_PROGRESS_EVERY = 200


@dataclass(frozen=True)
class ImportSummary:
    """What one import wrote.

    Attributes:
        path: the recording.
        kind: ``ros1``, ``ros2``, ``asl`` or ``video``.
        topics: role → the source stream it came from.
        counts: output topic → messages written.
        seconds: wall time of the import.
        notes: what a user should know before ``lbds sync`` (a missing rotation, ...).
    """

    path: Path
    kind: str
    topics: dict[str, str]
    counts: dict[str, int]
    seconds: float
    notes: list[str] = field(default_factory=list)


def open_source(path: Path, choice: TopicChoice, gyro_log: Path | None = None) -> Source:
    """The source at ``path``, opened (module docstring).

    Args:
        path: the bag, ASL folder or video.
        choice: the topics the user named.
        gyro_log: a video's ``.gcsv`` (None: the one beside it); for videos only.

    Raises:
        InputError: no such path, or neither a bag, an ASL folder nor a video.
        ConfigError: a topic choice that does not fit the source (its ``parameter`` names the
            :class:`TopicChoice` field, or ``gyro_log``).
    """
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if is_video(path):
        video_container(path)  # before FFmpeg sees it
        named = [name for name, value in (
            ("image", choice.image), ("imu", choice.imu), ("pose", choice.pose),
            ("camera_info", choice.camera_info)) if value is not None]  # fmt: skip
        if named:
            raise ConfigError(
                f"{named[0]}: {path} is a video, which has no topics; topics are for bags and "
                "ASL folders",
                parameter=named[0],
            )
        beside = path.with_suffix(".gcsv")
        if gyro_log is None and not beside.is_file():  # the camera's own telemetry, if any
            if gpmf_track(path) is not None:
                return GoproSource(path)
            raise InputError(
                f"{path}: no gyro data: no GoPro telemetry track (gpmd) in it and no gyro log "
                f"beside it ({beside.name}); give its Gyroflow gyro log",
                remedy="gyro_log",
            )
        return VideoSource(path, gyro_log)
    if gyro_log is not None:
        raise ConfigError(
            f"{gyro_log}: a gyro log goes with a video source, not {path}", parameter="gyro_log"
        )
    if bag_kind(path) is not None:
        return BagSource(path, choice)
    if path.is_dir() and asl_root(path) is not None:
        if choice.camera_info is not None:
            raise ConfigError(
                f"camera_info: {path} is an ASL folder, which has no topics; a camera info topic "
                "is for bags",
                parameter="camera_info",
            )
        return AslSource(path, choice)
    raise InputError(
        f"{path}: neither a ROS 1 bag (.bag), a ROS 2 bag (a folder with metadata.yaml, or an "
        f".mcap file), an ASL folder (cam0/data.csv, …) nor a video ({', '.join(VIDEO_SUFFIXES)})"
    )


def _calibration(
    source: Source, size: tuple[int, int], calibration_file: Path | None
) -> dict[str, Any]:
    """The source's calibration record with the calibration file laid over it; the file's
    camera fields take the place of an unusable one of the source's (else that is refused)."""
    record = dict(source.calibration)
    if "image_size" not in record and size != (0, 0):
        record["image_size"] = [size[0], size[1]]
    problem = source.calibration_problem
    if calibration_file is None:
        if problem is not None:
            raise problem
        return record
    if problem is not None:
        if "camera_matrix" not in read_calibration_file(calibration_file):
            why = str(problem).split("; give ", 1)[0]  # its remedy was given, and falls short
            raise InputError(
                f"{calibration_file}: no camera_matrix to take the place of the source's "
                f"unusable calibration ({why})",
                parameter="calibration_file",
            )
        source.notes.append(
            f"the source's own camera calibration is unusable; {calibration_file.name}'s "
            "camera fields used"
        )
    return with_overrides(record, [calibration_file], source=str(source.topics["image"]))


def _notes(source: Source, record: dict[str, Any]) -> list[str]:
    notes = list(source.notes)
    if "camera_matrix" not in record:
        notes.append(
            "no camera calibration (no CameraInfo, no sensor.yaml intrinsics): give a "
            "calibration file (camera.yaml) to lbds import, sync or export"
        )
    if "imu" in source.topics and "R_camera_imu" not in record:
        notes.append(
            f"no R_camera_imu: the IMU's axes are not tied to the camera's; a sync against "
            f"{IMU_TOPIC.name} needs it (a calibration file given to lbds import, sync or export)"
        )
    return notes


def import_recording(
    source: str | Path,
    *,
    out: str | Path,
    exposure_s: float | None,
    choice: TopicChoice | None = None,
    calibration_file: str | Path | None = None,
    gyro_log: str | Path | None = None,
    compression: ChunkCompression = DEFAULT_COMPRESSION,
    progress: Progress | None = None,
) -> ImportSummary:
    """Import a ROS bag, an ASL folder or a video and its gyro log as an lbds recording (module
    docstring).

    Args:
        source: the ``.bag`` file, ROS 2 bag folder, ASL folder or video file.
        out: the ``.mcap`` to write (written to a temporary file beside it, renamed on success).
        exposure_s: the camera's exposure time in seconds (None: the source's own, which only a
            GoPro clip states, per frame; given, it replaces that).
        choice: the topics (ASL: sensor folders) the user named; the rest (None: all) found
            automatically.
        calibration_file: a calibration record (``lbds calibrate``'s YAML or JSON) laid over
            the source's own.
        gyro_log: a video's Gyroflow ``.gcsv`` (None: the one beside the video, same stem).
        compression: how the recording's chunks are compressed.
        progress: ``progress(what, done, total)``.

    Raises:
        InputError: the source or the calibration file is not there or cannot be read, has no
            image stream, or an image or message lbds cannot convert (the topic is named).
        ConfigError: a topic is ambiguous or not there, the exposure is missing or not positive,
            ``out`` is not a ``.mcap`` file.
        OutputError: ``out`` is the source, a file of it or inside its folder, or cannot be
            written.
    """
    began = time.perf_counter()
    path, target = Path(source), Path(out)
    if target.suffix != ".mcap":
        raise ConfigError(f"{target}: the recording must be a .mcap file", parameter="out")
    choice = choice or TopicChoice()
    overrides = None if calibration_file is None else Path(calibration_file)
    if overrides is not None and not overrides.is_file():
        raise InputError(f"{overrides}: no such file", parameter="calibration_file")
    gyro = None if gyro_log is None else Path(gyro_log)
    with open_source(path, choice, gyro) as opened:
        stated = opened.exposure_s if isinstance(opened, GoproSource) else None  # GoPro SHUT
        per_frame = exposure_s is None and stated is not None
        if stated is not None and exposure_s is not None:
            opened.notes.append(
                f"the exposure given ({exposure_s} s) replaces the camera's own per-frame "
                f"exposures (SHUT, median {stated:.6f} s)"
            )
        exposure_s = stated if exposure_s is None else exposure_s
        if exposure_s is None:
            raise ConfigError(
                f"{path}: the source does not state the camera's exposure; give it",
                remedy="exposure_s",
            )
        if not 0.0 < exposure_s < 10.0:
            raise ConfigError(
                f"exposure_s={exposure_s}: give the exposure time in seconds (> 0)",
                parameter="exposure_s",
            )
        log_path = opened.log_path if isinstance(opened, VideoSource) else None
        new = not target.exists()  # an existing file in the folder is an input: refused below
        if new and path.is_dir() and target.resolve().is_relative_to(path.resolve()):
            raise OutputError(
                f"{target}: inside the source folder {path}, whose files it would join (and its "
                "sha256); write the recording outside it",
                parameter="out",
            )
        step = f"importing {path.name}"
        with atomic_output(target, inputs=[path, overrides, log_path]) as temporary:
            writer = ImportWriter(
                temporary,
                exposure_s,
                frame_rate_hz=opened.frame_rate_hz,
                body=opened.body,
                compression=compression,
            )
            digests = SourceDigests([path] if log_path is None else [path, log_path])
            checks = SampleChecks(str(path))
            try:
                for done, event in enumerate(opened.events(), start=1):
                    if progress is not None and done % _PROGRESS_EVERY == 0:
                        progress(step, done, opened.total)
                    if not checks.keep(event):
                        continue
                    sample = event.sample
                    if isinstance(sample, Pixels):
                        own = event.exposure_s if per_frame else None
                        writer.image(sample, log_time_ns=event.log_time_ns,
                                     stamp_ns=event.stamp_ns, topic=event.topic,
                                     exposure_s=own)  # fmt: skip
                    elif isinstance(sample, ImuSample):
                        writer.imu(sample, log_time_ns=event.log_time_ns, topic=event.topic)
                    elif isinstance(sample, PoseSample):
                        writer.pose(sample, log_time_ns=event.log_time_ns, topic=event.topic)
                    elif isinstance(sample, OrientationSample):
                        writer.orientation(sample, log_time_ns=event.log_time_ns, topic=event.topic)
                checks.finish()
                frames = writer.streams.get("camera")
                if frames is None or frames.count == 0:
                    raise InputError(f"{path}: {opened.topics['image']} holds no frames")
                record = _calibration(opened, writer.size, overrides)
                checksums = digests.result()
                companions: dict[str, Any] = {"imported_dropped": checks.dropped()}
                if isinstance(opened, GoproSource):  # its telemetry and stabilisation
                    companions |= opened.run_fields
                if log_path is not None:  # the gyro log is the other half of the source
                    companions |= {
                        "imported_gyro_log": str(log_path.resolve()),
                        "imported_gyro_log_sha256": checksums[log_path],
                    }
                counts = writer.finish(
                    source=path, kind=opened.kind, time_origin_ns=opened.time_origin_ns,
                    calibration=record, checksum=checksums[path], topics=opened.topics,
                    companions=companions,
                )  # fmt: skip
            except BaseException:
                digests.cancel()
                writer.abort()
                raise
        if progress is not None:
            progress(step, opened.total, opened.total)
    notes = checks.notes() + _notes(opened, record)
    for note in notes:  # the summary carries them to the user
        log.info("%s: %s", target, note)
    return ImportSummary(
        target, opened.kind, dict(opened.topics), counts, time.perf_counter() - began, notes
    )
