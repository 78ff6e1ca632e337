"""``lbds record --adaptive-exposure``: per-frame blur of SensoRHex at 48 cm/s, fixed vs adaptive.

    .venv/bin/python bench/adaptive_exposure.py [--scenario sensorhex-48] [--seed 0]
        [--max-blur 10] [--duration S] [--plot docs/adaptive_exposure.png] [--keep DIR]

Twice, with the same seed (the same walk): the scenario's devices are emulated as ``lbds emulate``
serves them (in this process, so that the virtual camera's truth is at hand), ``lbds record``
records them in a process of its own (once at the rig file's fixed 30 ms exposure, once with
``--adaptive-exposure MAX_BLUR``), then ``lbds sync`` and ``lbds export`` turn each recording into
a split, which ``lbds validate`` checks. One row per run (:data:`HEADER`): frames, the exposures
used, the 95th percentile, median and largest of each frame's blur length from the export's PSFs
(``frames/blur_px``: the largest extent over the PSF grid), the truth's p95 (the blur the virtual
camera rendered), the sync's error against the truth and the virtual camera's control latency;
then the issue's acceptance (adaptive p95 ≤ MAX_BLUR where the fixed run's exceeds it) as
PASS/FAIL, and a plot of the two distributions (and of the adaptive run's exposure over time).

Run it alone: the emulated camera renders its frames in real time on the machine's cores (two
render workers), so another heavy process makes frames late or lost (the ``late`` and ``lost``
columns) and can leave the fixed run too few frames for ``lbds sync``. About 100 s on two cores.
"""

import argparse
import json
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py
import matplotlib
import numpy as np

from lbds.schemas.clock import ClockMap

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from lbds.acquire.emulate import start_emulation
from lbds.acquire.rig import save_rig
from lbds.acquire.virtual_rig.scenarios import scenario

LBDS = str(Path(sys.executable).with_name("lbds"))


@dataclass
class RunFigures:
    """One recording's outcome."""

    mode: str
    exposure_ms: np.ndarray  # per exported frame
    blur_px: np.ndarray  # per exported frame, from the export's PSFs
    t_s: np.ndarray  # exposure start of each exported frame, s from the first
    truth_blur_px: np.ndarray  # per frame sent, the virtual camera's truth
    sent: int
    dropped: int
    late: int
    recorded: int
    wall_s: float
    sync_error_ms: np.ndarray  # per frame: the sync's exposure start − the truth's, on FOG time
    latency_frames: np.ndarray  # per setting that took effect: frames from arrival to first use

    def line(self, limit: float) -> str:
        """One row of :data:`HEADER`."""
        exposure = self.exposure_ms
        return (
            f"{self.mode:9s} {self.recorded:6d} {self.dropped:5d} {self.late:5d}  "
            f"{exposure.min():5.2f} … {exposure.max():5.2f} ({np.median(exposure):5.2f})  "
            f"{np.percentile(self.blur_px, 95):6.2f} {np.median(self.blur_px):6.2f} "
            f"{self.blur_px.max():6.2f}  {np.mean(self.blur_px > limit) * 100:5.1f} %  "
            f"{np.percentile(self.truth_blur_px, 95):6.2f}  "
            f"{np.median(self.sync_error_ms):+6.2f} {np.max(np.abs(self.sync_error_ms)):5.2f}  "
            + (
                f"{np.median(self.latency_frames):4.0f} {np.max(self.latency_frames):4.0f}"
                if self.latency_frames.size
                else f"{'–':>4s} {'–':>4s}"
            )
        )


#: Columns: frames exported, frames the camera lost and sent late; exposure in ms (min … max,
#: median); the export's per-frame blur in px (p95, median, max) and the share over the limit;
#: the truth's blur p95 (px); the sync's exposure-start error against the FOG in ms (median,
#: largest); the virtual camera's control latency in frames (median, largest).
HEADER = (
    f"{'run':9s} {'frames':>6s} {'lost':>5s} {'late':>5s}  {'exposure ms':21s}  {'p95':>6s} "
    f"{'median':>6s} {'max':>6s}  {'> limit':>7s}  {'truth':>6s}  {'sync':>6s} {'worst':>5s}  "
    f"{'lag':>4s} {'max':>4s}"
)


def run_lbds(*args: str) -> None:
    done = subprocess.run([LBDS, *args], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    if done.returncode != 0:
        raise SystemExit(f"lbds {args[0]} failed: {done.stderr.decode().strip()[-1500:]}")


def one_run(
    mode: str, name: str, *, seed: int, duration: float | None, limit: float, folder: Path
) -> RunFigures:
    """Emulate, record (fixed or adaptive), sync and export one run."""
    started = time.monotonic()
    emulation = start_emulation(scenario(name, duration_s=duration), seed=seed, natnet_ports=(0, 0))
    rig = folder / f"{mode}.rig.yaml"
    recording = folder / f"{mode}.mcap"
    try:
        save_rig(emulation.rig, rig)
        command = [LBDS, "record", "--rig", str(rig), "--out", str(recording)]
        if mode == "adaptive":
            command += ["--adaptive-exposure", f"{limit:g}"]
        process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)

        def stop_after_the_run() -> None:
            while not emulation.finished and process.poll() is None:
                time.sleep(0.2)
            time.sleep(0.5)
            process.send_signal(signal.SIGINT)

        threading.Thread(target=stop_after_the_run, daemon=True).start()
        _, stderr = process.communicate()
        if process.returncode != 0:
            raise SystemExit(f"lbds record ({mode}) failed: {stderr.decode()[-2000:]}")
    finally:
        emulation.stop()
    camera = emulation.camera
    sync = folder / f"{mode}.sync.json"
    split = folder / f"{mode}.h5"
    run_lbds("sync", str(recording), "--out", str(sync))
    run_lbds("export", str(recording), "--split", "SensoRHex", "--out", str(split), "--sync",
             str(sync))  # fmt: skip
    run_lbds("validate", str(split))
    sync_error_ms = _sync_error_ms(sync, emulation)
    with h5py.File(split, "r") as h5:
        (sequence,) = h5["sequences"].values()
        blur = np.asarray(sequence["frames/blur_px"])
        windows = np.asarray(sequence["frames/t_exposure"])
    return RunFigures(
        mode=mode,
        exposure_ms=np.diff(windows, axis=1)[:, 0] * 1e3,
        blur_px=blur,
        t_s=windows[:, 0] - windows[0, 0],
        truth_blur_px=np.asarray(camera.sent_blur_px),
        sent=len(camera.sent),
        dropped=camera.dropped,
        late=camera.late,
        recorded=int(blur.size),
        wall_s=time.monotonic() - started,
        sync_error_ms=sync_error_ms,
        latency_frames=_latency_frames(camera),
    )


def _latency_frames(camera: Any) -> np.ndarray:
    """Per new setting the virtual camera took: frames from the one being sent when it arrived
    to the first one sent with it (a setting no frame had, replaced first, is left out; a resent
    unchanged setting is not a new one)."""
    sent = [(h.frame_id - 1, (h.exposure_s, h.gain_db)) for h in camera.sent]
    changes: list[tuple[tuple[float, float], int]] = []
    for _, exposure, gain, head in camera.settings:
        if not changes or changes[-1][0] != (exposure, gain):
            changes.append(((exposure, gain), head))
    lags: list[int] = []
    for k, (value, head) in enumerate(changes):
        again = next((h for v, h in changes[k + 1 :] if v == value), len(camera.headers))
        first = next((i for i, v in sent if head <= i < again and v == value), None)
        if first is not None:
            lags.append(first - head)
    return np.asarray(lags, dtype=float)


def _sync_error_ms(sync_path: Path, emulation: Any) -> np.ndarray:
    """Each frame's exposure start as ``lbds sync`` places it against the FOG, minus the truth.

    The run's truth gives each frame's true stamp and exposure start and the FOG's true clock;
    the sync maps both devices onto the host: the error is the sync's camera start minus the
    sync's host time of the FOG sample taken at the true start (what the PSFs depend on).
    """
    document = json.loads(sync_path.read_text())
    run = emulation.camera.run
    camera_map = ClockMap.from_json(document["clocks"]["camera"])
    fog_map = ClockMap.from_json(document["clocks"]["fog"])
    offset = float(document["camera"].get("exposure_start_offset_s", 0.0))
    stamps = np.array([e.stamp_s for e in run.exposures])
    starts = np.array([e.start_s for e in run.exposures])
    placed = camera_map.host_time(run.camera_clock.device_time(stamps)) + offset
    truth = fog_map.host_time(run.streams["fog"].clock.device_time(starts))
    return np.asarray((placed - truth) * 1e3)


def plot(runs: list[RunFigures], limit: float, path: Path, title: str) -> None:
    figure, (left, right) = plt.subplots(1, 2, figsize=(12, 4.2))
    colours = {"fixed": "tab:red", "adaptive": "tab:blue"}
    top = max(float(r.blur_px.max()) for r in runs)
    bins = np.linspace(0.0, top * 1.02, 60)
    for r in runs:
        p95 = np.percentile(r.blur_px, 95)
        label = f"{r.mode} ({np.median(r.exposure_ms):.1f} ms median): p95 {p95:.1f} px"
        left.hist(r.blur_px, bins=bins, alpha=0.55, color=colours[r.mode], label=label)
        left.axvline(p95, color=colours[r.mode], linestyle=":", linewidth=1.5)
    left.axvline(limit, color="black", linewidth=1.2, label=f"limit {limit:g} px")
    left.set_xlabel("per-frame blur length from lbds export's PSFs (px)")
    left.set_ylabel("frames")
    left.legend(fontsize=8)
    left.set_title(title, fontsize=10)
    adaptive = next((r for r in runs if r.mode == "adaptive"), None)
    fixed = next((r for r in runs if r.mode == "fixed"), None)
    if adaptive is not None:
        right.plot(
            adaptive.t_s, adaptive.blur_px, ".", color="tab:blue", ms=3, label="adaptive blur"
        )
        if fixed is not None:
            right.plot(fixed.t_s, fixed.blur_px, ".", color="tab:red", ms=3, alpha=0.5,
                       label="fixed blur")  # fmt: skip
        right.axhline(limit, color="black", linewidth=1.0)
        right.set_xlabel("time (s)")
        right.set_ylabel("blur (px)")
        twin = right.twinx()
        twin.plot(adaptive.t_s, adaptive.exposure_ms, "-", color="tab:green", linewidth=1.0,
                  label="adaptive exposure")  # fmt: skip
        twin.set_ylabel("exposure (ms)", color="tab:green")
        right.legend(loc="upper left", fontsize=8)
        right.set_title("per frame over the run", fontsize=10)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(f".{path.name}.partial.png")
    figure.savefig(partial, dpi=110)
    plt.close(figure)
    partial.replace(path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--scenario", default="sensorhex-48")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--max-blur", type=float, default=10.0)
    parser.add_argument("--duration", type=float, default=None, help="s (default: the scenario's)")
    parser.add_argument("--plot", type=Path, default=Path("docs/adaptive_exposure.png"))
    parser.add_argument("--keep", type=Path, default=None, help="keep recordings and splits here")
    parser.add_argument("--modes", default="fixed,adaptive")
    args = parser.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="lbds-adaptive-")) if args.keep is None else args.keep
    folder.mkdir(parents=True, exist_ok=True)
    runs = []
    try:
        for mode in args.modes.split(","):
            print(f"{mode}: lbds emulate {args.scenario} (seed {args.seed}) → lbds record → "
                  "lbds sync → lbds export", flush=True)  # fmt: skip
            figures = one_run(
                mode, args.scenario, seed=args.seed, duration=args.duration,
                limit=args.max_blur, folder=folder,
            )  # fmt: skip
            print(f"  {figures.wall_s:.0f} s", flush=True)
            runs.append(figures)
    finally:
        if args.keep is None:
            shutil.rmtree(folder, ignore_errors=True)
    print(HEADER)
    for figures in runs:
        print(figures.line(args.max_blur))
    title = f"lbds emulate {args.scenario} (seed {args.seed}), fixed vs --adaptive-exposure"
    title += f" {args.max_blur:g}"
    plot(runs, args.max_blur, args.plot, title)
    print(f"plot: {args.plot}")
    by_mode = {r.mode: r for r in runs}
    if {"fixed", "adaptive"} <= set(by_mode):
        fixed = float(np.percentile(by_mode["fixed"].blur_px, 95))
        adaptive = float(np.percentile(by_mode["adaptive"].blur_px, 95))
        ok = adaptive <= args.max_blur < fixed
        verdict = "PASS" if ok else "FAIL"
        print(
            f"{verdict}: adaptive p95 {adaptive:.2f} px ≤ {args.max_blur:g} px < fixed p95 "
            f"{fixed:.2f} px (export's PSFs)"
        )


if __name__ == "__main__":
    main()
