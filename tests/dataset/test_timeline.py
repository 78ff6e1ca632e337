"""A recording's streams on the rig timeline: with the true clocks, the true exposure windows."""

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lbds.dataset.timeline import exposure_lengths, iter_images, read_timeline
from lbds.schemas.errors import RecordingError


def _true_sync(truth: dict[str, Any]) -> dict[str, Any]:
    """A sync result with the true clocks: a copy, so a test may change it (the truth is shared)."""
    document = {
        "time_origin_ns": truth["time_origin_ns"],
        "clocks": truth["clocks"],
        "camera": {
            "exposure_s": truth["camera"]["exposure_s"],
            "exposure_start_offset_s": truth["camera"]["exposure_start_offset_s"],
        },
    }
    copy: dict[str, Any] = json.loads(json.dumps(document))
    return copy


def test_true_clocks_give_the_true_exposures_and_sorted_streams(robot_run: Any) -> None:
    timeline = read_timeline(robot_run.recording, _true_sync(robot_run.truth))
    true = np.array([f["t_exposure_s"] for f in robot_run.truth["frames"]])
    ids = np.array([f["frame_id"] for f in robot_run.truth["frames"]])
    np.testing.assert_array_equal(timeline.frames.frame_id, ids)
    # the camera stamps ticks of 1 ns, so only rounding separates the two
    np.testing.assert_allclose(timeline.frames.t_exposure, true, rtol=0, atol=2e-9)
    assert set(timeline.motion) == {"fog", "imu", "mocap"}
    for name, stream in timeline.motion.items():
        assert np.all(np.diff(stream["t"]) >= 0), name
    fog = timeline.motion["fog"]
    assert fog["angle_rad"].shape == (fog["t"].size, 3)
    assert abs(np.median(np.diff(fog["t"])) - 1 / 600) < 1e-6  # the FOG's 600 Hz, rig seconds


def test_images_come_in_recording_order_with_their_frame_ids(robot_run: Any) -> None:
    images = iter_images(robot_run.recording)
    first = [next(images) for _ in range(5)]
    assert first[0][1].shape == (960, 1280) and first[0][1].dtype == np.uint8
    assert [i for i, _ in first] == [f["frame_id"] for f in robot_run.truth["frames"][:5]]


def test_a_sync_result_without_a_stream_map_names_it(robot_run: Any, tmp_path: Path) -> None:
    sync = _true_sync(robot_run.truth)
    del sync["clocks"]["imu"]
    with pytest.raises(RecordingError, match="no clock map for 'imu'"):
        read_timeline(robot_run.recording, sync)


def test_each_frame_keeps_its_own_exposure_when_the_sync_kept_the_camera_s_report() -> None:
    """lbds record --adaptive-exposure: every frame info says its exposure; the sync's one length
    (the median) stands only where the sync did not keep the report."""
    reported = np.array([0.030, 0.012, 0.004, 0.012])
    kept = {"exposure_s": 0.012, "exposure_s_reported": 0.012}
    np.testing.assert_array_equal(exposure_lengths(reported, kept), reported)
    overridden = {"exposure_s": 0.020, "exposure_s_reported": 0.012}
    np.testing.assert_array_equal(exposure_lengths(reported, overridden), np.full(4, 0.020))
    np.testing.assert_array_equal(
        exposure_lengths(reported, {"exposure_s": 0.012}), np.full(4, 0.012)
    )
    unknown = np.array([0.0, 0.0])  # a camera that reports no exposure
    np.testing.assert_array_equal(
        exposure_lengths(unknown, {"exposure_s": 0.0, "exposure_s_reported": 0.0}), unknown
    )
