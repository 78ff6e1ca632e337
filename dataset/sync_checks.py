"""When the camera's exposure timing has no evidence, ``lbds sync`` refuses instead of guessing.

The images fix the camera's absolute time only if enough frame pairs were tracked and their
rotations, compared with the FOG's, single out one shift (:func:`lbds.dataset.camera_sync.
align_shift`). Without that (a lens cap, darkness, a robot that stands still, no images at all)
the search would still return its least-bad grid point, often at the edge of the ±0.5 s window,
and the benchmark's exposure windows would be wrong by up to half a second without a sign. Each
check here raises :class:`~lbds.schemas.errors.RecordingError` with one line stating the measured
figures and the threshold.

The thresholds sit far below every honest run of the virtual rig and above the dishonest cases
tried (figures from ``ShiftFit``, measured 2026-12-16):

* honest: 36 runs of 12 s (every SensoRHex speed, seeds 1–3, the default and the 14 fps camera)
  and 24 of 4 s (8, 22, 35, 48 cm/s): peak ratio ≥ 40.7 (48 cm/s), correlation ≥ 0.972,
  ≥ 53 tracked and ≥ 39 inlier pairs, optimum at −27.5 … −28.6 ms (the transfer latency);
* dishonest, a 4 s sensorhex-08 run with its images or calibration spoiled: identity
  ``R_camera_fog`` peak ratio 2.2 (correlation 0.96 over the few pairs that agree); images of
  another run of the same gait peak ratio 44 but correlation 0.44; images in reverse order
  correlation 0.45; two camera axes flipped correlation −0.88; flat grey images 0 tracked pairs;
  a still camera (gyro noise only) peak ratio about 1.

The peak ratio alone is not enough (a periodic gait gives another run's images a distinct
minimum), nor the correlation alone (it is taken over the pairs that agree at the optimum).

Since the images are compared through the lens model (rays, 2026-12-16) and frames the gyro does
not cover are left out, ``bench/sync_accuracy.py`` prints the margins of every run: 8 runs of 8 s
(8, 22, 35, 48 cm/s, seeds 1–2) gave peak ratio ≥ 47.9, correlation ≥ 0.977, ≥ 90 inlier
pairs, and bootstrap 95 % intervals 0.25 … 0.66 ms wide (:data:`MAX_CI_FRAMES` of a 15 fps
frame is 16.7 ms). With the 3DM-GX1 as rotation source (no FOG; 6 s at 8 cm/s) the peak ratio
was 5.8, just above :data:`MIN_PEAK_RATIO`: a MEMS gyro's noise raises the cost at the optimum.
A real GoPro clip that a former version reported at ±2.8 ms, 115 ms wrong, had peak ratio 1.002
and correlation 0.42: refused by both checks.
"""

import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from lbds.schemas.errors import RecordingError

#: Fewest tracked frame pairs: the shift is one number and each pair gives three, but the
#: per-axis noise weights are median absolute deviations and the interval a jackknife's t with
#: one pair fewer degrees of freedom, so below six pairs there is nothing to say how sure it is.
#: Above, the interval's width decides (:data:`MAX_CI_FRAMES`), not a pair count: measured on
#: 1.3 s clips of strong motion at 7 fps (8 pairs) in ``bench/sync_accuracy.py`` and on
#: synthetic 7-pair clips in ``tests/dataset/test_sync_short.py``.
MIN_PAIRS = 6
#: Fewest inlier pairs at the optimum (those the fit rests on), as :data:`MIN_PAIRS`.
MIN_INLIER_PAIRS = 6
#: Least ratio of the cost at the best shift more than a quarter frame away to the cost at the
#: optimum (``ShiftFit.peak_ratio``): below it the cost has no distinct minimum. Honest ≥ 40.7.
MIN_PEAK_RATIO = 5.0
#: Least correlation of the image rotations with the gyro's at the optimum. Honest ≥ 0.972.
MIN_CORRELATION = 0.7
#: The optimum must lie this far inside the search window (two steps of the 1 ms coarse grid, so
#: that the grid has points on both sides of it): at the edge the minimum may lie beyond it.
EDGE_MARGIN_S = 0.002

#: Widest bootstrap 95 % interval of the shift (``ShiftFit.ci_low_s`` … ``ci_high_s``), in frame
#: periods: wider, the pairs resampled find other minima (an ambiguous cost).
MAX_CI_FRAMES = 0.25

#: A median grey-level standard deviation below this (of 255) is called flat in the message (a
#: uniform image has 0, the virtual rig's scenes some 90).
FLAT_SPREAD = 3.0

UNTIMED = "the camera's exposure timing cannot be measured without textured images"


def refuse_without_images(
    source: str | Path, frames: int, reason: str, *, gyro: str = "FOG"
) -> RecordingError:
    """The error for a recording with a gyro and frame info but nothing to track.

    Args:
        source: the recording.
        frames: frame-info messages in it.
        reason: what is missing, e.g. ``"no /camera/image_raw messages"``.
        gyro: the rotation source's name (``FOG``, ``IMU``, a topic).
    """
    return RecordingError(
        f"{source}: has {gyro} samples and {frames} camera frame infos but {reason}; {UNTIMED}"
    )


def check_not_stabilised(source: str | Path, run: Mapping[str, object]) -> None:
    """Refuse a clip whose camera stabilised its frames (a GoPro's ``IORI`` varying).

    Its frames do not show the body's shake that the gyro measures, so no alignment of the two
    can time it (the fixture's clip: the raw gyro against the image rotations correlates at
    r ≈ 0.06). Checked before the lens calibration, the first thing such a clip lacks.

    Args:
        source: the recording; run: its ``lbds.run`` record (``in_camera_stabilisation``,
            ``in_camera_stabilisation_deg``: the largest ``IORI`` rotation from identity).
    """
    if not run.get("in_camera_stabilisation"):
        return
    degrees = run.get("in_camera_stabilisation_deg")
    figure = "the camera's settings say its stabilisation was on"
    if isinstance(degrees, int | float):
        figure = f"its IORI turns the image up to {degrees:.1f}° from the camera body"
    raise RecordingError(
        f"{source}: the clip is stabilised in the camera ({figure}), so its frames do not show "
        "the shake the gyro measures and cannot be timed against it; record with the camera's "
        "stabilisation off, or choose a timing model that needs no gyro (envelope or stamp)",
        remedy="timing",
    )


def check_pairs(
    source: str | Path,
    *,
    tracked: int,
    pairs: int,
    spread: Sequence[float],
    left_out: int,
    outside_gyro: int = 0,
    untracked: int | None = None,
    frames: int | None = None,
    gyro_late_s: float = math.nan,
) -> None:
    """Refuse when fewer than :data:`MIN_PAIRS` frame pairs were tracked within the gyro record.

    The message names each cause with its figure, so that a short clip is not called untextured:
    too few frames (``frames`` give ``pairs`` consecutive pairs), pairs the gyro record does not
    reach at any shift of the search (``outside_gyro``, and by how much the record starts after
    the first frame's exposure, ``gyro_late_s``), pairs the images did not give (``untracked``,
    with the images' median grey-level spread); "cannot be measured without textured images"
    only when untracked pairs are what is missing.

    Args:
        source: the recording.
        tracked: pairs of consecutive frames whose rotation the images gave, within the record.
        pairs: pairs of consecutive matched frames.
        spread: (M,) each image's grey-level standard deviation.
        left_out: frames left out for a missing image or frame info.
        outside_gyro: pairs the gyro record covers at no shift of the search.
        untracked: pairs the images did not give (None: ``pairs − tracked − outside_gyro``).
        frames: matched frames (None: not stated).
        gyro_late_s: how much later the gyro record starts than the first frame's exposure
            (≤ 0 or NaN: not late).

    Raises:
        RecordingError: too few pairs; the message gives the counts, the minimum and the images'
            median grey-level spread.
    """
    if tracked >= MIN_PAIRS:
        return
    median = float(np.median(spread)) if len(spread) else math.nan
    flat = ", flat (lens cap, darkness?)" if median < FLAT_SPREAD else ""
    missing = max(pairs - tracked - outside_gyro, 0) if untracked is None else untracked
    causes = []
    if pairs < MIN_PAIRS:
        shown = f"{frames} matched frames give " if frames is not None else ""
        causes.append(f"too few frames ({shown}{pairs} consecutive pairs)")
    if outside_gyro:
        late = (
            f", which starts {gyro_late_s * 1e3:.0f} ms after the first frame's exposure"
            if gyro_late_s > 0
            else ""
        )
        causes.append(f"{outside_gyro} pairs outside the gyro record at every shift{late}")
    if missing:
        causes.append(f"{missing} pairs untracked")
    cause = "; ".join(causes) if causes else "no cause measured"
    untimed = f"; {UNTIMED}" if missing * 2 >= max(pairs - tracked, 1) else ""
    raise RecordingError(
        f"{source}: only {tracked} of {pairs} consecutive frame pairs could be tracked, at least "
        f"{MIN_PAIRS} are needed ({cause}); the {len(spread)} images' median grey-level spread is "
        f"{median:.1f} of 255{flat}; {left_out} frames left out for a missing image or frame "
        f"info{untimed}"
    )


def check_shift(
    source: str | Path,
    *,
    shift_s: float,
    search_s: float,
    peak_ratio: float,
    correlation: float,
    n_pairs: int,
    gyro: str = "FOG",
    rotation_key: str = "R_camera_fog",
    ci_s: tuple[float, float] | None = None,
    frame_period_s: float | None = None,
    pair_counts: Mapping[str, int] | None = None,
    motion_rad: tuple[float, float] | None = None,
    gyro_late_s: float = math.nan,
) -> None:
    """Refuse an image/gyro alignment without a distinct, interior minimum.

    Args:
        source: the recording.
        shift_s: the optimum shift (``ShiftFit.start_offset_s``), s.
        search_s: half-width of the search window, s.
        peak_ratio: ``ShiftFit.peak_ratio``.
        correlation: ``ShiftFit.correlation``.
        n_pairs: inlier pairs at the optimum.
        gyro, rotation_key: the rotation source's name and calibration field, for the message.
        ci_s: the shift's bootstrap confidence interval (``ShiftFit.ci_low_s``, ``ci_high_s``);
            refused when wider than :data:`MAX_CI_FRAMES` of ``frame_period_s``.
        frame_period_s: the camera's frame period, s.
        pair_counts: what each check had and what was left out, for the message: ``pairs``,
            ``tracked``, ``outside`` (the record at the optimum) and ``inliers``.
        motion_rad: the gyro's median rotation per pair at the optimum and the residual's RMS,
            rad (too little motion: the first under twice the second).
        gyro_late_s: how much later the gyro record starts than the first frame's exposure,
            named as a cause when pairs lie outside the record at the optimum (≤ 0 or NaN: not
            late).

    Raises:
        RecordingError: too few inlier pairs, no distinct minimum, or the optimum at the edge of
            the search; the message gives the figures and the thresholds.
    """
    figures = (
        f"shift {shift_s * 1e3:+.1f} ms of ±{search_s * 1e3:.0f} ms, peak ratio {peak_ratio:.2f}, "
        f"correlation {correlation:.2f}, {n_pairs} inlier pairs"
    )
    if pair_counts is not None:
        c = pair_counts
        figures += (
            f"; of {c['pairs']} pairs {c['tracked']} tracked ({c['pairs'] - c['tracked']} "
            f"untracked), {c['outside']} outside the gyro record at the optimum, "
            f"{c['inliers']} inliers ({max(c['tracked'] - c['outside'] - c['inliers'], 0)} "
            "outliers)"
        )
    if motion_rad is not None:
        figures += (
            f"; the gyro turns a median {math.degrees(motion_rad[0]):.3f}° per pair against a "
            f"residual of {math.degrees(motion_rad[1]):.3f}° RMS"
        )
    width = math.nan
    if ci_s is not None and all(math.isfinite(v) for v in ci_s):
        width = ci_s[1] - ci_s[0]
        figures += f", 95 % interval {ci_s[0] * 1e3:+.1f} … {ci_s[1] * 1e3:+.1f} ms"
    problems = []
    if n_pairs < MIN_INLIER_PAIRS:
        problems.append(f"fewer than {MIN_INLIER_PAIRS} inlier pairs")
    if not peak_ratio >= MIN_PEAK_RATIO:  # NaN refuses too
        problems.append(f"no distinct minimum (peak ratio below {MIN_PEAK_RATIO:g})")
    if not correlation >= MIN_CORRELATION:
        problems.append(
            f"image and gyro rotations disagree (correlation below {MIN_CORRELATION:g})"
        )
    if not abs(shift_s) <= search_s - EDGE_MARGIN_S:
        problems.append(f"optimum within {EDGE_MARGIN_S * 1e3:g} ms of the search's edge")
    if motion_rad is not None and problems and not motion_rad[0] > 2 * motion_rad[1]:
        problems.append("too little motion (the gyro's turn per pair under twice the residual)")
    if problems and gyro_late_s > 0 and pair_counts is not None and pair_counts["outside"]:
        problems.append(
            f"the gyro record starts {gyro_late_s * 1e3:.0f} ms after the first frame's exposure"
        )
    if frame_period_s is not None and width > MAX_CI_FRAMES * frame_period_s:
        problems.append(f"the confidence interval is wider than {MAX_CI_FRAMES:g} frame period")
    if problems:
        raise RecordingError(
            f"{source}: the images do not fix the camera's timing: {'; '.join(problems)} "
            f"({figures}); is the camera moving with the {gyro}, and is {rotation_key} right?"
        )
