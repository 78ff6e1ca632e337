"""Speed of ``lbds export`` on a 1280×960 SensoRHex recording (target: ≥ 20 frames/s, 2 cores).

    .venv/bin/python bench/export_speed.py [--scenario sensorhex-35] [--duration 20] [--seed 1]

Simulates one run of the virtual rig (not timed), synchronises it (timed apart), then exports it
with :func:`lbds.dataset.export.export_split` and prints the frames per second of the export,
its stages (planning: timeline, PSFs, corners and §3.3 estimates; writing: frames and kernels),
and, as the baseline measured in the same run, the naive copy: every image decoded from the
MCAP and written into an HDF5 dataset through h5py's own gzip filter, one frame per chunk, in one
thread. The ratio says what the export's extra work (kernels, estimates, corners, the second
pass over the images) costs against merely moving the frames.
"""

import argparse
import json
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate
from lbds.dataset.camera_sync import synchronise
from lbds.dataset.export import export_split
from lbds.dataset.timeline import iter_images

TARGET_FPS = 20.0


def naive_copy(recording: Path, out: Path) -> tuple[int, float]:
    """Frames copied and seconds: decode each image, write it with h5py's gzip (level 4)."""
    began = time.perf_counter()
    with h5py.File(out, "w") as f:
        dataset = None
        for n, (_frame_id, image) in enumerate(iter_images(recording)):
            if dataset is None:
                dataset = f.create_dataset(
                    "frames",
                    shape=(0, *image.shape),
                    maxshape=(None, *image.shape),
                    dtype=np.uint8,
                    chunks=(1, *image.shape),
                    compression="gzip",
                    compression_opts=4,
                    shuffle=True,
                )
            dataset.resize(n + 1, axis=0)
            dataset[n] = image
        frames = 0 if dataset is None else dataset.shape[0]
    return frames, time.perf_counter() - began


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sensorhex-35")
    parser.add_argument("--duration", type=float, default=20.0, help="seconds of walk")
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="lbds-export-bench-") as folder:
        recording = Path(folder) / f"{args.scenario}.mcap"
        print(f"simulating {args.scenario}, {args.duration:g} s (not timed) …", flush=True)
        simulate(scenario(args.scenario, duration_s=args.duration), out=recording, seed=args.seed)
        began = time.perf_counter()
        sync = synchronise(recording)
        sync_s = time.perf_counter() - began
        sync_path = recording.with_name(recording.stem + ".sync.json")
        sync_path.write_text(json.dumps(sync.to_json()))

        marks: dict[str, float] = {}
        began = time.perf_counter()

        def progress(step: str, done: int, total: int) -> None:
            marks[step] = time.perf_counter() - began

        summary = export_split(
            [recording], split="SensoRHex", out=Path(folder) / "s.h5", progress=progress
        )
        export_s = time.perf_counter() - began
        frames = sum(summary.sequences.values())
        planned = max(v for k, v in marks.items() if not k.endswith("frames"))
        copied, copy_s = naive_copy(recording, Path(folder) / "naive.h5")

    fps = frames / export_s
    print(f"{'step':<44}{'seconds':>9}{'frames/s':>10}")
    print(f"{'lbds sync (for reference)':<44}{sync_s:>9.1f}{'':>10}")
    print(f"{'export: planning (timeline, PSFs, corners, §3.3)':<44}{planned:>9.1f}{'':>10}")
    print(f"{'export: writing frames and kernels':<44}{export_s - planned:>9.1f}{'':>10}")
    print(f"{'export: total':<44}{export_s:>9.1f}{fps:>10.1f}")
    print(f"{'baseline: decode + h5py gzip, one thread':<44}{copy_s:>9.1f}{copied / copy_s:>10.1f}")
    print(f"export / baseline time per frame: {export_s / frames / (copy_s / copied):.2f}")
    verdict = "PASS" if fps >= TARGET_FPS else "FAIL"
    print(f"export ≥ {TARGET_FPS:g} frames/s: {verdict} ({fps:.1f} frames/s, {frames} frames)")


if __name__ == "__main__":
    main()
