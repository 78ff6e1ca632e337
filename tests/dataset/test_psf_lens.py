"""PSFs and ground-truth corners through the camera model: lens distortion and rolling shutter."""

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lbds.dataset import psf
from lbds.dataset.corners import projected_corners
from lbds.dataset.exposure_motion import (
    GyroTrack,
    grid_row_delays,
    rail_exposure_motion,
    robot_exposure_motion,
)
from lbds.schemas.camera import Camera

IMAGE_SIZE = (1280, 960)
K = np.array([[600.0, 0.0, 639.5], [0.0, 600.0, 479.5], [0.0, 0.0, 1.0]])
FISHEYE_K = np.array([0.02, -0.01, 0.003, -0.0005])
RADTAN_D = np.array([-0.28, 0.09, 0.0012, -0.0007, -0.012])
GRID = (5, 7)
LINE_DELAY_S = 30e-6


def _ncc(a: NDArray[np.floating], b: NDArray[np.floating]) -> float:
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def _centroid(kernel: NDArray[np.floating]) -> NDArray[np.float64]:
    k = kernel.shape[0]
    rows, cols = np.mgrid[0:k, 0:k] - k // 2
    return np.array([(kernel * cols).sum(), (kernel * rows).sum()])


def _rotations(t: NDArray[np.float64]) -> NDArray[np.float64]:
    """A curved rotation: yaw and pitch rates changing over the exposure, a little roll."""
    vectors = np.column_stack([0.3 * t + 4.0 * t**2, 0.9 * t - 3.0 * t**2, 0.2 * t])
    return Rotation.from_rotvec(vectors).as_matrix()


def _fisheye_reference(
    centers: NDArray[np.float64],
    rotations: NDArray[np.float64],
    translations: NDArray[np.float64] | None = None,
    depth_m: float = 1.0,
) -> NDArray[np.float64]:
    """(S, P, 2) the brute-force trajectories: OpenCV's fisheye model end to end."""
    pixels = centers.reshape(-1, 1, 2)
    normalised = cv2.fisheye.undistortPoints(pixels, K, FISHEYE_K).reshape(-1, 2)
    points_c0 = np.column_stack([normalised, np.ones(len(normalised))]) * depth_m
    out = []
    for s, R in enumerate(rotations):
        shift = np.zeros(3) if translations is None else translations[s]
        points_s = (points_c0 - shift) @ R  # R_sᵀ (X − t_s), as row vectors
        projected, _ = cv2.fisheye.projectPoints(
            points_s.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), K, FISHEYE_K
        )
        out.append(projected.reshape(-1, 2))
    return np.stack(out)


@pytest.mark.parametrize("translate", [False, True])
def test_fisheye_psf_grid_matches_opencv_brute_force(translate: bool) -> None:
    camera = Camera(K, FISHEYE_K, "fisheye", IMAGE_SIZE)
    t = np.linspace(-0.015, 0.015, 65)
    rotations = _rotations(t)
    translations = np.column_stack([0.4 * t, -0.2 * t, 0.5 * t]) if translate else None
    kernels, centers = psf.psf_grid(
        camera, IMAGE_SIZE, rotations, grid=GRID, translations_c0=translations,
        depth_m=1.0 if translate else None,
    )  # fmt: skip
    size = kernels.shape[-1]
    # the reference: 4× denser sub-instants, each through cv2.fisheye, rasterised as the kernels
    t_dense = np.linspace(-0.015, 0.015, 257)
    dense_t = np.column_stack([0.4 * t_dense, -0.2 * t_dense, 0.5 * t_dense]) if translate else None
    reference = _fisheye_reference(centers, _rotations(t_dense), dense_t)
    offsets = reference - centers.reshape(1, -1, 2)
    truth = psf.rasterise_many(offsets, size=size).reshape(*GRID, size, size)
    nccs, shifts = [], []
    for got, want in zip(
        kernels.reshape(-1, size, size), truth.reshape(-1, size, size), strict=True
    ):
        nccs.append(_ncc(got, want))
        shifts.append(np.linalg.norm(_centroid(got) - _centroid(want)))
    assert min(nccs) >= 0.99
    assert max(shifts) <= 0.1
    extents = np.asarray(psf.blur_extent_px(offsets))
    assert extents.min() > 10.0  # a real blur everywhere, not a delta


def test_pinhole_camera_gives_the_k_matrix_kernels_bit_for_bit() -> None:
    rotations = _rotations(np.linspace(-0.015, 0.015, 65))
    translations = np.column_stack([np.linspace(-0.01, 0.01, 65), np.zeros(65), np.zeros(65)])
    depth = np.linspace(1.0, 2.0, 35)
    old, _ = psf.psf_grid(K, IMAGE_SIZE, rotations, grid=GRID, translations_c0=translations,
                          depth_m=depth)  # fmt: skip
    new, _ = psf.psf_grid(Camera.pinhole(K), IMAGE_SIZE, rotations, grid=GRID,
                          translations_c0=translations, depth_m=depth)  # fmt: skip
    radtan_zero = Camera(K, np.zeros(5), "radtan")
    again, _ = psf.psf_grid(radtan_zero, IMAGE_SIZE, rotations, grid=GRID,
                            translations_c0=translations, depth_m=depth)  # fmt: skip
    assert np.array_equal(old, new) and np.array_equal(old, again)


def test_fisheye_blur_shrinks_towards_the_border_where_a_pinhole_stretches() -> None:
    """Yaw at a constant rate: a pinhole's image speed grows as 1/cos²θ off axis, an
    equidistant lens's stays f (and shrinks vertically as sinθ/θ)."""
    rotations = Rotation.from_rotvec(np.outer(np.linspace(-0.02, 0.02, 65), [0, 1, 0])).as_matrix()
    pinhole = Camera.pinhole(K)
    fisheye = Camera(K, np.zeros(4), "fisheye")
    centers = psf.tile_centers(IMAGE_SIZE, GRID)
    extent = {}
    for name, camera in (("pinhole", pinhole), ("fisheye", fisheye)):
        paths = psf.tile_paths(camera, centers, rotations)
        extent[name] = np.asarray(psf.blur_extent_px(paths)).reshape(GRID)
    centre = (GRID[0] // 2, GRID[1] // 2)
    assert extent["fisheye"][centre] == pytest.approx(extent["pinhole"][centre], rel=0.01)
    corner_ratio = extent["fisheye"][0, 0] / extent["pinhole"][0, 0]
    assert corner_ratio < 0.6  # measured 0.45 for this 600 px lens (21 px against 46 px)
    # and within the fisheye image the corner blurs less than the centre
    assert extent["fisheye"][0, 0] < extent["fisheye"][centre]
    k_pin, _ = psf.psf_grid(pinhole, IMAGE_SIZE, rotations, grid=GRID, size=61)
    k_fish, _ = psf.psf_grid(fisheye, IMAGE_SIZE, rotations, grid=GRID, size=61)
    assert _ncc(k_pin[0, 0], k_fish[0, 0]) < 0.9
    assert _ncc(k_pin[centre], k_fish[centre]) > 0.99


# --- rolling shutter -----------------------------------------------------------------------------


def _rate_step_gyro() -> GyroTrack:
    """Yaw at 0.3 rad/s, stepping to 1.5 rad/s at t = 0.005 s (mid-exposure of row 0)."""
    t = np.arange(-0.2, 0.3, 1 / 2000) + 2.5e-4  # the step half-way between two samples
    rate = np.where(t < 0.005, 0.3, 1.5)
    return GyroTrack.from_rates(t, np.column_stack([np.zeros_like(t), rate, np.zeros_like(t)]))


@pytest.mark.parametrize("lens", ["pinhole", "fisheye"])
def test_rolling_shutter_row_kernel_is_the_global_shutter_kernel_of_its_shifted_window(
    lens: str,
) -> None:
    distortion = np.zeros(0) if lens == "pinhole" else FISHEYE_K
    rolling = Camera(K, distortion, lens, IMAGE_SIZE, line_delay_s=LINE_DELAY_S)
    global_ = Camera(K, distortion, lens, IMAGE_SIZE)
    gyro = _rate_step_gyro()
    t_exposure = np.array([0.0, 0.01])
    centers = psf.tile_centers(IMAGE_SIZE, GRID)
    delays = grid_row_delays(rolling, centers)
    assert delays is not None and grid_row_delays(global_, centers) is None
    np.testing.assert_allclose(delays, centers[:, 0, 1] * LINE_DELAY_S)
    motion = robot_exposure_motion(
        t_exposure, gyro=gyro, mocap=None, R_camera_body=np.eye(3), row_delays_s=delays
    )
    assert len(motion.rows) == GRID[0]
    rotations, _ = motion.stacked()
    kernels, _ = psf.psf_grid(rolling, IMAGE_SIZE, rotations, grid=GRID, size=61)
    for row in (0, GRID[0] - 1):
        shifted = robot_exposure_motion(
            t_exposure + delays[row], gyro=gyro, mocap=None, R_camera_body=np.eye(3)
        )
        want, _ = psf.psf_grid(global_, IMAGE_SIZE, shifted.rotations_c0, grid=GRID, size=61)
        np.testing.assert_allclose(kernels[row], want[row], atol=1e-6)
    # the step falls inside the top grid row's window; the bottom row's (26 ms later) is all fast
    paths = psf.tile_paths(rolling, centers, rotations)
    extent = np.asarray(psf.blur_extent_px(paths)).reshape(GRID)
    top, bottom = _yaw_angle(t_exposure + delays[0]), _yaw_angle(t_exposure + delays[-1])
    assert bottom / top > 1.15
    assert extent[-1, 3] / extent[0, 3] == pytest.approx(bottom / top, rel=0.02)
    # a global shutter exposes every row over row 0's window
    flat = psf.tile_paths(global_, centers, motion.rotations_c0)
    flat_extent = np.asarray(psf.blur_extent_px(flat)).reshape(GRID)
    assert flat_extent[-1, 3] / extent[-1, 3] == pytest.approx(
        _yaw_angle(t_exposure) / bottom, rel=0.02
    )


def _yaw_angle(window: NDArray[np.float64]) -> float:
    """The yaw angle swept over a window by :func:`_rate_step_gyro`'s rates."""
    start, end = window
    slow = max(0.0, min(end, 0.005) - start)
    return 0.3 * slow + 1.5 * (end - start - slow)


def test_rolling_shutter_rail_rows_travel_over_their_own_windows() -> None:
    rail_t = np.linspace(-1.0, 1.0, 2001)
    position = np.clip(rail_t, 0.0, None) * 0.05  # at rest until 0, then 5 cm/s
    motion = rail_exposure_motion(
        [-0.005, 0.005], rail_t=rail_t, position_m=position, reference_position_m=0.0,
        direction_camera=[1.0, 0.0, 0.0], row_delays_s=[0.0, 0.02],
    )  # fmt: skip
    assert motion.rows[0].translations_c0 is not None
    assert motion.rows[1].translations_c0 is not None
    np.testing.assert_allclose(motion.rows[0].translations_c0, motion.translations_c0)
    # row 1 starts 15 ms after the cart set off: 0.75 … 1.25 mm of travel
    np.testing.assert_allclose(motion.rows[1].translations_c0[[0, -1], 0], [7.5e-4, 1.25e-3])


# --- ground-truth corners ------------------------------------------------------------------------


def _target() -> dict[str, object]:
    u, v = np.meshgrid(np.arange(-1.2, 1.21, 0.05), np.arange(-0.9, 0.91, 0.05))
    return {
        "origin_w": [0.0, 0.0, 0.0],
        "axis_u_w": [1.0, 0.0, 0.0],
        "axis_v_w": [0.0, 1.0, 0.0],
        "corners_uv": np.column_stack([u.ravel(), v.ravel()]).tolist(),  # row-major: v, then u
        "period_m": None,
    }


def _pose() -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    R_wc = Rotation.from_euler("xyz", [0.04, -0.08, 0.02]).as_matrix()  # looking along +z
    return R_wc, np.array([0.03, -0.02, -0.9])


def test_corners_through_a_radtan_lens_match_cv2_project_points() -> None:
    camera = Camera(K, RADTAN_D, "radtan", IMAGE_SIZE)
    R_wc, p_wc = _pose()
    target = _target()
    got = projected_corners(camera, R_wc, p_wc, target, IMAGE_SIZE, border_px=8)
    uv = np.asarray(target["corners_uv"])
    points_w = np.column_stack([uv, np.zeros(len(uv))])
    rvec, _ = cv2.Rodrigues(R_wc.T)
    tvec = -R_wc.T @ p_wc
    want, _ = cv2.projectPoints(points_w, rvec, tvec, K, RADTAN_D)
    want = want.reshape(-1, 2)
    inside = (want[:, 0] >= 8) & (want[:, 0] <= IMAGE_SIZE[0] - 9)
    inside &= (want[:, 1] >= 8) & (want[:, 1] <= IMAGE_SIZE[1] - 9)
    assert len(got) == int(inside.sum()) > 200
    np.testing.assert_allclose(got, want[inside], atol=1e-9)
    pinhole = projected_corners(K, R_wc, p_wc, target, IMAGE_SIZE, border_px=8)
    assert np.abs(pinhole[:, None] - got[None]).min(axis=0).max() > 5.0  # the lens matters


def test_rolling_shutter_corners_use_the_pose_of_their_own_row() -> None:
    camera = Camera(K, FISHEYE_K, "fisheye", IMAGE_SIZE, line_delay_s=LINE_DELAY_S)
    R_wc, p_wc = _pose()
    rate = np.array([0.0, 0.5, 0.0])  # yaw, rad/s in camera axes
    speed = np.array([0.1, 0.0, 0.0])  # m/s in the world

    def pose_of_row(rows: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        t = camera.row_delay_s(rows)
        return R_wc @ Rotation.from_rotvec(np.outer(t, rate)).as_matrix(), p_wc + np.outer(t, speed)

    target = _target()
    rolling = projected_corners(camera, R_wc, p_wc, target, IMAGE_SIZE, pose_of_row=pose_of_row)
    still = projected_corners(camera, R_wc, p_wc, target, IMAGE_SIZE)
    # each corner sits where the pose of its own row projects it (the fixed point)
    uv = np.asarray(target["corners_uv"])
    points_w = np.column_stack([uv, np.zeros(len(uv))])
    for pixel in rolling[:: len(rolling) // 25]:
        R_row, p_row = pose_of_row(np.array([pixel[1]]))
        projected, _ = camera.project_world(R_row[0], p_row[0], points_w)
        assert np.linalg.norm(projected - pixel, axis=1).min() < 1e-6
    # the top rows barely move; the bottom ones (≈ 28 ms later, 0.5 rad/s) by ≈ 10 px (the
    # corners are ≈ 33 px apart, so the nearest one is the same corner)
    top = still[:, 1] < 60
    bottom = still[:, 1] > IMAGE_SIZE[1] - 60
    nearest = np.linalg.norm(rolling[:, None] - still[None], axis=-1).argmin(axis=0)
    moved = np.linalg.norm(rolling[nearest] - still, axis=1)
    assert moved[top].max() < 2.0 and moved[bottom].min() > 5.0
