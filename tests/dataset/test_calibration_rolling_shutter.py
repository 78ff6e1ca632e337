"""Rolling-shutter views brought to one instant before a static-view calibration."""

import numpy as np

from lbds.dataset.calibration.detections import View
from lbds.dataset.calibration.rolling_shutter import unskewed_views

LINE_DELAY_S = 2e-5
FRAME_NS = 66_666_667


def _board() -> np.ndarray:
    x, y = np.meshgrid(np.arange(9) * 40.0 + 300.0, np.arange(6) * 40.0 + 300.0)
    return np.column_stack([x.ravel(), y.ravel()])


def _seen(board: np.ndarray, velocity: np.ndarray, t_s: float) -> np.ndarray:
    """Where a rolling shutter sees corners moving at ``velocity`` px/s: each at its row's time
    (solved by fixed-point iteration, since the row depends on the position)."""
    seen = board + velocity * t_s
    for _ in range(20):
        seen = board + velocity * (t_s + seen[:, 1:] * LINE_DELAY_S)
    return seen


def test_a_board_moving_at_constant_speed_is_seen_unskewed_at_its_mean_row() -> None:
    board = _board()
    ids = np.arange(len(board))
    velocity = np.array([[800.0, -300.0]])  # px/s: a fast hand-held sweep
    views = [
        View(k * FRAME_NS, _seen(board, velocity, k * FRAME_NS * 1e-9), np.zeros((54, 3)), ids)
        for k in range(3)
    ]
    skew = np.ptp(views[1].image_points - board - velocity * FRAME_NS * 1e-9, axis=0)
    corrected, count = unskewed_views(views, LINE_DELAY_S)
    assert count == 3 and skew[0] > 1.5  # 800 px/s over a 200-row board: ~3 px of shear
    middle = corrected[1].image_points
    # every corner where the board was at one instant: the board shape itself, shifted
    np.testing.assert_allclose(middle - middle.mean(axis=0), board - board.mean(axis=0), atol=0.02)


def test_no_line_delay_or_no_neighbours_leaves_views_as_they_are() -> None:
    board = _board()
    view = View(0, board, np.zeros((54, 3)), np.arange(54))
    far = View(10 * FRAME_NS, board + 5.0, np.zeros((54, 3)), np.arange(54))
    same, count = unskewed_views([view, far], 0.0)
    assert count == 0 and same[0] is view
    near = [View(k * FRAME_NS, board, np.zeros((54, 3)), np.arange(54)) for k in (0, 1, 2)]
    far = View(20 * FRAME_NS, board + 5.0, np.zeros((54, 3)), np.arange(54))
    kept, count = unskewed_views([*near, far], LINE_DELAY_S)
    assert count == 3 and kept[3] is far
