"""``lbds calibrate camera-imu`` on real data (EuRoC's imu_april, issue 11's acceptance) and on
bad input, run as users run it: the installed script in a subprocess."""

import gzip
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from lbds.schemas.calibration import read_calibration_file

LBDS = str(Path(sys.executable).with_name("lbds"))
#: The EuRoC imu_april fixture in the repository (its README says what it is).
FIXTURE = Path(__file__).resolve().parents[1] / "data" / "fixtures" / "euroc-imu-april"
TARGET = "aprilgrid:6x6:0.088:0.3"


def lbds(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([LBDS, *map(str, args)], capture_output=True, text=True, timeout=600)


def _sensor() -> dict:
    text = (FIXTURE / "cam0_sensor.yaml").read_text().replace("%YAML:1.0", "")
    return yaml.safe_load(text)


def write_camera_yaml(path: Path) -> Path:
    """camera.yaml from EuRoC's published cam0 calibration (Kalibr pinhole + radial-tangential)."""
    sensor = _sensor()
    fu, fv, cu, cv = sensor["intrinsics"]
    record = {
        "camera_matrix": [[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]],
        "distortion": list(sensor["distortion_coefficients"]),
        "lens_model": "radtan",
        "image_size": [752, 480],
    }
    path.write_text(yaml.safe_dump(record))
    return path


def one_line_error(result: subprocess.CompletedProcess[str], *expected: str) -> str:
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1, (result.returncode, result.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("lbds: error: "), result.stderr[-2000:]
    for text in expected:
        assert text in lines[0], (text, lines[0])
    return lines[0]


def test_euroc_camera_imu_acceptance(tmp_path: Path) -> None:
    """Within 0.5° of the published rotation (R_camera_imu = R_BSᵀ) and 1 ms of 0 offset."""
    camera = write_camera_yaml(tmp_path / "camera.yaml")
    out = tmp_path / "ci.yaml"
    result = lbds(
        "calibrate", "camera-imu", FIXTURE / "cam0_aprilgrid.csv.gz",
        "--gyro", FIXTURE / "imu0.csv.gz", "--camera", camera, "--target", TARGET, "--out", out,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    assert "time_offset" in result.stdout and "R_camera_imu" in result.stdout
    record = read_calibration_file(out)  # checks R_camera_imu is a rotation
    R_BS = np.asarray(_sensor()["T_BS"]["data"], dtype=float).reshape(4, 4)[:3, :3]
    R = np.asarray(record["R_camera_imu"])
    error_deg = float(np.rad2deg(Rotation.from_matrix(R @ R_BS).magnitude()))
    offset_ms = record["time_offset_s"] * 1e3
    # The figures of the report (pytest -s shows them).
    print(f"EuRoC imu_april: rotation {error_deg:.3f}° from R_BSᵀ, offset {offset_ms:+.3f} ms")  # noqa: T201
    assert error_deg < 0.5, error_deg
    assert abs(offset_ms) < 1.0, offset_ms
    # The gyro bias of EuRoC's ADIS16448 is large on z (about 0.08 rad/s in its ground truth).
    bias = np.asarray(record["gyro_bias_rad_s"])
    assert bias.shape == (3,) and np.all(np.abs(bias) < 0.2) and abs(bias[2]) > 0.03
    for key in ("rotation_sigma_deg", "gyro_bias_sigma_rad_s"):
        assert len(record[key]) == 3 and all(0 < v < 1 for v in record[key])
    assert 0 < record["time_offset_sigma_s"] < 1e-3
    assert 0 < record["residual_rms_rad_s"] < 0.1
    assert record["views_used"] > 1300 and record["pairs_used"] > 1300
    assert "t_gyro = t_camera + time_offset_s" in record["sign_convention"]
    assert record["camera_imu_fit"]["sigma_jacobian"]["time_offset_s"] > 0


def test_euroc_chain_with_lbds_own_intrinsics(tmp_path: Path) -> None:
    """``lbds calibrate camera`` then ``camera-imu`` with its camera.yaml, as a user chains them:
    within 0.5° of R_BSᵀ and 1 ms of 0. (lbds's principal point lies about 4.5 px left and 2.8 px
    above EuRoC's, which was calibrated on another sequence: that turns the camera's frame, and
    the fitted rotation, by about 0.45° about y and 0.2° about x; with EuRoC's own principal
    point lbds's lens gives 0.13°.)"""
    camera = tmp_path / "camera.yaml"
    detections = FIXTURE / "cam0_aprilgrid.csv.gz"
    result = lbds(
        "calibrate", "camera", detections, "--target", TARGET, "--image-size", "752x480",
        "--out", camera,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    K = np.asarray(read_calibration_file(camera)["camera_matrix"])
    fu, fv, cu, cv = _sensor()["intrinsics"]
    assert abs(K[0, 0] / fu - 1) < 0.01 and abs(K[1, 1] / fv - 1) < 0.01, K
    assert abs(K[0, 2] - cu) < 8 and abs(K[1, 2] - cv) < 8, K
    out = tmp_path / "ci.yaml"
    result = lbds(
        "calibrate", "camera-imu", detections, "--gyro", FIXTURE / "imu0.csv.gz",
        "--camera", camera, "--target", TARGET, "--out", out,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr
    record = read_calibration_file(out)
    # the rotation's σ has the camera's principal-point σ in it: cy about x, cx about y
    sigma = read_calibration_file(camera)["intrinsics_sigma"]
    from_camera = record["camera_imu_fit"]["rotation_sigma_from_camera_deg"]
    assert np.allclose(from_camera[:2], np.degrees([sigma["cy"] / K[1, 1], sigma["cx"] / K[0, 0]]))
    assert from_camera[2] == 0 and np.all(
        np.asarray(record["rotation_sigma_deg"])[:2] > from_camera[:2]
    )
    R_BS = np.asarray(_sensor()["T_BS"]["data"], dtype=float).reshape(4, 4)[:3, :3]
    R = np.asarray(record["R_camera_imu"])
    error_deg = float(np.rad2deg(Rotation.from_matrix(R @ R_BS).magnitude()))
    offset_ms = record["time_offset_s"] * 1e3
    print(f"EuRoC chain (lbds's intrinsics): {error_deg:.3f}° from R_BSᵀ, {offset_ms:+.3f} ms")  # noqa: T201
    assert error_deg < 0.5, error_deg
    assert abs(offset_ms) < 1.0, offset_ms


@pytest.fixture
def small_inputs(tmp_path: Path) -> tuple[Path, Path]:
    """The first 2 s of the fixture's detections, and camera.yaml."""
    lines = gzip.decompress((FIXTURE / "cam0_aprilgrid.csv.gz").read_bytes()).decode()
    head = lines.splitlines()[:4000]
    detections = tmp_path / "det.csv"
    detections.write_text("\n".join(head) + "\n")
    return detections, write_camera_yaml(tmp_path / "camera.yaml")


def test_a_bad_gyro_csv_is_one_line(tmp_path: Path, small_inputs: tuple[Path, Path]) -> None:
    detections, camera = small_inputs
    gyro = tmp_path / "gyro.csv"
    gyro.write_text("#ts,ax,ay,az\n1,2,3,4\n")
    out = tmp_path / "ci.yaml"
    args = ("calibrate", "camera-imu", detections, "--camera", camera, "--target", TARGET)
    one_line_error(lbds(*args, "--gyro", gyro, "--out", out), "gyro.csv", "not a gyro CSV", "wx")
    gyro.write_text("#ts,wx,wy,wz\n1000,0.1,0.2,0.3\n2000,0.1,zero,0.3\n")
    one_line_error(lbds(*args, "--gyro", gyro, "--out", out), "line 3", "not numeric")
    one_line_error(lbds(*args, "--out", out), "needs its gyro CSV", "give it with --gyro FILE")
    one_line_error(lbds(*args, "--gyro", tmp_path / "none.csv", "--out", out), "none.csv")
    assert not out.exists()


def test_a_wrong_target_and_too_short_a_run_are_one_line(
    tmp_path: Path, small_inputs: tuple[Path, Path]
) -> None:
    detections, camera = small_inputs
    out = tmp_path / "ci.yaml"
    gyro = FIXTURE / "imu0.csv.gz"
    base = ("calibrate", "camera-imu", detections, "--camera", camera, "--gyro", gyro)
    one_line_error(
        lbds(*base, "--target", "aprilgrid:6x6:0.1:0.3", "--out", out),
        "mm from those of the target aprilgrid:6x6:0.1:0.3; give the target the detections "
        "were made with (--target SPEC)",
    )
    one_line_error(lbds(*base, "--target", TARGET, "--out", out), "views", "at least 20")
    one_line_error(lbds(*base, "--target", TARGET, "--out", tmp_path / "ci.txt"), "--out", ".yaml")
    assert not out.exists()
