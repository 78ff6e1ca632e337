"""``lbds export``: virtual-rig recordings → splits, checked against the rig's ground truth."""

import errno
import json
import logging
import os
import shutil
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import scipy.signal
from mcap.reader import make_reader
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation, Slerp

from lbds.acquire.virtual_rig.sharp_references import sharp_path
from lbds.dataset.benchmark_build import SPLITS, build_benchmark
from lbds.dataset.corners import projected_corners
from lbds.dataset.export import SPLIT_NAMES, export_split, load_sync, sha256_of
from lbds.dataset.split import open_split
from lbds.dataset.validate import validate_split
from lbds.schemas.errors import ConfigError, OutputError, RecordingError, SplitError
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.recover import recover
from lbds.schemas.topics import CAMERA_IMAGE, CAMERA_INFO

LBDS = str(Path(sys.executable).with_name("lbds"))


@pytest.fixture(scope="module")
def robot_split(robot_run, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("split") / "SensoRHex.h5"
    result = subprocess.run(
        [LBDS, "export", str(robot_run.recording), "--split", "SensoRHex", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert result.returncode == 0, result.stderr
    assert "frames/s" in result.stdout
    return out


def _true_pose(robot_run, t_s: float) -> tuple[np.ndarray, np.ndarray]:
    a = robot_run.arrays
    rotation = Slerp(a["t_s"], Rotation.from_quat(a["q_wc_xyzw"]))([t_s]).as_matrix()[0]
    position = np.array([np.interp(t_s, a["t_s"], a["p_wc"][:, k]) for k in range(3)])
    return rotation, position


def test_robot_split_follows_the_layout_and_plain_h5py_reads_it(robot_split: Path) -> None:
    assert validate_split(robot_split) == []
    with h5py.File(robot_split, "r") as f:
        assert f.attrs["split"] == "SensoRHex" and f.attrs["source"] == "simulated"
        (name,) = list(f["sequences"])
        g = f["sequences"][name]
        blurred = g["frames/blurred"]
        kernels = g["psf/kernels"]
        n = blurred.shape[0]
        assert blurred.dtype == np.uint8 and blurred.shape[1:] == (960, 1280)
        assert blurred.chunks == (1, 960, 1280) and blurred.compression == "gzip"
        assert kernels.shape[:3] == (n, 5, 7) and kernels.chunks == (1, *kernels.shape[1:])
        k = kernels[()]
        assert k.min() >= 0.0
        np.testing.assert_allclose(k.sum(axis=(3, 4)), 1.0, atol=1e-5)
        assert g["frames/sharp"].shape == blurred.shape and "trigger_index" not in g["frames"]
        assert set(g["motion"]) == {"fog", "imu", "mocap"}
        assert g.attrs["psf_reference"] == "mid_exposure"
        assert json.loads(g["sync"].attrs["clocks"])["camera"]["rate"] > 0.99


def test_robot_exposures_kernels_and_corners_match_the_truth(robot_run, robot_split) -> None:
    truth_frames = {int(f["frame_id"]): f for f in robot_run.truth["frames"]}
    split = open_split(robot_split)
    (sequence,) = split
    n = len(sequence)
    # the exported frames are the recording's frames in order: those the FOG covers
    assert n >= len(truth_frames) - 2
    ids = sorted(truth_frames)[-n:] if n < len(truth_frames) else sorted(truth_frames)
    true_windows = np.array([truth_frames[i]["t_exposure_s"] for i in ids])
    errors = sequence.t_exposure - true_windows
    assert np.max(np.abs(errors)) < 0.001  # the sync's camera offset, within 1 ms

    true_blur = np.array([truth_frames[i]["blur_px"] for i in ids])
    blur = split.file[f"sequences/{sequence.name}/frames/blur_px"][()]
    assert np.median(np.abs(blur - true_blur)) < 1.0
    assert np.corrcoef(blur, true_blur)[0, 1] > 0.9

    K = split.calibration["camera_matrix"]
    target = json.loads(json.dumps(robot_run.truth["calibration"]["target"]))
    distances = []
    for i in range(0, n, max(1, n // 8)):
        frame = sequence[i]
        R, p = _true_pose(robot_run, float(true_windows[i].mean()))
        expected = projected_corners(K, R, p, target, (1280, 960))
        assert abs(len(frame.corners) - len(expected)) <= 0.05 * len(expected) + 20
        d, _ = cKDTree(expected).query(frame.corners)
        distances.append(np.median(d))
        assert frame.psf.shape[:2] == (5, 7) and frame.motion["fog"]["t"].size > 5
    assert np.median(distances) < 1.5  # pixels: the mocap pose, averaged over its window


def test_robot_sharp_references_are_the_blurred_frames_without_blur(
    robot_run, robot_split, tmp_path: Path
) -> None:
    """lbds simulate renders each free-running frame at mid-exposure without blur; lbds export
    puts them in frames/sharp. Blurring a sharp frame with its PSF grid's middle kernel gives
    the blurred frame closer than the sharp frame itself is (the kernels are not uniform, the
    noise is not in the sharp frame: so 'closer', not 'equal')."""
    assert sharp_path(robot_run.recording).is_file()
    with open_split(robot_split) as split:
        (sequence,) = split
        for i in np.argsort(sequence.blur_px)[-3:]:  # where the blur stands above the noise
            frame = sequence[int(i)]
            assert frame.sharp is not None
            sharp, blurred = frame.sharp.astype(float), frame.blurred.astype(float)
            assert abs(sharp.mean() - blurred.mean()) < 1.0  # the same brightness
            kernel = frame.psf[frame.psf.shape[0] // 2, frame.psf.shape[1] // 2]
            inner = (slice(200, 760), slice(300, 980))  # the image centre, where that kernel holds
            predicted = scipy.signal.fftconvolve(sharp, kernel, mode="same")
            explained = np.sqrt(np.mean((blurred - predicted)[inner] ** 2))
            unblurred = np.sqrt(np.mean((blurred - sharp)[inner] ** 2))
            assert explained < unblurred, (i, explained, unblurred)
    # without the file beside the recording (a real robot run) there are none
    alone = tmp_path / robot_run.recording.name
    shutil.copy(robot_run.recording, alone)
    out = export_split([alone], split="SensoRHex", out=tmp_path / "alone.h5")
    with h5py.File(out.path, "r") as f:
        assert "sharp" not in f[f"sequences/{alone.stem}/frames"]


def test_rail_split_pairs_each_blurred_frame_with_its_sharp_reference(rail_run, rail_split):
    assert validate_split(rail_split) == []
    with h5py.File(rail_split, "r") as f:
        g = f["sequences"][rail_run.recording.stem]
        trigger = g["frames/trigger_index"][()]
        assert trigger.tolist() == list(range(15))
        assert g.attrs["psf_reference"] == "sharp_reference"
        np.testing.assert_allclose(g["frames/blur_px"][()], 50.0, atol=1.0)
        estimates = g["frames/blur_estimate_px"][()]
        assert np.all(np.abs(estimates - 50.0) < 6.0)  # the §3.3 measure against the reference
        kernels = g["psf/kernels"]
        assert kernels.shape[1:3] == (1, 1)
        offsets = g["corners/offsets"][()]
        counts = np.diff(offsets)
        assert counts.min() > 50
        for i in (0, 7, 14):
            blurred = g["frames/blurred"][i].astype(float)
            sharp = g["frames/sharp"][i].astype(float)
            predicted = scipy.signal.fftconvolve(sharp, kernels[i, 0, 0], mode="same")
            inner = (slice(100, -100), slice(200, -200))
            residual = np.sqrt(np.mean((blurred - predicted)[inner] ** 2))
            unblurred = np.sqrt(np.mean((blurred - sharp)[inner] ** 2))
            assert residual < 0.1 * unblurred, (i, residual, unblurred)


def test_a_split_says_how_its_exposures_were_timed_and_one_without_it_still_validates(
    robot_split: Path, rail_split: Path, tmp_path: Path
) -> None:
    for path, model in ((robot_split, "gyro"), (rail_split, "rail")):
        with h5py.File(path) as split:
            assert split.attrs["source"] == "simulated"
            for sequence in split["sequences"].values():
                assert sequence.attrs["timing_model"] == model
    old = tmp_path / "old.h5"  # a split written before the attribute
    shutil.copy(robot_split, old)
    with h5py.File(old, "a") as split:
        for sequence in split["sequences"].values():
            del sequence.attrs["timing_model"]
    assert validate_split(old) == []
    with h5py.File(old, "a") as split:
        next(iter(split["sequences"].values())).attrs["timing_model"] = "guessed"
    assert [p.message for p in validate_split(old)] == [
        "attribute timing_model is 'guessed', must be one of ['gyro', 'envelope', 'stamp', 'rail']"
    ]


def test_export_errors_name_the_problem(robot_run, tmp_path: Path) -> None:
    with pytest.raises(RecordingError, match="no such recording"):
        export_split([tmp_path / "none.mcap"], split="SensoRHex", out=tmp_path / "x.h5")
    bad_sync = tmp_path / "run.sync.json"
    bad_sync.write_text("{not json")
    with pytest.raises(RecordingError, match="not a sync result"):
        load_sync(robot_run.recording, bad_sync)
    copy = tmp_path / "again" / robot_run.recording.name
    copy.parent.mkdir()
    shutil.copy(robot_run.recording, copy)
    with pytest.raises(SplitError, match="same sequence name"):
        export_split([robot_run.recording, copy], split="SensoRHex", out=tmp_path / "x.h5")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["again", "run.sync.json"]


def test_a_split_name_of_other_characters_or_a_thesis_split_of_the_other_rig_is_refused(
    robot_run, tmp_path: Path
) -> None:
    assert SPLIT_NAMES == SPLITS  # the names build-benchmark builds
    with pytest.raises(ConfigError) as caught:
        export_split([robot_run.recording], split="my/split", out=tmp_path / "x.h5")
    assert str(caught.value) == (
        "split='my/split' is not a split name: letters, digits and _ . + - only, starting with a "
        "letter or digit"
    )
    assert caught.value.parameter == "split"
    with pytest.raises(ConfigError) as caught:  # Sp05 is the thesis's rail set at 5 cm/s
        export_split([robot_run.recording], split="Sp05", out=tmp_path / "x.h5")
    assert str(caught.value) == (
        "split='Sp05' is the thesis's split of rail recordings (with rail encoder); "
        f"{robot_run.recording} is a robot recording (no rail encoder): give the split a name of "
        "your own"
    )
    assert list(tmp_path.iterdir()) == []


def test_export_refuses_to_write_onto_its_own_input(robot_run, tmp_path: Path) -> None:
    before = sha256_of(robot_run.recording)
    link = tmp_path / "split.h5"
    os.link(robot_run.recording, link)  # the same file under another name
    with pytest.raises(OutputError, match=f"{link}: that is the input"):
        export_split([robot_run.recording], split="SensoRHex", out=link)
    sync = tmp_path / "run.sync.json"
    sync.write_text("{}")
    with pytest.raises(OutputError, match=f"that is the input {sync}"):
        export_split([robot_run.recording], split="SensoRHex", out=sync, sync_paths=[sync])
    assert sync.read_text() == "{}"
    assert sha256_of(robot_run.recording) == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["run.sync.json", "split.h5"]


def test_export_on_a_full_disk_keeps_the_old_split(
    rail_run, rail_split: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "Sp05.h5"
    shutil.copy(rail_split, out)
    before = sha256_of(out)

    def replace(source: object, target: object) -> None:
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr("lbds.dataset.split_writer.os.replace", replace)
    with pytest.raises(OutputError, match=f"^no space left on {out}; free some space"):
        export_split([rail_run.recording], split="Sp05", out=out)
    assert sha256_of(out) == before
    assert [p.name for p in tmp_path.iterdir()] == ["Sp05.h5"]  # no temporary file left


def test_recovered_recording_exports_without_the_frames_the_cut_separated(
    robot_run, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    data = robot_run.recording.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.45)])
    fixed = tmp_path / "fixed.mcap"
    recover(cut, fixed)
    with Recording(fixed) as rec:
        infos = {m.message.frame_id for m in rec.messages([CAMERA_INFO.name])}
    with fixed.open("rb") as f:
        images = {m.sequence for _, _, m in make_reader(f).iter_messages([CAMERA_IMAGE.name])}
    separated = images ^ infos
    assert len(separated) >= 1
    out = tmp_path / "SensoRHex.h5"
    with caplog.at_level(logging.INFO):
        summary = export_split([fixed], split="SensoRHex", out=out)  # no fixed.sync.json
    assert any("synchronising it now" in r.getMessage() for r in caplog.records)
    assert not (tmp_path / "fixed.sync.json").exists()
    assert validate_split(out) == []
    (name,) = summary.sequences
    # every frame is exported or counted as left out (a cut one, or one the FOG does not cover)
    assert summary.sequences[name] + summary.skipped[name] == len(images | infos)
    assert summary.skipped[name] >= len(separated)
    with h5py.File(out, "r") as f:
        notes = json.loads(f[f"sequences/{name}/sync"].attrs["notes"])
        n = f[f"sequences/{name}/frames/blurred"].shape[0]
    assert n == summary.sequences[name] <= len(images & infos)
    assert "sync computed during export: no fixed.sync.json beside the recording" in notes
    assert any(note.startswith("sync computed") for note in summary.notes[name])
    ids = ", ".join(str(i) for i in sorted(separated))
    assert any(n.startswith("left out") and n.endswith(f"(frame ids {ids})") for n in notes)


def test_build_benchmark_resumes_without_redoing_anything(tmp_path: Path) -> None:
    calls: list[str] = []

    def progress(step: str, done: int, total: int) -> None:
        calls.append(step)

    (split,) = build_benchmark(tmp_path, splits=["Sp13"], scenes=["pebble"], progress=progress)
    assert any(step.startswith("simulating Sp13-pebble") for step in calls)
    assert validate_split(split) == []
    stamps = {p.name: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()}
    calls.clear()
    (again,) = build_benchmark(tmp_path, splits=["Sp13"], scenes=["pebble"], progress=progress)
    assert again == split
    assert calls == ["Sp13: Sp13-pebble ready"]  # nothing simulated, synchronised or exported
    assert {p.name: p.stat().st_mtime_ns for p in tmp_path.rglob("*") if p.is_file()} == stamps
    with h5py.File(split, "r") as f:
        assert list(f["sequences"]) == ["Sp13-pebble"]
        assert f["sequences/Sp13-pebble/frames/sharp"].shape[0] == 15
