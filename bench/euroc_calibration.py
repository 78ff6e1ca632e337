"""``lbds calibrate`` on real data: EuRoC's ``imu_april`` calibration sequence.

    .venv/bin/python bench/euroc_calibration.py [--fixture tests/data/fixtures/euroc-imu-april]

Runs, through the command line, ``lbds calibrate camera`` on the fixture's AprilGrid detections
and ``lbds calibrate camera-imu`` against its gyro, once with lbds's own ``camera.yaml`` and once
with the published intrinsics, and prints the differences from EuRoC's published calibration
(``cam0_sensor.yaml``: intrinsics, ``R_BS``; the offset is 0 by the hardware trigger) with the
time each command took. Acceptance (issue 11): fu, fv within 1 %, cu, cv within 8 px, RMS under
1 px, rotation within 0.5°, offset within 1 ms.
"""

import argparse
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml
from scipy.spatial.transform import Rotation

LBDS = str(Path(sys.executable).with_name("lbds"))
TARGET = "aprilgrid:6x6:0.088:0.3"


def lbds(*args: object) -> float:
    """Run one lbds command; seconds it took (its output only when it fails)."""
    began = time.perf_counter()
    done = subprocess.run([LBDS, *map(str, args)], capture_output=True, text=True, check=False)
    if done.returncode:
        raise SystemExit(f"lbds {' '.join(map(str, args))} failed:\n{done.stderr.strip()}")
    return time.perf_counter() - began


def published(fixture: Path) -> tuple[dict[str, object], np.ndarray]:
    """The published camera as a calibration file's fields, and R_camera_imu = R_BSᵀ."""
    text = (fixture / "cam0_sensor.yaml").read_text().replace("%YAML:1.0", "")
    sensor = yaml.safe_load(text)
    fu, fv, cu, cv = sensor["intrinsics"]
    camera = {
        "camera_matrix": [[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]],
        "distortion": sensor["distortion_coefficients"],
        "lens_model": "radtan",
        "image_size": sensor["resolution"],
    }
    r_bs = np.asarray(sensor["T_BS"]["data"], dtype=float).reshape(4, 4)[:3, :3]
    return camera, r_bs.T


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument(
        "--fixture",
        type=Path,
        default=Path(__file__).resolve().parents[1] / "tests/data/fixtures/euroc-imu-april",
    )
    args = parser.parse_args()
    detections, gyro = args.fixture / "cam0_aprilgrid.csv.gz", args.fixture / "imu0.csv.gz"
    camera_true, r_true = published(args.fixture)
    with tempfile.TemporaryDirectory() as folder_name:
        folder = Path(folder_name)
        own = folder / "camera.yaml"
        seconds = lbds("calibrate", "camera", detections, "--target", TARGET, "--image-size",
                       "752x480", "--out", own)  # fmt: skip
        record = yaml.safe_load(own.read_text())
        k, k_true = np.asarray(record["camera_matrix"]), np.asarray(camera_true["camera_matrix"])
        print(
            f"camera: fu {100 * (k[0, 0] / k_true[0, 0] - 1):+.2f} %, "
            f"fv {100 * (k[1, 1] / k_true[1, 1] - 1):+.2f} %, cu {k[0, 2] - k_true[0, 2]:+.2f} px, "
            f"cv {k[1, 2] - k_true[1, 2]:+.2f} px, RMS {record['rms_px']:.3f} px, "
            f"{record['views_used']} views, {seconds:.1f} s; σ (views' bootstrap) "
            + ", ".join(f"{n} {v:.2f}" for n, v in record["intrinsics_sigma"].items())
            + " px, the Jacobian's "
            + ", ".join(f"{n} {v:.2f}" for n, v in record["intrinsics_sigma_jacobian"].items())
        )
        given = folder / "published.yaml"
        given.write_text(yaml.safe_dump(camera_true))
        for label, camera in (("lbds's camera.yaml", own), ("published intrinsics", given)):
            out = folder / "ci.yaml"
            seconds = lbds("calibrate", "camera-imu", detections, "--gyro", gyro, "--camera",
                           camera, "--target", TARGET, "--out", out)  # fmt: skip
            result = yaml.safe_load(out.read_text())
            rotation = np.asarray(result["R_camera_imu"]) @ r_true.T
            angle = np.degrees(Rotation.from_matrix(rotation).magnitude())
            bias = np.round(result["gyro_bias_rad_s"], 4).tolist()
            print(
                f"camera-imu with {label}: rotation {angle:.3f}° from R_BS, offset "
                f"{1e3 * result['time_offset_s']:+.3f} ms, bias {bias} rad/s, {seconds:.1f} s"
            )


if __name__ == "__main__":
    main()
