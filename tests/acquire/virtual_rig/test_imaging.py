"""Tests of the virtual rig's planar scenes and camera (exact homography imaging)."""

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray

from lbds.acquire.virtual_rig import imaging, scenes

F_PX = 1720.43
IMAGE_SIZE = (1280, 960)
K = np.array([[F_PX, 0.0, 639.5], [0.0, F_PX, 479.5], [0.0, 0.0, 1.0]])
RAIL_Z_M = 0.172
ROBOT_AT_REST = np.diag([1.0, -1.0, -1.0])


def _rotation(axis: str, angle: float) -> NDArray[np.float64]:
    c, s = np.cos(angle), np.sin(angle)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def _translation_poses(
    distance_m: float, n: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """n sub-poses of the rail camera (R_wc = I) translating along x by distance_m in total."""
    poses_p = np.zeros((n, 3))
    poses_p[:, 0] = np.linspace(0.0, distance_m, n)
    return np.repeat(np.eye(3)[None], n, axis=0), poses_p


@pytest.fixture(scope="module")
def rail_board() -> scenes.PlanarScene:
    """The rail's checkerboard glass plate: 8 mm squares, 9 x 5 inner corners, 0.05 mm texels."""
    return scenes.make_scene(
        "checkerboard",
        **scenes.rail_plate_placement(RAIL_Z_M),
        width_m=0.10,
        height_m=0.07,
        texel_m=5e-5,
        square_m=0.008,
    )


def test_translation_moves_corners_by_f_d_over_z(rail_board: scenes.PlanarScene) -> None:
    d = 0.002
    expected_px = F_PX * d / RAIL_Z_M
    xy0, visible0 = imaging.project_corners(rail_board, K, IMAGE_SIZE, np.eye(3), np.zeros(3))
    xy1, visible1 = imaging.project_corners(rail_board, K, IMAGE_SIZE, np.eye(3), [d, 0.0, 0.0])
    assert visible0.all() and visible1.all() and len(xy0) == 45
    np.testing.assert_allclose(xy1 - xy0, np.tile([-expected_px, 0.0], (45, 1)), atol=1e-6)

    poses_R, poses_p = _translation_poses(d, 11)
    trajectories = imaging.pixel_trajectories(
        rail_board, K, poses_R, poses_p, xy0, reference_index=0
    )
    assert trajectories.shape == (11, 45, 2)
    np.testing.assert_allclose(trajectories[0], xy0, atol=1e-6)
    np.testing.assert_allclose(trajectories[-1], xy1, atol=1e-6)
    np.testing.assert_allclose(imaging.blur_extent_px(trajectories), expected_px, atol=1e-6)
    max_step = imaging.max_displacement_px(K, IMAGE_SIZE, rail_board, poses_R, poses_p)
    assert max_step == pytest.approx(expected_px / 10, abs=1e-6)


def test_homography_of_every_level_is_exact(rail_board: scenes.PlanarScene) -> None:
    R = _rotation("y", 0.1) @ _rotation("x", -0.05)
    p = np.array([0.01, -0.004, 0.02])
    texel = np.array([123.0, 45.0])
    for level in range(3):
        H = imaging.homography(K, R, p, rail_board, level=level)
        world = rail_board.origin_w + rail_board.texel_m * 2**level * (
            texel[0] * rail_board.axis_u_w + texel[1] * rail_board.axis_v_w
        )
        camera = R.T @ (world - p)
        image_h = H @ [texel[0], texel[1], 1.0]
        assert image_h[2] == pytest.approx(camera[2], rel=1e-12)  # third row is the depth
        np.testing.assert_allclose(image_h[:2] / image_h[2], (K @ camera)[:2] / camera[2])


def test_sharp_checkerboard_corners_match_projection(rail_board: scenes.PlanarScene) -> None:
    R = _rotation("z", 0.05) @ _rotation("y", 0.04) @ _rotation("x", -0.03)
    p = np.array([0.0013, -0.0007, 0.0])
    irradiance = imaging.render_exposure(rail_board, K, IMAGE_SIZE, R[None], p[None])
    image = np.clip(np.rint(irradiance * 255), 0, 255).astype(np.uint8)
    truth, visible = imaging.project_corners(rail_board, K, IMAGE_SIZE, R, p)
    assert visible.all()

    found, detected = cv2.findChessboardCornersSB(image, (9, 5), flags=cv2.CALIB_CB_ACCURACY)
    assert found
    detected = detected.reshape(-1, 2).astype(np.float64)
    nearest = np.linalg.norm(detected[:, None] - truth[None], axis=-1).min(axis=1)
    assert len(detected) == len(truth) == 45
    assert nearest.max() < 0.2

    start = np.rint(truth).astype(np.float32).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-4)
    refined = cv2.cornerSubPix(image, start, (7, 7), (-1, -1), criteria).reshape(-1, 2)
    assert np.linalg.norm(refined - truth, axis=1).max() < 0.2


def test_straight_motion_is_a_box_blur(rail_board: scenes.PlanarScene) -> None:
    blur_px, n_sub = 50.0, 51
    d = blur_px * RAIL_Z_M / F_PX
    poses_R, poses_p = _translation_poses(d, n_sub)
    blurred = imaging.render_exposure(rail_board, K, IMAGE_SIZE, poses_R, poses_p)
    middle = n_sub // 2
    sharp = imaging.render_exposure(rail_board, K, IMAGE_SIZE, poses_R[middle], poses_p[middle])
    boxed = cv2.blur(sharp, (n_sub, 1), borderType=cv2.BORDER_CONSTANT)
    interior = np.s_[:, 2 * n_sub : -2 * n_sub]
    contrast = scenes.PAPER_WHITE - scenes.PAPER_BLACK
    assert np.abs(blurred - boxed)[interior].max() < 0.01 * contrast
    assert np.abs(blurred - sharp)[interior].max() > 0.5 * contrast  # it did blur

    # A vertical edge through the middle row of squares: a linear ramp of the blur length plus
    # the one-pixel aperture, so its 10-90 % width is 0.8 * (50 + 1) px.
    centre_xy, _ = imaging.project_corners(rail_board, K, IMAGE_SIZE, np.eye(3), poses_p[middle])
    row = round(centre_xy[22, 1] + 0.5 * 0.008 * F_PX / RAIL_Z_M)
    x_edge = round(centre_xy[22, 0])
    profile = blurred[row, x_edge - 40 : x_edge + 41].astype(np.float64)
    low, high = profile.min(), profile.max()
    level = (profile - low) / (high - low)
    if level[0] > level[-1]:
        level = level[::-1]
    x = np.arange(len(level))
    width_10_90 = np.interp(0.9, level, x) - np.interp(0.1, level, x)
    assert width_10_90 == pytest.approx(0.8 * (blur_px + 1.0), abs=1.0)


def test_roll_blur_grows_with_radius(rail_board: scenes.PlanarScene) -> None:
    angle = np.deg2rad(2.0)
    n_sub = 21
    poses_R = np.stack([_rotation("z", a) for a in np.linspace(0.0, angle, n_sub)])
    poses_p = np.zeros((n_sub, 3))
    radii = np.array([0.0, 100.0, 300.0, 600.0])
    pixels = np.column_stack([K[0, 2] + radii, np.full(4, K[1, 2])])
    trajectories = imaging.pixel_trajectories(
        rail_board, K, poses_R, poses_p, pixels, reference_index=0
    )
    extent = imaging.blur_extent_px(trajectories)
    assert extent[0] < 1e-9
    np.testing.assert_allclose(extent, 2 * radii * np.sin(angle / 2), atol=1e-6)
    assert np.all(np.diff(extent) > 0)


@pytest.mark.parametrize(
    ("irradiance", "read_noise_e", "gain"), [(0.1, 8.0, 8.0), (0.001, 1.0, 100.0)]
)
def test_sensor_readout_flat_field_statistics(
    irradiance: float, read_noise_e: float, gain: float
) -> None:
    full_well = 10000.0
    flat = np.full((960, 1280), irradiance, dtype=np.float32)
    frame = imaging.sensor_readout(
        flat, np.random.default_rng(1), full_well_e=full_well, read_noise_e=read_noise_e, gain=gain
    )
    assert frame.dtype == np.uint8 and frame.shape == flat.shape
    dn_per_e = gain * 255 / full_well
    mean_e = irradiance * full_well
    expected_mean = dn_per_e * mean_e
    expected_var = dn_per_e**2 * (mean_e + read_noise_e**2) + 1 / 12  # + quantisation
    values = frame.astype(np.float64)
    assert values.mean() == pytest.approx(expected_mean, rel=0.02)
    assert values.var() == pytest.approx(expected_var, rel=0.04)

    again = imaging.sensor_readout(
        flat, np.random.default_rng(1), full_well_e=full_well, read_noise_e=read_noise_e, gain=gain
    )
    other = imaging.sensor_readout(
        flat, np.random.default_rng(2), full_well_e=full_well, read_noise_e=read_noise_e, gain=gain
    )
    assert np.array_equal(frame, again)
    assert not np.array_equal(frame, other)


def test_sensor_readout_saturates_and_clips() -> None:
    irradiance = np.array([[0.0, 2.0]], dtype=np.float32)
    frame = imaging.sensor_readout(irradiance, np.random.default_rng(0), read_noise_e=0.0)
    assert frame.tolist() == [[0, 255]]


@pytest.mark.parametrize("name", scenes.SCENE_NAMES)
def test_every_scene_renders_at_rail_and_wall(name: str) -> None:
    rail = scenes.make_scene(
        name, **scenes.rail_plate_placement(RAIL_Z_M), width_m=0.15, texel_m=1e-4, seed=1
    )
    wall = scenes.make_scene(
        name, **scenes.robot_wall_placement(3.0), width_m=4.0, texel_m=2e-3, seed=1
    )
    for scene, R in ((rail, np.eye(3)), (wall, ROBOT_AT_REST)):
        assert scene.texture.dtype == np.float32
        assert scene.texture.min() >= 0.0 and scene.texture.max() <= 1.0
        assert scene.texture.std() > 0.02
        image = imaging.render_exposure(scene, K, IMAGE_SIZE, R[None], np.zeros((1, 3)))
        assert image.dtype == np.float32 and image.shape == (960, 1280)
        assert image.std() > 0.02
        assert image.max() <= scene.texture.max() + 1e-5
        # The plane is wider than the view, so it covers every pixel (prisms sit on black).
        if name != "prismatic":
            assert np.percentile(image, 1) > 0.0
        if len(scene.corners_uv):
            _, visible = imaging.project_corners(scene, K, IMAGE_SIZE, R, np.zeros(3))
            assert visible.any()


@pytest.mark.parametrize(
    ("placement", "rotation"),
    [
        (scenes.rail_plate_placement(RAIL_Z_M), np.eye(3)),
        (scenes.robot_wall_placement(2.0), ROBOT_AT_REST),
    ],
)
def test_texture_appears_upright(
    placement: scenes.Placement, rotation: NDArray[np.float64]
) -> None:
    R = rotation
    scene = scenes.make_scene("checkerboard", **placement, width_m=0.1, texel_m=2e-4, square_m=0.01)
    xy, visible = imaging.project_corners(scene, K, IMAGE_SIZE, R, np.zeros(3))
    assert visible.all()
    first, last = np.argmin(scene.corners_uv.sum(axis=1)), np.argmax(scene.corners_uv.sum(axis=1))
    assert xy[first, 0] < xy[last, 0] and xy[first, 1] < xy[last, 1]
    # The board's centre is on the optical axis.
    np.testing.assert_allclose(xy.mean(axis=0), K[:2, 2], atol=1e-6)
    # The top-left square is black: the image just up-left of the first inner corner is dark.
    image = imaging.render_exposure(scene, K, IMAGE_SIZE, R[None], np.zeros((1, 3)))
    x, y = np.rint(xy[first] - 3).astype(int)
    assert image[y, x] < 0.2


def test_tiled_wall_far_away_fills_the_view_without_aliasing() -> None:
    scene = scenes.make_scene(
        "checkerboard",
        **scenes.robot_wall_placement(9.0),
        width_m=2.0,
        texel_m=1e-3,
        square_m=0.05,
        tile=True,
    )
    assert scene.size_m[0] < 9.0 * IMAGE_SIZE[0] / F_PX  # narrower than the view: it must wrap
    R = ROBOT_AT_REST @ _rotation("z", 0.1)
    assert imaging.pyramid_level(scene, K, IMAGE_SIZE, R, np.zeros(3)) == 2
    image = imaging.render_exposure(scene, K, IMAGE_SIZE, R[None], np.zeros((1, 3)))
    assert image.min() >= scenes.PAPER_BLACK - 1e-4
    assert image.max() <= scenes.PAPER_WHITE + 1e-4
    assert image.mean() == pytest.approx(scene.texture.mean(), rel=0.02)
    # The unrolled window renders what OpenCV's (slow) BORDER_WRAP does.
    wrapped = cv2.warpPerspective(
        scene.pyramid[2],
        np.linalg.inv(imaging.homography(K, R, np.zeros(3), scene, level=2)),
        IMAGE_SIZE,
        flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
        borderMode=cv2.BORDER_WRAP,
    )
    assert np.abs(image - wrapped).max() < 1e-3
    assert np.abs(image - wrapped).mean() < 1e-5


def test_rays_missing_the_plane_are_black() -> None:
    wall = scenes.make_scene(
        "pebble", **scenes.rail_plate_placement(RAIL_Z_M), width_m=0.05, texel_m=1e-4, tile=True
    )
    # Yawed by 80 degrees, rays with (x - cx) / f > cot(80 deg) run parallel to or away from the
    # endless plane: its horizon is the column cx + f cot(80 deg) ~ 943.
    tilted = _rotation("y", np.deg2rad(80.0))
    image = imaging.render_exposure(wall, K, IMAGE_SIZE, tilted[None], np.zeros((1, 3)))
    horizon = K[0, 2] + F_PX / np.tan(np.deg2rad(80.0))
    assert not image[:, int(horizon) + 1 :].any()
    assert np.all(image[:, : int(horizon) - 50].mean(axis=0) > 0.01)
    away = _rotation("y", np.pi)
    image = imaging.render_exposure(wall, K, IMAGE_SIZE, away[None], np.zeros((1, 3)))
    assert not image.any()
