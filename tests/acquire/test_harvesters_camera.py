"""Backend ``harvesters`` against viky.cti, the GenTL producer shipped in the ``genicam`` wheel."""

import time
from pathlib import Path
from typing import Any

import pytest

from lbds.acquire.device import Sample
from lbds.acquire.harvesters_camera import HarvestersCamera
from lbds.schemas import topics
from lbds.schemas.errors import ConfigError, DeviceError

genicam = pytest.importorskip("genicam", reason="pip install 'lbds[harvesters]'")
pytest.importorskip("harvesters", reason="pip install 'lbds[harvesters]'")
VIKY = Path(genicam.__file__).with_name("viky.cti")
pytestmark = pytest.mark.skipif(not VIKY.exists(), reason="this genicam wheel has no viky.cti")


def _record(camera: HarvestersCamera, seconds: float) -> list[Sample]:
    samples: list[Sample] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        samples.extend(camera.read(0.05))
    return samples


def _camera(**settings: Any) -> HarvestersCamera:
    return HarvestersCamera("camera", {"cti": str(VIKY), "device": "1"} | settings)


def test_frames_from_a_gentl_producer() -> None:
    camera = _camera(pixel_format="Mono8", roi=[0, 0, 320, 240], frame_rate_hz=20.0)
    camera.open()
    try:
        samples = _record(camera, 1.0)
        record = camera.describe()
    finally:
        camera.close()
    camera.close()
    infos = [s.message for s in samples if s.topic == topics.CAMERA_INFO]
    images = [s.message for s in samples if s.topic == topics.CAMERA_IMAGE]
    assert 15 <= len(infos) == len(images) <= 25
    ids = [m["frame_id"] for m in infos]
    assert ids == list(range(ids[0], ids[0] + len(ids)))
    assert camera.counters.device_lost == 0 and camera.counters.samples == len(infos)
    assert all(len(m["data"]) == 320 * 240 and m["encoding"] == "mono8" for m in images)
    # viky has no timestamps: device time is host time, tick rate 0
    assert all(m["timestamp_tick_hz"] == 0 for m in infos)
    assert samples[0].device_ns == samples[0].host_ns
    assert record["model"] == "Viky" and record["serial_number"] == "1"
    assert record["roi"] == [0, 0, 320, 240] and record["nominal_frame_rate_hz"] == 20.0


def test_unknown_device_lists_what_the_producer_has() -> None:
    with pytest.raises(DeviceError, match=r"no device 'nope'; found: VikyTL_DEV_red"):
        _camera(device="nope").open()


def test_missing_features_and_formats_are_config_errors() -> None:
    with pytest.raises(ConfigError, match="ExposureTime"):
        _camera(exposure_s=0.01).open()
    with pytest.raises(ConfigError, match="offers"):
        _camera(pixel_format="BayerRG8").open()


def test_no_producer_is_a_device_error(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.delenv("GENICAM_GENTL64_PATH", raising=False)
    with pytest.raises(DeviceError, match="GENICAM_GENTL64_PATH"):
        HarvestersCamera("camera", {}).open()


class _Node:
    def __init__(self, value: float, low: float, high: float) -> None:
        self.value, self.min, self.max = value, low, high


def test_an_exposure_change_goes_to_the_node_map_within_its_limits() -> None:
    """ExposureTime/Gain through Harvesters' node map (viky has neither: a stand-in map with
    GenApi's value/min/max), and the frame-exposure schedule it feeds."""
    from lbds.acquire.camera_common import ExposureSchedule

    class NodeMap:
        ExposureTime = _Node(10_000.0, 20.0, 1_000_000.0)  # µs
        Gain = _Node(1.0, 0.0, 12.0)

    class Acquirer:
        class remote_device:  # noqa: N801  (Harvesters' attribute name)
            node_map = NodeMap()

    camera = _camera()
    camera._acquirer = Acquirer()
    camera._state = camera._read_state(NodeMap())
    assert camera._state["exposure_range_s"] == [pytest.approx(2e-5), pytest.approx(1.0)]
    assert camera._state["gain_range_db"] == [0.0, 12.0]
    camera._schedule = ExposureSchedule(0.010, 1.0, latency_frames=1)
    assert camera.set_exposure(0.004, gain_db=30.0) == (pytest.approx(0.004), 12.0)
    assert NodeMap.ExposureTime.value == pytest.approx(4000.0)
    assert camera._schedule.next_frame() == (pytest.approx(0.004), 12.0)
    camera._acquirer = None  # nothing to close


def test_a_camera_without_exposure_time_cannot_adapt() -> None:
    camera = _camera(pixel_format="Mono8", roi=[0, 0, 320, 240], frame_rate_hz=20.0)
    camera.open()
    try:
        record = camera.describe()
        with pytest.raises(ConfigError, match="no ExposureTime to set"):
            camera.set_exposure(0.004)
    finally:
        camera.close()
    assert record["exposure_range_s"] is None and record["gain_range_db"] is None
