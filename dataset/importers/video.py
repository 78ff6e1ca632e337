"""A video file and its Gyroflow ``.gcsv`` gyro log as an import source.

The gyro log is the one given or, without it, the file beside the video with the same stem and
the suffix ``.gcsv`` (``clip.mp4`` → ``clip.gcsv``: Gyroflow's own sidecar rule).

Frames are decoded by OpenCV's FFmpeg backend one at a time; each frame's time is the
container's presentation time of that frame (``cv2.CAP_PROP_POS_MSEC`` after reading it, from the
stream's start: the first frame at 0). A video whose first frame is grey becomes ``mono8``
frames (``cv2.COLOR_BGR2GRAY``), any other ``rgb8``: grey when the frame's colour differences
(R − G, B − G) are the same all over it (standard deviation ≤ 1.5 levels), as a grey source comes
back from a lossy codec (with a constant tint: 3 levels from OpenCV's own MPEG-4 writer). The
log's rows become ``/imu/data`` samples (:mod:`lbds.dataset.importers.gcsv`).

Time: one clock. The log's ``t × tscale`` is taken to be on the video's clock with the same
origin (t = 0 at the video's first frame): the format has no field that says otherwise, and
``lbds sync`` finds what remains only within its ±0.5 s search. Every sample's device and receive
time is ``base + its time``, where ``base`` is the log's ``timestamp`` (UNIX seconds when logging
began) when it has one, else 0; the run's ``time_origin_ns`` is ``base``. Without a
``timestamp``, gyro rows before the first frame (negative times) are left out and counted in a
note. The log's ``frame_readout_time`` (top to bottom) gives the calibration's ``line_delay_s``
(÷ the frame height); another readout direction is not modelled and gets a note.
"""

import dataclasses
import heapq
import logging
import os
from collections.abc import Iterator
from itertools import islice
from pathlib import Path
from types import TracebackType
from typing import Any, Self

import cv2
import numpy as np

from lbds.dataset.importers.checks import check_stamp
from lbds.dataset.importers.codecs import Pixels
from lbds.dataset.importers.gcsv import MAX_HEADER_LINES, GcsvHeader, gcsv_sample, parse_header
from lbds.dataset.importers.output import DEFAULT_BODY
from lbds.dataset.importers.sources import Event
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

#: File suffixes read as videos (any container OpenCV's FFmpeg opens would do; these are named).
VIDEO_SUFFIXES = (".mp4", ".mov", ".m4v", ".mkv", ".avi", ".webm", ".mts", ".mxf")
#: The largest standard deviation (grey levels) of a grey frame's R − G and B − G.
GREY_TOLERANCE = 1.5


def is_video(path: Path) -> bool:
    """Whether ``path`` is a file with one of :data:`VIDEO_SUFFIXES` (any case)."""
    return path.is_file() and path.suffix.lower() in VIDEO_SUFFIXES


def video_container(path: Path) -> str:
    """The container of a video file by its first bytes (before FFmpeg sees it: on a file that
    is not a video FFmpeg and OpenCV print their own warnings).

    Raises:
        InputError: it cannot be read, or its first bytes are no container of
            :data:`VIDEO_SUFFIXES`'s (MP4 / QuickTime, Matroska / WebM, AVI, MPEG-TS, MXF).
    """
    try:
        with path.open("rb") as f:
            head = f.read(200)
    except OSError as err:
        raise InputError(f"{path}: cannot read it ({err.strerror})") from err
    if head[4:8] in (b"ftyp", b"moov", b"mdat", b"free", b"skip", b"wide", b"pnot", b"uuid"):
        return "MP4 / QuickTime"
    if head[:4] == b"\x1a\x45\xdf\xa3":
        return "Matroska / WebM"
    if head[:4] == b"RIFF" and head[8:12] == b"AVI ":
        return "AVI"
    if head[0:1] == head[188:189] == b"\x47" or head[4:5] == head[196:197] == b"\x47":
        return "MPEG-TS"  # sync bytes of two 188-byte packets, or of two 192-byte ones (.mts)
    if head[:4] == b"\x06\x0e\x2b\x34":
        return "MXF"
    raise InputError(
        f"{path}: not a video: its first bytes are no MP4 / QuickTime, Matroska / WebM, AVI, "
        "MPEG-TS or MXF container"
    )


def open_capture(path: Path) -> cv2.VideoCapture:
    """OpenCV's FFmpeg capture of ``path``, opened without FFmpeg's and OpenCV's own log lines
    (a failure is the caller's to say, in one line).

    Raises:
        InputError: OpenCV cannot open it.
    """
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # AV_LOG_QUIET; read on opening
    level = cv2.utils.logging.getLogLevel()
    cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        capture = cv2.VideoCapture(str(path), cv2.CAP_FFMPEG)
    finally:
        cv2.utils.logging.setLogLevel(level)
    if not capture.isOpened():
        capture.release()
        raise InputError(f"{path}: OpenCV (FFmpeg) cannot open it as a video")
    return capture


def gyro_log_of(video: Path, given: Path | None) -> Path:
    """The gyro log: ``given``, else the ``.gcsv`` beside ``video`` with its stem.

    Raises:
        InputError: there is none (``given``: its ``parameter`` is ``gyro_log``; none beside the
            video: its ``remedy``).
    """
    log_path = given if given is not None else video.with_suffix(".gcsv")
    if not log_path.is_file():
        if given is not None:
            raise InputError(f"{given}: no such file", parameter="gyro_log")
        raise InputError(
            f"{video}: no gyro log beside it ({log_path.name}); give its gyro log",
            remedy="gyro_log",
        )
    return log_path


def read_gcsv_header(path: Path) -> GcsvHeader:
    """The header of the ``.gcsv`` at ``path``.

    Raises:
        InputError: it cannot be read, or its header is not Gyroflow's (the file is named).
    """
    try:
        with path.open(encoding="utf-8", errors="replace") as f:
            lines = [line.rstrip("\r\n") for line in islice(f, MAX_HEADER_LINES)]
    except OSError as err:
        raise InputError(f"{path}: cannot read the gyro log ({err.strerror})") from err
    try:
        return parse_header(lines)
    except InputError as err:
        raise InputError(f"{path}: {err}") from err


def _data_lines(path: Path, header: GcsvHeader) -> Iterator[tuple[int, list[str]]]:
    """(line number, cells) of every non-empty data line."""
    with path.open(encoding="utf-8", errors="replace") as f:
        for number, line in enumerate(f, start=1):
            if number > header.lines and line.strip():
                yield number, [cell.strip() for cell in line.split(",")]


def frame_pixels(frame: np.ndarray, grey: bool) -> Pixels:
    """OpenCV's (H, W, 3) BGR frame as ``mono8`` (``grey``) or ``rgb8`` pixels."""
    height, width = frame.shape[:2]
    if frame.ndim == 2:
        return Pixels("mono8", width, height, np.ascontiguousarray(frame).tobytes())
    if grey:
        return Pixels("mono8", width, height, cv2.cvtColor(frame, cv2.COLOR_BGR2GRAY).tobytes())
    return Pixels("rgb8", width, height, cv2.cvtColor(frame, cv2.COLOR_BGR2RGB).tobytes())


def is_grey(frame: np.ndarray) -> bool:
    """Whether a (H, W, 3) BGR frame's colour differences vary by at most
    :data:`GREY_TOLERANCE` (module docstring)."""
    if frame.ndim == 2:
        return True
    b, g, r = (frame[..., k].astype(np.int16) for k in range(3))
    return max(float(np.std(r - g)), float(np.std(b - g))) <= GREY_TOLERANCE


class VideoSource:
    """An opened video and gyro log (module docstring); see
    :class:`lbds.dataset.importers.sources.Source`.

    Args:
        path: the video file.
        gyro_log: the ``.gcsv`` (None: the one beside the video).

    Raises:
        InputError: no gyro log, a log whose header is not Gyroflow's, a video OpenCV cannot
            open.
    """

    kind = "video"

    def __init__(self, path: Path, gyro_log: Path | None) -> None:
        self.path = path
        self.log_path = gyro_log_of(path, gyro_log)
        self.header = read_gcsv_header(self.log_path)
        self._capture = open_capture(path)
        fps = float(self._capture.get(cv2.CAP_PROP_FPS))
        self.frame_rate_hz = fps if np.isfinite(fps) and fps > 0 else 0.0
        frames = max(int(self._capture.get(cv2.CAP_PROP_FRAME_COUNT)), 0)
        rows = sum(1 for _ in _data_lines(self.log_path, self.header))
        self.total = frames + rows
        self.topics = {"image": path.name, "imu": self.log_path.name}
        self.calibration: dict[str, Any] = {}
        self.calibration_problem: InputError | None = None
        self.notes: list[str] = []
        self.body = DEFAULT_BODY
        unix = self.header.unix_start_ns
        self.base_ns = unix if unix is not None else 0
        self.time_origin_ns = self.base_ns
        log.info("%s: %d frames (container), %d gyro rows in %s", path, frames, rows,
                 self.log_path)  # fmt: skip

    def _frames(self) -> Iterator[tuple[int, Event]]:
        grey: bool | None = None
        previous = -1
        number = 0
        while True:
            ok, frame = self._capture.read()
            if not ok:
                return
            number += 1
            milliseconds = float(self._capture.get(cv2.CAP_PROP_POS_MSEC))
            stamp = self.base_ns + round(milliseconds * 1e6)
            if stamp <= previous:
                raise InputError(
                    f"{self.path}: frame {number}'s time {milliseconds:.3f} ms is not after the "
                    "previous frame's (the container gives no usable frame times)"
                )
            previous = stamp
            if grey is None:
                grey = is_grey(frame)
                self._readout(frame.shape[0])
            yield stamp, Event("image", stamp, stamp, self.path.name, frame_pixels(frame, grey))

    def _readout(self, height: int) -> None:
        readout = self.header.readout_s
        if readout is None or readout <= 0.0:
            return
        if self.header.readout_direction in ("0", "TopToBottom"):
            self.calibration["line_delay_s"] = readout / height
        else:
            self.notes.append(
                f"{self.log_path.name}: frame_readout_direction "
                f"{self.header.readout_direction}: lbds models a top-to-bottom rolling shutter "
                "only; line_delay_s left out"
            )

    def _gyro(self) -> Iterator[tuple[int, Event]]:
        name, previous, dropped = self.log_path.name, None, 0
        for number, cells in _data_lines(self.log_path, self.header):
            try:
                sample = gcsv_sample(cells, self.header)
            except InputError as err:
                raise InputError(f"{self.log_path}: line {number}: {err}") from err
            if previous is not None and sample.stamp_ns < previous:
                raise InputError(
                    f"{self.log_path}: line {number}: t goes back in time "
                    f"({sample.stamp_ns / 1e9:.6f} s after {previous / 1e9:.6f} s)"
                )
            previous = sample.stamp_ns
            stamp = self.base_ns + sample.stamp_ns
            if stamp < 0:
                dropped += 1
                continue
            check_stamp(stamp, f"{self.log_path}: line {number}")
            sample = dataclasses.replace(sample, stamp_ns=stamp)
            yield stamp, Event("imu", stamp, stamp, name, sample)
        if dropped:
            self.notes.append(
                f"{name}: {dropped} gyro rows before the video's first frame left out (negative "
                "times, and the log has no timestamp field)"
            )

    def events(self) -> Iterator[Event]:
        """The frames and gyro samples merged in time order (module docstring).

        Raises:
            InputError: a frame time that does not increase, a malformed or backward row.
        """
        for _, event in heapq.merge(self._frames(), self._gyro(), key=lambda item: item[0]):
            yield event

    def __enter__(self) -> Self:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self._capture.release()
