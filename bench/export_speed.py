"""Speed of ``lbds export`` on 2 workers against one, its costs per frame, and its floor.

    .venv/bin/python bench/export_speed.py [--scenario sensorhex-35] [--duration 8] [--seed 1]
        [--workers 2] [--recording RUN.mcap|RUN.parts.json]

Simulates one run of the virtual rig and synchronises it (neither timed into the export), or
takes ``--recording`` with its ``RUN.sync.json`` beside it (a recording in parts from
``bench/recording_parts.py --keep DIR``). Then, in this one run:

1. the export on one worker (in this process) under cProfile: its CPU time per frame, split into
   the named costs (reading the sensor streams, the image chunks' stamps, image decode, motion
   and trajectories, corner projection, PSF rasterisation, the §3.3 estimate, deflate, the HDF5
   writes, …; the rest as "other");
2. the export on ``--workers`` processes: frames per second, and that its file is the serial
   one (every dataset's bytes, every attribute but the creation time); its CPU seconds in the
   main process and in the workers, and what they would take on idle cores (the larger of the
   main process's and the total over the workers: a figure a loaded machine still gives);
3. the floor: h5py writing the same arrays alone (frames, kernels, sharp frames, read back from
   the split) with its own deflate filter at the export's level, one frame per chunk, one
   thread; the ratio of the export's time per frame to it.

Target (issue 22): ≥ 30 frames/s on 2 cores.
"""

import argparse
import cProfile
import json
import pstats
import resource
import tempfile
import time
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate
from lbds.dataset.camera_sync import synchronise
from lbds.dataset.export import default_sync_path, export_split
from lbds.dataset.split_writer import FRAME_GZIP_LEVEL

TARGET_FPS = 30.0

#: The costs named in the profile: label → (file name ending, function name) of the functions
#: whose cumulative time is that cost (none of them calls another of them); the HDF5 writes are
#: the writer loop's own time (h5py's compiled ``write_direct_chunk`` is not profiled apart).
COSTS: dict[str, list[tuple[str, str]]] = {
    "sensor streams (read_sensor_streams)": [("recording/streams.py", "read_sensor_streams")],
    "  of which the image chunks' stamps": [("recording/reader.py", "stamps")],
    "image decode (zstd, CDR)": [("dataset/timeline.py", "iter_images")],
    "sharp references read (simulated runs)": [("virtual_rig/sharp_references.py", "get")],
    "exposure motion, tile trajectories": [
        ("dataset/exposure_motion.py", "robot_exposure_motion"),
        ("export/plans.py", "tile_trajectories"),
    ],
    "wall depths": [("export/robot.py", "_tile_depths")],
    "corner projection": [("dataset/corners.py", "projected_corners")],
    "blur extents": [("export/plans.py", "blur_extents_px")],
    "recording checksum (sha256)": [("export/plans.py", "sha256_of")],
    "PSF rasterisation": [("dataset/psf.py", "rasterise_many")],
    "§3.3 estimate": [("dataset/blur_measure.py", "blur_estimates_sequence")],
    "deflate (zlib)": [("dataset/split_writer.py", "_deflated")],
    "HDF5 write (write_direct_chunk)": [("dataset/split_writer.py", "_write_frames")],
}
OWN_TIME = {"HDF5 write (write_direct_chunk)"}


def profiled_costs(stats: pstats.Stats) -> dict[str, float]:
    """CPU seconds of each of :data:`COSTS` in a profile."""
    table: dict[tuple[str, int, str], Any] = stats.stats  # type: ignore[attr-defined]
    out = dict.fromkeys(COSTS, 0.0)
    for (file, _line, function), (_cc, _nc, own, cumulative, _callers) in table.items():
        for label, names in COSTS.items():
            if any(file.endswith(f) and n == function for f, n in names):
                out[label] += own if label in OWN_TIME else cumulative
    return out


def contents(path: Path) -> dict[str, Any]:
    """Every node's attributes (but the file's creation time) and every dataset's bytes."""
    out: dict[str, Any] = {}
    with h5py.File(path, "r") as f:

        def visit(name: str, node: Any) -> None:
            attrs = {key: np.asarray(value).tobytes() for key, value in node.attrs.items()}
            attrs.pop("created", None)
            data = np.asarray(node[()]).tobytes() if isinstance(node, h5py.Dataset) else None
            out[name] = (attrs, data)

        visit("/", f)
        f.visititems(visit)
    return out


def h5py_floor(split: Path, out: Path) -> tuple[int, float]:
    """Frames and seconds of h5py writing the split's frames, kernels and sharp frames alone
    (its gzip filter at the export's level with shuffle, one frame per chunk, one thread)."""
    seconds, frames = 0.0, 0
    with h5py.File(split, "r") as source, h5py.File(out, "w") as target:
        for name, sequence in source["sequences"].items():
            arrays = [sequence["frames/blurred"], sequence["psf/kernels"]]
            if "sharp" in sequence["frames"]:
                arrays.append(sequence["frames/sharp"])
            outputs = [
                target.create_dataset(
                    f"{name}/{i}", shape=a.shape, dtype=a.dtype, chunks=(1, *a.shape[1:]),
                    compression="gzip", compression_opts=FRAME_GZIP_LEVEL, shuffle=True,
                )
                for i, a in enumerate(arrays)
            ]  # fmt: skip
            for k in range(arrays[0].shape[0]):
                chunks = [a[k] for a in arrays]
                began = time.perf_counter()
                for output, chunk in zip(outputs, chunks, strict=True):
                    output[k] = chunk
                seconds += time.perf_counter() - began
            frames += arrays[0].shape[0]
    return frames, seconds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenario", default="sensorhex-35")
    parser.add_argument("--duration", type=float, default=8.0, help="seconds of walk")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--recording", type=Path, help="a recording with its sync beside it")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="lbds-export-bench-") as name:
        folder = Path(name)
        recording = args.recording
        if recording is None:
            recording = folder / f"{args.scenario}.mcap"
            print(f"simulating {args.scenario}, {args.duration:g} s (not timed) …", flush=True)
            run = scenario(args.scenario, duration_s=args.duration)
            simulate(run, out=recording, seed=args.seed)
            began = time.perf_counter()
            sync = synchronise(recording)
            print(f"lbds sync (not in the export): {time.perf_counter() - began:.1f} s")
            default_sync_path(recording).write_text(json.dumps(sync.to_json()))
        serial, pooled = folder / "serial.h5", folder / "pooled.h5"

        profile = cProfile.Profile(time.process_time)
        cpu = time.process_time()
        profile.enable()
        summary = export_split([recording], split="SensoRHex", out=serial, workers=1)
        profile.disable()
        serial_cpu = time.process_time() - cpu
        frames = sum(summary.sequences.values())

        began, cpu = time.perf_counter(), time.process_time()
        children = resource.getrusage(resource.RUSAGE_CHILDREN)
        export_split([recording], split="SensoRHex", out=pooled, workers=args.workers)
        pooled_s = time.perf_counter() - began
        main_cpu = time.process_time() - cpu
        after = resource.getrusage(resource.RUSAGE_CHILDREN)  # the workers, joined at the end
        workers_cpu = after.ru_utime + after.ru_stime - children.ru_utime - children.ru_stime
        identical = contents(pooled) == contents(serial)
        floor_frames, floor_s = h5py_floor(pooled, folder / "floor.h5")

    costs = profiled_costs(pstats.Stats(profile))
    print(f"\nserial export (1 worker, cProfile): {serial_cpu:.1f} CPU s for {frames} frames")
    print(f"{'cost':<44}{'CPU ms/frame':>13}{'share':>8}")
    named = 0.0
    for label, seconds in costs.items():
        named += 0.0 if label.startswith("  ") else seconds
        print(f"{label:<44}{1e3 * seconds / frames:>13.1f}{seconds / serial_cpu:>8.0%}")
    other = serial_cpu - named
    print(f"{'other':<44}{1e3 * other / frames:>13.1f}{other / serial_cpu:>8.0%}")

    fps = frames / pooled_s
    floor_fps = floor_frames / floor_s
    print(f"\nexport on {args.workers} workers: {pooled_s:.1f} s, {fps:.1f} frames/s; "
          f"the same file as the serial export: {'yes' if identical else 'NO'}")  # fmt: skip
    idle_s = max(main_cpu, (main_cpu + workers_cpu) / args.workers)
    print(f"  CPU: main process {main_cpu:.1f} s, workers {workers_cpu:.1f} s; on {args.workers} "
          f"idle cores at least {idle_s:.1f} s, {frames / idle_s:.1f} frames/s")  # fmt: skip
    print(f"floor, h5py writing the same arrays alone: {floor_fps:.1f} frames/s; "
          f"export / floor time per frame: {floor_fps / fps:.2f}")  # fmt: skip
    verdict = "PASS" if fps >= TARGET_FPS and identical else "FAIL"
    print(f"export ≥ {TARGET_FPS:g} frames/s, identical: {verdict} ({fps:.1f} frames/s)")


if __name__ == "__main__":
    main()
