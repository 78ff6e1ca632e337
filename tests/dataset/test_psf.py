"""Tests of the motion-blur PSFs from camera motion (thesis §2.3.1, §2.4)."""

import logging
import time
from typing import NamedTuple

import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from lbds.acquire.virtual_rig import imaging
from lbds.acquire.virtual_rig.motion import angular_velocity
from lbds.acquire.virtual_rig.runs import VirtualRun, build_run
from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.dataset import psf

F_PX = 1720.0
IMAGE_SIZE = (1280, 960)
K = np.array([[F_PX, 0.0, 639.5], [0.0, F_PX, 479.5], [0.0, 0.0, 1.0]])
PRINCIPAL = np.array([[639.5, 479.5]])


def _rotations(axis: str, angles: NDArray[np.float64]) -> NDArray[np.float64]:
    vectors = np.zeros((len(angles), 3))
    vectors[:, "xyz".index(axis)] = angles
    return Rotation.from_rotvec(vectors).as_matrix()


def _ncc(a: NDArray[np.floating], b: NDArray[np.floating]) -> float:
    a = a - a.mean()
    b = b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


def _first_moment(kernel: NDArray[np.float32]) -> NDArray[np.float64]:
    """(x, y) centre of mass relative to the kernel centre."""
    k = kernel.shape[0]
    rows, cols = np.mgrid[0:k, 0:k] - k // 2
    return np.array([(kernel * cols).sum(), (kernel * rows).sum()])


# --- rasterise / linear_psf ----------------------------------------------------------------------


@pytest.mark.parametrize("length", [1, 7, 20, 50])
def test_horizontal_path_spreads_over_length_plus_one_columns_centred(length: int) -> None:
    path = np.column_stack([np.linspace(-length / 2, length / 2, 9), np.zeros(9)])
    kernel = psf.rasterise(path)
    assert kernel.dtype == np.float32
    assert kernel.shape == (2 * int(np.ceil(length / 2)) + 3,) * 2
    assert kernel.min() >= 0.0
    assert abs(float(kernel.sum(dtype=np.float64)) - 1.0) < 1e-6
    c = kernel.shape[0] // 2
    assert np.allclose(kernel[np.arange(kernel.shape[0]) != c], 0.0)  # one row only
    if length % 2 == 0:  # integer end points: exactly L + 1 columns
        assert np.count_nonzero(kernel[c] > 1e-7) == length + 1
    assert np.allclose(_first_moment(kernel), 0.0, atol=1e-5)


def test_linear_psf_50_is_a_box_of_length_50() -> None:
    kernel = psf.linear_psf(50, 0.0)
    assert psf.blur_extent_px(np.array([[-25.0, 0.0], [25.0, 0.0]])) == pytest.approx(50, abs=0.01)
    c = kernel.shape[0] // 2
    row = kernel[c, c - 25 : c + 26].astype(np.float64)
    assert row.sum() == pytest.approx(1.0, abs=1e-6)
    # The exact discretisation: a continuous box of length 50 seen through the bilinear (tent)
    # pixel: 1/50 on the 49 inner pixels, 1/100 on the two end pixels ...
    exact = np.full(51, 1 / 50)
    exact[[0, -1]] = 1 / 100
    assert np.allclose(row, exact, atol=1e-6)
    # ... which differs from a 1×51 box of whole pixels by < 1e-3 inside, 1/102 at the ends.
    box = np.full(51, 1 / 51)
    assert np.abs(row - box)[1:-1].max() < 1e-3
    assert np.abs(row - box)[[0, -1]].max() == pytest.approx(1 / 51 - 1 / 100, abs=1e-6)


def test_linear_psf_diagonal_is_symmetric_and_centred() -> None:
    kernel = psf.linear_psf(20, np.pi / 4)
    assert abs(float(kernel.sum(dtype=np.float64)) - 1.0) < 1e-6
    assert np.allclose(kernel, kernel.T, atol=1e-7)  # along the diagonal
    assert np.allclose(kernel, kernel[::-1, ::-1], atol=1e-7)  # point symmetric
    assert np.allclose(_first_moment(kernel), 0.0, atol=1e-5)


def test_linear_psf_angle_is_towards_plus_y_as_the_split_kernels() -> None:
    """One convention: angle a is the pixel path ±(L/2)(cos a, sin a), rows down, the very path
    psf_grid rasterises for a camera whose image moves that way."""
    angle = np.radians(30.0)
    kernel = psf.linear_psf(30.0, angle)
    half = 15.0 * np.array([np.cos(angle), np.sin(angle)])
    np.testing.assert_allclose(
        kernel, psf.rasterise(np.linspace(-half, half, 481), size=27), atol=1e-7
    )
    c = kernel.shape[0] // 2
    assert kernel[c + 7, c + 12] > 0 and kernel[c - 7, c + 12] == 0  # down and to the right
    # a rotation about an oblique axis in the image plane moves the image centre obliquely: its
    # kernel is linear_psf at the path's angle atan2(dy, dx), not at the mirror angle
    angles = np.linspace(-0.005, 0.005, 33)
    rotations = Rotation.from_rotvec(np.outer(angles, [0.5, np.sqrt(0.75), 0.0])).as_matrix()
    path = psf.pixel_paths(K, rotations, PRINCIPAL)[:, 0]
    dx, dy = path[-1] - path[0]
    assert abs(dx) > 5 and abs(dy) > 5
    kernels, _ = psf.psf_grid(K, IMAGE_SIZE, rotations)
    length, k = float(psf.blur_extent_px(path)), kernels.shape[-1]
    same = psf.linear_psf(length, float(np.arctan2(dy, dx)), size=k)
    mirror = psf.linear_psf(length, float(-np.arctan2(dy, dx)), size=k)
    assert np.abs(kernels[0, 0] - same).sum() < 0.02 < 1.0 < np.abs(kernels[0, 0] - mirror).sum()


@pytest.mark.parametrize(
    ("length", "angle_deg", "size"),
    [(0, 0, 1), (30, 0, 31), (30, 30, 27), (30, 90, 31), (10, 45, 9)],
)
def test_linear_psf_is_the_smallest_odd_kernel_that_holds_the_path(
    length: float, angle_deg: float, size: int
) -> None:
    kernel = psf.linear_psf(length, np.radians(angle_deg))
    assert kernel.shape == (size, size) and kernel.dtype == np.float32
    assert abs(float(kernel.sum(dtype=np.float64)) - 1.0) < 1e-6
    if size > 1:  # the outer ring holds part of the path: one size smaller would not
        ring = np.ones_like(kernel, dtype=bool)
        ring[1:-1, 1:-1] = False
        assert kernel[ring].max() > 0
    assert psf.linear_psf(length, np.radians(angle_deg), size=size + 4).shape == (size + 4,) * 2
    with pytest.raises(ValueError, match="size"):
        psf.linear_psf(length + 4, np.radians(angle_deg), size=size)
    with pytest.raises(ValueError, match="size"):
        psf.linear_psf(length, np.radians(angle_deg), size=size + 1)  # even


def test_kernel_centre_is_reference_point_not_centroid() -> None:
    path = np.array([[0.0, 0.0], [10.0, 0.0]])  # reference at the start of the motion
    kernel = psf.rasterise(path)
    c = kernel.shape[0] // 2
    assert kernel[c, c] > 0 and kernel[c, c - 1] == 0  # nothing left of the reference
    assert _first_moment(kernel) == pytest.approx([5.0, 0.0], abs=1e-5)


def test_sub_pixel_delta_is_bilinear() -> None:
    kernel = psf.rasterise(np.array([[0.25, -0.5]]))
    c = kernel.shape[0] // 2
    assert kernel[c - 1, c] == pytest.approx(0.375)
    assert kernel[c, c + 1] == pytest.approx(0.125)
    assert _first_moment(kernel) == pytest.approx([0.25, -0.5], abs=1e-6)


def test_dense_curved_path_is_uniform_in_time() -> None:
    """A circle traversed at constant speed spreads its mass evenly around the ring."""
    angle = np.linspace(0, 2 * np.pi, 13)
    path = 10 * np.column_stack([np.cos(angle), np.sin(angle)])
    kernel = psf.rasterise(path)
    c = kernel.shape[0] // 2
    rows, cols = np.mgrid[0 : kernel.shape[0], 0 : kernel.shape[0]] - c
    radius = np.hypot(cols, rows)
    assert kernel[radius < 8].sum() < 1e-6  # nothing near the centre: densified, no chords gaps
    quadrants = [kernel[(cols > 0) & (rows > 0)], kernel[(cols < 0) & (rows < 0)]]
    assert abs(quadrants[0].sum() - quadrants[1].sum()) < 0.02


def test_too_small_kernel_drops_mass_and_warns(caplog: pytest.LogCaptureFixture) -> None:
    with caplog.at_level(logging.WARNING, logger="lbds.dataset.psf"):
        kernel = psf.rasterise(np.array([[-20.0, 0.0], [20.0, 0.0]]), size=21)
    assert kernel.shape == (21, 21)
    assert abs(float(kernel.sum(dtype=np.float64)) - 1.0) < 1e-6
    assert "outside" in caplog.text


@pytest.mark.parametrize("size", [0, 4, -3])
def test_even_or_nonpositive_size_is_rejected(size: int) -> None:
    with pytest.raises(ValueError, match="odd"):
        psf.rasterise(np.zeros((2, 2)), size=size)


def test_bad_path_shape_is_rejected() -> None:
    with pytest.raises(ValueError, match="shape"):
        psf.rasterise(np.zeros((3, 3)))


# --- blur_extent_px ------------------------------------------------------------------------------


def test_blur_extent_is_the_diameter_vectorised() -> None:
    angle = np.linspace(0, np.pi, 50)
    arc = np.stack([np.cos(angle), np.sin(angle)], axis=-1)  # half circle of radius 1
    paths = np.stack([3 * arc, np.column_stack([np.linspace(0, 7, 50), np.zeros(50)])], axis=1)
    extents = psf.blur_extent_px(paths)
    assert isinstance(extents, np.ndarray) and extents.shape == (2,)
    assert extents == pytest.approx([6.0, 7.0])
    assert isinstance(psf.blur_extent_px(paths[:, 1]), float)


# --- pixel_paths ---------------------------------------------------------------------------------


@pytest.mark.parametrize("theta", [0.001, 0.01, 0.2])
def test_yaw_moves_principal_point_by_f_tan_theta(theta: float) -> None:
    paths = psf.pixel_paths(K, _rotations("y", np.array([0.0, theta])), PRINCIPAL)
    assert paths.shape == (2, 1, 2)
    assert paths[0, 0] == pytest.approx(PRINCIPAL[0])
    # Camera turned right (+yaw about y down): the scene moves left in the image.
    assert paths[1, 0, 0] - PRINCIPAL[0, 0] == pytest.approx(-F_PX * np.tan(theta), rel=1e-9)
    assert paths[1, 0, 1] == pytest.approx(PRINCIPAL[0, 1], abs=1e-9)


def test_roll_fixes_principal_point_and_moves_corner_on_a_circle() -> None:
    angles = np.linspace(-0.05, 0.05, 21)
    pixels = np.vstack([PRINCIPAL, [[0.0, 0.0]]])
    paths = psf.pixel_paths(K, _rotations("z", angles), pixels)
    assert np.allclose(paths[:, 0], PRINCIPAL, atol=1e-9)
    radius = np.hypot(*(paths[:, 1] - PRINCIPAL[0]).T)
    assert np.allclose(radius, np.hypot(639.5, 479.5), rtol=1e-12)
    swept = np.arctan2(*(paths[[-1, 0], 1] - PRINCIPAL[0])[:, ::-1].T)
    assert abs(swept[0] - swept[1]) == pytest.approx(0.1, rel=1e-9)  # spatially varying blur


def test_translation_scales_with_inverse_depth() -> None:
    shifts = np.column_stack([np.linspace(0, 0.01, 5), np.zeros((5, 2))])  # 1 cm along x
    rotations = np.repeat(np.eye(3)[None], 5, axis=0)
    pixels = np.array([[100.0, 50.0], [639.5, 479.5]])
    paths = psf.pixel_paths(
        K, rotations, pixels, translations_c0=shifts, depth_m=np.array([1.0, 2.0])
    )
    assert paths[-1, :, 0] - pixels[:, 0] == pytest.approx([-F_PX * 0.01, -F_PX * 0.005])
    with pytest.raises(ValueError, match="depth_m"):
        psf.pixel_paths(K, rotations, pixels, translations_c0=shifts)


def test_point_behind_camera_is_nan() -> None:
    paths = psf.pixel_paths(K, _rotations("y", np.array([0.0, 2.0])), PRINCIPAL)
    assert np.isnan(paths[1]).all()


# --- psf_grid ------------------------------------------------------------------------------------


def test_grid_centres_and_uniform_case() -> None:
    R = _rotations("y", np.linspace(-0.002, 0.002, 33))
    kernels, centers = psf.psf_grid(K, IMAGE_SIZE, R, grid=(3, 4))
    assert kernels.shape[:2] == (3, 4) and kernels.dtype == np.float32
    assert centers.shape == (3, 4, 2)
    assert centers[0, 0] == pytest.approx([1280 / 8 - 0.5, 960 / 6 - 0.5])
    assert centers[2, 3] == pytest.approx([7 * 1280 / 8 - 0.5, 5 * 960 / 6 - 0.5])
    assert np.all(kernels >= 0)
    assert np.allclose(kernels.sum(axis=(2, 3), dtype=np.float64), 1.0, atol=1e-6)
    single, center = psf.psf_grid(K, IMAGE_SIZE, R)
    assert center[0, 0] == pytest.approx(PRINCIPAL[0])
    expected = psf.rasterise(psf.pixel_paths(K, R, PRINCIPAL)[:, 0] - PRINCIPAL[0])
    assert np.allclose(single[0, 0], expected, atol=1e-7)


def test_roll_grid_is_spatially_varying() -> None:
    R = _rotations("z", np.linspace(-0.01, 0.01, 33))
    kernels, _ = psf.psf_grid(K, IMAGE_SIZE, R, grid=(3, 3))
    c = kernels.shape[-1] // 2
    assert kernels[1, 1, c, c] > 0.9  # the centre hardly moves
    assert kernels[0, 0, c, c] < 0.2  # the corners are smeared along the circle


def test_grid_size_is_capped_with_warning(caplog: pytest.LogCaptureFixture) -> None:
    R = _rotations("y", np.linspace(-0.1, 0.1, 64))
    with caplog.at_level(logging.WARNING, logger="lbds.dataset.psf"):
        kernels, _ = psf.psf_grid(K, IMAGE_SIZE, R, grid=(2, 2), max_size=101)
    assert kernels.shape == (2, 2, 101, 101)
    assert "clipped" in caplog.text
    assert np.allclose(kernels.sum(axis=(2, 3), dtype=np.float64), 1.0, atol=1e-6)


def test_psf_grid_5x5_from_64_instants_is_fast() -> None:
    angles = np.linspace(-1, 1, 64)[:, None] * np.array([0.002, 0.004, 0.003])
    R = Rotation.from_rotvec(angles).as_matrix()
    psf.psf_grid(K, IMAGE_SIZE, R, grid=(5, 5))  # warm up
    best = min(_timed(lambda: psf.psf_grid(K, IMAGE_SIZE, R, grid=(5, 5))) for _ in range(5))
    assert best < 0.005


def _timed(call: object) -> float:
    start = time.perf_counter()
    call()  # type: ignore[operator]
    return time.perf_counter() - start


# --- against the virtual rig ---------------------------------------------------------------------

N_SUB = 65
MID = N_SUB // 2


class _Frame(NamedTuple):
    t: NDArray[np.float64]
    R_wc: NDArray[np.float64]
    p_wc: NDArray[np.float64]


@pytest.fixture(scope="module")
def robot_run() -> VirtualRun:
    return build_run(scenario("sensorhex-48", duration_s=3.0), seed=1)


def _frames(run: VirtualRun) -> list[_Frame]:
    frames = []
    for exposure in run.exposures:
        t = np.linspace(exposure.start_s, exposure.end_s, N_SUB)
        p, R = run.motion.pose(t)
        frames.append(_Frame(t, R, p))
    return frames


def _plane_depths(run: VirtualRun, frame: _Frame, pixels: NDArray[np.float64]) -> NDArray:
    """z depth in the mid-exposure camera of the wall point seen at each pixel."""
    K_ = run.scenario.camera.camera_matrix
    R0, p0 = frame.R_wc[MID], frame.p_wc[MID]
    rays = np.column_stack([pixels, np.ones(len(pixels))]) @ np.linalg.inv(K_).T
    normal_c = R0.T @ run.scene.normal_w
    distance = normal_c @ (R0.T @ (run.scene.origin_w - p0))
    return np.asarray(distance / (rays @ normal_c))


def test_psf_grid_matches_exact_trajectories_of_the_virtual_rig(robot_run: VirtualRun) -> None:
    """Rotation-only PSFs vs the rig's exact (6-D, true depth) trajectories.

    Measured on sensorhex-48 (3 s, seed 1, 3×3 grid, 44 frames, blur 3.5…39 px): median NCC 0.99
    at the image centre but only 0.56–0.83 towards the edges, because the robot walks towards
    the wall at 0.48 m/s (≈ 7 mm per half exposure at 1.2 m: ~2 px of zoom blur at the tile
    centres); with the translation and the true depth the NCC is 1.000 everywhere.
    """
    run = robot_run
    camera = run.scenario.camera
    K_ = camera.camera_matrix
    size = (camera.width, camera.height)
    rotation_only, full = [], []
    for frame in _frames(run):
        rotations, translations = psf.relative_poses(frame.R_wc, frame.p_wc, reference_index=MID)
        centers = psf.tile_centers(size, (3, 3))
        pixels = centers.reshape(-1, 2)
        exact = imaging.pixel_trajectories(
            run.scene, K_, frame.R_wc, frame.p_wc, pixels, reference_index=MID
        )
        k = psf.kernel_size_for(exact - pixels[None]) + 4
        truth = psf.rasterise_many(exact - pixels[None], size=k).reshape(3, 3, k, k)
        kernels, got_centers = psf.psf_grid(K_, size, rotations, grid=(3, 3), size=k)
        assert np.array_equal(got_centers, centers)
        rotation_only.append(_ncc(kernels[1, 1], truth[1, 1]))
        kernels6, _ = psf.psf_grid(
            K_,
            size,
            rotations,
            grid=(3, 3),
            translations_c0=translations,
            depth_m=_plane_depths(run, frame, pixels),
            size=k,
        )
        full.append(
            min(
                _ncc(a, b)
                for a, b in zip(kernels6.reshape(9, k, k), truth.reshape(9, k, k), strict=True)
            )
        )
    assert np.median(rotation_only) >= 0.9
    assert np.median(full) >= 0.99 and min(full) >= 0.95


def test_rotations_from_rates_reproduce_true_rotations(robot_run: VirtualRun) -> None:
    """600 Hz rates → rotations within 0.01° (measured: 0.0074° worst frame, 7e-5° median)."""
    run = robot_run
    worst = []
    for frame in _frames(run)[::3]:
        t_gyro = np.arange(frame.t[0] - 0.02, frame.t[-1] + 0.02, 1 / 600)
        omega = angular_velocity(run.motion, t_gyro)
        got = psf.rotations_from_rates(t_gyro, omega, frame.t[MID], frame.t)
        truth, _ = psf.relative_poses(frame.R_wc, reference_index=MID)
        error = Rotation.from_matrix(np.einsum("sji,sjk->sik", truth, got)).magnitude()
        worst.append(np.degrees(error.max()))
    assert max(worst) < 0.01


def test_rotations_from_rates_constant_rate_both_sides() -> None:
    t = np.linspace(0.0, 1.0, 11)
    omega = np.tile([0.0, 0.5, 0.0], (11, 1))
    got = psf.rotations_from_rates(t, omega, 0.5, np.array([0.2, 0.5, 0.95]))
    expected = _rotations("y", 0.5 * np.array([-0.3, 0.0, 0.45]))
    assert np.allclose(got, expected, atol=1e-12)
    with pytest.raises(ValueError, match="outside"):
        psf.rotations_from_rates(t, omega, 0.5, np.array([1.5]))
