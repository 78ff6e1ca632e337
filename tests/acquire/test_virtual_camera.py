"""The demo's camera: a virtual run served over TCP on 127.0.0.1, read by ``virtual_camera``."""

import socket
import threading
import time
from statistics import median

import numpy as np
import pytest

from lbds.acquire.device import Sample, create, host_now_ns, ticks_to_ns
from lbds.acquire.virtual_camera import (
    HEADER,
    FrameHeader,
    VirtualCamera,
    VirtualCameraServer,
    frame_headers,
)
from lbds.acquire.virtual_rig.runs import VirtualRun, build_run
from lbds.acquire.virtual_rig.scenarios import scenario
from lbds.acquire.virtual_rig.simulate import rendered_frames
from lbds.schemas import topics
from lbds.schemas.errors import ConfigError, DeviceError


@pytest.fixture(scope="module")
def run() -> VirtualRun:
    """3 s of SensoRHex at 8 cm/s: about 40 frames at the camera's true 14 fps."""
    return build_run(scenario("sensorhex-08", duration_s=3.0), seed=5)


def _camera(port: int) -> VirtualCamera:
    camera = create("camera", {"backend": "virtual_camera", "port": port})
    assert isinstance(camera, VirtualCamera)
    return camera


def _read_until(camera: VirtualCamera, *, frames: int, within_s: float) -> list[Sample]:
    samples: list[Sample] = []
    end = time.monotonic() + within_s
    while time.monotonic() < end and not camera.finished:
        samples.extend(camera.read(0.1))
        if len(samples) >= 2 * frames:
            break
    return samples


def test_a_whole_run_arrives_in_real_time(run: VirtualRun) -> None:
    with VirtualCameraServer(run, prefetch=64) as server:
        server.late_limit_s = 10.0  # a busy test machine's hiccup must not drop a frame here
        assert server.wait_prefetched(60.0)  # every frame rendered: pacing is exact
        camera = _camera(server.port)
        camera.open()
        try:
            samples = _read_until(camera, frames=len(run.exposures) + 1, within_s=15.0)
            assert camera.finished
            assert camera.read(0.05) == []  # after the end message: no error, no frames
        finally:
            camera.close()
        sent = server.sent
        assert server.finished and server.dropped == 0

    infos = [s for s in samples if s.topic == topics.CAMERA_INFO]
    images = [s for s in samples if s.topic == topics.CAMERA_IMAGE]
    assert len(infos) == len(images) == len(sent) == len(run.exposures) >= 38
    assert [s.message["frame_id"] for s in infos] == list(range(1, len(infos) + 1))
    assert camera.counters.device_lost == 0 and camera.counters.samples == len(infos)
    assert [s.message["device_timestamp"] for s in infos] == [h.device_timestamp for h in sent]
    assert sent == frame_headers(run)

    cam = run.scenario.camera
    for image, info in zip(images, infos, strict=True):
        assert image.host_ns == info.host_ns == info.message["system_timestamp_ns"]
        ticks = info.message["device_timestamp"]
        assert image.device_ns == info.device_ns == ticks_to_ns(ticks, cam.tick_hz)
        assert image.sequence == info.sequence == info.message["frame_id"]
        assert (image.message["width"], image.message["height"]) == (cam.width, cam.height)
        assert image.message["encoding"] == "mono8"
        assert info.message["timestamp_tick_hz"] == cam.tick_hz
        assert info.message["frame_rate_hz"] == cam.nominal_fps
        assert info.message["exposure_s"] == cam.exposure_s
        assert info.message["trigger_mode"] == "free_run"
        assert info.message["pixel_format"] == "Mono8"
        assert not info.message["incomplete"]
    first_rendered, _blur, _sharp = next(iter(rendered_frames(run, workers=1)))
    assert images[0].message["data"] == first_rendered

    # Host stamps: CLOCK_REALTIME, spaced like the frames' exposure ends.
    assert abs(host_now_ns() - infos[-1].host_ns) < 2_000_000_000
    # Judged against a line fit, so one late first frame on a busy machine does not shift them all.
    host = np.array([s.host_ns / 1e9 for s in infos])
    ends = np.array([e.end_s for e in run.exposures])
    slope, intercept = np.polyfit(ends - ends[0], host - host[0], 1)
    assert abs(slope - 1) < 0.01  # paced in real time
    errors = host - host[0] - (slope * (ends - ends[0]) + intercept)
    # 1.2 MB a frame through TCP on a shared 2-core runner: tens of ms of jitter are normal.
    assert median(abs(errors)) < 0.030
    assert max(abs(errors)) < 0.250  # scheduling hiccups of a loaded machine


def test_a_dropped_connection_is_a_device_error_and_reopening_counts_the_gap(
    run: VirtualRun,
) -> None:
    with VirtualCameraServer(run, prefetch=16) as server:
        assert server.wait_prefetched(60.0)
        camera = _camera(server.port)
        camera.open()
        first = _read_until(camera, frames=3, within_s=5.0)
        camera.close()  # the host goes away; the camera runs on
        time.sleep(0.4)
        camera.open()
        second = _read_until(camera, frames=2, within_s=5.0)
        server.stop()  # the camera vanishes
        with pytest.raises(DeviceError, match=r"closed the connection|connection lost"):
            for _ in range(50):
                camera.read(0.1)
        camera.close()
        camera.close()
    ids = [s.message["frame_id"] for s in first + second if s.topic == topics.CAMERA_INFO]
    assert ids == sorted(ids) and ids[0] == 1
    gap = camera.counters.device_lost
    assert gap >= 3  # 0.4 s at 14 fps went by unread (the server dropped them or sent them nowhere)
    assert server.dropped >= 1
    assert len(ids) + gap == ids[-1]


def test_garbage_on_the_wire_is_a_device_error() -> None:
    with socket.create_server(("127.0.0.1", 0)) as listener:
        port = listener.getsockname()[1]

        def serve() -> None:
            conn, _ = listener.accept()
            with conn:
                conn.sendall(b"HTTP/1.1 200 OK\r\n" + bytes(HEADER.size))
                time.sleep(0.3)

        thread = threading.Thread(target=serve, daemon=True)
        thread.start()
        camera = _camera(port)
        camera.open()
        with pytest.raises(DeviceError, match="out of step"):
            camera.read(2.0)
        assert camera.counters.malformed == 1
        camera.close()
        thread.join()


def test_header_round_trip() -> None:
    header = FrameHeader(7, 123_456_789_012, 1_000_000_000, 1280, 960, 0.03, 1.5, 15.0,
                         "hardware", "Mono8", 1280 * 960)  # fmt: skip
    packed = header.pack()
    assert len(packed) == HEADER.size
    assert FrameHeader.unpack(packed) == header
    with pytest.raises(ValueError, match="not a virtual-camera header"):
        FrameHeader.unpack(b"XXXX" + packed[4:])


def test_no_server_is_a_device_error_and_no_port_a_config_error() -> None:
    with socket.socket() as unused:
        unused.bind(("127.0.0.1", 0))
        port = unused.getsockname()[1]
    with pytest.raises(DeviceError, match=f"no virtual camera at 127.0.0.1:{port}"):
        _camera(port).open()
    with pytest.raises(ConfigError, match="port"):
        create("camera", {"backend": "virtual_camera"})
    with pytest.raises(DeviceError, match="not open"):
        _camera(port).read(0.0)


def test_an_exposure_set_over_the_link_is_rendered_and_reported(run: VirtualRun) -> None:
    """GenICam's ExposureTime/Gain on the virtual camera: frames rendered after a setting arrives
    take it, their headers (so their frame info) say so, and their brightness follows."""
    with VirtualCameraServer(run, prefetch=12, refresh_ahead=2) as server:
        server.late_limit_s = 10.0
        assert server.wait_prefetched(60.0)
        camera = _camera(server.port)
        camera.open()
        try:
            first = _read_until(camera, frames=4, within_s=10.0)
            assert camera.set_exposure(0.005) == (0.005, None)  # 1/6 of the light
            second = _read_until(camera, frames=12, within_s=10.0)
            assert camera.set_exposure(0.005, gain_db=20 * np.log10(6.0))[0] == 0.005
            third = _read_until(camera, frames=12, within_s=10.0)
            assert camera.set_exposure(1.0, gain_db=99.0) == (0.0627, 24.0)  # the ranges
            deadline = time.monotonic() + 5.0
            while len(server.settings) < 3 and time.monotonic() < deadline:
                time.sleep(0.01)  # the last setting is on its way to the server
        finally:
            camera.close()
        settings = server.settings
    assert [s[1:3] for s in settings] == [
        (0.005, 0.0),
        (0.005, pytest.approx(15.563, abs=1e-3)),
        (pytest.approx(0.0627, abs=1e-3), 24.0),
    ]
    infos = [s.message for s in first + second + third if s.topic == topics.CAMERA_INFO]
    images = [s.message for s in first + second + third if s.topic == topics.CAMERA_IMAGE]
    by_id = {h.frame_id: h for h in server.sent}
    assert all(m["exposure_s"] == by_id[m["frame_id"]].exposure_s for m in infos)
    head = settings[0][3]  # the next frame to send when the first setting arrived
    exposures = [(m["frame_id"] - 1, m["exposure_s"], m["gain_db"]) for m in infos]
    assert all(e == 0.030 for i, e, _ in exposures if i < head)
    # reached within the render-ahead of 2 frames plus the frames in flight (2 for one worker)
    switched = [i for i, e, g in exposures if e == 0.005 and g == 0.0]
    assert switched and switched[0] <= head + 4
    brightness = {
        i: float(np.mean(np.frombuffer(m["data"], np.uint8))) for i, m in enumerate(images)
    }
    dim = [brightness[i] for i, e, g in exposures if e == 0.005 and g == 0.0]
    bright = [brightness[i] for i, e, _ in exposures if e == 0.030]
    compensated = [brightness[i] for i, e, g in exposures if e == 0.005 and g > 15]
    assert dim and bright and compensated
    assert np.mean(dim) / np.mean(bright) == pytest.approx(1 / 6, rel=0.15)
    assert np.mean(compensated) / np.mean(bright) == pytest.approx(1.0, rel=0.15)
