"""The split's camera: ``/calibration`` with lens and shutter, and ``lbds export --calibration``."""

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest
import yaml

from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import simulate
from lbds.dataset.split import open_split
from lbds.dataset.split_writer import SplitWriter
from lbds.dataset.validate import validate_split
from lbds.schemas.camera import Camera
from lbds.schemas.errors import SplitError

LBDS = str(Path(sys.executable).with_name("lbds"))
H, W = 48, 64
FISHEYE = {
    "camera_matrix": [[40.0, 0.0, 31.5], [0.0, 40.0, 23.5], [0.0, 0.0, 1.0]],
    "distortion": [0.02, -0.01, 0.003, -0.0005],
    "lens_model": "fisheye",
    "line_delay_s": 2.5e-5,
}


def _write_split(path: Path, camera: dict[str, Any]) -> None:
    rng = np.random.default_rng(0)
    n = 3
    kernels = rng.random((n, 1, 1, 5, 5))
    kernels = (kernels / kernels.sum(axis=(-2, -1), keepdims=True)).astype(np.float32)
    with SplitWriter(path, split="SensoRHex", source="simulated") as writer:
        writer.write_calibration(
            **camera,
            image_size=(W, H),
            R_camera_fog=np.eye(3),
            R_camera_imu=np.eye(3),
            R_camera_body=np.eye(3),
        )
        writer.add_sequence(
            "run",
            attrs={
                "scene": "checkerboard",
                "speed": 0.2,
                "exposure": 0.01,
                "frame_rate": 15.0,
                "source_recording": "run.mcap",
                "source_checksum": "cd" * 32,
            },
            blurred=rng.integers(0, 256, size=(n, H, W), dtype=np.uint8),
            t_exposure=np.column_stack([np.arange(n), np.arange(n) + 0.01]).astype(float),
            blur_px=np.ones(n),
            blur_estimate_px=np.full(n, np.nan),
            kernels=kernels,
            centers=np.array([[[31.5, 23.5]]]),
            corners_points=np.zeros((0, 2)),
            corners_offsets=np.zeros(n + 1, dtype=np.int64),
            motion={"fog": {"t": np.linspace(-1, 4, 50), "angle_rad": np.zeros((50, 3))}},
        )


def test_a_fisheye_rolling_shutter_split_validates_and_plain_h5py_reads_its_camera(
    tmp_path: Path,
) -> None:
    path = tmp_path / "fisheye.h5"
    _write_split(path, FISHEYE)
    assert validate_split(path) == []
    with h5py.File(path, "r") as f:
        calibration = f["calibration"]
        assert calibration["lens_model"][()].decode() == "fisheye"
        assert calibration["line_delay_s"][()] == pytest.approx(2.5e-5)
        np.testing.assert_array_equal(calibration["distortion"][()], FISHEYE["distortion"])
        np.testing.assert_array_equal(calibration["camera_matrix"][()], FISHEYE["camera_matrix"])
    with open_split(path) as split:
        camera = split.camera
        assert camera.lens_model == "fisheye" and camera.line_delay_s == pytest.approx(2.5e-5)
        assert camera.is_rolling_shutter and camera.image_size == (W, H)
        again = Camera.from_calibration(split.calibration)  # the accessor's record reads as is
        np.testing.assert_array_equal(again.distortion, FISHEYE["distortion"])


@pytest.mark.parametrize("count", [0, 4, 5, 8])
def test_radtan_distortion_of_every_length_round_trips(tmp_path: Path, count: int) -> None:
    path = tmp_path / f"radtan{count}.h5"
    coefficients = [0.01 * (i + 1) for i in range(count)]
    camera = FISHEYE | {"distortion": coefficients, "lens_model": "radtan", "line_delay_s": 0.0}
    _write_split(path, camera)
    assert validate_split(path) == []
    with open_split(path) as split:
        assert split.calibration["distortion"] == pytest.approx(coefficients)
        assert not split.camera.is_rolling_shutter


def test_a_split_without_lens_model_and_line_delay_still_loads_as_radtan_global_shutter(
    tmp_path: Path,
) -> None:
    path = tmp_path / "old.h5"
    _write_split(path, FISHEYE | {"distortion": [0.0] * 5, "lens_model": "radtan",
                                  "line_delay_s": 0.0})  # fmt: skip
    with h5py.File(path, "r+") as f:  # as written before the fields existed
        del f["calibration/lens_model"]
        del f["calibration/line_delay_s"]
    assert validate_split(path) == []
    with open_split(path) as split:
        assert split.calibration["lens_model"] == "radtan"
        assert split.calibration["line_delay_s"] == 0.0
        assert split.camera.lens_model == "radtan" and not split.camera.is_distorted


def test_a_lens_model_that_does_not_fit_its_distortion_is_reported(tmp_path: Path) -> None:
    path = tmp_path / "bad.h5"
    _write_split(path, FISHEYE)
    with h5py.File(path, "r+") as f:
        del f["calibration/distortion"]
        f["calibration"].create_dataset("distortion", data=np.zeros(5))
    problems = [str(p) for p in validate_split(path)]
    assert len(problems) == 1
    assert problems[0].startswith("/calibration: a fisheye lens takes ")
    assert "distortion coefficients, got 5; rewrite the split" in problems[0]
    with open_split(path) as split, pytest.raises(SplitError, match="fisheye lens takes"):
        split.camera  # noqa: B018


def test_the_writer_refuses_a_camera_the_model_refuses(tmp_path: Path) -> None:
    with pytest.raises(SplitError, match=r"a fisheye lens takes .* distortion coefficients, got 5"):
        _write_split(tmp_path / "x.h5", FISHEYE | {"distortion": [0.0] * 5})
    with pytest.raises(SplitError, match=r"distortion has shape \(3,\)"):
        _write_split(tmp_path / "y.h5", FISHEYE | {"distortion": [0.0] * 3})
    assert list(tmp_path.iterdir()) == []


# --- lbds export --calibration -------------------------------------------------------------------


@pytest.fixture(scope="module")
def run_22(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """4 s of SensoRHex at 22 cm/s, synchronised (RUN.sync.json beside it)."""
    directory = tmp_path_factory.mktemp("sensorhex-22")
    result = simulate(
        scenario("sensorhex-22", duration_s=4.0), out=directory / "run22.mcap", seed=5
    )
    sync = subprocess.run(
        [LBDS, "sync", str(result.recording), "--out", str(directory / "run22.sync.json")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert sync.returncode == 0, sync.stderr
    return result.recording


def _camera_yaml(recording: Path, path: Path) -> dict[str, Any]:
    truth = json.loads(recording.with_name(recording.stem + ".truth.json").read_text())
    record = {
        "camera_matrix": truth["calibration"]["camera_matrix"],
        "distortion": [0.01, -0.002, 0.0, 0.0],
        "lens_model": "fisheye",
        "line_delay_s": 2e-5,
        "image_size": [1280, 960],
        "rms_px": 0.21,
    }
    path.write_text(yaml.safe_dump(record))
    return record


def test_export_with_a_calibration_file_stores_its_camera(run_22: Path, tmp_path: Path) -> None:
    record = _camera_yaml(run_22, tmp_path / "camera.yaml")
    out = tmp_path / "SensoRHex.h5"
    export = [LBDS, "export", str(run_22), "--split", "SensoRHex", "--out", str(out), "--grid",
              "3x3", "--calibration", str(tmp_path / "camera.yaml")]  # fmt: skip
    # the sync file beside the run was made with the recording's calibration: refused
    result = subprocess.run(export, capture_output=True, text=True, timeout=900)
    assert result.returncode == 1
    assert "run22.sync.json: made with another calibration" in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    sync = tmp_path / "with-camera.sync.json"
    made = subprocess.run(
        [LBDS, "sync", str(run_22), "--calibration", str(tmp_path / "camera.yaml"), "--out",
         str(sync)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert made.returncode == 0, made.stderr
    result = subprocess.run(
        [*export, "--sync", str(sync)], capture_output=True, text=True, timeout=900
    )
    assert result.returncode == 0, result.stderr
    assert "calibration overridden by camera.yaml" in result.stdout
    assert validate_split(out) == []
    with h5py.File(out, "r") as f:
        calibration = f["calibration"]
        assert calibration["lens_model"][()].decode() == "fisheye"
        assert calibration["line_delay_s"][()] == 2e-5
        np.testing.assert_array_equal(calibration["distortion"][()], record["distortion"])
        np.testing.assert_array_equal(calibration["camera_matrix"][()], record["camera_matrix"])
        (name,) = list(f["sequences"])
        notes = json.loads(f["sequences"][name]["sync"].attrs["notes"])
        kernels = f["sequences"][name]["psf/kernels"]
        assert kernels.shape[1:3] == (3, 3) and kernels.shape[0] > 20
        blur = f["sequences"][name]["frames/blur_px"][()]
    assert any(note.startswith("rolling shutter (20.00 µs per row)") for note in notes)
    assert np.all(np.isfinite(blur)) and blur.max() > 1.0
    with open_split(out) as split:
        camera, expected = split.camera, Camera.from_calibration(record)
    assert (camera.lens_model, camera.line_delay_s, camera.image_size) == (
        expected.lens_model, expected.line_delay_s, expected.image_size,
    )  # fmt: skip
    np.testing.assert_array_equal(camera.distortion, expected.distortion)


def test_export_names_an_unsound_calibration_file(run_22: Path, tmp_path: Path) -> None:
    bad = tmp_path / "camera.yaml"
    bad.write_text(yaml.safe_dump({"camera_matrix": np.eye(3).tolist(), "lens_model": "fisheye",
                                   "distortion": [0.0] * 5}))  # fmt: skip
    result = subprocess.run(
        [LBDS, "export", str(run_22), "--split", "SensoRHex", "--out", str(tmp_path / "x.h5"),
         "--calibration", str(bad)],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert result.returncode == 1
    assert str(bad) in result.stderr and "fisheye lens takes" in result.stderr
    assert not (tmp_path / "x.h5").exists()
    missing = subprocess.run(
        [LBDS, "export", str(run_22), "--split", "SensoRHex", "--out", str(tmp_path / "x.h5"),
         "--calibration", str(tmp_path / "nowhere.yaml")],
        capture_output=True, text=True, timeout=600,
    )  # fmt: skip
    assert missing.returncode == 1 and "nowhere.yaml: no such file" in missing.stderr
