"""``lbds calibrate camera``: the EuRoC acceptance figures, every kind of source, bad input.

The calibrations run as users run lbds, the installed script in a subprocess; the bad-input cases
run ``lbds.tools.cli.main`` in this process (the same one-line errors, without a start-up each).
"""

import contextlib
import gzip
import importlib.util
import io
import os
import subprocess
import sys
from pathlib import Path
from types import ModuleType

import cv2
import numpy as np
import pytest

from lbds.acquire import messages
from lbds.dataset.calibration import detections_cache
from lbds.schemas import topics
from lbds.schemas.calibration import read_calibration_file
from lbds.schemas.camera import Camera
from lbds.schemas.recording.writer import RecordingWriter

LBDS = str(Path(sys.executable).with_name("lbds"))
FIXTURE = Path(__file__).resolve().parents[1] / "data/fixtures/euroc-imu-april"
CSV = FIXTURE / "cam0_aprilgrid.csv.gz"
APRILGRID = "aprilgrid:6x6:0.088:0.3"
SQUARE_PX = 40
CHECKERBOARD = f"checkerboard:8x5:{1 / SQUARE_PX}"


def lbds(*args: str | Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run([LBDS, *map(str, args)], capture_output=True, text=True, timeout=300)


def lbds_here(*args: str | Path) -> subprocess.CompletedProcess[str]:
    """``lbds ARGS`` through :func:`lbds.tools.cli.main` in this process, output captured."""
    from lbds.tools.cli import main

    stdout, stderr = io.StringIO(), io.StringIO()
    argv = sys.argv
    sys.argv = ["lbds", *map(str, args)]
    code = 0
    try:
        with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
            main()
    except SystemExit as done:
        code = int(done.code or 0)
    finally:
        sys.argv = argv
    return subprocess.CompletedProcess(args, code, stdout.getvalue(), stderr.getvalue())


def one_line_error(result: subprocess.CompletedProcess[str], *expected: str) -> str:
    lines = result.stderr.strip().splitlines()
    assert result.returncode == 1, (result.returncode, result.stderr[-2000:])
    assert len(lines) == 1 and lines[0].startswith("lbds: error: "), result.stderr[-2000:]
    for text in expected:
        assert text in lines[0], (text, lines[0])
    return lines[0]


def _rendering() -> ModuleType:
    """The dataset tests' renderer of targets seen by a known camera."""
    path = Path(__file__).parents[1] / "dataset" / "test_calibration_intrinsics.py"
    spec = importlib.util.spec_from_file_location("calibration_rendering", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def checkerboard_images() -> list[np.ndarray]:
    """14 rendered views of an 8 × 5 checkerboard by the dataset tests' known camera."""
    r = _rendering()
    board, origin = r.checkerboard_board(8, 5, SQUARE_PX, 20)
    s = SQUARE_PX**2
    A = np.array([[1 / s, 0, -origin / s], [0, 1 / s, -origin / s], [0, 0, 1]])
    target = r.parse_target(CHECKERBOARD)
    rng = np.random.default_rng(11)
    images: list[np.ndarray] = []
    while len(images) < 14:
        tilt = rng.uniform(-35, 35, 2)
        R = r.rotation(tilt[0], tilt[1], rng.uniform(-20, 20))
        depth = rng.uniform(0.35, 0.6)
        t = np.array([*rng.uniform(-0.12, 0.12, 2) * depth, depth]) - R @ [0.1, 0.06, 0.0]
        pixels = r.expected_pixels(target, r.K_TRUE, R, t)
        if not np.all((pixels > 15) & (pixels < np.array(r.SIZE) - 15)):
            continue
        image = r.render(board, A, r.K_TRUE, R, t, r.SIZE)
        if target.detect(image)[1].size == 40:  # the detection itself is tested in tests/dataset
            images.append(image)
    return images


def test_euroc_detections_give_the_published_intrinsics(tmp_path: Path) -> None:
    out = tmp_path / "camera.yaml"
    result = lbds(
        "calibrate", "camera", CSV, "--target", APRILGRID, "--out", out, "--image-size", "752x480"
    )
    assert result.returncode == 0, result.stderr[-3000:]
    record = read_calibration_file(out)
    camera = Camera.from_calibration(record)
    K = camera.camera_matrix
    assert abs(K[0, 0] / 458.654 - 1) < 0.01 and abs(K[1, 1] / 457.296 - 1) < 0.01
    assert abs(K[0, 2] - 367.215) < 8 and abs(K[1, 2] - 248.375) < 8
    assert record["rms_px"] < 1.0
    assert camera.lens_model == "radtan" and camera.distortion.size == 4
    assert camera.image_size == (752, 480) and camera.line_delay_s == 0.0
    # published k1 −0.283, k2 0.074: the radial distortion has the published strength
    assert abs(camera.distortion[0] + 0.283) < 0.03 and abs(camera.distortion[1] - 0.074) < 0.03
    assert (
        10
        <= record["views_used"]
        <= 60
        == len(record["per_view_rms_px"]) + len(record["dropped_views"])
    )
    assert record["corners_used"] == sum(v["corners"] for v in record["per_view_rms_px"])
    assert all(isinstance(v["t_ns"], int) and v["rms_px"] > 0 for v in record["per_view_rms_px"])
    assert all(v["view"] == f"t_ns {v['t_ns']}" for v in record["per_view_rms_px"])
    assert set(record["intrinsics_sigma"]) == {"fx", "fy", "cx", "cy"}
    # real footage: the views' bootstrap finds the error 2-8 times the Jacobian's (issue 23)
    ratio = record["intrinsics_sigma"]["fx"] / record["intrinsics_sigma_jacobian"]["fx"]
    assert 2 < ratio < 8 and record["intrinsics_sigma"]["fx"] < 5
    assert record["calibration_target"] == APRILGRID and record["source"] == str(CSV)
    coverage = tmp_path / "camera.coverage.png"
    assert cv2.imread(str(coverage)) is not None
    assert "RMS" in result.stdout and "±" in result.stdout and "worst views" in result.stdout
    assert "inferred" not in result.stdout


def test_a_csv_without_image_size_gets_an_inferred_size_and_a_note(tmp_path: Path) -> None:
    out = tmp_path / "camera.yaml"
    coverage = tmp_path / "where.svg"
    result = lbds(
        "calibrate", "camera", CSV, "--target", APRILGRID, "-o", out, "--lens", "fisheye",
        "--max-views", "25", "--coverage", coverage,
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    record = read_calibration_file(out)
    width, height = record["image_size"]
    assert 700 < width <= 752 and 440 < height <= 480
    assert "note: image size" in result.stdout and "inferred" in result.stdout
    assert record["lens_model"] == "fisheye" and record["intrinsics_sigma_method"].startswith(
        "bootstrap"
    )
    assert record["views_used"] <= 25 and coverage.read_text().lstrip().startswith("<?xml")


def test_an_image_folder(tmp_path: Path, checkerboard_images: list[np.ndarray]) -> None:
    folder = tmp_path / "images"
    folder.mkdir()
    for index, image in enumerate(checkerboard_images):
        cv2.imwrite(str(folder / f"frame_{1000 + 50 * index}.png"), image)
    for name in ("frame_0990.png", "frame_5000.png"):  # no target in these
        cv2.imwrite(str(folder / name), np.full((480, 640), 180, np.uint8))
    (folder / "notes.txt").write_text("not an image")
    out = tmp_path / "camera.yaml"
    result = lbds(
        "calibrate", "camera", folder, "--target", CHECKERBOARD, "--out", out, "--lens", "pinhole",
        "--line-delay", "2.5e-5",
    )  # fmt: skip
    assert result.returncode == 0, result.stderr[-3000:]
    record = read_calibration_file(out)
    camera = Camera.from_calibration(record)
    truth = _rendering().K_TRUE
    focal = np.diag(camera.camera_matrix)[:2] / np.diag(truth)[:2]
    assert np.abs(focal - 1).max() < 0.01
    assert np.abs(camera.camera_matrix[:2, 2] - truth[:2, 2]).max() < 3
    assert camera.lens_model == "pinhole" and camera.image_size == (640, 480)
    assert camera.line_delay_s == 2.5e-5 and record["rms_px"] < 0.3
    views = record["per_view_rms_px"] + record["dropped_views"]
    assert sorted(v["t_ns"] for v in views) == [1000 + 50 * i for i in range(14)]  # from the name
    assert all(v["view"] == f"frame_{v['t_ns']}.png" for v in views)
    skipped = "target not found in 2 of 16 images, left out: frame_0990.png, frame_5000.png"
    assert skipped in " ".join(result.stdout.split())
    assert "frame_1" in result.stdout.split("worst views")[1]  # the table names the files


def test_a_spec_counting_squares_is_refused_with_its_meaning(
    tmp_path: Path, checkerboard_images: list[np.ndarray]
) -> None:
    folder = tmp_path / "images"
    folder.mkdir()
    for index, image in enumerate(checkerboard_images[:3]):
        cv2.imwrite(str(folder / f"{index}.png"), image)
    squares = f"checkerboard:9x6:{1 / SQUARE_PX}"  # the board's 9 × 6 squares, 8 × 5 corners
    result = lbds_here(
        "calibrate", "camera", folder, "--target", squares, "--out", tmp_path / "c.yaml"
    )
    one_line_error(
        result, f"{folder}: {squares} found in none of the 3 images read; checkerboard:9x6 "
        "counts inner corners (a board of 10×7 squares); check the target spec (--target SPEC)",
    )  # fmt: skip


def test_a_recording(
    tmp_path: Path, checkerboard_images: list[np.ndarray], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("LBDS_CACHE_DIR", str(tmp_path / "cache"))
    path = tmp_path / "run.mcap"
    blank = np.full_like(checkerboard_images[0], 180)  # no target: counted, not a view
    with RecordingWriter(path) as writer:
        for index, image in enumerate([*checkerboard_images, blank]):
            host_ns = 10**9 + index * 10**8
            message = messages.image(
                host_ns=host_ns, width=image.shape[1], height=image.shape[0], encoding="mono8",
                data=image.tobytes(), frame_id="camera_optical",
            )  # fmt: skip
            writer.write(
                topics.CAMERA_IMAGE, message, log_time_ns=host_ns,
                publish_time_ns=5 * 10**9 + index * 10**8, sequence=100 + 2 * index,
            )  # fmt: skip
    out = tmp_path / "camera.yaml"
    result = lbds("calibrate", "camera", path, "--target", CHECKERBOARD, "--out", out)
    assert result.returncode == 0, result.stderr[-3000:]
    record = read_calibration_file(out)
    views = record["per_view_rms_px"] + record["dropped_views"]
    assert sorted((v["t_ns"], v["frame_id"]) for v in views) == [
        (5 * 10**9 + i * 10**8, 100 + 2 * i) for i in range(14)
    ]
    assert record["image_size"] == [640, 480] and record["source_kind"] == "recording"
    assert abs(record["camera_matrix"][0][0] / 620.0 - 1) < 0.01
    assert "note: target not found in 1 of 15 images, left out: frame 128" in result.stdout
    # The detections were cached (outside the recording's folder) and a second run reads them:
    # the same calibration, and the same views after the recording is touched (detected again).
    (entry,) = (tmp_path / "cache" / "detections").glob("*.npz")
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(
        ["run.mcap", "camera.yaml", "camera.coverage.png", "cache"]
    )
    again = tmp_path / "again.yaml"
    cached_run = lbds("calibrate", "camera", path, "--target", CHECKERBOARD, "--out", again)
    assert cached_run.returncode == 0 and "not found in 1 of 15 images" in cached_run.stdout
    assert read_calibration_file(again)["camera_matrix"] == record["camera_matrix"]
    cached = detections_cache.load(path, CHECKERBOARD)
    assert cached is not None and [v.frame_id for v in cached.views] == [
        100 + 2 * i for i in range(14)
    ]
    os.utime(path, ns=(entry.stat().st_mtime_ns, entry.stat().st_mtime_ns + 10**9))
    assert detections_cache.load(path, CHECKERBOARD) is None  # another recording now


def test_a_bad_csv_is_one_line(tmp_path: Path) -> None:
    out = tmp_path / "camera.yaml"
    missing = tmp_path / "dets.csv"
    missing.write_text("ts,kp_x,kp_y\n1,2,3\n")
    one_line_error(
        lbds_here("calibrate", "camera", missing, "--target", APRILGRID, "--out", out),
        str(missing), "not a detections CSV", "tag_id",
    )  # fmt: skip
    rows = gzip.decompress(CSV.read_bytes()).decode().splitlines()
    broken = tmp_path / "broken.csv.gz"
    broken.write_bytes(gzip.compress("\n".join([*rows[:50], "1,6,6,x"]).encode()))
    one_line_error(
        lbds_here("calibrate", "camera", broken, "--target", APRILGRID, "--out", out),
        str(broken), "not numeric",
    )  # fmt: skip
    other = lbds_here("calibrate", "camera", CSV, "--target", "aprilgrid:6x6:0.1:0.3", "--out", out)
    one_line_error(other, "target points differ from --target aprilgrid:6x6:0.1:0.3")
    assert not out.exists()


def test_too_few_views_are_refused(tmp_path: Path) -> None:
    rows = gzip.decompress(CSV.read_bytes()).decode().splitlines()
    stamps = sorted({row.split(",")[0] for row in rows[1:]})[:9]
    few = tmp_path / "few.csv"
    few.write_text("\n".join([rows[0], *(r for r in rows[1:] if r.split(",")[0] in stamps)]))
    out = tmp_path / "camera.yaml"
    result = lbds_here(
        "calibrate", "camera", few, "--target", APRILGRID, "--out", out, "--image-size", "752x480"
    )
    one_line_error(result, "only 9 of 9 views", "at least 10")
    assert not out.exists() and not (tmp_path / "camera.coverage.png").exists()


@pytest.mark.parametrize(
    ("options", "says"),
    [
        (["--target", "grid:6x6"], "unknown target kind"),
        (["--target", APRILGRID, "--lens", "kb8"], "not one of radtan, fisheye, pinhole"),
        (["--target", APRILGRID, "--max-views", "5"], "give 10 or more"),
        (["--target", APRILGRID, "--line-delay", "-1"], "not a row delay"),
        (["--target", APRILGRID, "--image-size", "752"], "--image-size '752'"),
        (["--target", APRILGRID, "--image-size", "640x480"], "outside the image"),
        (["--target", APRILGRID, "--coverage", "c.txt"], "--coverage c.txt"),
    ],
)
def test_bad_options_are_one_line(tmp_path: Path, options: list[str], says: str) -> None:
    result = lbds_here("calibrate", "camera", CSV, "--out", tmp_path / "camera.yaml", *options)
    one_line_error(result, says)


def test_bad_sources_are_one_line(tmp_path: Path) -> None:
    out = tmp_path / "camera.yaml"
    nothing = tmp_path / "nothing.csv"
    one_line_error(
        lbds_here("calibrate", "camera", nothing, "--target", APRILGRID, "--out", out),
        "no such file or folder",
    )
    empty = tmp_path / "empty"
    empty.mkdir()
    one_line_error(
        lbds_here("calibrate", "camera", empty, "--target", APRILGRID, "--out", out), "no images"
    )
    text = tmp_path / "views.txt"
    text.write_text("x")
    one_line_error(
        lbds_here("calibrate", "camera", text, "--target", APRILGRID, "--out", out),
        "not a source lbds calibrates from",
    )  # fmt: skip
    one_line_error(
        lbds_here("calibrate", "camera", CSV, "--target", APRILGRID, "--out", CSV), "--out"
    )
    assert not out.exists()
