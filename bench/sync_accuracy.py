"""Accuracy and speed of the offline synchronisation on simulated SensoRHex runs (thesis §4.5).

    .venv/bin/python bench/sync_accuracy.py [--speeds 08,48] [--seeds 1,2,3] [--duration 12]
                                             [--true-fps default,14]

For every SensoRHex speed (``sensorhex-08 … sensorhex-48``), seed and camera-rate case (the
scenario's default true rate, 14.98 fps, and the thesis's 15 → 14 fps case, ``--true-fps 14``),
with the scenario's default 10 % mocap loss: simulate a run of the virtual rig, synchronise it
with :func:`lbds.dataset.camera_sync.synchronise` and compare the maps with the run's truth.

Every run is cut to ``--duration`` seconds (default 12 s, shorter than Table 4.3's 17–39 s, to
keep the bench affordable: 36 runs take about 10 minutes on two cores; ``--duration 0`` keeps each
scenario's own duration).

One row per run:

* ``cam start ms``: largest error of the exposure-start time the camera map gives, over the
  frames' device-time span (the returned camera offset absorbs the exposure start delay, so
  ``offset_s + exposure_start_offset_s`` of the result is compared with the truth's
  ``clocks.camera.offset_s + camera.exposure_start_offset_s``, module docstring of
  :mod:`lbds.dataset.camera_sync`);
* ``cam rate ppm``: ``(rate / true rate − 1) · 10⁶`` of the camera map;
* ``fog/imu/mocap ms``: largest host-time error of each sensor map over the run's device-time
  span (a linear map's error is largest at an end of the span, not at device time 0);
* ``sync s``: wall time of :func:`synchronise` alone (not the simulation), and per recorded s;
* ``mid err ms``, ``95% CI ms``, ``covers``: the camera's exposure-start error at the middle of
  the frames' span (fitted − true), the result's bootstrap 95 % interval around the fitted start
  (``SyncResult.camera_exposure_start_ci_s`` minus the fitted offset), and whether the truth lies
  inside it; then the alignment's peak ratio, correlation and inlier pairs (the margins of
  :mod:`lbds.dataset.sync_checks`).

Then the targets: camera exposure start ≤ 0.5 ms and rate ≤ 50 ppm in every run (PASS/FAIL with
the worst case), and the synchronisation time per recorded second (a 40 s recording in < 20 s).
"""

import argparse
import json
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lbds.acquire.virtual_rig.scenarios import SCENARIOS, scenario
from lbds.acquire.virtual_rig.simulate import simulate, truth_paths
from lbds.dataset.camera_sync import SyncResult, synchronise
from lbds.dataset.sync_checks import MIN_CORRELATION, MIN_INLIER_PAIRS, MIN_PEAK_RATIO

SPEEDS = tuple(name.removeprefix("sensorhex-") for name in SCENARIOS if name.startswith("sensor"))
SENSORS = ("fog", "imu", "mocap")
CAMERA_START_TARGET_MS = 0.5
CAMERA_RATE_TARGET_PPM = 50.0
SYNC_TARGET_S = 20.0  # for a recording of …
SYNC_TARGET_RECORDED_S = 40.0


@dataclass(frozen=True)
class RunResult:
    """One run's errors against the truth."""

    name: str
    seed: int
    fps_case: str
    frames: int
    recorded_s: float
    camera_start_ms: float
    camera_rate_ppm: float
    sensor_ms: dict[str, float]
    sync_s: float
    mid_error_ms: float = float("nan")
    fog_mid_ms: float = float("nan")
    ci_ms: tuple[float, float] = (float("nan"), float("nan"))
    peak_ratio: float = float("nan")
    correlation: float = float("nan")
    n_pairs: int = 0

    @property
    def covers(self) -> bool:
        """Whether the truth lies in the interval: true − fitted ∈ [low, high]."""
        return self.ci_ms[0] <= -self.mid_error_ms <= self.ci_ms[1]

    @property
    def covers_alignment(self) -> bool:
        """Whether the interval holds the error of the alignment alone (camera − FOG map)."""
        return self.ci_ms[0] <= -(self.mid_error_ms - self.fog_mid_ms) <= self.ci_ms[1]


def map_error_s(
    fitted_rate: float,
    fitted_offset: float,
    true_rate: float,
    true_offset: float,
    device_span_s: tuple[float, float],
) -> float:
    """Largest |fitted − true| host time over a device-time span (at one of its ends)."""
    device = np.asarray(device_span_s, dtype=float)
    fitted = fitted_rate * device + fitted_offset
    true = true_rate * device + true_offset
    return float(np.max(np.abs(fitted - true)))


def device_span(clock: dict[str, float], host_span_s: tuple[float, float]) -> tuple[float, float]:
    """Device times (true map) of the ends of a host-time span."""
    lo, hi = ((h - clock["offset_s"]) / clock["rate"] for h in host_span_s)
    return float(lo), float(hi)


def compare(result: SyncResult, truth: dict[str, Any], run_end_s: float) -> dict[str, float]:
    """Errors of a synchronisation against the truth: camera start (s), rate (ppm), sensors (s)."""
    clocks = truth["clocks"]
    cam_true = clocks["camera"]
    delay = truth["camera"]["exposure_start_offset_s"]
    starts = [f["t_exposure_s"][0] for f in truth["frames"]]
    # The frames' stamp events on the host timeline, then their device times (true map).
    cam_span = device_span(cam_true, (min(starts) - delay, max(starts) - delay))
    cam = result.clocks["camera"]
    errors = {
        "camera_start_s": map_error_s(
            cam.rate,
            result.camera_exposure_start_offset_s,
            cam_true["rate"],
            cam_true["offset_s"] + delay,
            cam_span,
        ),
        "camera_rate_ppm": (cam.rate / cam_true["rate"] - 1.0) * 1e6,
    }
    mid = 0.5 * (cam_span[0] + cam_span[1])
    fitted_mid = cam.rate * mid + result.camera_exposure_start_offset_s
    errors["camera_mid_s"] = fitted_mid - (cam_true["rate"] * mid + cam_true["offset_s"] + delay)
    ci = result.camera_exposure_start_ci_s
    centre = result.camera_exposure_start_offset_s
    errors["ci_low_s"] = float("nan") if ci is None else ci[0] - centre
    errors["ci_high_s"] = float("nan") if ci is None else ci[1] - centre
    # The images are aligned with the FOG as its map places it: the FOG map's own error at the
    # frames' mid time passes into the camera's (the interval is that of the alignment alone).
    t_mid = cam_true["rate"] * mid + cam_true["offset_s"] + delay
    fog_error = float("nan")
    if "fog" in result.clocks and "fog" in clocks:
        fog_device = (t_mid - clocks["fog"]["offset_s"]) / clocks["fog"]["rate"]
        fog_error = result.clocks["fog"].rate * fog_device + result.clocks["fog"].offset_s - t_mid
    errors["fog_mid_s"] = fog_error
    for name in SENSORS:
        if name not in result.clocks or name not in clocks:
            errors[name] = float("nan")
            continue
        fitted, true = result.clocks[name], clocks[name]
        span = device_span(true, (0.0, run_end_s))
        errors[name] = map_error_s(
            fitted.rate, fitted.offset_s, true["rate"], true["offset_s"], span
        )
    return errors


def run_one(name: str, seed: int, fps_case: str, duration_s: float, folder: Path) -> RunResult:
    """Simulate, synchronise and compare one run; its files are deleted afterwards."""
    true_fps = None if fps_case == "default" else float(fps_case)
    chosen = scenario(name, duration_s=duration_s or None, true_fps=true_fps)
    out = folder / f"{name}-{seed}-{fps_case}.mcap"
    sim = simulate(chosen, out=out, seed=seed)
    json_path, npz_path = truth_paths(out)
    try:
        truth = json.loads(json_path.read_text())
        start = time.perf_counter()
        result = synchronise(out)
        sync_s = time.perf_counter() - start
    finally:
        for path in (out, json_path, npz_path):
            path.unlink(missing_ok=True)
    errors = compare(result, truth, sim.duration_s)
    return RunResult(
        name=name,
        seed=seed,
        fps_case=fps_case,
        frames=sim.frames,
        recorded_s=sim.duration_s,
        camera_start_ms=errors["camera_start_s"] * 1e3,
        camera_rate_ppm=errors["camera_rate_ppm"],
        sensor_ms={s: errors[s] * 1e3 for s in SENSORS},
        sync_s=sync_s,
        mid_error_ms=errors["camera_mid_s"] * 1e3,
        fog_mid_ms=errors["fog_mid_s"] * 1e3,
        ci_ms=(errors["ci_low_s"] * 1e3, errors["ci_high_s"] * 1e3),
        peak_ratio=float("nan") if result.shift is None else result.shift.peak_ratio,
        correlation=float("nan") if result.shift is None else result.shift.correlation,
        n_pairs=0 if result.shift is None else result.shift.n_pairs,
    )


HEADER = (
    f"{'scenario':<14}{'seed':>5}{'true fps':>9}{'frames':>7}{'rec s':>7}"
    f"{'cam start ms':>13}{'cam rate ppm':>13}{'fog ms':>8}{'imu ms':>8}{'mocap ms':>9}"
    f"{'sync s':>8}{'s/rec s':>8}"
    f"{'mid err ms':>11}{'95% CI ms':>17}{'covers':>7}{'fog mid':>8}{'c-fog':>6}"
    f"{'peak':>7}{'corr':>7}{'pairs':>6}"
)


def row(r: RunResult) -> str:
    return (
        f"{r.name:<14}{r.seed:>5d}{r.fps_case:>9}{r.frames:>7d}{r.recorded_s:>7.1f}"
        f"{r.camera_start_ms:>13.3f}{r.camera_rate_ppm:>13.1f}"
        f"{r.sensor_ms['fog']:>8.3f}{r.sensor_ms['imu']:>8.3f}{r.sensor_ms['mocap']:>9.3f}"
        f"{r.sync_s:>8.2f}{r.sync_s / r.recorded_s:>8.3f}"
        f"{r.mid_error_ms:>11.3f}{f'{r.ci_ms[0]:+.3f} {r.ci_ms[1]:+.3f}':>17}"
        f"{'yes' if r.covers else 'NO':>7}{r.fog_mid_ms:>8.3f}"
        f"{'yes' if r.covers_alignment else 'NO':>6}"
        f"{r.peak_ratio:>7.1f}{r.correlation:>7.3f}{r.n_pairs:>6d}"
    )


def label(r: RunResult) -> str:
    return f"{r.name} seed {r.seed} true fps {r.fps_case}"


def summary(results: list[RunResult]) -> list[str]:
    """The target lines."""
    worst_start = max(results, key=lambda r: r.camera_start_ms)
    worst_rate = max(results, key=lambda r: abs(r.camera_rate_ppm))
    ok_start = all(r.camera_start_ms <= CAMERA_START_TARGET_MS for r in results)
    ok_rate = all(abs(r.camera_rate_ppm) <= CAMERA_RATE_TARGET_PPM for r in results)
    lines = [
        f"camera exposure start <= {CAMERA_START_TARGET_MS} ms at every speed: "
        f"{'PASS' if ok_start else 'FAIL'} (worst {worst_start.camera_start_ms:.3f} ms, "
        f"{label(worst_start)})",
        f"camera rate <= {CAMERA_RATE_TARGET_PPM:.0f} ppm at every speed: "
        f"{'PASS' if ok_rate else 'FAIL'} (worst {worst_rate.camera_rate_ppm:+.1f} ppm, "
        f"{label(worst_rate)})",
    ]
    for name in SENSORS:
        worst = results[int(np.argmax([r.sensor_ms[name] for r in results]))]
        lines.append(
            f"{name} map: worst {worst.sensor_ms[name]:.3f} ms ({label(worst)}) (no target)"
        )
    covered = sum(r.covers for r in results)
    widths = [r.ci_ms[1] - r.ci_ms[0] for r in results]
    lines.append(
        f"95 % interval covers the true exposure start in {covered} of {len(results)} runs "
        f"(median width {np.median(widths):.3f} ms, widest {np.max(widths):.3f} ms); the "
        f"alignment's own error (camera − FOG map) in {sum(r.covers_alignment for r in results)}"
    )
    lines.append(
        f"alignment margins: peak ratio >= {min(r.peak_ratio for r in results):.1f}, "
        f"correlation >= {min(r.correlation for r in results):.3f}, "
        f">= {min(r.n_pairs for r in results)} inlier pairs (sync_checks: {MIN_PEAK_RATIO:g}, "
        f"{MIN_CORRELATION:g}, {MIN_INLIER_PAIRS})"
    )
    total_sync = sum(r.sync_s for r in results)
    total_recorded = sum(r.recorded_s for r in results)
    per_s = total_sync / total_recorded
    worst_per_s = max(results, key=lambda r: r.sync_s / r.recorded_s)
    worst_ratio = worst_per_s.sync_s / worst_per_s.recorded_s
    target = SYNC_TARGET_S / SYNC_TARGET_RECORDED_S
    lines.append(
        f"sync time per recorded s <= {target:.2f} (a {SYNC_TARGET_RECORDED_S:.0f} s recording "
        f"in < {SYNC_TARGET_S:.0f} s): {'PASS' if worst_ratio <= target else 'FAIL'} "
        f"(mean {per_s:.3f} s/s -> {per_s * SYNC_TARGET_RECORDED_S:.1f} s for "
        f"{SYNC_TARGET_RECORDED_S:.0f} s; worst {worst_ratio:.3f} s/s, {label(worst_per_s)})"
    )
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--speeds", default=",".join(SPEEDS), help="e.g. 08,48 (cm/s)")
    parser.add_argument("--seeds", default="1,2,3")
    parser.add_argument(
        "--duration",
        type=float,
        default=12.0,
        help="seconds per run (default 12, to keep the bench affordable; 0: Table 4.3's)",
    )
    parser.add_argument(
        "--true-fps", default="default,14", help="camera rate cases: 'default' and/or fps values"
    )
    args = parser.parse_args()
    names = [f"sensorhex-{int(v):02d}" for v in args.speeds.split(",")]
    seeds = [int(s) for s in args.seeds.split(",")]
    cases = [c.strip() for c in args.true_fps.split(",")]
    total = len(names) * len(seeds) * len(cases)
    duration = f"{args.duration:g} s" if args.duration else "Table 4.3 durations"
    print(f"{total} runs ({duration} each), mocap loss: scenario default (10 %)", flush=True)
    print(HEADER, flush=True)
    results: list[RunResult] = []
    with tempfile.TemporaryDirectory(prefix="lbds-sync-bench-") as folder:
        for name in names:
            for case in cases:
                for seed in seeds:
                    result = run_one(name, seed, case, args.duration, Path(folder))
                    results.append(result)
                    print(row(result), flush=True)
    print()
    for line in summary(results):
        print(line, flush=True)


if __name__ == "__main__":
    main()
