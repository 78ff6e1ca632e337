"""The virtual rig's real camera: lens distortion, rolling shutter, gyro mounting error."""

import json
import re
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation
from typer.testing import CliRunner

from lbds.acquire.virtual_rig import imaging, raycast, scenes, simulate
from lbds.acquire.virtual_rig.camera import Exposure, render_irradiance
from lbds.acquire.virtual_rig.motion import (
    ROBOT_CAMERA_AT_REST,
    angular_velocity,
    rotation_xyz,
)
from lbds.acquire.virtual_rig.records import calibration_record, true_calibration
from lbds.acquire.virtual_rig.runs import VirtualRun, build_run
from lbds.acquire.virtual_rig.scenarios import FOCAL_PX, CameraModel, scenario
from lbds.schemas import topics
from lbds.schemas.camera import Camera
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.streams import read_sensor_streams

#: Frames of the default pinhole camera (no lens distortion, no rolling shutter), stored as PNG in
#: tests/data/render/ when they were rendered with the versions requirements.txt pins.
REFERENCE_FRAMES = {
    ("sensorhex-22", 0, None): (0, 20),
    ("sensorhex-48", 4, "pebble"): (0, 11),
}
REFERENCE_DIR = Path(__file__).parents[2] / "data" / "render"
#: The libraries whose versions the rendered pixels depend on.
RENDER_LIBRARIES = ("numpy", "scipy", "opencv-python-headless", "scikit-image")


def _locked_versions() -> dict[str, str]:
    """``name == version`` of every package requirements.txt pins."""
    lock = Path(__file__).parents[3] / "requirements.txt"
    pins = re.findall(r"^([A-Za-z0-9._-]+)==([^\s;]+)", lock.read_text(), flags=re.MULTILINE)
    return {name.lower(): version for name, version in pins}


def _reference_path(name: str, seed: int, scene: str | None, index: int) -> Path:
    return REFERENCE_DIR / f"{name}-seed{seed}-{scene or 'default'}-{index:03d}.png"


def _frame(run: VirtualRun, index: int) -> tuple[NDArray[np.uint8], float]:
    simulate.init_render_worker(run)
    data, blur, _ = simulate.render_frame(index)
    camera = run.scenario.camera
    return np.frombuffer(data, np.uint8).reshape(camera.height, camera.width), blur


@pytest.mark.parametrize(("name", "seed", "scene"), list(REFERENCE_FRAMES))
def test_the_default_camera_renders_as_before(name: str, seed: int, scene: str | None) -> None:
    """Bit for bit with the locked versions; within one grey level with any others."""
    locked = _locked_versions()
    installed = {lib: metadata.version(lib) for lib in RENDER_LIBRARIES}
    exact = all(locked.get(lib) == version for lib, version in installed.items())
    run = build_run(scenario(name, duration_s=2.0, scene=scene), seed)
    for index in REFERENCE_FRAMES[(name, seed, scene)]:
        image, _ = _frame(run, index)
        path = _reference_path(name, seed, scene, index)
        reference = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        assert reference is not None, path
        difference = np.abs(image.astype(np.int16) - reference)
        if exact:
            assert not difference.any(), (path.name, int(difference.max()), installed)
        else:  # other versions may round a pixel the other way, never more
            assert difference.max() <= 1, (path.name, int(difference.max()), installed, locked)


def test_casting_rays_through_a_pinhole_matches_the_homography_warp() -> None:
    """The ray renderer with a distortion-free camera is the warp of the pinhole path."""
    size = (640, 480)
    K = np.array([[900.0, 0.0, 319.5], [0.0, 900.0, 239.5], [0.0, 0.0, 1.0]])
    wall = scenes.make_scene(
        "pebble", **scenes.robot_wall_placement(1.5), width_m=2.0, texel_m=0.0005, tile=True
    )
    R = ROBOT_CAMERA_AT_REST @ rotation_xyz(np.array([[0.2, -0.1, 0.3]]), "yxz")
    p = np.zeros((1, 3))
    warped = imaging.render_exposure(wall, K, size, R, p)
    cast = raycast.render_bands(
        wall, Camera.pinhole(K, size), R[:, None], p[:, None], np.array([0, size[1]])
    )
    difference = np.abs(cast - warped)
    assert difference.mean() < 2e-4 and difference.max() < 0.02


# --- lenses: the checkerboard's corners where the true camera puts them ---------------------------


def _corner_truth(run: VirtualRun, index: int) -> NDArray[np.float64]:
    """(54, 2) true corners at mid-exposure of the rows they are seen on (rolling shutter)."""
    camera = run.scenario.camera
    true = camera.true_camera()
    exposure = run.exposures[index]
    rows = np.zeros(len(run.scene.corners_uv))
    for _ in range(1 if camera.readout_s == 0 else 4):  # the row a corner is seen on moves
        t = 0.5 * (exposure.start_s + exposure.end_s) + rows * true.line_delay_s
        p, R = run.motion.pose(t)
        truth = np.array(
            [
                imaging.project_corners(run.scene, true, camera.image_size, R[k], p[k])[0][k]
                for k in range(len(rows))
            ]
        )
        rows = truth[:, 1]
    assert np.all(np.isfinite(truth))
    return truth


def _corner_errors(run: VirtualRun, indices: range) -> NDArray[np.float64]:
    """Distances (px) of the corners cv2.findChessboardCornersSB finds to the truth."""
    errors = []
    for index in indices:
        image, _ = _frame(run, index)
        found, corners = cv2.findChessboardCornersSB(image, (9, 6), flags=cv2.CALIB_CB_ACCURACY)
        if not found:
            continue
        truth = _corner_truth(run, index)
        corners = corners.reshape(-1, 2)
        if np.linalg.norm(corners[0] - truth[0]) > np.linalg.norm(corners[-1] - truth[0]):
            corners = corners[::-1]  # the board's 180°-turned corner order
        errors.append(np.linalg.norm(corners - truth, axis=1))
    assert len(errors) >= len(indices) - 1
    return np.concatenate(errors)


@pytest.mark.parametrize("lens", ["radtan", "fisheye"])
def test_distorted_corners_sit_where_the_true_camera_projects_them(lens: str) -> None:
    run = build_run(scenario("calib-checkerboard", duration_s=3.0, lens=lens), seed=1)
    errors = _corner_errors(run, range(0, 40, 8))
    assert np.median(errors) < 0.1 and errors.max() < 0.3
    # ... and far from where the recorded (uncalibrated) pinhole would put them
    K = np.asarray(calibration_record(run.scenario, run.scene)["camera_matrix"])
    size = run.scenario.camera.image_size
    offsets = []
    for index in range(0, 40, 8):
        p, R = run.motion.pose(np.array([run.exposures[index].start_s]))
        pinhole, _ = imaging.project_corners(run.scene, K, size, R[0], p[0])
        true, _ = imaging.project_corners(
            run.scene, run.scenario.camera.true_camera(), size, R[0], p[0]
        )
        offsets.append(np.linalg.norm(pinhole - true, axis=1).max())
    assert max(offsets) > 5.0


def test_rolling_fisheye_corners_sit_where_their_rows_saw_them() -> None:
    chosen = scenario("calib-checkerboard", duration_s=3.0, lens="fisheye", readout_s=0.02)
    run = build_run(chosen, seed=1)
    errors = _corner_errors(run, range(2, 40, 8))
    assert np.median(errors) < 0.1 and errors.max() < 0.3


def test_the_lenses_are_those_documented() -> None:
    radtan = scenario("Sp05", lens="radtan").camera.true_camera()
    fisheye = scenario("Sp05", lens="fisheye").camera.true_camera()
    assert radtan.lens_model == "radtan" and radtan.distortion[0] == pytest.approx(-0.25)
    np.testing.assert_allclose(radtan.camera_matrix[0, 0], FOCAL_PX)
    corner = fisheye.unproject(np.array([0.0, 0.0]))
    diagonal_deg = 2 * np.rad2deg(np.arccos(corner[2]))
    assert fisheye.lens_model == "fisheye" and 140 < diagonal_deg < 150


# --- rolling shutter -----------------------------------------------------------------------------


@dataclass
class _Yaw:
    """The robot's camera at rest, turning about its own y axis at a constant rate."""

    rate_rad_s: float
    duration_s: float = 1.0

    def pose(self, t_s: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        t = np.asarray(t_s, dtype=float)
        R = ROBOT_CAMERA_AT_REST @ rotation_xyz((self.rate_rad_s * t)[:, None], "y")
        return np.tile([0.0, 0.3, 0.0], (t.size, 1)), R


def test_rolling_shutter_shifts_each_row_by_its_delay() -> None:
    """Under a yaw rate ω, row y is displaced by ω f y line_delay against a global shutter."""
    omega, readout = 0.5, 0.03
    wall = scenes.make_scene(
        "pebble",
        **scenes.robot_wall_placement(2.0, center_height_m=0.3),
        width_m=2.0,
        texel_m=0.0005,
        tile=True,
    )
    motion = _Yaw(omega)
    exposure = Exposure(0, 0.1, 0.1, 0.1005)
    camera = CameraModel(exposure_s=0.0005)
    rolling = CameraModel(exposure_s=0.0005, readout_s=readout)
    global_image = render_irradiance(motion, wall, camera, exposure)
    rolling_image = render_irradiance(motion, wall, rolling, exposure)
    columns = slice(384, 896)
    shifts = []
    rows = [(64, 192), (768, 896)]
    for r0, r1 in rows:
        window = cv2.createHanningWindow((columns.stop - columns.start, r1 - r0), cv2.CV_32F)
        (dx, dy), response = cv2.phaseCorrelate(
            global_image[r0:r1, columns], rolling_image[r0:r1, columns], window
        )
        assert response > 0.3 and abs(dy) < 0.2
        shifts.append(dx)
    rows_apart = (rows[1][0] + rows[1][1]) / 2 - (rows[0][0] + rows[0][1]) / 2
    expected = omega * FOCAL_PX * rows_apart * readout / camera.height
    assert abs(abs(shifts[1] - shifts[0]) - expected) < 0.04 * expected
    assert abs(shifts[0]) < abs(shifts[1])  # the top row is exposed first


def test_a_rolling_radtan_rig_is_recorded_uncalibrated() -> None:
    chosen = scenario("Sp02", readout_s=0.02, lens="radtan")
    run = build_run(chosen, seed=0)
    record = true_calibration(run)
    assert record["line_delay_s"] == pytest.approx(0.02 / 960)
    assert record["lens_model"] == "radtan"
    recorded = calibration_record(run.scenario, run.scene)
    assert recorded["lens_model"] == "pinhole" and recorded["line_delay_s"] == 0.0
    assert recorded["camera_matrix"] == record["camera_matrix"]
    # the host receives a frame after its last row is read out
    ends = np.array([e.end_s for e in run.exposures])
    assert np.all(run.camera_host_s > ends + 0.02 + chosen.camera.transfer_s)


# --- mounting error ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def mounted_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict[str, Any], Path]:
    """3 s of the hand-held calibration on a rig whose gyros are mounted 3° off."""
    out = tmp_path_factory.mktemp("mounting") / "calib.mcap"
    chosen = scenario("calib-checkerboard", duration_s=3.0, mounting_error_deg=3.0, rig_seed=7)
    result = simulate.simulate(chosen, out=out, seed=2, workers=1)
    return json.loads(result.truth.read_text()), out


def _angle_deg(a: Any, b: Any) -> float:
    relative = np.asarray(a) @ np.asarray(b).T
    return float(np.rad2deg(Rotation.from_matrix(relative).magnitude()))


def test_the_truth_holds_the_true_mounting_and_the_recording_the_drawn_one(
    mounted_run: tuple[dict[str, Any], Path],
) -> None:
    truth, recording = mounted_run
    for key in ("R_camera_fog", "R_camera_imu"):
        angle = _angle_deg(truth["calibration"][key], truth["recorded_calibration"][key])
        assert abs(angle - 3.0) < 1e-6
    with Recording(recording) as reader:
        stored = reader.metadata()[topics.META_CALIBRATION]
    assert stored["R_camera_fog"] == truth["recorded_calibration"]["R_camera_fog"]
    assert (
        _angle_deg(truth["calibration"]["R_camera_fog"], truth["calibration"]["R_camera_imu"]) > 1
    )


def test_fog_samples_turned_by_the_true_mounting_give_the_camera_rate(
    mounted_run: tuple[dict[str, Any], Path],
) -> None:
    truth, recording = mounted_run
    with Recording(recording) as reader:
        fog = read_sensor_streams(reader).fog
    assert fog is not None
    clock = truth["clocks"]["fog"]
    t = clock["rate"] * fog.counter / 600 + clock["offset_s"]
    rate_fog = np.diff(fog.angle_rad, axis=0) / np.diff(t)[:, None]
    t_mid = 0.5 * (t[1:] + t[:-1])
    with np.load(recording.with_name(truth["arrays"])) as npz:
        t_truth, q = npz["t_s"], npz["q_wc_xyzw"]
    r = Rotation.from_quat(q)
    omega_c = (r[:-1].inv() * r[1:]).as_rotvec() / np.diff(t_truth)[:, None]
    t_omega = 0.5 * (t_truth[1:] + t_truth[:-1])
    omega = np.stack([np.interp(t_mid, t_omega, omega_c[:, i]) for i in range(3)], axis=1)
    inside = (t_mid > 0.1) & (t_mid < t_truth[-1] - 0.1)
    residuals = {}
    for which in ("calibration", "recorded_calibration"):
        R = np.asarray(truth[which]["R_camera_fog"])
        residuals[which] = np.sqrt(np.mean((rate_fog[inside] @ R.T - omega[inside]) ** 2))
    scale = np.sqrt(np.mean(omega[inside] ** 2))
    assert residuals["calibration"] < 0.01 * scale
    assert residuals["recorded_calibration"] > 3 * residuals["calibration"]


def test_the_rig_seed_not_the_run_seed_draws_the_rig() -> None:
    def rig(seed: int, rig_seed: int) -> NDArray[np.float64]:
        chosen = scenario("sensorhex-08", duration_s=2.0, mounting_error_deg=2.0, rig_seed=rig_seed)
        run = build_run(chosen, seed)
        return np.concatenate([run.R_camera_fog, run.R_camera_imu])

    np.testing.assert_array_equal(rig(1, 5), rig(9, 5))
    assert not np.allclose(rig(1, 5), rig(1, 6))


def test_the_default_rig_records_its_true_calibration(robot_run: Any) -> None:
    assert robot_run.truth["calibration"] == robot_run.truth["recorded_calibration"]
    assert robot_run.truth["camera"]["line_delay_s"] == 0.0


# --- the calibration scenario --------------------------------------------------------------------


def test_the_calibration_run_states_its_board(mounted_run: tuple[dict[str, Any], Path]) -> None:
    truth, recording = mounted_run
    assert truth["target"] == "checkerboard:9x6:0.08"
    pose = truth["target_pose"]
    with np.load(recording.with_name(truth["arrays"])) as npz:
        corners_w = npz["corners_w"]
    cols, rows = np.meshgrid(np.arange(9), np.arange(6))
    target = np.column_stack([cols.ravel(), rows.ravel(), np.zeros(54)]) * 0.08
    placed = target @ np.asarray(pose["R_world_target"]).T + pose["p_world_target"]
    np.testing.assert_allclose(placed, corners_w, atol=1e-9)
    assert 0.6 <= pose["distance_m"][0] < pose["distance_m"][1]
    exposures = np.diff([frame["t_exposure_s"] for frame in truth["frames"]], axis=1)
    np.testing.assert_allclose(exposures, 0.003, atol=1e-9)


def _board_coverage(run: VirtualRun) -> tuple[NDArray[np.bool_], float]:
    """Cells of an 8 × 6 grid over the image that the true inner corners reach in frames showing
    the whole board (its outline inside the image), and the fraction of such frames."""
    camera = run.scenario.camera
    true = camera.true_camera()
    width, height = camera.image_size
    board = run.scene
    rows, cols = np.asarray(board.pyramid[0]).shape[:2]
    edge = np.linspace(0.0, 1.0, 25)
    outline = np.concatenate(
        [np.column_stack([edge, np.zeros(25)]), np.column_stack([edge, np.ones(25)]),
         np.column_stack([np.zeros(25), edge]), np.column_stack([np.ones(25), edge])]
    )  # fmt: skip
    outline_w = (
        board.origin_w
        + (outline[:, :1] * cols - 0.5) * board.texel_m * board.axis_u_w
        + (outline[:, 1:] * rows - 0.5) * board.texel_m * board.axis_v_w
    )
    cells = np.zeros((6, 8), dtype=bool)
    whole = 0
    for exposure in run.exposures:
        p, R = run.motion.pose(np.array([0.5 * (exposure.start_s + exposure.end_s)]))
        pixels, in_front = true.project((outline_w - p[0]) @ R[0])
        inside = (pixels >= 0).all(axis=1) & (pixels < [width, height]).all(axis=1)
        if not (in_front & inside).all():
            continue
        whole += 1
        corners, _ = imaging.project_corners(board, true, camera.image_size, R[0], p[0])
        cells[
            (corners[:, 1] * 6 // height).astype(int), (corners[:, 0] * 8 // width).astype(int)
        ] = True
    return cells, whole / len(run.exposures)


def test_the_hand_brings_the_whole_board_to_the_fisheye_image_corners() -> None:
    """As one calibrating a camera does, the board visits the whole image, edges and corners
    included, while staying whole in most frames, and the rig still turns briskly about every
    axis (the camera–IMU calibration needs it)."""
    run = build_run(scenario("calib-checkerboard", duration_s=60.0, lens="fisheye"), seed=1)
    cells, whole = _board_coverage(run)
    assert cells.mean() > 0.9 and whole > 0.85
    for border in (cells[0], cells[-1], cells[:, 0], cells[:, -1]):
        assert border.mean() > 0.6  # the image's edges, not only its middle
    assert cells[0, 0] or cells[0, -1] or cells[-1, 0] or cells[-1, -1]
    rates = np.abs(angular_velocity(run.motion, np.linspace(1.0, 59.0, 5000)))
    assert np.all(np.percentile(rates, 99, axis=0) > 1.0)
    assert np.linalg.norm(rates, axis=1).max() < 2.5


@pytest.mark.parametrize("lens", ["pinhole", "radtan"])
def test_narrow_lenses_keep_the_whole_board_in_view(lens: str) -> None:
    run = build_run(scenario("calib-checkerboard", duration_s=30.0, lens=lens), seed=1)
    cells, whole = _board_coverage(run)
    assert cells.mean() > 0.5 and whole > 0.85


@pytest.mark.parametrize(
    ("option", "value"),
    [("--lens", "tele"), ("--readout", "0.5"), ("--mounting-error", "-1"), ("--rig-seed", "-2")],
)
def test_simulate_refuses_a_bad_rig_option(option: str, value: str, tmp_path: Path) -> None:
    from lbds.tools.cli.app import app

    result = CliRunner().invoke(app, ["simulate", "Sp05", "--out", str(tmp_path / "x.mcap"),
                                      option, value])  # fmt: skip
    assert result.exit_code != 0 and "Invalid value" in result.output
    assert not (tmp_path / "x.mcap").exists()


def write_references() -> None:
    """Render :data:`REFERENCE_FRAMES` again into tests/data/render/ (after a lock upgrade)."""
    for (name, seed, scene), indices in REFERENCE_FRAMES.items():
        run = build_run(scenario(name, duration_s=2.0, scene=scene), seed)
        for index in indices:
            image, _ = _frame(run, index)
            path = _reference_path(name, seed, scene, index)
            cv2.imwrite(str(path), image, [cv2.IMWRITE_PNG_COMPRESSION, 9])


if __name__ == "__main__":
    import sys

    if sys.argv[1:] != ["--write-references"]:
        sys.exit(f"usage: {sys.argv[0]} --write-references")
    write_references()
