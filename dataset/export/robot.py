"""The plan of a robot sequence (FOG + mocap, a free-running camera): every frame is a benchmark
frame, kernels are referenced to mid-exposure, corners are the wall pattern projected with the
mid-exposure pose, the §3.3 estimate runs over blocks of 10 frames.
"""

# K, R are matrices, as in the thesis.
# ruff: noqa: N806

import logging
from collections.abc import Callable, Mapping
from contextlib import closing
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from numpy.typing import NDArray

from lbds.acquire.virtual_rig.sharp_references import SharpReferences, sharp_path
from lbds.dataset import psf
from lbds.dataset.blur_measure import blur_estimates_sequence
from lbds.dataset.corners import projected_corners
from lbds.dataset.export.plans import (
    BLUR_WINDOW,
    DEFAULT_GRID,
    SequencePlan,
    blur_extents_px,
    kernel_size_of,
    motion_slice,
    run_attrs,
    sequence_name,
    split_camera,
    tile_trajectories,
)
from lbds.dataset.export.pool import BatchPool
from lbds.dataset.exposure_motion import (
    ExposureMotion,
    GyroTrack,
    grid_row_delays,
    interpolate_positions,
    plane_depths,
    robot_exposure_motion,
)
from lbds.dataset.rotation_bias import frames_window, without_mean_rate
from lbds.dataset.timeline import Timeline, iter_images
from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera
from lbds.schemas.errors import RecordingError
from lbds.schemas.recording.rotation_source import camera_rotation
from lbds.schemas.recording.streams import IMU_MESSAGE_TYPE

log = logging.getLogger(__name__)

#: Frames per batch of trajectories and corners.
GEOMETRY_FRAMES = 40

#: ``progress(what, done, total)``
Progress = Callable[[str, int, int], None]


def plan_robot(
    recording: Path,
    timeline: Timeline,
    name: str | None,
    grid: tuple[int, int] | None,
    progress: Progress | None,
    *,
    blur_estimates: bool = True,
    pool: BatchPool | None = None,
) -> SequencePlan:
    """The robot's plan, each frame's trajectories and corners computed in batches on ``pool``
    (None: here); ``blur_estimates`` False leaves the §3.3 estimates to the writing."""
    calibration = timeline.calibration
    camera, image_size = split_camera(calibration, recording)
    R_camera_body = np.asarray(calibration.get("R_camera_body", np.eye(3)), dtype=np.float64)
    notes: list[str] = []
    gyro, gyro_label = _gyro_track(recording, timeline, notes)
    mocap = timeline.motion.get("mocap")
    target = calibration.get("target")
    if target is None:
        notes.append("no target in the calibration: no ground-truth corners, depth unknown")
    if mocap is None:
        notes.append("no mocap: rotation-only PSFs, no ground-truth corners")
    centers = psf.tile_centers(image_size, grid or DEFAULT_GRID)
    delays = grid_row_delays(camera, centers)
    frames = timeline.frames
    last_row_s = float(camera.row_delay_s(image_size[1] - 1))  # the last row's exposure delay
    covered = (frames.t_exposure[:, 0] >= gyro.t[0]) & (
        frames.t_exposure[:, 1] + last_row_s <= gyro.t[-1]
    )
    index = np.flatnonzero(covered)
    geometry = RobotGeometry(
        camera, gyro, mocap, R_camera_body, centers, delays, target, image_size
    )
    batches = [index[i : i + GEOMETRY_FRAMES] for i in range(0, index.size, GEOMETRY_FRAMES)]
    jobs = ((geometry, frames.t_exposure[rows]) for rows in batches)
    paths, extents, corners = [], [], []
    for batch in (pool or BatchPool(1)).map_in_order(frame_geometry, jobs):
        paths.append(batch.paths)
        extents.append(batch.blur_px)
        corners.extend(batch.corners)
        if progress is not None:
            progress("PSFs", len(corners), len(index))
    if index.size == 0:
        raise RecordingError(
            f"{recording}: no frame's exposure lies within the {gyro_label}'s samples"
        )
    if index.size < len(frames.frame_id):
        notes.append(
            f"{len(frames.frame_id) - index.size} frames outside the {gyro_label}'s samples"
        )
    if camera.is_rolling_shutter:
        notes.append(
            f"rolling shutter ({camera.line_delay_s * 1e6:.2f} µs per row): each PSF grid row "
            "has its own exposure window; corners use the pose of their row"
        )
    notes.extend(frames.notes)
    path_array = np.concatenate(paths)
    t_exposure = frames.t_exposure[index]
    frame_ids = frames.frame_id[index]
    estimates = _robot_blur_estimates(recording, frame_ids, progress) if blur_estimates else None
    return SequencePlan(
        name=name or sequence_name(recording),
        recording=recording,
        frame_ids=frame_ids,
        t_exposure=t_exposure,
        paths=path_array,
        centers=centers,
        kernel_size=kernel_size_of(path_array),
        blur_px=np.concatenate(extents),
        blur_estimate_px=estimates,
        corners=corners,
        attrs=run_attrs(timeline, recording) | {"psf_reference": "mid_exposure"},
        motion=motion_slice(timeline, t_exposure),
        sync=timeline.sync,
        calibration=calibration,
        image_log_time_ns=frames.image_log_time_ns[index],
        skipped=len(frames.frame_id) - index.size + frames.left_out,
        sharp_file=_sharp_file(recording, frame_ids, notes),
        notes=notes,
    )


@dataclass(frozen=True)
class RobotGeometry:
    """What a robot frame's tile trajectories and corners are computed from (a worker's copy).

    Attributes:
        mocap: the timeline's mocap stream, or None (rotation-only PSFs, no corners).
        centers: (Gy, Gx, 2) tile centres; ``delays`` their rows' exposure delays (or None).
        target: the calibration's wall pattern, or None (no corners, depth unknown).
    """

    camera: Camera
    gyro: GyroTrack
    mocap: Mapping[str, NDArray[Any]] | None
    R_camera_body: FloatArray
    centers: FloatArray
    delays: FloatArray | None
    target: Mapping[str, Any] | None
    image_size: tuple[int, int]


@dataclass(frozen=True)
class FrameGeometry:
    """B frames' (B, S, P, 2) tile trajectories, (B,) blur extents and B corner sets (M, 2)."""

    paths: FloatArray
    blur_px: FloatArray
    corners: list[FloatArray]


def frame_geometry(geometry: RobotGeometry, t_exposure: FloatArray) -> FrameGeometry:
    """The trajectories, blur extents and corners of B frames.

    Args:
        t_exposure: (B, 2) the frames' exposure windows, seconds on the rig timeline.
    """
    g = geometry
    paths, corners = [], []
    for window in t_exposure:
        motion = robot_exposure_motion(
            window, gyro=g.gyro, mocap=g.mocap, R_camera_body=g.R_camera_body,
            row_delays_s=g.delays,
        )  # fmt: skip
        depth: FloatArray | None = None
        if motion.R_wc is not None and motion.p_wc is not None and g.target is not None:
            depth = _tile_depths(g.camera, motion, g.centers, g.target)
            pose_of_row = None
            if g.camera.is_rolling_shutter and g.mocap is not None:
                pose_of_row = _pose_of_row(g.camera, motion, g.gyro, g.mocap)
            corners.append(
                projected_corners(
                    g.camera, motion.R_wc, motion.p_wc, g.target, g.image_size,
                    pose_of_row=pose_of_row,
                )
            )  # fmt: skip
        else:
            corners.append(np.zeros((0, 2)))
        paths.append(tile_trajectories(g.camera, motion, g.centers, depth))
    stacked = np.stack(paths)
    return FrameGeometry(stacked, blur_extents_px(stacked), corners)


def _gyro_track(recording: Path, timeline: Timeline, notes: list[str]) -> tuple[GyroTrack, str]:
    """The camera's rotation over the run from the timeline's rotation source (the one rule:
    the FOG, else the 3DM-GX1, else the only ``sensor_msgs/msg/Imu`` topic, or the sync's),
    turned into camera axes by its ``R_camera_<stream>``: the FOG's integrated angles as they
    are, an IMU's rates less their mean over the frames' exposure span (the bias the sync
    removes too: :func:`~lbds.dataset.rotation_bias.gyro_bias` over the same span).

    Raises:
        RecordingError: no rotation source, or too few of its samples.
        CalibrationMissing: the calibration has no rotation for its axes.
    """
    source = timeline.rotation
    if source is None:
        raise RecordingError(
            f"{recording}: no FOG, 3DM-GX1 or {IMU_MESSAGE_TYPE} samples; nothing gives the "
            "camera's rotation"
        )
    R = camera_rotation(timeline.calibration, source, source=str(recording))
    data = timeline.motion.get(source.stream)
    if data is None or data["t"].size < 2:
        raise RecordingError(f"{recording}: fewer than two {source.label} samples")
    if source.kind == "fog":
        return GyroTrack.from_angles(data["t"], data["angle_rad"] @ R.T), source.label
    t = data["t"]
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, rates = t[keep], data["angular_velocity_rad_s"][keep] @ R.T
    window = frames_window(timeline.frames.t_exposure[:, 0], timeline.frames.t_exposure[:, 1])
    notes.append(
        f"rotation from {source.topic} (no FOG), its mean rate over the frames' span "
        f"({window[0]:.2f} … {window[1]:.2f} s) removed as its bias"
    )
    return GyroTrack.from_rates(t, without_mean_rate(t, rates, window_s=window)), source.label


def _sharp_file(recording: Path, frame_ids: NDArray[np.int64], notes: list[str]) -> Path | None:
    """``run.truth.sharp.h5`` beside a simulated run when it holds every exported frame."""
    path = sharp_path(recording)
    if not path.is_file():
        return None
    with closing(SharpReferences(path)) as references:
        missing = [int(f) for f in frame_ids if not references.has(int(f))]
    if missing:
        notes.append(f"{path.name} lacks {len(missing)} of the frames: no sharp references")
        return None
    notes.append(f"sharp references: {path.name} (rendered by lbds simulate at mid-exposure)")
    return path


def _tile_depths(
    camera: Camera, motion: ExposureMotion, centers: FloatArray, target: Mapping[str, Any]
) -> FloatArray:
    """(Gy * Gx,) the wall's depth along each tile centre's ray, each grid row from its own
    reference pose (a rolling shutter's rows); 1e9 where a ray misses the wall (rotation only
    there)."""
    u, v = np.asarray(target["axis_u_w"], float), np.asarray(target["axis_v_w"], float)
    rows = motion.per_row(centers.shape[0])
    depths = []
    for row, row_centers in zip(rows, centers, strict=True):
        R_wc = motion.R_wc if row.R_wc is None else row.R_wc
        p_wc = motion.p_wc if row.p_wc is None else row.p_wc
        depths.append(
            plane_depths(
                camera,
                R_wc,
                p_wc,
                row_centers,
                origin_w=target["origin_w"],
                normal_w=np.cross(u, v),
            )
        )
    depth = np.concatenate(depths)
    return np.where(np.isfinite(depth), depth, 1e9)


def _pose_of_row(
    camera: Camera,
    motion: ExposureMotion,
    gyro: GyroTrack,
    mocap: Mapping[str, NDArray[Any]],
) -> Callable[[FloatArray], tuple[FloatArray, FloatArray]]:
    """A rolling shutter's pose at the mid-exposure of image rows: the mid-exposure pose of row
    0 carried by the gyro (orientation) and the mocap positions (centre)."""
    assert motion.R_wc is not None
    R_mid = motion.R_wc
    mid = float(motion.t[len(motion.t) // 2])
    valid = mocap["tracking_valid"] & np.all(np.isfinite(mocap["position_m"]), axis=1)
    t_valid, p_valid = mocap["t"][valid], mocap["position_m"][valid]

    def pose(rows: FloatArray) -> tuple[FloatArray, FloatArray]:
        t = mid + camera.row_delay_s(rows)
        R = np.einsum("ij,mjk->mik", R_mid, gyro.relative(mid, t))
        return R, interpolate_positions(t, t_valid, p_valid)

    return pose


def _robot_blur_estimates(
    recording: Path, frame_ids: NDArray[np.int64], progress: Progress | None
) -> FloatArray:
    """The §3.3 estimate of each exported frame (:func:`block_estimates`), its images read
    :data:`BLUR_WINDOW` at a time."""
    wanted = {int(f) for f in frame_ids}
    estimates: list[FloatArray] = []
    block: list[NDArray[np.uint8]] = []
    for frame_id, image in iter_images(recording):
        if frame_id in wanted:
            block.append(image)
        if len(block) == BLUR_WINDOW:
            estimates.append(block_estimates(block))
            block = []
            if progress is not None:
                progress("blur estimates", len(estimates) * BLUR_WINDOW, len(frame_ids))
    estimates.append(block_estimates(block))
    return np.concatenate(estimates)


def block_estimates(images: list[NDArray[np.uint8]]) -> FloatArray:
    """(N,) the §3.3 estimate of N consecutive frames, measured over blocks of
    :data:`BLUR_WINDOW` (the thesis's; the last block may be shorter).

    OpenCV runs on one thread meanwhile: its sums (``meanStdDev``) then add in one order, so
    the estimates are the same bits in every process, whatever its threads (1e-11 apart else).
    """
    threads = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        estimates = [
            blur_estimates_sequence(np.stack(images[i : i + BLUR_WINDOW])).blur_px
            for i in range(0, len(images), BLUR_WINDOW)
        ]
    finally:
        cv2.setNumThreads(threads)
    return np.concatenate([np.zeros(0), *estimates]).astype(np.float64)
