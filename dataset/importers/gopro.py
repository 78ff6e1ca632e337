"""A GoPro clip's own telemetry: GPMF payloads → gyro, accelerometer and per-frame records (pure).

The input is the clip's ``gpmd`` track, one GPMF payload per MP4 sample
(:func:`lbds.dataset.importers.gpmf.payload_streams` of each); the output, :class:`Telemetry`,
is what an import writes.

Time (docs/architecture.md, "Time": a video's frame times are its container's presentation times
and its telemetry's own stamps). Every stream's payload states ``STMP``, the µs time of its first
sample on the camera's clock, and holds a whole number of samples; each stream's sample ``i``
is at ``a + b · i`` µs, the least-squares line through the points (samples before the payload,
its ``STMP``) of all its payloads (:func:`sample_line`; a clip of one payload: ``b`` from the
MP4 payload's duration). The per-frame streams (``SHUT``, ``CORI``, ``IORI``) hold one sample per
video frame, sample ``k`` belonging to frame ``k``; their line's ``a`` (``SHUT``'s, else
``CORI``'s) is the time of frame 0, whose presentation time is 0, so a gyro sample's time on the
video's clock is its ``STMP`` time minus that ``a``. Without ``STMP`` the MP4 times of the
payloads stand in for it (a note says so).

Axes. ``ORIN`` names, for each stored channel, the camera-body axis it measures (a lower-case
letter: that axis negated; ``XzY``: channels (X, −Z, Y)); ``MTRX`` maps the channels onto the
order ``ORIO`` names, which checks ``ORIN`` (a note where they disagree; ``ORIN`` is used).
GoPro states its body axes in a figure only (gpmf-parser's "IMU Orientation Uses These Axis
Labels"), which lbds has not read: :data:`CAMERA_FROM_BODY` gives them in the camera's axes
(x right, y down, z forward) as the GoPro MAX fixture fixes them: X to the left, Y to the back,
Z up, the one proper rotation that turns its ``ORIN XzY`` into the mapping its README measured
independently (image rotations against the gyro), (−ch0, +ch1, −ch2). The gyro and
accelerometer samples are given in the camera's axes, ``CAMERA_FROM_BODY · ORIN⁻¹``; on the
fixture the accelerometer so mapped points up (−y) at rest, as it must. Another model's ``ORIN``
(HERO5 ``ZXY``, HERO6 ``YxZ`` in GoPro's tables) goes through the same body axes, which no
clip of those models has checked here. A clip without ``ORIN`` keeps
its channels as stored (a note says so, and no ``R_camera_imu`` is claimed).

Stabilisation. ``IORI`` is the image's rotation relative to the body (GoPro's in-camera
stabilisation, HyperSmooth); identity when the camera does not stabilise. A clip whose ``IORI``
turns more than :data:`STABILISED_DEG` from identity is stabilised in the camera: its frames do
not show the body's shake, so a sync of the gyro against them must undo ``IORI`` or refuse.
"""

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from lbds.dataset.importers.gcsv import orientation_axes
from lbds.dataset.importers.gpmf import NESTED, Stream, numbers, parse, text
from lbds.schemas.errors import InputError

log = logging.getLogger(__name__)

#: GoPro's body axes X, Y, Z (columns) in the camera's axes (x right, y down, z forward).
CAMERA_FROM_BODY = np.array([[-1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, -1.0, 0.0]])
#: An ``IORI`` further than this from identity (degrees) marks in-camera stabilisation.
STABILISED_DEG = 0.5
#: The global settings (a GoPro MP4's ``udta/GPMF``) an import keeps: camera model, firmware,
#: electronic stabilisation on (``EISE``) and which (``EISA``), horizon control, sensor read-out
#: time in ms (``SROT``), diagonal field of view in degrees (``ZFOV``) and its style (``VFOV``).
SETTINGS = ("MINF", "FMWR", "EISE", "EISA", "HCTL", "SROT", "ZFOV", "VFOV")
#: The per-frame stream whose line puts frame 0 on the telemetry clock, in order of preference.
FRAME_CLOCK_KEYS = ("SHUT", "CORI", "IORI", "GRAV", "ISOE")


@dataclass(frozen=True)
class Series:
    """One stream's samples over all payloads.

    Attributes:
        key: its FourCC.
        values: (N, k) the samples, divided by ``SCAL``.
        counts: (P,) samples in each payload that holds the stream.
        first_index: (P,) the index of each such payload's first sample in the stream, from 0:
            from ``TSMP`` (samples delivered so far) where every payload states it consistently,
            so that a payload missing from the file leaves a gap; else the counts' running sum.
        stamps_us: (P,) each such payload's ``STMP`` (None when a payload lacks it).
        payloads: (P,) the index of each such payload in the track.
        first: the stream as found in the first payload (its properties).
    """

    key: str
    values: NDArray[np.float64] = field(repr=False)
    counts: NDArray[np.int64] = field(repr=False)
    first_index: NDArray[np.int64] = field(repr=False)
    stamps_us: NDArray[np.float64] | None = field(repr=False)
    payloads: NDArray[np.int64] = field(repr=False)
    first: Stream = field(repr=False)

    @property
    def indices(self) -> NDArray[np.int64]:
        """(N,) each sample's index in the stream (:attr:`first_index` + its place in its
        payload)."""
        parts = [
            start + np.arange(n) for start, n in zip(self.first_index, self.counts, strict=True)
        ]
        return np.concatenate(parts).astype(np.int64) if parts else np.zeros(0, dtype=np.int64)

    @property
    def missing(self) -> int:
        """Samples that :attr:`first_index` says the file lacks (payloads left out)."""
        return int(self.first_index[-1] + self.counts[-1] - np.sum(self.counts))


def series(payloads: Sequence[Sequence[Stream]], key: str) -> Series | None:
    """The samples of stream ``key`` across ``payloads`` (None where no payload has it).

    Raises:
        InputError: payloads whose samples have different numbers of elements.
    """
    found = [(k, s) for k, streams in enumerate(payloads) for s in streams if s.key == key]
    if not found:
        return None
    widths = {stream.values.shape[1] for _, stream in found if len(stream.values)}
    if len(widths) > 1:
        raise InputError(f"GPMF {key}: payloads hold samples of {sorted(widths)} elements")
    width = widths.pop() if widths else 0
    values = [s.values.reshape(-1, width) for _, s in found]
    stamps = [s.stamp_us for _, s in found]
    counts = np.array([len(v) for v in values], dtype=np.int64)
    first_index = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
    totals = [s.total for _, s in found]
    if all(total is not None for total in totals):
        delivered = np.array(totals, dtype=np.int64) - counts
        delivered -= delivered[0]
        if np.all(delivered[1:] >= delivered[:-1] + counts[:-1]):  # consistent: use it
            first_index = delivered
    return Series(
        key=key,
        values=np.concatenate(values) if values else np.zeros((0, width)),
        counts=counts,
        first_index=first_index,
        stamps_us=None if any(t is None for t in stamps) else np.array(stamps, dtype=np.float64),
        payloads=np.array([k for k, _ in found], dtype=np.int64),
        first=found[0][1],
    )


@dataclass(frozen=True)
class SampleLine:
    """Sample ``i`` of a stream is at ``intercept_us + period_us · i`` (module docstring).

    Attributes:
        intercept_us: the first sample's time, µs on the telemetry clock.
        period_us: µs per sample.
        residual_max_us: the largest distance of a payload's ``STMP`` from the line.
        from_stamps: the line is through ``STMP`` (False: through the MP4 payload times).
    """

    intercept_us: float
    period_us: float
    residual_max_us: float
    from_stamps: bool

    @property
    def rate_hz(self) -> float:
        return 1e6 / self.period_us

    def times_us(self, indices: NDArray[np.int64]) -> NDArray[np.float64]:
        """(N,) the times of the samples of these indices, µs."""
        return self.intercept_us + self.period_us * indices.astype(np.float64)


def sample_line(
    counts: NDArray[np.int64],
    stamps_us: NDArray[np.float64],
    *,
    first_index: NDArray[np.int64] | None = None,
    span_us: float | None = None,
) -> SampleLine:
    """The line through (each payload's first sample index, its stamp) (module docstring).

    Args:
        counts: (P,) samples in each payload.
        stamps_us: (P,) each payload's first-sample time, µs.
        first_index: (P,) each payload's first sample index (None: the counts' running sum).
        span_us: the payloads' total duration, µs (used with a single payload only).

    Raises:
        InputError: no samples, stamps that do not increase, or one payload and no span.
    """
    before = (
        np.concatenate([[0], np.cumsum(counts)[:-1]]) if first_index is None else first_index
    ).astype(np.float64)
    total = int(np.sum(counts))
    if total == 0:
        raise InputError("no samples")
    if len(counts) == 1 or before[-1] == before[0]:
        if span_us is None or span_us <= 0:
            raise InputError("one payload of samples and no duration to time them by")
        return SampleLine(float(stamps_us[0]), span_us / total, 0.0, True)
    if np.any(np.diff(stamps_us) <= 0):
        raise InputError("its payloads' time stamps (STMP) do not increase")
    period, intercept = np.polyfit(before, stamps_us, 1)
    residual = float(np.max(np.abs(stamps_us - (intercept + period * before))))
    if period <= 0:
        raise InputError("its samples' times do not increase")
    return SampleLine(float(intercept), float(period), residual, True)


def camera_axes(stream: Stream) -> tuple[NDArray[np.float64] | None, list[str]]:
    """(3, 3) camera axes ← stored channels from ``ORIN`` (and its ``MTRX``/``ORIO`` check), or
    None without ``ORIN``; with the notes about them (module docstring).

    Raises:
        InputError: an ``ORIN`` or ``ORIO`` that is not three of X, Y, Z.
    """
    orin = stream.property_text("ORIN")
    if orin is None:
        return None, [
            f"GPMF {stream.key}: no ORIN (axis order); samples kept in their stored channels "
            "and no R_camera_imu stated"
        ]
    try:
        channels = orientation_axes(orin)  # channels = channels · body axes
    except InputError as err:
        raise InputError(f"GPMF {stream.key} ORIN: {err}") from err
    notes: list[str] = []
    orio, mtrx = stream.property_text("ORIO"), stream.properties.get("MTRX")
    if orio is not None and mtrx is not None:
        try:
            output = orientation_axes(orio)
        except InputError as err:
            raise InputError(f"GPMF {stream.key} ORIO: {err}") from err
        matrix = numbers(mtrx).reshape(-1)
        if matrix.size != 9 or not np.allclose(matrix.reshape(3, 3) @ channels, output):
            notes.append(
                f"GPMF {stream.key}: MTRX does not map ORIN {orin} onto ORIO {orio}; ORIN used"
            )
    return CAMERA_FROM_BODY @ channels.T, notes


def quaternion_angles_deg(wxyz: NDArray[np.float64]) -> NDArray[np.float64]:
    """(N,) each (N, 4) quaternion's (w first) rotation from identity, degrees."""
    norm = np.linalg.norm(wxyz, axis=1)
    w = np.abs(wxyz[:, 0]) / np.where(norm > 0, norm, 1.0)
    return np.asarray(np.degrees(2.0 * np.arccos(np.clip(w, 0.0, 1.0))), dtype=np.float64)


@dataclass(frozen=True)
class Telemetry:
    """What a clip's GPMF says (module docstring); times are ns on the video's clock (frame 0's
    presentation at 0).

    Attributes:
        device: ``DVNM`` of the camera ("" without one).
        gyro_ns: (N,) the gyro samples' times.
        gyro_rad_s: (N, 3) rates, camera axes (stored channels where :attr:`axes` is None).
        accel_m_s2: (N, 3) accelerations at the gyro's times, same axes (None: no ``ACCL`` on
            the gyro's timing).
        gyro_line: the gyro's :class:`SampleLine`.
        gyro_scale: the gyro's ``SCAL``.
        axes: (3, 3) camera ← stored channels (None: no ``ORIN``).
        orin: the ``ORIN`` string ("" without one).
        frame_zero_us: frame 0's time on the telemetry clock, µs.
        frame_period_us: the per-frame streams' period, µs (0 without one).
        shutter_s: (F,) ``SHUT``, one per frame from frame 0 (empty without one; NaN for a frame
            whose payload the file lacks, as in the next two).
        cori_wxyz: (F, 4) ``CORI``, w first (empty (0, 4) without one).
        iori_wxyz: (F, 4) ``IORI``, w first (empty (0, 4) without one).
        notes: what a user should know (streams left out, stamps missing, …).
    """

    device: str
    gyro_ns: NDArray[np.int64] = field(repr=False)
    gyro_rad_s: NDArray[np.float64] = field(repr=False)
    accel_m_s2: NDArray[np.float64] | None = field(repr=False)
    gyro_line: SampleLine
    gyro_scale: float
    axes: NDArray[np.float64] | None = field(repr=False)
    orin: str
    frame_zero_us: float
    frame_period_us: float
    shutter_s: NDArray[np.float64] = field(repr=False)
    cori_wxyz: NDArray[np.float64] = field(repr=False)
    iori_wxyz: NDArray[np.float64] = field(repr=False)
    notes: list[str] = field(default_factory=list)

    @property
    def iori_max_deg(self) -> float:
        """The largest rotation of ``IORI`` from identity, degrees (0 without ``IORI``)."""
        angles = quaternion_angles_deg(self.iori_wxyz)
        return float(np.max(angles[np.isfinite(angles)], initial=0.0))

    @property
    def stabilised(self) -> bool:
        """``IORI`` turns more than :data:`STABILISED_DEG` (module docstring)."""
        return self.iori_max_deg > STABILISED_DEG


def _line(item: Series, payload_us: NDArray[np.float64], span_us: float) -> SampleLine:
    stamps = item.stamps_us
    from_stamps = stamps is not None
    if stamps is None:
        stamps = payload_us[item.payloads]
    try:
        line = sample_line(item.counts, stamps, first_index=item.first_index, span_us=span_us)
    except InputError as err:
        raise InputError(f"GPMF {item.key}: {err}") from err
    return SampleLine(line.intercept_us, line.period_us, line.residual_max_us, from_stamps)


def _per_frame(item: Series | None, width: int) -> NDArray[np.float64]:
    if item is None:
        return np.zeros((0, width))
    if item.values.shape[1] != width:
        raise InputError(f"GPMF {item.key}: samples of {item.values.shape[1]} values, not {width}")
    indices = item.indices
    values = np.full((int(indices[-1]) + 1 if len(indices) else 0, width), np.nan)
    values[indices] = item.values  # sample k belongs to frame k; a missing payload leaves NaN
    return values


def telemetry(
    payloads: Sequence[Sequence[Stream]], payload_us: NDArray[np.float64], span_us: float
) -> Telemetry:
    """The clip's telemetry from its ``gpmd`` payloads (module docstring).

    Args:
        payloads: each payload's streams (:func:`lbds.dataset.importers.gpmf.payload_streams`).
        payload_us: (P,) each payload's MP4 presentation time, µs (used where ``STMP`` is not).
        span_us: the payloads' total MP4 duration, µs.

    Raises:
        InputError: no ``GYRO`` stream, a gyro sample that is not 3 values, stamps that do not
            increase, bad axis strings.
    """
    gyro = series(payloads, "GYRO")
    if gyro is None or len(gyro.values) == 0:
        raise InputError("its GPMF telemetry has no GYRO samples")
    if gyro.values.shape[1] != 3:
        raise InputError(f"GPMF GYRO: samples of {gyro.values.shape[1]} values, not 3")
    notes: list[str] = []
    line = _line(gyro, payload_us, span_us)
    if not line.from_stamps:
        notes.append("GPMF GYRO: no STMP stamps; timed by the MP4 payload times instead")
    axes, axis_notes = camera_axes(gyro.first)
    notes += axis_notes
    mapping = np.eye(3) if axes is None else axes
    clock = next((s for s in (series(payloads, k) for k in FRAME_CLOCK_KEYS) if s), None)
    if clock is None:
        frame_zero, frame_period = float(payload_us[0]), 0.0
        notes.append(
            "GPMF: no per-frame stream (SHUT, CORI, …); frame 0 taken to be at the first "
            "payload's MP4 time"
        )
    else:
        frame_line = _line(clock, payload_us, span_us)
        frame_zero, frame_period = frame_line.intercept_us, frame_line.period_us
    accel = series(payloads, "ACCL")
    accel_values = None
    if accel is not None:
        same = (
            accel.values.shape == gyro.values.shape
            and np.array_equal(accel.counts, gyro.counts)
            and np.array_equal(
                np.asarray(accel.stamps_us, dtype=object), np.asarray(gyro.stamps_us, dtype=object)
            )
        )
        if same:
            accel_values = accel.values @ mapping.T
        else:
            notes.append("GPMF ACCL: not on the gyro's samples and stamps; left out")
    if gyro.missing:
        notes.append(
            f"GPMF GYRO: its sample counts (TSMP) say {gyro.missing} samples are missing from "
            "the file (payloads left out); the samples around the gap keep their own times"
        )
    if line.residual_max_us > 1000.0:
        notes.append(
            f"GPMF GYRO: payload stamps up to {line.residual_max_us / 1000:.1f} ms off a constant "
            "sample rate"
        )
    times_us = line.times_us(gyro.indices) - frame_zero
    scale = gyro.first.properties.get("SCAL")
    shutter = _per_frame(series(payloads, "SHUT"), 1)[:, 0]
    return Telemetry(
        device=gyro.first.device,
        gyro_ns=np.round(times_us * 1000.0).astype(np.int64),
        gyro_rad_s=gyro.values @ mapping.T,
        accel_m_s2=accel_values,
        gyro_line=line,
        gyro_scale=1.0 if scale is None else float(numbers(scale).reshape(-1)[0]),
        axes=axes,
        orin=gyro.first.property_text("ORIN") or "",
        frame_zero_us=frame_zero,
        frame_period_us=frame_period,
        shutter_s=shutter,
        cori_wxyz=_per_frame(series(payloads, "CORI"), 4),
        iori_wxyz=_per_frame(series(payloads, "IORI"), 4),
        notes=notes,
    )


def settings(data: bytes) -> dict[str, str | float]:
    """The :data:`SETTINGS` among a GoPro MP4's global settings (the ``udta/GPMF`` box's payload:
    GPMF of one or more ``DEVC``), text as text and numbers as their first value.

    Raises:
        InputError: the bytes are not GPMF.
    """
    found: dict[str, str | float] = {}
    for device in parse(data):
        if device.key != "DEVC" or device.type != NESTED:
            continue
        for item in device.children:
            if item.key not in SETTINGS or item.key in found or item.type == NESTED:
                continue
            if item.type in ("c", "U", "F"):
                found[item.key] = "".join(text(item))
            elif item.repeat:
                found[item.key] = float(numbers(item).reshape(-1)[0])
    return found
