"""The result of synchronising a recording (``run.sync.json``), and reading it back.

:class:`SyncResult` holds every clock map of a recording and the camera's exposure timing
(module docstring of :mod:`lbds.dataset.camera_sync`), the quality figures of each fit, and what
it was made of: the recording's identity (:func:`lbds.schemas.recording.reader.
recording_identity`) and the calibration's content hash
(:attr:`lbds.schemas.calibration.Calibration.content_hash`). ``SyncResult.from_json(x.to_json())
== x``; :meth:`SyncResult.from_json` validates what it reads, so a stage that loads a sync file
works on a checked, typed result, and :meth:`SyncResult.check_made_of` refuses one made of
another recording or with another calibration.
"""

import json
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Self

import numpy as np

from lbds.dataset.clock_fit import ClockFit
from lbds.dataset.gyro_alignment import ShiftFit
from lbds.dataset.rail_sync import DelayFit, RailCameraFit
from lbds.schemas.arrays import FloatArray
from lbds.schemas.clock import ClockMap
from lbds.schemas.errors import SyncMismatch, SyncResultError

#: How a result may have timed the exposures (:attr:`SyncResult.timing_model`).
TIMING_MODELS = ("gyro", "envelope", "stamp", "rail")

#: The version of the JSON layout :meth:`SyncResult.to_json` writes.
FORMAT_VERSION = 2


@dataclass(frozen=True, eq=False)
class SyncResult:
    """Every clock map of a recording and the camera's exposure timing (module docstring).

    Two results are equal when their JSON forms are (:meth:`to_json`; the plot data
    :attr:`curves` is not part of it).

    Attributes:
        clocks: ``camera``, ``fog``, ``imu``, ``mocap`` (those present) → map onto host seconds.
        exposure_start_offset_s: the exposure starts this long after the camera's stamp (given).
        exposure_s: exposure length (the camera's report when the images agree, else estimated).
        exposure_s_reported: what ``/camera/frame_info`` says.
        exposure_s_estimated: the length that best explains the images against the gyro (NaN when
            it was not estimated).
        frame_rate_hz: the camera's true frame rate from its stamps; nominal: as configured.
        camera_latency_s: host receive stamp − exposure end, lowest over the frames (transfer).
        fits: the envelope fit of each stream (quality figures).
        shift: the image/gyro alignment.
        time_origin_ns: host ns of ``t_host_s = 0``.
        recording_id: the identity of the recording it was made of ("" : not known, a sync file
            written before lbds recorded it).
        calibration_hash: the content hash of the calibration it was made with ("": not known).
        computed_during_export: made by ``lbds export`` for want of a sync file (not kept).
        timing_model: how the exposures were timed (:mod:`lbds.dataset.camera_sync`, "Timing
            models"): ``gyro`` (the image/gyro alignment), ``envelope``, ``stamp`` or ``rail``.
    """

    clocks: dict[str, ClockMap]
    exposure_start_offset_s: float
    exposure_s: float
    exposure_s_reported: float
    exposure_s_estimated: float
    frame_rate_hz: float
    nominal_frame_rate_hz: float
    camera_latency_s: float
    fits: dict[str, ClockFit]
    shift: ShiftFit | None
    time_origin_ns: int
    notes: list[str] = field(default_factory=list)
    #: For the plot of Fig. 4.19/4.20: per frame pair (N − 1,) its time ``t_s`` on the host
    #: timeline and the rotation (rad) the images show and the gyro predicts before and after
    #: the alignment: keys t_s, image, gyro_before, gyro_after, each (N − 1, 3) but t_s. Not
    #: written to the JSON form.
    curves: dict[str, FloatArray] = field(default_factory=dict)
    #: A rail set: the camera placed from the controller's triggers (None otherwise).
    rail: RailCameraFit | None = None
    #: Exposure start − the camera's stamp event as measured (rail: the trigger), NaN if unseen.
    trigger_to_exposure_s: float = float("nan")
    #: Frames matched by id and left out (:mod:`lbds.dataset.frame_match`): matched, left_out,
    #: info_without_image, image_without_info, repeated_ids, pairs, pairs_tracked, pairs_used
    #: (in the final fit), outside_gyro_search (frames whose exposure ± the search margin the
    #: gyro record does not cover) and outside_gyro (± the refinement's margin: never used).
    frames: dict[str, int] = field(default_factory=dict)
    #: The topic whose rotation the images were aligned with (``/fog``, ``/imu/raw``, …), "".
    rotation_source: str = ""
    recording_id: str = ""
    calibration_hash: str = ""
    computed_during_export: bool = False
    timing_model: str = "gyro"

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SyncResult):
            return NotImplemented
        return _canonical(self.to_json()) == _canonical(other.to_json())

    __hash__ = None  # type: ignore[assignment]

    @property
    def frames_left_out(self) -> int:
        """Frames left out of the image alignment for a missing image or frame info."""
        return int(self.frames.get("left_out", 0))

    @property
    def camera_exposure_start_offset_s(self) -> float:
        """Offset of the map from camera device time to exposure start (observable part)."""
        return self.clocks["camera"].offset_s + self.exposure_start_offset_s

    @property
    def camera_exposure_start_ci_s(self) -> tuple[float, float] | None:
        """The bootstrap confidence interval of :attr:`camera_exposure_start_offset_s` (the
        shift's, :attr:`ShiftFit.ci_low_s`), None without an image/gyro alignment."""
        if self.shift is None or not np.isfinite(self.shift.ci_low_s):
            return None
        centre = self.camera_exposure_start_offset_s - self.shift.start_offset_s
        return centre + self.shift.ci_low_s, centre + self.shift.ci_high_s

    def to_json(self) -> dict[str, Any]:
        """The clock maps and exposure timing in the truth file's layout, plus quality figures
        and what the result was made of."""
        fits = {
            name: {
                "rate": float(f.rate),
                "offset_s": float(f.offset_s),
                "latency_median_s": float(f.latency_median_s),
                "latency_p95_s": float(f.latency_p95_s),
                "n_points": int(f.n_points),
                "n_rejected": int(f.n_rejected),
                "span_s": float(f.span_s),
                "support": [float(v) for v in f.support],
            }
            for name, f in self.fits.items()
        }
        shift = None if self.shift is None else dict(self.shift.__dict__)
        rail = None
        if self.rail is not None:
            d = self.rail.delay
            rail = {
                "rate": float(self.rail.rate),
                "offset_s": float(self.rail.offset_s),
                "trigger_rms_s": self.rail.trigger_rms_s,
                "n_triggers": self.rail.n_triggers,
                "trigger_to_exposure_s": self.trigger_to_exposure_s,
                "delay": None
                if d is None
                else {
                    "delay_s": float(d.delay_s),
                    "delay_std_s": float(d.delay_std_s),
                    "per_frame_s": [float(v) for v in np.asarray(d.per_frame_s).ravel()],
                    "n_frames": int(d.n_frames),
                },
                "delay_std_s": float("nan") if d is None else d.delay_std_s,
                "delay_frames": 0 if d is None else d.n_frames,
            }
        ci = self.camera_exposure_start_ci_s
        return {
            "format_version": FORMAT_VERSION,
            "recording_id": self.recording_id,
            "calibration_hash": self.calibration_hash,
            "computed_during_export": self.computed_during_export,
            "timing_model": self.timing_model,
            "time_origin_ns": int(self.time_origin_ns),
            "clocks": {name: c.to_json() for name, c in self.clocks.items()},
            "camera": {
                "exposure_start_offset_s": self.exposure_start_offset_s,
                # clocks.camera.offset_s + exposure_start_offset_s lies in this interval (95 %)
                "exposure_start_ci_s": None if ci is None else [ci[0], ci[1]],
                "exposure_start_ci_level": None if self.shift is None else self.shift.ci_level,
                "exposure_s": self.exposure_s,
                "exposure_s_reported": self.exposure_s_reported,
                "exposure_s_estimated": self.exposure_s_estimated,
                "frame_rate_hz": self.frame_rate_hz,
                "nominal_frame_rate_hz": self.nominal_frame_rate_hz,
                "latency_s": self.camera_latency_s,
            },
            "frames_left_out": self.frames_left_out,
            "quality": {
                "fits": fits,
                "shift": shift,
                "rail": rail,
                "frames": dict(self.frames),
                "rotation_source": self.rotation_source,
            },
            "notes": list(self.notes),
        }

    @classmethod
    def from_json(cls, document: Mapping[str, Any], *, source: str = "sync result") -> Self:
        """Read and validate a sync result's JSON form (also one written before format 2,
        without identity, calibration hash and the fits' lines).

        Raises:
            SyncResultError: a field is missing or of the wrong kind (naming it).
        """
        try:
            return cls._from_json(document)
        except (KeyError, TypeError, ValueError, AttributeError) as err:
            raise SyncResultError(
                f"{source}: not a sync result (missing or bad {err}); synchronise the recording "
                "again"
            ) from err

    @classmethod
    def _from_json(cls, d: Mapping[str, Any]) -> Self:
        clocks = {str(k): ClockMap.from_json(v) for k, v in dict(d["clocks"]).items()}
        if "camera" not in clocks:
            raise KeyError("clocks.camera")
        camera = dict(d["camera"])
        quality = dict(d.get("quality") or {})
        fits = {
            str(name): _fit(f, clocks.get(str(name)))
            for name, f in dict(quality.get("fits") or {}).items()
        }
        shift = quality.get("shift")
        rail_json = quality.get("rail")
        rail = None if rail_json is None else _rail(rail_json)
        trigger = float("nan") if rail_json is None else _float(rail_json["trigger_to_exposure_s"])
        return cls(
            clocks=clocks,
            exposure_start_offset_s=_float(camera.get("exposure_start_offset_s", 0.0)),
            exposure_s=_float(camera["exposure_s"]),
            exposure_s_reported=_float(camera.get("exposure_s_reported", camera["exposure_s"])),
            exposure_s_estimated=_float(camera.get("exposure_s_estimated")),
            frame_rate_hz=_float(camera.get("frame_rate_hz", 0.0)),
            nominal_frame_rate_hz=_float(camera.get("nominal_frame_rate_hz", 0.0)),
            camera_latency_s=_float(camera.get("latency_s")),
            fits=fits,
            shift=None if shift is None else ShiftFit(**{k: v for k, v in dict(shift).items()}),
            time_origin_ns=int(d["time_origin_ns"]),
            notes=[str(n) for n in d.get("notes", [])],
            rail=rail,
            trigger_to_exposure_s=trigger,
            frames={str(k): int(v) for k, v in dict(quality.get("frames") or {}).items()},
            rotation_source=str(quality.get("rotation_source", "") or ""),
            recording_id=str(d.get("recording_id", "") or ""),
            calibration_hash=str(d.get("calibration_hash", "") or ""),
            computed_during_export=bool(d.get("computed_during_export", False)),
            timing_model=_timing_model(d.get("timing_model"), shift=shift, rail=rail),
        )

    def check_made_of(
        self, *, recording_id: str, calibration_hash: str, source: str, recording: str
    ) -> list[str]:
        """Refuse a result made of another recording or with another calibration.

        Returns:
            Notes on what could not be checked (a result that does not record its recording or
            calibration: written before lbds recorded them).

        Raises:
            SyncMismatch: naming the file and what differs.
        """
        notes = []
        if not self.recording_id:
            notes.append(f"{source} does not say which recording it was made of; not checked")
        elif self.recording_id != recording_id:
            raise SyncMismatch(
                f"{source}: made of another recording than {recording} ({self.recording_id}, "
                f"not {recording_id}); synchronise {recording} again"
            )
        if not self.calibration_hash:
            notes.append(f"{source} does not say which calibration it was made with; not checked")
        elif self.calibration_hash != calibration_hash:
            raise SyncMismatch(
                f"{source}: made with another calibration than the one given for {recording} "
                f"(calibration {self.calibration_hash[:12]}, not {calibration_hash[:12]}); "
                "synchronise it again with the same calibration files"
            )
        return notes


def timing_model_of(document: Mapping[str, Any]) -> str:
    """The timing model of a sync result's JSON form (:meth:`SyncResult.to_json`), inferred for a
    file written before it was recorded (as :meth:`SyncResult.from_json` does)."""
    quality = dict(document.get("quality") or {})
    return _timing_model(
        document.get("timing_model"), shift=quality.get("shift"), rail=quality.get("rail")
    )


def _timing_model(value: Any, *, shift: Any, rail: Any) -> str:
    """The timing model read back; a file written before it was recorded: ``gyro`` with an
    image/gyro shift, ``rail`` for a rail set, else ``envelope`` (the fallback of then)."""
    if value is None:
        return "gyro" if shift is not None else "rail" if rail is not None else "envelope"
    if value not in TIMING_MODELS:
        raise ValueError(f"timing_model {value!r}")
    return str(value)


def _canonical(document: Mapping[str, Any]) -> str:
    return json.dumps(document, sort_keys=True, default=float)


def _float(value: Any) -> float:
    return float("nan") if value is None else float(value)


def _fit(f: Mapping[str, Any], clock: ClockMap | None) -> ClockFit:
    rate = f.get("rate", None if clock is None else clock.rate)
    offset = f.get("offset_s", None if clock is None else clock.offset_s)
    support = f.get("support") or [math.nan, math.nan]
    return ClockFit(
        rate=_float(rate),
        offset_s=_float(offset),
        latency_median_s=_float(f["latency_median_s"]),
        latency_p95_s=_float(f["latency_p95_s"]),
        n_points=int(f["n_points"]),
        n_rejected=int(f["n_rejected"]),
        span_s=_float(f.get("span_s")),
        support=(_float(support[0]), _float(support[1])),
    )


def _rail(r: Mapping[str, Any]) -> RailCameraFit:
    d = r.get("delay")
    delay = None
    if d is not None:
        delay = DelayFit(
            delay_s=_float(d["delay_s"]),
            delay_std_s=_float(d["delay_std_s"]),
            per_frame_s=np.asarray(d["per_frame_s"], dtype=np.float64),
            n_frames=int(d["n_frames"]),
        )
    elif int(r.get("delay_frames", 0)):  # format 1 kept the delay's figures only
        delay = DelayFit(
            delay_s=_float(r["trigger_to_exposure_s"]),
            delay_std_s=_float(r.get("delay_std_s")),
            per_frame_s=np.zeros(0),
            n_frames=int(r["delay_frames"]),
        )
    return RailCameraFit(
        rate=_float(r.get("rate")),
        offset_s=_float(r.get("offset_s")),
        trigger_rms_s=_float(r["trigger_rms_s"]),
        n_triggers=int(r["n_triggers"]),
        delay=delay,
    )
