"""Images for the page: encoding, resizing, corner detection and the picture of a PSF grid.

Pure functions of arrays (OpenCV), no I/O.
"""

from typing import Any, Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from lbds.schemas.images import grey

ImageFormat = Literal["png", "jpeg"]
Detector = Literal["harris", "fast"]

DETECTORS: tuple[str, ...] = ("harris", "fast")
MAX_CORNERS = 1000


def resized(image: NDArray[Any], width: int | None) -> NDArray[Any]:
    """The image scaled down to ``width`` pixels wide (kept when None or not smaller)."""
    if width is None or width >= image.shape[1]:
        return image
    height = max(1, round(image.shape[0] * width / image.shape[1]))
    return np.asarray(cv2.resize(image, (width, height), interpolation=cv2.INTER_AREA))


def encode(image: NDArray[Any], fmt: ImageFormat) -> bytes:
    """PNG (lossless, fast compression) or JPEG (quality 90) bytes of a uint8 image.

    Args:
        image: (H, W) or (H, W, 3) RGB uint8.
    """
    data = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2BGR)
    if fmt == "png":
        ok, buf = cv2.imencode(".png", data, [cv2.IMWRITE_PNG_COMPRESSION, 1])
    else:
        ok, buf = cv2.imencode(".jpg", data, [cv2.IMWRITE_JPEG_QUALITY, 90])
    if not ok:
        raise ValueError(f"cannot encode a {image.dtype} {image.shape} image as {fmt}")
    return bytes(buf.tobytes())


def detect_corners(
    image: NDArray[Any], method: Detector, *, max_corners: int = MAX_CORNERS
) -> NDArray[np.float64]:
    """Corners found by Harris (OpenCV ``goodFeaturesToTrack`` with the Harris measure) or FAST.

    Args:
        image: (H, W) or (H, W, 3) uint8.
        method: ``"harris"`` or ``"fast"``.
        max_corners: the strongest this many are kept.

    Returns:
        (M, 2) pixel (x, y), strongest first.
    """
    g = grey(np.asarray(image, dtype=np.uint8))
    if method == "harris":
        found = cv2.goodFeaturesToTrack(
            g, max_corners, 0.01, 8, blockSize=5, useHarrisDetector=True, k=0.04
        )
        if found is None:
            return np.zeros((0, 2))
        return np.asarray(found, dtype=float).reshape(-1, 2)
    if method == "fast":
        fast = cv2.FastFeatureDetector_create(threshold=20, nonmaxSuppression=True)  # type: ignore[attr-defined]
        keypoints = fast.detect(g)
        keypoints = sorted(keypoints, key=lambda k: -k.response)[:max_corners]
        return np.array([k.pt for k in keypoints], dtype=float).reshape(-1, 2)
    raise ValueError(f"unknown corner detector {method!r}; use one of {', '.join(DETECTORS)}")


def psf_picture(kernels: NDArray[Any], *, cell: int = 96, gap: int = 4) -> NDArray[np.uint8]:
    """A Gy × Gx grid of kernels as one grey image, each kernel scaled to its own peak.

    Args:
        kernels: (Gy, Gx, kh, kw) ≥ 0.
        cell: pixels per kernel (nearest-neighbour enlargement).
        gap: pixels between kernels.

    Returns:
        (Gy·cell + (Gy+1)·gap, Gx·cell + (Gx+1)·gap) uint8, kernels white on black, gaps grey.
    """
    gy, gx = kernels.shape[:2]
    out = np.full((gy * cell + (gy + 1) * gap, gx * cell + (gx + 1) * gap), 80, dtype=np.uint8)
    for i in range(gy):
        for j in range(gx):
            k = np.asarray(kernels[i, j], dtype=float)
            peak = float(k.max())
            scaled = np.zeros_like(k) if peak <= 0 else k / peak
            tile = cv2.resize(
                (scaled * 255).astype(np.uint8), (cell, cell), interpolation=cv2.INTER_NEAREST
            )
            y, x = gap + i * (cell + gap), gap + j * (cell + gap)
            out[y : y + cell, x : x + cell] = tile
    return out
