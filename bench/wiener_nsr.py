"""Which Wiener noise-to-signal ratio restores best, by noise level (issue 12: the default and
the documented range of :func:`lbds.tools.restoration.wiener`'s ``nsr`` from a measured sweep).

    .venv/bin/python bench/wiener_nsr.py

Three photographs of scikit-image (camera, astronaut's green channel, coffee's green channel, at
512×512), each blurred by four linear PSFs (:func:`lbds.dataset.psf.linear_psf`: 10 px at 0°,
20 px at 30°, 35 px at 100°, 50 px at -45°) with Gaussian noise of σ = 0.002, 0.005, 0.01 and
0.02 (of a [0, 1] frame; the 8-bit quantisation step is 0.0039), are restored by Wiener at
``nsr`` from 1e-4 to 0.3. It prints, per noise level, the median over the 12 cases of the PSNR
gain over the blurred input at each ``nsr``, the best ``nsr``, and the range within 0.5 dB of the
best, then the ``nsr`` whose worst shortfall from each case's own best, over all 48 cases, is
smallest (the default it suggests).
"""

import math

import cv2
import numpy as np
from skimage import data

from lbds.dataset.psf import linear_psf
from lbds.tools.metrics import psnr
from lbds.tools.restoration import blur, wiener

NSRS = np.array([1e-4, 3e-4, 1e-3, 2e-3, 5e-3, 1e-2, 2e-2, 3e-2, 5e-2, 0.1, 0.3])
SIGMAS = (0.002, 0.005, 0.01, 0.02)
KERNELS = ((10.0, 0.0), (20.0, 30.0), (35.0, 100.0), (50.0, -45.0))


def photos() -> list[np.ndarray]:
    images = [data.camera(), data.astronaut()[..., 1], data.coffee()[..., 1]]
    return [
        cv2.resize(im, (512, 512), interpolation=cv2.INTER_AREA).astype(np.float32) / 255
        for im in images
    ]


def main() -> None:
    rng = np.random.default_rng(0)
    shortfall = []  # per case, each nsr's PSNR below the case's best
    print("median PSNR gain over the blurred frame, dB, per nsr (12 cases per noise level)")
    print(f"{'sigma':>7}" + "".join(f"{n:>8.0e}" for n in NSRS) + "   best   within 0.5 dB")
    for sigma in SIGMAS:
        gains = []
        for sharp in photos():
            for length, angle in KERNELS:
                psf = linear_psf(length, math.radians(angle))
                noisy = blur(sharp, psf) + rng.normal(0.0, sigma, sharp.shape)
                blurred = np.clip(noisy, 0, 1).astype(np.float32)
                base = psnr(sharp, blurred)
                scores = np.array(
                    [psnr(sharp, np.clip(wiener(blurred, psf, nsr=float(n)), 0, 1)) for n in NSRS]
                )
                gains.append(scores - base)
                shortfall.append(scores.max() - scores)
        median = np.median(gains, axis=0)
        best = int(np.argmax(median))
        near = NSRS[median >= median[best] - 0.5]
        print(
            f"{sigma:>7.3f}" + "".join(f"{g:>8.2f}" for g in median)
            + f"   {NSRS[best]:.0e}   {near.min():.0e} … {near.max():.0e}"
        )  # fmt: skip
    worst = np.max(shortfall, axis=0)
    pick = int(np.argmin(worst))
    print(
        "worst shortfall from each case's best, dB: "
        + ", ".join(f"{n:.0e} {w:.2f}" for n, w in zip(NSRS, worst, strict=True))
    )
    print(f"suggested default: nsr = {NSRS[pick]:g} (worst shortfall {worst[pick]:.2f} dB)")


if __name__ == "__main__":
    main()
