"""Speed of ``lbds export`` on 2 workers against one, its costs per frame, and its floor.

    .venv/bin/python bench/export_speed.py [--scenario sensorhex-35] [--duration 8] [--seed 1]
        [--workers 2] [--recording RUN.mcap|RUN.parts.json]

Simulates one run of the virtual rig and synchronises it (neither timed into the export), or
takes ``--recording`` with its ``RUN.sync.json`` beside it (a recording in parts from
``bench/recording_parts.py --keep DIR``). Then, in this one run:

1. the export on one worker (in this process): its CPU time per frame, split into the named
   costs, each function timed where it is called (reading the sensor streams, image decode,
   trajectories, corner projection, blur extents, PSF rasterisation, the §3.3 estimate,
   deflate, …; the rest, the HDF5 writes among it, as "other"; no profiler, whose overhead
   would swell the many small calls of the CDR decoding);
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
import contextlib
import importlib
import inspect
import json
import resource
import tempfile
import time
from collections.abc import Callable, Iterator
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

#: The costs timed in the serial export: label → (module, attribute) of the function that
#: does it, as its caller looks it up (each wrapped for the run; none calls another of them).
COSTS: dict[str, tuple[str, str]] = {
    "sensor streams (read_sensor_streams)": ("lbds.dataset.timeline", "read_sensor_streams"),
    "image decode (zstd, CDR)": ("lbds.dataset.export.batches", "iter_images"),
    "sharp references read (simulated runs)": (
        "lbds.acquire.virtual_rig.sharp_references", "SharpReferences.get",
    ),
    "trajectories, corners, blur extents": ("lbds.dataset.export.robot", "frame_geometry"),
    "  of which corner projection": ("lbds.dataset.export.robot", "projected_corners"),
    "  of which blur extents": ("lbds.dataset.export.robot", "blur_extents_px"),
    "recording checksum (sha256)": ("lbds.dataset.export.run", "sha256_of"),
    "PSF rasterisation": ("lbds.dataset.psf", "rasterise_many"),
    "§3.3 estimate": ("lbds.dataset.export.batches", "block_estimates"),
    "kernel checks, deflate (FrameLayout.encode)": (
        "lbds.dataset.split_writer", "FrameLayout.encode",
    ),
}  # fmt: skip


@contextlib.contextmanager
def timed_costs() -> Iterator[dict[str, float]]:
    """CPU seconds spent in each of :data:`COSTS` while the block runs (in this process)."""
    spent = dict.fromkeys(COSTS, 0.0)
    restore = []
    for label, (module_name, attribute) in COSTS.items():
        owner: Any = importlib.import_module(module_name)
        *outer, name = attribute.split(".")
        for part in outer:
            owner = getattr(owner, part)
        original = getattr(owner, name)
        setattr(owner, name, _timer(original, label, spent))
        restore.append((owner, name, original))
    try:
        yield spent
    finally:
        for owner, name, original in restore:
            setattr(owner, name, original)


def _timer(function: Callable[..., Any], label: str, spent: dict[str, float]) -> Any:
    def timed(*args: Any, **kwargs: Any) -> Any:
        began = time.process_time()
        try:
            result = function(*args, **kwargs)
        finally:
            spent[label] += time.process_time() - began
        return _timed_items(result, label, spent) if inspect.isgenerator(result) else result

    return timed


def _timed_items(items: Iterator[Any], label: str, spent: dict[str, float]) -> Iterator[Any]:
    """A generator's items, the time of producing each booked to ``label``."""
    while True:
        began = time.process_time()
        try:
            item = next(items)
        except StopIteration:
            return
        finally:
            spent[label] += time.process_time() - began
        yield item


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

        with timed_costs() as costs:
            cpu = time.process_time()
            summary = export_split([recording], split="SensoRHex", out=serial, workers=1)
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

    print(f"\nserial export (1 worker): {serial_cpu:.1f} CPU s for {frames} frames")
    print(f"{'cost':<44}{'CPU ms/frame':>13}{'share':>8}")
    named = 0.0
    for label, seconds in costs.items():
        named += 0.0 if label.startswith("  ") else seconds
        print(f"{label:<44}{1e3 * seconds / frames:>13.1f}{seconds / serial_cpu:>8.0%}")
    other = serial_cpu - named
    label = "other (HDF5 writes, timeline, motion slices, …)"
    print(f"{label:<44}{1e3 * other / frames:>13.1f}{other / serial_cpu:>8.0%}")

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
