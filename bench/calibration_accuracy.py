"""Accuracy of ``lbds calibrate`` on the virtual rig, and of sync and PSFs on a calibrated lens;
the coverage of the σ it prints, on EuRoC's imu_april and on the virtual rig.

    .venv/bin/python bench/calibration_accuracy.py [--lenses pinhole,radtan,fisheye] [--seeds 1]
        [--duration 60] [--readout 0.02] [--mounting-error 3] [--rig-seed 5]
        [--sensorhex-duration 12 (0: none)] [--grid 5x7] [--keep DIR] [--subsets 20] [--no-rig]

σ coverage (issue 23), printed as the share of cases within 2σ (target: 90 % or more):

* EuRoC cam0 (``tests/data/fixtures/euroc-imu-april``), ``--subsets`` random subsets of 300 of
  its 1416 views, each calibrated as ``lbds calibrate camera`` does (60 views chosen): fx, fy,
  cx, cy against the calibration from 300 views spread over all of them;
* the camera–IMU rotation (published intrinsics) on random halves of the views and on windows of
  30 % of the run, about each camera axis, against the whole run's;
* the virtual rig: over every lens and ``--seeds``, the intrinsics and both gyros' rotations
  against the truth (give ten seeds or more for a figure that means something).

Per lens and seed, as a user would with a real rig, through the command line:

1. ``lbds simulate calib-checkerboard`` with ``--lens``, ``--readout``, ``--mounting-error`` and
   ``--rig-seed`` (the rig: the same in every run of one lens);
2. ``lbds calibrate camera`` on its images with the truth's target spec and the datasheet line
   delay (readout ÷ rows); figures: fx, fy relative error (%), cx, cy error (px), RMS;
3. ``lbds calibrate camera-imu`` for the FOG and for the 3DM-GX1; figures: the angle between the
   estimated and the true ``R_camera_<gyro>`` (deg), the time offset's error (ms) and the bias
   error (deg/h for the FOG, deg/s for the GX1). The true offset is what ``camera-imu`` estimates
   on a recording (``dataset/calibration/camera_imu_inputs.py``): row 0's mid-exposure instant as
   the gyro's fitted clock places it, minus the frame's stamp through the camera's receive
   envelope (median over frames).

Then, for every lens, a SensoRHex run (22 cm/s, ``--sensorhex-duration`` s) of the same rig with
another seed, synchronised as ``lbds sync --calibration`` with the three files does: the exposure-
start error against the truth (as ``bench/sync_accuracy.py`` measures it) and the PSFs ``lbds
export`` plans with the files against the exact trajectories through the TRUE camera, each PSF grid
row over its own true exposure window (normalised cross-correlation, as ``bench/psf_accuracy.py``).
Targets (issue 11, fisheye with a 0.02 s readout): focal lengths within 0.3 %, rotation within
0.1°, offset within 0.2 ms, sync within 0.5 ms, median kernel NCC ≥ 0.9.
"""

# K is a matrix, as in the thesis.
# ruff: noqa: N806

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))
from psf_accuracy import ncc
from sync_accuracy import compare

from lbds.acquire.virtual_rig import imaging
from lbds.acquire.virtual_rig.runs import build_run
from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.dataset import psf
from lbds.dataset.camera_sync import synchronise
from lbds.dataset.clock_fit import fit_clock
from lbds.dataset.export import plan_sequence
from lbds.dataset.sync_streams import fit_sensor_clocks, seconds_since
from lbds.schemas.calibration import with_overrides
from lbds.schemas.camera import Camera
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.streams import read_sensor_streams
from lbds.schemas.topics import META_CALIBRATION, META_RUN

LBDS = str(Path(sys.executable).with_name("lbds"))
FIXTURE = Path(__file__).resolve().parents[1] / "tests/data/fixtures/euroc-imu-april"
EUROC_TARGET = "aprilgrid:6x6:0.088:0.3"
#: Views drawn for each EuRoC subset (of 1416).
EUROC_SUBSET_VIEWS = 300
GYROS = {"fog": "/fog", "imu": "/imu/raw"}
SAMPLES = 65


def lbds(*args: object) -> None:
    """Run one lbds command; its output goes to the terminal only when it fails."""
    done = subprocess.run([LBDS, *map(str, args)], capture_output=True, text=True, check=False)
    if done.returncode:
        raise SystemExit(f"lbds {' '.join(map(str, args))} failed:\n{done.stderr.strip()}")


def rotation_error_deg(a: Any, b: Any) -> float:
    return float(np.degrees(Rotation.from_matrix(np.asarray(a) @ np.asarray(b).T).magnitude()))


def true_offsets_s(recording: Path, truth: dict[str, Any]) -> dict[str, float]:
    """Per gyro, the time offset ``camera-imu`` should find on this recording (module docstring)."""
    with Recording(recording) as rec:
        meta = rec.metadata()
        origin = int(meta[META_RUN]["time_origin_ns"])
        streams = read_sensor_streams(rec, imu_topics=[])
    fits = fit_sensor_clocks(streams, origin, [])
    info = streams.camera
    assert info is not None
    device_s = info.device_s
    camera_map = fit_clock(device_s, seconds_since(info.log_time_ns, origin))
    ids = info.frame_id.astype(int).tolist()
    mapped = dict(zip(ids, camera_map.host_time(device_s), strict=True))
    frames = [f for f in truth["frames"] if int(f["frame_id"]) in mapped]
    mid = np.array([f["t_exposure_s"][0] for f in frames]) + 0.5 * truth["camera"]["exposure_s"]
    stamps = np.array([mapped[int(f["frame_id"])] for f in frames])
    offsets = {}
    for name in GYROS:
        true_clock = truth["clocks"][name]
        device = (mid - true_clock["offset_s"]) / true_clock["rate"]
        offsets[name] = float(np.median(fits[name].host_time(device) - stamps))
    return offsets


def calibrate(
    lens: str, seed: int, args: argparse.Namespace, folder: Path
) -> tuple[dict[str, float], list[Path]]:
    """Simulate the checkerboard run, calibrate it, and compare with the truth."""
    run = folder / f"calib-{lens}-{seed}.mcap"
    rig = ["--lens", lens, "--readout", args.readout, "--mounting-error", args.mounting_error]
    rig += ["--rig-seed", args.rig_seed]
    began = time.perf_counter()
    lbds("simulate", "calib-checkerboard", "--out", run, "--seed", seed, "--duration",
         args.duration, *rig)  # fmt: skip
    truth = json.loads(run.with_suffix(".truth.json").read_text())
    true = truth["calibration"]
    height = int(true["image_size"][1])
    camera_file = folder / f"camera-{lens}-{seed}.yaml"
    lbds("calibrate", "camera", run, "--target", truth["target"], "--lens", lens, "--out",
         camera_file, "--line-delay", args.readout / height)  # fmt: skip
    estimated = yaml.safe_load(camera_file.read_text())
    K, K_true = np.asarray(estimated["camera_matrix"]), np.asarray(true["camera_matrix"])
    sigma = estimated["intrinsics_sigma"]
    truth_values = (K_true[0, 0], K_true[1, 1], K_true[0, 2], K_true[1, 2])
    values = (K[0, 0], K[1, 1], K[0, 2], K[1, 2])
    z = {
        f"z_{name}": (value - true_value) / sigma[name]
        for name, value, true_value in zip(
            ("fx", "fy", "cx", "cy"), values, truth_values, strict=True
        )
    }
    figures = z | {
        "fx_%": 100 * (K[0, 0] / K_true[0, 0] - 1),
        "fy_%": 100 * (K[1, 1] / K_true[1, 1] - 1),
        "cx_px": K[0, 2] - K_true[0, 2],
        "cy_px": K[1, 2] - K_true[1, 2],
        "rms_px": estimated["rms_px"],
    }
    files = [camera_file]
    offsets = true_offsets_s(run, truth)
    for name, topic in GYROS.items():
        out = folder / f"{name}-{lens}-{seed}.yaml"
        lbds("calibrate", "camera-imu", run, "--camera", camera_file, "--target", truth["target"],
             "--gyro", topic, "--out", out)  # fmt: skip
        result = yaml.safe_load(out.read_text())
        bias = np.asarray(result["gyro_bias_rad_s"]) - truth["sensors"][name]["gyro_bias_rad_s"]
        scale = 3600.0 if name == "fog" else 1.0  # deg/h for the FOG, deg/s for the GX1
        error = Rotation.from_matrix(
            np.asarray(result[f"R_camera_{name}"]) @ np.asarray(true[f"R_camera_{name}"]).T
        ).as_rotvec(degrees=True)  # camera axes
        for axis, e, s_deg in zip("xyz", error, result["rotation_sigma_deg"], strict=True):
            figures[f"z_R_{name}_{axis}"] = e / s_deg
        figures |= {
            f"R_{name}_deg": rotation_error_deg(
                result[f"R_camera_{name}"], true[f"R_camera_{name}"]
            ),
            f"dt_{name}_ms": 1e3 * (result["time_offset_s"] - offsets[name]),
            f"bias_{name}": float(np.degrees(np.linalg.norm(bias)) * scale),
        }
        files.append(out)
    figures["seconds"] = time.perf_counter() - began
    return figures, files


def sensorhex(
    lens: str, files: list[Path], args: argparse.Namespace, folder: Path
) -> dict[str, float]:
    """Sync and PSFs of a SensoRHex run with the calibrated camera (module docstring)."""
    run = folder / f"hex22-{lens}.mcap"
    lbds("simulate", "sensorhex-22", "--out", run, "--seed", 100 + args.rig_seed, "--duration",
         args.sensorhex_duration, "--lens", lens, "--readout", args.readout, "--mounting-error",
         args.mounting_error, "--rig-seed", args.rig_seed)  # fmt: skip
    with Recording(run) as rec:  # what lbds sync --calibration FILE … does
        record = with_overrides(rec.metadata()[META_CALIBRATION], files)
    result = synchronise(run, calibration=record)
    truth = json.loads(run.with_suffix(".truth.json").read_text())
    errors = compare(result, truth, truth["frames"][-1]["t_exposure_s"][1])
    sync_json = result.to_json()
    plan = plan_sequence(run, sync_json, grid=args.grid, calibration_files=files)
    chosen = scenario(
        "sensorhex-22", duration_s=args.sensorhex_duration, lens=lens, readout_s=args.readout,
        mounting_error_deg=args.mounting_error, rig_seed=args.rig_seed,
    )  # fmt: skip
    virtual = build_run(chosen, 100 + args.rig_seed)
    camera = Camera.from_calibration(truth["calibration"])
    frames = {int(f["frame_id"]): f for f in truth["frames"]}
    centers = plan.centers  # (Gy, Gx, 2)
    nccs = []
    for estimated, frame_id in zip(plan.paths, plan.frame_ids, strict=True):
        start, end = frames[int(frame_id)]["t_exposure_s"]
        rows = []
        for row_centers in centers:
            delay = float(camera.row_delay_s(row_centers[0, 1]))
            p_wc, r_wc = virtual.motion.pose(np.linspace(start, end, SAMPLES) + delay)
            rows.append(
                imaging.pixel_trajectories(
                    virtual.scene, camera, r_wc, p_wc, row_centers, reference_index=SAMPLES // 2
                )
            )
        true_offsets = np.concatenate(rows, axis=1) - centers.reshape(1, -1, 2)
        valid = np.all(np.isfinite(true_offsets), axis=(0, 2))
        est, tru = estimated[:, valid], true_offsets[:, valid]
        size = min(psf.kernel_size_for(np.concatenate([est, tru])), psf.DEFAULT_MAX_SIZE)
        nccs.append(ncc(psf.rasterise_many(est, size=size), psf.rasterise_many(tru, size=size)))
    all_ncc = np.concatenate(nccs)
    return {
        "sync_ms": 1e3 * errors["camera_start_s"],
        "ncc_median": float(np.nanmedian(all_ncc)),
        "ncc_p10": float(np.nanpercentile(all_ncc, 10)),
        "tiles": float(all_ncc.size),
    }


def coverage_line(label: str, z: dict[str, list[float]]) -> str:
    """``label: within 2σ fx 95 % (19/20) …`` from each quantity's errors over σ."""
    parts = []
    for name, values in z.items():
        inside = int(np.sum(np.abs(values) <= 2.0))
        parts.append(f"{name} {100 * inside / len(values):.0f} % ({inside}/{len(values)})")
    return f"{label}: within 2σ " + ", ".join(parts)


def euroc_coverage(fixture: Path, subsets: int, seed: int) -> None:
    """σ coverage on real footage (module docstring): intrinsics over random view subsets
    against the 300-view calibration; the camera–IMU rotation over random view subsets and
    over windows of the run against the whole run's, with the published intrinsics."""
    from lbds.dataset.calibration.camera_imu import calibrate_camera_gyro
    from lbds.dataset.calibration.camera_imu_inputs import csv_inputs
    from lbds.dataset.calibration.intrinsics import calibrate_intrinsics
    from lbds.dataset.calibration.view_poses import view_poses

    rng = np.random.default_rng(seed)
    inputs = csv_inputs(
        fixture / "cam0_aprilgrid.csv.gz", fixture / "imu0.csv.gz", target=EUROC_TARGET
    )
    views, size, names = inputs.views, (752, 480), ("fx", "fy", "cx", "cy")

    def intrinsics(chosen: list[Any], most: int) -> tuple[Any, Any]:
        result = calibrate_intrinsics(chosen, image_size=size, max_views=most)
        K = result.camera.camera_matrix
        return np.array([K[0, 0], K[1, 1], K[0, 2], K[1, 2]]), np.array(
            [result.sigma[n] for n in names]
        )

    began = time.perf_counter()
    reference, _ = intrinsics(views, 300)
    z: dict[str, list[float]] = {n: [] for n in names}
    for _ in range(subsets):
        pick = np.sort(rng.choice(len(views), EUROC_SUBSET_VIEWS, replace=False))
        value, sigma = intrinsics([views[i] for i in pick], 60)
        for n, e, s_ in zip(names, value - reference, sigma, strict=True):
            z[n].append(e / s_)
    print(
        coverage_line(
            f"EuRoC cam0, {subsets} random subsets of {EUROC_SUBSET_VIEWS} of {len(views)} views "
            "(60 used), against the 300-view calibration",
            z,
        )
    )
    camera = Camera.from_calibration(published_camera(fixture))
    poses = view_poses(views, camera, origin_ns=inputs.gyro.origin_ns, times_s=inputs.view_times_s)
    gyro = (inputs.gyro.t_s, inputs.gyro.omega)
    whole = calibrate_camera_gyro(poses.t_s, poses.R_target_camera, *gyro)
    n = poses.t_s.size
    window = int(0.3 * n)
    picks = {
        "random halves of the views": lambda: np.sort(rng.choice(n, n // 2, replace=False)),
        "windows of 30 % of the run": lambda: np.arange(window) + rng.integers(0, n - window),
    }
    for label, pick_of in picks.items():
        z_r: dict[str, list[float]] = {f"R about {a}": [] for a in "xyz"}
        for _ in range(subsets):
            pick = pick_of()
            fit = calibrate_camera_gyro(poses.t_s[pick], poses.R_target_camera[pick], *gyro)
            error = Rotation.from_matrix(fit.R_camera_gyro @ whole.R_camera_gyro.T)
            errors = error.as_rotvec(degrees=True)  # camera axes
            for key, e, s_ in zip(z_r, errors, fit.rotation_sigma_deg, strict=True):
                z_r[key].append(e / s_)
        print(coverage_line(f"EuRoC camera-imu, {subsets} {label}, against the whole run's", z_r))
    print(f"(EuRoC coverage in {time.perf_counter() - began:.0f} s)")


def published_camera(fixture: Path) -> dict[str, Any]:
    """EuRoC's published cam0 calibration as a calibration file's fields."""
    sensor = yaml.safe_load((fixture / "cam0_sensor.yaml").read_text().replace("%YAML:1.0", ""))
    fu, fv, cu, cv = sensor["intrinsics"]
    return {
        "camera_matrix": [[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]],
        "distortion": sensor["distortion_coefficients"],
        "lens_model": "radtan",
        "image_size": sensor["resolution"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--lenses", default="pinhole,radtan,fisheye")
    parser.add_argument("--seeds", default="1")
    parser.add_argument("--duration", type=float, default=60.0)
    parser.add_argument("--readout", type=float, default=0.02)
    parser.add_argument("--mounting-error", type=float, default=3.0)
    parser.add_argument("--rig-seed", type=int, default=5)
    parser.add_argument("--sensorhex-duration", type=float, default=12.0)
    parser.add_argument("--grid", default="5x7")
    parser.add_argument("--keep", type=Path, help="keep the runs and calibration files here")
    parser.add_argument("--subsets", type=int, default=20, help="EuRoC view subsets (0: none)")
    parser.add_argument("--fixture", type=Path, default=FIXTURE)
    parser.add_argument("--no-rig", action="store_true", help="only the EuRoC coverage")
    args = parser.parse_args()
    if args.subsets:
        euroc_coverage(args.fixture, args.subsets, seed=1)
    if args.no_rig:
        return
    rows, cols = (int(v) for v in args.grid.split("x"))
    args.grid = (rows, cols)
    folder = Path(tempfile.mkdtemp(prefix="lbds-calib-")) if args.keep is None else args.keep
    folder.mkdir(parents=True, exist_ok=True)
    print(
        f"calib-checkerboard {args.duration:g} s, readout {args.readout:g} s, mounting error "
        f"{args.mounting_error:g}°, rig seed {args.rig_seed}; sensorhex-22 "
        f"{args.sensorhex_duration:g} s with the same rig"
    )
    keys = ["fx_%", "fy_%", "cx_px", "cy_px", "rms_px", "R_fog_deg", "dt_fog_ms", "bias_fog",
            "R_imu_deg", "dt_imu_ms", "bias_imu", "seconds"]  # fmt: skip
    print(f"{'lens':<8}{'seed':>5}" + "".join(f"{k:>11}" for k in keys))
    z: dict[str, list[float]] = {}
    try:
        for lens in args.lenses.split(","):
            files: list[Path] = []
            for seed in (int(s) for s in args.seeds.split(",")):
                figures, files = calibrate(lens, seed, args, folder)
                print(f"{lens:<8}{seed:>5}" + "".join(f"{figures[k]:>11.3f}" for k in keys))
                for key, value in figures.items():
                    if key.startswith("z_"):
                        z.setdefault(key.removeprefix("z_"), []).append(value)
            if args.sensorhex_duration <= 0:  # the σ coverage only
                continue
            hex_figures = sensorhex(lens, files, args, folder)
            print(
                f"{lens:<8} sensorhex-22 with the last seed's calibration: exposure start "
                f"{hex_figures['sync_ms']:.3f} ms from the truth, kernel NCC median "
                f"{hex_figures['ncc_median']:.3f} (p10 {hex_figures['ncc_p10']:.3f}, "
                f"{hex_figures['tiles']:.0f} tiles)"
            )
    finally:
        if args.keep is None:
            shutil.rmtree(folder, ignore_errors=True)
    print("bias: FOG in deg/h, GX1 in deg/s; offsets and angles against the truth file")
    print(coverage_line("virtual rig, every lens and seed, against the truth", z))


if __name__ == "__main__":
    main()
