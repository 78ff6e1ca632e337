"""Unit quaternions (x, y, z, w, scipy's order), vectorised over leading axes.

scipy's ``Rotation`` costs milliseconds per product on the small arrays of the fits that call
these many times (the camera–gyro residuals, the PSF's orientation tracks).
"""

import numpy as np
from scipy.spatial.transform import Rotation

from lbds.schemas.arrays import FloatArray


def quat_multiply(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton products a ⊗ b, (..., 4) broadcast."""
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def quat_inverse(q: FloatArray) -> FloatArray:
    """Conjugates of unit quaternions, (..., 4)."""
    return q * np.array([-1.0, -1.0, -1.0, 1.0])


def quat_exp(rotvec: FloatArray) -> FloatArray:
    """Unit quaternions (..., 4) of rotation vectors (..., 3)."""
    angle = np.linalg.norm(rotvec, axis=-1)
    half = 0.5 * angle
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 0, angle, 1.0), 0.5)
    return np.concatenate([rotvec * scale[..., None], np.cos(half)[..., None]], axis=-1)


def quat_log(q: FloatArray) -> FloatArray:
    """Rotation vectors (..., 3) of unit quaternions (..., 4), angles in [0, π]."""
    q = np.where(q[..., 3:4] < 0, -q, q)
    norm = np.linalg.norm(q[..., :3], axis=-1)
    angle = 2.0 * np.arctan2(norm, q[..., 3])
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(norm > 1e-12, angle / np.where(norm > 0, norm, 1.0), 2.0)
    return q[..., :3] * scale[..., None]


def cumulative_rotations(steps: FloatArray) -> Rotation:
    """Orientations after each step, starting from identity.

    Args:
        steps: (G - 1, 3) rotation vectors, each in the body frame of the orientation before it.

    Returns:
        (G,) orientations relative to the first.
    """
    quats = Rotation.from_rotvec(steps).as_quat()  # (G - 1, 4) x, y, z, w
    out = np.empty((len(steps) + 1, 4))
    out[0] = (0.0, 0.0, 0.0, 1.0)
    q = out[0]
    for i, dq in enumerate(quats, start=1):
        q = quat_multiply(q, dq)
        out[i] = q
    return Rotation.from_quat(out)
