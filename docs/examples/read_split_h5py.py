"""Read an lbds benchmark split with plain h5py: nothing of lbds is imported.

    python read_split_h5py.py Sp05.h5

prints one line per sequence and the first frame's figures. The layout (``schemas/
split_layout.json`` in lbds, and its documentation's "Benchmark splits" page):

* ``/calibration``: ``camera_matrix`` (3, 3), ``distortion``, ``image_size`` (W, H), and per gyro
  ``R_camera_<stream>`` (3, 3);
* ``/sequences/<name>/frames/blurred`` (N, H, W[, 3]) uint8, ``frames/sharp`` where a reference
  exists, ``frames/t_exposure`` (N, 2) seconds, ``frames/blur_px`` (N,);
* ``psf/kernels`` (N, Gy, Gx, kh, kw) float32 (each kernel sums to 1), ``psf/centers`` (Gy, Gx, 2)
  pixel (x, y) of each kernel's region;
* ``corners/points`` (M, 2) pixel (x, y), frame ``i``'s rows ``offsets[i]:offsets[i + 1]``.
"""

import sys
from collections.abc import Iterator
from typing import Any

import h5py
import numpy as np


def frames(path: str) -> Iterator[dict[str, Any]]:
    """Every frame of the split, sequence by sequence, as a dict of numpy arrays."""
    with h5py.File(path, "r") as f:
        for name, seq in f["sequences"].items():
            blurred = seq["frames/blurred"]
            sharp = seq["frames/sharp"] if "sharp" in seq["frames"] else None
            offsets = seq["corners/offsets"][()]
            centers = seq["psf/centers"][()]
            for i in range(blurred.shape[0]):
                yield {
                    "sequence": name,
                    "index": i,
                    "blurred": blurred[i],
                    "sharp": None if sharp is None else sharp[i],
                    "psf": seq["psf/kernels"][i],
                    "psf_centers": centers,
                    "corners": seq["corners/points"][offsets[i] : offsets[i + 1]],
                    "t_exposure": seq["frames/t_exposure"][i],
                    "blur_px": float(seq["frames/blur_px"][i]),
                }


def main(path: str) -> None:
    with h5py.File(path, "r") as f:
        print(f"{path}: split {f.attrs['split']}, source {f.attrs['source']}")
        K = f["calibration/camera_matrix"][()]
        print(f"camera: fx {K[0, 0]:.1f} fy {K[1, 1]:.1f} cx {K[0, 2]:.1f} cy {K[1, 2]:.1f}")
        for name, seq in f["sequences"].items():
            n = seq["frames/blurred"].shape[0]
            has_sharp = "sharp" in seq["frames"]
            print(f"sequence {name}: {n} frames, sharp references: {'yes' if has_sharp else 'no'}")
    first = next(frames(path))
    kernel_sums = first["psf"].sum(axis=(-2, -1))
    print(
        f"first frame: {first['sequence']}[0], image {first['blurred'].shape}, "
        f"{len(first['corners'])} corners, PSF grid {first['psf'].shape[:2]}, "
        f"kernel sums {np.min(kernel_sums):.4f}…{np.max(kernel_sums):.4f}, "
        f"blur {first['blur_px']:.1f} px"
    )


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: read_split_h5py.py SPLIT.h5")
    main(sys.argv[1])
