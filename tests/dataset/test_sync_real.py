"""The sync on real footage (issue 19 items 3 and 5): the whole gyro record counts, and an IMU's
bias is fitted over the frames' span, in the sync and in export's PSFs alike.

The EuRoC V1_01 sample (``tests/data/fixtures/euroc-v101-micro``, its README): the MAV almost
still, so a bias taken over the wrong window flattens the alignment; each image stamp is its
exposure's middle within about 1 ms; a copy with every IMU stamp +10 ms moves the answer by 10 ms.
"""

import re
import shutil
from pathlib import Path

import h5py
import numpy as np
import pytest

from lbds.dataset.camera_sync import SyncResult, synchronise
from lbds.dataset.export import export_split
from lbds.dataset.gyro_alignment import AngleTrack, align_shift, shift_coverage
from lbds.dataset.importers import import_recording
from lbds.dataset.rotation_bias import frames_window, gyro_bias
from lbds.schemas.errors import RecordingError
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.streams import read_sensor_streams
from lbds.schemas.topics import META_CALIBRATION

FIXTURE = Path(__file__).resolve().parents[1] / "data" / "fixtures" / "euroc-v101-micro"
STAMPS_NS = np.array(
    [
        int(line.split(",")[0])
        for line in (FIXTURE / "mav0" / "cam0" / "data.csv").read_text().splitlines()
        if line and not line.startswith("#")
    ]
)


def _shifted_copy(tmp: Path, shift_ns: int) -> Path:
    """The fixture with every IMU stamp moved by ``shift_ns`` (nothing else changed)."""
    copy = tmp / "euroc-shifted"
    shutil.copytree(FIXTURE, copy)
    csv = copy / "mav0" / "imu0" / "data.csv"
    csv.chmod(0o644)
    lines = []
    for line in csv.read_text().splitlines():
        if line and not line.startswith("#"):
            stamp, rest = line.split(",", 1)
            line = f"{int(stamp) + shift_ns},{rest}"
        lines.append(line)
    csv.write_text("\n".join(lines) + "\n")
    return copy


@pytest.fixture(scope="module")
def imported(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    tmp = tmp_path_factory.mktemp("euroc")
    out = {}
    for exposure in (0.002, 0.004):
        out[f"{exposure}"] = tmp / f"euroc-{exposure}.mcap"
        import_recording(FIXTURE, out=out[f"{exposure}"], exposure_s=exposure)
    out["shifted"] = tmp / "euroc-shifted.mcap"
    import_recording(_shifted_copy(tmp, 10_000_000), out=out["shifted"], exposure_s=0.002)
    return out


def _mid_minus_stamp_s(result: SyncResult) -> tuple[float, float, float]:
    """Mid-exposure − image stamp at the middle frame, and its 95 % interval, s."""
    stamp = float(np.median(STAMPS_NS))
    clock = result.clocks["camera"]
    start = clock.rate * stamp / 1e9 + result.camera_exposure_start_offset_s
    host = (stamp - result.time_origin_ns) / 1e9
    ci = result.camera_exposure_start_ci_s
    assert ci is not None
    half = result.exposure_s / 2
    extra = start - result.camera_exposure_start_offset_s
    return (
        start + half - host,
        extra + ci[0] + half - host,
        extra + ci[1] + half - host,
    )


@pytest.mark.parametrize("exposure", ["0.002", "0.004"])
def test_euroc_mid_exposure_at_the_stamp(imported: dict[str, Path], exposure: str) -> None:
    result = synchronise(imported[exposure])
    assert result.clocks["camera"].rate == pytest.approx(1.0, abs=1e-9)
    error, low, high = _mid_minus_stamp_s(result)
    assert abs(error) < 1e-3  # every frame: the map's rate is 1
    assert low <= 0.0 <= high  # the 95 % interval covers the truth
    assert result.shift is not None and result.shift.peak_ratio > 10
    assert any("bias: its mean rate over the frames' span" in note for note in result.notes)


def test_euroc_imu_shifted_by_10_ms_moves_the_answer_by_10_ms(imported: dict[str, Path]) -> None:
    base, _, _ = _mid_minus_stamp_s(synchronise(imported["0.002"]))
    shifted, _, _ = _mid_minus_stamp_s(synchronise(imported["shifted"]))
    assert shifted - base == pytest.approx(0.010, abs=5e-4)


def test_euroc_export_removes_the_frames_bias(imported: dict[str, Path], tmp_path: Path) -> None:
    split = tmp_path / "euroc.h5"
    export_split([imported["0.004"]], split="SensoRHex", out=split)
    with h5py.File(split) as f:
        (sequence,) = list(f["sequences"])
        blur = f["sequences"][sequence]["frames/blur_px"][:]
    assert blur.size == 94  # the first frame starts before the IMU's first sample
    assert float(np.median(blur)) < 0.1  # sub-pixel motion; the bias over the record gave 0.15


def test_bias_over_the_frames_window_is_not_the_records(imported: dict[str, Path]) -> None:
    with Recording(imported["0.002"]) as rec:
        streams = read_sensor_streams(rec, imu_topics=["/imu/data"])
    imu = streams.imu_messages["/imu/data"]
    t = imu.stamp_ns / 1e9 - STAMPS_NS[0] / 1e9
    rate = imu.angular_velocity_rad_s
    window = frames_window((STAMPS_NS - STAMPS_NS[0]) / 1e9, (STAMPS_NS - STAMPS_NS[0]) / 1e9)
    inside = (t >= window[0]) & (t <= window[1])
    fitted = gyro_bias(t, rate, window_s=window)
    assert fitted == pytest.approx(np.mean(rate[inside], axis=0), abs=2e-4)
    # The record runs 5 s past the frames: its mean is off by more than the frames' motion.
    assert np.max(np.abs(gyro_bias(t, rate) - fitted)) > 1e-3


def test_a_turn_at_the_end_of_the_gyro_record_fixes_the_shift() -> None:
    # A still camera but for one turn in the gyro record's last 0.4 s; the frames run past the
    # record's end. Every pair near the end takes part wherever the record covers it, so the
    # turn fixes the shift (leaving out pairs the record does not cover at every shift of the
    # ±2 s search would leave only the still part).
    rng = np.random.default_rng(3)
    t = np.arange(0.0, 6.0, 1 / 200)
    turn = np.clip((t - 5.6) / 0.3, 0.0, 1.0)
    angle = np.stack([0.2 * turn, -0.1 * turn, 0.05 * turn], axis=1)
    gyro = AngleTrack.from_fog(t, angle, np.eye(3))
    true_starts = 1.0 + np.arange(160) / 30.0  # to 6.3 s
    measured = np.full((159, 3), np.nan)
    inside = true_starts[1:] + 0.004 < t[-1]
    windows = gyro.window_mean(true_starts, 0.004)
    measured[inside] = np.diff(windows, axis=0)[inside] + rng.normal(0, 2e-4, (inside.sum(), 3))
    guess = true_starts + 0.3
    cover = shift_coverage(gyro, guess, np.array([-2.0, -0.3, 0.0]), 0.004)
    assert cover[1, -10:][inside[-10:]].all() and not cover[2, -10:].any()
    fit = align_shift(gyro, measured, guess, exposure_s=0.004, search_s=2.0, frame_period_s=1 / 30)
    assert fit.start_offset_s == pytest.approx(-0.3, abs=1e-3)
    assert fit.ci_low_s <= -0.3 <= fit.ci_high_s


def _cut_copy(tmp: Path, frames: int, imu_from_ns: int) -> Path:
    """The fixture with its first ``frames`` frames only and the IMU rows from ``imu_from_ns``."""
    copy = tmp / f"euroc-cut-{frames}"
    shutil.copytree(FIXTURE, copy)
    for name, keep in (
        ("cam0", lambda stamp, k: k < frames),
        ("imu0", lambda stamp, k: stamp >= imu_from_ns),
    ):
        csv = copy / "mav0" / name / "data.csv"
        csv.chmod(0o644)
        rows = [line for line in csv.read_text().splitlines() if line]
        body = [r for r in rows if not r.startswith("#")]
        kept = [r for k, r in enumerate(body) if keep(int(r.split(",")[0]), k)]
        csv.write_text("\n".join([r for r in rows if r.startswith("#")] + kept) + "\n")
    return copy


def test_a_short_still_clip_is_refused_as_too_little_motion_not_as_untextured(
    tmp_path: Path,
) -> None:
    # 8 frames of the MAV almost still: enough pairs to try (6), too little motion to time.
    out = tmp_path / "short.mcap"
    import_recording(_cut_copy(tmp_path, 8, 0), out=out, exposure_s=0.002)
    with pytest.raises(RecordingError) as caught:
        synchronise(out)
    message = str(caught.value)
    assert "the images do not fix the camera's timing" in message
    assert "of 7 pairs 7 tracked (0 untracked)" in message
    assert "too little motion (the gyro's turn per pair under twice the residual)" in message
    assert "textured" not in message


def test_a_gyro_starting_late_is_named_with_its_delay(tmp_path: Path) -> None:
    # 25 frames (1.2 s); the IMU's rows from 2.6 s after the first frame: 14 pairs lie outside
    # the record at the optimum, and the alignment of the rest is refused naming the delay.
    out = tmp_path / "late.mcap"
    late_ns = int(STAMPS_NS[0]) + 2_600_000_000
    import_recording(_cut_copy(tmp_path, 25, late_ns), out=out, exposure_s=0.002)
    with pytest.raises(RecordingError) as caught:
        synchronise(out)
    message = str(caught.value)
    assert re.search(r"the gyro record starts 26\d\d ms after the first frame's exposure", message)
    assert re.search(r"of 24 pairs 24 tracked \(0 untracked\), 1\d outside the gyro", message)
    assert "textured" not in message


def test_a_refused_alignment_counts_its_pairs_and_the_motion(imported: dict[str, Path]) -> None:
    # The EuRoC sample with the camera-IMU rotation spoiled (identity: the IMU's axes are not
    # the camera's): refused, with what each check had and what was left out.
    with Recording(imported["0.002"]) as rec:
        record = dict(rec.metadata()[META_CALIBRATION])
    key = next(k for k in record if k.startswith("R_camera_imu"))
    record[key] = np.eye(3).tolist()
    with pytest.raises(RecordingError) as caught:
        synchronise(imported["0.002"], calibration=record)
    message = str(caught.value)
    assert "the images do not fix the camera's timing" in message
    assert re.search(
        r"of 94 pairs 94 tracked \(0 untracked\), \d+ outside the gyro record at the optimum, "
        r"\d+ inliers \(\d+ outliers\)",
        message,
    ), message
    assert re.search(r"the gyro turns a median 0\.0\d\d° per pair against a residual", message)
