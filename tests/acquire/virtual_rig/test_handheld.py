"""The hand-carried walk past a wall (``handheld-forward``): translation that looks like a turn."""

import numpy as np
import pytest

from lbds.acquire.virtual_rig.motion import HandCarriedForward, angular_velocity
from lbds.acquire.virtual_rig.runs import build_run
from lbds.acquire.virtual_rig.scenarios import HandheldScenario, scenario


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_walk_moves_the_image_more_than_the_hand_turns_it(seed: int) -> None:
    s = scenario("handheld-forward")
    assert isinstance(s, HandheldScenario)
    run = build_run(s, seed)
    assert isinstance(run.motion, HandCarriedForward)
    t = np.linspace(0.0, s.duration_s, 4001)
    p, r = run.motion.pose(t)
    turning = np.linalg.norm(angular_velocity(run.motion, t), axis=1)
    before, last = turning[t < s.duration_s - 1.0], turning[t >= s.duration_s - 1.0]
    # the walk's sideways image motion, as a rotation-only model would read it (rad/s)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(t)
    pseudo_turn = np.median(speed) / s.distance_m
    assert pseudo_turn > 2.5 * np.median(before)
    assert last.max() > 3.0 * before.max()  # the one strong turn: in the last second
    # the camera faces the wall (its optical axis along world -x) within a few degrees, before
    # the last turn
    axis = r[t < s.duration_s - 1.0][:, :, 2]
    assert np.degrees(np.arccos(-axis[:, 0])).max() < 5.0


def test_every_frame_sees_the_wall() -> None:
    s = scenario("handheld-forward", duration_s=3.0)
    run = build_run(s, 0)
    camera = s.camera.true_camera()
    width, height = s.camera.image_size
    for exposure in run.exposures[:: max(1, len(run.exposures) // 6)]:
        p, r = run.motion.pose(np.array([0.5 * (exposure.start_s + exposure.end_s)]))
        # the rays of the image's corners all hit the wall's plane in front of the camera
        corners = np.array([[0.0, 0.0], [width - 1.0, 0.0], [0.0, height - 1.0]])
        rays_w = camera.unproject(corners) @ r[0].T
        hit = (run.scene.origin_w[0] - p[0, 0]) / rays_w[:, 0]
        assert np.all(hit > 0) and np.all(hit < 4.0 * s.distance_m)
