"""The camera model: projection of world points, the lens models against OpenCV, the record."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from lbds.schemas.calibration import check_calibration, with_overrides
from lbds.schemas.camera import Camera, project_points
from lbds.schemas.errors import InputError, RecordingError


def test_points_project_through_k_and_the_pose_and_behind_is_nan() -> None:
    K = np.array([[1720.4, 0.0, 639.5], [0.0, 1720.4, 479.5], [0.0, 0.0, 1.0]])
    # camera at (1, 2, 0) looking along world +x: camera z = world x, x = −world y, y = −world z
    R_wc = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    p_wc = np.array([1.0, 2.0, 0.0])
    points = np.array([[3.0, 2.0, 0.0], [3.0, 1.9, -0.1], [0.0, 2.0, 0.0]])
    pixels, in_front = project_points(K, R_wc, p_wc, points)
    np.testing.assert_allclose(pixels[0], [639.5, 479.5])
    np.testing.assert_allclose(pixels[1], [639.5 + 1720.4 * 0.1 / 2, 479.5 + 1720.4 * 0.1 / 2])
    assert in_front.tolist() == [True, True, False] and np.isnan(pixels[2]).all()


# -- the lens models against OpenCV ------------------------------------------------------------


EUROC_K = np.array([[458.654, 0.0, 367.215], [0.0, 457.296, 248.375], [0.0, 0.0, 1.0]])
RADTAN = {
    "euroc-4": [-0.28340811, 0.07395907, 0.00019359, 1.76187114e-05],
    "opencv-5": [-0.2, 0.05, 0.001, -0.002, 0.01],
    "rational-8": [0.1, -0.05, 0.001, 0.002, 0.01, 0.05, 0.01, 0.001],
}
FISHEYE = np.array([0.05, -0.01, 0.002, -0.0005])


def _points(n: int = 400) -> np.ndarray:
    return np.random.default_rng(0).uniform([-0.8, -0.5, 1.0], [0.8, 0.5, 2.0], (n, 3))


@pytest.mark.parametrize("name", sorted(RADTAN))
def test_radtan_projects_and_undistorts_like_opencv(name: str) -> None:
    d = np.array(RADTAN[name])
    camera = Camera(EUROC_K, d, "radtan")
    points = _points()
    pixels, in_front = camera.project(points)
    expected, _ = cv2.projectPoints(points, np.zeros(3), np.zeros(3), EUROC_K, d)
    np.testing.assert_allclose(pixels, expected[:, 0], atol=1e-9)
    assert in_front.all()
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-14)
    undistorted = cv2.undistortPoints(pixels[:, None], EUROC_K, d, P=EUROC_K, criteria=criteria)
    np.testing.assert_allclose(camera.undistort_pixels(pixels), undistorted[:, 0], atol=1e-6)
    rays = camera.unproject(pixels)
    np.testing.assert_allclose(np.linalg.norm(rays, axis=1), 1.0)
    np.testing.assert_allclose(rays[:, :2] / rays[:, 2:], points[:, :2] / points[:, 2:], atol=1e-9)


def test_fisheye_projects_like_cv2_fisheye_and_round_trips() -> None:
    camera = Camera(EUROC_K, FISHEYE, "fisheye")
    points = _points()
    pixels, _ = camera.project(points)
    expected, _ = cv2.fisheye.projectPoints(
        points[:, None], np.zeros(3), np.zeros(3), EUROC_K, FISHEYE
    )
    np.testing.assert_allclose(pixels, expected[:, 0], atol=1e-9)
    np.testing.assert_allclose(camera.project(camera.unproject(pixels))[0], pixels, atol=1e-9)
    np.testing.assert_allclose(camera.distort_pixels(camera.undistort_pixels(pixels)), pixels)


def test_fisheye_sees_rays_beyond_90_degrees_and_nothing_behind() -> None:
    camera = Camera(EUROC_K, np.zeros(4), "fisheye")
    wide = np.array([[1.0, 0.0, 0.2], [0.0, 0.0, 1.0], [0.0, 0.0, -1.0]])
    pixels, in_front = camera.project(wide)
    # equidistant: radius = f θ; θ = atan2(1, 0.2)
    assert pixels[0, 0] == pytest.approx(EUROC_K[0, 2] + EUROC_K[0, 0] * np.arctan2(1.0, 0.2))
    np.testing.assert_allclose(pixels[1], EUROC_K[:2, 2])
    assert in_front.tolist() == [True, True, False] and np.isnan(pixels[2]).all()


def test_scaled_camera_sees_the_same_rays_in_half_size_images() -> None:
    camera = Camera(EUROC_K, FISHEYE, "fisheye", (752, 480), line_delay_s=3e-5)
    half = camera.scaled(0.5)
    pixels, _ = camera.project(_points())
    np.testing.assert_allclose(half.project(_points())[0], (pixels + 0.5) * 0.5 - 0.5)
    assert half.image_size == (376, 240) and half.line_delay_s == pytest.approx(6e-5)
    assert half.row_delay_s(100) == pytest.approx(100 * 6e-5)


def test_calibration_record_round_trip_and_old_records() -> None:
    camera = Camera(EUROC_K, FISHEYE, "fisheye", (752, 480), line_delay_s=2e-5)
    again = Camera.from_calibration(check_calibration(camera.to_calibration(), source="x"))
    assert again == camera and again != Camera(EUROC_K, FISHEYE, "fisheye", (752, 480))
    old = Camera.from_calibration({"camera_matrix": EUROC_K.tolist(), "distortion": [0.0] * 5})
    assert old.lens_model == "radtan" and not old.is_distorted and not old.is_rolling_shutter


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"lens_model": "kb8"}, "lens_model 'kb8' is not one of pinhole, radtan, fisheye"),
        (
            {"lens_model": "fisheye", "distortion": [0.1] * 5},
            "fisheye lens takes 0 or 4",
        ),
        ({"lens_model": "pinhole", "distortion": [0.1, 0, 0, 0]}, "pinhole lens has no distortion"),
        ({"distortion": [0.1] * 14}, "radtan lens takes 0 or 4 or 5 or 8"),
        ({"line_delay_s": -1e-5}, "line_delay_s -1e-05 is not a delay"),
    ],
)
def test_unsound_lens_fields_are_named(fields: dict[str, object], message: str) -> None:
    record = {"camera_matrix": EUROC_K.tolist(), **fields}
    with pytest.raises(RecordingError, match=message):
        check_calibration(record, source="rig.yaml")


def test_calibration_files_override_the_camera_fields_together(tmp_path: Path) -> None:
    recorded = {
        "camera_matrix": EUROC_K.tolist(),
        "distortion": [0.1, 0.0, 0.0, 0.0, 0.0],
        "line_delay_s": 1e-5,
        "R_camera_fog": np.eye(3).tolist(),
    }
    camera_file = tmp_path / "camera.yaml"
    camera_file.write_text("camera_matrix: [[400, 0, 300], [0, 400, 200], [0, 0, 1]]\n")
    rotation_file = tmp_path / "rig.yaml"
    rotation_file.write_text("R_camera_fog: [[0, -1, 0], [1, 0, 0], [0, 0, 1]]\ntime_offset_s: 0\n")
    merged = with_overrides(recorded, [camera_file, rotation_file])
    camera = Camera.from_calibration(merged)
    assert camera.camera_matrix[0, 0] == 400 and not camera.is_distorted
    assert camera.line_delay_s == 0.0 and merged["R_camera_fog"][0] == [0, -1, 0]
    (tmp_path / "bad.yaml").write_text("- a list\n")
    with pytest.raises(InputError, match=r"bad\.yaml: a calibration file holds a mapping"):
        with_overrides(recorded, [tmp_path / "bad.yaml"])
