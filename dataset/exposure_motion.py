"""The camera's motion during each exposure, from the synchronised motion streams (pure numpy).

These functions turn the samples of :class:`lbds.dataset.timeline.Timeline` into what
:func:`lbds.dataset.psf.psf_grid` takes: rotations (and translations) of S sub-instants of one
exposure relative to a *reference instant* (thesis §2.3.1, §2.4).

* The robot (:func:`robot_exposure_motion`): the rotation from the FOG's rates (600 Hz, the most
  precise rotation sensor of the rig), the translation from the mocap positions, the absolute
  orientation (which the PSF does not need, but the scene depth and the projected corners do)
  from the mocap orientations carried to the instant by the FOG (:func:`camera_orientations`).
  The reference instant is mid-exposure.
* The rail (:func:`rail_exposure_motion`): a pure translation along the rail's direction, from
  the encoder; the reference is the cart's position when the sharp reference frame of the same
  trigger position was taken, so the kernel maps the sharp frame onto the blurred one.

Rolling shutter (``Camera.line_delay_s`` > 0): ``t_exposure`` is row 0's window and row ``y``
exposes ``Camera.row_delay_s(y)`` later. Given the delays of the PSF grid's rows
(:func:`grid_row_delays`), both functions also return each grid row's own motion
(``ExposureMotion.rows``), relative to the row's own reference, as
:func:`lbds.dataset.psf.psf_grid` takes it stacked.

Conventions as in :mod:`lbds.dataset.psf`; ``R_wc`` (3, 3) maps camera axes to world axes and
``p_wc`` (3,) is the camera centre in the world (mocap) frame.
"""

# K, R are matrices, as in the thesis.
# ruff: noqa: N803, N806

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation, Slerp

from lbds.dataset import psf
from lbds.dataset.quaternions import cumulative_rotations
from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera
from lbds.schemas.errors import InputError

#: Sub-instants per exposure (odd, so the middle one is mid-exposure).
SUB_INSTANTS = 65
#: Mocap samples within this of an instant carry its orientation (± seconds).
ORIENTATION_WINDOW_S = 0.1
#: A mocap orientation further than this from the robust mean of its window is a glitch.
ORIENTATION_OUTLIER_RAD = np.deg2rad(0.5)


@dataclass(frozen=True)
class ExposureMotion:
    """One exposure's motion, as :func:`lbds.dataset.psf.psf_grid` takes it.

    Attributes:
        t: (S,) the sub-instants, seconds on the rig timeline.
        rotations_c0: (S, 3, 3) camera orientation relative to the reference instant.
        translations_c0: (S, 3) camera centre relative to the reference, in reference camera
            axes, metres; None where unknown (rotation only).
        R_wc: (3, 3) the camera's orientation at the reference instant, or None.
        p_wc: (3,) its centre at the reference instant, or None.
        rows: a rolling shutter's grid rows: row i's motion over its own window (its own
            reference instant and pose); empty for a global shutter (every row is this one).
    """

    t: FloatArray
    rotations_c0: FloatArray
    translations_c0: FloatArray | None
    R_wc: FloatArray | None
    p_wc: FloatArray | None
    rows: tuple["ExposureMotion", ...] = ()

    def per_row(self, n_rows: int) -> tuple["ExposureMotion", ...]:
        """The motion of each of ``n_rows`` grid rows (this one ``n_rows`` times without rows)."""
        if not self.rows:
            return (self,) * n_rows
        if len(self.rows) != n_rows:
            raise InputError(f"the motion has {len(self.rows)} grid rows, not {n_rows}")
        return self.rows

    def stacked(self) -> tuple[FloatArray, FloatArray | None]:
        """``rotations_c0`` and ``translations_c0`` as :func:`lbds.dataset.psf.psf_grid` takes
        them: (S, 3, 3) and (S, 3) without rows, (Gy, S, 3, 3) and (Gy, S, 3) with them
        (translations None unless every row has one)."""
        if not self.rows:
            return self.rotations_c0, self.translations_c0
        rotations = np.stack([row.rotations_c0 for row in self.rows])
        translations = [row.translations_c0 for row in self.rows]
        if any(t is None for t in translations):
            return rotations, None
        return rotations, np.stack(translations)  # type: ignore[arg-type]


@dataclass(frozen=True)
class GyroTrack:
    """The camera's orientation integrated from gyro rates once for a whole run.

    Each step between samples is the exact rotation of the step's mean rate (trapezoid rule, as
    :func:`lbds.dataset.psf.rotations_from_rates`); between samples the orientation is slerped.
    Relative rotations between any two instants then cost no integration.

    Attributes:
        t: (G,) sample times, seconds, strictly increasing.
        orientation: (G,) the camera's orientation at each sample in the camera axes of ``t[0]``.
    """

    t: FloatArray
    orientation: Rotation
    _slerp: Slerp = field(init=False, repr=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "_slerp", Slerp(self.t, self.orientation))

    @classmethod
    def from_rates(cls, t: ArrayLike, omega_c: ArrayLike) -> "GyroTrack":
        """Args: t (G,) strictly increasing seconds; omega_c (G, 3) rates in camera axes.

        Raises:
            InputError: fewer than two samples (nothing to integrate between).
        """
        times = np.asarray(t, dtype=np.float64)
        w = np.asarray(omega_c, dtype=np.float64)
        if len(times) < 2:
            raise InputError(f"{len(times)} gyro sample(s): at least 2 are needed to integrate")
        steps = 0.5 * (w[1:] + w[:-1]) * np.diff(times)[:, None]
        return cls(times, cumulative_rotations(steps))

    @classmethod
    def from_angles(cls, t: ArrayLike, angle_c: ArrayLike) -> "GyroTrack":
        """From a FOG's integrated angles: each step is the difference of two samples' angles
        (the FOG's own increment; no rate is differentiated and integrated back).

        Args:
            t: (G,) seconds, sorted (a repeated time keeps its first sample).
            angle_c: (G, 3) integrated angles about the camera's axes, rad.

        Raises:
            InputError: fewer than two distinct times.
        """
        times = np.asarray(t, dtype=np.float64)
        angles = np.asarray(angle_c, dtype=np.float64)
        keep = np.concatenate([[True], np.diff(times) > 0])
        times, angles = times[keep], angles[keep]
        if len(times) < 2:
            raise InputError(f"{len(times)} gyro sample(s): at least 2 are needed to integrate")
        return cls(times, cumulative_rotations(np.diff(angles, axis=0)))

    def covers(self, t_s: ArrayLike) -> bool:
        values = np.asarray(t_s, dtype=np.float64)
        return bool(values.min() >= self.t[0] and values.max() <= self.t[-1])

    def relative(self, t_ref_s: float, t_eval_s: ArrayLike) -> FloatArray:
        """(S, 3, 3) the orientation at each ``t_eval_s`` in the camera axes of ``t_ref_s``.

        Raises:
            InputError: an instant outside the samples.
        """
        t_eval = np.atleast_1d(np.asarray(t_eval_s, dtype=np.float64))
        if not self.covers(np.append(t_eval, t_ref_s)):
            raise InputError(
                f"instants outside the gyro samples [{self.t[0]:.6f}, {self.t[-1]:.6f}] s"
            )
        at = self._slerp(np.append(t_eval, t_ref_s))
        return (at[-1].inv() * at[:-1]).as_matrix()


def sub_instants(t_exposure: ArrayLike, samples: int = SUB_INSTANTS) -> FloatArray:
    """(S,) evenly spaced instants from exposure start to end (the middle one mid-exposure)."""
    start, end = (float(v) for v in np.asarray(t_exposure, dtype=np.float64))
    return np.linspace(start, end, samples)


def grid_row_delays(camera: Camera, centers: ArrayLike) -> FloatArray | None:
    """Exposure delay of each PSF grid row after row 0, or None for a global shutter.

    Args:
        camera: the camera (``line_delay_s``).
        centers: (Gy, Gx, 2) tile centres (x, y) (:func:`lbds.dataset.psf.tile_centers`).

    Returns:
        (Gy,) ``camera.row_delay_s`` of each grid row's centre line, seconds; None when
        ``camera.line_delay_s`` is 0.
    """
    if not camera.is_rolling_shutter:
        return None
    return camera.row_delay_s(np.asarray(centers, dtype=np.float64)[:, 0, 1])


def interpolate_positions(t_query: ArrayLike, t: ArrayLike, positions: ArrayLike) -> FloatArray:
    """Positions (T, 3) at ``t`` → (Q, 3) at ``t_query``, linear (held beyond the ends)."""
    tq = np.asarray(t_query, dtype=np.float64)
    ts = np.asarray(t, dtype=np.float64)
    p = np.asarray(positions, dtype=np.float64)
    return np.column_stack([np.interp(tq, ts, p[:, k]) for k in range(3)])


def camera_orientations(
    t_query: ArrayLike,
    *,
    mocap_t: ArrayLike,
    orientation_xyzw: ArrayLike,
    valid: ArrayLike,
    R_camera_body: ArrayLike,
    gyro: GyroTrack,
    window_s: float = ORIENTATION_WINDOW_S,
) -> tuple[FloatArray, NDArray[np.int64]]:
    """The camera's absolute orientation at instants, from mocap carried by the gyro.

    Each valid mocap sample within ``window_s`` of an instant gives one estimate of ``R_wc`` at
    that instant: its own orientation (rigid body → camera by ``R_camera_body``) rotated on by
    the gyro's relative rotation between the two instants. The estimates' robust mean (glitches
    such as marker swaps, §4.4, rejected) averages the mocap's noise down.

    Args:
        t_query: (Q,) instants, seconds.
        mocap_t: (T,) mocap sample times; ``orientation_xyzw`` (T, 4) rigid body → world;
            ``valid`` (T,) its tracking-valid flags.
        R_camera_body: (3, 3) rigid-body axes → camera axes.
        gyro: the gyro's orientation track.
        window_s: half-width of the window of mocap samples per instant.

    Returns:
        ``R_wc`` (Q, 3, 3) (NaN where no sample is near) and the number of samples used (Q,).
    """
    tq = np.atleast_1d(np.asarray(t_query, dtype=np.float64))
    tm = np.asarray(mocap_t, dtype=np.float64)
    q = np.asarray(orientation_xyzw, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool) & np.all(np.isfinite(q), axis=1)
    tm, q = tm[ok], q[ok]
    R_bc = np.asarray(R_camera_body, dtype=np.float64).T
    out = np.full((tq.size, 3, 3), np.nan)
    used = np.zeros(tq.size, dtype=np.int64)
    lo_t, hi_t = gyro.t[0], gyro.t[-1]
    for i, t in enumerate(tq):
        near = np.flatnonzero((np.abs(tm - t) <= window_s) & (tm >= lo_t) & (tm <= hi_t))
        if near.size == 0 or not lo_t <= t <= hi_t:
            continue
        relative = gyro.relative(float(t), tm[near])  # each mocap instant in the axes of t
        R_wc_k = Rotation.from_quat(q[near]).as_matrix() @ R_bc
        estimates = Rotation.from_matrix(R_wc_k @ np.transpose(relative, (0, 2, 1)))
        keep = _inliers(estimates)
        out[i] = estimates[keep].mean().as_matrix()
        used[i] = int(keep.sum())
    return out, used


def _inliers(estimates: Rotation) -> NDArray[np.bool_]:
    """Estimates within :data:`ORIENTATION_OUTLIER_RAD` of their robust (medoid-seeded) mean."""
    n = len(estimates)
    if n <= 2:
        return np.ones(n, dtype=bool)
    rotvecs = estimates.as_rotvec()
    centre = Rotation.from_rotvec(np.median(rotvecs, axis=0))
    angles = (centre.inv() * estimates).magnitude()
    keep = angles <= max(ORIENTATION_OUTLIER_RAD, 3.0 * float(np.median(angles)))
    mean = estimates[keep].mean()
    keep = (mean.inv() * estimates).magnitude() <= ORIENTATION_OUTLIER_RAD
    return keep if keep.any() else np.ones(n, dtype=bool)


def robot_exposure_motion(
    t_exposure: ArrayLike,
    *,
    gyro: GyroTrack,
    mocap: Mapping[str, NDArray[Any]] | None,
    R_camera_body: ArrayLike,
    samples: int = SUB_INSTANTS,
    row_delays_s: ArrayLike | None = None,
) -> ExposureMotion:
    """One robot exposure: gyro rotation, mocap translation and pose, reference mid-exposure.

    Args:
        t_exposure: (2,) exposure start and end, seconds (row 0's window).
        gyro: the gyro's orientation track (:class:`GyroTrack`).
        mocap: the timeline's mocap stream (``t``, ``position_m``, ``orientation_xyzw``,
            ``tracking_valid``), or None (rotation only, no pose).
        R_camera_body: (3, 3) rigid-body axes → camera axes.
        samples: S, sub-instants.
        row_delays_s: (Gy,) a rolling shutter's delay of each grid row after row 0
            (:func:`grid_row_delays`), or None: the motion's ``rows`` are then row i's window
            ``t_exposure + row_delays_s[i]``, each referenced to its own mid-exposure and
            pose (carried from the mid-exposure pose by the gyro).

    Raises:
        InputError: the exposure (or a row's window) lies outside the gyro's samples.
    """
    t = sub_instants(t_exposure, samples)
    mid = float(t[samples // 2])
    rotations = gyro.relative(mid, t)
    delays = None if row_delays_s is None else np.atleast_1d(np.asarray(row_delays_s, float))
    R_wc: FloatArray | None = None
    p_mid: FloatArray | None = None
    positions_of = None
    if mocap is not None and mocap["t"].size >= 2:
        valid = mocap["tracking_valid"] & np.all(np.isfinite(mocap["position_m"]), axis=1)
        R_wcs, used = camera_orientations(
            [mid],
            mocap_t=mocap["t"],
            orientation_xyzw=mocap["orientation_xyzw"],
            valid=valid,
            R_camera_body=R_camera_body,
            gyro=gyro,
        )
        if used[0] > 0 and valid.sum() >= 2:
            t_valid, p_valid = mocap["t"][valid], mocap["position_m"][valid]
            R_wc = R_wcs[0]

            def positions_of(times: FloatArray) -> FloatArray:
                return interpolate_positions(times, t_valid, p_valid)

    translations = None
    if R_wc is not None and positions_of is not None:
        positions = positions_of(t)
        p_mid = positions[samples // 2]
        translations = (positions - p_mid) @ R_wc  # R_wcᵀ (p_s − p_mid), as row vectors
    rows: list[ExposureMotion] = []
    for delay in () if delays is None else delays:
        t_row = t + float(delay)
        mid_row = mid + float(delay)
        rotations_row = gyro.relative(mid_row, t_row)
        if R_wc is None or positions_of is None:
            rows.append(ExposureMotion(t_row, rotations_row, None, None, None))
            continue
        R_row = R_wc @ gyro.relative(mid, [mid_row])[0]
        positions = positions_of(t_row)
        p_row = positions[samples // 2]
        rows.append(ExposureMotion(t_row, rotations_row, (positions - p_row) @ R_row, R_row, p_row))
    return ExposureMotion(t, rotations, translations, R_wc, p_mid, tuple(rows))


def rail_exposure_motion(
    t_exposure: ArrayLike,
    *,
    rail_t: ArrayLike,
    position_m: ArrayLike,
    reference_position_m: float,
    direction_camera: ArrayLike,
    samples: int = SUB_INSTANTS,
    row_delays_s: ArrayLike | None = None,
) -> ExposureMotion:
    """One rail exposure: the cart's travel along the rail relative to the sharp reference.

    Args:
        t_exposure: (2,) exposure start and end, seconds (row 0's window).
        rail_t, position_m: (T,) the encoder's times and positions along the rail, metres.
        reference_position_m: the cart's position during the sharp reference frame.
        direction_camera: (3,) the rail's direction of travel in camera axes.
        samples: S, sub-instants.
        row_delays_s: (Gy,) a rolling shutter's delay of each grid row after row 0, or None;
            the motion's ``rows`` are then the travel over each row's window (all relative to
            the same sharp reference).
    """
    rail_times = np.asarray(rail_t, float)
    rail_positions = np.asarray(position_m, float)
    direction = np.asarray(direction_camera, dtype=np.float64)
    direction = direction / np.linalg.norm(direction)
    rotations = np.broadcast_to(np.eye(3), (samples, 3, 3)).copy()

    def motion(t: FloatArray) -> ExposureMotion:
        travel = np.interp(t, rail_times, rail_positions)
        translations = (travel - reference_position_m)[:, None] * direction[None]
        return ExposureMotion(t, rotations, translations, None, None)

    t = sub_instants(t_exposure, samples)
    delays = () if row_delays_s is None else np.atleast_1d(np.asarray(row_delays_s, float))
    rows = tuple(motion(t + float(delay)) for delay in delays)
    whole = motion(t)
    return ExposureMotion(whole.t, rotations, whole.translations_c0, None, None, rows)


def plane_depths(
    camera: Camera | ArrayLike,
    R_wc: ArrayLike,
    p_wc: ArrayLike,
    pixels: ArrayLike,
    *,
    origin_w: ArrayLike,
    normal_w: ArrayLike,
) -> FloatArray:
    """Depth (z in camera axes, metres) of a plane along the rays of pixels.

    Args:
        camera: the :class:`~lbds.schemas.camera.Camera` (pixels in its distorted image), or a
            (3, 3) pinhole ``K``; ``R_wc`` (3, 3) and ``p_wc`` (3,) the camera pose.
        pixels: (P, 2) pixel (x, y).
        origin_w, normal_w: (3,) a point of the plane and its normal, world.

    Returns:
        (P,) depths; NaN where a ray is parallel to the plane or meets it behind the camera.
    """
    xy = np.asarray(pixels, dtype=np.float64)
    cam = psf.as_camera(camera)
    if cam.lens_model == "fisheye" or cam.is_distorted:
        rays_c = cam.unproject(xy)
        with np.errstate(divide="ignore", invalid="ignore"):
            rays_c = rays_c / rays_c[:, 2:]  # z = 1, so the ray's scale is the depth
    else:
        rays_c = np.column_stack([xy, np.ones(len(xy))]) @ np.linalg.inv(cam.camera_matrix).T
    rays_w = rays_c @ np.asarray(R_wc, float).T
    n = np.asarray(normal_w, dtype=np.float64)
    along = rays_w @ n
    with np.errstate(divide="ignore", invalid="ignore"):
        depth = ((np.asarray(origin_w, float) - np.asarray(p_wc, float)) @ n) / along
    depth[~np.isfinite(depth) | (depth <= 0)] = np.nan
    return depth
