"""Speed of the deblurring functions on a 1280×960 float32 frame, against scikit-image.

    .venv/bin/python bench/deblur_speed.py [--repeats N] [--split SensoRHex.h5] [--robot-only]

The sharp frame is ``skimage.data.camera()`` resized to 1280×960 and scaled to ``[0, 1]``
(float32), blurred by :func:`lbds.tools.restoration.blur` (symmetric boundary) with a 20 px
horizontal linear PSF (:func:`lbds.dataset.psf.linear_psf`) and, as the second case, a 30 px
oblique one rising at 30° to the right on screen (``angle_rad`` -30°: ``linear_psf`` measures
angles towards +y, rows down), plus Gaussian noise (``--noise``, default σ = 0.005). Every
figure is the median of ``--repeats`` (>= 5) timed calls (``time.perf_counter``) after one
untimed warm-up call, all in one run:

* one FFT round trip of the frame (``scipy.fft.rfft2`` + ``irfft2``, ``workers=-1``), the
  baseline the targets are expressed in;
* our :func:`wiener` (``nsr=0.01``) vs ``skimage.restoration.wiener`` (``balance=0.01``; its
  regulariser is the Laplacian, not a constant, so the two are comparable, not identical);
* our :func:`richardson_lucy` (30 iterations) vs ``skimage.restoration.richardson_lucy``
  (``num_iter=30``);
* our :func:`krishnan_fergus` with ``alpha`` 2/3 and 1/2 (``lam=2000``);
* our :func:`multi_image` on two frames (the 20 px and the 30 px blur), ``mode="select"``,
  ``mode="regularised"`` and ``mode="rl"`` (30 iterations; no target, it is iterative);
* issue 12's ratios against single-frame R-L on the oblique frame, measured in the same run:
  multi-frame R-L on two frames of it (target 1.5×) and spatially varying R-L on a 5 × 7 grid
  of its kernel, the robot split's grid (target 2×): :func:`richardson_lucy_varying` (one
  global blur model, what ``lbds bench`` runs), beside the independent tiles of :func:`tiled`
  blended bilinearly; then both on a genuinely varying grid (a turn about the optical axis, up
  to 30 px at the corners), with their PSNR;
* issue 22's ratios on a real robot grid: the largest-blur frame of a sensorhex-22 split
  (``--split``, else one made in a temporary folder by ``lbds simulate sensorhex-22 --seed 4
  --duration 6`` and ``lbds export``: frame 64, 28 px, 5 × 7 grid of 22-29 × 3-10 px kernels),
  R-L, Wiener, Krishnan-Fergus and MID (R-L, two frames) in their spatially varying versions
  (:mod:`lbds.tools.restoration.varying`) against the uniform ones with the grid's centre
  kernel, on one thread (``lbds bench``'s workers) and on all cores: medians of back-to-back
  pairs, wall and CPU time, with caches warm and with the frame's padding and filters computed
  afresh ("cold", a frame seen once); and each result's PSNR against the frame's sharp
  reference beside today's independent tiles' (target: within 0.1 dB) and, for R-L, the former
  global model's (blend 0.25).

Krishnan-Fergus has no reference column: "the fastest public Python port" named by the issue is
not installed here (we found none on PyPI), so KF is compared against its 0.5 s target only.

The table gives, per method, our median seconds, the reference's (where one exists), the ratio
reference/ours (> 1: ours is faster), ours / one FFT round trip, and the PSNR (dB, full frame,
results clipped to ``[0, 1]``) of each result against the sharp frame, so that speed is not
bought with wrong output. The issue's targets follow as PASS/FAIL lines: Wiener and multi-image
within 3× of one FFT round trip (issue 5's target, met with ``boundary="reflect"``, the padding
of that time; the default ``"pad"`` estimates the scene beyond the frame first, a few R-L
iterations on strips along the borders, and its rows show what that costs); RL-30 at least 3×
faster than scikit-image's; Krishnan-Fergus
at most 0.5 s per frame.
"""

from __future__ import annotations

import argparse
import functools
import math
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib.metadata import version
from pathlib import Path
from typing import Any, Literal

import cv2
import numpy as np
import numpy.typing as npt
import scipy.fft as sfft
from skimage import restoration
from skimage.data import camera
from skimage.metrics import peak_signal_noise_ratio

from lbds.dataset.psf import linear_psf
from lbds.dataset.split import open_split
from lbds.tools.restoration import (
    blur,
    clear_filter_cache,
    krishnan_fergus,
    krishnan_fergus_varying,
    multi_image,
    multi_image_varying,
    richardson_lucy,
    richardson_lucy_varying,
    set_fft_threads,
    tiled,
    wiener,
    wiener_varying,
)
from lbds.tools.restoration.boundary import PADDINGS
from lbds.tools.restoration.filter_flow import blend_windows

WIDTH, HEIGHT = 1280, 960
NSR = 0.01  # our Wiener / multi-image noise-to-signal ratio
MULTI_RL_TARGET = 1.5  # issue 12: multi-frame R-L at most this times single-frame R-L
TILED_TARGET = 2.0  # issue 12: spatially varying R-L at most this times the uniform one
BALANCE = 0.01  # skimage.restoration.wiener's balance
RL_ITERATIONS = 30
KF_LAM = 2000.0
FFT_FACTOR_TARGET = 3.0  # Wiener and multi-image: within 3× of one FFT round trip
RL_SPEEDUP_TARGET = 3.0  # RL-30: >= 3× faster than skimage
KF_SECONDS_TARGET = 0.5  # Krishnan-Fergus: <= 0.5 s per frame
VARYING_TARGET = 1.5  # issue 22: spatially varying at most this times uniform on a robot frame
SAME_RESULT_DB = 0.1  # issue 22: ... with the tiling's PSNR to within this
LBDS = str(Path(sys.executable).with_name("lbds"))

Image = npt.NDArray[np.float32]


@dataclass
class Row:
    """One line of the table; ``key`` identifies it for the target checks."""

    key: str
    method: str
    ours_s: float
    ours_psnr: float
    ref_s: float | None = None
    ref_psnr: float | None = None


def median_time(fn: Callable[[], Any], repeats: int) -> tuple[float, Any]:
    """Median wall time of ``fn()`` over ``repeats`` calls after one warm-up; the warm-up result."""
    result = fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return statistics.median(times), result


def psnr(sharp: Image, result: npt.NDArray[Any]) -> float:
    """PSNR in dB of ``result`` (clipped to [0, 1]) against ``sharp``, data range 1."""
    clipped = np.clip(np.asarray(result, dtype=np.float64), 0.0, 1.0)
    return float(peak_signal_noise_ratio(sharp.astype(np.float64), clipped, data_range=1.0))


def sharp_frame() -> Image:
    """``skimage.data.camera()`` resized to WIDTH×HEIGHT, float32 in [0, 1]."""
    img = camera().astype(np.float32) / 255.0
    resized = cv2.resize(img, (WIDTH, HEIGHT), interpolation=cv2.INTER_CUBIC)
    return np.clip(resized, 0.0, 1.0).astype(np.float32)


def blurred_frame(
    sharp: Image, psf: npt.NDArray[np.float64], noise: float, rng: np.random.Generator
) -> Image:
    """``sharp`` blurred by ``psf`` (symmetric boundary) plus Gaussian noise of sigma ``noise``."""
    g = blur(sharp, psf, boundary="symmetric")
    g = g + rng.normal(0.0, noise, size=g.shape).astype(np.float32)
    return np.clip(g, 0.0, 1.0).astype(np.float32)


def spinning_blur(sharp: Image, centres: npt.NDArray[Any]) -> tuple[npt.NDArray[Any], Image]:
    """A turn about the optical axis during the exposure: at each grid centre a linear PSF
    across the radius, as long as the centre's distance from the middle times the turn (30 px
    at the corners); the frame blurred by it, each cell's blur blended bilinearly.

    Returns:
        The ``(5, 7, k, k)`` grid and the blurred frame.
    """
    offsets = centres - np.array([WIDTH / 2, HEIGHT / 2])
    radius = np.hypot(offsets[..., 0], offsets[..., 1])
    kernels = [
        [linear_psf(max(1.0, 30.0 * r / radius.max()), math.atan2(dx, -dy))
         for r, (dx, dy) in zip(row_r, row_o, strict=True)]
        for row_r, row_o in zip(radius, offsets, strict=True)
    ]  # fmt: skip
    size = max(k.shape[0] for row in kernels for k in row)
    grid = np.zeros((*centres.shape[:2], size, size), np.float32)
    for i, row in enumerate(kernels):
        for j, k in enumerate(row):
            o = (size - k.shape[0]) // 2
            grid[i, j, o : o + k.shape[0], o : o + k.shape[1]] = k
    return grid, grid_blur(sharp, grid, centres)


def grid_blur(sharp: Image, grid: npt.NDArray[Any], centres: npt.NDArray[Any]) -> Image:
    """``sharp`` blurred by each kernel of ``grid``, the results blended bilinearly."""
    weights_y = blend_windows(centres[:, 0, 1], sharp.shape[0], 1.0)
    weights_x = blend_windows(centres[0, :, 0], sharp.shape[1], 1.0)
    out = np.zeros_like(sharp)
    for i in range(grid.shape[0]):
        for j in range(grid.shape[1]):
            out += blur(sharp, grid[i, j]) * np.outer(weights_y[i], weights_x[j])
    return out


def fft_round_trip(frame: Image) -> Image:
    """One real FFT round trip of ``frame`` on all cores."""
    spectrum = sfft.rfft2(frame, workers=-1)
    return sfft.irfft2(spectrum, s=frame.shape, workers=-1)


def fmt(value: float | None, spec: str, width: int) -> str:
    """``value`` formatted with ``spec`` right-aligned in ``width``, or a dash if None."""
    return f"{'-':>{width}}" if value is None else f"{value:>{width}{spec}}"


def print_table(title: str, rows: list[Row], fft_s: float) -> None:
    """The table of ``rows``, timings also relative to the FFT round trip ``fft_s``."""
    print(f"\n{title}")
    header = (
        f"{'method':<26}{'ours s':>10}{'ref s':>10}{'ref/ours':>10}{'ours/FFT':>10}"
        f"{'PSNR ours':>11}{'PSNR ref':>10}"
    )
    print(header)
    print("-" * len(header))
    for r in rows:
        ratio = None if r.ref_s is None else r.ref_s / r.ours_s
        print(
            f"{r.method:<26}{r.ours_s:>10.4f}{fmt(r.ref_s, '.4f', 10)}{fmt(ratio, '.2f', 10)}"
            f"{r.ours_s / fft_s:>10.1f}{r.ours_psnr:>11.2f}{fmt(r.ref_psnr, '.2f', 10)}"
        )


def verdict(ok: bool) -> str:
    """PASS or FAIL."""
    return "PASS" if ok else "FAIL"


def bench_case(
    name: str, sharp: Image, g: Image, psf: npt.NDArray[np.float64], repeats: int
) -> list[Row]:
    """Time every single-frame method (ours and skimage's) on the blurred frame ``g``."""
    print(f"[{name}] timing ...", flush=True)
    rows: list[Row] = []

    t, ours = median_time(lambda: wiener(g, psf, nsr=NSR), repeats)
    t_ref, ref = median_time(lambda: restoration.wiener(g, psf, BALANCE), repeats)
    rows.append(Row("wiener", f"wiener nsr={NSR}", t, psnr(sharp, ours), t_ref, psnr(sharp, ref)))
    t, ours = median_time(lambda: wiener(g, psf, nsr=NSR, boundary="reflect"), repeats)
    rows.append(Row("wiener-reflect", f"wiener nsr={NSR} reflect", t, psnr(sharp, ours)))

    t, ours = median_time(lambda: richardson_lucy(g, psf, iterations=RL_ITERATIONS), repeats)
    t_ref, ref = median_time(
        lambda: restoration.richardson_lucy(g, psf, num_iter=RL_ITERATIONS), repeats
    )
    rows.append(
        Row(
            "rl",
            f"richardson_lucy {RL_ITERATIONS} it",
            t,
            psnr(sharp, ours),
            t_ref,
            psnr(sharp, ref),
        )
    )

    for label, alpha in (("2/3", 2.0 / 3.0), ("1/2", 0.5)):
        t, ours = median_time(
            functools.partial(krishnan_fergus, g, psf, lam=KF_LAM, alpha=alpha), repeats
        )
        rows.append(Row("kf", f"krishnan_fergus alpha={label}", t, psnr(sharp, ours)))
    return rows


def robot_split(path: Path | None, folder: Path) -> Path:
    """``path``, or a sensorhex-22 split made in ``folder`` (``lbds simulate sensorhex-22 --seed 4
    --duration 6``, then ``lbds export``: 89 frames, 5 × 7 PSF grids, sharp references)."""
    if path is not None:
        return path
    run, split = folder / "sensorhex-22.mcap", folder / "SensoRHex.h5"
    print("[robot] simulating and exporting a 6 s sensorhex-22 run ...", flush=True)
    for args in (
        ("simulate", "sensorhex-22", "--seed", 4, "--duration", 6, "--out", run),
        ("export", run, "--split", "SensoRHex", "--out", split),
    ):
        done = subprocess.run([LBDS, *map(str, args)], capture_output=True, text=True, check=False)
        if done.returncode:
            raise SystemExit(f"lbds {' '.join(map(str, args))} failed:\n{done.stderr.strip()}")
    return split


@dataclass
class RobotFrame:
    """The largest-blur frame of a robot split, MID's partner for it, and their grids.

    The partner is the frame's sharp reference under the next frame's PSF grid (blended
    bilinearly, :func:`grid_blur`) plus Gaussian noise: the neighbouring frames themselves show
    another view (6-7 dB against this frame's reference, and lbds bench registers them by the
    gyro's rotation, which is not what is timed here).
    """

    label: str
    blurred: Image
    sharp: Image
    grid: npt.NDArray[Any]
    centers: npt.NDArray[Any]
    partner: Image
    partner_grid: npt.NDArray[Any]


def robot_frame(path: Path, noise: float, rng: np.random.Generator) -> RobotFrame:
    """The frame with the largest blur of ``path``'s first sequence (float32 in [0, 1])."""
    with open_split(path) as split:
        seq = next(iter(split))
        n = int(np.argmax(seq.blur_px))
        frame, partner = seq[n], seq[n + 1 if n + 1 < len(seq) else n - 1]
        if frame.sharp is None:
            raise SystemExit(f"{path}: frame {n} has no sharp reference to score against")
        sharp = (frame.sharp / 255.0).astype(np.float32)
        centres = np.asarray(frame.psf_centers)
        partner_grid = np.asarray(partner.psf)
        blurred = grid_blur(sharp, partner_grid, centres)
        blurred += rng.normal(0.0, noise, blurred.shape).astype(np.float32)
        return RobotFrame(
            label=f"{path.name} {frame.sequence} frame {n} ({frame.blur_px:.1f} px blur)",
            blurred=(frame.blurred / 255.0).astype(np.float32),
            sharp=sharp,
            grid=np.asarray(frame.psf),
            centers=centres,
            partner=np.clip(blurred, 0.0, 1.0),
            partner_grid=partner_grid,
        )


def forget_caches() -> None:
    """What a frame seen for the first time does not have: its padding and its filters."""
    PADDINGS.entries.clear()
    clear_filter_cache()


def paired_times(
    uniform: Callable[[], Any], varying: Callable[[], Any], repeats: int, *, cold: bool
) -> tuple[float, float, float, float]:
    """Median wall seconds of each, median ratio varying/uniform of wall time and of this
    process's CPU time (all its threads: the work, whatever else the machine runs) over
    ``repeats`` back-to-back pairs (the machine's load shifts both alike), after one warm-up."""
    uniform(), varying()
    pairs = []
    for _ in range(repeats):
        timed = []
        for fn in (uniform, varying):
            if cold:
                forget_caches()
            start, cpu = time.perf_counter(), time.process_time()
            fn()
            timed += [time.perf_counter() - start, time.process_time() - cpu]
        pairs.append(timed)
    u, v = (statistics.median(p[i] for p in pairs) for i in (0, 2))
    wall = statistics.median(p[2] / p[0] for p in pairs)
    return u, v, wall, statistics.median(p[3] / p[1] for p in pairs)


def robot_case(frame: RobotFrame, repeats: int, checks: list[tuple[str, bool]]) -> None:
    """Issue 22: each method's spatially varying version on a robot frame's PSF grid against
    its uniform version with the grid's centre kernel, and against today's independent tiles."""
    g, grid, centres, p, pgrid = (
        frame.blurred,
        frame.grid,
        frame.centers,
        frame.partner,
        frame.partner_grid,
    )
    gy, gx = grid.shape[:2]
    c, pc = grid[gy // 2, gx // 2], pgrid[gy // 2, gx // 2]
    it = RL_ITERATIONS
    methods: dict[str, tuple[Callable[[], Any], Callable[[], Any], Callable[[], Any]]] = {
        f"R-L {it} it": (
            lambda: richardson_lucy(g, c, iterations=it),
            lambda: richardson_lucy_varying(g, grid, centres, iterations=it),
            lambda: tiled(lambda ims, ks: richardson_lucy(ims[0], ks[0], iterations=it), [g],
                          [grid], centres),
        ),
        f"Wiener nsr={NSR}": (
            lambda: wiener(g, c, nsr=NSR),
            lambda: wiener_varying(g, grid, centres, nsr=NSR),
            lambda: tiled(lambda ims, ks: wiener(ims[0], ks[0], nsr=NSR), [g], [grid], centres),
        ),
        "Krishnan-Fergus 2/3": (
            lambda: krishnan_fergus(g, c, lam=KF_LAM),
            lambda: krishnan_fergus_varying(g, grid, centres, lam=KF_LAM),
            lambda: tiled(lambda ims, ks: krishnan_fergus(ims[0], ks[0], lam=KF_LAM), [g],
                          [grid], centres),
        ),
        f"MID (R-L {it} it, 2 frames)": (
            lambda: multi_image([g, p], [c, pc], mode="rl", iterations=it),
            lambda: multi_image_varying([g, p], [grid, pgrid], centres, mode="rl", iterations=it),
            lambda: tiled(lambda ims, ks: multi_image(ims, ks, mode="rl", iterations=it),
                          [g, p], [grid, pgrid], centres),
        ),
    }  # fmt: skip
    print(f"\ncase: spatially varying on {frame.label}, {gy} x {gx} grid, blurred input "
          f"{psnr(frame.sharp, g):.2f} dB; uniform = the grid's centre kernel; MID's partner: "
          "the sharp reference under the next frame's grid, plus noise")  # fmt: skip
    print("[robot] scoring (each once; the tiles are slow) ...", flush=True)
    scores, tiled_s = {}, {}
    for name, (uniform, varying, tiles) in methods.items():
        start = time.perf_counter()
        tiled_out = tiles()
        tiled_s[name] = time.perf_counter() - start
        scores[name] = [psnr(frame.sharp, fn()) for fn in (uniform, varying)]
        scores[name].append(psnr(frame.sharp, tiled_out))
    old = psnr(frame.sharp, richardson_lucy_varying(g, grid, centres, iterations=it, blend=0.25))
    header = (f"{'method':<30}{'threads':>8}{'uniform s':>11}{'varying s':>11}{'ratio':>7}"
              f"{'CPU':>6}{'cold':>6}{'CPU':>6}{'tiles s':>9}{'PSNR uni':>10}{'varying':>9}"
              f"{'tiles':>8}{'var-tiles':>10}")  # fmt: skip
    print(header)
    print("-" * len(header))
    for threads in (1, None):
        set_fft_threads(threads)
        label = "1" if threads else str(os.cpu_count())
        for name, (uniform, varying, _) in methods.items():
            print(f"[robot] timing {name}, {label} threads ...", flush=True, file=sys.stderr)
            u, v, ratio, cpu = paired_times(uniform, varying, repeats, cold=False)
            *_, cold, cold_cpu = paired_times(uniform, varying, max(3, repeats // 2), cold=True)
            su, sv, st = scores[name]
            tiles_s = f"{tiled_s[name]:>9.2f}" if threads is None else f"{'-':>9}"
            print(
                f"{name:<30}{label:>8}{u:>11.3f}{v:>11.3f}{ratio:>7.2f}{cpu:>6.2f}{cold:>6.2f}"
                f"{cold_cpu:>6.2f}{tiles_s}{su:>10.2f}{sv:>9.2f}{st:>8.2f}{sv - st:>+10.2f}"
            )
            checks.append((
                f"[issue 22, {label} threads] {name} varying <= {VARYING_TARGET:g}x uniform on "
                f"the robot frame ({ratio:.2f}x wall, {cpu:.2f}x CPU; {cold:.2f}x and "
                f"{cold_cpu:.2f}x with the frame's padding and filters computed afresh)",
                ratio <= VARYING_TARGET,
            ))  # fmt: skip
    set_fft_threads(None)
    rl_change = scores[f"R-L {it} it"][1] - old
    print(
        f"  (the tiles' time is one call on all cores; R-L's global model with blend 0.25, what "
        f"lbds bench ran before: {old:.2f} dB, the varying R-L {rl_change:+.2f} dB from it)"
    )

    for name, (_, sv, st) in scores.items():
        checks.append((
            f"[issue 22] {name} varying within {SAME_RESULT_DB:g} dB of the tiles "
            f"({sv - st:+.2f} dB)",
            abs(sv - st) <= SAME_RESULT_DB,
        ))  # fmt: skip
    checks.append((
        f"[issue 22] R-L varying within {SAME_RESULT_DB:g} dB of the former global model "
        f"(blend 0.25; {rl_change:+.2f} dB)",
        abs(rl_change) <= SAME_RESULT_DB,
    ))  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5, help="timed calls per method (>= 5)")
    parser.add_argument("--noise", type=float, default=0.005, help="Gaussian noise sigma")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--split", type=Path, help="a robot split (default: made in a temp dir)")
    parser.add_argument(
        "--robot-only", action="store_true", help="only issue 22's robot-frame case"
    )
    args = parser.parse_args()
    if args.repeats < 5:
        parser.error("--repeats must be >= 5")
    checks: list[tuple[str, bool]] = []
    rng = np.random.default_rng(args.seed)
    if args.robot_only:
        with tempfile.TemporaryDirectory() as tmp:
            frame = robot_frame(robot_split(args.split, Path(tmp)), args.noise, rng)
            robot_case(frame, args.repeats, checks)
        report(checks)
        return

    print(
        f"frame {WIDTH}x{HEIGHT} float32, numpy {np.__version__}, "
        f"skimage {version('scikit-image')}, "
        f"opencv {version('opencv-python-headless')}, {os.cpu_count()} CPUs, "
        f"median of {args.repeats} after 1 warm-up"
    )
    sharp = sharp_frame()
    # float64, as scikit-image's reference gets them (linear_psf's kernels are float32)
    psf20 = linear_psf(20.0, 0.0).astype(np.float64)
    psf30 = linear_psf(30.0, math.radians(-30.0)).astype(np.float64)  # 30° up to the right
    g20 = blurred_frame(sharp, psf20, args.noise, rng)
    g30 = blurred_frame(sharp, psf30, args.noise, rng)

    fft_s, _ = median_time(lambda: fft_round_trip(sharp), max(args.repeats, 20))
    print(f"FFT round trip (rfft2 + irfft2, workers=-1): {fft_s * 1e3:.2f} ms")

    cases = (
        ("20 px horizontal", g20, psf20),
        ("30 px oblique (30 deg)", g30, psf30),
    )
    for name, g, psf in cases:
        rows = bench_case(name, sharp, g, psf, args.repeats)
        title = f"case: {name}, PSF {psf.shape[0]}x{psf.shape[1]}"
        print_table(f"{title}, blurred input PSNR {psnr(sharp, g):.2f} dB", rows, fft_s)
        w = next(r for r in rows if r.key == "wiener-reflect")
        rl = next(r for r in rows if r.key == "rl")
        checks.append(
            (
                f"[{name}] Wiener (boundary='reflect') within {FFT_FACTOR_TARGET:g}x of one FFT "
                f"round trip ({w.ours_s / fft_s:.2f}x)",
                w.ours_s <= FFT_FACTOR_TARGET * fft_s,
            )
        )
        assert rl.ref_s is not None
        checks.append(
            (
                f"[{name}] RL-{RL_ITERATIONS} >= {RL_SPEEDUP_TARGET:g}x faster than skimage "
                f"({rl.ref_s / rl.ours_s:.2f}x)",
                rl.ref_s >= RL_SPEEDUP_TARGET * rl.ours_s,
            )
        )
        for r in rows:
            if r.key == "kf":
                checks.append(
                    (
                        f"[{name}] {r.method} <= {KF_SECONDS_TARGET:g} s per frame "
                        f"({r.ours_s:.3f} s)",
                        r.ours_s <= KF_SECONDS_TARGET,
                    )
                )

    print("[multi-image, 2 frames] timing ...", flush=True)
    multi_rows: list[Row] = []
    modes: tuple[Literal["select", "regularised"], ...] = ("select", "regularised")
    for mode in modes:
        t, ours = median_time(
            functools.partial(multi_image, [g20, g30], [psf20, psf30], nsr=NSR, mode=mode),
            args.repeats,
        )
        multi_rows.append(Row("multi", f"multi_image {mode}", t, psnr(sharp, ours)))
        t, ours = median_time(
            functools.partial(
                multi_image, [g20, g30], [psf20, psf30], nsr=NSR, mode=mode, boundary="reflect"
            ),
            args.repeats,
        )
        multi_rows.append(Row("multi", f"multi_image {mode} reflect", t, psnr(sharp, ours)))
        checks.append(
            (
                f"[multi-image 2 frames] {mode} (boundary='reflect') within "
                f"{FFT_FACTOR_TARGET:g}x of one FFT round trip ({t / fft_s:.2f}x)",
                t <= FFT_FACTOR_TARGET * fft_s,
            )
        )
    # multi-frame Richardson-Lucy (lbds bench's default mid): iterative, so no FFT-factor target
    t, ours = median_time(
        functools.partial(multi_image, [g20, g30], [psf20, psf30], mode="rl", iterations=30),
        args.repeats,
    )
    multi_rows.append(Row("multi", "multi_image rl 30 it", t, psnr(sharp, ours)))
    print_table(
        "case: multi-image, frames blurred by 20 px horizontal + 30 px oblique", multi_rows, fft_s
    )
    # Issue 12's ratios, each against single-frame R-L measured here on the same kernels:
    # multi-frame R-L on two frames of the oblique blur, and the spatially varying R-L on a
    # 5 × 7 grid of that kernel (the robot split's grid) against the uniform one.
    print("[issue 12 ratios] timing ...", flush=True)
    t_rl, _ = median_time(
        lambda: richardson_lucy(g30, psf30, iterations=RL_ITERATIONS), args.repeats
    )
    t_multi, _ = median_time(
        functools.partial(multi_image, [g30, g30], [psf30, psf30], mode="rl", iterations=30),
        args.repeats,
    )
    centres = np.stack(
        np.meshgrid(np.linspace(WIDTH / 14, WIDTH * 13 / 14, 7),
                    np.linspace(HEIGHT / 10, HEIGHT * 9 / 10, 5)), axis=-1
    )  # fmt: skip
    grid = np.broadcast_to(psf30, (5, 7, *psf30.shape))
    t_varying, one_kernel = median_time(
        lambda: richardson_lucy_varying(g30, grid, centres, iterations=RL_ITERATIONS),
        max(3, args.repeats // 2),
    )
    _, uniform = median_time(lambda: richardson_lucy(g30, psf30, iterations=RL_ITERATIONS), 1)
    t_tiled, _ = median_time(
        lambda: tiled(
            lambda ims, ks: richardson_lucy(ims[0], ks[0], iterations=RL_ITERATIONS),
            [g30],
            [grid],
            centres,
        ),
        max(3, args.repeats // 2),
    )
    print(
        f"R-L 30 it on the oblique frame {t_rl:.3f} s; multi-frame R-L on two {t_multi:.3f} s "
        f"({t_multi / t_rl:.2f}x); spatially varying R-L on a 5 x 7 grid of that kernel "
        f"(lbds bench's, one global model by tiles) {t_varying:.3f} s ({t_varying / t_rl:.2f}x; "
        f"largest difference from the uniform result {np.abs(one_kernel - uniform).max():.1e}), "
        f"independent tiles blended bilinearly {t_tiled:.3f} s ({t_tiled / t_rl:.2f}x)"
    )
    # a genuinely varying grid: a turn about the optical axis, up to 30 px in the corners
    spin_grid, spun = spinning_blur(sharp, centres)
    spun = np.clip(spun + rng.normal(0, args.noise, spun.shape), 0, 1).astype(np.float32)
    results = {}
    for name, fn in (
        ("global model, blend 0", lambda: richardson_lucy_varying(spun, spin_grid, centres)),
        ("global model, blend 1", lambda: richardson_lucy_varying(spun, spin_grid, centres,
                                                                 blend=1.0)),
        ("independent tiles", lambda: tiled(
            lambda ims, ks: richardson_lucy(ims[0], ks[0], iterations=RL_ITERATIONS), [spun],
            [spin_grid], centres)),
    ):  # fmt: skip
        results[name] = median_time(fn, 3)
    print(
        f"turning blur (5 x 7 grid, up to 30 px), blurred input {psnr(sharp, spun):.2f} dB: "
        + "; ".join(
            f"{name} {t:.3f} s ({t / t_rl:.2f}x), {psnr(sharp, out):.2f} dB"
            for name, (t, out) in results.items()
        )
    )
    checks.append(
        (
            f"[issue 12] multi-frame R-L <= {MULTI_RL_TARGET:g}x single-frame R-L "
            f"({t_multi / t_rl:.2f}x)",
            t_multi <= MULTI_RL_TARGET * t_rl,
        )
    )
    checks.append(
        (
            f"[issue 12] spatially varying R-L (5 x 7) <= {TILED_TARGET:g}x uniform R-L "
            f"({t_varying / t_rl:.2f}x)",
            t_varying <= TILED_TARGET * t_rl,
        )
    )

    with tempfile.TemporaryDirectory() as tmp:
        frame = robot_frame(robot_split(args.split, Path(tmp)), args.noise, rng)
        robot_case(frame, args.repeats, checks)
    report(checks)


def report(checks: list[tuple[str, bool]]) -> None:
    """The targets as PASS/FAIL lines, and the machine's load at the end."""
    print("\ntargets")
    for text, ok in checks:
        print(f"  {verdict(ok)}  {text}")
    passed = sum(ok for _, ok in checks)
    print(f"{passed}/{len(checks)} targets met; load average at the end "
          f"{', '.join(f'{x:.1f}' for x in os.getloadavg())}")  # fmt: skip


if __name__ == "__main__":
    main()
