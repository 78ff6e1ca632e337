"""The rail sets of the virtual rig (thesis §4.2, Table 4.1): blur, references, corners."""

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from lbds.acquire.virtual_rig.motion import RailCart, RailSegment
from lbds.acquire.virtual_rig.scenarios import SCENARIOS, RailScenario
from lbds.dataset.psf import linear_psf
from lbds.schemas import topics
from lbds.schemas.recording.reader import Recording


def _frames(recording_path) -> list[np.ndarray]:
    with Recording(recording_path) as recording:
        return [
            np.frombuffer(bytes(m.message.data), np.uint8).reshape(m.message.height, -1)
            for m in recording.messages([topics.CAMERA_IMAGE])
        ]


def test_each_rail_set_has_ten_px_of_blur_per_cm_s() -> None:
    for name, s in SCENARIOS.items():
        if isinstance(s, RailScenario) and not s.zoom:
            assert abs(s.blur_px - 1000 * s.speed_m_s) < 1e-9, name


def test_sp05_gives_15_blurred_frames_of_50px_and_15_sharp_references(rail_run) -> None:
    frames = rail_run.truth["frames"]
    references = [f for f in frames if f["reference"]]
    blurred = [f for f in frames if not f["reference"]]
    assert len(references) == 15 and len(blurred) == 15
    assert [f["trigger_index"] for f in blurred] == list(range(15))
    assert all(f["blur_px"] < 0.05 for f in references)
    assert all(abs(f["blur_px"] - 50.0) <= 1.0 for f in blurred)
    exposure = [f["t_exposure_s"][1] - f["t_exposure_s"][0] for f in frames]
    assert np.allclose(exposure, 0.1)


def _fit_blur_length(sharp: np.ndarray, blurred: np.ndarray, nominal: float) -> float:
    """The horizontal box length that best turns the sharp frame into the blurred one.

    The blurred frame also starts a little further along the rail (trigger latency), so each
    candidate length is fitted with its best horizontal shift (the pattern is periodic, so the
    shift is searched, not phase-correlated).
    """
    s = sharp.astype(np.float32)
    b = blurred.astype(np.float32)[200:760, 250:1030]

    def error(length: float, shift: float) -> float:
        model = cv2.filter2D(s, -1, linear_psf(length, 0.0).astype(np.float32))
        moved = cv2.warpAffine(model, np.float32([[1, 0, shift], [0, 1, 0]]), s.shape[::-1])
        return float(np.mean((moved[200:760, 250:1030] - b) ** 2))

    coarse = min(np.arange(-60.0, 61.0), key=lambda shift: error(nominal, shift))
    fits = [
        min((error(length, shift), length) for shift in np.arange(coarse - 2, coarse + 2.01, 0.5))
        for length in np.arange(nominal - 4, nominal + 4.01, 0.5)
    ]
    return min(fits)[1]


def test_blur_in_the_image_equals_speed_times_exposure_times_f_over_z(rail_run) -> None:
    """Measured on pixels: the blurred frame is its sharp reference smeared by v·T·f/Z."""
    frames = rail_run.truth["frames"]
    images = _frames(rail_run.recording)
    s = SCENARIOS["Sp05"]
    expected = s.speed_m_s * s.camera.exposure_s * s.camera.focal_px / s.distance_m
    for k in (0, 7):
        sharp = images[[f["trigger_index"] == k and f["reference"] for f in frames].index(True)]
        blurred = images[
            [f["trigger_index"] == k and not f["reference"] for f in frames].index(True)
        ]
        assert abs(_fit_blur_length(sharp, blurred, expected) - expected) <= 1.0


def test_checkerboard_corners_land_where_the_truth_says(rail_run) -> None:
    truth, arrays = rail_run.truth, rail_run.arrays
    images = _frames(rail_run.recording)
    k = np.asarray(truth["calibration"]["camera_matrix"])
    frame = truth["frames"][3]  # a sharp reference
    t_mid = float(np.mean(frame["t_exposure_s"]))
    i = int(np.searchsorted(arrays["t_s"], t_mid))
    r_wc = Rotation.from_quat(arrays["q_wc_xyzw"][i]).as_matrix()
    x_c = (arrays["corners_w"] - arrays["p_wc"][i]) @ r_wc
    uv = (x_c @ k.T)[:, :2] / x_c[:, 2:]
    inside = (uv[:, 0] > 40) & (uv[:, 0] < 1240) & (uv[:, 1] > 40) & (uv[:, 1] < 920)
    expected = uv[inside]
    assert len(expected) > 50
    rng = np.random.default_rng(0)
    start = (expected + rng.uniform(-2.5, 2.5, expected.shape)).astype(np.float32)
    found = cv2.cornerSubPix(
        images[3],
        start.reshape(-1, 1, 2).copy(),
        (9, 9),
        (-1, -1),
        (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3),
    ).reshape(-1, 2)
    error = np.linalg.norm(found - expected, axis=1)
    assert np.median(error) < 0.1 and error.max() < 0.3


def test_cart_step_response_has_40ms_rise_and_017cm_s_ripple() -> None:
    """Fig. 4.2: a 10 cm/s step rises in about 40 ms and ripples by about 0.17 cm/s."""
    cart = RailCart([RailSegment(0.0, 0.5), RailSegment(0.10, 3.0)], seed=4)
    t = np.arange(0.0, 3.5, 1e-4)
    speed = np.interp(t, cart.t_grid, cart.speed)
    rise = t[np.argmax(speed > 0.09)] - t[np.argmax(speed > 0.01)]
    assert 0.030 < rise < 0.050
    steady = speed[t > 1.0]
    assert abs(steady.mean() - 0.10) < 0.0005
    assert 0.0010 < steady.std() < 0.0025
