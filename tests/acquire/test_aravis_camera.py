"""Backend ``aravis`` against Aravis's own fake GigE Vision camera on the loopback interface.

``arv-fake-gv-camera-0.8`` (Debian ``aravis-tools``) answers GVCP on 127.0.0.1:3956 and streams
GVSP like a real camera; ``-r`` drops that many packets per thousand. Its frame ids start at
65401, so the 16-bit block-id wrap comes after 135 frames. The camera is opened by its address:
discovery by id may pick another interface of a machine for the stream.
"""

import fcntl
import itertools
import queue
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from statistics import median
from typing import Any

import pytest

from lbds.acquire.aravis_camera import AravisCamera
from lbds.acquire.camera_common import FrameIdTracker
from lbds.acquire.device import Sample, host_now_ns
from lbds.acquire.recorder import DeviceReader
from lbds.schemas import topics
from lbds.schemas.errors import ConfigError, DeviceError

FAKE_CAMERA = shutil.which("arv-fake-gv-camera-0.8")
SERIAL = "LBDS"
GVCP_PORT = 3956
LOCK_FILE = f"{tempfile.gettempdir()}/lbds-arv-fake-gv-camera.lock"
INSTALL = "run .ci/install-system-packages and pip install 'lbds[aravis]'"


def _aravis_missing() -> str | None:
    try:
        import gi

        gi.require_version("Aravis", "0.8")
        from gi.repository import Aravis  # noqa: F401
    except (ImportError, ValueError) as err:
        return f"Aravis 0.8 / PyGObject not installed ({err}): {INSTALL}"
    if FAKE_CAMERA is None:
        return f"arv-fake-gv-camera-0.8 not found (Debian aravis-tools): {INSTALL}"
    return None


MISSING = _aravis_missing()
needs_aravis = pytest.mark.skipif(MISSING is not None, reason=MISSING or "")

FakeCamera = Callable[..., subprocess.Popen[bytes]]


def _gvcp_port_free() -> bool:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        try:
            probe.bind(("127.0.0.1", GVCP_PORT))
        except OSError:
            return False
    return True


@pytest.fixture
def fake_camera() -> Iterator[FakeCamera]:
    """Start ``arv-fake-gv-camera-0.8`` on 127.0.0.1.

    It owns UDP port 3956 (and does not exit when it cannot bind it), so one runs at a time on
    the machine: a lock file serialises test runs that overlap, and the port must be free.
    """
    processes: list[subprocess.Popen[bytes]] = []
    with open(LOCK_FILE, "a") as lock:
        deadline = time.monotonic() + 300.0
        while True:
            try:
                fcntl.flock(lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
                break
            except BlockingIOError:
                if time.monotonic() > deadline:
                    pytest.fail(f"{LOCK_FILE} stayed locked for 5 minutes")
                time.sleep(0.2)

        def start(*, lost_per_thousand: int = 0) -> subprocess.Popen[bytes]:
            from gi.repository import Aravis, GLib

            assert FAKE_CAMERA is not None
            free_by = time.monotonic() + 10.0
            while not _gvcp_port_free():
                if time.monotonic() > free_by:
                    pytest.fail(f"UDP 127.0.0.1:{GVCP_PORT} is taken (another GigE Vision device?)")
                time.sleep(0.1)
            args = [FAKE_CAMERA, "-i", "127.0.0.1", "-s", SERIAL]
            if lost_per_thousand:
                args += ["-r", str(lost_per_thousand)]
            process = subprocess.Popen(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            processes.append(process)
            answer_by = time.monotonic() + 10.0
            while time.monotonic() < answer_by:
                if process.poll() is not None:
                    pytest.fail(f"arv-fake-gv-camera-0.8 exited with status {process.returncode}")
                try:
                    Aravis.Camera.new("127.0.0.1")  # it answers: ready
                    return process
                except GLib.Error:
                    time.sleep(0.1)
            pytest.fail("arv-fake-gv-camera-0.8 did not answer on 127.0.0.1 within 10 s")

        try:
            yield start
        finally:
            for process in processes:
                if process.poll() is None:
                    process.send_signal(signal.SIGTERM)
                    try:
                        process.wait(timeout=5.0)
                    except subprocess.TimeoutExpired:
                        process.kill()
                        process.wait()


def _record(camera: AravisCamera, seconds: float) -> list[Sample]:
    samples: list[Sample] = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        samples.extend(camera.read(0.05))
    return samples


def _infos(samples: list[Sample]) -> list[dict[str, Any]]:
    return [s.message for s in samples if s.topic == topics.CAMERA_INFO]


def _camera(**settings: Any) -> AravisCamera:
    config: dict[str, Any] = {"device": "127.0.0.1", "roi": [0, 0, 320, 240], "buffers": 32}
    return AravisCamera("camera", config | settings)


def _next_ids(first: int, count: int) -> list[int]:
    """GigE Vision block ids: 16-bit, 0 skipped."""
    ids = [first]
    while len(ids) < count:
        ids.append(ids[-1] % 65535 + 1)
    return ids


# --- with the fake camera ----------------------------------------------------------------------


@needs_aravis
def test_free_run_at_20_hz_has_camera_and_host_times(fake_camera: FakeCamera) -> None:
    fake_camera()
    camera = _camera(frame_rate_hz=20.0, exposure_s=0.005, gain_db=1.0, packet_resend=False)
    camera.open()
    try:
        samples = _record(camera, 2.0)
    finally:
        camera.close()
    infos = _infos(samples)
    images = [s for s in samples if s.topic == topics.CAMERA_IMAGE]
    assert 30 <= len(infos) <= 42, len(infos)
    assert len(images) == len(infos)

    ids = [m["frame_id"] for m in infos]
    assert ids == _next_ids(ids[0], len(ids))
    assert camera.counters.device_lost == 0
    assert camera.counters.incomplete_frames == 0
    assert camera.counters.samples == len(infos)

    stamps = [m["device_timestamp"] for m in infos]
    steps = [b - a for a, b in itertools.pairwise(stamps)]
    assert all(step > 0 for step in steps)
    # The fake stamps a frame when its thread wakes on the period's grid; a busy machine delays
    # some wake-ups (and may skip a slot), so the typical step is the test, not the mean.
    assert median(steps) == pytest.approx(50e6, rel=0.03)

    now = host_now_ns()
    for sample in samples:
        assert abs(now - sample.host_ns) < 3_000_000_000  # CLOCK_REALTIME, like host_now_ns
    assert abs(now - samples[-1].host_ns) < 1_000_000_000
    for image, info in zip(
        images, [s for s in samples if s.topic == topics.CAMERA_INFO], strict=True
    ):
        assert image.host_ns == info.host_ns == info.message["system_timestamp_ns"]
        assert image.device_ns == info.device_ns == info.message["device_timestamp"]
        assert image.sequence == info.sequence == info.message["frame_id"]
        assert image.message["encoding"] == "mono8"
        assert (image.message["width"], image.message["height"]) == (320, 240)
        assert len(image.message["data"]) == 320 * 240
    first = infos[0]
    assert first["timestamp_tick_hz"] == 1_000_000_000
    assert first["exposure_s"] == pytest.approx(0.005)
    assert first["gain_db"] == pytest.approx(1.0)
    assert first["frame_rate_hz"] == pytest.approx(20.0)
    assert first["trigger_mode"] == "free_run"
    assert first["pixel_format"] == "Mono8"
    assert not any(m["incomplete"] for m in infos)


@needs_aravis
def test_an_exposure_change_is_written_and_frames_say_when_it_applies(
    fake_camera: FakeCamera,
) -> None:
    """ExposureTime/Gain through Aravis (lbds record --adaptive-exposure): the camera's ranges in
    the rig record, the value it took, and each frame's exposure in its frame info."""
    fake_camera()
    camera = _camera(frame_rate_hz=20.0, exposure_s=0.010, gain_db=1.0)
    camera.open()
    try:
        before = _infos(_record(camera, 0.6))
        assert camera.set_exposure(0.004, gain_db=6.0) == (pytest.approx(0.004), 6.0)
        after = _infos(_record(camera, 0.6))
        assert camera.set_exposure(100.0)[0] == camera.describe()["exposure_range_s"][1]
        record = camera.describe()
    finally:
        camera.close()
    low, high = record["exposure_range_s"]
    assert 0 < low < 0.004 < 0.010 < high
    assert record["gain_range_db"][0] <= 6.0 <= record["gain_range_db"][1]
    assert record["exposure_s"] == pytest.approx(0.010)  # the rig file's, as at open
    assert all(m["exposure_s"] == pytest.approx(0.010) for m in before)
    # the next frame was exposing when the change came; from the second one on it applies
    assert [m["exposure_s"] for m in after[:3]] == pytest.approx([0.010, 0.004, 0.004])
    assert [m["gain_db"] for m in after[:3]] == pytest.approx([1.0, 6.0, 6.0])
    assert all(m["exposure_s"] == pytest.approx(0.004) for m in after[1:])


@needs_aravis
def test_block_id_wrap_is_not_loss(fake_camera: FakeCamera) -> None:
    fake_camera()
    camera = _camera(frame_rate_hz=100.0, packet_resend=False)
    camera.open()
    try:
        infos = _infos(_record(camera, 2.0))
    finally:
        camera.close()
    ids = [m["frame_id"] for m in infos]
    assert 65535 in ids and 1 in ids  # started at 65401, wrapped
    assert 0 not in ids
    assert ids == _next_ids(ids[0], len(ids))
    assert camera.counters.device_lost == 0


@needs_aravis
def test_describe_reports_the_fake_camera(fake_camera: FakeCamera) -> None:
    fake_camera()
    camera = AravisCamera("camera", {"device": f"Aravis-Fake-{SERIAL}", "roi": [8, 4, 64, 48]})
    assert camera.describe() == {
        "backend": "aravis",
        "device": f"Aravis-Fake-{SERIAL}",
        "roi": [8, 4, 64, 48],
    }
    camera.open()  # by id: control works whatever interface discovery picked
    try:
        record = camera.describe()
    finally:
        camera.close()
    assert record["vendor"] == "Aravis"
    assert record["model"] == "Fake"
    assert record["serial_number"] == SERIAL
    assert record["interface"] == "GigE Vision"
    assert record["address"] == "127.0.0.1"
    assert record["firmware"]  # the fake has DeviceVersion (the Aravis version)
    assert record["pixel_format"] == "Mono8"
    assert record["roi"] == [8, 4, 64, 48]
    assert record["timestamp_tick_hz"] == 1_000_000_000
    assert record["device_timestamp_tick_hz"] == 1_000_000_000
    assert record["trigger_mode"] == "free_run"
    assert record["nominal_frame_rate_hz"] > 0


@needs_aravis
@pytest.mark.parametrize("packet_resend", [False, True])
def test_lost_packets_are_counted_not_fatal(fake_camera: FakeCamera, packet_resend: bool) -> None:
    fake_camera(lost_per_thousand=5)  # 0.5 % of packets: about 1 frame in 4 incomplete
    camera = _camera(frame_rate_hz=20.0, packet_resend=packet_resend)
    camera.open()
    try:
        infos = _infos(_record(camera, 2.0))
    finally:
        camera.close()
    counters = camera.counters
    assert counters.incomplete_frames > 0
    assert counters.samples == len(infos) > 10
    assert counters.device_lost <= counters.incomplete_frames  # no wrap or stale-id artefacts
    for info in infos:
        assert info["incomplete"] == (info["missing_packets"] > 0)
    ids = [m["frame_id"] for m in infos]
    stamps = [m["device_timestamp"] for m in infos]
    assert len(set(ids)) == len(ids)
    assert stamps == sorted(stamps)


@needs_aravis
def test_a_vanished_camera_raises_device_error(fake_camera: FakeCamera) -> None:
    process = fake_camera()
    camera = _camera(frame_rate_hz=20.0, lost_after_s=0.5)
    camera.open()
    try:
        assert _infos(_record(camera, 0.5))
        process.kill()
        process.wait()
        start = time.monotonic()
        with pytest.raises(DeviceError, match="lost"):
            while time.monotonic() - start < 5.0:
                camera.read(0.1)
        assert time.monotonic() - start < 2.0
    finally:
        began = time.monotonic()
        camera.close()
        assert time.monotonic() - began < 2.0  # no control calls to a camera that is gone
    camera.close()


@needs_aravis
def test_a_triggered_camera_may_stay_silent(fake_camera: FakeCamera) -> None:
    fake_camera()  # nothing drives Line0 of the fake: no frames
    camera = _camera(trigger="hardware", trigger_source="Line0", lost_after_s=0.3)
    camera.open()
    try:
        assert _record(camera, 0.8) == []
        record = camera.describe()
    finally:
        camera.close()
    assert record["trigger_mode"] == "hardware"
    assert record["trigger_source"] == "Line0"
    assert record["nominal_frame_rate_hz"] == 0.0


@needs_aravis
def test_unknown_device_is_a_clear_device_error(fake_camera: FakeCamera) -> None:
    fake_camera()
    camera = AravisCamera("camera", {"device": "Nobody-Nothing-0"})
    with pytest.raises(DeviceError) as caught:
        camera.open()
    message = str(caught.value)
    assert "'Nobody-Nothing-0'" in message
    assert f"Aravis-Fake-{SERIAL}" in message  # what was found instead
    assert "\n" not in message
    camera.close()


@needs_aravis
def test_a_pixel_format_the_camera_lacks_is_a_config_error(fake_camera: FakeCamera) -> None:
    fake_camera()
    camera = _camera(pixel_format="BGR8")
    with pytest.raises(ConfigError, match=r"offers .*Mono8"):
        camera.open()
    camera.close()


# --- without a camera --------------------------------------------------------------------------


def test_missing_aravis_names_the_install_script(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setitem(sys.modules, "gi", None)
    with pytest.raises(DeviceError, match=r"\.ci/install-system-packages.*lbds\[aravis\]"):
        AravisCamera("camera", {}).open()


@pytest.mark.parametrize(
    ("settings", "match"),
    [
        ({"pixel_format": "Mono16"}, "pixel format 'Mono16'"),
        ({"roi": [0, 0, 0, 10]}, "roi"),
        ({"exposure_s": -1}, "exposure_s"),
        ({"trigger": "software"}, "trigger"),
        ({"buffers": 1}, "buffers"),
    ],
)
def test_bad_settings_are_config_errors(settings: dict[str, Any], match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        AravisCamera("camera", settings)


def test_frame_id_tracker_counts_gaps_across_the_16_bit_wrap() -> None:
    tracker = FrameIdTracker(bits=16, zero_invalid=True)
    gaps = [tracker.update(i) for i in (65533, 65534, 65535, 1, 2, 4, 65535 - 1)]
    assert gaps == [0, 0, 0, 0, 0, 1, 0]  # the last: a step back is a reset, not loss
    assert tracker.resets == 1
    tracker = FrameIdTracker(bits=16, zero_invalid=True)
    assert [tracker.update(i) for i in (65534, 2)] == [0, 2]  # 65535 and 1 missing
    assert tracker.ahead(3) and not tracker.ahead(2) and not tracker.ahead(1)
    assert tracker.update(70000) == 0  # a 64-bit id: the tracker widens (a new counter)
    assert tracker.update(70003) == 2


def test_frame_id_tracker_64_bit() -> None:
    tracker = FrameIdTracker()
    assert [tracker.update(i) for i in (1, 2, 3, 7, 8)] == [0, 0, 0, 3, 0]
    assert tracker.update(8) == 0 and tracker.resets == 1


@needs_aravis
def test_a_restarted_camera_is_recording_again_within_a_second(fake_camera: FakeCamera) -> None:
    """The recorder's reader reopens a camera that went away once it answers again."""
    process = fake_camera()
    camera = _camera(frame_rate_hz=20.0, lost_after_s=0.5)
    sink: queue.Queue[Sample] = queue.Queue()
    stop = threading.Event()
    reader = DeviceReader(camera, sink, stop)

    def first_info(within_s: float) -> Sample | None:
        deadline = time.monotonic() + within_s
        while time.monotonic() < deadline:
            try:
                sample = sink.get(timeout=0.01)
            except queue.Empty:
                continue
            if sample.topic == topics.CAMERA_INFO:
                return sample
        return None

    reader.start()
    try:
        assert first_info(10.0) is not None
        process.kill()
        process.wait()
        deadline = time.monotonic() + 5.0
        while reader.state != "reopening" and time.monotonic() < deadline:
            time.sleep(0.01)
        assert reader.state == "reopening" and reader.reopened == 1
        fake_camera()  # returns once the new camera answers
        answered = time.monotonic()
        while not sink.empty():  # what came before it went away
            sink.get_nowait()
        assert first_info(5.0) is not None
        took = time.monotonic() - answered
        assert took < 1.0, took  # measured 0.19-0.20 s
        assert reader.state == "recording" and reader.reopened == 1
        assert camera.counters.device_lost == 0  # the new camera's ids start afresh: no gap
    finally:
        stop.set()
        reader.join(timeout=5.0)
