"""What every sequence plan shares: the plan itself, the export's constants and the helpers
that turn exposure motion into kernels (sizes, blur extents, trajectories).
"""

# K, R are matrices, as in the thesis.

import hashlib
import logging
import re
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbds.dataset import psf
from lbds.dataset.exposure_motion import (
    ExposureMotion,
)
from lbds.dataset.sync_result import timing_model_of
from lbds.dataset.timeline import Timeline
from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera
from lbds.schemas.recording.parts import recording_files, recording_stem
from lbds.schemas.topics import META_RUN

log = logging.getLogger(__name__)

#: ``progress(what, done, total)``
Progress = Callable[[str, int, int], None]


#: PSF grid of the robot and of the zoom set (rows × columns); a sideways rail blur is uniform.
DEFAULT_GRID = (5, 7)
#: Kernel size cap (odd, px); larger blur is clipped with a warning.
MAX_KERNEL_SIZE = 511
#: A rail frame whose cart moves less than this during the exposure is a sharp reference.
REST_TRAVEL_M = 2e-5
#: Motion samples kept around a sequence's exposures, seconds.
MOTION_MARGIN_S = 0.5
#: The §3.3 estimate's blocks (the thesis: 10 frames).
BLUR_WINDOW = 10
#: The benchmark's splits (docs/architecture.md, "Splits"; ``benchmark_build.SPLITS`` builds them
#: all): the rail sets at 2 … 13 cm/s, the zoom set and the robot.
SPLIT_NAMES = ("Sp02", "Sp03", "Sp05", "Sp06", "Sp07", "Sp09", "Sp11", "Sp13", "zoom", "SensoRHex")
#: The thesis's splits of the robot; the others of :data:`SPLIT_NAMES` are rail sets. A user's
#: own split name (any :data:`SPLIT_NAME_PATTERN`) takes what its recordings are.
ROBOT_SPLITS = ("SensoRHex",)
#: A split's name: as a sequence's (:func:`sequence_name`).
SPLIT_NAME_PATTERN = r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$"


@dataclass
class SequencePlan:
    """Everything of one sequence but the frames and kernels, which are streamed."""

    name: str
    recording: Path
    frame_ids: NDArray[np.int64]
    t_exposure: FloatArray
    paths: FloatArray  # (N, S, P, 2) pixel offsets of the tile centres' trajectories
    centers: FloatArray  # (Gy, Gx, 2)
    kernel_size: int
    blur_px: FloatArray
    blur_estimate_px: FloatArray | None  # None: measured as the frames are written (the robot)
    corners: list[FloatArray]
    attrs: dict[str, Any]
    motion: dict[str, dict[str, NDArray[Any]]]
    sync: dict[str, Any]
    calibration: dict[str, Any]
    image_log_time_ns: NDArray[np.int64]  # per frame: its image's log time
    sharp_ids: NDArray[np.int64] | None = None  # per frame: the frame id of its sharp reference
    sharp_log_time_ns: NDArray[np.int64] | None = None  # per frame: that reference's log time
    sharp_file: Path | None = None  # simulated free-running runs: their rendered references
    trigger_index: NDArray[np.int64] | None = None
    skipped: int = 0  # frames of the recording left out (not references)
    notes: list[str] = field(default_factory=list)


def sequence_name(recording: Path) -> str:
    """A sequence name from a file name: letters, digits and ``_ . + -`` only."""
    name = re.sub(r"[^A-Za-z0-9_.+-]", "_", recording_stem(recording))
    return name if name[:1].isalnum() else f"s{name}"


def sha256_of(path: Path) -> str:
    """The sha256 of a recording's bytes: its file, or its parts one after the other."""
    digest = hashlib.sha256()
    for file in recording_files(path):
        with file.open("rb") as f:
            while chunk := f.read(1 << 22):
                digest.update(chunk)
    return digest.hexdigest()


# --- planning a sequence ------------------------------------------------------------------------


def split_camera(calibration: dict[str, Any], recording: Path) -> tuple[Camera, tuple[int, int]]:
    """The recording's camera (lens, shutter) and its image size (width, height)."""
    width, height = (int(v) for v in calibration["image_size"])
    return Camera.from_calibration(calibration, source=str(recording)), (width, height)


def run_attrs(timeline: Timeline, recording: Path) -> dict[str, Any]:
    """The sequence's attributes from the run record and the sync (``source_checksum`` is
    :func:`sha256_of` the recording, which :func:`~lbds.dataset.export.plan_sequence` adds)."""
    run = timeline.metadata.get(META_RUN, {})
    camera = timeline.sync.get("camera", {})
    return {
        "scene": str(run.get("scene", "unknown")),
        "speed": float(run.get("speed_m_s", float("nan"))),
        "exposure": float(camera["exposure_s"]),
        "frame_rate": float(camera.get("frame_rate_hz", 0.0) or 0.0),
        "source_recording": recording.name,
        "scenario": str(run.get("scenario", "")),
        "seed": int(run.get("seed", -1)),
        "recording_source": str(run.get("source", "recorded")),
        "timing_model": timing_model_of(timeline.sync),
    }


def motion_slice(timeline: Timeline, t_exposure: FloatArray) -> dict[str, dict[str, Any]]:
    lo = float(t_exposure[:, 0].min()) - MOTION_MARGIN_S
    hi = float(t_exposure[:, 1].max()) + MOTION_MARGIN_S
    out: dict[str, dict[str, Any]] = {}
    for stream, fields in timeline.motion.items():
        keep = (fields["t"] >= lo) & (fields["t"] <= hi)
        out[stream] = {key: value[keep] for key, value in fields.items()}
    return out


def tile_trajectories(
    camera: Camera,
    motion: ExposureMotion,
    centers: FloatArray,
    depth_m: FloatArray | float | None,
) -> FloatArray:
    """(S, P, 2) offsets of the tile centres' trajectories from their reference positions.

    Args:
        camera: the camera (lens, shutter).
        motion: the exposure's motion; with ``rows`` (a rolling shutter) each grid row moves
            with its own.
        centers: (Gy, Gx, 2) tile centres.
        depth_m: scalar or (Gy * Gx,) depths (each row's from its own pose), or None.
    """
    rotations, translations = motion.stacked()
    if translations is not None and depth_m is None:
        translations = None
    paths = psf.tile_paths(
        camera, centers, rotations, translations_c0=translations, depth_m=depth_m
    )
    return paths - centers.reshape(1, -1, 2)


def kernel_size_of(paths: FloatArray) -> int:
    size = psf.kernel_size_for(paths)
    if size > MAX_KERNEL_SIZE:
        log.warning("blur needs %d-px kernels; clipped to %d", size, MAX_KERNEL_SIZE)
        return MAX_KERNEL_SIZE
    return size


def blur_extents_px(paths: FloatArray) -> FloatArray:
    """(N,) the largest trajectory diameter of each frame over its tiles."""
    n, s, p, _ = paths.shape
    flat = np.transpose(paths, (1, 0, 2, 3)).reshape(s, n * p, 2)
    extent = np.asarray(psf.blur_extent_px(flat)).reshape(n, p)
    return np.asarray(extent.max(axis=1), dtype=np.float64)


# --- writing ------------------------------------------------------------------------------------
