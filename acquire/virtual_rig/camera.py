"""The virtual camera: when it exposes, and what each exposure records.

Exposure timing (thesis §4.2, §4.5.3): the camera timestamps an event (a trigger, or the start of
a free-running frame) on its own clock, and the exposure starts a fixed delay after that stamp.
A free-running camera's true frame rate may differ from its nominal one (the thesis found 14 fps
where 15 were configured). Images integrate the scene over the exposure along the true camera
trajectory (:mod:`lbds.acquire.virtual_rig.imaging`).
"""

from dataclasses import dataclass

import numpy as np

from lbds.acquire.virtual_rig import imaging
from lbds.acquire.virtual_rig.motion import Motion
from lbds.acquire.virtual_rig.scenarios import CameraModel
from lbds.acquire.virtual_rig.scenes import PlanarScene
from lbds.schemas.arrays import FloatArray

#: Image points (as fractions of width and height) at which the true blur extent is measured.
BLUR_GRID = (9, 7)


@dataclass(frozen=True)
class Exposure:
    """One frame's timing on the true (host) timeline, seconds from the run's origin."""

    frame_id: int
    stamp_s: float
    start_s: float
    end_s: float
    reference: bool = False  # a sharp reference frame of a rail set (cart at rest)
    trigger_index: int = -1  # trigger position k of a rail set, -1 when free-running


def free_running(camera: CameraModel, *, first_stamp_s: float, until_s: float) -> list[Exposure]:
    """Exposures of a free-running camera at its true frame rate."""
    n = int(np.floor((until_s - first_stamp_s - camera.exposure_delay_s - camera.exposure_s)
                     * camera.true_fps)) + 1  # fmt: skip
    stamps = first_stamp_s + np.arange(max(n, 0)) / camera.true_fps
    return [
        Exposure(i, s, s + camera.exposure_delay_s, s + camera.exposure_delay_s + camera.exposure_s)
        for i, s in enumerate(stamps)
    ]


def triggered(
    camera: CameraModel, triggers_s: FloatArray, *, reference: list[bool], index: list[int]
) -> list[Exposure]:
    """Exposures of an externally triggered camera (stamp = trigger reception)."""
    return [
        Exposure(
            i,
            float(t),
            float(t) + camera.exposure_delay_s,
            float(t) + camera.exposure_delay_s + camera.exposure_s,
            reference=ref,
            trigger_index=k,
        )
        for i, (t, ref, k) in enumerate(zip(triggers_s, reference, index, strict=True))
    ]


def blur_grid_pixels(camera: CameraModel) -> FloatArray:
    """(P, 2) pixel positions of the blur-measuring grid, from corner to corner."""
    gx, gy = BLUR_GRID
    xs = np.linspace(0, camera.width - 1, gx)
    ys = np.linspace(0, camera.height - 1, gy)
    return np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)


def exposure_poses(
    motion: Motion,
    scene: PlanarScene,
    camera: CameraModel,
    exposure: Exposure,
    *,
    max_step_px: float = 0.8,
    max_substeps: int = 256,
) -> tuple[FloatArray, FloatArray]:
    """Sub-poses that integrate the exposure: midpoints of S equal sub-intervals.

    S is chosen so that no image point moves more than ``max_step_px`` between sub-poses.

    Returns:
        R_wc (S, 3, 3) and p_wc (S, 3).
    """
    duration = exposure.end_s - exposure.start_s
    coarse_t = np.linspace(exposure.start_s, exposure.end_s, max(3, int(duration * 1000) + 1))
    p, r = motion.pose(coarse_t)
    size = (camera.width, camera.height)
    path_px = imaging.max_displacement_px(camera.camera_matrix, size, scene, r, p) * (
        coarse_t.size - 1
    )
    steps = int(np.clip(np.ceil(path_px / max_step_px) + 1, 2, max_substeps))
    t = exposure.start_s + (np.arange(steps) + 0.5) / steps * duration
    p, r = motion.pose(t)
    return r, p


def true_blur_px(
    motion: Motion, scene: PlanarScene, camera: CameraModel, exposure: Exposure
) -> float:
    """The frame's largest blur extent: the widest pixel trajectory over the image grid."""
    t = np.linspace(exposure.start_s, exposure.end_s, 65)
    p, r = motion.pose(t)
    paths = imaging.pixel_trajectories(
        scene, camera.camera_matrix, r, p, blur_grid_pixels(camera), reference_index=32
    )
    return float(imaging.blur_extent_px(paths).max())
