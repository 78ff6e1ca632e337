"""How far each corner detector's peaks sit from the true corners on sharp frames.

    .venv/bin/python bench/detector_localisation.py SPLIT.h5 [SPLIT.h5 …] [--frames 10]

FD-AROC matches a detection to a ground-truth corner within a circle of the blur's diameter; on
a sharp frame that circle is tiny, and a detector whose peaks sit a pixel or two from the true
corner would score a sharp frame below a blurred one. The matching radius needs a floor per
detector (:data:`lbds.tools.metrics.fdaroc.LOCALISATION_FLOOR_PX`); this script measures what it
should be, and prints the floors in use beside the measured ones.
Per detector, on the sharp references (``frames/sharp``) of the splits: the candidates whose
response is among the strongest 2·M (M corners in the frame), and for each corner the distance
to its nearest such candidate (corners with none within 6 px are not found and left out). It
prints the median, 90th and 95th percentiles and the share of corners found; the floor is the
95th percentile, rounded up to 0.5 px.
"""

import argparse
import math

import numpy as np
from scipy.spatial import cKDTree

from lbds.dataset.split import open_split
from lbds.tools.metrics import DETECTORS
from lbds.tools.metrics.detectors import candidates
from lbds.tools.metrics.fdaroc import LOCALISATION_FLOOR_PX

SEARCH_PX = 6.0


def distances(image: np.ndarray, corners: np.ndarray, detector: str) -> np.ndarray:
    """Per corner the distance (px) to the nearest of the strongest 2·M candidates."""
    points, response = candidates(image.astype(np.float32) / 255.0, detector)
    if len(points) == 0:
        return np.full(len(corners), np.inf)
    strongest = np.argsort(response)[::-1][: 2 * len(corners)]
    found, _ = cKDTree(points[strongest]).query(corners, distance_upper_bound=SEARCH_PX)
    return np.asarray(found)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("splits", nargs="+")
    parser.add_argument("--frames", type=int, default=10, help="frames per sequence")
    args = parser.parse_args()
    found: dict[str, list[np.ndarray]] = {d: [] for d in DETECTORS}
    frames = 0
    for path in args.splits:
        with open_split(path) as split:
            for seq in split:
                if not seq.has_sharp:
                    continue
                for i in np.linspace(0, len(seq) - 1, min(args.frames, len(seq))).astype(int):
                    frame = seq[int(i)]
                    assert frame.sharp is not None
                    corners = np.asarray(frame.corners, dtype=np.float64).reshape(-1, 2)
                    if len(corners) == 0:
                        continue
                    frames += 1
                    grey = frame.sharp if frame.sharp.ndim == 2 else frame.sharp.mean(axis=2)
                    for detector in DETECTORS:
                        found[detector].append(distances(grey, corners, detector))
    print(f"{frames} sharp frames of {', '.join(args.splits)}")
    print(
        f"{'detector':<12}{'found':>8}{'median':>9}{'p90':>8}{'p95':>8}{'floor':>8}{'in use':>8}"
        "  (px)"
    )
    for detector, parts in found.items():
        d = np.concatenate(parts) if parts else np.zeros(0)
        ok = d[np.isfinite(d)]
        if ok.size == 0:
            print(f"{detector:<12}{0:>8.0%}")
            continue
        p50, p90, p95 = np.percentile(ok, [50, 90, 95])
        floor = max(1.5, math.ceil(p95 * 2) / 2)
        print(
            f"{detector:<12}{ok.size / d.size:>8.0%}{p50:>9.2f}{p90:>8.2f}{p95:>8.2f}{floor:>8.1f}"
            f"{LOCALISATION_FLOOR_PX[detector]:>8.1f}"
        )


if __name__ == "__main__":
    main()
