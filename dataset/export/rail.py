"""The plan of a rail sequence (encoder, a triggered camera): the frames taken at rest are the sharp
references, each blurred frame is paired with its trigger position's reference, kernels are
referenced to the reference's view, its corners are the blurred frame's truth.
"""

# K, R are matrices, as in the thesis.

import logging
from collections.abc import Callable
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lbds.dataset import psf
from lbds.dataset.blur_measure import blur_estimate_px
from lbds.dataset.corners import reference_corners
from lbds.dataset.export.plans import (
    DEFAULT_GRID,
    REST_TRAVEL_M,
    SequencePlan,
    blur_extents_px,
    kernel_size_of,
    motion_slice,
    run_attrs,
    sequence_name,
    split_camera,
    tile_trajectories,
)
from lbds.dataset.exposure_motion import (
    grid_row_delays,
    rail_exposure_motion,
)
from lbds.dataset.timeline import Timeline, iter_images
from lbds.schemas.arrays import FloatArray
from lbds.schemas.errors import RecordingError

log = logging.getLogger(__name__)

#: ``progress(what, done, total)``
Progress = Callable[[str, int, int], None]


def plan_rail(
    recording: Path,
    timeline: Timeline,
    name: str | None,
    grid: tuple[int, int] | None,
    progress: Progress | None,
) -> SequencePlan:
    calibration = timeline.calibration
    camera, image_size = split_camera(calibration, recording)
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
    sideways = abs(direction[2]) < 1e-9
    # a sideways rail blur is uniform only in a distortion-free global-shutter camera
    uniform = sideways and not camera.is_distorted and camera.lens_model != "fisheye"
    uniform = uniform and not camera.is_rolling_shutter
    centers = psf.tile_centers(image_size, (1, 1) if uniform and grid is None else grid or
                               DEFAULT_GRID)  # fmt: skip
    delays = grid_row_delays(camera, centers)
    paths = []
    for i, k in zip(moving, nearest, strict=True):
        motion = rail_exposure_motion(
            frames.t_exposure[i],
            rail_t=rail["t"],
            position_m=rail["position_m"],
            reference_position_m=float(reference_position[k]),
            direction_camera=direction,
            row_delays_s=delays,
        )
        depth = distance - float(reference_position[k]) * direction[2]
        paths.append(tile_trajectories(camera, motion, centers, depth))
    path_array = np.stack(paths)
    sharp_ids = frames.frame_id[references][nearest]
    sharp_log_time_ns = frames.image_log_time_ns[references][nearest]
    estimates, reference_corner_sets = _rail_images(
        recording, frames.frame_id[moving], sharp_ids, sideways, direction, progress
    )
    t_exposure = frames.t_exposure[moving]
    speed = float(np.median((end[moving] - start[moving]) / np.diff(t_exposure, axis=1)[:, 0]))
    attrs = run_attrs(timeline, recording) | {"psf_reference": "sharp_reference"}
    if not np.isfinite(attrs["speed"]):
        attrs["speed"] = speed
    return SequencePlan(
        name=name or sequence_name(recording),
        recording=recording,
        frame_ids=frames.frame_id[moving],
        t_exposure=t_exposure,
        paths=path_array,
        centers=centers,
        kernel_size=kernel_size_of(path_array),
        blur_px=blur_extents_px(path_array),
        blur_estimate_px=estimates,
        corners=[reference_corner_sets[int(s)] for s in sharp_ids],
        attrs=attrs,
        motion=motion_slice(timeline, t_exposure),
        sync=timeline.sync,
        calibration=calibration,
        image_log_time_ns=frames.image_log_time_ns[moving],
        sharp_ids=sharp_ids,
        sharp_log_time_ns=sharp_log_time_ns,
        trigger_index=nearest.astype(np.int64),
        skipped=int((~at_rest).sum()) - moving.size + frames.left_out,
        notes=notes,
    )


def _rail_images(
    recording: Path,
    moving_ids: NDArray[np.int64],
    sharp_ids: NDArray[np.int64],
    sideways: bool,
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
        elif frame_id in reference_of and sideways:
            sharp = references.get(reference_of[frame_id])
            if sharp is not None:
                estimates[frame_id] = blur_estimate_px(image, reference=sharp, angle_rad=angle)
        if progress is not None:
            progress("references", done, 0)
    missing = wanted - set(references)
    if missing:
        raise RecordingError(f"{recording}: reference frames {sorted(missing)} have no image")
    return np.array([estimates.get(int(m), np.nan) for m in moving_ids]), corner_sets
