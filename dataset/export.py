"""``lbds export``: recordings → one benchmark split (HDF5, ``schemas/split_layout.json``).

Per recording, one sequence:

1. The sync result (``RUN.sync.json`` beside the recording, or :func:`synchronise` when there is
   none) places every stream and each frame's exposure on the rig timeline
   (:mod:`lbds.dataset.timeline`).
2. Each frame's motion during its exposure (:mod:`lbds.dataset.exposure_motion`) gives its pixel
   trajectories on a grid of tiles and so its PSF grid (:mod:`lbds.dataset.psf`, §2.3.1, §2.4)
   and ``blur_px``, the largest trajectory diameter.
3. Ground-truth corners (:mod:`lbds.dataset.corners`) and the §3.3 blur estimate
   (:mod:`lbds.dataset.blur_measure`).
4. :class:`lbds.dataset.split_writer.SplitWriter` streams frames and kernels into the file.

The two rigs differ (the module docstring of :mod:`lbds.dataset.exposure_motion`):

* **Robot** (FOG + mocap, a free-running camera): every frame is a benchmark frame; kernels are
  referenced to mid-exposure; corners are the wall pattern's (calibration ``target``) projected
  with the mid-exposure pose; the §3.3 estimate runs over blocks of 10 frames as in the thesis.
  A frame whose exposure is not covered by the FOG is left out (counted, logged).
* **Rail** (encoder, a triggered camera): the frames taken with the cart at rest are the sharp
  references; each blurred frame is paired with the reference of its trigger position
  (``frames/trigger_index``); kernels are referenced to the reference frame's view, so
  ``blurred = kernel ∗ sharp`` and the corners found on the reference are the blurred frame's
  truth; the §3.3 estimate uses the frame's own reference.
* Either rig: a frame without its image or its frame info (the end of a recovered recording) is
  left out and counted (``ExportSummary.skipped``, the sequence's ``sync`` notes); images and
  frame info are paired by frame id (:mod:`lbds.dataset.frame_match`).

Two passes over the images (3 ms a frame to decode): the first computes what the writer needs
up front (blur estimates, the references' corners), the second streams the frames into the file.
"""

# K, R are matrices, as in the thesis.
# ruff: noqa: N803, N806

import concurrent.futures
import hashlib
import json
import logging
import os
import re
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbds.dataset import psf
from lbds.dataset.blur_measure import blur_estimate_px, blur_estimates_sequence
from lbds.dataset.camera_sync import synchronise
from lbds.dataset.corners import projected_corners, reference_corners
from lbds.dataset.exposure_motion import (
    ExposureMotion,
    GyroTrack,
    gyro_rates_camera,
    plane_depths,
    rail_exposure_motion,
    robot_exposure_motion,
)
from lbds.dataset.split_writer import SplitWriter
from lbds.dataset.timeline import Timeline, iter_images, read_timeline
from lbds.schemas.errors import ConfigError, RecordingError, SplitError
from lbds.schemas.outputs import refuse_inputs
from lbds.schemas.topics import META_RUN

log = logging.getLogger(__name__)

FloatArray = NDArray[np.float64]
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
#: The benchmark's splits (DESIGN.md; ``lbds.dataset.benchmark_build.SPLITS`` builds them all):
#: the rail sets at 2 … 13 cm/s, the zoom set and the robot.
SPLIT_NAMES = ("Sp02", "Sp03", "Sp05", "Sp06", "Sp07", "Sp09", "Sp11", "Sp13", "zoom", "SensoRHex")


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
    blur_estimate_px: FloatArray
    corners: list[FloatArray]
    attrs: dict[str, Any]
    motion: dict[str, dict[str, NDArray[Any]]]
    sync: dict[str, Any]
    calibration: dict[str, Any]
    sharp_ids: NDArray[np.int64] | None = None  # per frame: the frame id of its sharp reference
    trigger_index: NDArray[np.int64] | None = None
    skipped: int = 0  # frames of the recording left out (not references)
    notes: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class ExportSummary:
    """What one export wrote."""

    path: Path
    split: str
    sequences: dict[str, int]  # name → frames
    skipped: dict[str, int]  # name → frames left out
    seconds: float
    notes: dict[str, list[str]] = field(default_factory=dict)  # name → what to know about it


def default_sync_path(recording: Path) -> Path:
    """``RUN.sync.json`` beside ``RUN.mcap`` (where ``lbds sync`` is told to write it)."""
    return recording.with_name(recording.stem + ".sync.json")


def load_sync(
    recording: Path, sync_path: Path | None = None, *, progress: Progress | None = None
) -> dict[str, Any]:
    """The recording's sync result: ``sync_path``, else ``RUN.sync.json`` beside it, else computed.

    A sync computed here is a visible stage of the export: a progress step
    (``synchronising RUN.mcap``), a log line, and a note in its result (and so in the sequence's
    ``sync`` notes and the export's summary). It is not kept; a later export computes it again,
    so run ``lbds sync`` first to keep one.

    Raises:
        RecordingError: the sync file cannot be read, or the computed sync refuses
            (:func:`~lbds.dataset.camera_sync.synchronise`).
    """
    candidate = sync_path or default_sync_path(recording)
    if candidate.exists():
        try:
            sync: dict[str, Any] = json.loads(candidate.read_text())
        except (OSError, ValueError) as err:
            raise RecordingError(
                f"{candidate}: not a sync result ({err}); rerun `lbds sync {recording}`"
            ) from err
        if "clocks" not in sync or "camera" not in sync:
            raise RecordingError(f"{candidate}: no clocks or camera timing; rerun `lbds sync`")
        log.info("%s: using the sync result %s", recording, candidate)
        return sync
    if sync_path is not None:
        raise RecordingError(f"{sync_path}: no such sync file; run `lbds sync` first")
    log.info(
        "%s: no sync result %s beside it; synchronising it now (run `lbds sync %s --out %s` "
        "to keep one)", recording, candidate.name, recording, candidate,
    )  # fmt: skip
    step = f"synchronising {recording.name} (no {candidate.name})"
    if progress is not None:
        progress(step, 0, 1)
    computed = synchronise(recording).to_json()
    if progress is not None:
        progress(step, 1, 1)
    computed["notes"] = [
        *computed.get("notes", []),
        f"sync computed during export: no {candidate.name} beside the recording",
    ]
    return computed


def sequence_name(recording: Path) -> str:
    """A sequence name from a file name: letters, digits and ``_ . + -`` only."""
    name = re.sub(r"[^A-Za-z0-9_.+-]", "_", recording.stem)
    return name if name[:1].isalnum() else f"s{name}"


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as f:
        while chunk := f.read(1 << 22):
            digest.update(chunk)
    return digest.hexdigest()


# --- planning a sequence ------------------------------------------------------------------------


def plan_sequence(
    recording: Path,
    sync: dict[str, Any],
    *,
    name: str | None = None,
    grid: tuple[int, int] | None = None,
    progress: Progress | None = None,
) -> SequencePlan:
    """Read a recording and compute everything of its sequence but the kernels' rasters.

    Raises:
        RecordingError: the recording lacks what its rig needs (FOG for the robot, the encoder
            and references for the rail, the calibration).
    """
    timeline = read_timeline(recording, sync)
    calibration = timeline.calibration
    for key in ("camera_matrix", "image_size"):
        if key not in calibration:
            raise RecordingError(f"{recording}: the calibration record has no {key}")
    if "rail" in timeline.motion:
        return _plan_rail(recording, timeline, name, grid, progress)
    if "fog" in timeline.motion:
        return _plan_robot(recording, timeline, name, grid, progress)
    raise RecordingError(
        f"{recording}: neither FOG nor rail encoder samples; nothing gives the camera's motion"
    )


def _camera(calibration: dict[str, Any]) -> tuple[FloatArray, tuple[int, int]]:
    width, height = (int(v) for v in calibration["image_size"])
    return np.asarray(calibration["camera_matrix"], dtype=np.float64), (width, height)


def _run_attrs(timeline: Timeline, recording: Path) -> dict[str, Any]:
    run = timeline.metadata.get(META_RUN, {})
    camera = timeline.sync.get("camera", {})
    return {
        "scene": str(run.get("scene", "unknown")),
        "speed": float(run.get("speed_m_s", float("nan"))),
        "exposure": float(camera["exposure_s"]),
        "frame_rate": float(camera.get("frame_rate_hz", 0.0) or 0.0),
        "source_recording": recording.name,
        "source_checksum": sha256_of(recording),
        "scenario": str(run.get("scenario", "")),
        "seed": int(run.get("seed", -1)),
        "recording_source": str(run.get("source", "recorded")),
    }


def _motion_slice(timeline: Timeline, t_exposure: FloatArray) -> dict[str, dict[str, Any]]:
    lo = float(t_exposure[:, 0].min()) - MOTION_MARGIN_S
    hi = float(t_exposure[:, 1].max()) + MOTION_MARGIN_S
    out: dict[str, dict[str, Any]] = {}
    for stream, fields in timeline.motion.items():
        keep = (fields["t"] >= lo) & (fields["t"] <= hi)
        out[stream] = {key: value[keep] for key, value in fields.items()}
    return out


def _trajectories(
    K: FloatArray,
    motion: ExposureMotion,
    centers: FloatArray,
    depth_m: FloatArray | float | None,
) -> FloatArray:
    """(S, P, 2) offsets of the tile centres' trajectories from their reference positions."""
    translations = motion.translations_c0
    if translations is not None and depth_m is None:
        translations = None
    paths = psf.pixel_paths(
        K, motion.rotations_c0, centers, translations_c0=translations, depth_m=depth_m
    )
    return paths - centers[None]


def _plan_robot(
    recording: Path,
    timeline: Timeline,
    name: str | None,
    grid: tuple[int, int] | None,
    progress: Progress | None,
) -> SequencePlan:
    calibration = timeline.calibration
    K, image_size = _camera(calibration)
    fog = timeline.motion["fog"]
    R_camera_fog = np.asarray(calibration.get("R_camera_fog", np.eye(3)), dtype=np.float64)
    R_camera_body = np.asarray(calibration.get("R_camera_body", np.eye(3)), dtype=np.float64)
    gyro = GyroTrack.from_rates(*gyro_rates_camera(fog["t"], fog["angle_rad"], R_camera_fog))
    mocap = timeline.motion.get("mocap")
    target = calibration.get("target")
    notes: list[str] = []
    if target is None:
        notes.append("no target in the calibration: no ground-truth corners, depth unknown")
    if mocap is None:
        notes.append("no mocap: rotation-only PSFs, no ground-truth corners")
    centers = psf.tile_centers(image_size, grid or DEFAULT_GRID)
    pixels = centers.reshape(-1, 2)
    frames = timeline.frames
    covered = (frames.t_exposure[:, 0] >= gyro.t[0]) & (frames.t_exposure[:, 1] <= gyro.t[-1])
    index = np.flatnonzero(covered)
    paths, corners = [], []
    for done, i in enumerate(index, start=1):
        motion = robot_exposure_motion(
            frames.t_exposure[i],
            gyro=gyro,
            mocap=mocap,
            R_camera_body=R_camera_body,
        )
        depth: FloatArray | None = None
        if motion.R_wc is not None and motion.p_wc is not None and target is not None:
            u, v = np.asarray(target["axis_u_w"], float), np.asarray(target["axis_v_w"], float)
            depth = plane_depths(
                K, motion.R_wc, motion.p_wc, pixels,
                origin_w=target["origin_w"], normal_w=np.cross(u, v),
            )  # fmt: skip
            depth = np.where(np.isfinite(depth), depth, 1e9)  # no plane: rotation only there
            corners.append(projected_corners(K, motion.R_wc, motion.p_wc, target, image_size))
        else:
            corners.append(np.zeros((0, 2)))
        paths.append(_trajectories(K, motion, pixels, depth))
        if progress is not None and done % 10 == 0:
            progress("PSFs", done, len(index))
    if index.size == 0:
        raise RecordingError(f"{recording}: no frame's exposure lies within the FOG's samples")
    if index.size < len(frames.frame_id):
        notes.append(f"{len(frames.frame_id) - index.size} frames outside the FOG's samples")
    notes.extend(frames.notes)
    path_array = np.stack(paths)
    t_exposure = frames.t_exposure[index]
    frame_ids = frames.frame_id[index]
    estimates = _robot_blur_estimates(recording, frame_ids, progress)
    return SequencePlan(
        name=name or sequence_name(recording),
        recording=recording,
        frame_ids=frame_ids,
        t_exposure=t_exposure,
        paths=path_array,
        centers=centers,
        kernel_size=_kernel_size(path_array),
        blur_px=_blur_px(path_array),
        blur_estimate_px=estimates,
        corners=corners,
        attrs=_run_attrs(timeline, recording) | {"psf_reference": "mid_exposure"},
        motion=_motion_slice(timeline, t_exposure),
        sync=timeline.sync,
        calibration=calibration,
        skipped=len(frames.frame_id) - index.size + frames.left_out,
        notes=notes,
    )


def _robot_blur_estimates(
    recording: Path, frame_ids: NDArray[np.int64], progress: Progress | None
) -> FloatArray:
    """The §3.3 estimate of each exported frame, blocks of :data:`BLUR_WINDOW` frames.

    Blocks are measured on a pool of threads (OpenCV releases the GIL) while the next ones are
    decoded.
    """
    wanted = {int(f): i for i, f in enumerate(frame_ids)}
    estimates = np.full(len(frame_ids), np.nan)
    workers = max(1, os.cpu_count() or 1)

    def measure(block: list[tuple[int, NDArray[np.uint8]]]) -> None:
        result = blur_estimates_sequence(np.stack([image for _, image in block]))
        for (i, _), value in zip(block, result.blur_px, strict=True):
            estimates[i] = value

    pending: list[concurrent.futures.Future[None]] = []
    block: list[tuple[int, NDArray[np.uint8]]] = []
    with concurrent.futures.ThreadPoolExecutor(workers, thread_name_prefix="blur") as pool:
        for done, (frame_id, image) in enumerate(iter_images(recording), start=1):
            if frame_id in wanted:
                block.append((wanted[frame_id], image))
                if len(block) == BLUR_WINDOW:
                    pending.append(pool.submit(measure, block))
                    block = []
                    pending = _bounded(pending, 2 * workers)
            if progress is not None and done % 10 == 0:
                progress("blur estimates", done, len(frame_ids))
        if block:
            pending.append(pool.submit(measure, block))
        for future in pending:
            future.result()
    return estimates


def _bounded(
    pending: list[concurrent.futures.Future[None]], limit: int
) -> list[concurrent.futures.Future[None]]:
    """Wait for the oldest jobs until at most ``limit`` are in flight (bounded memory)."""
    while len(pending) >= limit:
        pending.pop(0).result()
    return pending


def _plan_rail(
    recording: Path,
    timeline: Timeline,
    name: str | None,
    grid: tuple[int, int] | None,
    progress: Progress | None,
) -> SequencePlan:
    calibration = timeline.calibration
    K, image_size = _camera(calibration)
    for key in ("target_distance_m", "rail_direction_camera"):
        if key not in calibration:
            raise RecordingError(f"{recording}: a rail recording's calibration needs {key}")
    direction = np.asarray(calibration["rail_direction_camera"], dtype=np.float64)
    direction = direction / np.linalg.norm(direction)
    distance = float(calibration["target_distance_m"])
    rail = timeline.motion["rail"]
    frames = timeline.frames
    start = np.interp(frames.t_exposure[:, 0], rail["t"], rail["position_m"])
    end = np.interp(frames.t_exposure[:, 1], rail["t"], rail["position_m"])
    at_rest = np.abs(end - start) < REST_TRAVEL_M
    references = np.flatnonzero(at_rest)
    moving = np.flatnonzero(~at_rest & (end > start))  # the constant-speed pass (not the return)
    if references.size == 0 or moving.size == 0:
        raise RecordingError(
            f"{recording}: a rail set needs frames at rest (references) and in motion; found "
            f"{references.size} and {moving.size}"
        )
    reference_position = 0.5 * (start[references] + end[references])
    order = np.argsort(reference_position)
    references, reference_position = references[order], reference_position[order]
    spacing = np.median(np.diff(reference_position)) if references.size > 1 else np.inf
    nearest = np.abs(start[moving, None] - reference_position[None]).argmin(axis=1)
    gap = np.abs(start[moving] - reference_position[nearest])
    paired = gap < 0.25 * spacing
    notes = list(frames.notes)
    if not paired.all():
        notes.append(f"{int((~paired).sum())} moving frames far from every trigger position")
    moving, nearest = moving[paired], nearest[paired]
    uniform = abs(direction[2]) < 1e-9
    centers = psf.tile_centers(image_size, (1, 1) if uniform and grid is None else grid or
                               DEFAULT_GRID)  # fmt: skip
    pixels = centers.reshape(-1, 2)
    paths = []
    for i, k in zip(moving, nearest, strict=True):
        motion = rail_exposure_motion(
            frames.t_exposure[i],
            rail_t=rail["t"],
            position_m=rail["position_m"],
            reference_position_m=float(reference_position[k]),
            direction_camera=direction,
        )
        depth = distance - float(reference_position[k]) * direction[2]
        paths.append(_trajectories(K, motion, pixels, depth))
    path_array = np.stack(paths)
    sharp_ids = frames.frame_id[references][nearest]
    estimates, reference_corner_sets = _rail_images(
        recording, frames.frame_id[moving], sharp_ids, uniform, direction, progress
    )
    t_exposure = frames.t_exposure[moving]
    speed = float(np.median((end[moving] - start[moving]) / np.diff(t_exposure, axis=1)[:, 0]))
    attrs = _run_attrs(timeline, recording) | {"psf_reference": "sharp_reference"}
    if not np.isfinite(attrs["speed"]):
        attrs["speed"] = speed
    return SequencePlan(
        name=name or sequence_name(recording),
        recording=recording,
        frame_ids=frames.frame_id[moving],
        t_exposure=t_exposure,
        paths=path_array,
        centers=centers,
        kernel_size=_kernel_size(path_array),
        blur_px=_blur_px(path_array),
        blur_estimate_px=estimates,
        corners=[reference_corner_sets[int(s)] for s in sharp_ids],
        attrs=attrs,
        motion=_motion_slice(timeline, t_exposure),
        sync=timeline.sync,
        calibration=calibration,
        sharp_ids=sharp_ids,
        trigger_index=nearest.astype(np.int64),
        skipped=int((~at_rest).sum()) - moving.size + frames.left_out,
        notes=notes,
    )


def _rail_images(
    recording: Path,
    moving_ids: NDArray[np.int64],
    sharp_ids: NDArray[np.int64],
    uniform: bool,
    direction: FloatArray,
    progress: Progress | None,
) -> tuple[FloatArray, dict[int, FloatArray]]:
    """§3.3 estimates of the moving frames against their references; the references' corners."""
    reference_of = {int(m): int(s) for m, s in zip(moving_ids, sharp_ids, strict=True)}
    references: dict[int, NDArray[np.uint8]] = {}
    corner_sets: dict[int, FloatArray] = {}
    estimates = {}
    angle = float(np.arctan2(direction[1], direction[0]))
    wanted = set(reference_of.values())
    for done, (frame_id, image) in enumerate(iter_images(recording), start=1):
        if frame_id in wanted:
            references[frame_id] = image
            corner_sets[frame_id] = reference_corners(image)
        elif frame_id in reference_of and uniform:
            sharp = references.get(reference_of[frame_id])
            if sharp is not None:
                estimates[frame_id] = blur_estimate_px(image, reference=sharp, angle_rad=angle)
        if progress is not None:
            progress("references", done, 0)
    missing = wanted - set(references)
    if missing:
        raise RecordingError(f"{recording}: reference frames {sorted(missing)} have no image")
    return np.array([estimates.get(int(m), np.nan) for m in moving_ids]), corner_sets


def _kernel_size(paths: FloatArray) -> int:
    size = psf.kernel_size_for(paths)
    if size > MAX_KERNEL_SIZE:
        log.warning("blur needs %d-px kernels; clipped to %d", size, MAX_KERNEL_SIZE)
        return MAX_KERNEL_SIZE
    return size


def _blur_px(paths: FloatArray) -> FloatArray:
    """(N,) the largest trajectory diameter of each frame over its tiles."""
    n, s, p, _ = paths.shape
    flat = np.transpose(paths, (1, 0, 2, 3)).reshape(s, n * p, 2)
    extent = np.asarray(psf.blur_extent_px(flat)).reshape(n, p)
    return np.asarray(extent.max(axis=1), dtype=np.float64)


# --- writing ------------------------------------------------------------------------------------


def _frames(plan: SequencePlan) -> Iterator[NDArray[np.uint8]]:
    """The plan's images, checked to come in the plan's (frame-id) order."""
    wanted = {int(f) for f in plan.frame_ids}
    expected = iter(plan.frame_ids.tolist())
    for frame_id, image in iter_images(plan.recording):
        if frame_id in wanted:
            if frame_id != next(expected):
                raise RecordingError(
                    f"{plan.recording}: image {frame_id} is out of frame-id order; rewrite the "
                    "recording with its images in the camera's order"
                )
            yield image


def _sharp_frames(plan: SequencePlan) -> list[NDArray[np.uint8]]:
    assert plan.sharp_ids is not None
    wanted = {int(f) for f in plan.sharp_ids}
    images = {frame_id: image for frame_id, image in iter_images(plan.recording) if frame_id in
              wanted}  # fmt: skip
    return [images[int(f)] for f in plan.sharp_ids]


def _kernels(plan: SequencePlan) -> Iterator[NDArray[np.float32]]:
    gy, gx = plan.centers.shape[:2]
    k = plan.kernel_size
    for paths in plan.paths:
        yield psf.rasterise_many(paths, size=k).reshape(gy, gx, k, k)


def _corner_arrays(corners: list[FloatArray]) -> tuple[FloatArray, NDArray[np.int64]]:
    counts = [len(c) for c in corners]
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    points = np.concatenate(corners) if corners else np.zeros((0, 2))
    return points.reshape(-1, 2), offsets


def write_sequence(writer: SplitWriter, plan: SequencePlan, progress: Progress | None) -> None:
    points, offsets = _corner_arrays(plan.corners)
    sync_attrs = {key: value for key, value in plan.sync.items() if key != "notes"}
    sync_attrs["notes"] = list(plan.sync.get("notes", [])) + plan.notes
    writer.add_sequence(
        plan.name,
        attrs=plan.attrs,
        blurred=_frames(plan),
        sharp=_sharp_frames(plan) if plan.sharp_ids is not None else None,
        t_exposure=plan.t_exposure,
        blur_px=plan.blur_px,
        blur_estimate_px=plan.blur_estimate_px,
        kernels=_kernels(plan),
        centers=plan.centers,
        corners_points=points,
        corners_offsets=offsets,
        motion=plan.motion,
        trigger_index=plan.trigger_index,
        sync_attrs=sync_attrs,
        progress=None if progress is None else lambda d, n: progress(f"{plan.name} frames", d, n),
    )


def export_split(
    recordings: Sequence[str | os.PathLike[str]],
    *,
    split: str,
    out: str | os.PathLike[str],
    grid: tuple[int, int] | None = None,
    sync_paths: Sequence[str | os.PathLike[str] | None] | None = None,
    names: Sequence[str] | None = None,
    description: str = "",
    progress: Progress | None = None,
) -> ExportSummary:
    """Export recordings as the sequences of one split file.

    Args:
        recordings: the ``.mcap`` files, one sequence each.
        split: the split's name, one of :data:`SPLIT_NAMES`.
        out: the ``.h5`` to write (replaced; written to a hidden temporary file beside it and
            renamed at the end); never one of the recordings or sync files (by file identity).
        grid: PSF grid (Gy, Gx); None: :data:`DEFAULT_GRID`, 1 × 1 for a sideways rail set.
        sync_paths: per recording its sync result, or None for ``RUN.sync.json`` / computed
            (:func:`load_sync`).
        names: sequence names; default from the file names.
        description: stored in the file's root attributes.
        progress: ``progress(what, done, total)``.

    Raises:
        ConfigError: an unknown split name (the message lists the names).
        OutputError: ``out`` is an input, or cannot be written (disk full: "no space left on");
            nothing is left behind and an existing ``out`` is untouched.
        LbdsError: a recording cannot be exported.
    """
    began = time.perf_counter()
    if split not in SPLIT_NAMES:
        raise ConfigError(f"unknown split {split!r}; choose from {', '.join(SPLIT_NAMES)}")
    paths = [Path(r) for r in recordings]
    if not paths:
        raise SplitError("give at least one recording to export")
    syncs = list(sync_paths) if sync_paths is not None else [None] * len(paths)
    labels = list(names) if names is not None else [sequence_name(p) for p in paths]
    if len(syncs) != len(paths) or len(labels) != len(paths):
        raise SplitError("give one sync file and one name per recording (or none)")
    if len(set(labels)) != len(labels):
        raise SplitError(f"two recordings give the same sequence name: {labels}; rename one")
    for path in paths:
        if not path.exists():
            raise RecordingError(f"{path}: no such recording")
    beside = [default_sync_path(p) for p in paths]
    refuse_inputs(out, [*paths, *syncs, *beside])
    plans: list[SequencePlan] = []
    for path, sync_path, label in zip(paths, syncs, labels, strict=True):
        sync = load_sync(path, None if sync_path is None else Path(sync_path), progress=progress)
        plans.append(plan_sequence(path, sync, name=label, grid=grid, progress=progress))
    sources = {plan.attrs["recording_source"] for plan in plans}
    source = "simulated" if sources == {"simulated"} else "recorded"
    first = plans[0].calibration
    _check_same_camera(plans)
    with SplitWriter(out, split=split, source=source, description=description) as writer:
        eye = np.eye(3).tolist()
        writer.write_calibration(
            camera_matrix=first["camera_matrix"],
            distortion=first.get("distortion", [0.0] * 5),
            image_size=first["image_size"],
            R_camera_fog=first.get("R_camera_fog", eye),
            R_camera_imu=first.get("R_camera_imu", eye),
            R_camera_body=first.get("R_camera_body", eye),
        )
        for plan in plans:
            write_sequence(writer, plan, progress)
    for plan in plans:
        for note in plan.notes:
            log.info("%s: %s", plan.name, note)
    return ExportSummary(
        path=Path(out),
        split=split,
        sequences={plan.name: len(plan.frame_ids) for plan in plans},
        skipped={plan.name: plan.skipped for plan in plans},
        seconds=time.perf_counter() - began,
        notes={plan.name: _export_notes(plan) for plan in plans},
    )


def _export_notes(plan: SequencePlan) -> list[str]:
    """What a user should read about one sequence: frames left out, a sync computed here."""
    computed = [n for n in plan.sync.get("notes", []) if n.startswith("sync computed")]
    return computed + plan.notes


def _check_same_camera(plans: list[SequencePlan]) -> None:
    first = plans[0].calibration
    for plan in plans[1:]:
        other = plan.calibration
        same = np.allclose(other["camera_matrix"], first["camera_matrix"]) and list(
            other["image_size"]
        ) == list(first["image_size"])
        if not same:
            raise SplitError(
                f"{plan.recording}: another camera calibration than {plans[0].recording}; "
                "export it to its own split"
            )
