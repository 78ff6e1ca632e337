"""Wall time of ``lbds bench`` (issues 5 and 12: all 8 rail splits, 5 methods, 2 detectors in at
most 10 minutes on 2 cores).

With ``--rail DIR`` (the splits of ``lbds build-benchmark``): the full rail bench itself, Sp02 …
Sp13 with none, wiener, rl, krishnan, mid × harris, fast, into a fresh report (nothing cached),
on ``--workers`` local workers; it prints the wall time against the 600 s target (``--out DIR``
keeps the report, e.g. for docs/reproduction.md's tables)::

    python bench/bench_runtime.py --rail splits/ --workers 2 [--out rep-rail/]

Without it, a quick synthetic run: Sp02/Sp03/Sp05/Sp06 (20/30/50/60 px horizontal blur, as the
thesis paired them) of ``--frames`` checkerboard frames of ``--size`` W×H written with
SplitWriter, the bench on Sp02 and Sp05 (mid reads Sp03/Sp06 beside them), then once more (all
cached)::

    python bench/bench_runtime.py --size 1280x960 --frames 2 --workers 2
"""

import argparse
import os
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from lbds.dataset.psf import linear_psf
from lbds.dataset.split_writer import SplitWriter
from lbds.tools import restoration
from lbds.tools.benchmark import run_bench


def write_split(path: Path, blur_px: float, width: int, height: int, frames: int) -> None:
    rng = np.random.default_rng(int(blur_px))
    psf = linear_psf(blur_px, 0.0)
    square = max(8, width // 16)
    sharp, blurred, points, offsets = [], [], [], [0]
    for k in range(frames):
        ox, oy = 2.3 + 1.7 * k, 3.1
        yy, xx = np.mgrid[0:height, 0:width]
        v = ((np.floor((xx - ox) / square) + np.floor((yy - oy) / square)) % 2).astype(float)
        image = 0.15 + 0.7 * cv2.GaussianBlur(v, (0, 0), 0.8)
        noisy = restoration.blur(image, psf) * 255 + rng.normal(0, 2.0, image.shape)
        sharp.append(np.rint(image * 255).astype(np.uint8))
        blurred.append(np.clip(np.rint(noisy), 0, 255).astype(np.uint8))
        cx, cy = np.meshgrid(ox + square * np.arange(1, width // square + 1),
                             oy + square * np.arange(1, height // square + 1))  # fmt: skip
        pts = np.column_stack([cx.ravel(), cy.ravel()])
        pts = pts[(pts[:, 0] < width - 3) & (pts[:, 1] < height - 3)]
        points.append(pts)
        offsets.append(offsets[-1] + len(pts))
    t = np.column_stack([np.arange(frames) * 1.0, np.arange(frames) + 0.1])
    with SplitWriter(path, split=path.stem, source="simulated") as writer:
        writer.write_calibration(
            camera_matrix=[[1000, 0, width / 2], [0, 1000, height / 2], [0, 0, 1]],
            distortion=np.zeros(5),
            image_size=(width, height),
            R_camera_fog=np.eye(3),
            R_camera_imu=np.eye(3),
            R_camera_body=np.eye(3),
        )
        writer.add_sequence(
            f"{path.stem}-000",
            attrs={
                "scene": "checkerboard",
                "speed": blur_px / 1000,
                "exposure": 0.1,
                "frame_rate": 1.0,
                "source_recording": "synthetic.mcap",
                "source_checksum": "0" * 64,
            },
            blurred=np.stack(blurred),
            sharp=np.stack(sharp),
            t_exposure=t,
            blur_px=np.full(frames, blur_px),
            blur_estimate_px=np.full(frames, np.nan),
            kernels=np.broadcast_to(psf, (frames, 1, 1, *psf.shape)).astype(np.float32),
            centers=[[[width / 2, height / 2]]],
            corners_points=np.concatenate(points),
            corners_offsets=np.array(offsets),
            motion={},
            trigger_index=np.arange(frames),
        )


def _cpu_seconds() -> dict[str, float]:
    """CPU seconds (user + system) of this process and of its ended children (the workers)."""
    own = resource.getrusage(resource.RUSAGE_SELF)
    ended = resource.getrusage(resource.RUSAGE_CHILDREN)
    return {"self": own.ru_utime + own.ru_stime, "workers": ended.ru_utime + ended.ru_stime}


RAIL = ("Sp02", "Sp03", "Sp05", "Sp06", "Sp07", "Sp09", "Sp11", "Sp13")
TARGET_S = 600.0


def full_rail(folder: Path, workers: int, out: Path | None) -> None:
    """The full rail bench on ``folder``'s splits, timed, into a fresh report (kept in ``out``)."""
    splits = [folder / f"{name}.h5" for name in RAIL]
    missing = [str(p) for p in splits if not p.is_file()]
    if missing:
        raise SystemExit(f"missing splits: {', '.join(missing)} (lbds build-benchmark --out DIR)")
    if out is not None and out.exists():
        raise SystemExit(f"{out} exists: the timing needs a fresh report (nothing cached)")
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        cpu = _cpu_seconds()
        run = run_bench(
            splits,
            methods=["none", "wiener", "rl", "krishnan", "mid"],
            detectors=["harris", "fast"],
            out=out if out is not None else Path(tmp) / "report",
            workers=workers,
        )
        wall = time.perf_counter() - start
        cpu = {k: v - cpu[k] for k, v in _cpu_seconds().items()}
    frames = sum(entry["frames"] for entry in run.results["splits"].values())
    print(f"full rail bench: {len(splits)} splits, {frames} frames, 5 methods x 2 detectors, "
          f"{workers} workers, {run.computed} units: {wall:.0f} s "
          f"({wall / TARGET_S:.2f} of the {TARGET_S:.0f} s target: "
          f"{'PASS' if wall <= TARGET_S else 'FAIL'})")  # fmt: skip
    # what the run itself used, whatever else the machine ran meanwhile
    print(f"  CPU: workers {cpu['workers']:.0f} s, this process {cpu['self']:.0f} s; "
          f"{cpu['workers'] / workers:.0f} s per worker, the wall time on {workers} idle cores "
          f"at best; the machine's load average at the end {os.getloadavg()[0]:.1f}")  # fmt: skip
    for split, entry in run.results["splits"].items():
        cells = entry["detectors"]["harris"]
        timing = ", ".join(f"{m} {c['seconds_per_frame']:.2f}" for m, c in cells.items())
        print(f"  {split}: seconds per frame {timing}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--size", default="1280x960")
    parser.add_argument("--frames", type=int, default=2)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--rail", type=Path, help="folder of the 8 rail splits (Sp02.h5 …)")
    parser.add_argument("--out", type=Path, help="with --rail: keep the report in this new folder")
    args = parser.parse_args()
    if args.rail is not None:
        full_rail(args.rail, args.workers, args.out)
        return
    width, height = (int(v) for v in args.size.split("x"))
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        for name, blur_px in (("Sp02", 20.0), ("Sp03", 30.0), ("Sp05", 50.0), ("Sp06", 60.0)):
            write_split(folder / f"{name}.h5", blur_px, width, height, args.frames)
        splits = [folder / "Sp02.h5", folder / "Sp05.h5"]
        options: dict[str, Any] = {
            "methods": ["none", "wiener", "rl", "krishnan", "mid"],
            "detectors": ["harris", "fast"],
            "out": folder / "report",
            "workers": args.workers,
        }
        start = time.perf_counter()
        run = run_bench(splits, **options)
        cold = time.perf_counter() - start
        start = time.perf_counter()
        cached = run_bench(splits, **options)
        warm = time.perf_counter() - start
        frames = 2 * args.frames
        print(
            f"{frames} frames of {width}x{height}, 5 methods x 2 detectors, {args.workers} workers"
        )
        print(
            f"cold: {cold:.1f} s ({run.computed} units), "
            f"{cold / frames:.2f} s per frame (all methods)"
        )
        print(f"rerun: {warm:.1f} s ({cached.computed} units computed)")
        for split, entry in run.results["splits"].items():
            cells = entry["detectors"]["harris"]
            timing = ", ".join(f"{m} {c['seconds_per_frame']:.3f}" for m, c in cells.items())
            aroc = ", ".join(f"{m} {c['fd_aroc']:.3f}" for m, c in cells.items())
            print(f"{split}: s/frame {timing}; Harris FD-AROC {aroc}")


if __name__ == "__main__":
    main()
