"""Accuracy of the PSFs estimated from the synchronised FOG, and of the §3.3 std blur measure.

    .venv/bin/python bench/psf_accuracy.py [--speeds 08,48] [--seeds 1] [--duration 12]
                                            [--grid 5x7]

For every SensoRHex speed and seed: simulate a run of the virtual rig (cut to ``--duration``
seconds, default 12 s to keep the bench affordable; ``0`` keeps Table 4.3's), synchronise it
(:func:`lbds.dataset.camera_sync.synchronise`) and, per frame, on a Gy × Gx grid of tiles:

* the *estimated* PSFs, as the pipeline can make them: the recorded FOG angles, turned into camera
  axes with the calibration's ``R_camera_fog`` and differentiated into rates, on the host
  timeline of the sync result's FOG map; the frame's exposure window from the sync result's
  camera map (``offset_s + exposure_start_offset_s``) and ``exposure_s``;
  :func:`~lbds.dataset.psf.rotations_from_rates` and :func:`~lbds.dataset.psf.psf_grid`
  (rotation only, mid-exposure reference);
* the *true* PSFs: the exact pixel trajectories of the tile centres
  (:func:`lbds.dataset.virtual_rig.imaging.pixel_trajectories`, full 6-D motion, the textured
  wall) over the frame's TRUE exposure window, rasterised by
  :func:`~lbds.dataset.psf.rasterise_many` with the same kernel size.

Per frame and tile: the normalised cross-correlation of the two kernels (both centred on their
own mid-exposure point, so a timing error shows as a shift) and the blur-length error
``|blur_extent(estimated) − blur_extent(true)|`` px. Per frame: the §3.3 std measure
(:func:`lbds.dataset.blur_measure.blur_estimates_sequence`, thesis defaults: blocks of 10
frames, linear fit) against the truth's ``frames[i].blur_px`` (the thesis: 1.26 px mean error,
2.90 px standard deviation). Targets: median NCC ≥ 0.9, median blur-length error ≤ 1 px.
"""

# K is a matrix, as in the thesis.
# ruff: noqa: N806

import argparse
import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbds.dataset import psf
from lbds.dataset.blur_measure import blur_estimates_sequence
from lbds.dataset.camera_sync import SyncResult, synchronise
from lbds.dataset.recording import Recording
from lbds.dataset.virtual_rig import imaging
from lbds.dataset.virtual_rig.scenarios import SCENARIOS, scenario
from lbds.dataset.virtual_rig.simulate import VirtualRun, build_run, simulate, truth_paths
from lbds.schemas.topics import CAMERA_IMAGE, CAMERA_INFO, FOG, META_CALIBRATION, META_RIG

FloatArray = NDArray[np.float64]

SPEEDS = tuple(name.removeprefix("sensorhex-") for name in SCENARIOS if name.startswith("sensor"))
SAMPLES = 65  # sub-instants per exposure, odd so the middle one is mid-exposure
NCC_TARGET = 0.9
BLUR_ERROR_TARGET_PX = 1.0
THESIS_MEAN_PX, THESIS_STD_PX = 1.26, 2.90


@dataclass(frozen=True)
class Recorded:
    """What the pipeline reads of a recording for the PSFs and the blur measure."""

    frame_ids: NDArray[np.int64]
    camera_device_s: FloatArray
    images: NDArray[np.uint8]
    fog_device_s: FloatArray
    fog_angle_rad: FloatArray
    camera_matrix: FloatArray
    image_size: tuple[int, int]
    r_camera_fog: FloatArray


@dataclass(frozen=True)
class RunResult:
    name: str
    seed: int
    frames: int
    ncc: FloatArray  # (frames · tiles,)
    blur_error_px: FloatArray  # (frames · tiles,)
    true_blur_px: FloatArray  # (frames · tiles,)
    std_error_px: FloatArray  # (frames,) signed, estimate − truth
    seconds: float


def read_recording(path: Path) -> Recorded:
    """Frame info, images and FOG samples of a recording, and its calibration."""
    with Recording(path) as rec:
        meta = rec.metadata()
        calibration = meta[META_CALIBRATION]
        fog_hz = float(meta.get(META_RIG, {}).get("devices", {}).get("fog", {}).get("rate_hz", 600))
        info: dict[int, float] = {}
        images: dict[int, NDArray[np.uint8]] = {}
        fog_counter: list[int] = []
        fog_angle: list[Any] = []
        for item in rec.messages([CAMERA_INFO.name, CAMERA_IMAGE.name, FOG.name]):
            msg = item.message
            if item.topic == CAMERA_INFO.name:
                info[int(msg.frame_id)] = msg.device_timestamp / msg.timestamp_tick_hz
            elif item.topic == CAMERA_IMAGE.name:
                data = np.frombuffer(bytes(msg.data), dtype=np.uint8)
                images[int(item.sequence)] = data.reshape(msg.height, msg.step)[:, : msg.width]
            else:
                fog_counter.append(int(msg.counter_unwrapped))
                fog_angle.append(msg.angle_rad)
    ids = np.array(sorted(set(info) & set(images)), dtype=np.int64)
    order = np.argsort(fog_counter)
    width, height = calibration["image_size"]
    return Recorded(
        frame_ids=ids,
        camera_device_s=np.array([info[int(i)] for i in ids]),
        images=np.stack([images[int(i)] for i in ids]),
        fog_device_s=np.asarray(fog_counter, dtype=float)[order] / fog_hz,
        fog_angle_rad=np.asarray(fog_angle, dtype=float)[order],
        camera_matrix=np.asarray(calibration["camera_matrix"], dtype=float),
        image_size=(int(width), int(height)),
        r_camera_fog=np.asarray(calibration["R_camera_fog"], dtype=float),
    )


def fog_rates(recorded: Recorded, sync: SyncResult) -> tuple[FloatArray, FloatArray]:
    """FOG rates in camera axes (N, 3) on the synchronised host timeline (N,)."""
    t = sync.clocks["fog"].host_time(recorded.fog_device_s)
    angle_c = recorded.fog_angle_rad @ recorded.r_camera_fog.T
    keep = np.concatenate([[True], np.diff(t) > 0])
    t, angle_c = t[keep], angle_c[keep]
    return t, np.gradient(angle_c, t, axis=0)


def ncc(a: FloatArray, b: FloatArray) -> FloatArray:
    """Normalised cross-correlation (zero lag) of kernel stacks (P, k, k) → (P,)."""
    a = a.reshape(len(a), -1) - a.reshape(len(a), -1).mean(axis=1, keepdims=True)
    b = b.reshape(len(b), -1) - b.reshape(len(b), -1).mean(axis=1, keepdims=True)
    denominator = np.sqrt((a * a).sum(axis=1) * (b * b).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return (a * b).sum(axis=1) / denominator


def frame_psfs(
    run: VirtualRun,
    recorded: Recorded,
    sync: SyncResult,
    t_fog: FloatArray,
    omega_c: FloatArray,
    index: int,
    true_window_s: tuple[float, float],
    grid: tuple[int, int],
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """One frame: NCC (P,), |blur-length error| (P,) and true blur length (P,) per tile."""
    K = recorded.camera_matrix
    camera = sync.clocks["camera"]
    start = float(camera.host_time(recorded.camera_device_s[index])) + sync.exposure_start_offset_s
    t_eval = np.linspace(start, start + sync.exposure_s, SAMPLES)
    rotations = psf.rotations_from_rates(t_fog, omega_c, t_eval[SAMPLES // 2], t_eval)
    centers = psf.tile_centers(recorded.image_size, grid).reshape(-1, 2)
    est_paths = psf.pixel_paths(K, rotations, centers)

    t_true = np.linspace(true_window_s[0], true_window_s[1], SAMPLES)
    p_wc, r_wc = run.motion.pose(t_true)
    true_paths = imaging.pixel_trajectories(
        run.scene, K, r_wc, p_wc, centers, reference_index=SAMPLES // 2
    )
    valid = np.all(np.isfinite(true_paths), axis=(0, 2)) & np.all(np.isfinite(est_paths), (0, 2))
    est_off = (est_paths - centers[None])[:, valid]
    true_off = (true_paths - centers[None])[:, valid]
    size = min(psf.kernel_size_for(np.concatenate([est_off, true_off])), psf.DEFAULT_MAX_SIZE)
    estimated, _ = psf.psf_grid(K, recorded.image_size, rotations, grid=grid, size=size)
    estimated = estimated.reshape(-1, size, size)[valid]
    true = psf.rasterise_many(true_off, size=size)
    true_len = np.asarray(psf.blur_extent_px(true_paths[:, valid]))
    est_len = np.asarray(psf.blur_extent_px(est_paths[:, valid]))
    return ncc(estimated.astype(float), true.astype(float)), np.abs(est_len - true_len), true_len


def run_one(
    name: str, seed: int, duration_s: float, grid: tuple[int, int], folder: Path
) -> RunResult:
    """Simulate, synchronise and evaluate one run; its files are deleted afterwards."""
    chosen = scenario(name, duration_s=duration_s or None)
    out = folder / f"{name}-{seed}.mcap"
    began = time.perf_counter()
    simulate(chosen, out=out, seed=seed)
    json_path, npz_path = truth_paths(out)
    try:
        truth = json.loads(json_path.read_text())
        sync = synchronise(out)
        recorded = read_recording(out)
    finally:
        for path in (out, json_path, npz_path):
            path.unlink(missing_ok=True)
    run = build_run(chosen, seed)  # the exact motion and scene (deterministic in the seed)
    windows = {int(f["frame_id"]): f["t_exposure_s"] for f in truth["frames"]}
    true_blur = {int(f["frame_id"]): float(f["blur_px"]) for f in truth["frames"]}
    t_fog, omega_c = fog_rates(recorded, sync)
    nccs, errors, lengths = [], [], []
    for index, frame_id in enumerate(recorded.frame_ids):
        window = windows[int(frame_id)]
        n, e, length = frame_psfs(
            run, recorded, sync, t_fog, omega_c, index, (window[0], window[1]), grid
        )
        nccs.append(n)
        errors.append(e)
        lengths.append(length)
    std = blur_estimates_sequence(recorded.images)
    std_error = std.blur_px - np.array([true_blur[int(i)] for i in recorded.frame_ids])
    return RunResult(
        name=name,
        seed=seed,
        frames=len(recorded.frame_ids),
        ncc=np.concatenate(nccs),
        blur_error_px=np.concatenate(errors),
        true_blur_px=np.concatenate(lengths),
        std_error_px=std_error,
        seconds=time.perf_counter() - began,
    )


HEADER = (
    f"{'scenario':<14}{'seed':>5}{'frames':>7}{'tiles':>7}{'true blur med':>14}"
    f"{'NCC med':>8}{'NCC p10':>8}{'len err med':>12}{'len err p90':>12}"
    f"{'std err mean':>13}{'std err std':>12}{'|std err|':>10}{'wall s':>8}"
)


def row(label: str, seed: str, frames: int, r: list[RunResult], seconds: float) -> str:
    ncc_all = np.concatenate([x.ncc for x in r])
    err = np.concatenate([x.blur_error_px for x in r])
    length = np.concatenate([x.true_blur_px for x in r])
    std = np.concatenate([x.std_error_px for x in r])
    return (
        f"{label:<14}{seed:>5}{frames:>7d}{ncc_all.size:>7d}{np.median(length):>14.2f}"
        f"{np.nanmedian(ncc_all):>8.3f}{np.nanpercentile(ncc_all, 10):>8.3f}"
        f"{np.median(err):>12.3f}{np.percentile(err, 90):>12.3f}"
        f"{std.mean():>13.2f}{std.std():>12.2f}{np.abs(std).mean():>10.2f}{seconds:>8.1f}"
    )


def parse_grid(text: str) -> tuple[int, int]:
    gy, gx = (int(v) for v in text.lower().split("x"))
    return gy, gx


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speeds", default=",".join(SPEEDS), help="e.g. 08,48 (cm/s)")
    parser.add_argument("--seeds", default="1")
    parser.add_argument(
        "--duration",
        type=float,
        default=12.0,
        help="seconds per run (default 12, to keep the bench affordable; 0: Table 4.3's)",
    )
    parser.add_argument("--grid", default="5x7", help="tiles, rows x columns (Gy x Gx)")
    args = parser.parse_args()
    names = [f"sensorhex-{int(v):02d}" for v in args.speeds.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    grid = parse_grid(args.grid)
    duration = f"{args.duration:g} s" if args.duration else "Table 4.3 durations"
    print(
        f"{len(names) * len(seeds)} runs ({duration} each), {grid[0]}x{grid[1]} tiles, "
        f"{SAMPLES} sub-instants per exposure; PSFs from the synchronised FOG, rotation only",
        flush=True,
    )
    print(HEADER, flush=True)
    results: list[RunResult] = []
    with tempfile.TemporaryDirectory(prefix="lbds-psf-bench-") as folder:
        for name in names:
            for seed in seeds:
                r = run_one(name, seed, args.duration, grid, Path(folder))
                results.append(r)
                print(row(r.name, str(r.seed), r.frames, [r], r.seconds), flush=True)
    frames = sum(r.frames for r in results)
    print(row("all", "-", frames, results, sum(r.seconds for r in results)), flush=True)
    print()
    ncc_all = np.concatenate([r.ncc for r in results])
    err_all = np.concatenate([r.blur_error_px for r in results])
    std_all = np.concatenate([r.std_error_px for r in results])
    worst_ncc = min(results, key=lambda r: float(np.nanmedian(r.ncc)))
    worst_err = max(results, key=lambda r: float(np.median(r.blur_error_px)))
    median_ncc = float(np.nanmedian(ncc_all))
    median_err = float(np.median(err_all))
    print(
        f"median NCC >= {NCC_TARGET}: {'PASS' if median_ncc >= NCC_TARGET else 'FAIL'} "
        f"({median_ncc:.3f} over all tiles; worst run {worst_ncc.name} seed {worst_ncc.seed}: "
        f"{np.nanmedian(worst_ncc.ncc):.3f})",
        flush=True,
    )
    print(
        f"median blur-length error <= {BLUR_ERROR_TARGET_PX:g} px: "
        f"{'PASS' if median_err <= BLUR_ERROR_TARGET_PX else 'FAIL'} ({median_err:.3f} px; "
        f"worst run {worst_err.name} seed {worst_err.seed}: "
        f"{np.median(worst_err.blur_error_px):.3f} px)",
        flush=True,
    )
    print(
        f"std blur measure (§3.3) vs truth blur_px: mean error {std_all.mean():+.2f} px, "
        f"std {std_all.std():.2f} px, mean |error| {np.abs(std_all).mean():.2f} px over "
        f"{std_all.size} frames (thesis: {THESIS_MEAN_PX} px mean, {THESIS_STD_PX} px std; "
        "no target)",
        flush=True,
    )


if __name__ == "__main__":
    main()
