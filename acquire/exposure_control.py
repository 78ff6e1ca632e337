"""The adaptive exposure's control law (pure numpy): recent angular rates → exposure and gain.

The adaptive exposure of ``lbds record`` (thesis §6.2) shortens the camera's exposure while the
rig turns fast, so that the blur a frame is predicted to have stays under ``MAX_BLUR_PX``, and
raises the gain to keep the image as bright as at the nominal exposure. This module is the law;
:mod:`lbds.acquire.adaptive_exposure` feeds it the gyro samples the recorder receives and applies
its answer through the camera backend.

The prediction (:func:`pixel_speeds_px_s`): a camera turning at ``ω`` (rad/s, camera axes) moves
the image of a static point at pixel ``p`` with the speed of its ray's direction ``−ω × d``
carried through the lens (:class:`lbds.schemas.camera.Camera`); at the principal point of a
pinhole this is ``f · |ω_perp|`` (``ω_perp`` the part of ``ω`` across the optical axis), towards
the corners the roll about the optical axis adds up to ``r · |ω_z|``. The speed of a window is the
largest over a 3 × 3 grid of image points (corners, edge middles, centre) and over the window's
samples; the predicted blur of an exposure ``T`` is that speed × ``T``, an upper bound of the blur
extent while the rate stays within the window's.

Neglected, and why the exposure aims at ``headroom`` × ``MAX_BLUR_PX`` rather than at the limit:

* translation: the camera's own movement (forward walk, bounce) blurs near objects; on SensoRHex at
  48 cm/s and about 1.5 m from the wall it adds at most a few pixels at 30 ms, a pixel at 10 ms;
* the rate changing between the window and the exposure (the control latency: gyro samples →
  recorder → camera → the next frame that starts exposing; a touchdown of the walking robot
  excites 5–9 Hz body oscillations that rise within 15 ms);
* rolling shutter (rows exposed at different times see different rates) and lens distortion's
  effect on the blur beyond the projected ray speed, which the lens model does include.
"""

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from lbds.schemas.arrays import FloatArray
from lbds.schemas.camera import Camera
from lbds.schemas.errors import InputError

#: Image points (fractions of width and height) whose speeds bound the frame's blur.
GRID_FRACTIONS = (0.0, 0.5, 1.0)
#: Small rotation (rad) of the finite difference that carries a ray's motion through the lens.
_STEP_RAD = 1e-4
#: What the exposure aims at, as a fraction of the blur limit (the neglected terms above).
DEFAULT_HEADROOM = 0.8


@dataclass(frozen=True)
class ExposureLimits:
    """What the controller may set.

    Attributes:
        nominal_s: the rig file's exposure, as the camera applied it at open: the longest the
            controller sets (a calm rig records as it would without adaptive exposure).
        min_s, max_s: the camera's exposure range.
        nominal_gain_db: the gain at the nominal exposure.
        gain_range_db: the camera's gain range, or None when it has no gain to compensate with.
    """

    nominal_s: float
    min_s: float
    max_s: float
    nominal_gain_db: float = 0.0
    gain_range_db: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if not (0.0 < self.min_s <= self.max_s and self.nominal_s > 0.0):
            raise InputError(
                f"exposure limits: need 0 < min ≤ max and nominal > 0, got min {self.min_s}, "
                f"max {self.max_s}, nominal {self.nominal_s} s"
            )
        if self.gain_range_db is not None and not self.gain_range_db[0] <= self.gain_range_db[1]:
            raise InputError(f"exposure limits: gain range {self.gain_range_db} is empty")

    @property
    def longest_s(self) -> float:
        """The longest exposure the controller sets: the nominal one, within the range."""
        return min(max(self.nominal_s, self.min_s), self.max_s)


@dataclass(frozen=True)
class ExposureSetting:
    """The controller's answer for the next frames.

    Attributes:
        exposure_s: the exposure to set.
        gain_db: the gain to set, None where the camera has none.
        speed_px_s: the window's largest predicted image speed.
        predicted_blur_px: ``speed_px_s × exposure_s``.
    """

    exposure_s: float
    gain_db: float | None
    speed_px_s: float
    predicted_blur_px: float


def grid_pixels(camera: Camera) -> FloatArray:
    """(9, 2) pixels of the 3 × 3 grid (corners, edge middles, centre) of the camera's image.

    Raises:
        InputError: the camera has no image size.
    """
    if camera.image_size is None:
        raise InputError("the camera model has no image_size; the controller needs the image's")
    width, height = camera.image_size
    xs = np.array(GRID_FRACTIONS) * (width - 1)
    ys = np.array(GRID_FRACTIONS) * (height - 1)
    return np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)


def pixel_speeds_px_s(
    rates_rad_s: ArrayLike, camera: Camera, *, pixels: ArrayLike | None = None
) -> FloatArray:
    """Image speed of each angular rate: the largest over ``pixels`` (default: :func:`grid_pixels`).

    Args:
        rates_rad_s: (N, 3) angular velocity of the camera in its own axes, rad/s.
        camera: the lens and intrinsics.
        pixels: (P, 2) image points to take the largest speed over.

    Returns:
        (N,) px/s; pixels whose rays leave the lens's field are ignored.
    """
    rates = np.asarray(rates_rad_s, dtype=np.float64).reshape(-1, 3)
    points = grid_pixels(camera) if pixels is None else np.asarray(pixels, dtype=np.float64)
    rays = camera.unproject(points)  # (P, 3)
    at, _ = camera.project(rays)
    norm = np.linalg.norm(rates, axis=1)  # (N,)
    axis = rates / np.where(norm > 0.0, norm, 1.0)[:, None]
    # A static point's ray in the turning camera moves as d' = -ω × d; one small step of it.
    moved = rays[None] - _STEP_RAD * np.cross(axis[:, None, :], rays[None])  # (N, P, 3)
    to, _ = camera.project(moved)
    step_px = np.linalg.norm(to - at[None], axis=-1)  # (N, P), px per _STEP_RAD
    step_px = np.where(np.isfinite(step_px), step_px, 0.0)
    return np.asarray(step_px.max(axis=1) / _STEP_RAD * norm, dtype=np.float64)


def compensating_gain_db(
    exposure_s: float,
    *,
    nominal_s: float,
    nominal_gain_db: float,
    gain_range_db: tuple[float, float] | None,
) -> float | None:
    """The gain that keeps the brightness of the nominal exposure: ``+ 20 log10(nominal / T)``.

    Bounded by the camera's gain range; None where the camera has no gain.
    """
    if gain_range_db is None:
        return None
    wanted = nominal_gain_db + 20.0 * math.log10(nominal_s / exposure_s)
    return float(min(max(wanted, gain_range_db[0]), gain_range_db[1]))


def exposure_for_rates(
    rates_rad_s: ArrayLike,
    *,
    camera: Camera,
    max_blur_px: float,
    limits: ExposureLimits,
    headroom: float = DEFAULT_HEADROOM,
) -> ExposureSetting:
    """The exposure and gain for the next frames from a window of recent angular rates.

    The exposure is ``headroom · max_blur_px / speed`` for the window's largest image speed
    (module docstring), bounded by the camera's range and never longer than the nominal
    exposure; the gain compensates the shortening (:func:`compensating_gain_db`). An empty
    window (no gyro sample yet) keeps the nominal exposure.

    Args:
        rates_rad_s: (N, 3) angular velocities in camera axes over the window, rad/s.
        camera: the lens and intrinsics.
        max_blur_px: the blur the frames should stay under, px.
        limits: the camera's ranges and the nominal exposure and gain.
        headroom: the fraction of ``max_blur_px`` the exposure aims at, in (0, 1].

    Raises:
        InputError: ``max_blur_px`` not positive, ``headroom`` outside (0, 1], rates not (N, 3).
    """
    if not (math.isfinite(max_blur_px) and max_blur_px > 0.0):
        raise InputError(f"max blur {max_blur_px!r} px: give a positive number of pixels")
    if not 0.0 < headroom <= 1.0:
        raise InputError(f"headroom {headroom!r}: give a fraction in (0, 1]")
    rates = np.asarray(rates_rad_s, dtype=np.float64)
    if rates.ndim != 2 or rates.shape[1] != 3:
        raise InputError(f"angular rates of shape {rates.shape}: expected (N, 3)")
    finite = rates[np.all(np.isfinite(rates), axis=1)]
    speed = float(pixel_speeds_px_s(finite, camera).max()) if finite.size else 0.0
    longest = limits.longest_s
    exposure = longest if speed <= 0.0 else headroom * max_blur_px / speed
    exposure = float(min(max(exposure, limits.min_s), longest))
    gain = compensating_gain_db(
        exposure,
        nominal_s=limits.nominal_s,
        nominal_gain_db=limits.nominal_gain_db,
        gain_range_db=limits.gain_range_db,
    )
    return ExposureSetting(exposure, gain, speed, speed * exposure)


def rates_from_angles(t_s: ArrayLike, angles_rad: ArrayLike, *, span: int = 1) -> FloatArray:
    """Angular rates of an integrating gyro (the FOG) by differences over ``span`` samples.

    Args:
        t_s: (M,) sample times, seconds, ascending.
        angles_rad: (M, 3) integrated angles.
        span: samples between the two ends of each difference (a few smooth the angle's counts).

    Returns:
        (max(M - span, 0), 3) rad/s; differences over a zero or negative interval are left out.
    """
    t = np.asarray(t_s, dtype=np.float64)
    angles = np.asarray(angles_rad, dtype=np.float64).reshape(-1, 3)
    if span < 1:
        raise InputError(f"span {span}: give at least one sample")
    if t.size <= span:
        return np.zeros((0, 3))
    dt = t[span:] - t[:-span]
    keep = dt > 0.0
    return np.asarray((angles[span:] - angles[:-span])[keep] / dt[keep, None], dtype=np.float64)
