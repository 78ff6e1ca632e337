"""Rolling-shutter views of a moving target, brought to one instant each.

A rolling-shutter camera exposes row ``y`` ``y · line_delay_s`` after row 0, so a target that
moves across the image during the readout is seen skewed: corner ``k`` at row ``y_k`` is where it
was at ``t + y_k · line_delay_s``. A static-view calibration (``cv2.calibrateCamera``) takes that
skew for lens geometry; with a 0.02 s readout and a hand-held sweep of 1 rad/s it biased the focal
length of the virtual rig's fisheye by about 1 %. First-order correction (as Kalibr's and
Gyroflow's rolling-shutter models do with a constant velocity over the readout): each corner's
image velocity ``v_k`` comes from the same corner in the neighbouring views, and the corner is
moved to where it was at the instant of the view's mean detected row,
``p_k − v_k (y_k − ȳ) · line_delay_s``.
"""

from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from lbds.dataset.calibration.detections import View
from lbds.schemas.arrays import FloatArray

#: Neighbouring views farther apart than this many median frame intervals give no velocity.
MAX_GAP_FRAMES = 2.5
#: Views closer than this are not frames of a video (an image folder's file-name numbers, read as
#: nanoseconds): no camera runs above 1 kHz.
MIN_FRAME_INTERVAL_NS = 1_000_000
#: A correction larger than this (px) is not a readout skew but unrelated neighbouring views.
MAX_SHIFT_PX = 30.0


def is_video(t_ns: Sequence[int]) -> bool:
    """Whether views stamped ``t_ns`` are frames of a video: two or more, a median interval of at
    least :data:`MIN_FRAME_INTERVAL_NS` (an image folder's file-name numbers are not)."""
    if len(t_ns) < 2:
        return False
    intervals = np.diff(np.sort(np.asarray(t_ns, dtype=np.float64)))
    return bool(np.median(intervals) >= MIN_FRAME_INTERVAL_NS)


def image_velocities(views: Sequence[View], index: int, max_gap_ns: float) -> FloatArray | None:
    """Image velocity (M, 2) px/s of each corner of ``views[index]``, or None without neighbours.

    A central difference of the same corner ids in the previous and the next view when both are
    within ``max_gap_ns``, else a one-sided one; a corner that a neighbour misses takes the median
    velocity of the others.
    """
    view = views[index]
    neighbours = [
        views[j]
        for j in (index - 1, index + 1)
        if 0 <= j < len(views) and abs(views[j].t_ns - view.t_ns) <= max_gap_ns
    ]
    if not neighbours:
        return None
    # both neighbours: a central difference; one: a one-sided difference with the view itself
    ends = sorted(neighbours if len(neighbours) == 2 else [*neighbours, view], key=lambda v: v.t_ns)
    first, last = ends[0], ends[-1]
    dt_s = (last.t_ns - first.t_ns) * 1e-9
    a = dict(zip(first.ids.tolist(), first.image_points, strict=True))
    b = dict(zip(last.ids.tolist(), last.image_points, strict=True))
    velocity = np.full((view.ids.size, 2), np.nan)
    for k, corner in enumerate(view.ids.tolist()):
        if corner in a and corner in b:
            velocity[k] = (b[corner] - a[corner]) / dt_s
    known = np.all(np.isfinite(velocity), axis=1)
    if not known.any():
        return None
    velocity[~known] = np.median(velocity[known], axis=0)
    return velocity


def unskewed_views(views: Sequence[View], line_delay_s: float) -> tuple[list[View], int]:
    """The views with every corner moved to its view's mean-row instant (module docstring).

    Args:
        views: the target's views in time order (a recording's or a CSV's, with ``t_ns``).
        line_delay_s: the rolling shutter's row delay, s; 0 returns the views unchanged.

    Returns:
        The corrected views in the given order and how many were corrected. Views are kept as
        they are without neighbours within :data:`MAX_GAP_FRAMES` frame intervals, when the
        views are no video (median interval under :data:`MIN_FRAME_INTERVAL_NS`), or when the
        correction would exceed :data:`MAX_SHIFT_PX`.
    """
    if line_delay_s <= 0.0 or not is_video([v.t_ns for v in views]):
        return list(views), 0  # not a video: nothing to take velocities from
    order = sorted(range(len(views)), key=lambda i: views[i].t_ns)
    ordered = [views[i] for i in order]
    interval_ns = float(np.median(np.diff([v.t_ns for v in ordered])))
    max_gap_ns = MAX_GAP_FRAMES * interval_ns
    corrected, count = list(views), 0
    for position, index in enumerate(order):
        velocity = image_velocities(ordered, position, max_gap_ns)
        if velocity is None:
            continue
        view = views[index]
        rows = view.image_points[:, 1]
        shift = velocity * ((rows - rows.mean()) * line_delay_s)[:, None]
        if np.abs(shift).max() > MAX_SHIFT_PX:
            continue
        corrected[index] = replace(view, image_points=view.image_points - shift)
        count += 1
    return corrected, count
