"""Camera calibration (``lbds.dataset.calibration``): target specs, detection on rendered images
of a known camera, and calibration recovering known cameras from synthetic detections."""

# K and R are matrices.
# ruff: noqa: N803

from pathlib import Path

import cv2
import numpy as np
import pytest

from lbds.dataset.calibration.detections import View, read_detections_csv
from lbds.dataset.calibration.intrinsics import (
    calibrate_intrinsics,
    infer_image_size,
    select_views,
    solve_views,
)
from lbds.dataset.calibration.intrinsics_sigma import bootstrap_sigma, jacobian_sigma, view_shares
from lbds.dataset.calibration.targets import TargetSpec, check_object_points, parse_target
from lbds.schemas.camera import Camera
from lbds.schemas.errors import InputError

FIXTURE = Path(__file__).resolve().parents[1] / "data/fixtures/euroc-imu-april"
CSV = FIXTURE / "cam0_aprilgrid.csv.gz"
K_TRUE = np.array([[620.0, 0.0, 331.0], [0.0, 615.0, 238.0], [0.0, 0.0, 1.0]])
SIZE = (640, 480)
#: An AprilGrid's z axis (x along a tag row, y up the grid) points out of the print, towards the
#: camera that sees it (as in the EuRoC detections: +x right and +y up in the image).
FACING = np.diag([1.0, -1.0, -1.0])


# -- rendering a target seen by a known camera --------------------------------------------------


def rotation(rx_deg: float, ry_deg: float, rz_deg: float = 0.0) -> np.ndarray:
    R, _ = cv2.Rodrigues(np.radians([rx_deg, ry_deg, rz_deg]))
    return R


def render(
    board: np.ndarray, A: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray, size: tuple
) -> np.ndarray:
    """The board image seen by a pinhole camera: board pixel → target metres by ``A`` (3, 3),
    then ``K [r1 r2 t]`` (the target's z = 0 plane), with OpenCV's pixel-centre convention."""
    H = K @ np.column_stack([R[:, 0], R[:, 1], t]) @ A
    image = cv2.warpPerspective(board, H, size, flags=cv2.INTER_LINEAR, borderValue=255)
    return cv2.GaussianBlur(image, (0, 0), 0.7)


def checkerboard_board(cols: int, rows: int, square_px: int, margin: int) -> tuple:
    """A checkerboard image of (cols + 1) × (rows + 1) squares and its board-pixel → metre map
    for squares of ``1 / square_px`` m (inner corner (c, r) at (c, r) / square_px · square_px)."""
    h, w = (rows + 1) * square_px + 2 * margin, (cols + 1) * square_px + 2 * margin
    board = np.full((h, w), 255, np.uint8)
    for r in range(rows + 1):
        for c in range(cols + 1):
            if (r + c) % 2 == 0:
                y, x = margin + r * square_px, margin + c * square_px
                board[y : y + square_px, x : x + square_px] = 0
    origin = margin + square_px - 0.5  # inner corner (0, 0), pixel centres at integers
    return board, origin


def aprilgrid_board(target: TargetSpec, ppm: int, margin: int, border_bits: int = 2) -> tuple:
    """An AprilGrid image (tag 0 at the bottom left, Kalibr's layout), ``ppm`` pixels per metre,
    and the board-pixel → target-metre map (y up)."""
    rows, cols = target.shape
    tag_px = round(target.size_m * ppm)
    pitch_px = round(target.size_m * (1 + target.spacing) * ppm)
    assert abs(tag_px - target.size_m * ppm) < 1e-9 and abs(pitch_px - tag_px * 1.2) < 1e-6
    w = (cols - 1) * pitch_px + tag_px + 2 * margin
    h = (rows - 1) * pitch_px + tag_px + 2 * margin
    board = np.full((h, w), 255, np.uint8)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    for tag in range(rows * cols):
        r, c = divmod(tag, cols)
        x = margin + c * pitch_px
        y = h - margin - r * pitch_px - tag_px
        board[y : y + tag_px, x : x + tag_px] = cv2.aruco.generateImageMarker(
            dictionary, tag, tag_px, borderBits=border_bits
        )
    ox, oy = margin - 0.5, h - margin - 0.5
    A = np.array([[1 / ppm, 0, -ox / ppm], [0, -1 / ppm, oy / ppm], [0, 0, 1]])
    return board, A


def expected_pixels(target: TargetSpec, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    return Camera.pinhole(K).project(target.object_points @ R.T + t)[0]


# -- target specs ---------------------------------------------------------------------------------


def test_spec_aprilgrid_follows_the_fixture_csv() -> None:
    target = parse_target("aprilgrid:6x6:0.088:0.3")
    assert target.kind == "aprilgrid" and target.ids.size == 144
    corners = np.array([[0, 0, 0], [0.088, 0, 0], [0.088, 0.088, 0], [0, 0.088, 0]])
    assert np.allclose(target.points_of(np.array([0, 1, 2, 3])), corners)
    assert np.allclose(
        target.points_of(np.array([4, 24])), np.array([[0.1144, 0, 0], [0, 0.1144, 0]])
    )
    detections = read_detections_csv(CSV)
    ids = np.concatenate([v.ids for v in detections.views])
    points = np.concatenate([v.object_points for v in detections.views])
    assert check_object_points(target, ids, points) < 1e-6
    assert check_object_points(parse_target("aprilgrid:6x6:0.08:0.3"), ids, points) > 0.01


def test_spec_checkerboard_and_charuco() -> None:
    board = parse_target("checkerboard:9x6:0.025")
    assert board.shape == (9, 6) and board.ids.size == 54
    assert np.allclose(
        board.points_of(np.array([0, 1, 9])), np.array([[0, 0, 0], [0.025, 0, 0], [0, 0.025, 0]])
    )
    charuco = parse_target("charuco:5x7:0.04:0.03")
    assert charuco.dictionary == "DICT_6X6_250" and charuco.ids.size == 4 * 6
    assert parse_target("charuco:5x7:0.04:0.03:dict_4x4_50").dictionary == "DICT_4X4_50"


@pytest.mark.parametrize(
    ("spec", "says"),
    [
        ("april:6x6:0.088:0.3", "unknown target kind"),
        ("aprilgrid:6x6:0.088", "ROWSxCOLS:TAG_M:SPACING"),
        ("aprilgrid:6by6:0.088:0.3", "is not ROWSxCOLS"),
        ("aprilgrid:6x6:-1:0.3", "not a positive length"),
        ("aprilgrid:6x6:0.088:x", "spacing"),
        ("aprilgrid:30x30:0.088:0.3", "587"),
        ("checkerboard:1x6:0.02", "2 to 1000"),
        ("checkerboard:9x6:nan", "not a positive length"),
        ("charuco:5x7:0.04:0.05", "smaller than the square"),
        ("charuco:5x7:0.04:0.03:DICT_NOPE", "not an OpenCV ArUco dictionary"),
        ("", "unknown target kind"),
    ],
)
def test_bad_specs_are_one_line_naming_the_forms(spec: str, says: str) -> None:
    with pytest.raises(InputError) as caught:
        parse_target(spec)
    message = str(caught.value)
    assert "\n" not in message and says in message and repr(spec) in message
    assert "checkerboard:COLSxROWS:SQUARE_M" in message and "aprilgrid:ROWSxCOLS" in message


# -- detection on rendered images -------------------------------------------------------------


@pytest.mark.parametrize("tilt", [(0.0, 0.0), (25.0, -20.0)])
def test_checkerboard_detection_on_a_rendered_view(tilt: tuple[float, float]) -> None:
    square_px = 40
    board, origin = checkerboard_board(8, 5, square_px, 20)
    target = parse_target(f"checkerboard:8x5:{1 / square_px}")
    A = np.array([[1 / square_px**2, 0, -origin / square_px**2],
                  [0, 1 / square_px**2, -origin / square_px**2], [0, 0, 1]])  # fmt: skip
    R = rotation(*tilt)
    t = np.array([-0.09, -0.06, 0.45])
    image = render(board, A, K_TRUE, R, t, SIZE)
    points, ids = target.detect(image)
    truth = expected_pixels(target, K_TRUE, R, t)
    assert ids.size == 40
    # a chessboard's order may come out rotated by 180°: ids then run backwards
    error = min(np.abs(points - truth[ids]).max(), np.abs(points - truth[::-1][ids]).max())
    assert error < 0.3, error  # SB + cornerSubPix: ~0.1 px RMS here


def test_a_blurred_board_the_sb_detector_misses_is_found_by_the_classic_one() -> None:
    square_px = 40
    board, origin = checkerboard_board(8, 5, square_px, 20)
    target = parse_target(f"checkerboard:8x5:{1 / square_px}")
    A = np.array([[1 / square_px**2, 0, -origin / square_px**2],
                  [0, 1 / square_px**2, -origin / square_px**2], [0, 0, 1]])  # fmt: skip
    t = np.array([-0.09, -0.06, 0.45])
    H = K_TRUE @ np.column_stack([np.eye(3)[:, :2], t]) @ A
    sharp = cv2.warpPerspective(board, H, SIZE, flags=cv2.INTER_LINEAR, borderValue=255)
    image = cv2.GaussianBlur(sharp, (0, 0), 2.0)
    flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
    assert not cv2.findChessboardCornersSB(image, (8, 5), flags=flags)[0]
    points, ids = target.detect(image)
    truth = expected_pixels(target, K_TRUE, np.eye(3), t)
    assert ids.size == 40
    error = min(np.abs(points - truth[ids]).max(), np.abs(points - truth[::-1][ids]).max())
    assert error < 0.3, error


@pytest.mark.parametrize("border_bits", [2, 1])
def test_aprilgrid_detection_ids_and_corners(border_bits: int) -> None:
    target = parse_target("aprilgrid:4x5:0.05:0.2")
    board, A = aprilgrid_board(target, 1200, 40, border_bits)
    R = rotation(20.0, 15.0, 10.0) @ FACING  # the printed side faces the camera
    t = np.array([-0.14, 0.11, 0.5])
    image = render(board, A, K_TRUE, R, t, SIZE)
    points, ids = target.detect(image)
    assert ids.size >= 72  # 18 of the 20 tags at least
    tags, corners = np.divmod(ids, 4)  # ids = 4 · tag + corner, all four corners of each tag
    assert np.array_equal(np.bincount(tags)[np.unique(tags)], np.full(np.unique(tags).size, 4))
    assert tags.max() < 20 and set(corners.tolist()) == {0, 1, 2, 3}
    truth = expected_pixels(target, K_TRUE, R, t)
    error = np.abs(points - truth[ids]).max()
    assert error < 0.15, error  # edge-line corners: ~0.03 px RMS, OpenCV's alone ~0.3 px
    # and the object points are the CSV's convention: tag 0 corner 1 along +x from corner 0
    assert np.allclose(target.points_of(ids[:2]), np.array([[0, 0, 0], [0.05, 0, 0]]))


def test_a_blank_image_has_no_corners() -> None:
    for spec in ("checkerboard:8x5:0.02", "aprilgrid:4x5:0.05:0.2", "charuco:5x7:0.04:0.03"):
        points, ids = parse_target(spec).detect(np.full((120, 160), 200, np.uint8))
        assert points.shape == (0, 2) and ids.size == 0


def test_charuco_detection_on_its_own_board_image() -> None:
    target = parse_target("charuco:5x7:0.04:0.03")
    board = target._charuco_board().generateImage((540, 740), marginSize=20)
    points, ids = target.detect(board)
    assert ids.size == 24
    # board image: 100 px per square, 20 px margin → corner at (20 + 100 (c + 1) − 0.5, …)
    truth = target.points_of(ids)[:, :2] / 0.04 * 100 + 20 - 0.5
    assert np.abs(points - truth).max() < 0.5


# -- calibration on synthetic detections ------------------------------------------------------


def synthetic_views(
    camera: Camera, target: TargetSpec, n: int, *, noise_px: float, seed: int
) -> list[View]:
    """Views of the target from random poses that keep it in the image, with pixel noise."""
    rng = np.random.default_rng(seed)
    W, H = camera.image_size or SIZE
    centre = target.object_points.mean(axis=0)
    views: list[View] = []
    while len(views) < n:
        tilt = rng.uniform(-40, 40, 2)
        R = rotation(tilt[0], tilt[1], rng.uniform(-30, 30))
        depth = rng.uniform(0.45, 1.1)
        offset = np.array([*rng.uniform(-0.25, 0.25, 2) * depth, depth])
        t = offset - R @ centre
        pixels, in_front = camera.project(target.object_points @ R.T + t)
        inside = in_front & np.all((pixels > 2) & (pixels < [W - 3, H - 3]), axis=1)
        if inside.sum() < 0.8 * inside.size:
            continue
        noisy = pixels[inside] + rng.normal(0, noise_px, (int(inside.sum()), 2))
        ids = target.ids[inside]
        views.append(View(10**9 * len(views), noisy, target.object_points[inside], ids))
    return views


def test_fisheye_calibration_recovers_a_known_fisheye_camera() -> None:
    K = np.array([[285.0, 0.0, 322.0], [0.0, 284.0, 236.0], [0.0, 0.0, 1.0]])
    truth = Camera(K, [-0.012, 0.05, -0.08, 0.044], "fisheye", SIZE)
    views = synthetic_views(
        truth, parse_target("aprilgrid:6x6:0.088:0.3"), 30, noise_px=0.2, seed=3
    )
    result = calibrate_intrinsics(views, image_size=SIZE, lens_model="fisheye")
    got = result.camera.camera_matrix
    assert result.camera.lens_model == "fisheye"
    assert abs(got[0, 0] / K[0, 0] - 1) < 0.003 and abs(got[1, 1] / K[1, 1] - 1) < 0.003
    assert np.abs(got[:2, 2] - K[:2, 2]).max() < 1.0
    assert 0.2 < result.rms_px < 0.32  # the noise: 0.2 px per axis, 0.28 px per corner
    assert all(0 < result.sigma[k] < 1.0 for k in ("fx", "fy", "cx", "cy"))
    assert all(0 < result.sigma_jacobian[k] < 1.0 for k in ("fx", "fy", "cx", "cy"))
    assert len(result.per_view) == 30 and result.corners_used == sum(v.ids.size for v in views)


def test_radtan_calibration_and_its_sigma_agree_with_opencv() -> None:
    truth = Camera(K_TRUE, [-0.28, 0.07, 0.0005, -0.0003], "radtan", SIZE)
    views = synthetic_views(
        truth, parse_target("aprilgrid:6x6:0.088:0.3"), 20, noise_px=0.2, seed=4
    )
    result = calibrate_intrinsics(views, image_size=SIZE, lens_model="radtan", line_delay_s=3e-5)
    got = result.camera
    assert np.abs(got.camera_matrix - K_TRUE).max() < 2.0
    assert np.abs(got.distortion - truth.distortion).max() < 0.02
    assert got.line_delay_s == 3e-5 and result.sigma_method.startswith("bootstrap over the 20")
    # the Jacobian estimate (used for fisheye) is OpenCV's for the same solution
    solution = solve_views(views, SIZE, "radtan", 0.0)
    shares = view_shares(solution.camera, views, solution.rvecs, solution.tvecs)
    assert solution.sigma is not None
    assert np.allclose(jacobian_sigma(shares), solution.sigma, rtol=1e-3)
    # under independent corner noise the views' bootstrap agrees with it (within its own spread)
    ratio = bootstrap_sigma(shares) / solution.sigma
    assert np.all((ratio > 0.6) & (ratio < 1.5)), ratio


def test_an_outlier_view_is_dropped() -> None:
    truth = Camera(K_TRUE, [-0.28, 0.07, 0.0, 0.0], "radtan", SIZE)
    views = synthetic_views(
        truth, parse_target("aprilgrid:6x6:0.088:0.3"), 16, noise_px=0.2, seed=5
    )
    bad = views[7]
    views[7] = View(bad.t_ns, bad.image_points[::-1].copy(), bad.object_points, bad.ids)
    result = calibrate_intrinsics(views, image_size=SIZE)
    assert [e.t_ns for e in result.dropped] == [bad.t_ns]
    assert len(result.per_view) == 15 and result.rms_px < 0.35


def test_too_few_views_are_refused_with_the_figures() -> None:
    truth = Camera(K_TRUE, [-0.28, 0.07, 0.0, 0.0], "radtan", SIZE)
    views = synthetic_views(truth, parse_target("aprilgrid:6x6:0.088:0.3"), 9, noise_px=0.2, seed=6)
    tiny = View(1, views[0].image_points[:5], views[0].object_points[:5], views[0].ids[:5])
    with pytest.raises(InputError, match=r"only 9 of 10 views show 8 or more .* at least 10"):
        calibrate_intrinsics([*views, tiny], image_size=SIZE)


def test_frontal_views_from_one_place_are_refused_as_degenerate() -> None:
    truth = Camera.pinhole(K_TRUE, SIZE)
    target = parse_target("aprilgrid:6x6:0.088:0.3")
    rng = np.random.default_rng(7)
    views = []
    for i in range(12):  # the same frontal pose, a pixel of jitter: focal and depth trade off
        t = np.array([-0.28, -0.26, 0.9]) + rng.normal(0, 0.002, 3)
        pixels = truth.project(target.object_points + t)[0] + rng.normal(0, 0.3, (144, 2))
        views.append(View(i, pixels, target.object_points, target.ids))
    with pytest.raises(InputError, match="degenerate calibration: the target's normal turns"):
        calibrate_intrinsics(views, image_size=SIZE, lens_model="pinhole")


def test_view_selection_spreads_and_caps() -> None:
    truth = Camera(K_TRUE, [-0.28, 0.07, 0.0, 0.0], "radtan", SIZE)
    views = synthetic_views(
        truth, parse_target("aprilgrid:6x6:0.088:0.3"), 40, noise_px=0.2, seed=8
    )
    many = views + [View(v.t_ns + 1, v.image_points, v.object_points, v.ids) for v in views]
    chosen = select_views(many, image_size=SIZE, max_views=20)
    assert len(chosen) == 20 and [v.t_ns for v in chosen] == sorted(v.t_ns for v in chosen)
    # a duplicate adds nothing new: no pose is picked twice
    assert len({v.t_ns // 2 * 2 for v in chosen}) == 20
    width, height = infer_image_size(views)
    assert width <= SIZE[0] and height <= SIZE[1]


def test_euroc_detections_calibrate_to_the_published_intrinsics() -> None:
    result = calibrate_intrinsics(read_detections_csv(CSV).views, image_size=(752, 480))
    K = result.camera.camera_matrix
    assert abs(K[0, 0] / 458.654 - 1) < 0.01 and abs(K[1, 1] / 457.296 - 1) < 0.01
    assert abs(K[0, 2] - 367.215) < 8 and abs(K[1, 2] - 248.375) < 8
    assert result.rms_px < 1.0 and len(result.per_view) <= 60
