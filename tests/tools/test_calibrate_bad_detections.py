"""``lbds calibrate`` on degenerate and broken detections (issue 23, rows O and P and the
calibration tracebacks): each refused in one line with its figures, or calibrated with what was
left out counted and named, and no numpy warning on the way.

Small inputs: 24 views of the EuRoC fixture spread over its run (every 50th), through
``lbds.tools.cli.main`` in this process.
"""

import gzip
import importlib.util
import subprocess
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest
import yaml


def _cli_helpers() -> ModuleType:
    path = Path(__file__).with_name("test_calibrate_camera_cli.py")
    spec = importlib.util.spec_from_file_location("calibrate_cli_helpers", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


cli = _cli_helpers()
FIXTURE = cli.FIXTURE
APRILGRID = cli.APRILGRID
Row = list[str]


@pytest.fixture(autouse=True)
def no_numpy_warnings() -> Iterator[None]:
    """A RuntimeWarning (nan in a mean, an invalid cast) fails the command instead of printing."""
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        yield


@pytest.fixture(scope="module")
def rows() -> tuple[str, list[Row]]:
    """The fixture CSV's header and the rows of 24 views spread over the run."""
    lines = gzip.decompress(cli.CSV.read_bytes()).decode().splitlines()
    body = [line.split(",") for line in lines[1:]]
    stamps = sorted({row[0] for row in body})[::50][:24]
    keep = set(stamps)
    return lines[0], [row for row in body if row[0] in keep]


def write(folder: Path, name: str, header: str, rows: list[Row]) -> Path:
    path = folder / f"{name}.csv"
    path.write_text("\n".join([header, *(",".join(row) for row in rows)]) + "\n")
    return path


def changed(rows: list[Row], change: Callable[[Row], Row]) -> list[Row]:
    return [change(list(row)) for row in rows]


def calibrate(source: Path, out: Path) -> subprocess.CompletedProcess[str]:
    """``lbds calibrate camera SOURCE`` of the 752 × 480 camera, in this process."""
    return cli.lbds_here(
        "calibrate", "camera", source, "--target", APRILGRID, "--out", out,
        "--image-size", "752x480",
    )  # fmt: skip


def test_one_view_copied_under_50_stamps_is_refused(
    tmp_path: Path, rows: tuple[str, list[Row]]
) -> None:
    header, body = rows
    first = body[0][0]
    one = [row for row in body if row[0] == first]
    copies = [[str(int(r[0]) + k * 50_000_000), *r[1:]] for k in range(50) for r in one]
    out = tmp_path / "camera.yaml"
    result = calibrate(write(tmp_path, "copies", header, copies), out)
    cli.one_line_error(
        result, "only 1 of 50 views are usable",
        "49 of 50 views are copies of another (corner RMS difference < 0.05 px)",
    )  # fmt: skip
    assert not out.exists()


def test_views_of_one_pose_are_refused_with_the_normal_spread(
    tmp_path: Path, rows: tuple[str, list[Row]]
) -> None:
    """12 views of one pose, each with its own 0.3 px of noise: no copies, but no tilt either."""
    header, body = rows
    first = [row for row in body if row[0] == body[0][0]]
    rng = np.random.default_rng(1)
    noisy = [
        [str(int(r[0]) + k * 50_000_000), *r[1:5],
         *(f"{float(v) + rng.normal(0, 0.3):.4f}" for v in r[5:7]), *r[7:]]
        for k in range(12) for r in first
    ]  # fmt: skip
    result = calibrate(write(tmp_path, "one-pose", header, noisy), tmp_path / "camera.yaml")
    line = cli.one_line_error(result, "degenerate calibration: the target's normal turns by only")
    assert "over the 12 views (at least 10° needed" in line


def test_an_absurd_max_views_is_refused_at_once(tmp_path: Path) -> None:
    result = cli.lbds_here(
        "calibrate", "camera", cli.CSV, "--target", APRILGRID, "--out", tmp_path / "c.yaml",
        "--max-views", "100000000",
    )  # fmt: skip
    cli.one_line_error(result, "--max-views", "100000000: give at most 400")


def test_corners_all_at_one_pixel(tmp_path: Path, rows: tuple[str, list[Row]]) -> None:
    header, body = rows
    source = write(
        tmp_path, "one-pixel", header, changed(body, lambda r: [*r[:5], "100", "100", *r[7:]])
    )
    cli.one_line_error(
        cli.lbds_here(
            "calibrate", "camera", source, "--target", APRILGRID, "--out", tmp_path / "c.yaml"
        ),
        "only 0 of 24 views are usable: 24 have their corners on one point or line",
    )
    camera = tmp_path / "published.yaml"
    camera.write_text(yaml.safe_dump(_published()))
    gyro = tmp_path / "imu.csv"
    gyro.write_text(
        "\n".join(
            gzip.decompress((FIXTURE / "imu0.csv.gz").read_bytes()).decode().splitlines()[:4000]
        )
    )
    result = cli.lbds_here(
        "calibrate", "camera-imu", source, "--gyro", gyro, "--camera", camera, "--target",
        APRILGRID, "--out", tmp_path / "ci.yaml",
    )  # fmt: skip
    cli.one_line_error(
        result, "only 0 of 24 views give the target's pose (24 with fewer than 8 corners or "
        "corners no pose fits, e.g. all at one pixel"
    )  # fmt: skip


def test_all_nan_pixels(tmp_path: Path, rows: tuple[str, list[Row]]) -> None:
    header, body = rows
    source = write(tmp_path, "nan", header, changed(body, lambda r: [*r[:5], "nan", "nan", *r[7:]]))
    result = cli.lbds_here(
        "calibrate", "camera", source, "--target", APRILGRID, "--out", tmp_path / "c.yaml"
    )
    cli.one_line_error(
        result, f"{source}: none of its {len(body)} corners has finite pixel and target coordinates"
    )


def test_five_percent_inf_pixels_are_left_out_and_counted(
    tmp_path: Path, rows: tuple[str, list[Row]]
) -> None:
    header, body = rows
    rng = np.random.default_rng(0)
    hit = rng.random(len(body)) < 0.05
    inf = [[*r[:5], "inf", "-inf", *r[7:]] if h else r for r, h in zip(body, hit, strict=True)]
    result = calibrate(write(tmp_path, "inf", header, inf), tmp_path / "c.yaml")
    assert result.returncode == 0 and result.stderr == "", result.stderr
    views = len({r[0] for r, h in zip(body, hit, strict=True) if h})
    assert f"{int(hit.sum())} corners with non-finite coordinates left out, in {views} views" in (
        " ".join(result.stdout.split())
    )


def test_a_nan_frame_is_dropped_and_named_not_poisoning_the_solve(
    tmp_path: Path, rows: tuple[str, list[Row]]
) -> None:
    header, body = rows
    bad = body[len(body) // 2][0]
    without = [r for r in body if r[0] != bad]
    nan_pixels = changed(body, lambda r: [*r[:5], "nan", "nan", *r[7:]] if r[0] == bad else r)
    nan_points = changed(body, lambda r: [*r[:7], "nan", "0", "nan", *r[10:]] if r[0] == bad else r)
    results = {}
    for name, table in (("without", without), ("pixels", nan_pixels), ("points", nan_points)):
        out = tmp_path / f"{name}.yaml"
        result = calibrate(write(tmp_path, name, header, table), out)
        assert result.returncode == 0 and result.stderr == "", result.stderr
        results[name] = yaml.safe_load(out.read_text())
        if name != "without":
            assert f"1 view left with fewer than 4 corners dropped: t_ns {bad}" in (
                " ".join(result.stdout.split())
            )
    for name in ("pixels", "points"):  # the same calibration as without the view
        assert results[name]["camera_matrix"] == results["without"]["camera_matrix"]


def _published() -> dict:
    text = (FIXTURE / "cam0_sensor.yaml").read_text().replace("%YAML:1.0", "")
    sensor = yaml.safe_load(text)
    fu, fv, cu, cv = sensor["intrinsics"]
    return {
        "camera_matrix": [[fu, 0.0, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]],
        "distortion": list(sensor["distortion_coefficients"]),
        "lens_model": "radtan",
        "image_size": [752, 480],
    }
