"""``lbds record --adaptive-exposure`` end to end: an emulated SensoRHex run at 48 cm/s, recorded
with the exposure set from the FOG, against the virtual camera's truth."""

import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from lbds.acquire.emulate import Emulation, start_emulation
from lbds.acquire.recorder import Recorder
from lbds.acquire.virtual_rig.camera import true_blur_px
from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import CAMERA_INFO, META_RUN

MAX_BLUR_PX = 10.0


@dataclass
class Recorded:
    emulation: Emulation
    path: Path
    infos: list[dict[str, Any]]
    run_record: dict[str, Any]


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Recorded:
    """5 s of sensorhex-48 (1024 × 768), recorded with --adaptive-exposure 10.

    The camera renders 40 frames before it starts (at 30 ms and 48 cm/s a frame takes a render
    worker about 0.2 s): once the controller sets shorter exposures, frames are cheaper.
    """
    emulation = start_emulation(
        scenario("sensorhex-48", duration_s=5.0, camera_mode="1024x768"),
        seed=3,
        natnet_ports=(0, 0),
        prefetch=40,
    )
    emulation.camera.late_limit_s = 10.0  # a loaded test machine: late, never lost
    try:
        path = tmp_path_factory.mktemp("adaptive") / "run.mcap"
        recorder = Recorder(emulation.rig, path, adaptive_exposure=MAX_BLUR_PX)

        def stop_when_streams_end() -> None:
            deadline = time.monotonic() + 90
            while not emulation.finished and time.monotonic() < deadline:
                time.sleep(0.1)
            time.sleep(0.3)
            recorder.stop()

        threading.Thread(target=stop_when_streams_end, daemon=True).start()
        recorder.run()
    finally:
        emulation.stop()
    with Recording(path) as rec:
        run_record = rec.metadata()[META_RUN]
        infos = [
            {k: getattr(item.message, k) for k in ("frame_id", "exposure_s", "gain_db")}
            for item in rec.messages([CAMERA_INFO.name])
        ]
    return Recorded(emulation, path, infos, run_record)


def test_exposures_change_within_the_camera_s_range_and_gain_compensates(
    recorded: Recorded,
) -> None:
    infos = recorded.infos
    camera = recorded.emulation.camera
    assert len(infos) == len(camera.sent) > 45
    exposures = np.array([m["exposure_s"] for m in infos])
    gains = np.array([m["gain_db"] for m in infos])
    lo, _ = camera.exposure_range_s
    assert np.all((exposures >= lo) & (exposures <= 0.030))
    assert len(np.unique(exposures)) > 5  # it adapts, frame by frame
    assert exposures.min() < 0.015  # at 48 cm/s a 30 ms frame blurs by tens of pixels
    np.testing.assert_allclose(gains, np.clip(20 * np.log10(0.030 / exposures), 0, 24), atol=1e-6)
    # frame info says what the camera rendered each frame with
    assert [m["exposure_s"] for m in infos] == [h.exposure_s for h in camera.sent]
    assert recorded.run_record["adaptive_exposure"]["max_blur_px"] == MAX_BLUR_PX
    assert recorded.run_record["adaptive_exposure"]["gyro_topics"] == ["/fog", "/imu/raw"]


def test_the_true_blur_follows_the_exposure(recorded: Recorded) -> None:
    """Frames the controller set stay near the limit (their true blur: what the virtual camera
    rendered), where the same frames at the rig file's 30 ms blur far beyond it. How many frames
    after the first setting's control latency carry a set exposure depends on how fast the
    machine renders (a frame whose refresh could not be rendered in time goes out as rendered
    before, and says so): most on a quiet machine, a third at a load of 9 on two cores; enough
    to judge the blur either way."""
    server = recorded.emulation.camera
    run = server.run
    camera = run.scenario.camera
    first = server.settings[0][3] + 6  # past the control latency of the first setting
    later = [
        (h.frame_id - 1, h.exposure_s, blur)
        for h, blur in zip(server.sent, server.sent_blur_px, strict=True)
        if h.frame_id - 1 >= first
    ]
    adapted = [(i, blur) for i, exposure, blur in later if exposure < camera.exposure_s]
    assert len(adapted) >= 10, (len(adapted), len(later))
    blur = np.array([b for _, b in adapted])
    nominal = np.array([
        true_blur_px(run.motion, run.scene, camera, run.exposures[i]) for i, _ in adapted
    ])  # fmt: skip
    assert np.percentile(blur, 95) <= MAX_BLUR_PX
    assert np.percentile(nominal, 95) > 2 * MAX_BLUR_PX
    assert np.median(blur) < 0.5 * np.median(nominal)
