"""The camera model: where rays land in the image and back (one home for the camera geometry).

A :class:`Camera` is the calibration record's camera: the pinhole ``camera_matrix`` K, a lens
model with its ``distortion`` coefficients and the rolling shutter's ``line_delay_s``. Everything
that maps rays to pixels (the virtual rig's renderer, PSF projection, ground-truth corners, the
camera sync, the viewer's overlays, ``lbds calibrate``) goes through it.

Lens models (``lens_model`` in the calibration record):

* ``"pinhole"``: no distortion (the coefficients, if any, must all be 0).
* ``"radtan"``: OpenCV's radial-tangential model, ``k1 k2 p1 p2 [k3 [k4 k5 k6]]`` (4 = EuRoC's
  and Kalibr's ``radial-tangential``, 5 = OpenCV's default, 8 = OpenCV's rational model);
  ``cv2.projectPoints`` and ``cv2.undistortPoints`` compute the same mapping.
* ``"fisheye"``: the equidistant (Kannala–Brandt) model of ``cv2.fisheye`` and Kalibr's
  ``equidistant``, ``k1 k2 k3 k4``: a ray at angle θ from the optical axis lands at radius
  ``θ (1 + k1 θ² + k2 θ⁴ + k3 θ⁶ + k4 θ⁸)`` in normalised coordinates.

A record without ``lens_model`` is read as ``"radtan"`` (so all-zero ``distortion`` is a pinhole).
Rolling shutter: row ``y`` starts its exposure ``y · line_delay_s`` after row 0; 0 is a global
shutter. Camera axes are OpenCV's (x right, y down, z along the optical axis); pixel centres sit
at integer coordinates.
"""

# K and R are matrices, as in the thesis.
# ruff: noqa: N803, N806

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbds.schemas.arrays import FloatArray
from lbds.schemas.errors import RecordingError

#: Points nearer the camera plane than this (metres, along the optical axis) count as behind it.
MIN_DEPTH_M = 1e-6
#: The lens models and how many distortion coefficients each takes.
LENS_MODELS: dict[str, tuple[int, ...]] = {
    "pinhole": (0, 4, 5),
    "radtan": (0, 4, 5, 8),
    "fisheye": (0, 4),
}
LensModel = Literal["pinhole", "radtan", "fisheye"]
#: Newton iterations of the inverse lens mapping (at most; converges in < 10 on real lenses) and
#: the step (normalised image coordinates, ~1e-9 px) below which every point counts as converged.
_NEWTON_STEPS = 20
_CONVERGED = 1e-12


@dataclass(frozen=True, eq=False)
class Camera:
    """A calibrated camera: intrinsics, lens and shutter.

    Attributes:
        camera_matrix: (3, 3) K, pixels (``K[0, 1]`` is the skew, usually 0).
        distortion: (n,) the lens model's coefficients (see the module docstring).
        lens_model: ``"pinhole"``, ``"radtan"`` or ``"fisheye"``.
        image_size: (width, height) pixels, or None where unknown.
        line_delay_s: rolling-shutter delay from one row's exposure start to the next's; 0 for a
            global shutter.
    """

    camera_matrix: FloatArray
    distortion: FloatArray = field(default_factory=lambda: np.zeros(0))
    lens_model: LensModel = "radtan"
    image_size: tuple[int, int] | None = None
    line_delay_s: float = 0.0

    def __post_init__(self) -> None:
        K = np.asarray(self.camera_matrix, dtype=np.float64).reshape(3, 3)
        d = np.asarray(self.distortion, dtype=np.float64).ravel()
        if self.lens_model not in LENS_MODELS:
            raise RecordingError(
                f"lens_model {self.lens_model!r} is not one of {', '.join(LENS_MODELS)}"
            )
        if d.size not in LENS_MODELS[self.lens_model]:
            sizes = " or ".join(str(n) for n in LENS_MODELS[self.lens_model])
            raise RecordingError(
                f"a {self.lens_model} lens takes {sizes} distortion coefficients, got {d.size}"
            )
        if self.lens_model == "pinhole" and np.any(d != 0.0):
            raise RecordingError(
                "a pinhole lens has no distortion; give lens_model radtan for these coefficients"
            )
        if not (np.isfinite(self.line_delay_s) and 0.0 <= self.line_delay_s < 1.0):
            raise RecordingError(f"line_delay_s {self.line_delay_s} is not in [0, 1) s per row")
        object.__setattr__(self, "camera_matrix", K)
        object.__setattr__(self, "distortion", d)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Camera):
            return NotImplemented
        return (
            np.array_equal(self.camera_matrix, other.camera_matrix)
            and np.array_equal(self.distortion, other.distortion)
            and (self.lens_model, self.image_size, self.line_delay_s)
            == (other.lens_model, other.image_size, other.line_delay_s)
        )

    __hash__ = None  # type: ignore[assignment]  # mutable arrays inside

    # -- construction -------------------------------------------------------------------------

    @classmethod
    def from_calibration(
        cls, record: Mapping[str, Any], *, source: str = "calibration"
    ) -> "Camera":
        """The camera of a calibration record (``camera_matrix``, ``distortion``, ``lens_model``,
        ``image_size``, ``line_delay_s``).

        Raises:
            RecordingError: naming ``source`` and the field when the record cannot be a camera.
        """
        if "camera_matrix" not in record:
            raise RecordingError(f"{source}: the calibration has no camera_matrix")
        size = record.get("image_size")
        try:
            return cls(
                camera_matrix=np.asarray(record["camera_matrix"], dtype=np.float64),
                distortion=np.asarray(record.get("distortion") or [], dtype=np.float64),
                lens_model=record.get("lens_model", "radtan"),
                image_size=None if size is None else (int(size[0]), int(size[1])),
                line_delay_s=float(record.get("line_delay_s", 0.0)),
            )
        except RecordingError as err:
            raise RecordingError(f"{source}: calibration {err}") from err
        except (TypeError, ValueError) as err:
            raise RecordingError(
                f"{source}: calibration camera fields are malformed ({err})"
            ) from err

    @classmethod
    def pinhole(cls, K: ArrayLike, image_size: tuple[int, int] | None = None) -> "Camera":
        """A distortion-free global-shutter camera with intrinsics ``K`` (3, 3)."""
        return cls(np.asarray(K, dtype=np.float64), np.zeros(0), "pinhole", image_size)

    def to_calibration(self) -> dict[str, Any]:
        """The calibration record's camera fields (JSON- and YAML-ready lists and numbers)."""
        record: dict[str, Any] = {
            "camera_matrix": self.camera_matrix.tolist(),
            "distortion": self.distortion.tolist(),
            "lens_model": self.lens_model,
            "line_delay_s": float(self.line_delay_s),
        }
        if self.image_size is not None:
            record["image_size"] = [int(self.image_size[0]), int(self.image_size[1])]
        return record

    def scaled(self, factor: float) -> "Camera":
        """The same camera seen in images resized by ``factor`` (pixel centres kept aligned)."""
        K = np.diag([factor, factor, 1.0]) @ self.camera_matrix
        K[0, 2] = (self.camera_matrix[0, 2] + 0.5) * factor - 0.5
        K[1, 2] = (self.camera_matrix[1, 2] + 0.5) * factor - 0.5
        size = None
        if self.image_size is not None:
            size = (round(self.image_size[0] * factor), round(self.image_size[1] * factor))
        return Camera(K, self.distortion, self.lens_model, size, self.line_delay_s / factor)

    # -- properties ---------------------------------------------------------------------------

    @property
    def is_distorted(self) -> bool:
        """Whether any distortion coefficient is non-zero."""
        return bool(np.any(self.distortion != 0.0))

    @property
    def is_rolling_shutter(self) -> bool:
        """Whether rows are exposed at different times (``line_delay_s`` > 0)."""
        return self.line_delay_s > 0.0

    def row_delay_s(self, y: ArrayLike) -> FloatArray:
        """Exposure start of pixel rows ``y`` (any shape) after row 0's, seconds."""
        return np.asarray(y, dtype=np.float64) * self.line_delay_s

    # -- rays and pixels ----------------------------------------------------------------------

    def project(self, points_c: ArrayLike) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Pixels of points (or rays) in camera axes.

        Args:
            points_c: (..., 3) points or ray directions in camera axes.

        Returns:
            pixels: (..., 2) pixel (x, y) in the distorted image, NaN behind the camera;
            in_front: (...) the points deeper than :data:`MIN_DEPTH_M`.
        """
        X = np.asarray(points_c, dtype=np.float64)
        in_front = X[..., 2] > MIN_DEPTH_M
        with np.errstate(divide="ignore", invalid="ignore"):
            if self.lens_model == "fisheye":
                radius = np.hypot(X[..., 0], X[..., 1])
                theta = np.arctan2(radius, X[..., 2])
                theta_d = theta * _polynomial(theta**2, self.distortion[:4])
                scale = np.where(radius > 0.0, theta_d / np.where(radius > 0, radius, 1.0), 0.0)
                # at the axis the limit of θ_d / r is 1 / z
                scale = np.where(radius > 0.0, scale, 1.0 / X[..., 2])
                normalised = X[..., :2] * scale[..., None]
            else:
                normalised = self._radtan(X[..., :2] / X[..., 2:3])
        pixels = self._to_pixels(normalised)
        return np.where(in_front[..., None], pixels, np.nan), in_front

    def unproject(self, pixels: ArrayLike) -> FloatArray:
        """Unit rays (camera axes) of pixels in the distorted image.

        Args:
            pixels: (..., 2) pixel (x, y).

        Returns:
            (..., 3) unit ray directions; ``project(unproject(p)) == p`` within 1e-6 px inside the
            lens's valid field of view.
        """
        distorted = self._from_pixels(np.asarray(pixels, dtype=np.float64))
        if self.lens_model == "fisheye":
            theta_d = np.hypot(distorted[..., 0], distorted[..., 1])
            theta = _fisheye_theta(theta_d, self.distortion[:4])
            with np.errstate(divide="ignore", invalid="ignore"):
                scale = np.where(
                    theta_d > 0.0, np.sin(theta) / np.where(theta_d > 0, theta_d, 1), 1
                )
            return np.concatenate([distorted * scale[..., None], np.cos(theta)[..., None]], axis=-1)
        xy = self._undistort(distorted)
        rays = np.concatenate([xy, np.ones((*xy.shape[:-1], 1))], axis=-1)
        return rays / np.linalg.norm(rays, axis=-1, keepdims=True)

    def undistort_pixels(self, pixels: ArrayLike) -> FloatArray:
        """Where pixels of the distorted image would be in a pinhole camera with the same K.

        Args:
            pixels: (..., 2) pixel (x, y) in the distorted image.

        Returns:
            (..., 2) pinhole pixels ``K ray / z`` (NaN for rays at or beyond 90° of the axis).
        """
        rays = self.unproject(pixels)
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = np.where(rays[..., 2:3] > MIN_DEPTH_M, rays[..., :2] / rays[..., 2:3], np.nan)
        return self._to_pixels(xy)

    def distort_pixels(self, pinhole_pixels: ArrayLike) -> FloatArray:
        """The inverse of :meth:`undistort_pixels`: pinhole pixels (..., 2) → distorted pixels."""
        xy = self._from_pixels(np.asarray(pinhole_pixels, dtype=np.float64))
        return self.project(np.concatenate([xy, np.ones((*xy.shape[:-1], 1))], axis=-1))[0]

    def project_world(
        self, R_wc: ArrayLike, p_wc: ArrayLike, points_w: ArrayLike
    ) -> tuple[FloatArray, NDArray[np.bool_]]:
        """Pixels of world points seen from a camera pose.

        Args:
            R_wc: (3, 3) camera-to-world rotation (its columns are the camera's axes in the world).
            p_wc: (3,) camera centre, world metres.
            points_w: (M, 3) world points, metres.

        Returns:
            pixels: (M, 2), NaN behind the camera; in_front: (M,).
        """
        R = np.asarray(R_wc, dtype=np.float64)
        points_c = (np.asarray(points_w, dtype=np.float64) - np.asarray(p_wc, np.float64)) @ R
        return self.project(points_c)

    # -- the lens's normalised-plane mappings ------------------------------------------------

    def _to_pixels(self, xy: FloatArray) -> FloatArray:
        K = self.camera_matrix
        u = K[0, 0] * xy[..., 0] + K[0, 1] * xy[..., 1] + K[0, 2]
        v = K[1, 1] * xy[..., 1] + K[1, 2]
        return np.stack([u, v], axis=-1)

    def _from_pixels(self, pixels: FloatArray) -> FloatArray:
        K = self.camera_matrix
        y = (pixels[..., 1] - K[1, 2]) / K[1, 1]
        x = (pixels[..., 0] - K[0, 2] - K[0, 1] * y) / K[0, 0]
        return np.stack([x, y], axis=-1)

    def _radtan_terms(self) -> tuple[FloatArray, FloatArray, float, float]:
        d = np.zeros(8)
        d[: self.distortion.size] = self.distortion
        return d[[0, 1, 4]], d[[5, 6, 7]], float(d[2]), float(d[3])

    def _radtan(self, xy: FloatArray) -> FloatArray:
        if not self.is_distorted:
            return xy
        k_num, k_den, p1, p2 = self._radtan_terms()
        x, y = xy[..., 0], xy[..., 1]
        r2 = x * x + y * y
        radial = _polynomial(r2, k_num) / _polynomial(r2, k_den)
        return np.stack(
            [
                x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x),
                y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y,
            ],
            axis=-1,
        )

    def _undistort(self, distorted: FloatArray) -> FloatArray:
        """Newton's method on the radial-tangential mapping (analytic Jacobian)."""
        if not self.is_distorted:
            return distorted
        k_num, k_den, p1, p2 = self._radtan_terms()
        xy = distorted.copy()
        for _ in range(_NEWTON_STEPS):
            x, y = xy[..., 0], xy[..., 1]
            r2 = x * x + y * y
            num, den = _polynomial(r2, k_num), _polynomial(r2, k_den)
            d_num = k_num[0] + 2 * k_num[1] * r2 + 3 * k_num[2] * r2 * r2
            d_den = k_den[0] + 2 * k_den[1] * r2 + 3 * k_den[2] * r2 * r2
            radial = num / den
            d_radial = (d_num * den - num * d_den) / (den * den)
            residual = self._radtan(xy) - distorted
            j_xx = radial + 2 * x * x * d_radial + 2 * p1 * y + 6 * p2 * x
            j_yy = radial + 2 * y * y * d_radial + 6 * p1 * y + 2 * p2 * x
            j_xy = 2 * x * y * d_radial + 2 * p1 * x + 2 * p2 * y
            det = j_xx * j_yy - j_xy * j_xy
            with np.errstate(divide="ignore", invalid="ignore"):
                step_x = (j_yy * residual[..., 0] - j_xy * residual[..., 1]) / det
                step_y = (j_xx * residual[..., 1] - j_xy * residual[..., 0]) / det
            xy = xy - np.stack([step_x, step_y], axis=-1)
            if not (np.any(np.abs(step_x) > _CONVERGED) or np.any(np.abs(step_y) > _CONVERGED)):
                break
        return xy


def _polynomial(r2: FloatArray, k: FloatArray) -> FloatArray:
    """``1 + k0 r2 + k1 r2² + k2 r2³ + …`` (Horner)."""
    result = np.zeros_like(r2)
    for coefficient in k[::-1]:
        result = (result + coefficient) * r2
    return result + 1.0


def _fisheye_theta(theta_d: FloatArray, k: FloatArray) -> FloatArray:
    """Solve ``θ (1 + k1 θ² + … + k4 θ⁸) = θ_d`` for θ by Newton's method."""
    theta = theta_d.copy()
    slope_k = k * np.arange(3, 2 * k.size + 2, 2)  # d/dθ of θ·k_i θ^(2i) = (2i + 1) k_i θ^(2i)
    for _ in range(_NEWTON_STEPS):
        t2 = theta * theta
        step = (theta * _polynomial(t2, k) - theta_d) / _polynomial(t2, slope_k)
        theta = theta - step
        if not np.any(np.abs(step) > _CONVERGED):
            break
    return theta


def project_points(
    K: ArrayLike, R_wc: ArrayLike, p_wc: ArrayLike, points_w: ArrayLike
) -> tuple[FloatArray, NDArray[np.bool_]]:
    """Pixel positions of world points seen by a pinhole camera (``Camera.pinhole(K)``).

    Args:
        K: (3, 3) pinhole intrinsics, pixels.
        R_wc: (3, 3) camera-to-world rotation (its columns are the camera's axes in the world).
        p_wc: (3,) camera centre, world metres.
        points_w: (M, 3) world points, metres.

    Returns:
        pixels: (M, 2) pixel (x, y), NaN for points behind the camera;
        in_front: (M,) the points at a depth above :data:`MIN_DEPTH_M`.
    """
    return Camera.pinhole(K).project_world(R_wc, p_wc, points_w)
