"""``lbds view``: its data access, API and CLI, and the page in a real (headless) Chromium.

The browser tests use Debian's ``chromium`` through Playwright (no browser download). Without it
they skip with the reason locally; under ``CI=true`` they fail.
"""

import importlib.util
import json
import os
import shutil
import subprocess
import sys
import urllib.error
import urllib.request
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from lbds.schemas.errors import LbdsError
from lbds.schemas.recording.reader import Recording
from lbds.schemas.recording.streams import read_sensor_streams
from lbds.schemas.topics import CAMERA_IMAGE, META_RUN
from lbds.tools.viewer import BackgroundViewer, open_source
from lbds.tools.viewer.imaging import detect_corners
from lbds.tools.viewer.series import (
    MAX_POINTS,
    minmax_downsample,
    nearest_frame,
    spread_duplicates,
)

LBDS = str(Path(sys.executable).with_name("lbds"))
CHROMIUM = Path("/usr/bin/chromium")
REPO = Path(__file__).resolve().parents[2]
SPAN_JS = (
    "(e => Number(e.dataset.xmax) - Number(e.dataset.xmin))(document.getElementById('chart-angle'))"
)


def _helpers() -> Any:
    spec = importlib.util.spec_from_file_location(
        "viewer_data", Path(__file__).with_name("viewer_data.py")
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


data = _helpers()


# --- fixtures --------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def recording(robot_run: Any, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The simulated run, alone in a folder (no sync result beside it)."""
    path = tmp_path_factory.mktemp("view-raw") / "run.mcap"
    path.symlink_to(robot_run.recording)
    return path


@pytest.fixture(scope="module")
def synced(robot_run: Any, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The simulated run with a sync result carrying the true clocks beside it."""
    path = tmp_path_factory.mktemp("view-sync") / "run.mcap"
    path.symlink_to(robot_run.recording)
    data.sync_from_truth(robot_run.truth, path.with_name("run.sync.json"))
    return path


@pytest.fixture(scope="module")
def split(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    path = tmp_path_factory.mktemp("view-split") / "SensoRHex.h5"
    return path, data.write_split(path)


def _camera_windows(path: Path) -> np.ndarray:
    """(N, 2) exposure windows from the camera stamps: each ends when its frame was received."""
    with Recording(path) as rec:
        origin = int(rec.metadata()[META_RUN]["time_origin_ns"])
        info = read_sensor_streams(rec).camera
    assert info is not None
    received = (info.log_time_ns.astype(np.int64) - origin) / 1e9
    return np.stack([received - info.exposure_s, received], axis=1)


def _image(path: Path, index: int) -> np.ndarray:
    with Recording(path) as rec:
        for k, item in enumerate(rec.messages([CAMERA_IMAGE])):
            if k == index:
                msg = item.message
                return np.frombuffer(bytes(msg.data), np.uint8).reshape(msg.height, msg.width)
    raise AssertionError(f"no frame {index}")


def _get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=30) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as err:
        return err.code, err.read()


# --- pure functions --------------------------------------------------------------------------


def test_minmax_downsample_keeps_every_extreme_within_the_budget() -> None:
    rng = np.random.default_rng(1)
    t = np.sort(rng.uniform(0, 100, 200_000))
    values = np.cumsum(rng.normal(size=(t.size, 3)), axis=0)
    values[123_456, 1] = 1e6  # a spike must survive
    out_t, (out_v,) = minmax_downsample(t, [values], 20.0, 80.0, 500)
    assert out_t.size <= 2 * 500 + 2 and np.all(np.diff(out_t) >= 0)
    assert np.isin(out_t, t).all()
    inside = (t >= 20.0) & (t <= 80.0)
    np.testing.assert_array_equal(out_v[1:-1].max(0), values[inside].max(0))
    np.testing.assert_array_equal(out_v[1:-1].min(0), values[inside].min(0))
    few_t, (few_v,) = minmax_downsample(t[:50], [values[:50]], 0.0, 100.0, 500)
    np.testing.assert_array_equal(few_t, t[:50])
    np.testing.assert_array_equal(few_v, values[:50])  # raw samples when they fit


def test_spread_duplicates_makes_quantised_stamps_increasing() -> None:
    tick = 0.0065536
    t = np.array([0, 0, 0, 1, 1, 2, 3, 3], float) * tick
    spread = spread_duplicates(t)
    assert np.all(np.diff(spread) > 0)
    np.testing.assert_allclose(spread[[0, 3, 5, 6]], t[[0, 3, 5, 6]])
    np.testing.assert_allclose(spread[1:3], [tick / 3, 2 * tick / 3])


def test_nearest_frame_is_the_window_holding_the_instant() -> None:
    windows = np.array([[0.0, 0.03], [0.066, 0.096], [0.133, 0.163]])
    assert [nearest_frame(windows, t) for t in (0.0, 0.031, 0.07, 0.1, 0.2)] == [0, 0, 1, 1, 2]


# --- data access, API, CLI -------------------------------------------------------------------


def test_recording_without_sync_uses_the_camera_stamps(recording: Path) -> None:
    source = open_source(recording)
    try:
        sequence = source.sequence("")
        np.testing.assert_allclose(sequence.exposure, _camera_windows(recording), atol=1e-9)
        assert set(sequence.streams) == {"fog", "imu", "mocap"}
        for stream in sequence.streams.values():
            assert np.all(np.diff(stream.t) > 0)
        assert any("lbds sync" in note for note in source.notes)
        assert source.psf("", 3) is None
        np.testing.assert_array_equal(source.image("", 7, "blurred"), _image(recording, 7))
    finally:
        source.close()


def test_recording_with_sync_has_the_true_exposures_and_psfs(synced: Path, robot_run: Any) -> None:
    source = open_source(synced)
    try:
        sequence = source.sequence("")
        truth = np.array([f["t_exposure_s"] for f in robot_run.truth["frames"]])
        np.testing.assert_allclose(sequence.exposure, truth, atol=1e-6)
        blur = []
        for i in range(sequence.frames):
            psf = source.psf("", i)
            assert psf is not None
            np.testing.assert_allclose(psf.kernels.sum(axis=(2, 3)), 1.0, atol=1e-5)
            blur.append(psf.blur_px)
        true_blur = [f["blur_px"] for f in robot_run.truth["frames"]]
        # rotation-only PSFs from the FOG follow the true blur (which adds translation)
        assert np.corrcoef(blur, true_blur)[0, 1] > 0.9
    finally:
        source.close()


def test_api_series_frames_corners_and_errors(recording: Path) -> None:
    with BackgroundViewer(recording) as viewer:
        status, body = _get(viewer.url + "api/sequence")
        info = json.loads(body)
        assert status == 200 and info["frames"] == len(_camera_windows(recording))
        t0, t1 = info["t_range"]
        status, body = _get(viewer.url + f"api/series?t0={t0}&t1={t1}&width=5000")
        charts = json.loads(body)["charts"]
        assert [c["id"] for c in charts] == ["angle", "rate"]
        for chart in charts:
            assert len(chart["data"]) == 1 + 9 and len(chart["data"][0]) <= MAX_POINTS + 6
        status, png = _get(viewer.url + "api/frame?i=4")
        decoded = cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_UNCHANGED)
        np.testing.assert_array_equal(decoded, _image(recording, 4))
        status, body = _get(viewer.url + "api/corners?i=4&method=fast")
        corners = json.loads(body)
        expected = detect_corners(_image(recording, 4), "fast")
        assert status == 200 and len(corners["detected"]) == len(expected) > 0
        status, body = _get(viewer.url + "api/frame?i=100000")
        assert status == 404 and "out of range" in json.loads(body)["error"]
        status, body = _get(viewer.url + "api/corners?i=1&method=sift")
        assert status == 400 and "harris" in json.loads(body)["error"]
        for width in ("0", "-5", "99999"):
            for api in ("frame?i=1&", f"series?t0={t0}&t1={t1}&"):
                status, body = _get(viewer.url + f"api/{api}width={width}")
                assert status == 400 and "width=" in json.loads(body)["error"], (api, width)


def _lbds(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([LBDS, *args], capture_output=True, text=True, timeout=120)


def test_view_of_a_missing_or_broken_file_fails_in_one_line(robot_run: Any, tmp_path: Path) -> None:
    truncated = tmp_path / "cut.mcap"
    truncated.write_bytes(robot_run.recording.read_bytes()[:400_000])
    text = tmp_path / "notes.h5"
    text.write_text("not a split\n")
    bad_sync = tmp_path / "bad.mcap"
    bad_sync.symlink_to(robot_run.recording)
    tmp_path.joinpath("bad.sync.json").write_text('{"clocks": 3}')
    cases = {
        tmp_path / "missing.mcap": "no such file",
        truncated: "truncated",
        text: "not a readable HDF5 file",
        bad_sync: "bad.sync.json: not a sync result",
    }
    for path, expected in cases.items():
        result = _lbds("view", str(path), "--no-browser", "--port", "0")
        lines = result.stderr.strip().splitlines()
        assert result.returncode == 1 and len(lines) == 1, result.stderr
        assert lines[0].startswith("lbds: error: ") and expected in lines[0], lines[0]
        assert "Traceback" not in result.stderr and "http://" not in result.stdout
    with pytest.raises(LbdsError, match="neither an MCAP recording nor an HDF5 split"):
        open_source(tmp_path.joinpath("bad.sync.json"))


def _refused_hosts(port: int) -> dict[str | None, int]:
    """The status of /api/info for each Host header (None: no Host header)."""
    import http.client

    found: dict[str | None, int] = {}
    for host in (f"evil.example:{port}", f"127.0.0.1.nip.io:{port}", "127.0.0.1",
                 f"127.0.0.1:{port + 1}", f"localhost:{port}", f"LocalHost:{port}",
                 f"127.0.0.1:{port}", None):  # fmt: skip
        connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)
        connection.putrequest("GET", "/api/info", skip_host=True)
        if host is not None:
            connection.putheader("Host", host)
        connection.endheaders()
        response = connection.getresponse()
        body = response.read()
        found[host] = response.status
        if response.status == 421:
            assert "is not served" in json.loads(body)["error"]
        connection.close()
    return found


def test_only_requests_for_127_0_0_1_or_localhost_at_its_port_are_answered(
    split: tuple[Path, dict[str, Any]], caplog: pytest.LogCaptureFixture
) -> None:
    """A DNS-rebinding page reaches 127.0.0.1 under its own name: its Host header says so."""
    with BackgroundViewer(split[0]) as viewer, caplog.at_level("WARNING"):
        found = _refused_hosts(viewer.port)
    port = viewer.port
    assert found == {
        f"evil.example:{port}": 421, f"127.0.0.1.nip.io:{port}": 421, "127.0.0.1": 421,
        f"127.0.0.1:{port + 1}": 421, f"localhost:{port}": 200, f"LocalHost:{port}": 200,
        f"127.0.0.1:{port}": 200, None: 400,  # HTTP/1.1 without Host: uvicorn's own 400
    }  # fmt: skip
    refused = [r.getMessage() for r in caplog.records if "refused" in r.getMessage()]
    assert len(refused) == 4 and all("127.0.0.1" in line for line in refused), refused


def test_empty_frames_are_a_422_and_a_burst_of_them_leaves_the_server_answering(
    robot_run: Any, tmp_path: Path, rewrite_recording: Any
) -> None:
    """0×0 images (an import took them): each /api/frame and /api/corners is a JSON 422 and
    logs nothing; 3 bursts of 16 at once, with the server's stderr a pipe nobody reads (one
    traceback per request filled it, and the server stopped answering), then a good request."""
    from concurrent.futures import ThreadPoolExecutor

    from lbds.acquire import messages
    from lbds.schemas.cdr import encode

    empty = encode(CAMERA_IMAGE.type_name, messages.image(
        host_ns=1, width=0, height=0, encoding="mono8", data=b"", frame_id="camera_optical"
    ))  # fmt: skip
    zero = rewrite_recording(
        robot_run.recording, tmp_path / "zero.mcap",
        payload=lambda topic, data: empty if topic == CAMERA_IMAGE.name else data,
    )  # fmt: skip
    server = subprocess.Popen(
        [LBDS, "view", str(zero), "--no-browser", "--port", "0"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert server.stdout is not None
        line = server.stdout.readline()
        url = line.split(" at ")[1].split()[0]
        asks = [f"api/frame?i={i}" for i in range(8)] + [f"api/corners?i={i}" for i in range(8)]
        with ThreadPoolExecutor(16) as pool:
            for burst in range(3):
                answers = list(pool.map(_get, [f"{url}{a}&width={100 + burst}" for a in asks]))
                assert {status for status, _ in answers} == {422}, answers[:2]
                assert all("pixels; there is nothing to show" in json.loads(body)["error"]
                           for _, body in answers)  # fmt: skip
        status, body = _get(url + "api/sequence")
        assert status == 200 and json.loads(body)["frames"] > 16
    finally:
        server.terminate()
        _, stderr = server.communicate(timeout=30)
    assert "Traceback" not in stderr and "ERROR" not in stderr, stderr[:2000]


# --- the page in Chromium --------------------------------------------------------------------


@pytest.fixture(scope="module")
def browser() -> Iterator[Any]:
    reason = ""
    if not CHROMIUM.exists():
        reason = f"{CHROMIUM} missing: install Debian chromium (bash .ci/install-system-packages)"
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        reason = reason or "playwright missing: pip install -e '.[test]'"
    if reason:
        if os.environ.get("CI") == "true":
            pytest.fail(reason)
        pytest.skip(reason)
    with sync_playwright() as p:
        chromium = p.chromium.launch(executable_path=str(CHROMIUM), headless=True)
        yield chromium
        chromium.close()


def _open(browser: Any, url: str) -> Any:
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    errors: list[str] = []
    page.on("pageerror", lambda err: errors.append(str(err)))
    page.goto(url)
    page.wait_for_selector("body[data-ready]", timeout=30_000)
    assert page.get_attribute("body", "data-ready") != "error", page.inner_text("#error")
    page.lbds_errors = errors
    return page


def _shown(page: Any, index: int) -> None:
    page.wait_for_selector(f"#frame-index[data-index='{index}']", timeout=10_000)
    page.wait_for_selector(f"#img-blurred[data-loaded-index='{index}']", timeout=20_000)


def _click_time(page: Any, chart: str, t: float) -> None:
    """Click the plot ``chart`` at time ``t`` from its shown range and plot area."""
    el = page.locator(f"#chart-{chart}")
    el.scroll_into_view_if_needed()
    lo, hi = float(el.get_attribute("data-xmin")), float(el.get_attribute("data-xmax"))
    box = el.locator(".u-over").bounding_box()
    x = box["x"] + (t - lo) / (hi - lo) * box["width"]
    page.mouse.click(x, box["y"] + box["height"] / 2)


def _artifact(page: Any, name: str, tmp_path: Path) -> Path:
    folder = Path(os.environ.get("LBDS_TEST_ARTIFACTS", tmp_path))
    folder.mkdir(parents=True, exist_ok=True)
    shot = folder / name
    page.screenshot(path=str(shot), full_page=True)
    assert shot.stat().st_size > 10_000
    return shot


def test_page_of_a_recording_click_keys_zoom_and_corners(
    browser: Any, recording: Path, tmp_path: Path
) -> None:
    windows = _camera_windows(recording)
    target = len(windows) // 3
    with BackgroundViewer(recording) as viewer:
        page = _open(browser, viewer.url)
        _shown(page, 0)
        assert int(page.inner_text("#frame-count")) == len(windows)
        _click_time(page, "angle", float(windows[target].mean()))
        _shown(page, target)
        page.keyboard.press("ArrowRight")
        _shown(page, target + 1)
        page.keyboard.press("ArrowLeft")
        page.keyboard.press("ArrowLeft")
        _shown(page, target - 1)
        # a click between two exposures picks the nearer one
        gap = 0.75 * windows[target + 2, 1] + 0.25 * windows[target + 3, 0]
        _click_time(page, "rate", float(gap))
        _shown(page, nearest_frame(windows, float(gap)))

        # zoom with the wheel, pan with shift+→, back to the whole run with 0
        el = page.locator("#chart-angle")
        span = float(el.get_attribute("data-xmax")) - float(el.get_attribute("data-xmin"))
        box = el.locator(".u-over").bounding_box()
        page.mouse.move(box["x"] + box["width"] / 2, box["y"] + box["height"] / 2)
        page.mouse.wheel(0, -100)
        page.mouse.wheel(0, -100)
        page.wait_for_function(f"{SPAN_JS} < {0.65 * span}")
        zoomed = page.evaluate(SPAN_JS)
        assert zoomed == pytest.approx(0.64 * span, rel=1e-3)
        start = float(el.get_attribute("data-xmin"))
        page.keyboard.press("Shift+ArrowLeft")
        assert float(el.get_attribute("data-xmin")) == pytest.approx(start - 0.2 * zoomed)
        page.keyboard.press("0")
        assert page.evaluate(SPAN_JS) == pytest.approx(span)

        shown = int(page.get_attribute("#frame-index", "data-index"))
        page.check("#corners-toggle")
        page.wait_for_function(
            "document.getElementById('corner-count').dataset.count !== ''", timeout=30_000
        )
        count = int(page.get_attribute("#corner-count", "data-count"))
        drawn = page.locator("#overlay-blurred circle.corner-detected").count()
        assert count == drawn == len(detect_corners(_image(recording, shown), "harris")) > 0
        assert page.locator(".thumb img").count() == 12
        assert not page.lbds_errors
        _artifact(page, "viewer-recording.png", tmp_path)
        page.close()


def test_page_of_a_synchronised_recording_shows_the_psf(
    browser: Any, synced: Path, robot_run: Any, tmp_path: Path
) -> None:
    frames = robot_run.truth["frames"]
    blurred = int(np.argmax([f["blur_px"] for f in frames]))  # the most telling screenshot
    with BackgroundViewer(synced) as viewer:
        page = _open(browser, viewer.url)
        _shown(page, 0)
        _click_time(page, "angle", float(np.mean(frames[blurred]["t_exposure_s"])))
        _shown(page, blurred)
        page.wait_for_function("document.getElementById('psf').naturalWidth > 0")
        assert "3×3 kernels" in page.inner_text("#psf-caption")
        assert "synchronised" in page.inner_text("#exposure-source")
        page.check("#corners-toggle")
        page.wait_for_function("document.getElementById('corner-count').dataset.count !== ''")
        page.wait_for_timeout(300)
        shot = _artifact(page, "viewer.png", tmp_path)
        if os.environ.get("LBDS_UPDATE_DOCS") == "1":
            (REPO / "docs").mkdir(exist_ok=True)
            shutil.copy(shot, REPO / "docs" / "viewer.png")
        assert not page.lbds_errors
        page.close()


def test_a_split_whose_attributes_hold_nan_is_served_with_null(
    split: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    """JSON has no NaN: Starlette's own response refuses it (HTTP 500), a browser's parser too."""
    import h5py

    path = tmp_path / "nan.h5"
    shutil.copy(split[0], path)
    with h5py.File(path, "a") as f:
        first = next(iter(f["sequences"].values()))
        first.attrs["speed"] = np.nan
        first.attrs["frame_rate"] = np.inf

    def strict(body: bytes) -> Any:
        def refuse(word: str) -> None:
            raise AssertionError(f"{word} in the viewer's JSON")

        return json.loads(body, parse_constant=refuse)

    with BackgroundViewer(path) as viewer:
        status, body = _get(viewer.url + "api/info")
        assert status == 200, body
        attrs = strict(body)["sequences"][0]["attrs"]
        assert attrs["speed"] is None and attrs["frame_rate"] is None
        status, body = _get(viewer.url + "api/sequence")
        assert status == 200, body
        assert strict(body)["attrs"]["speed"] is None


def test_page_of_a_split_sequences_sharp_blur_psf_truth(
    browser: Any, split: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    path, written = split
    with BackgroundViewer(path) as viewer:
        page = _open(browser, viewer.url)
        _shown(page, 0)
        buttons = page.locator("#sequences button")
        assert buttons.count() == len(written)
        assert page.is_visible("#img-sharp")
        page.wait_for_function("document.getElementById('img-sharp').naturalWidth > 0")
        page.wait_for_function("document.getElementById('psf').naturalWidth > 0")
        name = list(written)[1]
        buttons.nth(1).click()
        page.wait_for_selector(f"body[data-ready='{name}']")
        _shown(page, 0)
        assert int(page.inner_text("#frame-count")) == written[name]["frames"]
        page.keyboard.press("End")
        last = written[name]["frames"] - 1
        _shown(page, last)
        facts = page.inner_text("#frame-facts")
        assert f"{written[name]['blur_px'][last]:.2f} px" in facts
        page.check("#corners-toggle")
        page.wait_for_function(
            "document.getElementById('corner-count').dataset.count !== ''", timeout=30_000
        )
        truth = page.locator("#overlay-blurred rect.corner-truth").count()
        assert truth == len(written[name]["corners"][last])
        assert page.locator("#overlay-sharp circle.corner-detected").count() > 0
        assert not page.lbds_errors
        _artifact(page, "viewer-split.png", tmp_path)
        page.close()


def test_foxglove_layout_panels_and_topics_exist(recording: Path) -> None:
    layout = json.loads((REPO / "tools" / "foxglove" / "lbds.layout.json").read_text())

    def leaves(node: Any) -> list[str]:
        return [node] if isinstance(node, str) else leaves(node["first"]) + leaves(node["second"])

    assert sorted(leaves(layout["layout"])) == sorted(layout["configById"])
    kinds = {panel.split("!")[0] for panel in layout["configById"]}
    assert {"Image", "Plot", "DiagnosticSummary"} <= kinds
    with Recording(recording) as rec:
        topics = set(rec.topics)
    used = {layout["configById"]["Image!lbdscam"]["imageMode"]["imageTopic"]}
    used.add(layout["configById"]["DiagnosticSummary!lbdsdiag"]["topicToRender"])
    for panel, config in layout["configById"].items():
        for path in config.get("paths", []) if panel.startswith("Plot") else []:
            used.add(path["value"].split(".")[0])
    assert used <= topics and {"/camera/image_raw", "/fog", "/imu/raw", "/diagnostics"} <= used


def test_recording_psfs_go_through_the_calibrations_lens_and_rolling_shutter(
    robot_run: Any, tmp_path: Path, rewrite_recording: Any
) -> None:
    from lbds.dataset.psf import psf_grid, rotations_from_rates, tile_centers
    from lbds.schemas.camera import Camera

    with Recording(robot_run.recording) as rec:
        record = dict(rec.metadata()["lbds.calibration"])
    fisheye = record | {
        "distortion": [0.02, -0.01, 0.003, -0.0005],
        "lens_model": "fisheye",
        "line_delay_s": 3e-5,
    }
    path = rewrite_recording(
        robot_run.recording,
        tmp_path / "run.mcap",
        metadata={"lbds.calibration": {k: json.dumps(v) for k, v in fisheye.items()}},
    )
    data.sync_from_truth(robot_run.truth, path.with_name("run.sync.json"))
    camera = Camera.from_calibration(fisheye)
    source = open_source(path)
    try:
        sequence = source.sequence("")
        fog = sequence.streams["fog"]
        index = sequence.frames // 2
        got = source.psf("", index)
        assert got is not None and "fisheye lens, rolling shutter" in got.source
        start, end = (float(v) for v in sequence.exposure[index])
        centers = tile_centers(sequence.image_size, (3, 3))
        rows = []
        for y in centers[:, 0, 1]:  # each grid row over its own window
            delay = float(camera.row_delay_s(y))
            t_eval = np.linspace(start, end, 33) + delay
            rows.append(rotations_from_rates(fog.t, fog.columns["rate"], t_eval[16], t_eval))
        size = got.kernels.shape[-1]
        want, _ = psf_grid(camera, sequence.image_size, np.stack(rows), grid=(3, 3), size=size)
        np.testing.assert_allclose(got.kernels, want, atol=1e-6)
        pinhole, _ = psf_grid(
            Camera.pinhole(camera.camera_matrix), sequence.image_size, rows[0], grid=(3, 3),
            size=size,
        )  # fmt: skip
        assert np.abs(pinhole - want).max() > 1e-3
    finally:
        source.close()
