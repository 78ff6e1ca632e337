"""FD-AROC speed: Harris and FAST over their shared thresholds on 1280×960 frames (issue 5 target:
both detectors over 100 thresholds in <= 0.5 s per frame).

    .venv/bin/python bench/fdaroc_speed.py [--split splits/Sp05.h5] [--frames 6] [--repeats 3]

Frames come from a split (its blurred frames with their ground-truth corners and blur) or, by
default, from synthetic 1280×960 checkerboards blurred by 20…70 px. Each frame is scored as
``lbds bench`` scores it (:func:`lbds.tools.metrics.roc_curve` at its defaults with the shared
thresholds, ``thresholds="fixed"``: the matching radius capped at half the corner spacing) and
timed; the table gives the median seconds per frame of each detector, their sum against the
target, and, as a baseline from the same run, one ``cv2.cornerHarris`` of the frame (the
detector's own cost, without the sweep and matching).
"""

import argparse
import statistics
import time

import cv2
import numpy as np
import numpy.typing as npt

from lbds.dataset.psf import linear_psf
from lbds.dataset.split import open_split
from lbds.tools import metrics, restoration

TARGET_S = 0.5
DETECTORS = ("harris", "fast")


def synthetic(n: int) -> list[tuple[npt.NDArray[np.float32], npt.NDArray[np.float64], float]]:
    """``n`` checkerboard frames (80 px squares) blurred horizontally by 20…70 px, with noise."""
    rng = np.random.default_rng(0)
    yy, xx = np.mgrid[0:960, 0:1280]
    frames = []
    for k in range(n):
        blur = 20.0 + 50.0 * k / max(n - 1, 1)
        ox, oy = 3.3 + 7 * k, 5.1
        board = ((np.floor((xx - ox) / 80) + np.floor((yy - oy) / 80)) % 2).astype(np.float32)
        image = restoration.blur(0.15 + 0.7 * board, linear_psf(blur, 0.0))
        image = np.clip(image + rng.normal(0, 0.01, image.shape), 0, 1).astype(np.float32)
        cx, cy = np.meshgrid(ox + 80 * np.arange(1, 16), oy + 80 * np.arange(1, 12))
        frames.append((image, np.column_stack([cx.ravel(), cy.ravel()]), blur))
    return frames


def from_split(
    path: str, n: int
) -> list[tuple[npt.NDArray[np.float32], npt.NDArray[np.float64], float]]:
    split = open_split(path)
    frames = []
    for seq in split.sequences.values():
        for index in np.linspace(0, len(seq) - 1, max(1, n // len(split.sequences))).astype(int):
            frame = seq[int(index)]
            image = np.asarray(frame.blurred, np.float32) / 255.0
            corners = np.asarray(frame.corners, np.float64).reshape(-1, 2)
            frames.append((image, corners, float(frame.blur_px)))
    return frames[:n]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--split", help="a split file; default synthetic checkerboards")
    parser.add_argument("--frames", type=int, default=6)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    cv2.setNumThreads(1)  # as in a lbds bench worker
    frames = from_split(args.split, args.frames) if args.split else synthetic(args.frames)
    times: dict[str, list[float]] = {d: [] for d in (*DETECTORS, "cornerHarris")}
    for image, corners, blur in frames:
        for _ in range(args.repeats):
            start = time.perf_counter()
            cv2.cornerHarris(image, 3, 3, 0.04)
            times["cornerHarris"].append(time.perf_counter() - start)
            for detector in DETECTORS:
                start = time.perf_counter()
                metrics.roc_curve(
                    image, corners, blur_px=blur, detector=detector, thresholds="fixed"
                )
                times[detector].append(time.perf_counter() - start)
    source = args.split or "synthetic checkerboards"
    print(f"{len(frames)} frames of {frames[0][0].shape[1]}x{frames[0][0].shape[0]} ({source}), "
          f"{args.repeats} repeats, one thread")  # fmt: skip
    print(f"{'step':<34}{'median s':>10}{'x cornerHarris':>16}")
    base = statistics.median(times["cornerHarris"])
    for name, values in times.items():
        median = statistics.median(values)
        print(f"{name:<34}{median:>10.4f}{median / base:>16.1f}")
    total = sum(statistics.median(times[d]) for d in DETECTORS)
    verdict = "PASS" if total <= TARGET_S else "FAIL"
    print(f"{verdict}  Harris + FAST FD-AROC, 100 thresholds: {total:.3f} s per frame "
          f"(target <= {TARGET_S} s)")  # fmt: skip


if __name__ == "__main__":
    main()
