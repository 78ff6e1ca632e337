"""``lbds import`` of a virtual-rig run written as a ROS 1 bag, ROS 2 sqlite3 and MCAP bags and
an ASL folder (tests/dataset/conftest.py): each imported, synced with its Imu topic only,
exported and validated, and its camera timing compared with the simulator's truth.

Measured on 3.5 s of sensorhex-22 seed 4 (51 frames): the camera's exposure-start offset at the
frames' mean device time is 0.455 ms off the truth from each bag, 0.458 ms from the ASL folder
(the largest error over the frames 0.505 and 0.458 ms); the same run synced against its own GX1
(``/imu/raw``, tick-floored stamps) is 0.64 ms off, against its FOG 0.01 ms. The IMU's noise
(0.5 °/s) on 50 frame pairs is what limits it.
"""

import hashlib
import json
import os
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import pytest

from lbds.dataset.importers import IMU_TOPIC
from lbds.schemas.recording.reader import Recording
from lbds.schemas.topics import CAMERA_IMAGE, CAMERA_INFO, META_CALIBRATION, META_RUN

LBDS = str(Path(sys.executable).with_name("lbds"))
FORMATS = ("ros1", "ros2_sqlite3", "ros2_mcap", "asl")


def _lbds(*args: str | Path) -> subprocess.CompletedProcess[str]:
    done = subprocess.run(
        [LBDS, *map(str, args)], capture_output=True, text=True, timeout=300, check=False
    )
    assert done.returncode == 0, done.stderr
    return done


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for file in files:
        if file != path:
            digest.update(file.relative_to(path).as_posix().encode())
        digest.update(file.read_bytes())
    return digest.hexdigest()


def _frames(path: Path) -> tuple[np.ndarray, list[bytes]]:
    """The frame infos' device stamps (ns) in frame-id order and the images' bytes."""
    with Recording(path) as rec:
        info = {
            int(i.message.frame_id): int(i.message.device_timestamp)
            for i in rec.messages([CAMERA_INFO.name])
        }
        images = [bytes(i.message.data) for i in rec.messages([CAMERA_IMAGE.name])]
    return np.array([info[k] for k in sorted(info)], dtype=np.int64), images


def _offset_error_s(sync: dict[str, Any], device_ns: np.ndarray, truth: dict[str, Any]) -> float:
    """The synced exposure start minus the true one at the frames' mean device time (where an
    error of the fitted rate does not move it), seconds; frames in the same order."""
    starts = np.array([f["t_exposure_s"][0] for f in truth["frames"]])
    assert device_ns.size == starts.size
    camera = sync["clocks"]["camera"]
    shift_s = (int(sync["time_origin_ns"]) - int(truth["time_origin_ns"])) / 1e9
    fitted = (
        camera["rate"] * device_ns / 1e9
        + camera["offset_s"]
        + sync["camera"]["exposure_start_offset_s"]
        + shift_s
    )
    return float(np.mean(fitted - starts))


@pytest.fixture(scope="module")
def imported(import_sources: Any, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    folder = tmp_path_factory.mktemp("imported")
    out = {}
    for kind in FORMATS:
        out[kind] = folder / f"{kind}.mcap"
        # the ASL folder's R_camera_imu comes from its sensor.yaml files' T_BS
        rotations = import_sources.asl_calibration if kind == "asl" else import_sources.calibration
        _lbds(
            "import", getattr(import_sources, kind), "--out", out[kind], "--exposure", "0.03",
            "--calibration", rotations,
        )  # fmt: skip
    return out


@pytest.mark.parametrize("kind", FORMATS)
def test_an_import_keeps_the_frames_stamps_and_calibration(
    import_sources: Any, imported: dict[str, Path], kind: str
) -> None:
    source = getattr(import_sources, kind)
    with Recording(imported[kind]) as rec:
        meta = rec.metadata()
        counts = {name: topic.message_count for name, topic in rec.topics.items()}
    run = meta[META_RUN]
    assert run["source"] == "imported"
    assert run["imported_kind"] == kind.split("_")[0]
    assert run["imported_from"] == str(source.resolve())
    assert run["imported_sha256"] == _sha256(source)
    assert counts[IMU_TOPIC.name] == 1167 and counts["/mocap/frame"] == 363
    calibration = meta[META_CALIBRATION]
    recorded = import_sources.truth["recorded_calibration"]
    # the camera from the CameraInfo / sensor.yaml, R_camera_imu from --calibration / T_BS
    np.testing.assert_allclose(calibration["camera_matrix"], recorded["camera_matrix"])
    assert calibration["image_size"] == recorded["image_size"]
    np.testing.assert_allclose(calibration["R_camera_imu"], recorded["R_camera_imu"], atol=1e-12)
    if kind == "ros1":  # rosbags reads what lbds wrote (the Imu schema embedded)
        from rosbags.highlevel import AnyReader

        with AnyReader([imported[kind]]) as reader:
            (connection,) = [c for c in reader.connections if c.topic == IMU_TOPIC.name]
            _, _, raw = next(reader.messages([connection]))
            first = reader.deserialize(raw, connection.msgtype)
        with AnyReader([source]) as reader:
            (connection,) = [c for c in reader.connections if c.msgtype.endswith("Imu")]
            _, _, raw = next(reader.messages([connection]))
            original = reader.deserialize(raw, connection.msgtype)
        assert first.angular_velocity.y == original.angular_velocity.y != 0.0
        assert first.header.stamp.nanosec == original.header.stamp.nanosec
    device_ns, images = _frames(imported[kind])
    original_ns, original_images = _frames(import_sources.recording)
    assert images == original_images  # mono8 frames bit for bit, in order
    if kind == "asl":  # one clock: the true host time of each frame's stamp event
        camera = import_sources.truth["clocks"]["camera"]
        host_s = camera["rate"] * original_ns / 1e9 + camera["offset_s"]
        expected = np.round(host_s * 1e9).astype(np.int64) + int(
            import_sources.truth["time_origin_ns"]
        )
        np.testing.assert_array_equal(device_ns, expected)
    else:  # the header stamp: the camera's device time
        np.testing.assert_array_equal(device_ns, original_ns)


@pytest.mark.parametrize("kind", FORMATS)
def test_an_imported_run_syncs_on_its_imu_exports_and_validates(
    import_sources: Any, imported: dict[str, Path], kind: str, tmp_path: Path
) -> None:
    recording = imported[kind]
    sync_path = recording.with_name(recording.stem + ".sync.json")
    _lbds("sync", recording, "--gyro", IMU_TOPIC.name, "--out", sync_path)
    sync = json.loads(sync_path.read_text())
    assert sync["quality"]["rotation_source"] == IMU_TOPIC.name
    device_ns, _ = _frames(recording)
    error = _offset_error_s(sync, device_ns, import_sources.truth)
    assert abs(error) < 0.0005, f"{kind}: {error * 1e3:+.3f} ms"  # the acceptance
    split = tmp_path / f"{kind}.h5"
    _lbds("export", recording, "--split", "SensoRHex", "--out", split)
    _lbds("validate", split)
    with h5py.File(split) as f:
        (sequence,) = f["sequences"].values()
        assert sequence.attrs["recording_source"] == "imported"
        assert f.attrs["source"] == "imported" and sequence.attrs["timing_model"] == "gyro"
        assert "imu_data" in sequence["motion"] and "mocap" in sequence["motion"]
        blur = sequence["frames/blur_px"][()]
        assert sequence["corners/points"].shape[0] > 1000
    true_blur = np.array([f["blur_px"] for f in import_sources.truth["frames"]])
    assert blur.shape == true_blur.shape
    # PSFs from the IMU's noisy rates (measured: median 0.4 px off the truth, correlation 0.99)
    assert np.median(np.abs(blur - true_blur)) < 1.0
    assert np.corrcoef(blur, true_blur)[0, 1] > 0.95


def _get(url: str) -> tuple[int, bytes]:
    try:
        with urllib.request.urlopen(url, timeout=60) as response:
            return response.status, response.read()
    except urllib.error.HTTPError as err:
        return err.code, err.read()


def _strict_json(body: bytes) -> Any:
    """JSON as a browser parses it: NaN and Infinity are not JSON."""

    def refuse(word: str) -> None:
        raise AssertionError(f"{word} in the viewer's JSON")

    return json.loads(body, parse_constant=refuse)


def test_lbds_view_of_an_imported_recording_and_its_split(
    imported: dict[str, Path], tmp_path: Path
) -> None:
    """An imported ASL folder synced with no --gyro (the one rule takes /imu/data): the viewer
    shows its IMU, its PSFs and its sync as a recorded run's; its split (a name of the user's,
    whose speed is NaN: an ASL folder does not say) is served with null for NaN."""
    from lbds.tools.viewer import BackgroundViewer

    recording = tmp_path / "V101.mcap"
    recording.symlink_to(imported["asl"])
    rc = tmp_path / "matplotlibrc"
    rc.write_text("svg.fonttype: none\n")  # the plot's words stay words in the SVG
    plot = tmp_path / "sync.svg"
    done = subprocess.run(
        [LBDS, "sync", str(recording), "--out", str(tmp_path / "V101.sync.json"),
         "--plot", str(plot)],
        capture_output=True, text=True, timeout=300, check=False,
        env={**os.environ, "MATPLOTLIBRC": str(rc)},
    )  # fmt: skip
    assert done.returncode == 0, done.stderr
    assert "timing model: gyro" in done.stdout
    svg = plot.read_text()  # the gyro's own name in the legend and title, not "FOG"
    assert "from /imu/data" in svg and "camera against /imu/data" in svg and "FOG" not in svg
    with BackgroundViewer(recording) as viewer:
        status, body = _get(viewer.url + "api/info")
        assert status == 200, body
        info = _strict_json(body)
        assert not any("no gyro" in note or "no imu" in note for note in info["notes"]), info
        assert info["sequences"][0]["attrs"]["synchronised"] is True
        assert info["sequences"][0]["attrs"]["timing_model"] == "gyro"
        status, body = _get(viewer.url + "api/sequence")
        assert status == 200, body
        streams = _strict_json(body)
        assert "imu_data" in json.dumps(streams)
        status, body = _get(viewer.url + "api/psf_info?i=20")
        assert status == 200, body
        psf = _strict_json(body)["psf"]
        assert psf is not None and psf["source"].startswith("computed from the synchronised "
                                                            "/imu/data")  # fmt: skip
        status, png = _get(viewer.url + "api/psf?i=20")
        assert status == 200 and png[:4] == b"\x89PNG", png[:200]
    split = tmp_path / "V101.h5"
    _lbds("export", recording, "--split", "V101", "--out", split, "--grid", "1x1")
    _lbds("validate", split)
    with h5py.File(split) as f:
        assert f.attrs["split"] == "V101" and f.attrs["source"] == "imported"
        (sequence,) = f["sequences"].values()
        assert np.isnan(sequence.attrs["speed"])  # the NaN the viewer must send as null
    with BackgroundViewer(split) as viewer:
        for api in ("api/info", "api/sequence"):
            status, body = _get(viewer.url + api)
            assert status == 200, body
            document = _strict_json(body)
        assert document["attrs"]["speed"] is None
        assert _strict_json(_get(viewer.url + "api/info")[1])["attrs"]["source"] == "imported"
