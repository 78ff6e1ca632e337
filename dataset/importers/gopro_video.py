"""A GoPro clip with its own telemetry (GPMF ``gpmd`` track) as an import source.

Chosen for a video when no Gyroflow ``.gcsv`` is given or lies beside it and the file has a
``gpmd`` track (:func:`gpmf_track`). Frames are decoded by OpenCV's FFmpeg backend as for any video
(:mod:`lbds.dataset.importers.video`: ``mono8`` or ``rgb8``); frame ``k``'s time is the
container's presentation time of the ``k``-th frame in display order (the video track's
``stts``, ``ctts`` and edit list: :mod:`lbds.dataset.importers.mp4`). The telemetry
(:mod:`lbds.dataset.importers.gopro`) gives:

* ``/imu/data`` samples from ``GYRO`` (with ``ACCL`` on the same samples), in the camera's axes
  (x right, y down, z forward) from ``ORIN``, so the calibration's ``R_camera_imu`` is identity;
* each frame's exposure from ``SHUT`` (frame ``k``: sample ``k``; a frame past the last ``SHUT``
  gets their median, with a note);
* each frame's ``CORI`` and ``IORI`` as orientation records, stamped as the frame;
* the run record's ``imported_telemetry`` (the device, the gyro's rate, the line's residual, the
  axes) and ``in_camera_stabilisation`` (``IORI`` beyond
  :data:`lbds.dataset.importers.gopro.STABILISED_DEG`), with ``in_camera_stabilisation_deg``
  (the largest ``IORI`` rotation); a clip without ``IORI`` counts as stabilised when the
  camera's settings say so (``EISE`` ``Y``);
* the camera's global settings (the movie's ``udta/GPMF``: model, firmware, ``EISE``/``EISA``,
  ``HCTL``, ``SROT``, ``ZFOV``, ``VFOV``) in ``imported_telemetry.camera_settings``, and for a
  clip not stabilised in the camera ``line_delay_s`` = ``SROT`` (the sensor's read-out time, which
  Gyroflow takes as the frame's) ÷ the frame height.

Time: one clock, the video's, with the movie's creation time (``mvhd``, UNIX seconds: the
camera's clock, often its local time) as ``base``: every stamp is ``base`` + its time on the
video's clock, and the run's ``time_origin_ns`` is ``base``. Without a creation time ``base`` is
0 and the gyro samples before the first frame are left out (counted in a note).
"""

import heapq
import logging
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any, Literal, Self

import cv2
import numpy as np
from numpy.typing import NDArray

from lbds.dataset.importers.codecs import ImuSample
from lbds.dataset.importers.gopro import STABILISED_DEG, Telemetry, settings, telemetry
from lbds.dataset.importers.gpmf import payload_streams
from lbds.dataset.importers.mp4 import Movie, Track, read_movie, read_samples
from lbds.dataset.importers.output import DEFAULT_BODY
from lbds.dataset.importers.sources import Event, OrientationSample
from lbds.dataset.importers.video import frame_pixels, is_grey, open_capture
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

#: Suffixes of the containers a ``gpmd`` track is looked for in (MP4 / QuickTime).
MP4_SUFFIXES = (".mp4", ".mov", ".m4v")


def gpmf_track(path: Path) -> tuple[Movie, Track] | None:
    """The movie and its GPMF telemetry track (handler ``meta``, sample entry ``gpmd``), None
    when ``path`` is not an MP4 / QuickTime file or has no such track."""
    if path.suffix.lower() not in MP4_SUFFIXES:
        return None
    try:
        movie = read_movie(path)
    except InputError as err:
        log.debug("%s: not read as an MP4 (%s)", path, err)
        return None
    track = movie.track(handler="meta", sample_format="gpmd")
    return None if track is None or len(track.sizes) == 0 else (movie, track)


def read_telemetry(path: Path, track: Track) -> Telemetry:
    """The telemetry of ``path``'s ``gpmd`` ``track``.

    Raises:
        InputError: a payload that is not GPMF, or telemetry without a usable gyro (the file
            and the payload are named).
    """
    payloads = []
    for number, payload in enumerate(read_samples(path, track), start=1):
        try:
            payloads.append(payload_streams(payload))
        except InputError as err:
            raise InputError(f"{path}: telemetry payload {number}: {err}") from err
    times_us = track.presentation_times * 1e6 / track.timescale
    span_us = float(np.sum(track.durations)) * 1e6 / track.timescale
    try:
        return telemetry(payloads, times_us, span_us)
    except InputError as err:
        raise InputError(f"{path}: {err}") from err


class GoproSource:
    """An opened GoPro clip (module docstring); see
    :class:`lbds.dataset.importers.sources.Source`.

    Args:
        path: the clip.

    Raises:
        InputError: no video track or ``gpmd`` track, telemetry that is not GPMF or has no gyro,
            a clip OpenCV cannot open.
    """

    kind = "video"

    def __init__(self, path: Path) -> None:
        self.path = path
        found = gpmf_track(path)
        if found is None:
            raise InputError(f"{path}: no GoPro telemetry track (gpmd) in it")
        movie, track = found
        video = movie.track(handler="vide")
        if video is None or len(video.sizes) == 0:
            raise InputError(f"{path}: no video track")
        self.frame_ns = video.presentation_ns()
        self.telemetry = read_telemetry(path, track)
        self._capture = open_capture(path)
        durations = video.durations[video.durations > 0]
        self.frame_rate_hz = (
            float(video.timescale / np.median(durations)) if len(durations) else 0.0
        )
        self.base_ns = 0 if movie.creation_unix_s is None else movie.creation_unix_s * 10**9
        self.time_origin_ns = self.base_ns
        self.topics = {"image": path.name, "imu": f"{path.name} GPMF GYRO"}
        self.body = DEFAULT_BODY
        t = self.telemetry
        self.calibration: dict[str, Any] = {}
        self.calibration_problem: InputError | None = None
        if t.axes is not None:  # the samples are given in the camera's axes
            self.calibration["R_camera_imu"] = np.eye(3).tolist()
        self.notes: list[str] = list(t.notes)
        self.settings: dict[str, str | float] = {}
        if "GPMF" in movie.user_data:
            try:
                self.settings = settings(movie.user_data["GPMF"])
            except InputError as err:
                self.notes.append(f"the movie's global settings (udta GPMF) left out: {err}")
        self.stabilised = t.stabilised if len(t.iori_wxyz) else self.settings.get("EISE") == "Y"
        self._line_delay(int(self._capture.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        shutter = t.shutter_s
        known = shutter[np.isfinite(shutter)]
        self.exposure_s: float | None = float(np.median(known)) if len(known) else None
        frames = len(self.frame_ns)
        self.total = frames + len(t.gyro_ns) + len(t.cori_wxyz[:frames]) + len(t.iori_wxyz[:frames])
        self.run_fields: dict[str, Any] = self._run_fields()
        log.info("%s: %d frames, %d gyro samples at %.3f Hz (GPMF)", path, frames,
                 len(t.gyro_ns), t.gyro_line.rate_hz)  # fmt: skip

    def _line_delay(self, height: int) -> None:
        readout_ms = self.settings.get("SROT")
        if not isinstance(readout_ms, float) or readout_ms <= 0 or height <= 0:
            return
        if self.stabilised:
            self.notes.append(
                f"the camera's sensor read-out time (SROT {readout_ms:.2f} ms) does not give "
                "line_delay_s for a clip stabilised in the camera (its rows are not the "
                "sensor's); left out"
            )
            return
        self.calibration["line_delay_s"] = readout_ms / 1000.0 / height

    def _run_fields(self) -> dict[str, Any]:
        t = self.telemetry
        frames = len(self.frame_ns)
        fields: dict[str, Any] = {
            "imported_telemetry": {
                "format": "GPMF",
                "device": t.device,
                "gyro_samples": len(t.gyro_ns),
                "gyro_rate_hz": round(t.gyro_line.rate_hz, 6),
                "gyro_stamp_residual_max_us": round(t.gyro_line.residual_max_us, 3),
                "gyro_timed_by": "STMP" if t.gyro_line.from_stamps else "MP4 payload times",
                "gyro_scale": t.gyro_scale,
                "orin": t.orin,
                "camera_from_channels": None if t.axes is None else t.axes.tolist(),
                "accelerometer": t.accel_m_s2 is not None,
                "frame_zero_us": round(t.frame_zero_us, 3),
                "first_gyro_ms_from_frame_zero": round(float(t.gyro_ns[0]) / 1e6, 4),
                "shutter_samples": len(t.shutter_s),
                "frames": frames,
                "camera_settings": self.settings,
            },
            "in_camera_stabilisation": self.stabilised,
        }
        if len(t.iori_wxyz):
            fields["in_camera_stabilisation_deg"] = round(t.iori_max_deg, 3)
        known = np.isfinite(t.shutter_s[:frames])
        if len(t.shutter_s) and int(np.sum(known)) < frames:
            self.notes.append(
                f"GPMF SHUT: {int(np.sum(known))} exposures for {frames} frames; the frames "
                "without one have their median"
            )
        if t.stabilised:
            self.notes.append(
                f"the clip is stabilised in the camera (IORI turns the image up to "
                f"{t.iori_max_deg:.1f}° from the body): its frames do not show the gyro's shake"
            )
        elif self.stabilised:
            self.notes.append(
                f"the camera's settings say its stabilisation was on (EISE Y, EISA "
                f"{self.settings.get('EISA', '?')}) and the clip has no IORI to undo it by"
            )
        elif self.settings.get("EISE") == "Y":
            self.notes.append(
                f"the camera's settings say its stabilisation was on (EISE Y), yet IORI stays "
                f"within {STABILISED_DEG}° of identity: taken as not stabilised"
            )
        return fields

    def _frames(self) -> Iterator[tuple[int, Event]]:
        grey: bool | None = None
        shutter = self.telemetry.shutter_s
        for number, relative in enumerate(self.frame_ns):
            ok, frame = self._capture.read()
            if not ok:
                if number < len(self.frame_ns):
                    self.notes.append(
                        f"{self.path.name}: OpenCV decoded {number} of the container's "
                        f"{len(self.frame_ns)} frames"
                    )
                return
            if grey is None:
                grey = is_grey(frame)
            stamp = self.base_ns + int(relative)
            own = float(shutter[number]) if number < len(shutter) else float("nan")
            exposure = own if np.isfinite(own) else self.exposure_s
            yield stamp, Event("image", stamp, stamp, self.path.name,
                               frame_pixels(frame, grey), exposure)  # fmt: skip

    def _orientations(self) -> Iterator[tuple[int, Event]]:
        t = self.telemetry
        frames = len(self.frame_ns)
        streams: tuple[tuple[Literal["camera", "image"], str, NDArray[np.float64]], ...] = (
            ("camera", "CORI", t.cori_wxyz),
            ("image", "IORI", t.iori_wxyz),
        )
        for which, key, records in streams:
            for k, wxyz in enumerate(records[:frames]):
                if not np.all(np.isfinite(wxyz)):  # its payload is not in the file
                    continue
                stamp = self.base_ns + int(self.frame_ns[k])
                w, x, y, z = (float(v) for v in wxyz)
                sample = OrientationSample(stamp, which, (w, x, y, z))
                yield stamp, Event("orientation", stamp, stamp, f"{self.path.name} GPMF {key}",
                                   sample)  # fmt: skip

    def _imu(self) -> Iterator[tuple[int, Event]]:
        t, topic, dropped = self.telemetry, self.topics["imu"], 0
        accel = t.accel_m_s2
        for k, relative in enumerate(t.gyro_ns):
            stamp = self.base_ns + int(relative)
            if stamp < 0:
                dropped += 1
                continue
            w = t.gyro_rad_s[k]
            a = (0.0, 0.0, 0.0) if accel is None else tuple(float(v) for v in accel[k])
            sample = ImuSample(
                stamp_ns=stamp,
                angular_velocity=(float(w[0]), float(w[1]), float(w[2])),
                linear_acceleration=(a[0], a[1], a[2]),
                orientation_xyzw=(0.0, 0.0, 0.0, 0.0),
                has_acceleration=accel is not None,
            )
            yield stamp, Event("imu", stamp, stamp, topic, sample)
        if dropped:
            self.notes.append(
                f"{topic}: {dropped} gyro samples before the first frame left out (negative "
                "times: the movie states no creation time)"
            )

    def events(self) -> Iterator[Event]:
        """The frames, gyro samples and orientation records merged in time order.

        Raises:
            InputError: a frame OpenCV cannot decode.
        """
        merged = heapq.merge(
            self._frames(), self._imu(), self._orientations(), key=lambda item: item[0]
        )
        for _, event in merged:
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
