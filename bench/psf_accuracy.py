"""Accuracy of the PSFs ``lbds export`` writes, and of its §3.3 std blur estimates.

    .venv/bin/python bench/psf_accuracy.py [--speeds 08,48] [--seeds 1] [--duration 12]
                                            [--grid 5x7]

For every SensoRHex speed and seed: simulate a run of the virtual rig (cut to ``--duration``
seconds, default 12 s to keep the bench affordable; ``0`` keeps Table 4.3's), synchronise it
(:func:`lbds.dataset.camera_sync.synchronise`) and plan its sequence exactly as ``lbds export``
does (:func:`lbds.dataset.export.plan_sequence`: FOG rotation, mocap translation, wall depth from
the calibration's target, mid-exposure reference, on a Gy × Gx grid of tiles). Per frame and tile:

* the *estimated* trajectory: the plan's (the kernels the split stores are its rasters);
* the *true* trajectory: the exact pixel path of the tile centre
  (:func:`lbds.acquire.virtual_rig.imaging.pixel_trajectories`, full 6-D motion, the textured
  wall) over the frame's TRUE exposure window, mid-exposure reference;

both rasterised by :func:`~lbds.dataset.psf.rasterise_many` with the same kernel size. Figures:
the normalised cross-correlation of the two kernels (a timing error shows as a shift) and the
blur-length error ``|blur_extent(estimated) − blur_extent(true)|`` px. Per frame: the plan's §3.3
estimate (blocks of 10 frames, linear fit) against the truth's ``frames[i].blur_px`` (the
thesis: 1.26 px mean error, 2.90 px standard deviation). Targets: median NCC ≥ 0.9, median
blur-length error ≤ 1 px.
"""

# K is a matrix, as in the thesis.
# ruff: noqa: N806

import argparse
import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from lbds.acquire.virtual_rig import imaging
from lbds.acquire.virtual_rig.runs import build_run
from lbds.acquire.virtual_rig.scenarios import SCENARIOS, scenario
from lbds.acquire.virtual_rig.simulate import simulate, truth_paths
from lbds.dataset import psf
from lbds.dataset.camera_sync import synchronise
from lbds.dataset.export import plan_sequence

FloatArray = NDArray[np.float64]

SPEEDS = tuple(name.removeprefix("sensorhex-") for name in SCENARIOS if name.startswith("sensor"))
SAMPLES = 65  # sub-instants per exposure, odd so the middle one is mid-exposure
NCC_TARGET = 0.9
BLUR_ERROR_TARGET_PX = 1.0
THESIS_MEAN_PX, THESIS_STD_PX = 1.26, 2.90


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


def ncc(a: FloatArray, b: FloatArray) -> FloatArray:
    """Normalised cross-correlation (zero lag) of kernel stacks (P, k, k) → (P,)."""
    a = a.reshape(len(a), -1) - a.reshape(len(a), -1).mean(axis=1, keepdims=True)
    b = b.reshape(len(b), -1) - b.reshape(len(b), -1).mean(axis=1, keepdims=True)
    denominator = np.sqrt((a * a).sum(axis=1) * (b * b).sum(axis=1))
    with np.errstate(invalid="ignore", divide="ignore"):
        return (a * b).sum(axis=1) / denominator


def run_one(
    name: str, seed: int, duration_s: float, grid: tuple[int, int], folder: Path
) -> RunResult:
    """Simulate, synchronise, plan and evaluate one run; its files are deleted afterwards."""
    chosen = scenario(name, duration_s=duration_s or None)
    out = folder / f"{name}-{seed}.mcap"
    began = time.perf_counter()
    simulate(chosen, out=out, seed=seed)
    json_path, npz_path = truth_paths(out)
    try:
        truth = json.loads(json_path.read_text())
        plan = plan_sequence(out, synchronise(out).to_json(), grid=grid)
    finally:
        for path in (out, json_path, npz_path):
            path.unlink(missing_ok=True)
    run = build_run(chosen, seed)  # the exact motion and scene (deterministic in the seed)
    frames = {int(f["frame_id"]): f for f in truth["frames"]}
    K = np.asarray(truth["calibration"]["camera_matrix"], dtype=float)
    centers = plan.centers.reshape(-1, 2)
    nccs, errors, lengths = [], [], []
    for estimated_offsets, frame_id in zip(plan.paths, plan.frame_ids, strict=True):
        start, end = frames[int(frame_id)]["t_exposure_s"]
        t_true = np.linspace(start, end, SAMPLES)
        p_wc, r_wc = run.motion.pose(t_true)
        true_paths = imaging.pixel_trajectories(
            run.scene, K, r_wc, p_wc, centers, reference_index=SAMPLES // 2
        )
        true_offsets = true_paths - centers[None]
        valid = np.all(np.isfinite(true_offsets), axis=(0, 2))
        est, tru = estimated_offsets[:, valid], true_offsets[:, valid]
        size = min(psf.kernel_size_for(np.concatenate([est, tru])), psf.DEFAULT_MAX_SIZE)
        nccs.append(ncc(psf.rasterise_many(est, size=size), psf.rasterise_many(tru, size=size)))
        true_len = np.asarray(psf.blur_extent_px(tru))
        errors.append(np.abs(np.asarray(psf.blur_extent_px(est)) - true_len))
        lengths.append(true_len)
    true_blur = np.array([frames[int(i)]["blur_px"] for i in plan.frame_ids])
    return RunResult(
        name=name,
        seed=seed,
        frames=len(plan.frame_ids),
        ncc=np.concatenate(nccs),
        blur_error_px=np.concatenate(errors),
        true_blur_px=np.concatenate(lengths),
        std_error_px=plan.blur_estimate_px - true_blur,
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
        f"{SAMPLES} sub-instants per exposure; PSFs as lbds export plans them",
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
