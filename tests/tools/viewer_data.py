"""Test data of the viewer tests: a small split written with SplitWriter, a sync file from truth.

Loaded by path from test_viewer.py (tests are not a package; pytest runs in importlib mode).
"""

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lbds.dataset.psf import linear_psf
from lbds.dataset.split_writer import SplitWriter

H, W, SQUARE = 240, 320, 20
SEQUENCES = {"walk-a": 5, "walk-b": 4}


def checkerboard(shift_px: int) -> tuple[np.ndarray, np.ndarray]:
    """A (H, W) uint8 checkerboard moved right by ``shift_px`` and its inner corners (M, 2)."""
    x = (np.arange(W) - shift_px) // SQUARE
    y = np.arange(H) // SQUARE
    image = (((x[None, :] + y[:, None]) % 2) * 190 + 30).astype(np.uint8)
    xs = np.arange(SQUARE, W, SQUARE) + shift_px - 0.5
    ys = np.arange(SQUARE, H, SQUARE) - 0.5
    gx, gy = np.meshgrid(xs[(xs > 4) & (xs < W - 5)], ys)
    return image, np.stack([gx.ravel(), gy.ravel()], axis=1)


def write_split(path: Path) -> dict[str, Any]:
    """Two sequences of blurred/sharp checkerboards with linear PSFs; returns what was written."""
    written: dict[str, Any] = {}
    k = np.array([[300.0, 0, W / 2 - 0.5], [0, 300.0, H / 2 - 0.5], [0, 0, 1]])
    with SplitWriter(path, split="SensoRHex", source="simulated", description="viewer test") as w:
        w.write_calibration(
            camera_matrix=k,
            distortion=np.zeros(5),
            image_size=(W, H),
            R_camera_fog=np.eye(3),
            R_camera_imu=np.eye(3),
            R_camera_body=np.eye(3),
        )
        for s, (name, n) in enumerate(SEQUENCES.items()):
            sharp, blurred, corners, kernels = [], [], [], []
            lengths = 3.0 + 4.0 * np.arange(n) + s
            for i in range(n):
                image, points = checkerboard(3 * i)
                kernel = linear_psf(float(lengths[i]), 0.0, size=31)
                sharp.append(image)
                blurred.append(cv2.filter2D(image, -1, kernel[::-1, ::-1]))
                corners.append(points)
                kernels.append(np.broadcast_to(kernel, (2, 2, 31, 31)))
            start = 0.5 + 0.2 * np.arange(n)
            fog_t = np.arange(0.3, 0.5 + 0.2 * n, 1 / 600)
            offsets = np.r_[0, np.cumsum([len(c) for c in corners])].astype(np.int64)
            w.add_sequence(
                name,
                attrs={
                    "scene": "checkerboard",
                    "speed": 0.08 + 0.04 * s,
                    "exposure": 0.03,
                    "frame_rate": 5.0,
                    "source_recording": f"{name}.mcap",
                    "source_checksum": "0" * 64,
                },
                blurred=np.stack(blurred),
                sharp=np.stack(sharp),
                t_exposure=np.stack([start, start + 0.03], axis=1),
                blur_px=lengths,
                blur_estimate_px=lengths + 0.5,
                kernels=np.stack(kernels).astype(np.float32),
                centers=np.stack(np.meshgrid([80.0, 240.0], [60.0, 180.0]), axis=-1),
                corners_points=np.concatenate(corners),
                corners_offsets=offsets,
                motion={
                    "fog": {"t": fog_t, "angle": np.stack([np.sin(fog_t)] * 3, axis=1)},
                    "imu": {"t": fog_t[::2], "gyro": np.cos(fog_t[::2])[:, None].repeat(3, 1)},
                },
            )
            written[name] = {"frames": n, "blur_px": lengths, "corners": corners}
    return written


def sync_from_truth(truth: dict[str, Any], out: Path) -> Path:
    """A ``RUN.sync.json`` carrying the simulation's true clocks (a perfect ``lbds sync``)."""
    document = {
        "time_origin_ns": truth["time_origin_ns"],
        "clocks": truth["clocks"],
        "camera": {
            "exposure_s": truth["camera"]["exposure_s"],
            "exposure_start_offset_s": truth["camera"]["exposure_start_offset_s"],
        },
    }
    out.write_text(json.dumps(document))
    return out
