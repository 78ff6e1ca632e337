"""The virtual camera: when it exposes, and what each exposure records.

Exposure timing (thesis §4.2, §4.5.3): the camera timestamps an event (a trigger, or the start of
a free-running frame) on its own clock, and the exposure starts a fixed delay after that stamp.
A free-running camera's true frame rate may differ from its nominal one (the thesis found 14 fps
where 15 were configured). Images integrate the scene over the exposure along the true camera
trajectory (:mod:`lbds.acquire.virtual_rig.imaging`), through the camera's lens
(:mod:`lbds.acquire.virtual_rig.raycast`).

Rolling shutter (``CameraModel.readout_s`` > 0): an exposure's ``start_s``/``end_s`` are row 0's;
row ``y`` is exposed over the same window delayed by ``y · line_delay_s``.
"""

# R and p are the thesis's pose matrices and vectors.
# ruff: noqa: N806

from dataclasses import dataclass

import numpy as np

from lbds.acquire.virtual_rig import imaging, raycast
from lbds.acquire.virtual_rig.motion import Motion
from lbds.acquire.virtual_rig.scenarios import CameraModel
from lbds.acquire.virtual_rig.scenes import PlanarScene
from lbds.schemas.arrays import FloatArray, IntArray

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

    S is chosen so that no image point moves more than ``max_step_px`` between sub-poses (a
    global shutter's; :func:`exposure_row_poses` gives a rolling shutter's).

    Returns:
        R_wc (S, 3, 3) and p_wc (S, 3).
    """
    duration = exposure.end_s - exposure.start_s
    coarse_t = np.linspace(exposure.start_s, exposure.end_s, max(3, int(duration * 1000) + 1))
    p, r = motion.pose(coarse_t)
    path_px = imaging.max_displacement_px(camera.true_camera(), camera.image_size, scene, r, p) * (
        coarse_t.size - 1
    )
    steps = int(np.clip(np.ceil(path_px / max_step_px) + 1, 2, max_substeps))
    t = exposure.start_s + (np.arange(steps) + 0.5) / steps * duration
    p, r = motion.pose(t)
    return r, p


#: Thickest band of rows that shares its sub-poses under a rolling shutter.
MAX_BAND_ROWS = 64


def exposure_row_poses(
    motion: Motion,
    scene: PlanarScene,
    camera: CameraModel,
    exposure: Exposure,
    *,
    max_step_px: float = 0.8,
    max_substeps: int = 256,
    max_row_error_px: float = 0.1,
) -> tuple[FloatArray, FloatArray, IntArray]:
    """Sub-poses of every band of rows under a rolling shutter (one band for a global one).

    Band ``n`` (rows ``row_edges[n]`` to ``row_edges[n + 1]``) is exposed from ``start_s`` plus
    its middle row's delay; its S sub-poses are the midpoints of S equal sub-intervals of that
    window. Bands are a power of two rows thick (at most :data:`MAX_BAND_ROWS`), thin enough
    that no image point of a band moves more than ``max_row_error_px`` between its first or last
    row's window and the band's own; S is chosen as in :func:`exposure_poses`.

    Returns:
        R_wc (S, N, 3, 3), p_wc (S, N, 3) and row_edges (N + 1,).
    """
    if camera.readout_s <= 0.0:
        r, p = exposure_poses(
            motion, scene, camera, exposure, max_step_px=max_step_px, max_substeps=max_substeps
        )
        return r[:, None], p[:, None], np.array([0, camera.height])
    duration = exposure.end_s - exposure.start_s
    end = exposure.end_s + camera.readout_s
    coarse_t = np.linspace(exposure.start_s, end, max(3, int((end - exposure.start_s) * 1000) + 1))
    p, r = motion.pose(coarse_t)
    step_px = imaging.max_displacement_px(camera.true_camera(), camera.image_size, scene, r, p)
    speed_px_s = step_px / (coarse_t[1] - coarse_t[0])
    steps = int(np.clip(np.ceil(speed_px_s * duration / max_step_px) + 1, 2, max_substeps))
    drift_px_per_row = speed_px_s * camera.line_delay_s
    rows = MAX_BAND_ROWS
    while rows > 1 and drift_px_per_row * rows / 2 > max_row_error_px:
        rows //= 2
    edges = np.append(np.arange(0, camera.height, rows), camera.height)
    middle_rows = (edges[:-1] + edges[1:] - 1) / 2
    t = (
        exposure.start_s
        + middle_rows[None, :] * camera.line_delay_s
        + ((np.arange(steps) + 0.5) / steps * duration)[:, None]
    )  # (S, N)
    p, r = motion.pose(t.ravel())
    return r.reshape(*t.shape, 3, 3), p.reshape(*t.shape, 3), edges


def render_irradiance(
    motion: Motion, scene: PlanarScene, camera: CameraModel, exposure: Exposure
) -> imaging.Image:
    """The frame's irradiance (H, W) float32, integrated over its exposure through the lens.

    A pinhole global-shutter camera warps whole frames (:func:`imaging.render_exposure`);
    a lens or a rolling shutter casts each pixel's ray (:func:`raycast.render_bands`).
    """
    true = camera.true_camera()
    if true.lens_model == "pinhole" and not true.is_rolling_shutter:
        r, p = exposure_poses(motion, scene, camera, exposure)
        return imaging.render_exposure(scene, camera.camera_matrix, camera.image_size, r, p)
    R, p, edges = exposure_row_poses(motion, scene, camera, exposure)
    return raycast.render_bands(scene, true, R, p, edges)


def true_blur_px(
    motion: Motion, scene: PlanarScene, camera: CameraModel, exposure: Exposure
) -> float:
    """The frame's largest blur extent: the widest pixel trajectory over the image grid.

    Each grid point follows its own row's window (rolling shutter) through the true lens.
    """
    true = camera.true_camera()
    grid = blur_grid_pixels(camera)
    if not true.is_rolling_shutter:
        t = np.linspace(exposure.start_s, exposure.end_s, 65)
        p, r = motion.pose(t)
        paths = imaging.pixel_trajectories(scene, true, r, p, grid, reference_index=32)
        return _widest(imaging.blur_extent_px(paths))
    extents = []
    for y in np.unique(grid[:, 1]):
        delay = float(true.row_delay_s(y))
        t = np.linspace(exposure.start_s + delay, exposure.end_s + delay, 65)
        p, r = motion.pose(t)
        paths = imaging.pixel_trajectories(
            scene, true, r, p, grid[grid[:, 1] == y], reference_index=32
        )
        extents.append(imaging.blur_extent_px(paths))
    return _widest(np.concatenate(extents))


def _widest(extents: FloatArray) -> float:
    """The largest extent, ignoring grid points whose rays miss the plane (0 if all do)."""
    seen = extents[np.isfinite(extents)]
    return float(seen.max()) if seen.size else 0.0
