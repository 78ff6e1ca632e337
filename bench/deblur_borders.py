"""How much worse each deblurring method restores the frame's borders than its interior
(issue 12: "padding that treats all four borders alike").

    .venv/bin/python bench/deblur_borders.py

A Levin-style test: three photographs of scikit-image (camera, astronaut's and coffee's green
channels, 640 × 640) are blurred as whole scenes (:func:`lbds.tools.restoration.blur`) by
linear PSFs (:func:`lbds.dataset.psf.linear_psf`: 30 px at 0°, 45°, 90°, 15 px at 120°) and a
camera-shake path of 25 px (a smoothed random walk, :func:`lbds.dataset.psf.rasterise`), with
Gaussian noise σ = 0.005; the frame is the central 512 × 512, so the blur at its borders mixes in
scene the frame does not hold, as in a real camera. Each method restores the frame with
``boundary="reflect"`` (the former padding: a reflection cross-faded between opposite edges)
and with ``boundary="pad"`` (the default: the unseen scene estimated, :mod:`~lbds.tools.
restoration.boundary`), and the whole 640 × 640 blurred scene, whose centre then has its real
surroundings. Figures, per method and boundary, over the 15 cases:

* **border loss**: the PSNR of each outer 16 px band (top, bottom, left, right, corners
  excluded) minus the PSNR of the same band restored with the surroundings; 0 means the
  padding lost nothing. The worst band per case, then the median and worst over the cases.
* **band minus interior**: the issue's own phrasing (each band's PSNR against the interior's,
  32 px in), which also measures how much texture each band of the photo has; median and worst.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d
from skimage import data

from lbds.dataset.psf import linear_psf, rasterise
from lbds.tools import restoration
from lbds.tools.metrics import psnr

BAND = 16
MARGIN = 64
SIGMA = 0.005
METHODS = {
    "wiener": lambda g, k, b: restoration.wiener(g, k, nsr=0.01, boundary=b),
    "rl": lambda g, k, b: restoration.richardson_lucy(g, k, boundary=b),
    "krishnan": lambda g, k, b: restoration.krishnan_fergus(g, k, boundary=b),
}


def photos() -> list[np.ndarray]:
    images = [data.camera(), data.astronaut()[..., 1], data.coffee()[:, :400, 1]]
    return [
        cv2.resize(im, (640, 640), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
        for im in images
    ]


def kernels() -> dict[str, np.ndarray]:
    out = {f"{n:.0f} px at {a:.0f}°": linear_psf(n, math.radians(a))
           for n, a in ((30, 0), (30, 45), (30, 90), (15, 120))}  # fmt: skip
    steps = np.random.default_rng(3).normal(0, 1, (200, 2))
    path = gaussian_filter1d(np.cumsum(steps, axis=0), 8, axis=0)
    path -= path.mean(axis=0)
    path *= 25 / np.ptp(path, axis=0).max()
    out["shake 25 px"] = rasterise(path)
    return out


def bands(height: int, width: int) -> dict[str, tuple[slice, slice]]:
    inner = slice(BAND, height - BAND), slice(BAND, width - BAND)
    return {
        "top": (slice(0, BAND), inner[1]),
        "bottom": (slice(height - BAND, height), inner[1]),
        "left": (inner[0], slice(0, BAND)),
        "right": (inner[0], slice(width - BAND, width)),
        "interior": (slice(2 * BAND, height - 2 * BAND), slice(2 * BAND, width - 2 * BAND)),
    }


def main() -> None:
    rng = np.random.default_rng(0)
    loss: dict[tuple[str, str], list[float]] = {}
    vs_interior: dict[tuple[str, str], list[float]] = {}
    for kname, psf in kernels().items():
        for scene in photos():
            noisy = restoration.blur(scene, psf) + rng.normal(0, SIGMA, scene.shape)
            blurred = np.clip(noisy, 0, 1).astype(np.float32)
            frame = np.ascontiguousarray(blurred[MARGIN:-MARGIN, MARGIN:-MARGIN])
            sharp = scene[MARGIN:-MARGIN, MARGIN:-MARGIN]
            parts = bands(*sharp.shape)
            for name, method in METHODS.items():
                context = method(blurred, psf, "pad")[MARGIN:-MARGIN, MARGIN:-MARGIN]
                for boundary in ("reflect", "pad"):
                    est = method(frame, psf, boundary)
                    score = {b: psnr(sharp[s], est[s]) for b, s in parts.items()}
                    ref = {b: psnr(sharp[s], context[s]) for b, s in parts.items()}
                    edges = ("top", "bottom", "left", "right")
                    loss.setdefault((name, boundary), []).append(
                        min(score[b] - ref[b] for b in edges)
                    )
                    vs_interior.setdefault((name, boundary), []).append(
                        min(score[b] - score["interior"] for b in edges))  # fmt: skip
        print(f"{kname}: done")
    print(f"\nouter {BAND} px bands of a 512 × 512 frame, dB (15 cases: 5 kernels × 3 photos)")
    print(f"{'method':10} {'boundary':8} {'border loss: median':>20} {'worst':>7}"
          f" {'band − interior: median':>24} {'worst':>7}")  # fmt: skip
    for (name, boundary), values in loss.items():
        other = vs_interior[(name, boundary)]
        print(f"{name:10} {boundary:8} {np.median(values):>+20.2f} {min(values):>+7.2f}"
              f" {np.median(other):>+24.2f} {min(other):>+7.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
